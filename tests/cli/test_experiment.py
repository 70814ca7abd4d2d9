"""`amr-tool experiment` on short runs: reports, figures and recordings are written, and the
figures in them are the runs' own tracking errors and caster angles."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from amr_tool.cli.main import main
from amr_tool.datasets.outputs import OutputDirectory
from amr_tool.datasets.robot import thesis_robot
from amr_tool.estimators import experiment_report as report
from amr_tool.sim import experiments as ex
from amr_tool.sim.run import run_world
from amr_tool.sim.scenarios import caster_turn


@pytest.mark.sim
@pytest.mark.slow
def test_thesis_experiment_runs_end_to_end(tmp_path, capsys):
    out = tmp_path / "thesis"
    main(["experiment", "thesis", "-o", str(out), "--duration", "0.6"])
    for name in ("report.md", "metrics.json", "thesis.rrd", "paths_truth.png", "errors_ekf.png"):
        assert (out / name).stat().st_size > 0, name
    errors = pd.read_parquet(out / "thesis_errors.parquet")
    assert len(errors) == 12  # {truth, ekf} x {central, offcentre, unloaded} x {ff, noff}
    assert set(errors["tuning"]) == {"thesis"}  # our gains only when asked for
    growth = pd.read_parquet(out / "thesis_growth.parquet")
    assert set(growth["thesis_growth_x_pct"]) == {60.0, 12.8}
    # growth is the ratio of the listed RMSEs, from the central load
    e = errors.set_index(["pose", "load", "controller"])
    g = growth.set_index(["pose", "baseline", "controller"])
    expect = 100 * (e.loc[("truth", "offcentre", "ff"), "rmse_x_mm"]
                    / e.loc[("truth", "central", "ff"), "rmse_x_mm"] - 1)  # fmt: skip
    assert g.loc[("truth", "central", "ff"), "growth_x_pct"] == pytest.approx(expect, rel=1e-12)
    assert len(pd.read_parquet(out / "thesis_measurements.parquet")) == 12
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["duration_s"] == 0.6
    command = "amr-tool experiment thesis -o " + str(out) + " --duration 0.6 --seed 0"
    assert metrics["command"] == command + " --pose truth --pose ekf --tuning thesis"
    printed = capsys.readouterr().out
    assert printed.startswith(f"`{metrics['command']}`")
    assert "| thesis_growth_x_pct |" in printed and "| 60.0 | 48.0 |" in printed
    report_md = (out / "report.md").read_text()
    assert "+60 %" in report_md and metrics["command"] in report_md


def test_tracking_errors_against_a_hand_computed_case():
    pose = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]])
    ref = np.array([[0.1, -0.2, 0.0], [1.0, 2.0, 3.0 - 2 * np.pi + 0.3]])
    e = ex.tracking_errors(pose, ref)
    assert e.rmse_x_m == pytest.approx(0.1 / np.sqrt(2))
    assert e.max_y_m == pytest.approx(0.2)
    assert e.rmse_yaw_rad == pytest.approx(0.3 / np.sqrt(2))  # wrapped, not 2 pi - 0.3
    assert e.rmse_position_m == pytest.approx(np.sqrt(0.05 / 2))
    assert e.max_position_m == pytest.approx(np.sqrt(0.05)) and e.stable


@pytest.mark.sim
def test_caster_report_from_a_short_turn_matches_the_exact_model(tmp_path):
    # Scenario 1a shortened: 2 s run-in, then 1.5 s of turning on the spot. The simulated
    # swivel angles must follow the exact no-slip model (docs/SIMULATOR.md: within 0.01 deg
    # in steady state) far better than the thesis's eq. 3.23 model.
    scen = caster_turn(0.0, straight_after=False)
    record = run_world(scen, thesis_robot(), None, duration_s=3.5, seed=0)
    run = ex.CasterRun(
        name="1a_turn_s0", icr_m=0.0, turn_first=False, t_change_s=2.0, record=record
    )
    with OutputDirectory(tmp_path / "casters") as directory:
        metrics = report.write_caster_report(directory, [run])
    summary = metrics["summary"][0]
    assert summary["rmse_exact_deg"] < 1.0
    assert summary["rmse_thesis_deg"] > 2 * summary["rmse_exact_deg"]
    for name in ("report.md", "casters.png", "casters_1a_turn_s0.rrd", "caster_scenarios.csv"):
        assert (tmp_path / "casters" / name).stat().st_size > 0


def test_thesis_gains_cannot_pin_force_feedback():
    with pytest.raises(SystemExit) as exc:
        main(["experiment", "thesis", "--gains", "force_feedback=1", "-o", "unused"])
    assert exc.value.code == 2

"""Section 5.2's experiment definition: the centrally loaded baseline puts the simulator's true
CoM over o', growth is taken from that baseline, and the tables keep their layout. Short runs
(0.3 s) only: the full-length figures are in docs/EXPERIMENTS.md."""

from __future__ import annotations

import numpy as np
import pytest

from amr_tool.estimators import experiment_report as report
from amr_tool.sim import experiments as ex

DURATION_S = 0.3


def _mass_kg(robot) -> float:
    """The robot file's masses summed by hand: chassis, two drive wheels, four casters."""
    m = robot.mass
    return m.chassis_kg + 2 * m.drive_wheel_kg + 4 * (m.caster_fork_kg + m.caster_wheel_kg)


@pytest.fixture(scope="module")
def short_runs():
    return ex.thesis_runs(duration_s=DURATION_S) + ex.thesis_runs(
        duration_s=DURATION_S, tuning="ours", loads=("central",)
    )


def _true_com_xy(run: ex.ThesisRun) -> np.ndarray:
    return run.record.gt_com_m[:, :2].mean(axis=0)


@pytest.mark.sim
def test_central_load_puts_the_true_com_over_o_prime(short_runs):
    by = {(r.load, r.controller): r for r in short_runs if r.tuning == "thesis"}
    robot = by[("unloaded", "ff")].record.robot
    m0, mp = _mass_kg(robot), ex.THESIS_CENTRAL_PAYLOAD.mass_kg
    assert ex.THESIS_CENTRAL_PAYLOAD.mass_kg == ex.THESIS_PAYLOAD.mass_kg  # the same 20 kg moved
    unloaded = _true_com_xy(by[("unloaded", "ff")])
    for ctrl in ex.CONTROLLERS:
        central = _true_com_xy(by[("central", ctrl)])
        # over o' (base_link origin) to within the casters' trail: about 1 mm
        assert np.hypot(*central) < 1.5e-3, central
        # a load at o' adds mass and no moment: the unloaded CoM scaled by m0 / (m0 + mp)
        np.testing.assert_allclose(central, unloaded * m0 / (m0 + mp), atol=1e-4)
        # the off-centre load moves it by mp / (m0 + mp) of (0.4, 0.2) m
        off = _true_com_xy(by[("offcentre", ctrl)])
        expect = (unloaded * m0 + mp * np.array(ex.THESIS_PAYLOAD.position_m)) / (m0 + mp)
        np.testing.assert_allclose(off, expect, atol=5e-4)
        assert np.hypot(*off) > 0.09


@pytest.mark.sim
def test_runs_cover_every_load_and_controller_with_their_gains(short_runs):
    thesis = [(r.load, r.controller) for r in short_runs if r.tuning == "thesis"]
    assert thesis == [(load, c) for load in ex.LOADS for c in ex.CONTROLLERS]
    assert ex.BASELINE_LOAD == "central" == ex.LOADS[0]
    for r in short_runs:
        k = r.record.controller
        assert k["force_feedback"] == (r.controller == "ff")
        if r.tuning == "thesis":  # Table 5.2
            assert (k["k1"], k["k2"], k["k3"], k["k4"]) == (0.008, 0.008, 5.0, 19.8)
        else:
            assert (k["k1"], k["k2"], k["k3"], k["k4"]) == (1.0, 4.0, 4.0, 19.8)


def _run(load: str, controller: str, rmse_x: float, rmse_y: float, rmse_yaw: float):
    e = ex.TrackingErrors(
        rmse_x_m=rmse_x, rmse_y_m=rmse_y, rmse_yaw_rad=rmse_yaw, max_x_m=2 * rmse_x,
        max_y_m=2 * rmse_y, max_yaw_rad=2 * rmse_yaw, rmse_position_m=rmse_x + rmse_y,
        max_position_m=0.01, n=10,
    )  # fmt: skip
    return ex.ThesisRun(load=load, controller=controller, pose="truth", record=None, errors=e)


def test_growth_is_taken_from_the_central_baseline():
    runs = [
        _run("central", "ff", 2e-3, 4e-3, 1e-3),
        _run("offcentre", "ff", 3e-3, 5e-3, 1e-3),
        _run("unloaded", "ff", 1e-3, 1e-3, 2e-3),
        _run("central", "noff", 4e-3, 8e-3, 1e-3),
        _run("offcentre", "noff", 2e-3, 12e-3, 3e-3),
        _run("unloaded", "noff", 8e-3, 6e-3, 1e-3),
    ]
    g = ex.growth_table(runs).set_index(["baseline", "controller"])
    assert list(g.index) == [("central", "ff"), ("central", "noff"),
                             ("unloaded", "ff"), ("unloaded", "noff")]  # fmt: skip
    # (3 - 2) / 2, (5 - 4) / 4, 1 / 1 - 1; (2 - 4) / 4, (12 - 8) / 8, (3 - 1) / 1
    assert g.loc[("central", "ff"), ["growth_x_pct", "growth_y_pct", "growth_yaw_pct"]].tolist() \
        == pytest.approx([50.0, 25.0, 0.0])  # fmt: skip
    assert g.loc[("central", "noff"), ["growth_x_pct", "growth_y_pct", "growth_yaw_pct"]].tolist() \
        == pytest.approx([-50.0, 50.0, 200.0])  # fmt: skip
    # the extra rows: from unloaded, (3 - 1) / 1 and (2 - 8) / 8
    assert g.loc[("unloaded", "ff"), "growth_x_pct"] == pytest.approx(200.0)
    assert g.loc[("unloaded", "noff"), "growth_x_pct"] == pytest.approx(-75.0)
    # section 5.2's figures beside ours
    assert g.loc[("central", "noff"), ["thesis_growth_x_pct", "thesis_growth_y_pct"]].tolist() \
        == [60.0, 48.0]  # fmt: skip
    assert g.loc[("central", "ff"), ["thesis_growth_x_pct", "thesis_growth_y_pct"]].tolist() \
        == [12.8, 7.0]  # fmt: skip
    # without its baseline run there is no growth to report
    assert ex.growth_table([r for r in runs if r.load != "central"])["baseline"].tolist() == [
        "unloaded", "unloaded"]  # fmt: skip


@pytest.mark.sim
def test_markdown_tables_layout(short_runs):
    text = report.thesis_markdown(short_runs)
    headings = [line for line in text.splitlines() if line.startswith("### ")]
    assert headings == [
        f"### {label}: {what}"
        for label in ("Table 5.2 gains (the thesis's)", "our gains, not the thesis's")
        for what in (
            "tracking errors",
            "growth of the RMSE to the off-centre load, beside the thesis",
            "measured on the runs",
        )
    ]
    ours = text.index("### our gains")
    first = text[:ours].splitlines()
    header = next(line for line in first if line.startswith("| pose | load |"))
    assert header.split(" | ")[3:5] == ["rmse_x_mm", "rmse_y_mm"]
    rows = [line.split(" | ")[1:3] for line in first if line.startswith("| truth | ")][:6]
    assert rows == [[load, c] for load in ex.LOADS for c in ex.CONTROLLERS]
    growth = next(line for line in first if line.startswith("| pose | baseline |"))
    cols = growth.strip("| ").split(" | ")
    assert cols.index("thesis_growth_x_pct") == cols.index("growth_yaw_pct") + 1
    # the table in mm is the run's RMSE in m, as printed
    central_ff = next(r for r in short_runs if r.label == "central_ff_truth")
    line = next(line for line in first if line.startswith("| truth | central | ff |"))
    assert float(line.split(" | ")[3]) == pytest.approx(central_ff.errors.rmse_x_m * 1e3, abs=0.005)


def test_steady_start_is_the_end_of_the_last_ramp():
    from types import SimpleNamespace

    t = np.arange(0.0, 10.0, 0.01)
    v = np.minimum(t / 3.0, 1.0) * 2.0  # a ramp to 2 m/s ending at 3 s
    w = np.where(t < 4.0, 0.0, np.minimum((t - 4.0) / 3.0, 1.0) * 0.4)  # and into a turn at 7 s
    ref = np.column_stack([t, t, t, v, w])
    assert ex.steady_start_s(SimpleNamespace(ref=ref, ctrl_t_s=t)) == pytest.approx(7.0, abs=0.011)

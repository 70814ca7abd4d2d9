"""`amr-tool replay` end to end: exit codes as a CI check, the first divergence printed, the
counterfactual re-simulation."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from amr_tool.cli.main import main
from amr_tool.datasets.robot import thesis_robot
from amr_tool.sim.control import ControllerConfig
from amr_tool.sim.log_writer import write_log
from amr_tool.sim.run import ClosedLoop, run_world
from amr_tool.sim.scenarios import circle

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def record():
    robot = thesis_robot()
    config = ControllerConfig()
    return run_world(circle(), robot, ClosedLoop(config, robot), duration_s=2.0, seed=8)


@pytest.fixture(scope="module")
def log_path(record, tmp_path_factory):
    path = tmp_path_factory.mktemp("replay_cli") / "circle.mcap"
    write_log(record, path)
    return path


def _exit_code(argv):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    return exc.value.code


def test_reproducing_log_exits_0_and_writes_the_table(log_path, tmp_path, capsys):
    main(["replay", str(log_path), "-o", str(tmp_path / "out")])
    out = capsys.readouterr().out
    assert "bit for bit over 201 control steps" in out
    report = json.loads((tmp_path / "out" / "replay.json").read_text())
    assert report["reproduced"] is True and report["max_abs_diff_nm"] == 0.0
    assert (tmp_path / "out" / "replay_torques.parquet").exists()


def test_flipped_force_feedback_exits_1(log_path, capsys):
    assert _exit_code(["replay", str(log_path), "--no-ff"]) == 1
    captured = capsys.readouterr()
    assert "first at t = 0.000 s" in captured.out
    assert "does not reproduce" in captured.err


def test_altered_torque_log_exits_1_at_the_altered_instant(record, tmp_path, capsys):
    effort = record.enc_effort_nm.copy()
    effort[150, 0] *= 1.0 + 1e-12  # encoders at the control rate: sample 150 is t = 1.5 s
    path = tmp_path / "altered.mcap"
    write_log(dataclasses.replace(record, enc_effort_nm=effort), path)
    assert _exit_code(["replay", str(path)]) == 1
    assert "first at t = 1.500 s" in capsys.readouterr().out


def test_bad_gains_are_a_usage_error(log_path, capsys):
    assert _exit_code(["replay", str(log_path), "--gains", "k1"]) == 2
    assert _exit_code(["replay", str(log_path), "--gains", "kx=1"]) == 2
    assert "not a controller setting" in capsys.readouterr().err


def test_resimulate_without_changes_reproduces_the_logged_tracking(log_path, record, tmp_path):
    # The simulator is deterministic: the log's own controller re-simulated from the
    # metadata alone gives the logged run again, so both sets of errors must agree exactly.
    out = tmp_path / "same"
    main(["replay", str(log_path), "--resimulate", "-o", str(out)])
    report = json.loads((out / "counterfactual.json").read_text())
    for key in ("rmse_x_m", "rmse_y_m", "max_x_m", "max_y_m", "rmse_position_m"):
        assert report["logged"][key] == report["counterfactual"][key], key
    # and the figure is the record's own (an independent formula: world-frame e_x)
    e_x = record.ref[:, 0] - record.base_position_m[:, 0]
    assert report["logged"]["rmse_x_m"] == pytest.approx(np.sqrt(np.mean(e_x**2)), rel=1e-12)
    assert report["logged"]["rmse_position_m"] == pytest.approx(record.tracking_rmse_m, rel=1e-12)


def test_resimulate_with_other_gains_writes_both_runs(log_path, tmp_path):
    out = tmp_path / "cf"
    main(["replay", str(log_path), "--resimulate", "--controller", "noff", "-o", str(out)])
    report = json.loads((out / "counterfactual.json").read_text())
    assert report["config"]["force_feedback"] is False
    assert report["logged"]["n"] == report["counterfactual"]["n"] == 201
    assert report["logged"]["rmse_x_m"] != report["counterfactual"]["rmse_x_m"]
    assert (out / "counterfactual.mcap").exists()

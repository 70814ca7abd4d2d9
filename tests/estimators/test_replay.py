"""Replay of the controller over simulated logs: exact reproduction, FF flipped, altered torques,
and the EKF in the loop reproduced from the written log by the batch filter."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.mcap_log import read_log
from amr_tool.datasets.robot import thesis_robot
from amr_tool.estimators import ekf, replay
from amr_tool.estimators.inputs import inputs_from_log
from amr_tool.estimators.online_ekf import OnlineEkf
from amr_tool.sim.control import ControllerConfig
from amr_tool.sim.run import simulate
from amr_tool.sim.scenarios import circle

pytestmark = pytest.mark.sim


def _inputs(path):
    return inputs_from_log(read_log(path), None, topics.TopicMap())


@pytest.fixture(scope="module")
def circle_inputs(tmp_path_factory):
    path = tmp_path_factory.mktemp("replay") / "circle.mcap"
    simulate(circle(), thesis_robot(), ControllerConfig(), duration_s=2.5, seed=5, out_path=path)
    return _inputs(path)


def test_replay_reproduces_the_logged_torques_bit_for_bit(circle_inputs):
    result = replay.run(circle_inputs)
    m = result.to_metrics()
    assert m["reproduced"] is True
    assert m["max_abs_diff_nm"] == 0.0
    assert m["first_divergence_t_s"] is None
    assert m["n_steps"] == 251  # 2.5 s at 100 Hz, both ends
    table = result.tables()["torques"]
    np.testing.assert_array_equal(table["replayed_tau1_nm"], table["logged_tau1_nm"])
    assert np.abs(table["logged_tau1_nm"]).max() > 0.1  # not a run of zeros


def test_force_feedback_flipped_diverges_where_the_sensed_loads_first_enter(circle_inputs):
    logged = replay.run(circle_inputs).tables()["torques"]
    # FF enters through the CoM from the vertical mount loads and the dissipative estimate;
    # without FF both are zero. The first instant where the FF model's terms are non-zero:
    ff_terms = logged[["com_x_m", "com_y_m", "q_d1_nm", "q_d2_nm"]].to_numpy()
    first_ff = int(np.argmax(np.any(ff_terms != 0.0, axis=1)))
    result = replay.run(circle_inputs, overrides={"force_feedback": False})
    m = result.to_metrics()
    assert m["reproduced"] is False
    first_t = m["first_divergence_t_s"]
    assert first_t == pytest.approx(logged["t_s"].iloc[first_ff], abs=0.0)
    # the CoM the FF controller sensed at that instant: the chassis' own, about 0 in y
    assert ff_terms[first_ff, 0] != 0.0
    assert m["max_abs_diff_nm"] > 0.1


def test_altered_torque_is_caught_at_its_instant(circle_inputs):
    js = circle_inputs.joint_states
    effort = js.column("effort").copy()
    k = 137  # the encoders run at the control rate: sample k is control instant k
    effort[k, 1] += 1e-9
    columns = {**js.columns, "effort": effort}
    altered = dataclasses.replace(
        circle_inputs, joint_states=dataclasses.replace(js, columns=columns)
    )
    m = replay.run(altered).to_metrics()
    assert m["reproduced"] is False
    assert m["first_divergence_t_s"] == pytest.approx(1.37, abs=1e-12)
    assert m["first_divergence"]["t_ns"] == js.stamp_ns[k]
    assert m["max_abs_diff_nm"] == pytest.approx(1e-9, rel=1e-3)


def test_gain_override_changes_the_commands_and_unknown_keys_are_refused(circle_inputs):
    m = replay.run(circle_inputs, overrides={"k4": 5.0}).to_metrics()
    assert not m["reproduced"] and m["config"]["k4"] == 5.0
    from amr_tool.errors import UsageError

    with pytest.raises(UsageError, match="not a controller setting"):
        replay.run(circle_inputs, overrides={"k9": 1.0})


def test_skipped_without_a_controller_configuration(circle_inputs):
    result = replay.run(dataclasses.replace(circle_inputs, controller=None))
    assert result.skipped is not None and topics.META_CONTROLLER in result.skipped
    other = dataclasses.replace(circle_inputs, controller={"kind": "none"})
    assert replay.run(other).skipped is not None


def test_ekf_in_the_loop_replays_exactly_from_the_batch_filter(tmp_path):
    # The controller saw an online EKF; the batch filter over the written log's encoders and
    # gyro (an independent pass, over files) must give it the same pose at every instant.
    robot = thesis_robot()
    source = OnlineEkf(robot)
    path = tmp_path / "ekf_loop.mcap"
    simulate(
        circle(),
        robot,
        ControllerConfig(),
        duration_s=2.0,
        seed=6,
        out_path=path,
        pose_source=source,
    )
    inputs = _inputs(path)
    assert inputs.run is not None and inputs.run["pose_source"] == "ekf"
    estimate = ekf.run(inputs)
    assert estimate.filter is not None and source.events == len(estimate.filter)
    m = replay.run(inputs, motion=estimate.motion(causal=True), pose="ekf").to_metrics()
    assert m["reproduced"] is True, m
    # and the true pose is not what that controller saw
    truth = replay.run(inputs)
    assert truth.to_metrics()["reproduced"] is False
    assert any("ekf pose" in w for w in truth.warnings)


def test_replay_with_mount_torques_in_the_com_balance(tmp_path):
    # A run whose controller also read the mount torques: the replay must hand them over too.
    path = tmp_path / "torques.mcap"
    config = ControllerConfig(com_from_mount_torques=True)
    simulate(circle(), thesis_robot(), config, duration_s=1.0, seed=7, out_path=path)
    inputs = _inputs(path)
    assert replay.run(inputs).to_metrics()["reproduced"] is True
    # and without them (the forces-only balance) the commands differ
    m = replay.run(inputs, overrides={"com_from_mount_torques": False}).to_metrics()
    assert m["reproduced"] is False

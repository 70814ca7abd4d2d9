"""The benchmark long log (benchmarks/make_long_log.py) is a closed-loop log: the replay runs on
it and the compiled loop reproduces the torques the Python controller (`controller_step`)
wrote, bitwise, while the robot tracks its reference (small errors, torques far from the
motor limit)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import read_log
from amr_tool.datasets.robot import thesis_robot
from amr_tool.datasets.synthetic import SyntheticConfig
from amr_tool.estimators import replay
from amr_tool.estimators.inputs import UNREAD_FIELDS, canonical_topics, inputs_from_log
from amr_tool.sim.replay_inputs import reference_table
from amr_tool.sim.scenarios import Scenario

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "make_long_log.py"


@pytest.fixture(scope="module")
def make_long_log():
    spec = importlib.util.spec_from_file_location("make_long_log_under_test", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    try:
        spec.loader.exec_module(module)
        yield module
    finally:
        del sys.modules[spec.name]


@pytest.fixture(scope="module")
def long_inputs(make_long_log, tmp_path_factory):
    path = tmp_path_factory.mktemp("long") / "long.mcap"
    config = SyntheticConfig(duration_s=45.0, seed=3, speed_mps=0.8)
    make_long_log.write_long_log(path, thesis_robot(), config)
    data = read_log(path, list(canonical_topics()), skip_fields=UNREAD_FIELDS)
    return inputs_from_log(data, None, topics.TopicMap())


def test_the_long_log_replays_bitwise(long_inputs):
    result = replay.run(long_inputs)
    assert result.skipped is None
    m = result.to_metrics()
    assert m["reproduced"] is True and m["max_abs_diff_nm"] == 0.0, m
    assert m["n_steps"] == 4501
    assert m["config"]["force_feedback"] is True and m["config"]["k5"] == "fuzzy"


def test_the_long_log_tracks_its_reference_unsaturated(long_inputs):
    table = replay.run(long_inputs).tables()["torques"]
    assert np.abs(table[["e_x_m", "e_y_m"]].to_numpy()).max() < 1e-4  # m
    assert np.abs(table["e_yaw_rad"]).max() < 1e-4
    tau = table[["logged_tau1_nm", "logged_tau2_nm"]].to_numpy()
    assert 0.2 < np.sqrt(np.mean(tau**2)) < 5.0  # turning and reversing, N m
    assert np.abs(tau).max() < 0.25 * 40.0  # the motor limit is 40 N m
    # force feedback sees no drag (the mounts carry the previous command's push): small Q_D
    assert np.abs(table[["q_d1_nm", "q_d2_nm"]].to_numpy()).max() < 0.5


def test_the_long_logs_reference_is_the_simulators_reference_table(long_inputs):
    # the logged scenario rebuilt by the simulator's own function, at the control instants
    scenario = Scenario.from_dict(long_inputs.scenario)
    ri = replay.replay_inputs(long_inputs)
    steps = np.round((ri.t_ns - ri.t_ns[0]) / 1e6).astype(np.int64)
    want = reference_table(scenario, int(steps[-1]), 0.001)[steps]
    assert np.array_equal(ri.ref.view(np.int64), want.view(np.int64))
    logged = long_inputs.reference
    assert logged is not None
    np.testing.assert_array_equal(logged.column("pose.pose.position.x"), want[:, 0])
    np.testing.assert_array_equal(logged.column("twist.twist.angular.z"), want[:, 4])

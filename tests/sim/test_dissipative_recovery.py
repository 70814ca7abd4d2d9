"""The dissipative estimator on a simulated steady push (analyse as `analyze` does: the EKF's
motion, swivel angles predicted, no ground truth) against the robot file's rolling resistance.
The full matrix (0.25/0.5/1.0 m/s x unloaded/20 kg/35 kg) is benchmarks/dissipative_recovery.py,
its table in docs/ESTIMATORS.md."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import read_log
from amr_tool.datasets.robot import WHEELS, Payload, thesis_robot
from amr_tool.estimators import dissipative, ekf
from amr_tool.estimators.inputs import inputs_from_log
from amr_tool.sim.control import ControllerConfig
from amr_tool.sim.run import simulate
from amr_tool.sim.scenarios import straight

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def pushed(tmp_path_factory: pytest.TempPathFactory) -> dissipative.DissipativeResult:
    """8 s straight at 0.5 m/s with 35 kg at (0, 0.25), the benchmark's seed and ramp."""
    robot = thesis_robot().with_payload(
        Payload(mass_kg=35.0, position_m=(0.0, 0.25), size_m=(0.3, 0.3, 0.2))
    )
    out: Path = tmp_path_factory.mktemp("push") / "push.mcap"
    scen = dataclasses.replace(straight(0.5, 8.0), ramp_s=2.0)
    simulate(scen, robot, ControllerConfig(), duration_s=8.0, seed=5, out_path=out)
    inputs = inputs_from_log(read_log(out), None, topics.TopicMap())
    assert inputs.true_casters is not None  # in the log, and not read:
    blind = dataclasses.replace(inputs, true_casters=None, true_odom=None, true_com=None)
    return dissipative.run(blind, motion=ekf.run(blind).motion())


def _target(c: dissipative.Coefficient) -> float:
    # the robot file's c (drive), c + axle friction / (r_c N) (casters)
    return c.configured_with_axle if "caster" in c.wheel else c.configured


def test_coefficients_within_10_percent_of_the_robot_file(
    pushed: dissipative.DissipativeResult,
) -> None:
    assert pushed.swivel_angles == "exact_model"
    assert len(pushed.coefficients) == len(WHEELS)
    for c in pushed.coefficients:
        assert c.n_windows >= 8, c
        # measured: -1.3 % to +0.9 %
        assert c.mean == pytest.approx(_target(c), rel=0.10), c


def test_95_percent_intervals_cover_the_robot_file(
    pushed: dissipative.DissipativeResult,
) -> None:
    """All six here; over the benchmark's 54, 52 cover (2.7 misses expected at 95 %)."""
    for c in pushed.coefficients:
        assert c.ci_low <= _target(c) <= c.ci_high, c

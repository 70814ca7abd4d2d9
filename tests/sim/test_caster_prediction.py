"""Caster swivel angles predicted without any ground truth (the EKF's motion from the log's
sensors, the initial angle estimated) against the simulator's, on the thesis's section 3.3.3
scenarios: 1a/1b simulated here (shortened), 2c/2d from the reference logs."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import read_log
from amr_tool.datasets.robot import thesis_robot
from amr_tool.estimators import caster, ekf
from amr_tool.estimators.base import AnalysisInputs, Motion
from amr_tool.estimators.inputs import inputs_from_log
from amr_tool.sim.run import simulate
from amr_tool.sim.scenarios import caster_turn

pytestmark = pytest.mark.sim

REFERENCE = Path(__file__).resolve().parents[2] / "datasets" / "reference"
LIMIT_RAD = np.radians(1.0)


def _predicted_rmse_rad(inputs: AnalysisInputs) -> float:
    """RMSE of the exact model over every caster; the truth only scores (its topic is
    removed from what the EKF and the prediction see)."""
    truth = inputs.true_casters
    assert truth is not None
    blind = dataclasses.replace(inputs, true_casters=None, true_odom=None, true_com=None)
    motion = ekf.run(blind).motion()
    predicted = caster.run(blind, motion=motion)
    assert predicted.psi0 in ("rest_prior", "settled")
    scored = caster.run(dataclasses.replace(blind, true_casters=truth), motion=motion)
    assert scored.rmse_all_rad is not None
    return scored.rmse_all_rad["exact"]


PIVOT_TURN = pytest.mark.xfail(
    strict=True,
    raises=AssertionError,
    reason=(
        "the EKF's (and dead reckoning's) yaw rate in the pivot turn about the stopped left "
        "wheel, whose right wheel stutters (docs/ESTIMATORS.md): 1b 1.50 deg, 2d 1.01 deg; on "
        "the true motion the same prediction is 0.06 and 0.10 deg (test_model_on_the_true_"
        "motion_is_exact)"
    ),
)


@pytest.mark.parametrize(
    "icr_m",
    [0.0, pytest.param(0.344, marks=PIVOT_TURN)],
    ids=["1a_turn_s0", "1b_turn_s344"],
)
def test_turn_scenarios_within_1_deg(tmp_path: Path, icr_m: float) -> None:
    """Run-in 1.5 s, stop, then 1.5 s of the 4 s turn (the casters swing and settle)."""
    out = tmp_path / "turn.mcap"
    scen = caster_turn(icr_m, straight_after=False)
    simulate(scen, thesis_robot(), None, duration_s=3.5, seed=0, out_path=out)
    rmse = _predicted_rmse_rad(inputs_from_log(read_log(out), None, topics.TopicMap()))
    assert rmse < LIMIT_RAD, np.degrees(rmse)


@pytest.mark.parametrize(
    "name",
    [
        "caster_straight_after_s0",
        pytest.param("caster_straight_after_s344", marks=PIVOT_TURN),
    ],
)
def test_straight_after_scenarios_within_1_deg(name: str) -> None:
    data = read_log(REFERENCE / f"{name}.mcap")
    rmse = _predicted_rmse_rad(inputs_from_log(data, None, topics.TopicMap()))
    assert rmse < LIMIT_RAD, np.degrees(rmse)


@pytest.mark.parametrize("name", ["caster_straight_after_s0", "caster_straight_after_s344"])
def test_model_on_the_true_motion_is_exact(name: str) -> None:
    """What the misses above are not: the no-slip model from the estimated start, driven by
    the true twist, follows the simulator within 0.3 deg (measured 0.15 and 0.10 deg)."""
    inputs = inputs_from_log(read_log(REFERENCE / f"{name}.mcap"), None, topics.TopicMap())
    odom = inputs.true_odom
    assert odom is not None
    v = np.asarray(odom.column("twist.twist.linear.x"), dtype=float)
    zeros = np.zeros_like(v)
    true_motion = Motion(
        t_ns=odom.stamp_ns,
        x_m=zeros,
        y_m=zeros,
        yaw_rad=zeros,
        v_mps=v,
        omega_radps=np.asarray(odom.column("twist.twist.angular.z"), dtype=float),
    )
    result = caster.run(inputs, motion=true_motion)
    assert result.rmse_all_rad is not None
    assert result.rmse_all_rad["exact"] < np.radians(0.3), np.degrees(result.rmse_all_rad["exact"])

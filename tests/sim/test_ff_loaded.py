"""Force feedback with an off-centre payload, in the physics engine (the thesis's headline case)."""

from __future__ import annotations

import pytest

from amr_tool.datasets.robot import Payload, thesis_robot
from amr_tool.sim import control, scenarios
from amr_tool.sim.run import ClosedLoop, run_world

pytestmark = [pytest.mark.sim, pytest.mark.slow]


def _rmse_m(filter_s: float) -> float:
    robot = thesis_robot().with_payload(
        Payload(mass_kg=20.0, position_m=(0.4, 0.2), size_m=(0.3, 0.3, 0.2))
    )
    config = control.ControllerConfig(force_feedback=True, dissipative_filter_s=filter_s)
    record = run_world(
        scenarios.scenario("circle"), robot, ClosedLoop(config, robot), duration_s=9.0, seed=1
    )
    return record.tracking_rmse_m


def test_dissipative_feedback_tracks_a_loaded_circle() -> None:
    # With pybullet's joint F/T sensors as the mount readouts, the unfiltered loop went
    # unstable (0.42 m RMSE over 14 s, torques banging at the limits) and the 0.2 s low-pass
    # was needed. Those readouts carried a spurious -0.87 m w x v per spinning wheel (see
    # World.mount_wrenches); with Newton-Euler readouts both track (0.4 mm unfiltered over
    # 9 s, measured), so the filter is a noise filter, not what keeps the loop stable.
    assert _rmse_m(0.2) < 0.005
    assert _rmse_m(0.0) < 0.005


def test_force_feedback_starts_from_rest_without_spinning_the_wheels() -> None:
    # Unbounded, tau/r - F_h read a slipping wheel's spin-up as dissipation and asked for more
    # torque: 0.74 m RMSE with this payload (0.57 m unloaded). Bounded by mu N: 0.5 mm.
    robot = thesis_robot().with_payload(
        Payload(mass_kg=20.0, position_m=(0.4, 0.2), size_m=(0.3, 0.3, 0.2))
    )
    config = control.ControllerConfig(force_feedback=True)
    record = run_world(
        scenarios.scenario("stop_and_go"), robot, ClosedLoop(config, robot), duration_s=8.0, seed=1
    )
    assert record.tracking_rmse_m < 0.005

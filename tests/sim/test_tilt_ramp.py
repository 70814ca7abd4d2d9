"""Issue 16 item 4 on the simulator: up a 5 deg ramp (`ramp:5`, no slip there) the EKF's planar
pose, with the wheel speed projected by the IMU's tilt, is within 1 % of the distance driven;
without the projection it overshoots by about 1 - cos(5 deg) of it. The 10 deg ramp is at the
robot's traction limit (the drive wheels slip all the way up): docs/ESTIMATORS.md, "Tilt",
has its figures, which miss the 1 % target because of the slip."""

from __future__ import annotations

import numpy as np
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import read_log
from amr_tool.datasets.robot import thesis_robot
from amr_tool.estimators import ekf
from amr_tool.estimators.ekf_options import EkfOptions
from amr_tool.estimators.inputs import inputs_from_log
from amr_tool.sim.control import ControllerConfig
from amr_tool.sim.extra_outputs import ExtraOutputs
from amr_tool.sim.log_writer import write_log
from amr_tool.sim.run import ClosedLoop, run_world
from amr_tool.sim.scenarios import scenario

pytestmark = pytest.mark.sim

PITCH_DEG = 5.0


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory):
    robot = thesis_robot()
    record = run_world(
        scenario(f"ramp:{PITCH_DEG:g}"), robot, ClosedLoop(ControllerConfig(), robot),
        duration_s=6.0, seed=2,
    )  # fmt: skip
    path = tmp_path_factory.mktemp("ramp") / "ramp.mcap"
    write_log(record, path, extras=ExtraOutputs(imu_orientation=True))
    return inputs_from_log(read_log(path), None, topics.TopicMap())


def _distance_m(inputs) -> float:
    od = inputs.true_odom
    p = np.column_stack([od.column(f"pose.pose.position.{a}") for a in "xyz"])
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))


@pytest.mark.parametrize("source", ["orientation", "accelerometer"])
def test_planar_ate_on_a_5_degree_ramp_is_within_1_percent_of_the_distance(inputs, source) -> None:
    dist = _distance_m(inputs)
    assert dist > 0.5
    # The AHRS's yaw is not fused here: the projection is what is tested, and the simulated
    # AHRS's correlated yaw error (fused as white noise, docs/ESTIMATORS.md "IMU orientation")
    # adds about 1 mm to both runs, more than the 5 deg slope's whole effect.
    tilted = ekf.run(inputs, options=EkfOptions(tilt=source, imu_orientation="off"), threads=1)
    level = ekf.run(inputs, options=EkfOptions(tilt="off", imu_orientation="off"), threads=1)
    assert tilted.to_metrics()["config"]["tilt"]["source"] == source
    ate = {
        name: r.trajectory["smoother"]["ate"]["origin"]["rmse_m"]
        for name, r in (("tilted", tilted), ("level", level))
    }
    assert ate["tilted"] <= 0.01 * dist, ate
    # The level filter integrates the slope's distance: the end overshoots by about
    # (1 - cos 5 deg) = 0.38 % of the distance, the ATE (rmse over a ramped climb) a share
    # of that; the projection removes most of it.
    assert ate["level"] > 0.3 * (1.0 - np.cos(np.radians(PITCH_DEG))) * dist, ate
    assert ate["tilted"] < 0.5 * ate["level"], ate

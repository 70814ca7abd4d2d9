"""The slip-patch scenario: a low-friction floor rectangle under the drive wheels while the
robot accelerates. Its geometry is in the log's scenario record, so where and when the wheels
slipped is recoverable from the log alone; on the patch Coulomb's law bounds the traction."""

from __future__ import annotations

import json

import numpy as np
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import read_log
from amr_tool.datasets.robot import Wheel, thesis_robot
from amr_tool.sim.control import ControllerConfig
from amr_tool.sim.log_writer import write_log
from amr_tool.sim.run import ClosedLoop, run_world
from amr_tool.sim.scenarios import Scenario, circle, scenario

pytestmark = pytest.mark.sim

SLIP_MPS = 0.05  # rim speed minus ground speed at the wheel counted as slip


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory):
    robot = thesis_robot()
    record = run_world(
        scenario("slip_patches"), robot, ClosedLoop(ControllerConfig(), robot),
        duration_s=2.6, seed=2,
    )  # fmt: skip
    path = tmp_path_factory.mktemp("slip") / "slip.mcap"
    write_log(record, path)
    return read_log(path)


def test_patch_geometry_is_in_the_log_and_default_scenarios_keep_their_json(log) -> None:
    logged = Scenario.from_dict(json.loads(log.metadata[topics.META_SCENARIO]["json"]))
    assert logged == scenario("slip_patches")
    assert len(logged.floor_patches) == 1
    assert "floor_patches" not in circle().to_dict()  # unchanged for the scenarios without


def test_slip_happens_on_the_patch_only_and_traction_is_bounded_by_its_friction(log) -> None:
    patch = scenario("slip_patches").floor_patches[0]
    robot = thesis_robot()
    g = robot.geometry
    truth, enc = log.topics[topics.TRUE_ODOM], log.topics[topics.JOINT_STATES]
    np.testing.assert_array_equal(truth.stamp_ns, enc.stamp_ns)  # both at 100 Hz, one clock
    x, y = truth.column("pose.pose.position.x"), truth.column("pose.pose.position.y")
    q = [truth.column(f"pose.pose.orientation.{a}") for a in "xyzw"]
    yaw = 2 * np.arctan2(q[2], q[3])
    v, w = truth.column("twist.twist.linear.x"), truth.column("twist.twist.angular.z")
    on = {}
    for i, (wheel, sign) in enumerate(((Wheel.RIGHT_DRIVE, -1.0), (Wheel.LEFT_DRIVE, 1.0))):
        # the wheel's centre in the map (drive wheels sit on the axle at y = +-c)
        wx = x - sign * g.half_track_m * np.sin(yaw)
        wy = y + sign * g.half_track_m * np.cos(yaw)
        on[wheel] = patch.contains(wx, wy)
        rim = enc.column("velocity")[:, i] * g.drive_wheel_radius_m
        ground = v - sign * w * g.half_track_m
        slip = np.abs(rim - ground) > SLIP_MPS
        slip[0] = False  # the encoders' first velocity is 0 by definition
        assert on[wheel].any() and slip.any()
        assert not slip[~on[wheel]].any(), wheel  # no slip off the patch
        # on the patch once the acceleration asks more than it gives (segment 2 from 2.0 s)
        t = (truth.stamp_ns - truth.stamp_ns[0]) * 1e-9
        accelerating = on[wheel] & (t >= 2.1)
        assert accelerating.sum() >= 40 and slip[accelerating].all(), wheel
        # Coulomb: |traction| <= mu N; sliding, it is mu N (pybullet's one coefficient). The
        # engine's contact readout exceeds mu N by about 1.1 % (its normal force is the
        # spring-damper's, the friction limit the solver's impulse): bounded at 2 %.
        contact = log.topics[topics.contact_wrench_topic(wheel)]
        np.testing.assert_array_equal(contact.stamp_ns, truth.stamp_ns)
        fx, fz = contact.column("wrench.force.x"), contact.column("wrench.force.z")
        ratio = np.abs(fx[on[wheel]]) / fz[on[wheel]]
        assert ratio.max() <= patch.friction * 1.02, wheel
        sliding = np.abs(fx[accelerating]) / fz[accelerating]
        np.testing.assert_allclose(sliding, patch.friction, rtol=0.02)
    # off the patch the same acceleration is carried: the traction exceeds the patch's bound
    contact = log.topics[topics.contact_wrench_topic(Wheel.RIGHT_DRIVE)]
    fx, fz = contact.column("wrench.force.x"), contact.column("wrench.force.z")
    assert (np.abs(fx) / fz)[~on[Wheel.RIGHT_DRIVE]].max() > 2 * patch.friction


def test_a_floor_patch_must_be_a_rectangle_with_positive_friction() -> None:
    from amr_tool.sim.scenarios import FloorPatch

    with pytest.raises(Exception, match="x_min < x_max"):
        FloorPatch(x_min_m=1.0, x_max_m=0.0, y_min_m=0.0, y_max_m=1.0, friction=0.1)
    with pytest.raises(Exception, match="positive"):
        FloorPatch(x_min_m=0.0, x_max_m=1.0, y_min_m=0.0, y_max_m=1.0, friction=0.0)

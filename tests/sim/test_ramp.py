"""The ramp scenario: the floor tilted 10 deg. At rest the floor's forces on the wheels sum to
m g sin and m g cos in base_link; climbing, the chassis's mount forces sum to
m_s (a + g sin(pitch)) along x, pushed by the drive wheels."""

from __future__ import annotations

import json

import numpy as np
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import read_log
from amr_tool.datasets.robot import GRAVITY_MPS2, WHEELS, Wheel, thesis_robot, total_mass_kg
from amr_tool.datasets.synthetic import sprung_body
from amr_tool.sim.control import ControllerConfig
from amr_tool.sim.log_writer import write_log
from amr_tool.sim.run import ClosedLoop, run_world
from amr_tool.sim.scenarios import Scenario, scenario

pytestmark = pytest.mark.sim

PITCH = np.radians(10.0)


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory):
    robot = thesis_robot()
    record = run_world(
        scenario("ramp"), robot, ClosedLoop(ControllerConfig(), robot), duration_s=2.0, seed=2
    )
    path = tmp_path_factory.mktemp("ramp") / "ramp.mcap"
    write_log(record, path)
    return read_log(path)


def _sum(log, axis: str, topic=topics.contact_wrench_topic, wheels=WHEELS) -> np.ndarray:
    return sum(log.topics[topic(w)].column(f"wrench.force.{axis}") for w in wheels)


def test_the_ramp_is_in_the_log_and_the_robot_is_pitched_by_it(log) -> None:
    logged = Scenario.from_dict(json.loads(log.metadata[topics.META_SCENARIO]["json"]))
    assert logged.floor_pitch_rad == pytest.approx(PITCH)
    truth = log.topics[topics.TRUE_ODOM]
    x, y, z, w = (truth.column(f"pose.pose.orientation.{a}") for a in "xyzw")
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
    # nose up, climbing +x: a negative rotation about y; the contacts' unequal sink tilts it
    # by a few hundredths of a degree more or less
    np.testing.assert_allclose(pitch, -PITCH, atol=np.radians(0.1))
    assert np.all(np.diff(truth.column("pose.pose.position.z")[-50:]) > 0)  # it climbs


def test_gravity_along_the_slope_is_carried_by_the_floor_and_pushed_by_the_drive_wheels(
    log,
) -> None:
    robot = thesis_robot()
    g_sin, g_cos = GRAVITY_MPS2 * np.sin(PITCH), GRAVITY_MPS2 * np.cos(PITCH)
    m = total_mass_kg(robot)
    # Held at rest at t = 0 (drive wheels at zero speed): the floor's forces on the wheels
    # are m g sin and m g cos in base_link axes.
    assert _sum(log, "x")[0] == pytest.approx(m * g_sin, rel=0.005)
    assert _sum(log, "z")[0] == pytest.approx(m * g_cos, rel=0.005)
    # Climbing: Newton for the chassis (the sprung mass, on its six mounts, whose readouts
    # are means over each sample period): sum F_x = m_s (a_x + g sin), a_x the window's mean
    # (v's change over it).
    m_s, _ = sprung_body(robot)
    truth = log.topics[topics.TRUE_ODOM]
    t = (truth.stamp_ns - truth.stamp_ns[0]) * 1e-9
    v = truth.column("twist.twist.linear.x")
    window = (t >= 0.75) & (t <= 2.0)
    i0, i1 = np.flatnonzero(window)[[0, -1]]
    a_mean = (v[i1] - v[i0]) / (t[i1] - t[i0])
    assert a_mean > 0.03  # it accelerates up the slope
    mounts = _sum(log, "x", topics.mount_wrench_topic)
    assert mounts[window].mean() == pytest.approx(m_s * (a_mean + g_sin), rel=0.005)
    # The gravity component is in the drive push: the drive wheels' mounts push the chassis
    # with more than m_s (a + g sin); the casters' only hold it back.
    drive = _sum(log, "x", topics.mount_wrench_topic, (Wheel.RIGHT_DRIVE, Wheel.LEFT_DRIVE))
    assert drive[window].mean() > m_s * (a_mean + g_sin)
    assert (mounts - drive)[window].mean() < 0

"""The ramp scenario: the floor tilted 10 deg. Newton's law for the whole robot in base_link's
x: the floor's forces on the wheels sum to m a + m g sin(pitch), and at rest to m g sin and
m g cos; the drive wheels carry the gravity component."""

from __future__ import annotations

import json

import numpy as np
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import read_log
from amr_tool.datasets.robot import GRAVITY_MPS2, WHEELS, Wheel, thesis_robot, total_mass_kg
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


def _sum(log, axis: str, wheels=WHEELS) -> np.ndarray:
    return sum(log.topics[topics.contact_wrench_topic(w)].column(f"wrench.force.{axis}")
               for w in wheels)  # fmt: skip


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


def test_the_floor_carries_gravity_along_the_slope(log) -> None:
    m_g = total_mass_kg(thesis_robot()) * GRAVITY_MPS2
    fx, fz = _sum(log, "x"), _sum(log, "z")
    # held at rest at t = 0 (drive wheels at zero speed): m g sin and m g cos, base axes
    assert fx[0] == pytest.approx(m_g * np.sin(PITCH), rel=0.005)
    assert fz[0] == pytest.approx(m_g * np.cos(PITCH), rel=0.005)
    # climbing: sum F_x - m a_x = m g sin(pitch), a_x the mean over the window (v's change)
    truth = log.topics[topics.TRUE_ODOM]
    t = (truth.stamp_ns - truth.stamp_ns[0]) * 1e-9
    v = truth.column("twist.twist.linear.x")
    window = (t >= 0.75) & (t <= 2.0)
    i0, i1 = np.flatnonzero(window)[[0, -1]]
    a_mean = (v[i1] - v[i0]) / (t[i1] - t[i0])
    assert a_mean > 0.05  # it accelerates up the slope
    m = total_mass_kg(thesis_robot())
    assert fx[window].mean() - m * a_mean == pytest.approx(m_g * np.sin(PITCH), rel=0.01)
    # the gravity component is in the drive push (the casters only resist)
    drive = _sum(log, "x", (Wheel.RIGHT_DRIVE, Wheel.LEFT_DRIVE))
    assert np.all(drive[window] - m * a_mean > m_g * np.sin(PITCH))

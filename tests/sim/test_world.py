"""Physics sanity of the pybullet world, against expectations that do not come from sim/."""

from __future__ import annotations

import numpy as np
import pytest

from amr_tool.datasets.robot import (
    CASTERS,
    GRAVITY_MPS2,
    Payload,
    com_in_base_m,
    mount_position_m,
    rigid_bodies,
    thesis_robot,
    total_mass_kg,
)
from amr_tool.sim.run import run_world
from amr_tool.sim.scenarios import scenario
from amr_tool.sim.world import World

pytestmark = pytest.mark.sim

PLACEMENTS = [None, (0.40, 0.20), (-0.30, -0.15)]


def _robot(at: tuple[float, float] | None):
    robot = thesis_robot()
    if at is None:
        return robot
    return robot.with_payload(Payload(mass_kg=20.0, position_m=at, size_m=(0.3, 0.3, 0.2)))


@pytest.mark.parametrize("at", PLACEMENTS)
def test_static_loads_sum_to_weight_and_locate_the_com(at):
    robot = _robot(at)
    with World(robot) as world:
        world.settle(1.0)
        contacts = world.contacts()
        mounts = world.mount_wrenches()
        positions = world.mount_positions_m
    weight = total_mass_kg(robot) * GRAVITY_MPS2
    # Floor on wheels carries everything.
    assert contacts.force_n[:, 2].sum() == pytest.approx(weight, rel=0.005)
    # Mounts carry everything but the wheel assemblies themselves.
    m = robot.mass
    wheels_kg = 2 * m.drive_wheel_kg + 4 * (m.caster_fork_kg + m.caster_wheel_kg)
    supported = weight - wheels_kg * GRAVITY_MPS2
    assert mounts.force_n[:, 2].sum() == pytest.approx(supported, rel=0.005)

    # Moment balance of the contact forces about o': x_com = sum(F_z x_i) / sum(F_z).
    fz = contacts.force_n[:, 2]
    com_xy = fz @ contacts.point_m[:, :2] / fz.sum()
    truth = com_in_base_m(robot)[:2]  # mass-weighted body positions of the description
    assert np.linalg.norm(com_xy - truth) < 0.005

    # The same from the six mount sensors alone (forces and moments at the mounts): the CoM of
    # what they carry, whose truth is the description without the wheel assemblies.
    f, tq = mounts.force_n, mounts.torque_nm
    moment = np.cross(positions, f).sum(axis=0) + tq.sum(axis=0)
    # Moment of the carried weight W at (x, y): (y W, -x W, 0) with W = sum f_z.
    w = f[:, 2].sum()
    com_mount = np.array([-moment[1] / w, moment[0] / w])
    total = total_mass_kg(robot)
    carried_truth = (total * com_in_base_m(robot)[:2] - _wheel_moment_xy(robot)) / (
        total - wheels_kg
    )
    assert np.linalg.norm(com_mount - carried_truth) < 0.005


def _wheel_moment_xy(robot) -> np.ndarray:
    return sum(
        (
            mass * pos[:2]
            for name, mass, pos in rigid_bodies(robot)
            if name not in ("chassis", "payload")
        ),
        start=np.zeros(2),
    )


def test_true_com_matches_the_description():
    robot = _robot((0.40, 0.20))
    with World(robot) as world:
        world.settle(0.3)
        com = world.com_in_base_m()
    np.testing.assert_allclose(com, com_in_base_m(robot), atol=2e-3)


def test_true_com_is_read_on_the_base_pose_s_physics_step():
    """Rolling at 2 m/s the links move 2 mm a step: link states one step behind the base put
    the CoM v dt (non-base mass / total) = 0.65 mm behind (20 kg payload link)."""
    robot = _robot((0.40, 0.20))
    with World(robot) as world:
        world.settle(0.3)
        world.step_velocity(np.full(2, 2.0 / robot.geometry.drive_wheel_radius_m), 1500)
        assert world.base_state().linear_velocity_mps[0] == pytest.approx(2.0, abs=0.01)
        com = world.com_in_base_m()
    np.testing.assert_allclose(com, com_in_base_m(robot), atol=5e-5)


def test_no_creep_at_rest_with_zero_command():
    with World(_robot((0.40, 0.20))) as world:
        world.settle(0.5)
        start = world.base_state().position_m
        world.step(np.zeros(2), 10_000)
        moved = np.linalg.norm(world.base_state().position_m[:2] - start[:2])
    assert moved < 1e-3


def test_two_worlds_in_one_process_are_independent():
    with World(thesis_robot()) as a, World(thesis_robot()) as b:
        a.settle(0.2)
        b.settle(0.2)
        a.step(np.array([5.0, 5.0]), 500)
        assert a.base_state().position_m[0] > 0.01
        assert abs(b.base_state().position_m[0]) < 1e-4


def _no_slip_caster_angles(robot, twist_xyw: np.ndarray) -> np.ndarray:
    """Exact steady swivel angle of each caster (docs/PHYSICS_NOTES.md, "Caster kinematics"):
    the wheel rolls perpendicular to the line from the ICR to its contact point. With
    h = (cos psi, sin psi) the rolling direction and C = P - e h the contact,
    h . (P - ICR) = e; pick the root that rolls forward.
    """
    vx, vy, w = twist_xyw
    icr = np.array([-vy / w, vx / w])
    e = robot.geometry.caster_trail_m
    out = []
    for wheel in CASTERS:
        d = mount_position_m(robot, wheel)[:2] - icr
        delta = np.arctan2(d[1], d[0])
        best = None
        for psi in (
            delta + np.arccos(e / np.linalg.norm(d)),
            delta - np.arccos(e / np.linalg.norm(d)),
        ):
            h = np.array([np.cos(psi), np.sin(psi)])
            c = d - e * h
            v_contact = w * np.array([-c[1], c[0]])
            if h @ v_contact > 0:
                best = psi
        out.append(best)
    return np.array(out)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


@pytest.fixture(scope="module")
def straight_after_runs():
    robot = thesis_robot()
    return {
        name: run_world(scenario(name), robot, None, duration_s=9.5, seed=3)
        for name in ("caster_straight_after_s0", "caster_straight_after_s344")
    }


@pytest.mark.slow
@pytest.mark.parametrize("name", ["caster_straight_after_s0", "caster_straight_after_s344"])
def test_casters_settle_at_the_exact_no_slip_angle_in_steady_turning(straight_after_runs, name):
    rec = straight_after_runs[name]
    robot = rec.robot
    # The turn holds from 2 s to 6 s; its last 1.5 s are steady.
    window = (rec.gt_t_s > 4.5) & (rec.gt_t_s < 6.0)
    twist = np.array(
        [
            rec.gt_linear_velocity_mps[window, 0].mean(),
            rec.gt_linear_velocity_mps[window, 1].mean(),
            rec.gt_angular_velocity_radps[window, 2].mean(),
        ]
    )
    expected = _no_slip_caster_angles(robot, twist)
    measured = np.angle(np.exp(1j * rec.gt_swivel_rad[window]).mean(axis=0))
    err_deg = np.degrees(np.abs(_wrap(measured - expected)))
    assert np.all(err_deg < 3.0), err_deg


@pytest.mark.slow
@pytest.mark.parametrize("name", ["caster_straight_after_s0", "caster_straight_after_s344"])
def test_straight_driving_returns_casters_to_neutral(straight_after_runs, name):
    rec = straight_after_runs[name]
    e = rec.robot.geometry.caster_trail_m
    start = 6.5  # the straight segment
    on = rec.gt_t_s >= start
    xy = rec.gt_position_m[on, :2]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    psi = rec.gt_swivel_rad[on]
    psi0 = psi[0]
    expected = 2 * np.arctan(np.tan(psi0 / 2) * np.exp(-s[:, None] / e))
    err_deg = np.degrees(np.abs(_wrap(psi - expected)))
    assert np.all(np.abs(np.degrees(_wrap(psi[-1]))) < 0.5)
    # Measured (docs/SIMULATOR.md): worst 0.12 deg, in the first 30 mm where the wheels break
    # away from standstill; RMS over the segment at most 0.04 deg.
    assert err_deg.max() < 2.0, err_deg.max(axis=0)
    assert np.sqrt(np.mean(err_deg**2, axis=0)).max() < 0.5


def test_reversing_flips_the_trailing_casters_by_half_a_turn():
    from amr_tool.sim.scenarios import Scenario, Segment

    flip = Scenario(
        name="flip",
        description="forward, stop, back",
        open_loop=True,
        ramp_s=0.3,
        segments=(
            Segment(duration_s=1.0, speed_mps=0.3, yaw_rate_radps=0.0),
            Segment(duration_s=0.5, speed_mps=0.0, yaw_rate_radps=0.0),
            Segment(duration_s=2.5, speed_mps=-0.3, yaw_rate_radps=0.0),
        ),
    )
    rec = run_world(flip, thesis_robot(), None, duration_s=4.0, seed=0)
    before = rec.gt_swivel_rad[np.searchsorted(rec.gt_t_s, 1.4)]
    after = rec.gt_swivel_rad[-1]
    assert np.all(np.degrees(np.abs(_wrap(before))) < 1.0)
    # Trailing again, now behind the new direction of travel: psi = +-180 deg.
    assert np.all(np.degrees(np.abs(_wrap(after - np.pi))) < 2.0)


@pytest.mark.slow
@pytest.mark.parametrize("speed_mps", [0.5, 1.0, 2.0])
def test_mount_loads_sum_to_the_carried_weight_while_rolling_straight(speed_mps):
    """Steady straight rolling: nothing accelerates vertically, so the six mounts' vertical
    readouts (10 ms Newton-Euler means) carry the weight of everything but the wheel
    assemblies. pybullet's joint sensors read 57.97 / 46.12 / 27.67 of 60 kg here (their
    velocity-product error grows with the wheel spin, docs/SIMULATOR.md)."""
    robot = thesis_robot()
    g = robot.geometry
    m = robot.mass
    wheels_kg = 2 * m.drive_wheel_kg + 4 * (m.caster_fork_kg + m.caster_wheel_kg)
    carried_n = (total_mass_kg(robot) - wheels_kg) * GRAVITY_MPS2
    ramp_s, hold_s, period = 2.5, 0.8, 10  # raised cosine: peak 1.26 m/s^2 at 2 m/s
    fz_sums = []
    with World(robot) as world:
        world.settle(0.5)
        world.mount_wrenches()
        world.start_mount_window()
        n_periods = round((ramp_s + hold_s) / (period * world.time_step_s))
        for i in range(n_periods):
            t = i * period * world.time_step_s
            v = speed_mps * (0.5 - 0.5 * np.cos(np.pi * min(t / ramp_s, 1.0)))
            world.step_velocity(np.full(2, v / g.drive_wheel_radius_m), period)
            loads = world.mount_wrenches()
            world.start_mount_window()
            if t >= ramp_s + 0.5 * hold_s:
                fz_sums.append(loads.force_n[:, 2].sum())
        travelled = world.base_state().position_m[0]
    assert travelled > 0.5 * speed_mps * ramp_s  # it rolled (no slip-out at the ramp)
    assert np.mean(fz_sums) == pytest.approx(carried_n, rel=0.005)

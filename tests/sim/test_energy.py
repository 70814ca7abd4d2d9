"""Energy and dissipation of the world against the robot description's losses, in closed form.

The references come from the description alone: the floor loads of a rigid body on six
vertical springs (the contact stiffnesses at the wheels' contact points), rolling resistance
c N per wheel, axle friction torque / radius, and the coasting mass m + sum I_spin / r^2.
"""

from __future__ import annotations

import numpy as np
import pytest

from amr_tool.datasets.robot import (
    CASTERS,
    GRAVITY_MPS2,
    WHEELS,
    Payload,
    Robot,
    com_in_base_m,
    mount_position_m,
    thesis_robot,
    total_mass_kg,
)
from amr_tool.sim.loss_budget import coasting_mass_kg, frictionless, losses_n
from amr_tool.sim.world import World, WorldConfig

pytestmark = pytest.mark.sim

PERIOD = 10  # steps per sample / control period
PAYLOADS = [
    None,
    Payload(mass_kg=20.0, position_m=(0.2, 0.15), size_m=(0.3, 0.3, 0.2)),
    Payload(mass_kg=35.0, position_m=(0.0, 0.25), size_m=(0.3, 0.3, 0.2)),
]


def _robot(payload: Payload | None) -> Robot:
    robot = thesis_robot()
    return robot if payload is None else robot.with_payload(payload)


def _contact_xy_m(robot: Robot, swivel_rad: float = 0.0) -> np.ndarray:
    """Wheel contact points (6, 2) in base_link: below the axle centres; a caster's axle trails
    caster_trail_m behind its pivot at psi = 0 (rotated by psi)."""
    e = robot.geometry.caster_trail_m
    xy = np.array([mount_position_m(robot, w)[:2] for w in WHEELS])
    xy[2:] -= e * np.array([np.cos(swivel_rad), np.sin(swivel_rad)])
    return xy


def _spring_loads_n(robot: Robot, swivel_rad: float = 0.0) -> np.ndarray:
    """Floor loads (6,) of the robot as one rigid body on six vertical springs of the contact
    stiffnesses: N_i = k_i (h + p x_i + q y_i), with sum N = m g and its moments at the CoM."""
    k = np.array(
        [robot.drive_contact.stiffness_n_per_m] * 2 + [robot.caster_contact.stiffness_n_per_m] * 4
    )
    a = np.column_stack([np.ones(6), _contact_xy_m(robot, swivel_rad)])
    weight = total_mass_kg(robot) * GRAVITY_MPS2
    com = com_in_base_m(robot)[:2]
    coeffs = np.linalg.solve((a * k[:, None]).T @ a, weight * np.array([1.0, com[0], com[1]]))
    return np.asarray(k * (a @ coeffs))


@pytest.mark.parametrize("payload", PAYLOADS)
def test_static_loads_are_those_of_a_rigid_body_on_the_contact_springs(payload):
    """The six loads are determinate: one point per wheel, each the spring its description
    gives (measured: within 0.11 N of the closed form)."""
    robot = _robot(payload)
    with World(robot) as world:
        world.settle(1.0)
        contacts = world.contacts()
    expected = _spring_loads_n(robot)
    assert np.all(contacts.n_points == 1)
    assert np.max(np.abs(contacts.force_n[:, 2] - expected)) < 0.005 * expected.max()


@pytest.mark.parametrize("speed_mps", [0.5, 1.0, -0.5])
def test_coasting_decelerates_by_the_configured_losses_and_never_speeds_up(speed_mps):
    """Zero torque from speed: rolling resistance and axle friction oppose the motion (also
    backwards, casters trailing at psi = pi), at the configured rate, and nothing pushes."""
    robot = _robot(None)
    swivel = 0.0 if speed_mps > 0 else np.pi
    config = WorldConfig(start_swivel_rad=(swivel,) * 4)
    with World(robot, config) as world:
        world.settle(0.5)
        world.launch(speed_mps)
        speed = []
        for _ in range(round(1.5 * abs(speed_mps) / 0.154 / (PERIOD * 1e-3))):
            speed.append(world.base_state().linear_velocity_mps[0])
            world.step(np.zeros(2), PERIOD)
    v = np.abs(speed)
    per_s = 100
    assert np.max(v[per_s:] - v[:-per_s]) < 1e-3  # never rises by 1 mm/s over 1 s
    t = np.arange(v.size) * PERIOD * 1e-3
    moving = v > 0.05 * abs(speed_mps)
    decel = -np.polyfit(t[moving], v[moving], 1)[0]
    expected = losses_n(robot, _spring_loads_n(robot, swivel)) / coasting_mass_kg(robot)
    assert decel == pytest.approx(expected, rel=0.10)
    assert v[-1] < 1e-3  # and it stops


@pytest.mark.parametrize("speed_mps", [0.5, 1.0])
def test_frictionless_rolling_keeps_its_kinetic_energy(speed_mps):
    """No rolling resistance and no bearing friction: rolling without slip, the lateral
    friction does no work, so the kinetic energy stays (the compliant contacts must not feed
    it; with cylinders they did, docs/SIMULATOR.md)."""
    robot = frictionless(_robot(None))
    with World(robot) as world:
        world.settle(0.5)
        world.launch(speed_mps)
        kinetic = [world.energy_j()[0]]
        for _ in range(10):
            world.step(np.zeros(2), 1000)
            kinetic.append(world.energy_j()[0])
    expected = 0.5 * coasting_mass_kg(robot) * speed_mps**2
    assert kinetic[0] == pytest.approx(expected, rel=0.01)
    assert np.max(np.abs(np.array(kinetic) / kinetic[0] - 1)) < 0.01


def _steady_push(robot: Robot, speed_mps: float) -> tuple[float, np.ndarray, np.ndarray]:
    """Straight at `speed_mps` under a PI wheel-speed loop in torque mode (100 Hz): 2 s raised
    cosine ramp, 2 s hold; the mean push sum(tau) / r over the last second, and the contact
    points' distances from the wheels' mid-planes (n, 6) in base_link."""
    g = robot.geometry
    kp, ki = 4.0, 40.0
    dt = PERIOD * 1e-3
    integral, pushes, planes = np.zeros(2), [], []
    with World(robot) as world:
        world.settle(0.5)
        for i in range(round(4.0 / dt)):
            t = i * dt
            v = speed_mps * (0.5 - 0.5 * np.cos(np.pi * min(t / 2.0, 1.0)))
            err = v / g.drive_wheel_radius_m - world.joints().drive_velocity_radps
            integral += ki * err * dt
            tau = integral + kp * err
            world.step(tau, PERIOD)
            if t >= 3.0:
                pushes.append(tau.sum() / g.drive_wheel_radius_m)
                planes.append(_mid_plane_offsets_m(world))
        speed = world.base_state().linear_velocity_mps[0]
    assert speed == pytest.approx(speed_mps, abs=0.005)
    return float(np.mean(pushes)), np.array(planes), np.array(speed)


def _mid_plane_offsets_m(world: World) -> np.ndarray:
    """Contact points' distance from each wheel's mid-plane (6,): drive wheels from y of the
    axle centre; casters from the vertical plane through the caster axle centre across the
    axle, swivelled by psi (base_link)."""
    robot = world.robot
    contacts = world.contacts()
    psi = world.joints().swivel_rad
    out = np.empty(6)
    out[:2] = contacts.point_m[:2, 1] - world.mount_positions_m[:2, 1]
    e = robot.geometry.caster_trail_m
    for k, wheel in enumerate(CASTERS):
        u = np.array([np.cos(psi[k]), np.sin(psi[k])])
        centre = mount_position_m(robot, wheel)[:2] - e * u
        out[2 + k] = (contacts.point_m[2 + k, :2] - centre) @ np.array([-u[1], u[0]])
    return out


@pytest.mark.slow
@pytest.mark.parametrize("payload", PAYLOADS)
def test_steady_push_pays_the_configured_losses_and_contacts_sit_on_the_mid_planes(payload):
    """Rolling straight at constant speed, the drive push sum(tau) / r equals the configured
    losses for the loads of the rigid body on its contact springs (10 %), at 0.25, 0.5 and
    1 m/s; every contact stays within 1 mm of its wheel's mid-plane (the payload rolls the
    chassis by about 1 mrad)."""
    robot = _robot(payload)
    budget = losses_n(robot, _spring_loads_n(robot))
    for speed_mps in (0.25, 0.5, 1.0):
        push, planes, _ = _steady_push(robot, speed_mps)
        assert push == pytest.approx(budget, rel=0.10), speed_mps
        assert np.max(np.abs(planes)) < 1e-3


@pytest.mark.parametrize("payload", [None, PAYLOADS[2]])
def test_velocity_servo_pays_the_configured_losses(payload):
    """Open loop the drive wheels are pybullet's velocity servo (their rolling resistance an
    explicit torque, `World.step_velocity`): its mean torque pushes the same budget."""
    robot = _robot(payload)
    r = robot.geometry.drive_wheel_radius_m
    with World(robot) as world:
        world.settle(0.5)
        for i in range(300):
            v = 0.5 * (0.5 - 0.5 * np.cos(np.pi * min(i / 200, 1.0)))
            world.step_velocity(np.full(2, v / r), PERIOD)
            world.mean_servo_torque_nm()
        torques = []
        for _ in range(100):
            world.step_velocity(np.full(2, 0.5 / r), PERIOD)
            torques.append(world.mean_servo_torque_nm())
    push = float(np.sum(np.mean(torques, axis=0))) / r
    assert push == pytest.approx(losses_n(robot, _spring_loads_n(robot)), rel=0.10)


def test_contacts_sit_on_the_mid_planes_at_rest_with_an_off_centre_payload():
    robot = _robot(PAYLOADS[2])
    with World(robot) as world:
        world.settle(1.0)
        roll = 2 * world.base_state().quat_xyzw[0]
        offsets = _mid_plane_offsets_m(world)
    assert abs(roll) > 5e-4  # the chassis does roll
    assert np.max(np.abs(offsets)) < 1e-3

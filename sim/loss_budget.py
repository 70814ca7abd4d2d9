"""The losses a robot description configures, in closed form: the reference the simulator's
energy budget is checked against (tests/sim/test_energy.py, benchmarks/physics_budget.py).

Straight-line rolling: each wheel's rolling resistance c N at the floor plus its axle friction
torque over its radius; the mass a straight coast decelerates includes the wheels' spin
inertias reflected to the floor (I / r^2).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from amr_tool.datasets.robot import Robot, total_mass_kg


def losses_n(robot: Robot, normal_n: np.ndarray) -> float:
    """Configured straight-line losses as a force at the ground, N: c N per wheel plus each
    wheel's axle friction torque over its radius. normal_n : (6,) `Wheel` order."""
    d, c, g = robot.drive_contact, robot.caster_contact, robot.geometry
    return float(
        d.rolling_resistance * normal_n[:2].sum()
        + 2 * d.axle_friction_nm / g.drive_wheel_radius_m
        + c.rolling_resistance * normal_n[2:].sum()
        + 4 * c.axle_friction_nm / g.caster_wheel_radius_m
    )


def coasting_mass_kg(robot: Robot) -> float:
    """Mass a straight coast-down decelerates: m + sum I_spin / r^2 over the wheels."""
    m, g = robot.mass, robot.geometry
    return (
        total_mass_kg(robot)
        + 2 * m.drive_wheel_inertia_kgm2[1] / g.drive_wheel_radius_m**2
        + 4 * m.caster_wheel_inertia_kgm2[1] / g.caster_wheel_radius_m**2
    )


def frictionless(robot: Robot) -> Robot:
    """`robot` without rolling resistance or bearing friction."""
    return dataclasses.replace(
        robot,
        drive_contact=dataclasses.replace(
            robot.drive_contact, rolling_resistance=0.0, axle_friction_nm=0.0
        ),
        caster_contact=dataclasses.replace(
            robot.caster_contact,
            rolling_resistance=0.0,
            axle_friction_nm=0.0,
            swivel_friction_nm=0.0,
        ),
    )

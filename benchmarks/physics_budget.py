"""Energy and dissipation of the simulated robot against the losses its description configures.

    .venv/bin/python benchmarks/physics_budget.py [--robot FILE] [--only coast,free,push,plane]

Everything is measured on `World` built from the robot description, 1 ms step:

- coast: zero torque from 0.5 and 1.0 m/s straight. Speed at 1 s intervals, the largest rise
  over any 1 s, and the mean deceleration against the configured losses / mass: rolling
  resistance c x N per wheel (N the floor's normal force from the contacts) plus the axle
  friction torques / wheel radius, over the mass with the wheels' spin inertias reflected
  (m + sum I / r^2).
- free: the same with every bearing friction and rolling resistance zero (lateral friction
  kept: rolling without slip it does no work): kinetic and total energy over 10 s.
- push: steady straight runs at 0.25, 0.5 and 1.0 m/s under a PI wheel-speed controller in
  torque mode, unloaded and with 20 kg at (0.2, 0.15) and 35 kg at (0, 0.25): the drive push
  sum(tau) / r against the same budget over the last 2 s.
- plane: the floor contacts' distance from each wheel's mid-plane at rest with 35 kg at
  (0, 0.25) (the chassis rolls) and while pushing at 1 m/s.

Targets (issue 17): coast-down never rises > 1 mm/s over any 1 s; mean deceleration within
10 % of the configured value; frictionless kinetic energy within 1 % over 10 s; push within
10 % of the budget; contacts within 1 mm of the mid-planes.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from amr_tool.datasets.robot import (
    CASTERS,
    Payload,
    Robot,
    load_robot,
    mount_position_m,
    thesis_robot,
)
from amr_tool.sim.loss_budget import coasting_mass_kg, frictionless, losses_n
from amr_tool.sim.urdf import caster_axle_in_pivot_m
from amr_tool.sim.world import World

PERIOD = 10  # physics steps per control period / sample (100 Hz at 1 ms)
PAYLOADS: list[tuple[str, Payload | None]] = [
    ("unloaded", None),
    ("20 kg at (0.2, 0.15)", Payload(mass_kg=20.0, position_m=(0.2, 0.15), size_m=(0.3, 0.3, 0.2))),
    ("35 kg at (0, 0.25)", Payload(mass_kg=35.0, position_m=(0.0, 0.25), size_m=(0.3, 0.3, 0.2))),
]


def coast(robot: Robot, speed_mps: float, duration_s: float = 10.0) -> dict[str, object]:
    """Zero torque from `speed_mps`: speeds every 10 ms, energies, mean normal loads."""
    with World(robot) as world:
        world.settle(0.5)
        world.launch(speed_mps)
        n = round(duration_s / (PERIOD * world.time_step_s))
        speed, kinetic, total, normal = [], [], [], []
        for i in range(n + 1):
            speed.append(world.base_state().linear_velocity_mps[0])
            k, p = world.energy_j()
            kinetic.append(k)
            total.append(k + p)
            if i % 10 == 0:
                normal.append(world.contacts().force_n[:, 2])
            if i < n:
                world.step(np.zeros(2), PERIOD)
    v = np.array(speed)
    moving = v > 0.05 * speed_mps  # the mean deceleration while it rolls
    t = np.arange(v.size) * PERIOD * 1e-3
    decel = -np.polyfit(t[moving], v[moving], 1)[0]
    per_s = round(1.0 / (PERIOD * 1e-3))
    return {
        "speed": v,
        "rise_mps": float(np.max(v[per_s:] - v[:-per_s])),
        "decel": float(decel),
        "expected": losses_n(robot, np.mean(normal, axis=0)) / coasting_mass_kg(robot),
        "kinetic": np.array(kinetic),
        "total": np.array(total),
    }


def push(robot: Robot, speed_mps: float) -> dict[str, float]:
    """Straight at `speed_mps` under a PI wheel-speed loop (torque mode, 100 Hz): 2 s raised
    cosine ramp, 3 s hold; means over the last 2 s."""
    g = robot.geometry
    kp, ki = 4.0, 40.0  # N m per rad/s, N m per rad: ~10 rad/s on ~0.4 kg m^2 per wheel
    ramp_s, total_s, window_s = 2.0, 5.0, 2.0
    plane_err = []
    with World(robot) as world:
        world.settle(0.5)
        world.mount_wrenches()
        integral = np.zeros(2)
        tau_sum, normal_sum, count = np.zeros(2), np.zeros(6), 0
        n = round(total_s / (PERIOD * world.time_step_s))
        for i in range(n):
            t = i * PERIOD * world.time_step_s
            v = speed_mps * (0.5 - 0.5 * np.cos(np.pi * min(t / ramp_s, 1.0)))
            err = v / g.drive_wheel_radius_m - world.joints().drive_velocity_radps
            integral += ki * err * PERIOD * world.time_step_s
            tau = integral + kp * err
            if t >= total_s - window_s:
                world.start_mount_window()
            world.step(tau, PERIOD)
            if t >= total_s - window_s:
                world.mount_wrenches()
                tau_sum += tau
                normal_sum += world.contacts().force_n[:, 2]
                plane_err.append(mid_plane_offsets_m(world))
                count += 1
    push_n = float(tau_sum.sum() / count / g.drive_wheel_radius_m)
    budget_n = losses_n(robot, normal_sum / count)
    return {
        "push": push_n,
        "budget": budget_n,
        "plane": float(np.max(np.abs(plane_err))),
    }


def mid_plane_offsets_m(world: World) -> np.ndarray:
    """Each wheel's floor contact point off the wheel's mid-plane, m, (6,) `Wheel` order:
    drive wheels against y = the axle centre's y, casters against the plane through the
    caster wheel's centre across its axle (swivelled by psi), in base_link."""
    robot = world.robot
    contacts = world.contacts()
    psi = world.joints().swivel_rad
    out = np.empty(6)
    out[:2] = contacts.point_m[:2, 1] - world.mount_positions_m[:2, 1]
    axle = caster_axle_in_pivot_m(robot)
    for k, wheel in enumerate(CASTERS):
        c, s = np.cos(psi[k]), np.sin(psi[k])
        centre = mount_position_m(robot, wheel) + np.array(
            [c * axle[0] - s * axle[1], s * axle[0] + c * axle[1], axle[2]]
        )
        out[2 + k] = (contacts.point_m[2 + k] - centre) @ np.array([-s, c, 0.0])
    return out


def at_rest_plane_m(robot: Robot) -> float:
    with World(robot) as world:
        world.settle(1.0)
        roll = 2 * world.base_state().quat_xyzw[0]
        offsets = mid_plane_offsets_m(world)
    print(f"  at rest: chassis roll {roll * 1e3:+.2f} mrad; contacts off the mid-planes (mm)")
    print("   ", " ".join(f"{x * 1e3:+.3f}" for x in offsets))
    return float(np.max(np.abs(offsets)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", type=Path, default=None)
    parser.add_argument("--only", default="coast,free,push,plane")
    args = parser.parse_args()
    robot = thesis_robot() if args.robot is None else load_robot(args.robot)
    parts = set(args.only.split(","))
    rows: list[tuple[str, str, str, bool]] = []
    t0 = time.perf_counter()

    if "coast" in parts:
        print("(a) coast-down, zero torque")
        for v0 in (0.5, 1.0):
            r = coast(robot, v0)
            v = r["speed"]
            assert isinstance(v, np.ndarray)
            print(
                f"  from {v0} m/s, speed at 1 s intervals:", " ".join(f"{x:.4f}" for x in v[::100])
            )
            rise, decel, expected = r["rise_mps"], r["decel"], r["expected"]
            assert isinstance(rise, float) and isinstance(decel, float)
            assert isinstance(expected, float)
            print(
                f"  largest rise over 1 s {rise * 1e3:+.3f} mm/s; mean deceleration "
                f"{decel:.4f} m/s^2 against configured {expected:.4f} "
                f"({100 * (decel / expected - 1):+.2f} %)"
            )
            rows.append(
                (f"coast {v0} m/s: rise over 1 s", f"{rise * 1e3:+.3f} mm/s", "<= 1", rise <= 1e-3)
            )
            rows.append(
                (
                    f"coast {v0} m/s: deceleration / configured",
                    f"{decel / expected:.4f}",
                    "1 +- 0.10",
                    abs(decel / expected - 1) <= 0.1,
                )
            )

    if "free" in parts:
        print("(b) frictionless coast (no rolling resistance, no bearing friction)")
        for v0 in (0.5, 1.0):
            r = coast(frictionless(robot), v0)
            k, e = r["kinetic"], r["total"]
            assert isinstance(k, np.ndarray) and isinstance(e, np.ndarray)
            dk = float(np.max(np.abs(k / k[0] - 1)))
            de = float(np.max(np.abs(e - e[0])) / k[0])
            v = r["speed"]
            assert isinstance(v, np.ndarray)
            print(
                f"  from {v0} m/s, speed at 1 s intervals:", " ".join(f"{x:.4f}" for x in v[::100])
            )
            print(
                f"  kinetic energy {k[0]:.3f} -> {k[-1]:.3f} J, largest change {100 * dk:.4f} %; "
                f"kinetic + potential {100 * de:.4f} % of the kinetic"
            )
            rows.append(
                (f"free {v0} m/s: |KE change| over 10 s", f"{100 * dk:.4f} %", "<= 1 %", dk <= 0.01)
            )

    if "push" in parts:
        print("(c) steady push, PI wheel speed, torque mode; means over the last 2 s")
        for label, payload in PAYLOADS:
            loaded = robot if payload is None else robot.with_payload(payload)
            for v in (0.25, 0.5, 1.0):
                r = push(loaded, v)
                ratio = r["push"] / r["budget"]
                print(
                    f"  {label:22s} {v:4.2f} m/s: push {r['push']:6.2f} N, budget "
                    f"{r['budget']:6.2f} N ({100 * (ratio - 1):+.2f} %), contacts off "
                    f"mid-planes <= {r['plane'] * 1e3:.3f} mm"
                )
                rows.append(
                    (
                        f"push {label}, {v} m/s: push / budget",
                        f"{ratio:.4f}",
                        "1 +- 0.10",
                        abs(ratio - 1) <= 0.1,
                    )
                )
                if v == 1.0:
                    rows.append(
                        (
                            f"push {label}, {v} m/s: contact off mid-plane",
                            f"{r['plane'] * 1e3:.3f} mm",
                            "<= 1 mm",
                            r["plane"] <= 1e-3,
                        )
                    )

    if "plane" in parts:
        print("(d) contacts and mid-planes at rest, 35 kg at (0, 0.25)")
        worst = at_rest_plane_m(robot.with_payload(PAYLOADS[2][1]))  # type: ignore[arg-type]
        rows.append(
            (
                "at rest 35 kg at (0, 0.25): contact off mid-plane",
                f"{worst * 1e3:.3f} mm",
                "<= 1 mm",
                worst <= 1e-3,
            )
        )

    print("\n| check | measured | target | met |\n|---|---|---|---|")
    for name, measured, target, ok in rows:
        print(f"| {name} | {measured} | {target} | {'yes' if ok else 'NO'} |")
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()

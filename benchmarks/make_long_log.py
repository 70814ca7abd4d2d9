"""Long benchmark logs in seconds: every topic a simulated log has, at the robot's default rates.

    .venv/bin/python benchmarks/make_long_log.py -o /tmp/long60.mcap --minutes 60

The motion and the sensor topics come from `datasets/synthetic.py` (a figure-eight twist
profile integrated exactly; encoders, IMU, six mount wrenches, ground truth, reference, CoM).
This script adds what a simulated log has on top, so the reader decodes the same message
layouts and every estimator finds its topics:

- /ground_truth/caster_joint_states: the four swivel angles from the exact no-slip caster
  kinematics (psi_dot = (v_P . n(psi)) / e - omega, RK4 at the ground-truth rate on the
  piecewise-linear twist), swivel rates from the same right-hand side;
- /ground_truth/contacts/<wheel>/wrench: the static ground reaction of each wheel (its mount
  load plus its own assembly's weight) at the contact point (on the floor below the mount;
  for a caster `trail_m` behind the pivot along its angle), with its moment about the mount;
- the zero covariance arrays and mount torques a simulated log writes.

What it cannot give: dynamic load transfer, traction forces and a controller, so the replay
estimator is skipped (its metadata says "no controller"). The log is written through
`LogWriter.write_columns`, one topic at a time.
"""

from __future__ import annotations

import argparse
import itertools
import time
from pathlib import Path

import numba
import numpy as np

from amr_tool.datasets import topics
from amr_tool.datasets.robot import (
    CASTERS,
    GRAVITY_MPS2,
    WHEELS,
    Robot,
    mount_positions_m,
    rigid_bodies,
    thesis_robot,
)
from amr_tool.datasets.synthetic import (
    SyntheticConfig,
    TopicColumns,
    make_profile,
    sample_times_s,
    static_mount_loads_n,
    synthetic_topics,
    write_synthetic_log,
)


@numba.njit(cache=True)
def _caster_rk4(
    v: np.ndarray, w: np.ndarray, pivots: np.ndarray, trail_m: float, h_s: float
) -> np.ndarray:
    """Swivel angles (n, k) at every second sample of v, w (2n - 1,), spaced h_s / 2.

    Exact no-slip caster kinematics in base_link (estimators/caster.py's docstring):
    psi_dot = ((v - w p_y) (-sin psi) + w p_x cos psi) / e - w, from psi = 0.
    """
    n = (v.shape[0] + 1) // 2
    k = pivots.shape[0]
    out = np.zeros((n, k))
    for j in range(k):
        px, py = pivots[j, 0], pivots[j, 1]
        psi = 0.0
        for i in range(n - 1):
            a = 2 * i
            k1 = ((v[a] - w[a] * py) * -np.sin(psi) + w[a] * px * np.cos(psi)) / trail_m - w[a]
            p2 = psi + 0.5 * h_s * k1
            vm, wm = v[a + 1], w[a + 1]
            k2 = ((vm - wm * py) * -np.sin(p2) + wm * px * np.cos(p2)) / trail_m - wm
            p3 = psi + 0.5 * h_s * k2
            k3 = ((vm - wm * py) * -np.sin(p3) + wm * px * np.cos(p3)) / trail_m - wm
            p4 = psi + h_s * k3
            ve, we = v[a + 2], w[a + 2]
            k4 = ((ve - we * py) * -np.sin(p4) + we * px * np.cos(p4)) / trail_m - we
            psi += h_s / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            out[i + 1, j] = psi
    return out


def _assembly_mass_kg(robot: Robot) -> np.ndarray:
    """Mass (6,) of each wheel assembly (wheel, fork), Wheel order."""
    masses = np.zeros(len(WHEELS))
    for name, m, _ in rigid_bodies(robot):
        for i, wheel in enumerate(WHEELS):
            if name.startswith(wheel.label):
                masses[i] += m
    return masses


def extra_topics(robot: Robot, config: SyntheticConfig) -> list[TopicColumns]:
    """Caster angles and contact wrenches on the ground-truth stamps (see the module text)."""
    profile = make_profile(config)
    rate = robot.sensors.ground_truth.rate_hz
    t_s = sample_times_s(rate, config.duration_s)
    t_fine = np.arange(2 * len(t_s) - 1) / (2 * rate)
    v = np.interp(t_fine, profile.t_s, profile.v_mps)
    w = np.interp(t_fine, profile.t_s, profile.omega_radps)
    g = robot.geometry
    mounts = mount_positions_m(robot)
    caster_rows = [WHEELS.index(c) for c in CASTERS]
    pivots = np.ascontiguousarray(mounts[caster_rows, :2])
    psi = _caster_rk4(v, w, pivots, g.caster_trail_m, 1.0 / rate)
    vs, ws = v[::2, None], w[::2, None]
    psi_dot = ((vs - ws * pivots[:, 1]) * -np.sin(psi) + ws * pivots[:, 0] * np.cos(psi)) / (
        g.caster_trail_m
    ) - ws
    t_ns = np.round(t_s * 1e9).astype(np.int64) + config.start_ns
    out = [
        TopicColumns(
            topic=topics.TRUE_CASTERS,
            msgtype=topics.JOINT_STATE_TYPE,
            t_ns=t_ns,
            names=topics.SWIVEL_JOINTS,
            columns={"position": psi, "velocity": psi_dot},
        )
    ]
    loads = static_mount_loads_n(robot) + _assembly_mass_kg(robot) * GRAVITY_MPS2
    n = len(t_s)
    for i, wheel in enumerate(WHEELS):
        force = np.zeros((n, 3))
        force[:, 2] = loads[i]
        point = np.tile(mounts[i], (n, 1))
        if wheel.is_caster:
            j = CASTERS.index(wheel)
            point[:, 0] -= g.caster_trail_m * np.cos(psi[:, j])
            point[:, 1] -= g.caster_trail_m * np.sin(psi[:, j])
        point[:, 2] = -g.drive_wheel_radius_m  # the floor, below the axle height of o'
        torque = np.cross(point - mounts[i], force)
        out.append(
            TopicColumns(
                topic=topics.contact_wrench_topic(wheel),
                msgtype=topics.WRENCH_TYPE,
                t_ns=t_ns,
                frame_id=topics.BASE_FRAME,
                columns={
                    **{f"wrench.force.{a}": force[:, k] for k, a in enumerate("xyz")},
                    **{f"wrench.torque.{a}": torque[:, k] for k, a in enumerate("xyz")},
                },
            )
        )
    return out


def _as_simulated(tc: TopicColumns) -> TopicColumns:
    """The columns a simulated log writes and the synthetic one leaves at their defaults."""
    n = len(tc.t_ns)
    cols = dict(tc.columns)
    if tc.msgtype == topics.ODOM_TYPE:
        cols["pose.covariance"] = cols["twist.covariance"] = np.zeros((n, 36))
    elif tc.msgtype == topics.IMU_TYPE:
        cols["angular_velocity_covariance"] = np.zeros((n, 9))
        cols["linear_acceleration_covariance"] = np.zeros((n, 9))
    return TopicColumns(
        topic=tc.topic,
        msgtype=tc.msgtype,
        t_ns=tc.t_ns,
        columns=cols,
        frame_id=tc.frame_id,
        child_frame_id=tc.child_frame_id,
        names=tc.names,
    )


def write_long_log(
    path: Path, robot: Robot, config: SyntheticConfig, *, overwrite: bool = True
) -> dict[str, int]:
    """Write the long log; message counts per topic."""
    stream = (
        _as_simulated(tc)
        for tc in itertools.chain(synthetic_topics(robot, config), extra_topics(robot, config))
    )
    return write_synthetic_log(
        path,
        robot,
        config,
        overwrite=overwrite,
        created_by="benchmarks/make_long_log",
        topic_stream=stream,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", type=Path, required=True)
    parser.add_argument("--minutes", type=float, default=60.0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    t0, cpu0 = time.perf_counter(), time.process_time()
    config = SyntheticConfig(duration_s=args.minutes * 60.0, seed=args.seed, speed_mps=0.8)
    counts = write_long_log(args.output, thesis_robot(), config)
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    print(
        f"wrote {args.output}: {args.minutes:g} min, {sum(counts.values()):,} messages on "
        f"{len(counts)} topics, {args.output.stat().st_size / 1e6:.0f} MB in {wall:.1f} s "
        f"wall ({cpu:.1f} s CPU)"
    )


if __name__ == "__main__":
    main()

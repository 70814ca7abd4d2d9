"""Long benchmark logs in seconds: every topic a closed-loop simulated log has, at the robot's
default rates.

    .venv/bin/python benchmarks/make_long_log.py -o /tmp/long60.mcap --minutes 60

The motion is a closed-loop scenario (`long_scenario`: a figure eight of 1.5 m circles at
0.8 m/s, one lap a lobe, for the whole log, then a stop); its twist, sampled on the 5 ms
knots of `datasets/synthetic.py`, is integrated exactly there, and the sensor topics come from
that module (encoders, IMU, six mount wrenches, ground truth, CoM). The reference is the
scenario's own (`reference_table` on the 1 ms grid, as the simulator builds it; taken with
`estimators.replay_reference.reference_rows`, its blocked twin), so the truth follows it
to 0.1 mm over an hour (2 urad in yaw). An hour took 17 s of CPU (20 minutes: 6.9 s; 4.2 s
before the closed loop was added). This script adds what a simulated log has on top, so the
reader decodes the same message layouts and every estimator finds its topics:

- the closed loop: the thesis controller (`ControllerConfig()`, force feedback, fuzzy k5),
  the PYTHON `sim.control.controller_step`, run over the log's own inputs at every control
  instant (the true odometry, the mount wrenches, the reference), its torques logged as the
  /joint_states effort, and the run, scenario and controller metadata `sim/log_writer.py` writes; so
  analyze's replay (compiled) has the other implementation's torques to reproduce. The drive
  mounts' x force carries the push of the previous command, tau / r - (m_w + I_s / r^2)
  a_wheel (the wheel's free body, with the true acceleration), so force feedback's
  dissipative estimate sees what it would on a robot without drag (noise), not the whole
  previous torque: with the synthetic zero traction the torques built up to the grip clamp
  (first minute: rms 5.2 N m, peak 9.5 N m; with the push 0.66 and 3.8 N m);

- /ground_truth/caster_joint_states: the four swivel angles from the exact no-slip caster
  kinematics (psi_dot = (v_P . n(psi)) / e - omega, RK4 at the ground-truth rate on the
  piecewise-linear twist), swivel rates from the same right-hand side;
- /ground_truth/contacts/<wheel>/wrench: the static ground reaction of each wheel (its mount
  load plus its own assembly's weight) at the contact point (on the floor below the mount;
  for a caster `trail_m` behind the pivot along its angle), with its moment about the mount;
- the zero covariance arrays and mount torques a simulated log writes.

What it cannot give: dynamic load transfer (the vertical loads are the static split, without
the motors' reaction), and the motion does not respond to the torques (open loop in the
physics, closed in the controller's inputs). The log is written through
`LogWriter.write_columns`, one topic at a time.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

import numba
import numpy as np

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import run_metadata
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
    TwistProfile,
    integrate,
    sample_times_s,
    static_mount_loads_n,
    synthetic_topics,
    write_synthetic_log,
)
from amr_tool.estimators.replay_reference import reference_rows
from amr_tool.sim import control
from amr_tool.sim.model import ModelParams
from amr_tool.sim.replay_inputs import reference_sample, yaw_from_quat_xyzw
from amr_tool.sim.scenarios import Scenario, Segment

TIME_STEP_S = 0.001  # the simulator's physics step: the reference's grid
RADIUS_M = 1.5
SPEED_MPS = 0.8
RAMP_S = 1.5  # as sim.scenarios.figure_eight: the yaw-rate reversal within the wheels' grip
RUN_IN_S = 2.0
STOP_S = 3.0


# Not cached: numba keys its cache on the file but rebuilds a cached function's globals by
# importing the module name that wrote it; this script runs as __main__ and is imported by a
# test under another name, and a cache written by one breaks the other (ModuleNotFoundError).
@numba.njit(cache=False)
def _caster_rk4(
    v: np.ndarray, w: np.ndarray, pivots: np.ndarray, trail_m: float, h_s: float
) -> np.ndarray:
    """Swivel angles (n, k) at every second sample of v, w (2n - 1,), spaced h_s / 2.

    Exact no-slip caster kinematics in base_link (estimators/caster_models.py's docstring):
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


def long_scenario(duration_s: float) -> Scenario:
    """A figure eight for `duration_s`: a straight run-in, lobes of one lap at +-speed/radius
    in turn (the last one cut short), and a stop for the last `STOP_S`."""
    w = SPEED_MPS / RADIUS_M
    lap_s = 2 * np.pi / w
    segments = [Segment(duration_s=RUN_IN_S, speed_mps=SPEED_MPS, yaw_rate_radps=0.0)]
    left = duration_s - RUN_IN_S - STOP_S
    sign = 1.0
    while left > 1e-9:
        d = min(lap_s, left)
        segments.append(Segment(duration_s=d, speed_mps=SPEED_MPS, yaw_rate_radps=sign * w))
        left -= d
        sign = -sign
    segments.append(Segment(duration_s=STOP_S, speed_mps=0.0, yaw_rate_radps=0.0))
    scenario = Scenario(
        name="long_figure_eight",
        description=f"figure eight of {RADIUS_M} m circles at {SPEED_MPS} m/s for "
        f"{duration_s:g} s (benchmarks/make_long_log.py)",
        segments=tuple(segments),
        ramp_s=RAMP_S,
        params={"radius_m": RADIUS_M, "speed_mps": SPEED_MPS, "duration_s": duration_s},
    )
    # through its JSON form, so the reference here is the one a reader rebuilds
    return Scenario.from_dict(json.loads(scenario.to_json()))


def scenario_profile(scenario: Scenario, config: SyntheticConfig) -> TwistProfile:
    """The scenario's twist on knots every `config.knot_dt_s` (on the 1 ms grid), to the end."""
    n_steps = round(config.duration_s / TIME_STEP_S)
    every = max(1, round(config.knot_dt_s / TIME_STEP_S))
    knots = np.unique(np.append(np.arange(0, n_steps + 1, every), n_steps))
    rows = reference_rows(scenario, n_steps, TIME_STEP_S, knots)
    return TwistProfile(t_s=knots * TIME_STEP_S, v_mps=rows[:, 3], omega_radps=rows[:, 4])


def extra_topics(
    robot: Robot, config: SyntheticConfig, profile: TwistProfile
) -> list[TopicColumns]:
    """Caster angles and contact wrenches on the ground-truth stamps (see the module text)."""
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


def _replace(tc: TopicColumns, columns: dict[str, np.ndarray]) -> TopicColumns:
    return TopicColumns(
        topic=tc.topic,
        msgtype=tc.msgtype,
        t_ns=tc.t_ns,
        columns={**tc.columns, **columns},
        frame_id=tc.frame_id,
        child_frame_id=tc.child_frame_id,
        names=tc.names,
    )


def python_closed_loop(
    robot: Robot,
    scenario: Scenario,
    config: control.ControllerConfig,
    odom: TopicColumns,
    mount_force_n: np.ndarray,
    wheel_accel_mps2: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Python controller over the log's inputs at every ground-truth instant.

    odom : the true odometry (the control instants); mount_force_n (n, 6, 3) the synthetic
    mount forces there, `Wheel` order; wheel_accel_mps2 (n, 2) the drive wheels' true
    acceleration [right, left]. Each step's drive-mount x force gets the previous command's
    push, tau / r - (m_w + I_s / r^2) a_wheel, before the controller reads it.
    Returns the torques (n, 2), the forces as read (n, 6, 3) and the reference rows (n, 7),
    all built the way `estimators.replay.replay_inputs` rebuilds them from the log.
    """
    params = ModelParams.from_robot(robot)
    t_ns = odom.t_ns.astype(np.int64)
    t0 = int(t_ns[0])
    t_s = (t_ns - t0) * 1e-9
    steps = np.round((t_ns - t0) / (TIME_STEP_S * 1e9)).astype(np.int64)
    ref = reference_rows(scenario, int(steps[-1]), TIME_STEP_S, steps)
    c = odom.columns
    q = np.column_stack([c[f"pose.pose.orientation.{a}"] for a in "xyzw"])
    pose = np.column_stack(
        [
            c["pose.pose.position.x"],
            c["pose.pose.position.y"],
            [yaw_from_quat_xyzw(row) for row in q],  # the per-row reference function
        ]
    )
    twist = np.column_stack([c["twist.twist.linear.x"], c["twist.twist.angular.z"]])
    r = params.wheel_radius_m
    m_wheel = params.wheel_mass_kg + params.wheel_spin_inertia_kgm2 / (r * r)
    inertial = m_wheel * wheel_accel_mps2
    forces = np.array(mount_force_n, dtype=np.float64, copy=True)
    torques = np.empty((t_s.shape[0], 2))
    state = control.initial_state(config)
    t_list, pose_l, twist_l = t_s.tolist(), pose.tolist(), twist.tolist()
    tau1 = tau2 = 0.0
    for i in range(t_s.shape[0]):
        f = forces[i]
        f[0, 0] += tau1 / r - inertial[i, 0]
        f[1, 0] += tau2 / r - inertial[i, 1]
        tau, state, _ = control.controller_step(
            t_list[i],
            tuple(pose_l[i]),  # type: ignore[arg-type]
            tuple(twist_l[i]),  # type: ignore[arg-type]
            f,
            reference_sample(t_list[i], ref[i]),
            state,
            config,
            params,
        )
        torques[i] = tau
        tau1, tau2 = float(tau[0]), float(tau[1])
    return torques, forces, ref


def closed_loop_topics(
    robot: Robot,
    config: SyntheticConfig,
    profile: TwistProfile,
    scenario: Scenario,
    controller: control.ControllerConfig,
    stream: Iterable[TopicColumns],
) -> Iterator[TopicColumns]:
    """The stream with the controller's torques as the encoder effort, the drive mounts'
    push, and the scenario's reference; the encoder and mount topics are held back until
    the ground truth (the control instants) has passed."""
    held: dict[str, TopicColumns] = {}
    ref = None
    for tc in stream:
        if tc.topic == topics.JOINT_STATES or tc.topic in topics.MOUNT_WRENCHES:
            held[tc.topic] = tc
            continue
        if tc.topic == topics.TRUE_ODOM:
            mounts = [held[topics.mount_wrench_topic(w)] for w in WHEELS]
            js = held[topics.JOINT_STATES]
            for m in (*mounts, js):
                if not np.array_equal(m.t_ns, tc.t_ns):
                    raise ValueError(f"{m.topic} is not sampled at the control instants")
            force = np.stack(
                [np.column_stack([m.columns[f"wrench.force.{a}"] for a in "xyz"]) for m in mounts],
                axis=1,
            )
            traj = integrate(profile, (tc.t_ns - config.start_ns) * 1e-9)
            c = robot.geometry.half_track_m
            accel = np.column_stack(
                [traj.dv_mps2 + c * traj.domega_radps2, traj.dv_mps2 - c * traj.domega_radps2]
            )
            torques, force, ref = python_closed_loop(robot, scenario, controller, tc, force, accel)
            for k, m in enumerate(mounts):
                yield _replace(
                    m, {f"wrench.force.{a}": force[:, k, i] for i, a in enumerate("xyz")}
                )
            yield _replace(js, {"effort": torques})
            held.clear()
            yield tc
            continue
        if tc.topic == topics.REFERENCE and ref is not None:
            # what the controller tracked, as sim/log_writer.py logs it
            yaw = ref[:, 2]
            yield _replace(
                tc,
                {
                    "pose.pose.position.x": ref[:, 0],
                    "pose.pose.position.y": ref[:, 1],
                    "pose.pose.orientation.z": np.sin(yaw / 2),
                    "pose.pose.orientation.w": np.cos(yaw / 2),
                    "twist.twist.linear.x": ref[:, 3],
                    "twist.twist.angular.z": ref[:, 4],
                },
            )
            continue
        yield tc
    if held:
        raise ValueError(f"no ground truth after {sorted(held)}: nothing to control on")


def write_long_log(
    path: Path, robot: Robot, config: SyntheticConfig, *, overwrite: bool = True
) -> dict[str, int]:
    """Write the long log; message counts per topic."""
    scenario = long_scenario(config.duration_s)
    profile = scenario_profile(scenario, config)
    controller = control.ControllerConfig()
    base = itertools.chain(
        synthetic_topics(robot, config, profile), extra_topics(robot, config, profile)
    )
    stream = (
        _as_simulated(tc)
        for tc in closed_loop_topics(robot, config, profile, scenario, controller, base)
    )
    created_by = "benchmarks/make_long_log"
    run = run_metadata(seed=config.seed, created_by=created_by)
    run["time_step_s"] = repr(TIME_STEP_S)
    run["pose_source"] = "truth"
    return write_synthetic_log(
        path,
        robot,
        config,
        overwrite=overwrite,
        created_by=created_by,
        topic_stream=stream,
        metadata={
            topics.META_RUN: run,
            topics.META_SCENARIO: {"json": scenario.to_json()},
            topics.META_CONTROLLER: {"json": json.dumps(controller.to_dict(), sort_keys=True)},
        },
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", type=Path, required=True)
    parser.add_argument("--minutes", type=float, default=60.0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    t0, cpu0 = time.perf_counter(), time.process_time()
    config = SyntheticConfig(duration_s=args.minutes * 60.0, seed=args.seed, speed_mps=SPEED_MPS)
    counts = write_long_log(args.output, thesis_robot(), config)
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    print(
        f"wrote {args.output}: {args.minutes:g} min, {sum(counts.values()):,} messages on "
        f"{len(counts)} topics, {args.output.stat().st_size / 1e6:.0f} MB in {wall:.1f} s "
        f"wall ({cpu:.1f} s CPU)"
    )


if __name__ == "__main__":
    main()

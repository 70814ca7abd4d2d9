"""Kinematically consistent synthetic logs, without a physics engine.

A body twist profile (v, omega) of base_link, piecewise linear between knots, is integrated
exactly: heading in closed form, position by 6-point Gauss-Legendre quadrature per interval
(exact to rounding at knot steps of milliseconds; checked against an ODE solver). Every
sensor is sampled from that one trajectory at its own rate (`robot.sensors.*.rate_hz`):

- encoders: wheel angles (s +/- c yaw) / r quantised to whole counts (floor), velocity by
  backward difference of counts, effort the rigid-body torque of the motion (no friction);
- IMU in imu_link (aligned with base_link): gyro = (0, 0, yaw rate) + bias + white noise;
  accelerometer = instantaneous specific force at the IMU point, a - g with g = (0, 0, -9.80665),
  so it reads +g on z at rest (the simulator reports the mean over each sample interval
  instead); biases start from N(0, initial std) and random-walk;
- mount wrenches: the static load split of the sprung mass (chassis and payload; the wheel
  assemblies stand on the floor themselves) over the six mounts, stiffness-weighted, which is
  the exact static solution for a rigid chassis on linear contact springs; plus force noise.
  No dynamic load transfer, no traction forces, torques zero;
- ground truth: pose and twist (map -> base_link), the reference (odom -> base_link, the same
  noise-free trajectory) and the whole robot's centre of mass in base_link. No caster angles
  or contact wrenches (they need the caster dynamics: use the simulator).

Pure numpy; the log is written through `LogWriter.write_columns`, one topic at a time.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import asdict, dataclass

import numpy as np

from amr_tool.datasets import topics
from amr_tool.datasets.frames import quat_xyzw_from_yaw
from amr_tool.datasets.mcap import LogWriter, run_metadata
from amr_tool.datasets.robot import (
    DRIVE_WHEELS,
    GRAVITY_MPS2,
    WHEELS,
    Robot,
    Wheel,
    com_in_base_m,
    mount_positions_m,
    rigid_bodies,
    total_mass_kg,
)
from amr_tool.errors import UsageError

PROFILES = ("figure_eight", "circle", "straight")
DEFAULT_START_NS = 1_767_225_600 * 1_000_000_000  # 2026-01-01T00:00:00Z, a fixed epoch
_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(6)


@dataclass(frozen=True, slots=True, kw_only=True)
class SyntheticConfig:
    """What to synthesise. The robot ramps up from rest and back to rest (smoothstep)."""

    duration_s: float = 10.0
    profile: str = "figure_eight"
    speed_mps: float = 0.5
    radius_m: float = 1.5
    ramp_s: float = 2.0
    knot_dt_s: float = 0.005
    seed: int = 0
    start_ns: int = DEFAULT_START_NS

    def __post_init__(self) -> None:
        if self.profile not in PROFILES:
            raise UsageError(f"Unknown profile '{self.profile}'; use one of {PROFILES}.")
        for name in ("duration_s", "radius_m", "knot_dt_s"):
            if not getattr(self, name) > 0:
                raise UsageError(f"{name} must be positive (got {getattr(self, name)}).")
        if self.ramp_s < 0 or self.speed_mps < 0:
            raise UsageError("ramp_s and speed_mps must be zero or positive.")


@dataclass(frozen=True, slots=True, kw_only=True)
class TwistProfile:
    """Body twist of base_link at knots, linear in between.

    t_s, v_mps, omega_radps : (K,), K >= 2, t_s strictly increasing.
    """

    t_s: np.ndarray
    v_mps: np.ndarray
    omega_radps: np.ndarray

    def __post_init__(self) -> None:
        k = self.t_s.shape
        if len(k) != 1 or k[0] < 2 or self.v_mps.shape != k or self.omega_radps.shape != k:
            raise ValueError("TwistProfile arrays must share one shape (K,), K >= 2")
        if np.any(np.diff(self.t_s) <= 0):
            raise ValueError("TwistProfile.t_s must be strictly increasing")


@dataclass(frozen=True, slots=True, kw_only=True)
class Trajectory:
    """The integrated motion at sample times t_s (N,): pose in map, twist in base_link."""

    t_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray
    distance_m: np.ndarray
    v_mps: np.ndarray
    omega_radps: np.ndarray
    dv_mps2: np.ndarray
    domega_radps2: np.ndarray


@dataclass(frozen=True, slots=True, kw_only=True)
class TopicColumns:
    """One topic ready for `LogWriter.write_columns`."""

    topic: str
    msgtype: str
    t_ns: np.ndarray
    columns: dict[str, np.ndarray]
    frame_id: str = ""
    child_frame_id: str = ""
    names: tuple[str, ...] = ()


def _smoothstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def make_profile(config: SyntheticConfig) -> TwistProfile:
    """The configured profile on knots `knot_dt_s` apart, from rest back to rest."""
    k = max(2, int(np.ceil(config.duration_s / config.knot_dt_s)) + 1)
    t = np.linspace(0.0, config.duration_s, k)
    if config.ramp_s > 0:
        ramp = _smoothstep(np.minimum(t, config.duration_s - t) / config.ramp_s)
    else:
        ramp = np.ones_like(t)
    v = config.speed_mps * ramp
    if config.profile == "straight":
        omega = np.zeros_like(t)
    elif config.profile == "circle":
        omega = v / config.radius_m
    else:
        # Two circles of radius R in turn: curvature sign follows the arc length, smoothed.
        s = np.concatenate([[0.0], np.cumsum(np.diff(t) * (v[1:] + v[:-1]) / 2)])
        lobe = np.sin(np.pi * s / (2 * np.pi * config.radius_m))
        omega = v / config.radius_m * np.tanh(4.0 * lobe) / np.tanh(4.0)
    return TwistProfile(t_s=t, v_mps=v, omega_radps=omega)


def integrate(profile: TwistProfile, t_s: np.ndarray) -> Trajectory:
    """Exact pose of the piecewise-linear twist at times t_s (N,), starting at the origin.

    Within a knot interval v = v_j + a tau, omega = omega_j + b tau, so the heading is
    yaw_j + omega_j tau + b tau^2 / 2 exactly; x, y are its Gauss-Legendre integrals.
    Times outside the knots are clamped to the first or last interval (extrapolated).
    dv_mps2 and domega_radps2 are the interval slopes; at a knot, the mean of the two.
    """
    tk, vk, wk = profile.t_s, profile.v_mps, profile.omega_radps
    h = np.diff(tk)
    a = np.diff(vk) / h
    b = np.diff(wk) / h
    yaw_k = np.concatenate([[0.0], np.cumsum(h * (wk[1:] + wk[:-1]) / 2)])
    s_k = np.concatenate([[0.0], np.cumsum(h * (vk[1:] + vk[:-1]) / 2)])

    def partial(j: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # nodes (n, 6) on [0, tau]
        u = (tau[:, None] / 2) * (_GAUSS_X[None, :] + 1.0)
        yaw = yaw_k[j, None] + wk[j, None] * u + b[j, None] * u * u / 2
        speed = vk[j, None] + a[j, None] * u
        dx = (speed * np.cos(yaw)) @ _GAUSS_W * (tau / 2)
        dy = (speed * np.sin(yaw)) @ _GAUSS_W * (tau / 2)
        return dx, dy

    jj = np.arange(len(h))
    dx_k, dy_k = partial(jj, h)
    x_k = np.concatenate([[0.0], np.cumsum(dx_k)])
    y_k = np.concatenate([[0.0], np.cumsum(dy_k)])

    t_s = np.asarray(t_s, dtype=np.float64)
    j = np.clip(np.searchsorted(tk, t_s, side="right") - 1, 0, len(h) - 1)
    tau = t_s - tk[j]
    px, py = partial(j, tau)
    # The twist bends at knots: there take the mean of both slopes (the derivative of the
    # smooth profile the knots sample, to O(h^2)), not one side's.
    last = len(h) - 1
    left = (tau <= 1e-6 * h[j]) & (j > 0)  # on knot j (to rounding)
    right = (h[j] - tau <= 1e-6 * h[j]) & (j < last)  # on knot j + 1
    other = np.where(left, np.maximum(j - 1, 0), np.where(right, np.minimum(j + 1, last), j))
    dv = (a[j] + a[other]) / 2
    dw = (b[j] + b[other]) / 2
    return Trajectory(
        t_s=t_s,
        x_m=x_k[j] + px,
        y_m=y_k[j] + py,
        yaw_rad=yaw_k[j] + wk[j] * tau + b[j] * tau * tau / 2,
        distance_m=s_k[j] + vk[j] * tau + a[j] * tau * tau / 2,
        v_mps=vk[j] + a[j] * tau,
        omega_radps=wk[j] + b[j] * tau,
        dv_mps2=dv,
        domega_radps2=dw,
    )


def sample_times_s(rate_hz: float, duration_s: float) -> np.ndarray:
    """Sample instants 0, 1/rate, ... up to duration_s (inclusive)."""
    n = int(np.floor(duration_s * rate_hz + 1e-9)) + 1
    return np.arange(n) / rate_hz


def _to_ns(t_s: np.ndarray, start_ns: int) -> np.ndarray:
    return np.round(t_s * 1e9).astype(np.int64) + start_ns


def sprung_body(robot: Robot) -> tuple[float, np.ndarray]:
    """Mass and CoM (base_link, (3,)) of what the wheels carry: chassis and payload."""
    bodies = [(m, p) for name, m, p in rigid_bodies(robot) if name in ("chassis", "payload")]
    mass = sum(m for m, _ in bodies)
    com = sum(m * p for m, p in bodies) / mass
    return float(mass), np.asarray(com, dtype=np.float64)


def static_mount_loads_n(robot: Robot) -> np.ndarray:
    """Vertical force (6,) each wheel assembly applies to the chassis at rest, Wheel order.

    A rigid chassis on six linear springs k_i: loads F_i = k_i (w + r_x y_i - r_y x_i) for a
    small sink w and tilts; equilibrium sum F = m g, sum F y = m g y_c, sum F x = m g x_c
    gives F = K A^T (A K A^T)^-1 b with A = [1; x; y].
    """
    mass, com = sprung_body(robot)
    p = mount_positions_m(robot)
    k = np.array(
        [
            robot.caster_contact.stiffness_n_per_m
            if w.is_caster
            else robot.drive_contact.stiffness_n_per_m
            for w in WHEELS
        ]
    )
    a = np.stack([np.ones(6), p[:, 0], p[:, 1]])
    weight = mass * GRAVITY_MPS2
    rhs = weight * np.array([1.0, com[0], com[1]])
    lam = np.linalg.solve((a * k) @ a.T, rhs)
    return np.asarray(k * (a.T @ lam))


def _yaw_inertia_about_origin_kgm2(robot: Robot) -> float:
    """Point masses about o' plus the chassis's own yaw inertia (a rigid-body estimate)."""
    inertia = robot.mass.chassis_inertia_kgm2[2] + 2 * robot.mass.drive_wheel_inertia_kgm2[2]
    for _, m, pos in rigid_bodies(robot):
        inertia += m * float(pos[0] ** 2 + pos[1] ** 2)
    return float(inertia)


def _odometry(topic: str, frame: str, traj: Trajectory, start_ns: int) -> TopicColumns:
    q = quat_xyzw_from_yaw(traj.yaw_rad)
    zeros = np.zeros_like(traj.t_s)
    return TopicColumns(
        topic=topic,
        msgtype=topics.ODOM_TYPE,
        t_ns=_to_ns(traj.t_s, start_ns),
        frame_id=frame,
        child_frame_id=topics.BASE_FRAME,
        columns={
            "pose.pose.position.x": traj.x_m,
            "pose.pose.position.y": traj.y_m,
            "pose.pose.position.z": zeros,
            "pose.pose.orientation.x": q[:, 0],
            "pose.pose.orientation.y": q[:, 1],
            "pose.pose.orientation.z": q[:, 2],
            "pose.pose.orientation.w": q[:, 3],
            "twist.twist.linear.x": traj.v_mps,
            "twist.twist.angular.z": traj.omega_radps,
        },
    )


def synthetic_topics(
    robot: Robot, config: SyntheticConfig, profile: TwistProfile | None = None
) -> Iterator[TopicColumns]:
    """Every topic of the synthetic log, one at a time (bounded memory for long logs).

    profile : the motion (default: `make_profile(config)`); a caller with its own twist
        profile (benchmarks/make_long_log.py: a closed-loop scenario's) passes it.
    """
    profile = make_profile(config) if profile is None else profile
    rng_encoders, rng_imu, rng_force = np.random.default_rng(config.seed).spawn(3)
    del rng_encoders  # reserved: encoder draws would not shift the others' streams
    s = robot.sensors
    g = robot.geometry

    # Encoders: /joint_states, right then left (DRIVE_JOINTS order).
    traj = integrate(profile, sample_times_s(s.encoders.rate_hz, config.duration_s))
    c, r = g.half_track_m, g.drive_wheel_radius_m
    signs = np.array([1.0 if w is Wheel.RIGHT_DRIVE else -1.0 for w in DRIVE_WHEELS])
    angle = (traj.distance_m[:, None] + signs * c * traj.yaw_rad[:, None]) / r
    counts = np.floor(angle / s.encoders.rad_per_count).astype(np.int64)
    velocity = np.zeros(angle.shape)
    velocity[1:] = np.diff(counts, axis=0) * s.encoders.rad_per_count * s.encoders.rate_hz
    accel_wheel = (traj.dv_mps2[:, None] + signs * c * traj.domega_radps2[:, None]) / r
    force = total_mass_kg(robot) * traj.dv_mps2
    moment = _yaw_inertia_about_origin_kgm2(robot) * traj.domega_radps2
    effort = robot.mass.drive_wheel_inertia_kgm2[1] * accel_wheel + (r / 2) * (
        force[:, None] + signs * moment[:, None] / c
    )
    yield TopicColumns(
        topic=topics.JOINT_STATES,
        msgtype=topics.JOINT_STATE_TYPE,
        t_ns=_to_ns(traj.t_s, config.start_ns),
        names=topics.DRIVE_JOINTS,
        columns={
            "position": counts * s.encoders.rad_per_count,
            "velocity": velocity,
            "effort": effort,
        },
    )
    del traj, angle, counts, velocity, effort

    # IMU.
    imu = s.imu
    traj = integrate(profile, sample_times_s(imu.rate_hz, config.duration_s))
    n, dt = len(traj.t_s), 1.0 / imu.rate_hz
    px, py, _ = imu.position_m
    w, dw, v, dv = traj.omega_radps, traj.domega_radps2, traj.v_mps, traj.dv_mps2
    specific_force = np.stack(
        [
            dv - dw * py - w * w * px,
            v * w + dw * px - w * w * py,
            np.full(n, GRAVITY_MPS2),
        ],
        axis=1,
    )
    gyro_true = np.zeros((n, 3))
    gyro_true[:, 2] = w

    def bias(initial_std: float, walk: float) -> np.ndarray:
        steps = rng_imu.normal(0.0, walk * np.sqrt(dt), size=(n, 3))
        steps[0] = rng_imu.normal(0.0, initial_std, size=3)
        return np.cumsum(steps, axis=0)

    gyro = (
        gyro_true
        + bias(imu.gyro_bias_initial_std_radps, imu.gyro_bias_random_walk_radps2_per_sqrthz)
        + rng_imu.normal(0.0, imu.gyro_noise_density_radps_per_sqrthz / np.sqrt(dt), (n, 3))
    )
    accel = (
        specific_force
        + bias(imu.accel_bias_initial_std_mps2, imu.accel_bias_random_walk_mps3_per_sqrthz)
        + rng_imu.normal(0.0, imu.accel_noise_density_mps2_per_sqrthz / np.sqrt(dt), (n, 3))
    )
    yield TopicColumns(
        topic=topics.IMU,
        msgtype=topics.IMU_TYPE,
        t_ns=_to_ns(traj.t_s, config.start_ns),
        frame_id=topics.IMU_FRAME,
        columns={
            "angular_velocity.x": gyro[:, 0],
            "angular_velocity.y": gyro[:, 1],
            "angular_velocity.z": gyro[:, 2],
            "linear_acceleration.x": accel[:, 0],
            "linear_acceleration.y": accel[:, 1],
            "linear_acceleration.z": accel[:, 2],
        },
    )
    del traj, gyro, accel, specific_force, gyro_true

    # Mount wrenches: static split plus noise on every force component.
    t_force = sample_times_s(s.force.rate_hz, config.duration_s)
    loads = static_mount_loads_n(robot)
    t_ns = _to_ns(t_force, config.start_ns)
    for wheel, load in zip(WHEELS, loads, strict=True):
        noise = rng_force.normal(0.0, s.force.noise_std_n, size=(len(t_force), 3))
        yield TopicColumns(
            topic=topics.mount_wrench_topic(wheel),
            msgtype=topics.WRENCH_TYPE,
            t_ns=t_ns,
            frame_id=topics.mount_frame(wheel),
            columns={
                "wrench.force.x": noise[:, 0],
                "wrench.force.y": noise[:, 1],
                "wrench.force.z": load + noise[:, 2],
            },
        )

    # Ground truth and the reference.
    traj = integrate(profile, sample_times_s(s.ground_truth.rate_hz, config.duration_s))
    yield _odometry(topics.TRUE_ODOM, topics.MAP_FRAME, traj, config.start_ns)
    yield _odometry(topics.REFERENCE, topics.ODOM_FRAME, traj, config.start_ns)
    com = com_in_base_m(robot)
    yield TopicColumns(
        topic=topics.TRUE_COM,
        msgtype=topics.POINT_TYPE,
        t_ns=_to_ns(traj.t_s, config.start_ns),
        frame_id=topics.BASE_FRAME,
        columns={
            "point.x": np.full(len(traj.t_s), com[0]),
            "point.y": np.full(len(traj.t_s), com[1]),
            "point.z": np.full(len(traj.t_s), com[2]),
        },
    )


def write_synthetic_log(
    path: str | os.PathLike[str],
    robot: Robot,
    config: SyntheticConfig,
    *,
    overwrite: bool = False,
    created_by: str = "amr_tool.datasets.synthetic",
    topic_stream: Iterable[TopicColumns] | None = None,
    metadata: Mapping[str, Mapping[str, str]] | None = None,
) -> dict[str, int]:
    """Write the synthetic log of `robot` under `config`; returns message counts per topic.

    topic_stream : the topics to write (default: `synthetic_topics(robot, config)`); a caller
        that adds topics (benchmarks/make_long_log.py) passes its own stream.
    metadata : records written instead of the default ones of the same name (run, scenario,
        controller), or besides them (benchmarks/make_long_log.py: a closed-loop run's).
    """
    counts: dict[str, int] = {}
    scenario = {"kind": "synthetic", **asdict(config)}
    controller = {"kind": "none", "note": "kinematic profile, no controller"}
    records: dict[str, Mapping[str, str]] = {
        topics.META_RUN: run_metadata(seed=config.seed, created_by=created_by),
        topics.META_ROBOT: {"toml": robot.source},
        topics.META_SCENARIO: {"json": json.dumps(scenario, sort_keys=True)},
        topics.META_CONTROLLER: {"json": json.dumps(controller, sort_keys=True)},
        **(metadata or {}),
    }
    with LogWriter(path, overwrite=overwrite) as writer:
        for name, record in records.items():
            writer.add_metadata(name, dict(record))
        stream = synthetic_topics(robot, config) if topic_stream is None else topic_stream
        for tc in stream:
            writer.write_columns(
                tc.topic,
                tc.msgtype,
                tc.t_ns,
                tc.columns,
                frame_id=tc.frame_id,
                child_frame_id=tc.child_frame_id,
                names=tc.names,
            )
            counts[tc.topic] = len(tc.t_ns)
    return counts

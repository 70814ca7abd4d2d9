"""EKF pose fusion for a differential-drive robot: wheel encoders (or an odometry twist) + IMU gyro.

The state (`State`, names become DataFrame columns) is the planar pose in `odom`, the forward
speed and yaw rate in base_link, the gyro bias and, with encoders, a wheel-radius (travel) scale
and a track scale (defaults; docs/ESTIMATORS.md has the simulator measurements behind them).
Encoders + gyro observe the track/radius ratio but not the radius scale itself, so by default
that scale is "unobserved": it multiplies the distance travelled and only its prior and random
walk enter, which makes the pose covariance grow with the distance driven as the unknown
rolling radius does.
Prediction is a unicycle with constant speed and yaw rate over each interval (process noise on
their rates of change); measurements are processed in stamp order:

- encoders: joint positions differenced over each interval -> mean wheel rates, stamped at the
  interval's midpoint (the mean rate equals the midpoint rate to second order);
- gyro: angular_velocity.z = omega + bias;
- odometry twist (`nav_msgs/Odometry`, when the log has no encoders): linear.x, angular.z.

The accelerometer is not fused: with encoders at 100 Hz the speed is measured directly, and
integrating a_x (noise ~0.03 m/s^2 per sample, an unestimated bias of ~0.02 m/s^2, lever-arm and
tilt terms) adds no information the encoders lack while biasing v if its model is off.

Every measurement is gated on its NIS (chi-square, `EkfOptions.gate_probability`) and rejected
ones are counted. The backward Rauch-Tung-Striebel pass smooths the filter's posteriors over
the linearisations recomputed from them.

Two implementations of the filter and smoother (`EkfImplementation`): `run_lean`, the compiled
kernels of `ekf_compiled.py` (the product, what `run` uses), and `run_reference` +
`rts_smooth_reference` on filterpy and numpy (the tested reference, `--reference-ekf`).
`run_lean` runs in checkpointed blocks and keeps no per-event covariance history, which would
grow with the log (n^2 floats per event).
"""

from __future__ import annotations

import math
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, fields, replace
from enum import StrEnum
from typing import Any, TypeVar

import numpy as np
import pandas as pd

from amr_tool.datasets import topics
from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.robot import Robot
from amr_tool.errors import UsageError
from amr_tool.estimators import ekf_compiled
from amr_tool.estimators.base import AnalysisInputs, Motion
from amr_tool.estimators.consistency import ChiSquareStat, chi2_ppf, chi_square_stat
from amr_tool.estimators.deadreckoning import (
    WheelIncrements,
    dead_reckoning,
    twist_dead_reckoning,
    wheel_increments,
)
from amr_tool.estimators.ekf_compiled import CORE_STATES, Param, Sensor, State
from amr_tool.estimators.metrics import wrap_angle

MEASUREMENT_DOF = {Sensor.ENCODERS: 2, Sensor.GYRO: 1, Sensor.ODOM_TWIST: 2}

_F = TypeVar("_F", float, np.ndarray)


class RadiusScale(StrEnum):
    """How the wheel-radius (travel) scale enters the filter (`EkfOptions.radius_scale`)."""

    OFF = "off"
    UNOBSERVED = "unobserved"
    ESTIMATE = "estimate"


class OdomTwistUse(StrEnum):
    """When the odometry twist is fused (`EkfOptions.use_odom_twist`)."""

    AUTO = "auto"  # only when the encoders cannot be used
    NEVER = "never"
    ALWAYS = "always"


class FusionMode(StrEnum):
    """What measures the wheel motion: the encoders or the odometry twist."""

    ENCODERS = "encoders"
    ODOM_TWIST = "odom_twist"


class EkfImplementation(StrEnum):
    """Which filter and smoother `run` uses: the compiled kernels (the product) or filterpy and
    numpy (the reference, analyze's `--reference-ekf`)."""

    COMPILED = "compiled"
    FILTERPY = "filterpy"


def _one_of(mode: type[StrEnum]) -> str:
    values = [m.value for m in mode]
    return f"{', '.join(values[:-1])} or {values[-1]}"


@dataclass(frozen=True, slots=True, kw_only=True)
class EkfOptions:
    """EKF tuning. None means: from the robot description (or a documented default).

    wheel_radius_m, half_track_m : nominal geometry (override the robot's).
    radius_scale : the wheel-radius (travel) scale k (encoder mode only). "unobserved"
        (default): encoders + gyro cannot observe k (only the ratio track/radius), so the state
        v is the speed the encoders give at the nominal radius, the distance travelled is
        k v dt, and k keeps its prior and random walk: its uncertainty grows the pose
        covariance with the distance driven, and no measurement moves it. "estimate": k in the
        encoder model (v the true speed), observable only with an independent speed source;
        with encoders + gyro its estimate drifts along the unobservable direction. "off".
    estimate_track_scale : the track-scale state (observable from encoders + gyro in turns).
    scale_initial_std, scale_psd_1ps : prior std and random-walk PSD of the track scale.
    radius_scale_initial_std, radius_scale_psd_1ps : the same for the radius scale.
    accel_psd_m2ps3, yaw_accel_psd_rad2ps3 : white-noise PSD of dv/dt and domega/dt.
    gyro_std_radps : per-sample gyro noise; None: noise density * sqrt(sample rate).
    gyro_bias_psd_rad2ps3 : bias random walk; None: from the robot (squared density).
    encoder_slip_std_radps : wheel-rate noise added to the quantisation noise.
    odom_twist_std : (m/s, rad/s) noise of an odometry twist measurement.
    gate_probability : chi-square probability of the NIS gate (per measurement).
    gyro_gate_probability : the gyro's gate (None: gate_probability). Looser by default (6.1
        sigma): when the drive wheels slip in a turn the encoders drag omega off before their
        own gate trips, and a 3.9-sigma gyro gate then rejected the one sensor that was right
        (43 good gyro samples on a loaded no-FF circle; docs/ESTIMATORS.md).
    use_odom_twist : "auto" (twist only when there are no encoders), "never" or "always".
    right_joint, left_joint : JointState names of the drive wheels; None: the amr-tool names, or
        the only joint names containing "right"/"left" and "wheel" (TurtleBot3 style).
    """

    wheel_radius_m: float | None = None
    half_track_m: float | None = None
    radius_scale: RadiusScale = RadiusScale.UNOBSERVED
    estimate_track_scale: bool = True
    accel_psd_m2ps3: float = 0.5
    yaw_accel_psd_rad2ps3: float = 1.0
    gyro_std_radps: float | None = None
    gyro_bias_psd_rad2ps3: float | None = None
    scale_psd_1ps: float = 1e-10
    radius_scale_initial_std: float = 0.03
    radius_scale_psd_1ps: float = 1e-5
    encoder_slip_std_radps: float = 0.05
    odom_twist_std: tuple[float, float] = (0.01, 0.02)
    initial_pose_std: tuple[float, float, float] = (1e-4, 1e-4, 1e-4)
    initial_rate_std: tuple[float, float] = (1.0, 1.0)
    gyro_bias_initial_std_radps: float | None = None
    scale_initial_std: float = 0.05
    gate_probability: float = 0.9999
    gyro_gate_probability: float | None = 1.0 - 1e-9
    use_odom_twist: OdomTwistUse = OdomTwistUse.AUTO
    right_joint: str | None = None
    left_joint: str | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            numbers = value if isinstance(value, tuple) else (value,)
            floats = [v for v in numbers if isinstance(v, float)]
            if not all(math.isfinite(v) and v >= 0.0 for v in floats):
                raise UsageError(
                    f"EKF {f.name} must be a finite number, zero or positive (got {value})."
                )
        for name in ("wheel_radius_m", "half_track_m"):
            value = getattr(self, name)
            if value is not None and not value > 0.0:
                raise UsageError(f"EKF {name} must be positive metres (got {value}).")
        if not 0.0 < self.gate_probability <= 1.0:
            raise UsageError(
                f"EKF gate_probability must be in (0, 1] (got {self.gate_probability}); "
                "use 1.0 to switch the NIS gate off."
            )
        if self.gyro_gate_probability is not None and not 0.0 < self.gyro_gate_probability <= 1.0:
            raise UsageError(
                f"EKF gyro_gate_probability must be in (0, 1] or none (got "
                f"{self.gyro_gate_probability}); 1.0 switches the gyro's gate off."
            )
        # A mode given by its value (as options_from_strings does) becomes the enum member.
        mode: type[StrEnum]
        for name, mode in (("radius_scale", RadiusScale), ("use_odom_twist", OdomTwistUse)):
            value = getattr(self, name)
            try:
                object.__setattr__(self, name, mode(value))
            except ValueError:
                raise UsageError(f"EKF {name} must be {_one_of(mode)} (got {value!r}).") from None


def options_from_strings(pairs: dict[str, str], base: EkfOptions | None = None) -> EkfOptions:
    """EkfOptions from KEY=VALUE text (the CLI's --ekf-option); unknown keys are errors.

    Numbers as written, booleans true/false, tuples comma separated, "none" for None, modes
    by their value (radius_scale=estimate).
    """
    import dataclasses
    import typing

    base = base or EkfOptions()
    hints = typing.get_type_hints(EkfOptions)
    values: dict[str, Any] = {}
    for key, text in pairs.items():
        if key not in hints:
            raise UsageError(f"Unknown EKF option '{key}'; known: {', '.join(sorted(hints))}.")
        hint = str(hints[key])
        raw = text.strip()
        try:
            if raw.lower() == "none" and "None" in hint:
                values[key] = None
            elif "bool" in hint:
                if raw.lower() not in ("true", "false"):
                    raise ValueError(raw)
                values[key] = raw.lower() == "true"
            elif "tuple" in hint:
                values[key] = tuple(float(v) for v in raw.split(","))
            elif "float" in hint:
                values[key] = float(raw)
            else:
                values[key] = raw
        except ValueError:
            raise UsageError(
                f"EKF option {key}={text!r}: expected a value of type {hint}."
            ) from None
    return dataclasses.replace(base, **values)


@dataclass(frozen=True, slots=True, kw_only=True)
class Events:
    """Measurements merged in stamp order.

    t_ns : int64 (N,); kind : int64 (N,) of `Sensor`; z, r_var : float64 (N, 2) measurement and
    diagonal noise variance (unused second column is 0 for 1-D measurements).
    """

    t_ns: np.ndarray
    kind: np.ndarray
    z: np.ndarray
    r_var: np.ndarray

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])


@dataclass(frozen=True, slots=True, kw_only=True)
class FilterSetup:
    """Everything both filter implementations need, as plain arrays and numbers.

    x0 (n,), P0 (n, n) : the prior; params : float64 (len(Param),), laid out as `Param`;
    idx_radius, idx_track : state indices of the radius and track scales or -1.
    """

    x0: np.ndarray
    P0: np.ndarray
    params: np.ndarray
    idx_radius: int
    idx_track: int

    @property
    def n(self) -> int:
        return int(self.x0.shape[0])

    @property
    def travel_scale_idx(self) -> int:
        """The radius-scale index in "unobserved" mode (it scales the travel), else -1."""
        unobserved = self.params[Param.RADIUS_UNOBSERVED] > 0.0
        return self.idx_radius if self.idx_radius >= 0 and unobserved else -1

    @property
    def states(self) -> list[State]:
        return [State(i) for i in range(self.n) if i < CORE_STATES] + [
            s
            for s, idx in (
                (State.RADIUS_SCALE, self.idx_radius),
                (State.TRACK_SCALE, self.idx_track),
            )
            if idx >= 0
        ]


@dataclass(frozen=True, slots=True, kw_only=True)
class FilterRun:
    """Filter output at every event.

    t_ns (N,); x (N, n) posterior; P (N, n, n) posterior covariance; dt_s (N,) interval from
    the previous event; nis (N,); accepted (N,) bool (False: rejected by the gate).
    """

    t_ns: np.ndarray
    kind: np.ndarray
    x: np.ndarray
    P: np.ndarray
    dt_s: np.ndarray
    nis: np.ndarray
    accepted: np.ndarray


@dataclass(frozen=True, slots=True, kw_only=True)
class SmootherRun:
    """RTS smoother output: t_ns (N,), x (N, n), P (N, n, n)."""

    t_ns: np.ndarray
    x: np.ndarray
    P: np.ndarray


# --- model: the one definition both implementations follow ------------------------------------


def predict_state(x: np.ndarray, dt_s: float, travel_scale_idx: int = -1) -> np.ndarray:
    """Unicycle, constant v and omega over dt, midpoint heading (second order); shape (n,).

    travel_scale_idx : index of the radius scale k when it is "unobserved" (`FilterSetup.
        travel_scale_idx`): the state v is then the nominal-radius encoder speed and the
        distance travelled is k v dt. -1: v is the speed itself.
    """
    out = x.copy()
    heading = x[State.YAW_RAD] + 0.5 * x[State.OMEGA_RADPS] * dt_s
    v = x[State.V_MPS] * (x[travel_scale_idx] if travel_scale_idx >= 0 else 1.0)
    out[State.X_M] = x[State.X_M] + v * dt_s * np.cos(heading)
    out[State.Y_M] = x[State.Y_M] + v * dt_s * np.sin(heading)
    out[State.YAW_RAD] = x[State.YAW_RAD] + x[State.OMEGA_RADPS] * dt_s
    return out


def predict_jacobian(x: np.ndarray, dt_s: float, travel_scale_idx: int = -1) -> np.ndarray:
    """d predict_state / d x, shape (n, n)."""
    n = x.shape[0]
    F = np.eye(n)
    heading = x[State.YAW_RAD] + 0.5 * x[State.OMEGA_RADPS] * dt_s
    c, s = np.cos(heading), np.sin(heading)
    k = x[travel_scale_idx] if travel_scale_idx >= 0 else 1.0
    v = k * x[State.V_MPS]
    F[State.X_M, State.YAW_RAD] = -v * dt_s * s
    F[State.X_M, State.V_MPS] = k * dt_s * c
    F[State.X_M, State.OMEGA_RADPS] = -v * dt_s * s * 0.5 * dt_s
    F[State.Y_M, State.YAW_RAD] = v * dt_s * c
    F[State.Y_M, State.V_MPS] = k * dt_s * s
    F[State.Y_M, State.OMEGA_RADPS] = v * dt_s * c * 0.5 * dt_s
    F[State.YAW_RAD, State.OMEGA_RADPS] = dt_s
    if travel_scale_idx >= 0:
        F[State.X_M, travel_scale_idx] = x[State.V_MPS] * dt_s * c
        F[State.Y_M, travel_scale_idx] = x[State.V_MPS] * dt_s * s
    return F


def process_noise(setup: FilterSetup, dt_s: float) -> np.ndarray:
    """Q for an interval dt: random walks of v, omega, bias and the scales, shape (n, n)."""
    p = setup.params
    Q = np.zeros((setup.n, setup.n))
    Q[State.V_MPS, State.V_MPS] = p[Param.ACCEL_PSD_M2PS3] * dt_s
    Q[State.OMEGA_RADPS, State.OMEGA_RADPS] = p[Param.YAW_ACCEL_PSD_RAD2PS3] * dt_s
    Q[State.GYRO_BIAS_RADPS, State.GYRO_BIAS_RADPS] = p[Param.GYRO_BIAS_PSD_RAD2PS3] * dt_s
    if setup.idx_radius >= 0:
        Q[setup.idx_radius, setup.idx_radius] = p[Param.RADIUS_SCALE_PSD_1PS] * dt_s
    if setup.idx_track >= 0:
        Q[setup.idx_track, setup.idx_track] = p[Param.TRACK_SCALE_PSD_1PS] * dt_s
    return Q


def measure(setup: FilterSetup, kind: int, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Predicted measurement h(x) (m,) and its Jacobian H (m, n) for a `Sensor` kind."""
    n = setup.n
    if kind == Sensor.GYRO:
        H = np.zeros((1, n))
        H[0, State.OMEGA_RADPS] = 1.0
        H[0, State.GYRO_BIAS_RADPS] = 1.0
        return np.array([x[State.OMEGA_RADPS] + x[State.GYRO_BIAS_RADPS]]), H
    if kind == Sensor.ODOM_TWIST:
        H = np.zeros((2, n))
        H[0, State.V_MPS] = 1.0
        H[1, State.OMEGA_RADPS] = 1.0
        return np.array([x[State.V_MPS], x[State.OMEGA_RADPS]]), H
    r0, c0 = setup.params[Param.WHEEL_RADIUS_M], setup.params[Param.HALF_TRACK_M]
    # Unobserved radius scale: the encoders measure the nominal-radius speed v (the state).
    observed = setup.idx_radius >= 0 and setup.travel_scale_idx < 0
    kr = x[setup.idx_radius] if observed else 1.0
    kt = x[setup.idx_track] if setup.idx_track >= 0 else 1.0
    r, c = r0 * kr, c0 * kt
    v, w = x[State.V_MPS], x[State.OMEGA_RADPS]
    # Right wheel faster -> positive yaw (docs/MODEL.md: wheel 1 right, the thesis's eq. 3.6
    # with its yaw terms restored).
    h = np.array([(v + w * c) / r, (v - w * c) / r])
    H = np.zeros((2, n))
    H[0, State.V_MPS] = 1.0 / r
    H[1, State.V_MPS] = 1.0 / r
    H[0, State.OMEGA_RADPS] = c / r
    H[1, State.OMEGA_RADPS] = -c / r
    if observed:
        H[0, setup.idx_radius] = -h[0] / kr
        H[1, setup.idx_radius] = -h[1] / kr
    if setup.idx_track >= 0:
        H[0, setup.idx_track] = w * c0 / r
        H[1, setup.idx_track] = -w * c0 / r
    return h, H


# --- building the measurement stream -----------------------------------------------------------


def encoder_rate_var(dt_s: _F, counts_per_rev: int, slip_std_radps: float) -> _F:
    """Variance of a wheel rate from two encoder readings dt_s apart (float or array): the
    difference of two uniform rounding errors of one count, (2 pi / counts / dt)^2 / 6, plus
    the slip noise."""
    q = 2.0 * np.pi / counts_per_rev
    return (q / dt_s) ** 2 / 6.0 + slip_std_radps**2


def _median_period_s(t_ns: np.ndarray) -> float:
    d = np.diff(t_ns)
    d = d[d > 0]
    return float(np.median(d)) * 1e-9 if d.size else 0.01


@dataclass(frozen=True, slots=True, kw_only=True)
class PreparedInputs:
    """The merged measurement stream, the filter setup, and counts of what was dropped.

    increments : the encoder increments (dead reckoning's input), None when the twist is used;
    resolved : the configuration as metrics.json reports it (`estimators.ekf.config`).
    """

    events: Events
    setup: FilterSetup
    increments: WheelIncrements | None
    dropped: dict[str, int]
    resolved: dict[str, Any]


def prepare(
    *,
    robot: Robot | None,
    joint_states: TopicData | None,
    imu: TopicData | None,
    wheel_odom: TopicData | None,
    options: EkfOptions,
) -> PreparedInputs:
    """Build the time-ordered measurement stream and the filter setup.

    Mode "auto": the encoders when the geometry is known (robot or options), else the odometry
    twist. Raises UsageError when only encoders are usable and no geometry is given.
    """
    radius = options.wheel_radius_m
    half_track = options.half_track_m
    if robot is not None:
        radius = radius if radius is not None else robot.geometry.drive_wheel_radius_m
        half_track = half_track if half_track is not None else robot.geometry.half_track_m
    geometry_known = radius is not None and half_track is not None
    twist_use = options.use_odom_twist
    use_enc = joint_states is not None and twist_use != OdomTwistUse.ALWAYS
    # auto: encoders when they can be used (geometry known), else the odometry twist.
    if use_enc and not geometry_known and twist_use == OdomTwistUse.AUTO and wheel_odom is not None:
        use_enc = False
    use_twist = wheel_odom is not None and (
        twist_use == OdomTwistUse.ALWAYS or (twist_use == OdomTwistUse.AUTO and not use_enc)
    )
    if use_enc and not geometry_known:
        raise UsageError(
            "Encoder fusion needs the drive-wheel radius and half track: give --robot FILE, or "
            "--wheel-radius-m and --half-track-m (EKF options wheel_radius_m, half_track_m)."
        )
    parts_t: list[np.ndarray] = []
    parts_k: list[np.ndarray] = []
    parts_z: list[np.ndarray] = []
    parts_r: list[np.ndarray] = []
    dropped: dict[str, int] = {}
    increments = None
    if use_enc:
        assert joint_states is not None and radius is not None
        inc = wheel_increments(
            joint_states, right_joint=options.right_joint, left_joint=options.left_joint
        )
        increments = inc
        dropped["joint_states samples (non-finite or out of order)"] = inc.dropped
        dt = (inc.t1_ns - inc.t0_ns) * 1e-9
        z = np.column_stack([inc.dtheta_right_rad / dt, inc.dtheta_left_rad / dt])
        counts = robot.sensors.encoders.counts_per_rev if robot is not None else 4096
        var = encoder_rate_var(dt, counts, options.encoder_slip_std_radps)
        parts_t.append(inc.t0_ns + (inc.t1_ns - inc.t0_ns) // 2)
        parts_k.append(np.full(len(dt), Sensor.ENCODERS, dtype=np.int64))
        parts_z.append(z)
        parts_r.append(np.column_stack([var, var]))
    if use_twist:
        assert wheel_odom is not None
        v = wheel_odom.column("twist.twist.linear.x")
        w = wheel_odom.column("twist.twist.angular.z")
        ok = np.isfinite(v) & np.isfinite(w)
        dropped["odom twist samples (non-finite)"] = int((~ok).sum())
        sv, sw = options.odom_twist_std
        parts_t.append(wheel_odom.stamp_ns[ok].astype(np.int64))
        parts_k.append(np.full(int(ok.sum()), Sensor.ODOM_TWIST, dtype=np.int64))
        parts_z.append(np.column_stack([v[ok], w[ok]]))
        parts_r.append(np.tile([sv**2, sw**2], (int(ok.sum()), 1)))
    gyro_std = options.gyro_std_radps
    if imu is not None:
        g = imu.column("angular_velocity.z")
        ok = np.isfinite(g)
        dropped["imu samples (non-finite)"] = int((~ok).sum())
        if gyro_std is None:
            rate = 1.0 / _median_period_s(imu.stamp_ns)
            density = robot.sensors.imu.gyro_noise_density_radps_per_sqrthz if robot else 2.4e-4
            gyro_std = density * np.sqrt(rate)
        parts_t.append(imu.stamp_ns[ok].astype(np.int64))
        parts_k.append(np.full(int(ok.sum()), Sensor.GYRO, dtype=np.int64))
        parts_z.append(np.column_stack([g[ok], np.zeros(int(ok.sum()))]))
        parts_r.append(np.tile([gyro_std**2, 0.0], (int(ok.sum()), 1)))
    if not parts_t:
        raise UsageError("The EKF needs encoders or an odometry twist; the log has neither.")
    t = np.concatenate(parts_t)
    order = np.argsort(t, kind="stable")  # time order; ties keep the stream order above
    events = Events(
        t_ns=t[order],
        kind=np.concatenate(parts_k)[order],
        z=np.concatenate(parts_z)[order],
        r_var=np.concatenate(parts_r)[order],
    )

    bias_psd = options.gyro_bias_psd_rad2ps3
    if bias_psd is None:
        bias_psd = (
            robot.sensors.imu.gyro_bias_random_walk_radps2_per_sqrthz if robot else 2e-5
        ) ** 2
    bias0 = options.gyro_bias_initial_std_radps
    if bias0 is None:
        bias0 = robot.sensors.imu.gyro_bias_initial_std_radps if robot else 5e-3
    n = CORE_STATES
    idx_r = idx_t = -1
    radius_mode = options.radius_scale
    if radius_mode != RadiusScale.OFF and use_enc:
        idx_r, n = n, n + 1
    if options.estimate_track_scale and use_enc:
        idx_t, n = n, n + 1
    x0 = np.zeros(n)
    std0 = [*options.initial_pose_std, *options.initial_rate_std, max(bias0, 1e-9)]
    if idx_r >= 0:
        std0.append(options.radius_scale_initial_std)
    if idx_t >= 0:
        std0.append(options.scale_initial_std)
    for idx in (idx_r, idx_t):
        if idx >= 0:
            x0[idx] = 1.0
    gate = [np.inf, np.inf]
    if options.gate_probability < 1.0:
        gate = [float(chi2_ppf(options.gate_probability, d)) for d in (1, 2)]
    p_gyro = options.gyro_gate_probability
    if p_gyro is not None:  # the 1-dof gate is the gyro's (the only 1-dof measurement)
        gate[0] = float(chi2_ppf(p_gyro, 1)) if p_gyro < 1.0 else np.inf
    values = {
        Param.WHEEL_RADIUS_M: radius if radius is not None else 1.0,
        Param.HALF_TRACK_M: half_track if half_track is not None else 1.0,
        Param.ACCEL_PSD_M2PS3: options.accel_psd_m2ps3,
        Param.YAW_ACCEL_PSD_RAD2PS3: options.yaw_accel_psd_rad2ps3,
        Param.GYRO_BIAS_PSD_RAD2PS3: bias_psd,
        Param.TRACK_SCALE_PSD_1PS: options.scale_psd_1ps,
        Param.GATE_1DOF: gate[0],
        Param.GATE_2DOF: gate[1],
        Param.RADIUS_UNOBSERVED: 1.0 if radius_mode == RadiusScale.UNOBSERVED else 0.0,
        Param.RADIUS_SCALE_PSD_1PS: options.radius_scale_psd_1ps,
    }
    params = np.array([values[p] for p in Param])
    setup = FilterSetup(
        x0=x0, P0=np.diag(np.square(std0)), params=params, idx_radius=idx_r, idx_track=idx_t
    )
    resolved = {
        "mode": FusionMode.ENCODERS if use_enc else FusionMode.ODOM_TWIST,
        "uses_gyro": imu is not None,
        "wheel_radius_m": radius,
        "half_track_m": half_track,
        "gyro_std_radps": gyro_std,
        "gyro_bias_psd_rad2ps3": bias_psd,
        "gate_probability": options.gate_probability,
        "gyro_gate_probability": options.gyro_gate_probability,
        "radius_scale": radius_mode if idx_r >= 0 else RadiusScale.OFF,
        "states": [s.name.lower() for s in setup.states],
    }
    return PreparedInputs(
        events=events,
        setup=setup,
        increments=increments,
        dropped=dropped,
        resolved=resolved,
    )


# --- the reference implementation: filterpy ----------------------------------------------------


def run_reference(events: Events, setup: FilterSetup) -> FilterRun:
    """The filter on filterpy's ExtendedKalmanFilter (slow: ~50 µs a step). The tested reference."""
    from filterpy.kalman import ExtendedKalmanFilter

    n, N = setup.n, len(events)
    ekf = ExtendedKalmanFilter(dim_x=n, dim_z=2)
    dt_holder = [0.0]

    ik = setup.travel_scale_idx

    def predict_x(u: Any = 0) -> None:
        ekf.x = predict_state(ekf.x[:, 0], dt_holder[0], ik)[:, None]

    ekf.predict_x = predict_x
    ekf.x = setup.x0.copy()[:, None]
    ekf.P = setup.P0.copy()
    xs = np.empty((N, n))
    Ps = np.empty((N, n, n))
    dts = np.zeros(N)
    nis = np.zeros(N)
    accepted = np.ones(N, dtype=bool)
    t_prev = events.t_ns[0] if N else 0
    for k in range(N):
        dt = (int(events.t_ns[k]) - int(t_prev)) * 1e-9
        t_prev = events.t_ns[k]
        dts[k] = dt
        if dt > 0.0:
            ekf.F = predict_jacobian(ekf.x[:, 0], dt, ik)
            ekf.Q = process_noise(setup, dt)
            dt_holder[0] = dt
            ekf.predict()
        kind = int(events.kind[k])
        m = MEASUREMENT_DOF[Sensor(kind)]
        z = events.z[k, :m][:, None]
        R = np.diag(events.r_var[k, :m])
        h, H = measure(setup, kind, ekf.x[:, 0])
        y = z - h[:, None]
        S = H @ ekf.P @ H.T + R
        nis[k] = float(y[:, 0] @ np.linalg.solve(S, y[:, 0]))
        if nis[k] > setup.params[Param.GATE_1DOF if m == 1 else Param.GATE_2DOF]:
            accepted[k] = False
        else:
            ekf.dim_z = m
            ekf.update(
                z,
                lambda x, kind: measure(setup, kind, x[:, 0])[1],
                lambda x, kind: measure(setup, kind, x[:, 0])[0][:, None],
                R=R,
                args=(kind,),
                hx_args=(kind,),
            )
        xs[k] = ekf.x[:, 0]
        Ps[k] = ekf.P
    return FilterRun(
        t_ns=events.t_ns, kind=events.kind, x=xs, P=Ps, dt_s=dts, nis=nis, accepted=accepted
    )


def rts_smooth_reference(run: FilterRun, setup: FilterSetup) -> SmootherRun:
    """Backward RTS pass in numpy, over linearisations recomputed from the stored posteriors."""
    N = run.x.shape[0]
    xs = run.x.copy()
    Ps = run.P.copy()
    for k in range(N - 2, -1, -1):
        dt = run.dt_s[k + 1]
        F = predict_jacobian(run.x[k], dt, setup.travel_scale_idx)
        x_prior = predict_state(run.x[k], dt, setup.travel_scale_idx)
        P_prior = F @ run.P[k] @ F.T + process_noise(setup, dt)
        C = run.P[k] @ F.T @ np.linalg.inv(P_prior)
        xs[k] = run.x[k] + C @ (xs[k + 1] - x_prior)
        Ps[k] = run.P[k] + C @ (Ps[k + 1] - P_prior) @ C.T
    return SmootherRun(t_ns=run.t_ns, x=xs, P=Ps)


def in_metres(x: np.ndarray, P: np.ndarray, setup: FilterSetup) -> tuple[np.ndarray, np.ndarray]:
    """States (N, n) and covariances (N, n, n) with V_MPS the speed over ground, k v (copies).

    Only changes anything with an unobserved radius scale k (`FilterSetup.travel_scale_idx`),
    whose state v is the nominal-radius encoder speed: first order, var(k v) adds v^2 var(k).
    The tables and NEES apply the same transform on the fly (`ekf_compiled.block_summary_into`).
    """
    ik = setup.travel_scale_idx
    if ik < 0:
        return x, P
    v, k = x[:, State.V_MPS].copy(), x[:, ik].copy()
    xo = x.copy()
    xo[:, State.V_MPS] = k * v
    # J P J^T with J the identity but row V = (.., k at V, .., v at ik, ..): only row and
    # column V change.
    iv = int(State.V_MPS)
    k3, v3 = k[:, None], v[:, None]
    Po = P.copy()
    Po[:, iv, :] = k3 * Po[:, iv, :] + v3 * Po[:, ik, :]
    Po[:, :, iv] = k3 * Po[:, :, iv] + v3 * Po[:, :, ik]
    return xo, Po


# --- consistency against ground truth ----------------------------------------------------------


def truth_on(t_ns: np.ndarray, truth: TopicData) -> np.ndarray:
    """Ground truth (x, y, yaw, v, omega) interpolated linearly onto t_ns, shape (N, 5).

    The pose is re-expressed in the frame of truth's pose at t_ns[0] (the filter's odom
    origin); yaw is unwrapped before interpolating. Stamps outside truth's span give NaN.
    """
    tt = truth.stamp_ns.astype(np.int64)
    # A log's truth is in stamp order already: then the stable sort is the identity.
    order: slice | np.ndarray = slice(None)
    if (np.diff(tt) < 0).any():
        order = np.argsort(tt, kind="stable")
        tt = tt[order]
    px = truth.column("pose.pose.position.x")[order]
    py = truth.column("pose.pose.position.y")[order]
    qz = truth.column("pose.pose.orientation.z")[order]
    qw = truth.column("pose.pose.orientation.w")[order]
    qx = truth.column("pose.pose.orientation.x")[order]
    qy = truth.column("pose.pose.orientation.y")[order]
    yaw = np.unwrap(np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz)))
    cols = [px, py, yaw]
    for path in ("twist.twist.linear.x", "twist.twist.angular.z"):
        cols.append(truth.columns.get(path, np.full(len(tt), np.nan))[order])
    t0 = tt[0]
    q = (t_ns.astype(np.int64) - t0).astype(np.float64)
    base = (tt - t0).astype(np.float64)
    out = np.empty((len(q), len(cols)))
    for j, c in enumerate(cols):
        out[:, j] = np.interp(q, base, c, left=np.nan, right=np.nan)
    x0, y0, yaw0 = (np.interp(q[:1], base, c)[0] for c in cols[:3])
    c0, s0 = np.cos(yaw0), np.sin(yaw0)
    dx, dy = out[:, 0] - x0, out[:, 1] - y0
    out[:, 0], out[:, 1] = c0 * dx + s0 * dy, -s0 * dx + c0 * dy
    out[:, 2] = out[:, 2] - yaw0
    return out


_TRUTH_COLUMN = {State.X_M: 0, State.Y_M: 1, State.YAW_RAD: 2, State.V_MPS: 3, State.OMEGA_RADPS: 4}


def _nees_inputs(
    truth_xyyvw: np.ndarray | None, components: tuple[State, ...]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`ekf_compiled.block_summary_into`'s truth (N, 5), idx and truth_col: the states whose
    NEES is taken and their `truth_on` columns. Without truth: empty arrays (no NEES)."""
    with_truth = truth_xyyvw is not None and len(components) > 0
    truth = np.ascontiguousarray(truth_xyyvw if with_truth else np.empty((0, 5)), dtype=float)
    idx = np.asarray([int(c) for c in components] if with_truth else [], dtype=np.int64)
    truth_col = np.asarray([_TRUTH_COLUMN[c] for c in components] if with_truth else [], np.int64)
    return truth, idx, truth_col


@dataclass(frozen=True, slots=True, kw_only=True)
class EkfRuns:
    """The filter and smoother as `run` uses them (`run_lean`, `reference_runs`).

    filter_block, smoother_block : (2 n + 3, N) blocks of `ekf_compiled.block_summary_into`
    (states with the speed over ground, their std, the pose cross covariances); nees_filter,
    nees_smoother : (N,) per-event NEES (None without truth); the filter's dt_s, nis,
    accepted (N,) and its final state in metres (n,).
    """

    filter_block: np.ndarray
    smoother_block: np.ndarray
    nees_filter: np.ndarray | None
    nees_smoother: np.ndarray | None
    dt_s: np.ndarray
    nis: np.ndarray
    accepted: np.ndarray
    final_x: np.ndarray


def run_lean(
    events: Events,
    setup: FilterSetup,
    truth_xyyvw: np.ndarray | None = None,
    components: tuple[State, ...] = (),
    *,
    block: int = 8192,
    threads: int = 2,
) -> EkfRuns:
    """The compiled filter and smoother, summarised as they go, without keeping P.

    The filter runs in blocks of `block` events, keeping only each block's starting x, P; the
    backward pass re-runs the filter over each block from that checkpoint (the same kernel on
    the same inputs, so the same posteriors as the forward pass) and smooths it in place.
    Memory is O(block) for the covariances instead of N n^2 (n^2 floats per event: 0.55 GB
    for an hour at n = 8), for one more filter pass of CPU. Every output is the same in blocks
    as in one block holding the whole log (tests/estimators/test_ekf_memory.py).

    threads : 2 moves work off the recursion's path onto a second thread (the compiled
        kernels release the GIL): the tables and NEES of block k while the filter runs over
        block k + 1, and, going back, the re-run of block k - 1 and the smoother's tables of
        block k + 1 while block k is smoothed. Each block's arithmetic is the same either
        way, so the results do not depend on it; 1 runs everything on the calling thread.
    """
    N, n = len(events), setup.n
    ik = setup.travel_scale_idx
    t = events.t_ns.astype(np.int64)
    kind = events.kind.astype(np.int64)
    z = np.ascontiguousarray(events.z, dtype=np.float64)
    r = np.ascontiguousarray(events.r_var, dtype=np.float64)
    params = setup.params.astype(np.float64)
    ir, it = setup.idx_radius, setup.idx_track
    starts = np.arange(0, N, block)
    nb = len(starts)
    ck_x, ck_P = np.empty((nb, n)), np.empty((nb, n, n))
    # Three block buffers, block bi in buffer bi % 3: going back, block bi is smoothed while
    # bi - 1 is re-run and bi + 1 summarised. Each with the filter's running x, P.
    slots = 3
    xbs = [np.empty((block + 1, n)) for _ in range(slots)]
    Pbs = [np.empty((block + 1, n, n)) for _ in range(slots)]
    runs_x = [np.empty(n) for _ in range(slots)]
    runs_P = [np.empty((n, n)) for _ in range(slots)]
    dts, nis, acc = np.zeros(N), np.zeros(N), np.ones(N, dtype=bool)
    fblock, sblock = np.empty((2 * n + 3, N)), np.empty((2 * n + 3, N))
    truth, idx, truth_col = _nees_inputs(truth_xyyvw, components)
    nees_f = np.empty(N) if idx.size else None
    nees_s = np.empty(N) if idx.size else None

    def bounds(bi: int) -> tuple[int, int]:
        k0 = int(starts[bi])
        return k0, min(k0 + block, N)

    def segment(bi: int, slot: int) -> None:
        """The filter over block bi into buffer slot, from runs_x/P[slot] (left at its end)."""
        k0, k1 = bounds(bi)
        ekf_compiled.filter_range(
            t, kind, z, r, k0, k1, runs_x[slot], runs_P[slot], params, ir, it,
            xbs[slot], Pbs[slot], dts, nis, acc,
        )  # fmt: skip

    no_nees = np.empty(0)

    def summarise(bi: int, slot: int, out: np.ndarray, nees_out: np.ndarray | None) -> None:
        k0, k1 = bounds(bi)
        m = k1 - k0
        ekf_compiled.block_summary_into(
            xbs[slot][:m], Pbs[slot][:m], ik, out[:, k0:k1], truth[k0:k1], idx, truth_col,
            (no_nees if nees_out is None else nees_out)[k0:k1],
        )  # fmt: skip

    def rerun(bi: int, slot: int) -> None:
        runs_x[slot][:], runs_P[slot][:] = ck_x[bi], ck_P[bi]
        segment(bi, slot)

    def smooth(bi: int, slot: int, next_x: np.ndarray, next_P: np.ndarray) -> None:
        k0, k1 = bounds(bi)
        m = k1 - k0
        xb, Pb = xbs[slot], Pbs[slot]
        if k1 < N:  # the next block's first smoothed state closes this block's recursion
            xb[m], Pb[m] = next_x, next_P
            ekf_compiled.smoother_inplace(
                xb[: m + 1], Pb[: m + 1], dts[k0 : k1 + 1], params, ir, it
            )
        else:
            ekf_compiled.smoother_inplace(xb[:m], Pb[:m], dts[k0:k1], params, ir, it)
        next_x[:], next_P[:] = xb[0], Pb[0]

    with ThreadPoolExecutor(max_workers=1) if threads > 1 else _Inline() as pool:
        # Forward: filter block bi (here) while earlier blocks are summarised (pool).
        busy: list[Future[None] | None] = [None] * slots  # the pool's last use of a buffer

        def free(slot: int) -> None:
            done = busy[slot]
            if done is not None:
                done.result()
                busy[slot] = None

        x, P = runs_x[0], runs_P[0]
        x[:], P[:] = setup.x0, setup.P0
        for bi in range(nb):
            slot = bi % slots
            free(slot)
            ck_x[bi], ck_P[bi] = x, P
            runs_x[slot][:], runs_P[slot][:] = x, P
            segment(bi, slot)
            x, P = runs_x[slot], runs_P[slot]
            busy[slot] = pool.submit(summarise, bi, slot, fblock, nees_f)
        for slot in range(slots):
            free(slot)
        final_x, _ = in_metres(x[None, :].copy(), P[None, :, :].copy(), setup)
        # Backward: smooth block bi (here) while the pool re-runs bi - 1 and summarises bi + 1.
        # The last block's filter posteriors are still in its buffer: no re-run.
        next_x, next_P = np.empty(n), np.empty((n, n))
        for bi in range(nb - 1, -1, -1):
            slot = bi % slots
            free(slot)  # re-run done
            if bi > 0:
                free((bi - 1) % slots)  # the summary of bi + 2 done
                busy[(bi - 1) % slots] = pool.submit(rerun, bi - 1, (bi - 1) % slots)
            smooth(bi, slot, next_x, next_P)
            busy[slot] = pool.submit(summarise, bi, slot, sblock, nees_s)
        for slot in range(slots):
            free(slot)
    return EkfRuns(
        filter_block=fblock,
        smoother_block=sblock,
        nees_filter=nees_f,
        nees_smoother=nees_s,
        dt_s=dts,
        nis=nis,
        accepted=acc,
        final_x=final_x[0],
    )


class _Inline:
    """A one-thread stand-in for ThreadPoolExecutor: runs each submitted call at once."""

    def __enter__(self) -> _Inline:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def submit(self, fn: Any, *args: Any) -> Future[None]:
        future: Future[None] = Future()
        future.set_result(fn(*args))
        return future


def reference_runs(
    events: Events,
    setup: FilterSetup,
    truth_xyyvw: np.ndarray | None = None,
    components: tuple[State, ...] = (),
) -> EkfRuns:
    """`run_lean`'s output from the reference: `run_reference` + `rts_smooth_reference` over
    the whole log (every posterior kept), summarised by the kernel `run_lean` uses per block."""
    frun = run_reference(events, setup)
    srun = rts_smooth_reference(frun, setup)
    N, n = len(events), setup.n
    truth, idx, truth_col = _nees_inputs(truth_xyyvw, components)

    def summary(x: np.ndarray, P: np.ndarray, nees_out: np.ndarray | None) -> np.ndarray:
        out = np.empty((2 * n + 3, N))
        ekf_compiled.block_summary_into(
            x, P, setup.travel_scale_idx, out, truth, idx, truth_col,
            np.empty(0) if nees_out is None else nees_out,
        )  # fmt: skip
        return out

    nees_f = np.empty(N) if idx.size else None
    nees_s = np.empty(N) if idx.size else None
    return EkfRuns(
        filter_block=summary(frun.x, frun.P, nees_f),
        smoother_block=summary(srun.x, srun.P, nees_s),
        nees_filter=nees_f,
        nees_smoother=nees_s,
        dt_s=frun.dt_s,
        nis=frun.nis,
        accepted=frun.accepted,
        final_x=in_metres(frun.x[-1:], frun.P[-1:], setup)[0][0],
    )


# --- tables and the estimator entry point ------------------------------------------------------


def _block_frame(t_ns: np.ndarray, block: np.ndarray, setup: FilterSetup) -> pd.DataFrame:
    """The estimate table from a (2 n + 3, N) block of `ekf_compiled.block_summary_into`
    (kept, not copied): t_ns, one column per state (yaw wrapped), <state>_std per state, and
    the pose covariances cov_x_m_y_m, cov_x_m_yaw_rad, cov_y_m_yaw_rad."""
    names = [s.name.lower() for s in setup.states]
    pose = ((State.X_M, State.Y_M), (State.X_M, State.YAW_RAD), (State.Y_M, State.YAW_RAD))
    # The pose block's cross terms, for error ellipses.
    cov_names = [f"cov_{a.name.lower()}_{b.name.lower()}" for a, b in pose]
    # One (columns, N) block, which pandas keeps as it is (a dict of columns is copied).
    block[State.YAW_RAD] = wrap_angle(block[State.YAW_RAD])
    df = pd.DataFrame(
        block.T, columns=[*names, *(f"{c}_std" for c in names), *cov_names], copy=False
    )
    df.insert(0, "t_ns", t_ns.astype(np.int64))
    return df


def last_per_stamp(table: pd.DataFrame, columns: list[str]) -> pd.DataFrame:
    """`columns` of the last row of each run of equal `t_ns`: the state after every
    measurement at that stamp (encoder and gyro stamps coincide, so the filter and smoother
    tables have a third more rows than stamps). A new frame, its index 0..n-1."""
    last = np.ones(len(table), dtype=bool)
    t = table["t_ns"].to_numpy()
    last[:-1] = t[1:] != t[:-1]
    return table.loc[last, columns].reset_index(drop=True)


def motion_frame(table: pd.DataFrame) -> pd.DataFrame:
    """The `motion` other estimators take: t_ns, x_m, y_m, yaw_rad, v_mps, omega_radps.

    One row per stamp, strictly increasing: where several measurements share a stamp, the
    state after the last of them.
    """
    return last_per_stamp(table, ["t_ns", "x_m", "y_m", "yaw_rad", "v_mps", "omega_radps"])


NAME = "ekf"
# The `AnalysisInputs` fields `run` reads.
READS = frozenset({"robot", "joint_states", "imu", "wheel_odom", "true_odom"})


def run(
    inputs: AnalysisInputs,
    *,
    options: EkfOptions | None = None,
    implementation: EkfImplementation = EkfImplementation.COMPILED,
    threads: int = 2,
) -> EkfResult:
    """The EKF estimator for analyze: filter, smoother, dead reckoning, NEES/NIS, ATE.

    Tables: `filter`, `smoother`, `dead_reckoning` (time series; the smoother's is the motion
    other estimators get, `EkfResult.motion`). threads: the compiled implementation's `run_lean`
    threads (1 or 2; the results are the same).
    """
    from amr_tool.estimators import metrics

    options = options or EkfOptions()
    if inputs.joint_states is None and inputs.wheel_odom is None:
        return EkfResult(
            skipped=f"needs {topics.JOINT_STATES} (encoders) or {topics.WHEEL_ODOM} (twist)",
        )
    geometry_known = inputs.robot is not None or (
        options.wheel_radius_m is not None and options.half_track_m is not None
    )
    if inputs.wheel_odom is None and not geometry_known:
        return EkfResult(
            skipped="needs the drive-wheel geometry for the encoders: a robot description "
            "(log metadata or --robot FILE) or --wheel-radius-m and --half-track-m",
        )
    prep = prepare(
        robot=inputs.robot,
        joint_states=inputs.joint_states,
        imu=inputs.imu,
        wheel_odom=inputs.wheel_odom,
        options=options,
    )
    setup = prep.setup
    ev = prep.events
    truth: np.ndarray | None = None
    comps: tuple[State, ...] = ()
    if inputs.true_odom is not None:
        truth = truth_on(ev.t_ns, inputs.true_odom)
        comps = (State.X_M, State.Y_M, State.YAW_RAD)
        if np.isfinite(truth[:, 3]).any():
            comps = (*comps, State.V_MPS, State.OMEGA_RADPS)
    # Tables, NEES and the motion handed on carry the speed over ground (`in_metres`, applied
    # on the fly).
    if implementation == EkfImplementation.COMPILED:
        runs = run_lean(ev, setup, truth, comps, threads=threads)
    else:
        runs = reference_runs(ev, setup, truth, comps)
    filt = _block_frame(ev.t_ns, runs.filter_block, setup)
    smooth = _block_frame(ev.t_ns, runs.smoother_block, setup)
    nis_all, accepted, x_end = runs.nis, runs.accepted, runs.final_x
    nees_f, nees_s = runs.nees_filter, runs.nees_smoother
    del runs
    has_truth, truth = truth is not None, None  # (N, 5): not needed past the NEES
    kinds = ev.kind
    filt["kind"] = kinds
    filt["nis"] = nis_all
    filt["accepted"] = accepted
    final_state = {s.name.lower(): float(x_end[i]) for i, s in enumerate(setup.states)}
    if nees_f is not None and nees_s is not None:
        # per step, for the viewer's NEES panel (read by estimators/analysis/recording.py)
        filt["nees"], smooth["nees"] = nees_f, nees_s
    if prep.increments is not None:
        p = prep.setup.params
        dr = dead_reckoning(
            prep.increments, float(p[Param.WHEEL_RADIUS_M]), float(p[Param.HALF_TRACK_M])
        )
    else:
        assert inputs.wheel_odom is not None
        dr = twist_dead_reckoning(inputs.wheel_odom)
    warnings: list[str] = []
    rejected: dict[str, int] = {}
    for sensor in Sensor:
        sel = kinds == sensor
        if sel.any():
            rejected[sensor.name.lower()] = int((~accepted[sel]).sum())
            if rejected[sensor.name.lower()]:
                warnings.append(
                    f"{rejected[sensor.name.lower()]} {sensor.name.lower()} measurements "
                    "rejected by the NIS gate"
                )
    warnings += [f"{n} {what} dropped" for what, n in prep.dropped.items() if n]
    nis_stats = {
        Sensor(k).name.lower(): chi_square_stat(nis_all[kinds == k], MEASUREMENT_DOF[Sensor(k)])
        for k in np.unique(kinds)
    }
    nees_stats = None
    trajectory = None
    if has_truth and nees_f is not None and nees_s is not None:
        nees_stats = (chi_square_stat(nees_f, len(comps)), chi_square_stat(nees_s, len(comps)))
        assert inputs.true_odom is not None
        trajectory = metrics.compare_trajectories(
            {"ekf": motion_frame(filt), "smoother": motion_frame(smooth), "dead_reckoning": dr},
            inputs.true_odom,
            alignments=("origin", "se2"),
        )
    return EkfResult(
        filter=filt,
        smoother=smooth,
        dead_reckoning=dr,
        config=prep.resolved,
        events=len(prep.events),
        rejected_by_gate=rejected,
        nis=nis_stats,
        final_state=final_state,
        nees_components=comps if nees_stats is not None else (),
        nees=nees_stats,
        trajectory=trajectory,
        warnings=tuple(warnings),
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class EkfResult:
    """The EKF estimator's outcome (`run`).

    filter, smoother : one row per measurement (several per stamp), the state in metres with
        its std and covariance columns; the filter's also `kind`, `nis`, `accepted` (and
        `nees` with a truth). dead_reckoning : the wheel-only pose, one row per stamp.
    config : the resolved configuration (mode, geometry, noise figures).
    events : measurements processed. rejected_by_gate : sensor -> count the NIS gate rejected.
    nis : sensor -> the NIS statistic. final_state : state name -> its last filtered value.
    nees_components, nees : the components the NEES covers and its (filter, smoother)
        statistics; () and None without a ground truth.
    trajectory : ATE and drift of the filter, smoother and dead reckoning against the ground
        truth (`metrics.compare_trajectories`); None without one.
    """

    skipped: str | None = None
    warnings: tuple[str, ...] = ()
    filter: pd.DataFrame | None = None
    smoother: pd.DataFrame | None = None
    dead_reckoning: pd.DataFrame | None = None
    config: dict[str, Any] = field(default_factory=dict)
    events: int = 0
    rejected_by_gate: dict[str, int] = field(default_factory=dict)
    nis: dict[str, ChiSquareStat] = field(default_factory=dict)
    final_state: dict[str, float] = field(default_factory=dict)
    nees_components: tuple[State, ...] = ()
    nees: tuple[ChiSquareStat, ChiSquareStat] | None = None
    trajectory: dict[str, Any] | None = None

    @property
    def name(self) -> str:
        return NAME

    def motion(self, *, causal: bool = False) -> Motion:
        """The motion other estimators take: the smoother's, or with `causal` the filter's
        (what an online filter had at each stamp). Needs the tables (`run`'s result)."""
        table = self.filter if causal else self.smoother
        if table is None:
            raise ValueError("the EKF result holds no tables (skipped, or let go of)")
        return Motion.from_frame(motion_frame(table))

    def to_metrics(self) -> dict[str, Any]:
        if self.skipped is not None:
            return {}
        m: dict[str, Any] = {
            "config": self.config,
            "events": self.events,
            "rejected_by_gate": self.rejected_by_gate,
            "nis": {sensor: stat.to_dict() for sensor, stat in self.nis.items()},
            "final_state": self.final_state,
        }
        if self.nees is not None:
            m["nees"] = {
                "components": [c.name.lower() for c in self.nees_components],
                "filter": self.nees[0].to_dict(),
                "smoother": self.nees[1].to_dict(),
            }
        if self.trajectory is not None:
            m["trajectory"] = self.trajectory
        return m

    def tables(self) -> dict[str, pd.DataFrame]:
        named = {
            "filter": self.filter,
            "smoother": self.smoother,
            "dead_reckoning": self.dead_reckoning,
        }
        return {name: df for name, df in named.items() if df is not None}

    def without_tables(self) -> EkfResult:
        return replace(self, filter=None, smoother=None, dead_reckoning=None)

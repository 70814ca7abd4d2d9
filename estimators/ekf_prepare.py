"""The EKF's inputs: the time-ordered measurement stream and the filter setup, from the topics.

`prepare` turns the drive-wheel joint positions (or an odometry twist) and the gyro into
`Events` (encoder rates at the interval midpoints, gyro z, twist) with their noise variances,
and resolves `EkfOptions` against the robot description into a `FilterSetup`: the prior and
the `Param` vector both filter implementations (`ekf_compiled`, `ekf_reference`) read.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.robot import Robot
from amr_tool.errors import UsageError
from amr_tool.estimators.consistency import chi2_ppf
from amr_tool.estimators.deadreckoning import WheelIncrements, wheel_increments
from amr_tool.estimators.ekf_compiled import CORE_STATES, Param, Sensor, State
from amr_tool.estimators.ekf_options import (
    EkfOptions,
    EncoderFusion,
    FusionMode,
    OdomTwistUse,
    RadiusScale,
)
from amr_tool.estimators.tilt import Tilt, tilt_of_imu

MEASUREMENT_DOF = {
    Sensor.ENCODERS: 2,
    Sensor.GYRO: 1,
    Sensor.ODOM_TWIST: 2,
    Sensor.ENC_SPEED: 1,
    Sensor.ENC_YAW_RATE: 1,
}

_F = TypeVar("_F", float, np.ndarray)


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


def encoder_rate_var(dt_s: _F, counts_per_rev: int, slip_std_radps: float) -> _F:
    """Variance of a wheel rate from two encoder readings dt_s apart (float or array): the
    difference of two uniform rounding errors of one count, (2 pi / counts / dt)^2 / 6, plus
    the slip noise."""
    q = 2.0 * np.pi / counts_per_rev
    return (q / dt_s) ** 2 / 6.0 + slip_std_radps**2


def resolve_encoder_fusion(options: EkfOptions, robot: Robot | None) -> EkfOptions:
    """Options with encoder_fusion "auto" settled: joint with a robot description, else
    components (`EkfOptions.encoder_fusion`)."""
    if options.encoder_fusion != EncoderFusion.AUTO:
        return options
    mode = EncoderFusion.JOINT if robot is not None else EncoderFusion.COMPONENTS
    return dataclasses.replace(options, encoder_fusion=mode)


def encoder_measurements(
    rate_right: np.ndarray, rate_left: np.ndarray, var: np.ndarray, options: EkfOptions
) -> list[tuple[Sensor, np.ndarray, np.ndarray]]:
    """The encoder events of wheel rates (M,) rad/s with per-wheel variance var (M,).

    "joint" (and "auto", which `resolve_encoder_fusion` settles first): one 2-dof ENCODERS
    event per interval. "components": an ENC_SPEED event
    z = (wR + wL) / 2 and an ENC_YAW_RATE event z = (wR - wL) / 2, in this order; for two
    independent wheels of equal variance the two are uncorrelated, each with variance var / 2,
    and the yaw rate's gets (encoder_yaw_slip_fraction (|wR| + |wL|) / 2)^2 on top. Returns
    (kind, z (M, 2), r_var (M, 2)) per kind, the unused second column 0.
    """
    zero = np.zeros(rate_right.shape[0])
    if options.encoder_fusion != EncoderFusion.COMPONENTS:
        return [
            (
                Sensor.ENCODERS,
                np.column_stack([rate_right, rate_left]),
                np.column_stack([var, var]),
            )
        ]
    half_sum = 0.5 * (rate_right + rate_left)
    half_diff = 0.5 * (rate_right - rate_left)
    slip = options.encoder_yaw_slip_fraction * 0.5 * (np.abs(rate_right) + np.abs(rate_left))
    return [
        (Sensor.ENC_SPEED, np.column_stack([half_sum, zero]), np.column_stack([0.5 * var, zero])),
        (
            Sensor.ENC_YAW_RATE,
            np.column_stack([half_diff, zero]),
            np.column_stack([0.5 * var + slip**2, zero]),
        ),
    ]


def project_wheel_rates(
    rates: np.ndarray, var: np.ndarray, tilt: Tilt, t_ns: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Wheel rates (M, 2) rad/s (right, left) with per-wheel variance var (M,), projected onto
    the horizontal plane at t_ns (M,) (`estimators/tilt.py`): the half sum (the speed) times
    cos(pitch), the half difference (the yaw rate) times cos(roll) / cos(pitch).

    Each projected rate's variance is var (cp^2 + kw^2) / 2; the small correlation the
    projection gives the two wheels, var (cp^2 - kw^2) / 2 (-3 % of var at 10 deg of pitch),
    is dropped, as the filter takes the wheels' noise as diagonal.
    """
    cp, kw = tilt.factors_at(t_ns)
    half_sum = 0.5 * (rates[:, 0] + rates[:, 1]) * cp
    half_diff = 0.5 * (rates[:, 0] - rates[:, 1]) * kw
    out = np.column_stack([half_sum + half_diff, half_sum - half_diff])
    return out, var * 0.5 * (cp**2 + kw**2)


def _tilt(
    imu: TopicData | None,
    joint_states: TopicData | None,
    wheel_odom: TopicData | None,
    radius: float | None,
    options: EkfOptions,
) -> Tilt | None:
    """Roll and pitch for the projection (`estimators/tilt.py`), the accelerometer's
    low-dynamics test on the wheels' distance (the encoders', else the twist's integral)."""
    path = None
    if joint_states is not None and radius is not None:
        inc = wheel_increments(
            joint_states, right_joint=options.right_joint, left_joint=options.left_joint
        )
        ds = 0.5 * radius * (inc.dtheta_right_rad + inc.dtheta_left_rad)
        path = (inc.t1_ns.astype(np.int64), np.cumsum(ds))
    elif wheel_odom is not None:
        t = wheel_odom.stamp_ns.astype(np.int64)
        v = np.nan_to_num(wheel_odom.column("twist.twist.linear.x"))
        ds = np.concatenate([[0.0], 0.5 * (v[1:] + v[:-1]) * np.diff(t) * 1e-9])
        path = (t, np.cumsum(ds))
    return tilt_of_imu(
        imu,
        options.tilt,
        accel_tolerance_mps2=options.tilt_accel_tolerance_mps2,
        gyro_tolerance_radps=options.tilt_gyro_tolerance_radps,
        time_constant_s=options.tilt_time_constant_s,
        path_tolerance_mps2=options.tilt_path_tolerance_mps2,
        path=path,
        min_tilt_rad=float(np.radians(options.tilt_min_deg)),
    )


def tilt_summary(tilt: Tilt | None, options: EkfOptions) -> dict[str, Any] | None:
    """What metrics.json says of the tilt projection (`estimators.ekf.config.tilt`)."""
    if tilt is None:
        return None
    return {
        "requested": str(options.tilt),
        "source": tilt.source,
        "used_fraction": round(tilt.used_fraction, 4),
        "max_abs_pitch_deg": float(np.degrees(np.max(np.abs(tilt.pitch_rad)))),
        "max_abs_roll_deg": float(np.degrees(np.max(np.abs(tilt.roll_rad)))),
    }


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
    options = resolve_encoder_fusion(options, robot)
    radius = options.wheel_radius_m
    half_track = options.half_track_m
    cal = robot.calibration if robot is not None else None
    # A calibrated robot's encoders: the mean rolling radius and the effective track, the
    # wheels' radii apart folded into the angles below (unless the options name a geometry).
    wheel_factors = (1.0, 1.0)
    if cal is not None and radius is None:
        radius = 0.5 * (cal.right_wheel_radius_m + cal.left_wheel_radius_m)
        wheel_factors = (cal.right_wheel_radius_m / radius, cal.left_wheel_radius_m / radius)
    if cal is not None and half_track is None:
        half_track = 0.5 * cal.effective_track_m
    if robot is not None:
        radius = radius if radius is not None else robot.geometry.drive_wheel_radius_m
        half_track = half_track if half_track is not None else robot.geometry.half_track_m
    imu_offset_s = options.imu_time_offset_s
    if imu_offset_s is None:
        imu_offset_s = cal.imu_time_offset_s if cal is not None else 0.0
    gyro_scale = options.gyro_scale
    if gyro_scale is None:
        gyro_scale = cal.gyro_scale if cal is not None else 1.0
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
    tilt = _tilt(
        imu, joint_states if use_enc else None, wheel_odom if use_twist else None, radius, options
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
        if wheel_factors != (1.0, 1.0):
            inc = dataclasses.replace(
                inc,
                dtheta_right_rad=inc.dtheta_right_rad * wheel_factors[0],
                dtheta_left_rad=inc.dtheta_left_rad * wheel_factors[1],
            )
        increments = inc
        dropped["joint_states samples (non-finite or out of order)"] = inc.dropped
        dt = (inc.t1_ns - inc.t0_ns) * 1e-9
        z = np.column_stack([inc.dtheta_right_rad / dt, inc.dtheta_left_rad / dt])
        counts = robot.sensors.encoders.counts_per_rev if robot is not None else 4096
        var = encoder_rate_var(dt, counts, options.encoder_slip_std_radps)
        var = np.broadcast_to(var, dt.shape)
        t_mid = inc.t0_ns + (inc.t1_ns - inc.t0_ns) // 2
        if tilt is not None:
            z, var = project_wheel_rates(z, var, tilt, t_mid)
        for kind, zk, rk in encoder_measurements(z[:, 0], z[:, 1], var, options):
            parts_t.append(t_mid)
            parts_k.append(np.full(len(dt), kind, dtype=np.int64))
            parts_z.append(zk)
            parts_r.append(rk)
    if use_twist:
        assert wheel_odom is not None
        v = wheel_odom.column("twist.twist.linear.x")
        w = wheel_odom.column("twist.twist.angular.z")
        ok = np.isfinite(v) & np.isfinite(w)
        dropped["odom twist samples (non-finite)"] = int((~ok).sum())
        sv, sw = options.odom_twist_std
        t_odom = wheel_odom.stamp_ns[ok].astype(np.int64)
        cp, kw = tilt.factors_at(t_odom) if tilt is not None else (1.0, 1.0)
        parts_t.append(t_odom)
        parts_k.append(np.full(int(ok.sum()), Sensor.ODOM_TWIST, dtype=np.int64))
        parts_z.append(np.column_stack([v[ok] * cp, w[ok] * kw]))
        r_twist = np.tile([sv**2, sw**2], (int(ok.sum()), 1))
        if tilt is not None:
            r_twist = r_twist * np.column_stack([cp**2, kw**2])
        parts_r.append(r_twist)
    gyro_std = options.gyro_std_radps
    if imu is not None:
        g = imu.column("angular_velocity.z")
        if gyro_scale != 1.0:
            g = g / gyro_scale
        ok = np.isfinite(g)
        dropped["imu samples (non-finite)"] = int((~ok).sum())
        if gyro_std is None:
            rate = 1.0 / _median_period_s(imu.stamp_ns)
            density = robot.sensors.imu.gyro_noise_density_radps_per_sqrthz if robot else 2.4e-4
            gyro_std = density * np.sqrt(rate)
        if tilt is not None:  # the body-z rate as the yaw rate (estimators/tilt.py)
            g = g * tilt.factors_at(imu.stamp_ns.astype(np.int64))[1]
        t_imu = imu.stamp_ns[ok].astype(np.int64)
        if imu_offset_s != 0.0:
            t_imu = t_imu - np.int64(round(imu_offset_s * 1e9))
        parts_t.append(t_imu)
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
    gate_enc_1dof = gate[0]  # the encoder components': gate_probability at 1 dof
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
        Param.GATE_ENC_1DOF: gate_enc_1dof,
        Param.WHEEL_FALLBACK: (
            float(chi2_ppf(options.wheel_fallback_gate_probability, 1))
            if options.encoder_wheel_fallback
            else 0.0
        ),
        Param.FALLBACK_STREAK_S: options.wheel_fallback_max_streak_s,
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
        "encoder_fusion": options.encoder_fusion if use_enc else None,
        "encoder_wheel_fallback": (
            options.encoder_wheel_fallback
            if use_enc and options.encoder_fusion == EncoderFusion.JOINT
            else None
        ),
        "encoder_yaw_slip_fraction": (
            options.encoder_yaw_slip_fraction
            if use_enc and options.encoder_fusion == EncoderFusion.COMPONENTS
            else None
        ),
        "states": [s.name.lower() for s in setup.states],
        "tilt": tilt_summary(tilt, options),
    }
    if (imu_offset_s, gyro_scale, wheel_factors) != (0.0, 1.0, (1.0, 1.0)):
        # a calibrated robot (or options): said only then, so other outputs stay as they were
        resolved["calibration"] = {
            "imu_time_offset_s": imu_offset_s,
            "gyro_scale": gyro_scale,
            "wheel_radius_factors_right_left": list(wheel_factors),
        }
    return PreparedInputs(
        events=events,
        setup=setup,
        increments=increments,
        dropped=dropped,
        resolved=resolved,
    )

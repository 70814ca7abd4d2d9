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

from amr_tool.datasets.frames import wrap_rad, yaw_from_quat_xyzw
from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.robot import Robot
from amr_tool.errors import UsageError
from amr_tool.estimators.consistency import chi2_ppf
from amr_tool.estimators.deadreckoning import WheelIncrements, wheel_increments
from amr_tool.estimators.ekf_compiled import CORE_STATES, Param, Sensor, State
from amr_tool.estimators.ekf_options import (
    CovarianceSource,
    EkfOptions,
    EncoderFusion,
    FusionMode,
    ImuOrientation,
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
    Sensor.ODOM_SPEED: 1,
    Sensor.ODOM_YAW_RATE: 1,
    Sensor.IMU_YAW: 1,
}

NOT_MEASURED_VARIANCE = 1e3  # robot_localization: a variance this large: "not measured"
# Diagonal elements of the covariances the EKF reads, in the full row-major arrays; the reader
# may hold just these (inputs.UNREAD_FIELDS: "field[i,j]" reads elements i, j only).
_TWIST_ELEMENTS = {"v": 0, "omega": 35}
_IMU_ELEMENTS = {"x": 0, "y": 4, "z": 8}


def covariance_element(
    topic: TopicData, field: str, full: dict[str, int], name: str
) -> np.ndarray | None:
    """One diagonal element (N,) of a row-major covariance column (full width, or only the
    elements of `full`, in its order, as the reader's element subsets give), and its first
    element's absent marker folded in (NaN where element 0 is -1); None: not read."""
    cov = topic.columns.get(field)
    if cov is None or cov.ndim != 2 or cov.shape[1] == 0:
        return None
    keys = list(full)
    if cov.shape[1] == len(keys):
        col = keys.index(name)
    elif cov.shape[1] > full[name]:
        col = full[name]
    else:
        return None
    out = cov[:, col].astype(np.float64, copy=True)
    out[cov[:, 0] == -1.0] = np.nan
    return out


@dataclass(frozen=True, slots=True, kw_only=True)
class Variances:
    """Per-sample variances of one measured component under `EkfOptions.covariance`.

    var : float64 (N,), the variance to fuse with; measured : bool (N,), False where the
    message says the component is not measured (>= 1e3); counts : how many samples took each
    source (message, options: absent or unknown, not_measured)."""

    var: np.ndarray
    measured: np.ndarray
    counts: dict[str, int]

    @property
    def source(self) -> str:
        """ "message", "options" or "message+options" (mixed), for metrics.json."""
        used = [k for k in ("message", "options") if self.counts[k]]
        return "+".join(used) if used else "options"


def message_variances(
    stated: np.ndarray | None, fallback: float, n: int, options: EkfOptions
) -> Variances:
    """robot_localization's conventions on stated variances (N,) (NaN: the covariance is absent,
    its first element -1): absent, zero or non-finite -> the option's `fallback`; >= 1e3 ->
    not measured; else the message's, floored at `options.covariance_floor`. With covariance
    "options", or nothing read (None): `fallback` everywhere."""
    var = np.full(n, fallback)
    if stated is None or options.covariance == CovarianceSource.OPTIONS:
        return Variances(
            var=var,
            measured=np.ones(n, dtype=bool),
            counts={"message": 0, "options": n, "not_measured": 0},
        )
    finite = np.isfinite(stated)
    not_measured = finite & (stated >= NOT_MEASURED_VARIANCE)
    use = finite & (stated > 0.0) & ~not_measured
    var[use] = np.maximum(stated[use], options.covariance_floor)
    return Variances(
        var=var,
        measured=~not_measured,
        counts={
            "message": int(use.sum()),
            "options": int((~use & ~not_measured).sum()),
            "not_measured": int(not_measured.sum()),
        },
    )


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


def orientation_yaw(
    imu: TopicData, t_ns: np.ndarray, options: EkfOptions
) -> tuple[np.ndarray, np.ndarray, Variances, float] | None:
    """The IMU orientation's yaw events: stamps (M,), yaw z (M,) rad, its `Variances` and the
    first yaw (rad), or None when the orientation is not fused (option "off", no orientation
    read, its covariance's first element -1 on every sample, or no valid quaternion).

    The orientation is base_link's in the world (`sensor_frames.imu_in_base` rotated it).
    "absolute": z is the yaw itself (ENU); "relative": the yaw minus the first one, wrapped.
    Samples whose covariance is absent (-1) or whose quaternion is not unit (|q| off by 1e-3
    or more) are left out.
    """
    if options.imu_orientation == ImuOrientation.OFF:
        return None
    names = [f"orientation.{a}" for a in "xyzw"]
    if not all(n in imu.columns for n in names) or "orientation_covariance" not in imu.columns:
        return None
    q = [imu.columns[n] for n in names]
    cov = imu.columns["orientation_covariance"]
    published = cov[:, 0] != -1.0
    norm = np.sqrt(sum(c * c for c in q))
    ok = published & np.isfinite(norm) & (np.abs(norm - 1.0) < 1e-3)
    if not ok.any():
        return None
    yaw = yaw_from_quat_xyzw(*(c[ok] for c in q))
    first = float(yaw[0])
    z = yaw if options.imu_orientation == ImuOrientation.ABSOLUTE else wrap_rad(yaw - first)
    stated = covariance_element(imu, "orientation_covariance", _IMU_ELEMENTS, "z")
    var = message_variances(
        None if stated is None else stated[ok], options.imu_yaw_std_rad**2, int(ok.sum()), options
    )
    tau = options.imu_yaw_correlation_s
    if tau > 0.0:  # one correlation time of samples carries the information of one sample
        factor = max(1.0, tau / _median_period_s(imu.stamp_ns[ok]))
        var = dataclasses.replace(var, var=var.var * factor)
    return t_ns[ok], np.asarray(z), var, first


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
    sources: dict[str, dict[str, Any]] = {}
    twist_fusion = None
    if use_twist:
        assert wheel_odom is not None
        v = wheel_odom.column("twist.twist.linear.x")
        w = wheel_odom.column("twist.twist.angular.z")
        ok = np.isfinite(v) & np.isfinite(w)
        dropped["odom twist samples (non-finite)"] = int((~ok).sum())
        sv, sw = options.odom_twist_std
        nt = len(v)
        # on a slope, the twist's body-x speed and body-z rate projected (estimators/tilt.py)
        cp, kw = (
            tilt.factors_at(wheel_odom.stamp_ns.astype(np.int64))
            if tilt is not None
            else (1.0, 1.0)
        )
        cp2, kw2 = np.asarray(cp) ** 2, np.asarray(kw) ** 2
        var_v = message_variances(
            covariance_element(wheel_odom, "twist.covariance", _TWIST_ELEMENTS, "v"),
            sv**2, nt, options,
        )  # fmt: skip
        var_w = message_variances(
            covariance_element(wheel_odom, "twist.covariance", _TWIST_ELEMENTS, "omega"),
            sw**2, nt, options,
        )  # fmt: skip
        sources["odom_speed"] = {"source": var_v.source, **var_v.counts}
        sources["odom_yaw_rate"] = {"source": var_w.source, **var_w.counts}
        twist_fusion = options.odom_twist_fusion
        if twist_fusion == EncoderFusion.AUTO:
            stated = var_v.counts["message"] + var_w.counts["message"] > 0
            twist_fusion = EncoderFusion.COMPONENTS if stated else EncoderFusion.JOINT
        if twist_fusion == EncoderFusion.JOINT and (
            var_v.counts["not_measured"] or var_w.counts["not_measured"]
        ):
            raise UsageError(
                f"{wheel_odom.topic}'s twist covariance says a component is not measured "
                "(a variance >= 1e3), which a joint 2-dof twist measurement cannot leave out: "
                "use odom_twist_fusion=components (or auto), or covariance=options."
            )
        if twist_fusion == EncoderFusion.JOINT:
            parts_t.append(wheel_odom.stamp_ns[ok].astype(np.int64))
            parts_k.append(np.full(int(ok.sum()), Sensor.ODOM_TWIST, dtype=np.int64))
            parts_z.append(np.column_stack([(v * cp)[ok], (w * kw)[ok]]))
            parts_r.append(np.column_stack([(var_v.var * cp2)[ok], (var_w.var * kw2)[ok]]))
        else:
            for kind, value, var, f, f2 in (
                (Sensor.ODOM_SPEED, v, var_v, cp, cp2),
                (Sensor.ODOM_YAW_RATE, w, var_w, kw, kw2),
            ):
                sel = ok & var.measured
                m = int(sel.sum())
                parts_t.append(wheel_odom.stamp_ns[sel].astype(np.int64))
                parts_k.append(np.full(m, kind, dtype=np.int64))
                parts_z.append(np.column_stack([(value * f)[sel], np.zeros(m)]))
                parts_r.append(np.column_stack([(var.var * f2)[sel], np.zeros(m)]))
    gyro_std = options.gyro_std_radps
    yaw0 = None
    yaw0_var = 0.0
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
        t_imu_all = imu.stamp_ns.astype(np.int64)
        if imu_offset_s != 0.0:
            t_imu_all = t_imu_all - np.int64(round(imu_offset_s * 1e9))
        var_g = message_variances(
            covariance_element(imu, "angular_velocity_covariance", _IMU_ELEMENTS, "z"),
            gyro_std**2, len(g), options,
        )  # fmt: skip
        sources["gyro"] = {"source": var_g.source, **var_g.counts}
        ok &= var_g.measured
        m = int(ok.sum())
        parts_t.append(t_imu_all[ok])
        parts_k.append(np.full(m, Sensor.GYRO, dtype=np.int64))
        parts_z.append(np.column_stack([g[ok], np.zeros(m)]))
        if var_g.counts["message"]:
            parts_r.append(np.column_stack([var_g.var[ok], np.zeros(m)]))
        else:  # the options' one variance, as before the messages were read
            parts_r.append(np.tile([gyro_std**2, 0.0], (m, 1)))
        yaw_part = orientation_yaw(imu, t_imu_all, options)
        if yaw_part is not None:
            t_yaw, z_yaw, var_yaw, yaw0 = yaw_part
            sources["imu_yaw"] = {"source": var_yaw.source, **var_yaw.counts}
            sel = var_yaw.measured
            m = int(sel.sum())
            if options.imu_orientation == ImuOrientation.ABSOLUTE:
                # the first measured yaw and its variance: the prior's heading
                yaw0 = float(z_yaw[sel][0]) if m else None
                yaw0_var = float(var_yaw.var[sel][0]) if m else 0.0
            parts_t.append(t_yaw[sel])
            parts_k.append(np.full(m, Sensor.IMU_YAW, dtype=np.int64))
            parts_z.append(np.column_stack([z_yaw[sel], np.zeros(m)]))
            parts_r.append(np.column_stack([var_yaw.var[sel], np.zeros(m)]))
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
    if yaw0 is not None and options.imu_orientation == ImuOrientation.ABSOLUTE:
        # REP 103: the odom frame's initial yaw is the IMU's, as uncertain as that measurement
        x0[State.YAW_RAD] = yaw0
        std0[State.YAW_RAD] = max(std0[State.YAW_RAD], float(np.sqrt(yaw0_var)))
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
        "covariance": {"option": options.covariance, "sensors": sources},
        "tilt": tilt_summary(tilt, options),
    }
    if twist_fusion is not None:
        resolved["odom_twist_fusion"] = twist_fusion
    if "imu_yaw" in sources:
        resolved["imu_orientation"] = {"mode": options.imu_orientation, "initial_yaw_rad": yaw0}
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

"""Odometry calibration from a whole log: wheel radii, effective track, gyro z scale and bias,
and sensor time offsets, by robust batch least squares (scipy.optimize.least_squares).

Pure functions over arrays; no I/O. See docs/CALIBRATION.md for the method and what each
kind of log can identify.

Model (REP 103: right wheel faster turns left, +yaw). Between two encoder samples the right
and left joint angles change by dR, dL (rad); with radii rR, rL and effective track b:

    ds = (rR dR + rL dL) / 2          dpsi = (rR dR - rL dL) / b

integrated with the midpoint heading. The log is cut into contiguous windows (`window_s`)
at encoder stamps; each window gives residuals in its start frame:

- with a pose reference: the encoders' forward displacement dx and yaw change dpsi minus the
  reference's, whose stamps are shifted by the reference time offset (reference stamp =
  encoder-clock time + offset). The lateral displacement is left out: the body's side slip
  in turns (real, and in the simulator) is not in the kinematic model, and fitting it biased
  the track by 0.1 %;
- gyro: the gyro integrated over the window (gyro stamps = encoder time + IMU offset)
  minus bias * duration minus scale * dpsi, where dpsi is the reference's (with one) or the
  encoders' (without);
- wheel odometry (when its yaw rate is given): the same, its yaw rate integrated over the
  window shifted by the odometry time offset, minus its yaw scale * dpsi (the driver's own
  geometry scales its yaw: odometry_yaw_scale, fitted beside the offset).

Each residual group is divided by its robust spread (1.4826 MAD of a first fit) and the fit is
repeated with a soft-L1 loss, so slipping windows weigh less. Intervals are 1.96 sigma from
s^2 (J^T J)^-1 at the solution (J the robust-loss Jacobian, s^2 the robust residual
variance). Parameters the motion does not excite are found from the normalised Fisher
information (its near-null directions and each parameter's relative precision), fixed at
their nominal value and reported as not identifiable, with the reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from amr_tool.errors import AmrToolError, UsageError

PARAMS = (
    "right_radius_m",
    "left_radius_m",
    "track_m",
    "gyro_scale",
    "gyro_bias_radps",
    "imu_time_offset_s",
    "reference_time_offset_s",
    "odometry_time_offset_s",
    "odometry_yaw_scale",
)
_R, _L, _B, _KG, _BIAS, _DIMU, _DREF, _DODO, _KODO = range(len(PARAMS))
_OFFSETS = (_DIMU, _DREF, _DODO)
Z95 = 1.959963984540054

# Relative (or absolute, for the bias and offsets) 1-sigma precision a parameter must reach
# to be reported; coarser means the motion did not excite it.
_PRECISION = {
    "right_radius_m": 0.005,  # relative
    "left_radius_m": 0.005,
    "track_m": 0.01,
    "gyro_scale": 0.01,
    "gyro_bias_radps": 0.01,  # rad/s
    "imu_time_offset_s": 0.005,  # s
    "reference_time_offset_s": 0.005,
    "odometry_time_offset_s": 0.005,
    "odometry_yaw_scale": 0.01,
}
_RELATIVE = {"right_radius_m", "left_radius_m", "track_m", "gyro_scale", "odometry_yaw_scale"}


@dataclass(frozen=True, slots=True, kw_only=True)
class Series:
    """One sampled signal: t_ns int64 (N,), strictly increasing; values float64 (N,) or (N, k)."""

    t_ns: np.ndarray
    values: np.ndarray


@dataclass(frozen=True, slots=True, kw_only=True)
class CalibrationInputs:
    """What calibration reads, all on their own stamps.

    encoders : right, left joint angles (N, 2) in rad.
    gyro : z angular velocity (M,) in rad/s, or None.
    reference : pose x_m, y_m, yaw_rad (K, 3) of base_link, yaw unwrapped, or None.
    odom_omega : an odometry topic's yaw rate (J,) in rad/s (its time offset and yaw scale), or
        None.
    nominal_radius_m, nominal_track_m : the description's wheel radius and track (2 c).
    """

    encoders: Series
    gyro: Series | None = None
    reference: Series | None = None
    odom_omega: Series | None = None
    nominal_radius_m: float
    nominal_track_m: float


@dataclass(frozen=True, slots=True, kw_only=True)
class CalibrationOptions:
    """window_s : window length (s); loss, f_scale : scipy's robust loss and its scale (in
    residual sigmas); max_offset_s : the cross-correlation's lag search range (s)."""

    window_s: float = 0.5
    loss: str = "soft_l1"
    f_scale: float = 2.0
    max_offset_s: float = 0.5


@dataclass(frozen=True, slots=True, kw_only=True)
class Excitation:
    """The motion seen by the encoders at the nominal geometry.

    turned_left_rad, turned_right_rad : total positive / negative yaw change; straight_m :
    distance driven with |yaw rate| < 0.05 rad/s; distance_m : total |distance|.
    """

    duration_s: float
    distance_m: float
    straight_m: float
    turned_left_rad: float
    turned_right_rad: float

    def to_dict(self) -> dict[str, float]:
        return {
            "duration_s": self.duration_s,
            "distance_m": self.distance_m,
            "straight_m": self.straight_m,
            "turned_left_deg": float(np.degrees(self.turned_left_rad)),
            "turned_right_deg": float(np.degrees(self.turned_right_rad)),
        }


@dataclass(frozen=True, slots=True, kw_only=True)
class Estimate:
    """One parameter: value and 95 % interval (None when not identifiable), why not."""

    name: str
    nominal: float
    value: float | None
    ci95: tuple[float, float] | None
    identifiable: bool
    reason: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "nominal": self.nominal,
            "value": self.value,
            "ci95": list(self.ci95) if self.ci95 is not None else None,
            "identifiable": self.identifiable,
            "reason": self.reason,
        }


@dataclass(frozen=True, slots=True, kw_only=True)
class CalibrationResult:
    """The calibration of one log.

    mode : "reference" or "no_reference"; estimates : per parameter in `PARAMS` (and the
    derived ratios without a reference); free : the fitted parameters, in the order of
    `correlation` (P, P); params : the full parameter vector (9,) used for odometry (nominal
    where not identifiable); coarse_offsets_s : cross-correlation estimates per stream;
    residual_sigma : the robust spread per residual group (m or rad per window).
    """

    mode: str
    estimates: dict[str, Estimate]
    free: tuple[str, ...]
    correlation: np.ndarray
    params: np.ndarray
    coarse_offsets_s: dict[str, float | None]
    excitation: Excitation
    residual_sigma: dict[str, float]
    windows: int
    fisher_condition: float
    warnings: tuple[str, ...] = field(default=())

    def value(self, name: str) -> float:
        """The value used for odometry: the estimate, or the nominal when not identifiable."""
        return float(self.params[PARAMS.index(name)])

    def to_dict(self) -> dict[str, Any]:
        return {
            "mode": self.mode,
            "estimates": {k: e.to_dict() for k, e in self.estimates.items()},
            "correlation": {
                "parameters": list(self.free),
                "matrix": np.round(self.correlation, 6).tolist(),
            },
            "coarse_time_offsets_s": self.coarse_offsets_s,
            "excitation": self.excitation.to_dict(),
            "residual_sigma": self.residual_sigma,
            "windows": self.windows,
            "fisher_condition": self.fisher_condition,
            "warnings": list(self.warnings),
        }


# --- odometry ------------------------------------------------------------------------------


def integrate_encoders(
    d_right_rad: np.ndarray,
    d_left_rad: np.ndarray,
    right_radius_m: float,
    left_radius_m: float,
    track_m: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pose (x, y, yaw) (N + 1,) each, from increments (N,), midpoint heading, from the origin."""
    ds = (right_radius_m * d_right_rad + left_radius_m * d_left_rad) / 2.0
    dpsi = (right_radius_m * d_right_rad - left_radius_m * d_left_rad) / track_m
    psi = np.concatenate([[0.0], np.cumsum(dpsi)])
    heading = psi[:-1] + 0.5 * dpsi
    x = np.concatenate([[0.0], np.cumsum(ds * np.cos(heading))])
    y = np.concatenate([[0.0], np.cumsum(ds * np.sin(heading))])
    return x, y, psi


def _local_delta(
    x: np.ndarray, y: np.ndarray, psi: np.ndarray, a: np.ndarray, b: np.ndarray
) -> np.ndarray:
    """(W, 3): pose at b in the frame of the pose at a, yaw difference unwrapped."""
    dx, dy = x[b] - x[a], y[b] - y[a]
    c, s = np.cos(psi[a]), np.sin(psi[a])
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy, psi[b] - psi[a]])


def _interp_pose(t_s: np.ndarray, ref_t_s: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(t_s, ref_t_s, ref[:, k]) for k in range(3)])


def _cumulative_integral(t_s: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t_s))])


# --- time offsets by cross-correlation -----------------------------------------------------


def coarse_offset_s(
    t_a_s: np.ndarray, a: np.ndarray, t_b_s: np.ndarray, b: np.ndarray, max_lag_s: float = 0.5
) -> float | None:
    """The delay d of signal b against a, b(t) ~ a(t - d), by cross-correlation on a common
    grid (the finer of the two rates, capped at 1 kHz) with parabolic sub-sample refinement.
    None when the signals do not overlap or do not vary."""
    from scipy.signal import correlate

    lo, hi = max(t_a_s[0], t_b_s[0]), min(t_a_s[-1], t_b_s[-1])
    if hi - lo < 4 * max_lag_s:
        return None
    rate = min(1000.0, 1.0 / max(min(np.median(np.diff(t_a_s)), np.median(np.diff(t_b_s))), 1e-3))
    grid = np.arange(lo, hi, 1.0 / rate)
    ga = np.interp(grid, t_a_s, a)
    gb = np.interp(grid, t_b_s, b)
    ga, gb = ga - ga.mean(), gb - gb.mean()
    if ga.std() < 1e-9 or gb.std() < 1e-9:
        return None
    # b's interior against a at every lag, so each lag sums over the same number of samples
    # (a full correlation's shrinking overlap biases a broad peak towards zero lag).
    m = round(max_lag_s * rate)
    if len(gb) <= 2 * m + 1:
        return None
    inner = gb[m : len(gb) - m]
    corr = correlate(ga, inner, mode="valid", method="fft")
    # normalised per lag (Pearson): a's energy in the shifted span changes with the lag
    energy = np.concatenate([[0.0], np.cumsum(ga * ga)])
    span = energy[len(inner) :] - energy[: len(energy) - len(inner)]
    corr = corr / np.sqrt(np.maximum(span, 1e-300) * float(inner @ inner))
    lags = m - np.arange(len(corr))  # corr[k] pairs b(t) with a(t + k - m): delay m - k
    k = int(np.argmax(corr))
    shift = 0.0
    if 0 < k < len(corr) - 1:
        c0, c1, c2 = corr[k - 1], corr[k], corr[k + 1]
        den = c0 - 2 * c1 + c2
        if den < 0:
            shift = 0.5 * (c0 - c2) / den
    return float((lags[k] - shift) / rate)


# --- the fit -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _Prepared:
    t_enc_s: np.ndarray
    d_right: np.ndarray
    d_left: np.ndarray
    a: np.ndarray
    b: np.ndarray
    gyro_t_s: np.ndarray | None
    gyro_int: np.ndarray | None
    ref_t_s: np.ndarray | None
    ref: np.ndarray | None
    odom_t_s: np.ndarray | None = None
    odom_int: np.ndarray | None = None


def _windows(t_s: np.ndarray, window_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Contiguous windows [a, b] of encoder indices about window_s long, without gaps."""
    edges = np.unique(np.searchsorted(t_s, np.arange(t_s[0], t_s[-1], window_s)))
    edges = np.append(edges, len(t_s) - 1) if edges[-1] != len(t_s) - 1 else edges
    a, b = edges[:-1], edges[1:]
    dur = t_s[b] - t_s[a]
    period = float(np.median(np.diff(t_s)))
    gaps = np.maximum.reduceat(np.append(np.diff(t_s), 0.0), a) if len(a) else np.zeros(0)
    ok = (dur > 0.5 * window_s) & (gaps < 10 * period)
    return a[ok], b[ok]


def _residual_groups(p: np.ndarray, q: _Prepared, with_ref: bool) -> dict[str, np.ndarray]:
    x, y, psi = integrate_encoders(q.d_right, q.d_left, p[_R], p[_L], p[_B])
    enc = _local_delta(x, y, psi, q.a, q.b)
    ta, tb = q.t_enc_s[q.a], q.t_enc_s[q.b]
    out: dict[str, np.ndarray] = {}
    yaw_truth = enc[:, 2]
    if with_ref:
        assert q.ref_t_s is not None and q.ref is not None
        pa = _interp_pose(ta + p[_DREF], q.ref_t_s, q.ref)
        pb = _interp_pose(tb + p[_DREF], q.ref_t_s, q.ref)
        c, s = np.cos(pa[:, 2]), np.sin(pa[:, 2])
        dx, dy = pb[:, 0] - pa[:, 0], pb[:, 1] - pa[:, 1]
        ref = np.column_stack([c * dx + s * dy, -s * dx + c * dy, pb[:, 2] - pa[:, 2]])
        out["dx_m"] = enc[:, 0] - ref[:, 0]
        out["encoder_yaw_rad"] = enc[:, 2] - ref[:, 2]
        yaw_truth = ref[:, 2]
    if q.gyro_t_s is not None and q.gyro_int is not None:
        ga = np.interp(ta + p[_DIMU], q.gyro_t_s, q.gyro_int)
        gb = np.interp(tb + p[_DIMU], q.gyro_t_s, q.gyro_int)
        out["gyro_yaw_rad"] = (gb - ga) - p[_BIAS] * (tb - ta) - p[_KG] * yaw_truth
    if q.odom_t_s is not None and q.odom_int is not None:
        # the odometry's yaw rate: the driver's own geometry scales it (odometry_yaw_scale)
        oa = np.interp(ta + p[_DODO], q.odom_t_s, q.odom_int)
        ob = np.interp(tb + p[_DODO], q.odom_t_s, q.odom_int)
        out["odometry_yaw_rad"] = (ob - oa) - p[_KODO] * yaw_truth
    return out


def _stack(groups: dict[str, np.ndarray], sigma: dict[str, float]) -> np.ndarray:
    return np.concatenate([groups[k] / sigma[k] for k in sorted(groups)])


# Floors of the groups' spreads (m or rad per window): about an encoder count's worth, so a
# noise-free group (a straight drive's dy) does not swamp the others.
_SIGMA_FLOOR = 1e-5


def _mad_sigma(r: np.ndarray, floor: float = 1e-9) -> float:
    return float(max(1.4826 * np.median(np.abs(r - np.median(r))), floor))


def excitation(inputs: CalibrationInputs) -> Excitation:
    """How the log moves, from the encoders at the nominal geometry."""
    t = inputs.encoders.t_ns.astype(np.float64) * 1e-9
    d = np.diff(inputs.encoders.values, axis=0)
    r, b = inputs.nominal_radius_m, inputs.nominal_track_m
    ds = r * (d[:, 0] + d[:, 1]) / 2
    dpsi = r * (d[:, 0] - d[:, 1]) / b
    dt = np.diff(t)
    omega = np.where(dt > 0, dpsi / np.where(dt > 0, dt, 1.0), 0.0)
    # the yaw rate over 0.2 s, so encoder quantisation does not count as turning
    k = max(1, round(0.2 / max(float(np.median(dt)), 1e-6)))
    smooth = np.convolve(omega, np.ones(k) / k, mode="same")
    return Excitation(
        duration_s=float(t[-1] - t[0]),
        distance_m=float(np.abs(ds).sum()),
        straight_m=float(np.abs(ds[np.abs(smooth) < 0.05]).sum()),
        turned_left_rad=float(dpsi[dpsi > 0].sum()),
        turned_right_rad=float(-dpsi[dpsi < 0].sum()),
    )


def _coarse_offsets(
    inputs: CalibrationInputs, options: CalibrationOptions
) -> dict[str, float | None]:
    t = inputs.encoders.t_ns.astype(np.float64) * 1e-9
    t0 = t[0]
    d = np.diff(inputs.encoders.values, axis=0)
    dt = np.diff(t)
    mid = (t[1:] + t[:-1]) / 2 - t0
    w_enc = inputs.nominal_radius_m * (d[:, 0] - d[:, 1]) / inputs.nominal_track_m / dt
    k = max(1, round(0.05 / float(np.median(dt))))
    w_enc = np.convolve(w_enc, np.ones(k) / k, mode="same")  # quantisation noise
    out: dict[str, float | None] = {}
    for name, series in (
        ("imu", inputs.gyro),
        ("odometry", inputs.odom_omega),
    ):
        if series is None:
            out[name] = None
            continue
        ts = series.t_ns.astype(np.float64) * 1e-9 - t0
        out[name] = coarse_offset_s(mid, w_enc, ts, series.values, options.max_offset_s)
    if inputs.reference is not None:
        ts = inputs.reference.t_ns.astype(np.float64) * 1e-9 - t0
        yaw = inputs.reference.values[:, 2]
        w_ref = np.gradient(yaw, ts)
        out["reference"] = coarse_offset_s(mid, w_enc, ts, w_ref, options.max_offset_s)
    else:
        out["reference"] = None
    return out


def _check_inputs(inputs: CalibrationInputs, options: CalibrationOptions) -> None:
    """AmrToolError (exit 4, the input cannot be used) when the log has too little to fit;
    UsageError without a gyro and a reference (--reference fixes it)."""
    enc = inputs.encoders
    if len(enc.t_ns) < 10 or not np.all(np.diff(enc.t_ns) > 0):
        raise AmrToolError(
            "Calibration needs at least 10 encoder samples with increasing stamps; the log's "
            "joint states have too few. Record a longer log with the wheel joint positions."
        )
    duration = (enc.t_ns[-1] - enc.t_ns[0]) * 1e-9
    if duration < 4 * options.window_s:
        raise AmrToolError(
            f"The log's encoders span {duration:.2f} s, too short to calibrate from "
            f"(at least {4 * options.window_s:.1f} s, four windows); record a longer drive "
            "with turns both ways and straight runs."
        )
    if inputs.gyro is None and inputs.reference is None:  # an option can fix this one
        raise UsageError(
            "Calibration needs a gyro (sensor_msgs/Imu) or a pose reference besides the "
            "encoders; the log has neither. Give --reference TOPIC, or record the IMU."
        )


def calibrate(
    inputs: CalibrationInputs, options: CalibrationOptions = CalibrationOptions()
) -> CalibrationResult:
    """Fit the parameters over the whole log; see the module docstring."""
    _check_inputs(inputs, options)
    t0_ns = int(inputs.encoders.t_ns[0])

    def rel_s(t_ns: np.ndarray) -> np.ndarray:
        return (t_ns.astype(np.int64) - t0_ns).astype(np.float64) * 1e-9

    t_enc = rel_s(inputs.encoders.t_ns)
    d = np.diff(inputs.encoders.values, axis=0)
    a, b = _windows(t_enc, options.window_s)
    with_ref = inputs.reference is not None
    coarse = _coarse_offsets(inputs, options)
    gyro_t = gyro_int = None
    if inputs.gyro is not None:
        gyro_t = rel_s(inputs.gyro.t_ns)
        gyro_int = _cumulative_integral(gyro_t, inputs.gyro.values)
    ref_t = ref = None
    if inputs.reference is not None:
        ref_t = rel_s(inputs.reference.t_ns)
        ref = inputs.reference.values
    odom_t = odom_int = None
    if inputs.odom_omega is not None and coarse["odometry"] is not None:
        odom_t = rel_s(inputs.odom_omega.t_ns)
        odom_int = _cumulative_integral(odom_t, inputs.odom_omega.values)
    q = _Prepared(t_enc, d[:, 0], d[:, 1], a, b, gyro_t, gyro_int, ref_t, ref, odom_t, odom_int)

    r0, b0 = inputs.nominal_radius_m, inputs.nominal_track_m
    p0 = np.array(
        [
            *(r0, r0, b0, 1.0, 0.0),
            *(coarse["imu"] or 0.0, coarse["reference"] or 0.0, coarse["odometry"] or 0.0, 1.0),
        ]
    )
    free = [_R, _L, _B, _KG, _BIAS, _DIMU, _DREF, _DODO, _KODO]
    reasons: dict[int, str] = {}
    if not with_ref:
        # Without a pose reference nothing measures distance: only rR/b, rL/b and the gyro
        # scale's product with them. Fix the right radius (the distance scale) and the
        # gyro scale at nominal; the left radius and track then carry the ratios.
        free = [_L, _B, _BIAS, _DIMU, _DODO, _KODO]
        reasons[_R] = "no pose reference: nothing measures the distance travelled"
        reasons[_KG] = (
            "no pose reference: gyro scale and track/radius enter only as their product; "
            "see gyro_scale_if_nominal_track_to_radius"
        )
        reasons[_DREF] = "no pose reference"
    if inputs.gyro is None:
        for i in (_KG, _BIAS, _DIMU):
            if i in free:
                free.remove(i)
            reasons[i] = "the log has no gyro"
    if odom_t is None:
        for i in (_DODO, _KODO):
            free.remove(i)
            reasons[i] = (
                "the log has no wheel odometry"
                if inputs.odom_omega is None
                else "the yaw rate does not vary enough to time the odometry"
            )
    if coarse["imu"] is None and _DIMU in free:
        free.remove(_DIMU)
        reasons[_DIMU] = "the yaw rate does not vary enough to time the gyro"
    if with_ref and coarse["reference"] is None and _DREF in free:
        free.remove(_DREF)
        reasons[_DREF] = "the yaw rate does not vary enough to time the reference"

    ex = excitation(inputs)
    warnings: list[str] = []
    # the motion rule: the track needs turning, the time offsets need changing yaw rates
    min_turn = np.radians(45.0)
    if min(ex.turned_left_rad, ex.turned_right_rad) < min_turn:
        warnings.append(
            f"poor excitation: the log turns {np.degrees(ex.turned_left_rad):.0f} deg left and "
            f"{np.degrees(ex.turned_right_rad):.0f} deg right (at least 45 deg each way are "
            "needed to tell the track and gyro scale from slip and bias)."
        )
        if max(ex.turned_left_rad, ex.turned_right_rad) < min_turn:
            for i in (_B, _KG, _DIMU, _DODO, _KODO):
                if i in free:
                    free.remove(i)
                    reasons[i] = "poor excitation: the log hardly turns"
    if ex.straight_m < 0.5:
        warnings.append(
            f"poor excitation: only {ex.straight_m:.2f} m are driven straight (at least 0.5 m "
            "separate the wheel radii from the track)."
        )

    sigma, sol, free, fisher_cond, null_reasons = _solve(q, p0, free, with_ref, options)
    reasons.update(null_reasons)
    p = _fixed_at_nominal(p0, free)
    p[free] = sol.x
    cov, s2 = _covariance(sol)
    std = np.sqrt(np.diag(cov))
    # the relative-precision rule, then refit without what failed it
    weak = [
        (k, i)
        for k, i in enumerate(free)
        if std[k] * s2 > 0 and not _precise(PARAMS[i], std[k], p[i])
    ]
    if weak:
        for _, i in weak:
            reasons[i] = (
                f"the log's motion determines it only to +-{Z95 * std[free.index(i)]:.3g} "
                f"(95 %): too poor excitation"
            )
        free = [i for i in free if i not in {j for _, j in weak}]
        sigma, sol, free, fisher_cond, null_reasons = _solve(q, p0, free, with_ref, options)
        reasons.update(null_reasons)
        p = _fixed_at_nominal(p0, free)
        p[free] = sol.x
        cov, _ = _covariance(sol)
        std = np.sqrt(np.diag(cov))
    for i, why in reasons.items():
        if i not in free and why.startswith(("poor", "the log's motion")):
            warnings.append(f"{PARAMS[i]} not estimated: {why}")
    corr = cov / np.outer(std, std) if len(free) else np.zeros((0, 0))
    estimates: dict[str, Estimate] = {}
    for i, name in enumerate(PARAMS):
        if i in free:
            k = free.index(i)
            half = Z95 * std[k]
            estimates[name] = Estimate(
                name=name,
                nominal=float(p0[i]) if i not in _OFFSETS else 0.0,
                value=float(p[i]),
                ci95=(float(p[i] - half), float(p[i] + half)),
                identifiable=True,
            )
        else:
            estimates[name] = Estimate(
                name=name,
                nominal=float(p0[i]) if i not in _OFFSETS else 0.0,
                value=None,
                ci95=None,
                identifiable=False,
                reason=reasons.get(i, "not estimated"),
            )
    if not with_ref:
        for name in ("left_radius_m", "track_m"):
            e = estimates[name]
            estimates[name] = Estimate(
                name=name,
                nominal=e.nominal,
                value=None,
                ci95=None,
                identifiable=False,
                reason=e.reason
                or "no pose reference: only the ratios below are identified (the fit holds "
                "the right radius and the gyro scale at nominal)",
            )
        estimates.update(_derived_ratios(p, cov, free, r0, b0))
    return CalibrationResult(
        mode="reference" if with_ref else "no_reference",
        estimates=estimates,
        free=tuple(PARAMS[i] for i in free),
        correlation=corr,
        params=p,
        coarse_offsets_s=coarse,
        excitation=ex,
        residual_sigma=sigma,
        windows=len(a),
        fisher_condition=fisher_cond,
        warnings=tuple(warnings),
    )


def _fixed_at_nominal(p0: np.ndarray, free: list[int]) -> np.ndarray:
    """p0 (the start: time offsets at their cross-correlation estimates) with the offsets that
    are not fitted at zero, their nominal value."""
    p = p0.copy()
    for i in (_DIMU, _DREF):
        if i not in free:
            p[i] = 0.0
    return p


def _precise(name: str, std: float, value: float) -> bool:
    limit = _PRECISION[name]
    return bool(std <= limit * abs(value) if name in _RELATIVE else std <= limit)


def _solve(
    q: _Prepared, p0: np.ndarray, free: list[int], with_ref: bool, options: CalibrationOptions
) -> tuple[dict[str, float], Any, list[int], float, dict[int, str]]:
    """Two passes (plain, then robust with the groups' spreads), then the Fisher rank rule:
    parameters in near-null directions are dropped and the fit repeated."""
    free = list(free)
    reasons: dict[int, str] = {}
    while True:
        sigma, sol = _fit(q, p0, free, with_ref, options)
        fisher_cond, null = _null_parameters(sol.jac)
        if not null:
            return sigma, sol, free, fisher_cond, reasons
        for k in null:
            reasons[free[k]] = (
                "not identifiable from this log's motion: the Fisher information is singular "
                "along it (too poor excitation)"
            )
        free = [i for k, i in enumerate(free) if k not in null]


def _fit(
    q: _Prepared, p0: np.ndarray, free: list[int], with_ref: bool, options: CalibrationOptions
) -> tuple[dict[str, float], Any]:
    p0 = _fixed_at_nominal(p0, free)
    groups0 = _residual_groups(p0, q, with_ref)
    sigma = {k: _mad_sigma(v, _SIGMA_FLOOR) if v.size else 1.0 for k, v in groups0.items()}
    x0 = p0[free]
    lo = np.full(len(free), -np.inf)
    hi = np.full(len(free), np.inf)
    for k, i in enumerate(free):
        if i in (_R, _L, _B):
            lo[k], hi[k] = 0.5 * p0[i], 2.0 * p0[i]
        elif i in (_KG, _KODO):
            lo[k], hi[k] = 0.5, 2.0
        elif i in _OFFSETS:
            lo[k], hi[k] = p0[i] - 0.05, p0[i] + 0.05
    scale = np.array(
        [
            1e-4 if i in (_R, _L) else 1e-3 if i in (_B, _KG, _KODO, *_OFFSETS) else 1e-4
            for i in free
        ]
    )

    def fun(x: np.ndarray, sig: dict[str, float]) -> np.ndarray:
        p = p0.copy()
        p[free] = x
        return _stack(_residual_groups(p, q, with_ref), sig)

    if not free:

        class _Empty:
            x = np.zeros(0)
            jac = np.zeros((1, 0))
            fun = np.zeros(1)

        return sigma, _Empty()
    sol = least_squares(fun, x0, args=(sigma,), bounds=(lo, hi), x_scale=scale, method="trf")
    p = p0.copy()
    p[free] = sol.x
    groups = _residual_groups(p, q, with_ref)
    sigma = {k: _mad_sigma(v, _SIGMA_FLOOR) for k, v in groups.items()}
    sol = least_squares(
        fun,
        sol.x,
        args=(sigma,),
        bounds=(lo, hi),
        x_scale=scale,
        method="trf",
        loss=options.loss,
        f_scale=options.f_scale,
    )
    return sigma, sol


def _null_parameters(jac: np.ndarray) -> tuple[float, list[int]]:
    """Condition number of the column-normalised Fisher information and the parameters
    (column indices) that dominate its near-null directions (eigenvalue < 1e-8 of the
    largest)."""
    if jac.shape[1] == 0:
        return 1.0, []
    f = jac.T @ jac
    diag = np.diag(f)
    dead = [k for k in range(len(diag)) if not diag[k] > 0]
    if dead:
        return float("inf"), dead
    dn = 1.0 / np.sqrt(diag)
    c = f * np.outer(dn, dn)
    w, v = np.linalg.eigh(c)
    cond = float(w[-1] / max(w[0], 1e-300))
    null = sorted({int(np.argmax(np.abs(v[:, j]))) for j in range(len(w)) if w[j] < 1e-8 * w[-1]})
    return cond, null


def _covariance(sol: Any) -> tuple[np.ndarray, float]:
    """s^2 (J^T J)^-1, J the robust loss's Jacobian at the solution and s^2 the robust
    variance (1.4826 MAD, squared) of the normalised residuals; also returns s^2."""
    jac = np.asarray(sol.jac)
    if jac.shape[1] == 0:
        return np.zeros((0, 0)), 1.0
    s2 = _mad_sigma(np.asarray(sol.fun)) ** 2
    return s2 * np.linalg.pinv(jac.T @ jac), s2


def _derived_ratios(
    p: np.ndarray, cov: np.ndarray, free: list[int], r_nom: float, b_nom: float
) -> dict[str, Estimate]:
    """Without a reference: what the fit identifies, with delta-method intervals.

    The fit holds the right radius and the gyro scale at nominal, so the left radius and
    the track it returns carry rL/rR and (b / r_mean) / k_g.
    """
    out: dict[str, Estimate] = {}
    if _L not in free or _B not in free:
        return out
    kl, kb = free.index(_L), free.index(_B)
    c = cov[np.ix_([kl, kb], [kl, kb])]
    r_r, r_l, track = p[_R], p[_L], p[_B]
    r_mean = (r_r + r_l) / 2
    # ratio rL/rR
    g = np.array([1 / r_r, 0.0])
    ratio = r_l / r_r
    s = float(np.sqrt(g @ c @ g))
    out["left_to_right_radius"] = Estimate(
        name="left_to_right_radius",
        nominal=1.0,
        value=float(ratio),
        ci95=(float(ratio - Z95 * s), float(ratio + Z95 * s)),
        identifiable=True,
    )
    tr = track / r_mean
    g = np.array([-track / (2 * r_mean**2), 1 / r_mean])
    s = float(np.sqrt(g @ c @ g))
    out["track_to_radius_if_nominal_gyro_scale"] = Estimate(
        name="track_to_radius_if_nominal_gyro_scale",
        nominal=b_nom / r_nom,
        value=float(tr),
        ci95=(float(tr - Z95 * s), float(tr + Z95 * s)),
        identifiable=True,
        reason="track / mean radius, with the gyro scale taken as 1",
    )
    kg = (b_nom / r_nom) / tr
    s_kg = kg * s / tr
    out["gyro_scale_if_nominal_track_to_radius"] = Estimate(
        name="gyro_scale_if_nominal_track_to_radius",
        nominal=1.0,
        value=float(kg),
        ci95=(float(kg - Z95 * s_kg), float(kg + Z95 * s_kg)),
        identifiable=True,
        reason="gyro scale, with track / mean radius taken as the description's",
    )
    return out

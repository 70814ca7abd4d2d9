"""Dissipative forces from the mount wrenches (thesis 4.2): drive wheels, casters, yaw moment.

Sign conventions (base_link axes; F_i the force wheel assembly i applies to the chassis):

- Drive wheel j (joint axis +y, positive speed rolls forward, effort tau_j > 0 pushes forward).
  Wheel: m_w a = F_g - F_h (F_g the floor's longitudinal force on it, F_h = F_x of the mount),
  spin: I theta_ddot = tau - r F_g - M_loss. Hence eq. 4.15, corrected:
  F_D = tau / r - F_h = M_loss / r + (I / r + m_w r) theta_ddot, the loss torque as a force at the
  contact (positive while rolling forward), plus an inertial term that `inertia_corrected`
  removes and steady windows avoid.
- Caster: rolling direction u(psi) = (cos psi, sin psi), n = (-sin psi, cos psi). Quasi-steady,
  the mount force equals the floor's force on the caster, so the rolling resistance is
  F_D = -(F . u) sign(v_C . u), v_C . u = v_P . u (the swivel term is along n), with v_P the pivot
  velocity; F . n is the side force that steers the caster.
- Normal load N = F_z + m_below g (the assembly's own weight sits below the sensor); the
  rolling-resistance coefficient is F_D / N.
- Eq. 4.12: the yaw moment of the caster forces about the centre of mass (x = b, y = a),
  m_c = sum_i ((p_i - c) x F_i)_z. Expanded that is (f_h3 + f_h5)(f + a) - (f_h4 + f_h6)(f - a)
  + (f_l3 + f_l4)(h_front - b) - (f_l5 + f_l6)(h_rear + b): the thesis's signs, but with the
  front distance on the front casters, where eq. 4.12 prints h2 (562 mm, the rear one in
  Table 3.1) and h1 on the rear casters (tests/estimators/test_dissipative.py).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pandas as pd

from amr_tool.datasets import topics
from amr_tool.datasets.frames import wrap_rad
from amr_tool.datasets.robot import (
    CASTERS,
    DRIVE_WHEELS,
    GRAVITY_MPS2,
    WHEELS,
    CasterContact,
    DriveContact,
    Robot,
    Wheel,
    com_in_base_m,
    mount_positions_m,
)
from amr_tool.estimators import caster, caster_models, com, com_windows
from amr_tool.estimators.base import AnalysisInputs, Motion, no_robot_reason
from amr_tool.estimators.signals import clean_series, interp_angles, interp_columns

NAME = "dissipative"
# The `AnalysisInputs` fields `run` reads when it is given `com_result` (without it, it runs
# com, which also reads `com.READS`): analyze lets go of the others before running it.
# No ground truth: swivel angles come from the robot's own encoders when it has them
# (`caster.swivel_encoders`), else from the no-slip model driven by the motion.
READS = frozenset({"robot", "urdf", "joint_states", "mount_wrenches", "caster_joint_states"})


def below_mass_kg(robot: Robot, wheel: Wheel) -> float:
    """Mass hanging below a wheel's mount sensor."""
    m = robot.mass
    return m.caster_fork_kg + m.caster_wheel_kg if wheel.is_caster else m.drive_wheel_kg


def drive_dissipative_n(
    torque_nm: np.ndarray,
    mount_fx_n: np.ndarray,
    robot: Robot,
    wheel_accel_radps2: np.ndarray | None = None,
) -> np.ndarray:
    """Eq. 4.15, corrected: F_D = tau / r - F_h, shape like the inputs (N, 2) [right, left].

    With `wheel_accel_radps2`, the wheel's inertial share (I / r + m_w r) theta_ddot is removed.
    """
    r = robot.geometry.drive_wheel_radius_m
    out = np.asarray(torque_nm) / r - np.asarray(mount_fx_n)
    if wheel_accel_radps2 is not None:
        spin_inertia = robot.mass.drive_wheel_inertia_kgm2[1]
        out = out - (spin_inertia / r + robot.mass.drive_wheel_kg * r) * wheel_accel_radps2
    return np.asarray(out)


@dataclass(frozen=True, slots=True, kw_only=True)
class DissipativeParams:
    """Steady windows: moving (|rolling speed| >= min_speed_mps), wheel acceleration and
    swivel rate small; `confidence` for the t-intervals of the coefficients."""

    window_s: float = 0.5
    min_speed_mps: float = 0.05
    max_wheel_accel_radps2: float = 0.3
    max_swivel_rate_radps: float = 0.05
    min_samples_per_window: int = 5
    confidence: float = 0.95
    min_speed_spread_mps: float = 0.3


@dataclass(frozen=True, slots=True, kw_only=True)
class Coefficient:
    """Rolling-resistance coefficient F_D / N of one wheel over steady windows."""

    wheel: str
    mean: float
    ci_low: float
    ci_high: float
    std: float
    n_windows: int
    configured: float
    configured_with_axle: float
    at_zero_speed: float = float("nan")
    at_zero_speed_std: float = float("nan")
    per_speed_s_per_m: float = float("nan")


def speed_fit(
    speed_mps: np.ndarray, coefficient: np.ndarray, min_spread_mps: float
) -> tuple[float, float, float]:
    """(intercept, its standard error, slope) of coefficient = mu_0 + k |speed| over windows.

    A speed-proportional share (viscous losses, e.g. contact damping) separates from the
    Coulomb-like rolling resistance mu_0 only when the windows span `min_spread_mps` of speed.
    """
    x = np.abs(np.asarray(speed_mps, dtype=float))
    y = np.asarray(coefficient, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if x.size < 3 or np.ptp(x) < min_spread_mps:
        return float("nan"), float("nan"), float("nan")
    design = np.column_stack([np.ones_like(x), x])
    sol, *_ = np.linalg.lstsq(design, y, rcond=None)
    sigma2 = float(np.sum((y - design @ sol) ** 2) / (x.size - 2))
    cov = sigma2 * np.linalg.inv(design.T @ design)
    return float(sol[0]), float(np.sqrt(cov[0, 0])), float(sol[1])


def coefficient_interval(values: np.ndarray, confidence: float) -> tuple[float, float, float]:
    """(mean, low, high): Student-t interval of the mean of per-window values."""
    # scipy.stats.t.ppf's own routine, without importing scipy.stats (1 to 4 s).
    from scipy.special import stdtrit

    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan"), float("nan"), float("nan")
    mean = float(v.mean())
    if v.size < 2:
        return mean, float("nan"), float("nan")
    half = float(stdtrit(v.size - 1, 0.5 + confidence / 2) * v.std(ddof=1) / np.sqrt(v.size))
    return mean, mean - half, mean + half


def _window_mean(idx: np.ndarray, n: int, x: np.ndarray) -> np.ndarray:
    counts = np.bincount(idx, minlength=n).astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.bincount(idx, weights=x, minlength=n) / counts


def _window_slope(idx: np.ndarray, n: int, t_s: np.ndarray, x: np.ndarray) -> np.ndarray:
    tm = _window_mean(idx, n, t_s)
    xm = _window_mean(idx, n, x)
    dt = t_s - tm[idx]
    sxx = np.bincount(idx, weights=dt**2, minlength=n)
    sxy = np.bincount(idx, weights=dt * (x - xm[idx]), minlength=n)
    with np.errstate(invalid="ignore", divide="ignore"):
        return sxy / sxx


def _configured(robot: Robot, wheel: Wheel, normal_n: float) -> tuple[float, float]:
    """The description's rolling-resistance coefficient of a wheel, without and with its axle
    friction as a force at the contact for the normal load normal_n."""
    cc: DriveContact | CasterContact
    if wheel.is_caster:
        cc, radius = robot.caster_contact, robot.geometry.caster_wheel_radius_m
    else:
        cc, radius = robot.drive_contact, robot.geometry.drive_wheel_radius_m
    axle = cc.axle_friction_nm / (radius * normal_n) if normal_n > 0 else float("nan")
    return cc.rolling_resistance, cc.rolling_resistance + axle


def _sample_columns() -> list[str]:
    """The float columns of the samples table, in order (t_ns comes first)."""
    names = []
    for wheel in WHEELS:
        names += [f"{wheel.label}_{q}" for q in ("dissipative_n", "normal_n", "rolling_speed_mps")]
    for wheel in CASTERS:
        names += [f"{wheel.label}_{q}" for q in ("along_n", "across_n", "psi_rad")]
    return [*names, "yaw_moment_casters_nm", "yaw_moment_drive_nm"]


def run(
    inputs: AnalysisInputs,
    *,
    motion: Motion | None = None,
    com_result: com.ComResult | None = None,
) -> DissipativeResult:
    """Dissipative forces per wheel, coefficients with t-intervals, eq. 4.12 yaw moment.

    motion : the platform's motion (None: dead reckoning from the drive-wheel speeds).
    com_result : `com.run(inputs)` if the caller already has it (None: run it here).
    """
    robot = inputs.robot
    if robot is None:
        return DissipativeResult(skipped=no_robot_reason(inputs.urdf))
    skip = com_windows.missing_mounts(inputs)
    if skip:
        return DissipativeResult(skipped=skip)
    js = inputs.joint_states
    if js is None or "effort" not in js.columns or "velocity" not in js.columns:
        return DissipativeResult(
            skipped=(
                f"needs {topics.JOINT_STATES} ({topics.JOINT_STATE_TYPE}) with effort and velocity"
            ),
        )
    params = DissipativeParams()
    # Forces only (the torques are not used here); views of the log's columns when possible.
    mounts = com_windows.mount_columns(inputs.mount_wrenches, with_torque=False)
    warnings = list(mounts.warnings)
    t_ns = mounts.t_ns
    if t_ns.size < 2:
        return DissipativeResult(skipped="needs at least two mount-wrench samples")
    t_s = (t_ns - t_ns[0]) * 1e-9
    n = t_ns.size
    force = mounts.force_n  # [mount in WHEELS order][x, y, z], (N,) each
    # The samples table's float columns, written in place: one (k, N) block that becomes the
    # DataFrame's own block (no whole-log temporaries, no copy into the frame).
    names = _sample_columns()
    block = np.empty((len(names), n))
    col = {name: block[i] for i, name in enumerate(names)}

    # Drive-wheel effort and speed on the mount stamps.
    drive = topics.DRIVE_JOINTS
    js_vals = np.concatenate(
        [
            np.stack([js.joint("effort", j) for j in drive], 1),
            np.stack([js.joint("velocity", j) for j in drive], 1),
        ],
        axis=1,
    )
    js_clean = clean_series(js.topic, js.stamp_ns, js_vals)
    warnings.extend(js_clean.warnings)
    js_on = interp_columns(t_ns, js_clean.t_ns, js_clean.values)
    del js_vals

    # Platform motion on the mount stamps.
    if motion is None:
        motion = caster.motion_from_joint_states(js, robot)
        motion_source = "joint_states"
    else:
        motion_source = "motion"
    m_t = motion.t_ns
    if np.array_equal(t_ns, m_t):
        v = motion.v_mps
        w = motion.omega_radps
    else:
        x = (np.asarray(t_ns) - m_t[0]).astype(float)
        xs = (m_t - m_t[0]).astype(float)
        v, w = (
            np.interp(x, xs, values, left=np.nan, right=np.nan)
            for values in (motion.v_mps, motion.omega_radps)
        )

    # Swivel angles: the robot's swivel encoders when its description says it has them, else
    # the exact no-slip model from estimated initial angles (no ground truth either way).
    geometry = caster_models.CasterGeometry.from_robot(robot)
    encoders = caster.swivel_encoders(robot, inputs.caster_joint_states)
    if encoders is not None:
        meas = caster.measured_angles(encoders)
        warnings.extend(meas.warnings)
        psi = interp_angles(t_ns, meas.t_ns, meas.values)
        del meas
        psi_source = "swivel_encoders"
    else:
        ok = np.isfinite(v) & np.isfinite(w)
        psi = np.full((n, len(CASTERS)), np.nan)
        if ok.any():
            psi0, _ = caster_models.initial_angles_rad(v[ok], w[ok], geometry)
            psi[ok] = wrap_rad(caster_models.integrate_exact(t_s[ok], v[ok], w[ok], geometry, psi0))
        psi_source = "exact_model"

    # Steady-window bins.
    window_ns = round(params.window_s * 1e9)
    idx = ((t_ns - t_ns[0]) // window_ns).astype(np.int64)
    n_win = int(idx.max()) + 1
    counts = np.bincount(idx, minlength=n_win)
    firsts = np.r_[0, np.flatnonzero(np.diff(idx)) + 1]
    present = np.unique(idx)

    radius = robot.geometry.drive_wheel_radius_m
    accel_slopes = []
    for j, wheel in enumerate(DRIVE_WHEELS):
        k = WHEELS.index(wheel)
        speed = js_on[:, 2 + j]
        roll = col[f"{wheel.label}_rolling_speed_mps"]
        np.multiply(speed, radius, out=roll)
        accel = np.gradient(speed, t_s)
        f_d = col[f"{wheel.label}_dissipative_n"]
        f_d[:] = drive_dissipative_n(js_on[:, j], force[k][0], robot, accel)
        f_d *= np.sign(roll)  # resistance opposes the motion
        accel_slopes.append(_window_slope(idx, n_win, t_s, speed))
    accel_w = np.nan_to_num(np.abs(np.stack(accel_slopes, 1)), nan=np.inf).max(axis=1)
    del js_on

    swivel_rms: dict[Wheel, np.ndarray] = {}
    for j, wheel in enumerate(CASTERS):
        k = WHEELS.index(wheel)
        psi_j = col[f"{wheel.label}_psi_rad"]
        psi_j[:] = psi[:, j]
        c, s = np.cos(psi_j), np.sin(psi_j)
        fx, fy = force[k][0], force[k][1]
        along, across = col[f"{wheel.label}_along_n"], col[f"{wheel.label}_across_n"]
        along[:] = fx * c + fy * s  # F . u(psi)
        across[:] = -fx * s + fy * c  # F . n(psi)
        px, py = geometry.pivots_m[j]
        roll = col[f"{wheel.label}_rolling_speed_mps"]
        roll[:] = (v - w * py) * c + (w * px) * s  # v_P . u(psi)
        f_d = col[f"{wheel.label}_dissipative_n"]
        np.negative(along, out=f_d)
        f_d *= np.sign(roll)
        del c, s
        rate = np.gradient(np.unwrap(np.nan_to_num(psi_j)), t_s)
        swivel_rms[wheel] = np.sqrt(_window_mean(idx, n_win, rate**2))
    del psi

    for k, wheel in enumerate(WHEELS):
        np.add(
            force[k][2],
            below_mass_kg(robot, wheel) * GRAVITY_MPS2,
            out=col[f"{wheel.label}_normal_n"],
        )

    com_xy, com_source = _com_xy(inputs, robot, com_result)
    points = mount_positions_m(robot)
    for out_name, group in (("casters", CASTERS), ("drive", DRIVE_WHEELS)):
        moment = col[f"yaw_moment_{out_name}_nm"]
        for i, wheel in enumerate(group):
            k = WHEELS.index(wheel)
            rx, ry = points[k, 0] - com_xy[0], points[k, 1] - com_xy[1]
            term = rx * force[k][1] - ry * force[k][0]  # ((p - c) x F)_z, summed in order
            if i == 0:
                moment[:] = term
            else:
                moment += term

    # Steady windows and per-window coefficients.
    window_cols: dict[str, list[np.ndarray]] = {
        q: []
        for q in (
            "t_start_ns",
            "wheel",
            "rolling_speed_mps",
            "dissipative_n",
            "normal_n",
            "coefficient",
        )
    }
    coefficients: list[Coefficient] = []
    for wheel in WHEELS:
        roll = col[f"{wheel.label}_rolling_speed_mps"]
        speed_w = _window_mean(idx, n_win, roll)
        fd_w = _window_mean(idx, n_win, col[f"{wheel.label}_dissipative_n"])
        n_w = _window_mean(idx, n_win, col[f"{wheel.label}_normal_n"])
        full_min = np.full(n_win, np.nan)
        full_min[present] = np.minimum.reduceat(np.abs(roll), firsts)
        steady = (
            (counts >= params.min_samples_per_window)
            & (full_min >= params.min_speed_mps)
            & (accel_w <= params.max_wheel_accel_radps2)
        )
        if wheel.is_caster:
            steady &= swivel_rms[wheel] <= params.max_swivel_rate_radps
        mu_w = fd_w / n_w
        at = np.flatnonzero(steady)
        window_cols["t_start_ns"].append(t_ns[0] + at * window_ns)
        window_cols["wheel"].append(np.full(at.size, wheel.label, dtype=object))
        window_cols["rolling_speed_mps"].append(speed_w[at])
        window_cols["dissipative_n"].append(fd_w[at])
        window_cols["normal_n"].append(n_w[at])
        window_cols["coefficient"].append(mu_w[at])
        mean, low, high = coefficient_interval(mu_w[steady], params.confidence)
        mu0, mu0_std, per_speed = speed_fit(
            speed_w[steady], mu_w[steady], params.min_speed_spread_mps
        )
        configured, with_axle = _configured(
            robot, wheel, float(np.nanmean(n_w[steady])) if steady.any() else float("nan")
        )
        coefficients.append(
            Coefficient(
                wheel=wheel.label,
                mean=mean,
                ci_low=low,
                ci_high=high,
                std=float(np.std(mu_w[steady], ddof=1)) if steady.sum() > 1 else float("nan"),
                n_windows=int(steady.sum()),
                configured=configured,
                configured_with_axle=with_axle,
                at_zero_speed=mu0,
                at_zero_speed_std=mu0_std,
                per_speed_s_per_m=per_speed,
            )
        )
    if not any(c.n_windows for c in coefficients):
        warnings.append("no steady windows: no rolling-resistance coefficients")
        windows = pd.DataFrame([])
    else:
        windows = pd.DataFrame(
            {
                q: np.concatenate(parts).astype(np.int64)
                if q == "t_start_ns"
                else (list(np.concatenate(parts)) if q == "wheel" else np.concatenate(parts))
                for q, parts in window_cols.items()
            }
        )

    samples = pd.DataFrame(block.T, columns=names, copy=False)
    samples.insert(0, "t_ns", t_ns)
    yaw_casters = col["yaw_moment_casters_nm"]
    coef_table = pd.DataFrame(
        [
            {
                "wheel": c.wheel,
                "coefficient": c.mean,
                "ci_low": c.ci_low,
                "ci_high": c.ci_high,
                "std": c.std,
                "windows": c.n_windows,
                "configured": c.configured,
                "configured_with_axle": c.configured_with_axle,
                "at_zero_speed": c.at_zero_speed,
                "at_zero_speed_std": c.at_zero_speed_std,
                "per_speed_s_per_m": c.per_speed_s_per_m,
            }
            for c in coefficients
        ]
    )
    return DissipativeResult(
        samples=samples,
        windows=windows,
        coefficient_table=coef_table,
        coefficients=tuple(coefficients),
        confidence=params.confidence,
        yaw_moment_casters_mean_nm=float(np.nanmean(yaw_casters)),
        yaw_moment_casters_rms_nm=float(np.sqrt(np.nanmean(yaw_casters**2))),
        swivel_angles=psi_source,
        motion_source=motion_source,
        com_source=com_source,
        warnings=tuple(warnings),
    )


def _com_xy(
    inputs: AnalysisInputs, robot: Robot, result: com.ComResult | None = None
) -> tuple[np.ndarray, str]:
    """CoM (x, y) for eq. 4.12: the mount-load estimate, else the description's."""
    if result is None:
        result = com.run(inputs)
    if result.skipped is None and result.estimate is not None:
        return np.asarray(result.estimate.com_m[:2], dtype=float), "mount_loads"
    return np.asarray(com_in_base_m(robot)[:2]), "description"


@dataclass(frozen=True, slots=True, kw_only=True)
class DissipativeResult:
    """The dissipative estimator's outcome (`run`).

    samples : per mount-wrench sample and wheel: rolling speed, dissipative force, normal
        load (casters also the force along and across and the swivel angle), and the eq. 4.12
        yaw moments. windows : the steady windows' means per wheel. coefficient_table : one
        row per wheel (`coefficients` as a table).
    coefficients : the rolling-resistance coefficient per wheel, `WHEELS` order.
    confidence : the t-intervals' confidence. yaw_moment_casters_* : mean and RMS of eq. 4.12.
    swivel_angles : "swivel_encoders" or "exact_model" (predicted from the motion);
    motion_source : "motion" or "joint_states";
    com_source : "mount_loads" (com's estimate) or "description".
    """

    skipped: str | None = None
    warnings: tuple[str, ...] = ()
    samples: pd.DataFrame | None = None
    windows: pd.DataFrame | None = None
    coefficient_table: pd.DataFrame | None = None
    coefficients: tuple[Coefficient, ...] = ()
    confidence: float = float("nan")
    yaw_moment_casters_mean_nm: float = float("nan")
    yaw_moment_casters_rms_nm: float = float("nan")
    swivel_angles: str = ""
    motion_source: str = ""
    com_source: str = ""

    @property
    def name(self) -> str:
        return NAME

    def to_metrics(self) -> dict[str, Any]:
        if self.skipped is not None:
            return {}
        return {
            "coefficients": {
                c.wheel: {
                    "mean": c.mean,
                    "ci_low": c.ci_low,
                    "ci_high": c.ci_high,
                    "windows": c.n_windows,
                    "configured": c.configured,
                    "configured_with_axle": c.configured_with_axle,
                    "at_zero_speed": c.at_zero_speed,
                    "at_zero_speed_std": c.at_zero_speed_std,
                    "per_speed_s_per_m": c.per_speed_s_per_m,
                }
                for c in self.coefficients
            },
            "confidence": self.confidence,
            "yaw_moment_casters_mean_nm": self.yaw_moment_casters_mean_nm,
            "yaw_moment_casters_rms_nm": self.yaw_moment_casters_rms_nm,
            "swivel_angles": self.swivel_angles,
            "motion": self.motion_source,
            "com": self.com_source,
        }

    def tables(self) -> dict[str, pd.DataFrame]:
        named = {
            "samples": self.samples,
            "windows": self.windows,
            "coefficients": self.coefficient_table,
        }
        return {name: df for name, df in named.items() if df is not None}

    def without_tables(self) -> DissipativeResult:
        return replace(self, samples=None, windows=None, coefficient_table=None)

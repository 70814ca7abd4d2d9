"""Centre of mass and mass from the six wheel-mount wrenches (thesis section 4.2, extended).

Physics. The mount sensors carry the sensed body (chassis and payload); the wheel assemblies
(drive wheels, caster forks and wheels) hang below them. With F_i, T_i the force and moment
wheel assembly i applies to the chassis at its mount p_i (base_link axes), Euler's equation about
the sensed body's centre of mass c (no roll or pitch acceleration on average) gives

    sum_i (p_i x F_i + T_i) = c x S,        S = sum_i F_i = m_s (a - g_vec)

with gravity acting at c. The x and y rows are linear in c:

    M_x =  c_y S_z - c_z S_y,    M_y = c_z S_x - c_x S_z

At rest S_x = S_y = 0 and c_x = -M_y/S_z, c_y = M_x/S_z (the thesis's load-weighted mean, plus
the mount moments: a caster's load acts at its contact point, `trail` behind the pivot, and the
sensor reports that as T_y). Accelerating, the apparent centre of mass shifts by
-c_z S_x/S_z = -c_z a_x/g (load transfer); regressing the apparent shift on a/g over windows
gives the height c_z. The ratio S_x/S_z is the sensed body's own specific-force ratio, exact at
its centre of mass; the IMU, mounted elsewhere, only classifies windows.

Windows average these sums (they are linear, so averaging keeps them exact up to the mean
angular-momentum change, which is bounded), which tames the contact noise of the simulator.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pandas as pd

from amr_tool.datasets import topics
from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.robot import (
    GRAVITY_MPS2,
    WHEELS,
    Robot,
    Wheel,
    mount_positions_m,
    rigid_bodies,
    total_mass_kg,
)
from amr_tool.estimators.base import AnalysisInputs
from amr_tool.estimators.caster import clean_series

NAME = "com"
# The `AnalysisInputs` fields `run` reads (analyze lets go of the others it no longer needs).
READS = frozenset({"robot", "imu", "joint_states", "mount_wrenches", "true_com"})
SENSED_BODIES = ("chassis", "payload")  # above the mount sensors; every other body hangs below


# --- mount wrenches on one time base -----------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class MountSamples:
    """The six mount wrenches on one time base.

    t_ns : (N,) int64 stamps.  force_n, torque_nm : (N, 6, 3), `Wheel` order, base_link axes.
    has_torque : False when the log's wrenches carry no torque columns (zeros were used).
    """

    t_ns: np.ndarray
    force_n: np.ndarray
    torque_nm: np.ndarray
    has_torque: bool
    motor_reaction: str = "unknown"
    warnings: tuple[str, ...] = ()


_FORCE = ("wrench.force.x", "wrench.force.y", "wrench.force.z")
_TORQUE = ("wrench.torque.x", "wrench.torque.y", "wrench.torque.z")


def missing_mounts(inputs: AnalysisInputs) -> str | None:
    """The skip line when a mount wrench topic is absent, else None."""
    for wheel in WHEELS:
        if inputs.mount_wrenches.get(wheel) is None or len(inputs.mount_wrenches[wheel]) == 0:
            return f"needs {topics.mount_wrench_topic(wheel)} ({topics.WRENCH_TYPE})"
    return None


def interp_columns(t_ns: np.ndarray, src_t_ns: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Linear interpolation of (M, k) columns onto t_ns, NaN outside the source span."""
    if np.array_equal(t_ns, src_t_ns):
        # the same stamps (a simulated log's six mount topics): interpolation at the knots
        # returns the values themselves, so skip it (an hour: 36 np.interp calls of 360 k)
        return np.array(values, dtype=float, copy=True).reshape(len(src_t_ns), -1)
    x = (np.asarray(t_ns) - src_t_ns[0]).astype(float)
    xs = (src_t_ns - src_t_ns[0]).astype(float)
    cols = [
        np.interp(x, xs, values[:, j], left=np.nan, right=np.nan) for j in range(values.shape[1])
    ]
    return np.stack(cols, axis=1) if cols else np.empty((x.size, 0))


@dataclass(frozen=True, slots=True, kw_only=True)
class MountColumns:
    """The six mount wrenches on one time base, as columns (what `MountSamples` holds).

    t_ns : (N,) int64.  force_n[i][a], torque_nm[i][a] : (N,) arrays, mount i in `Wheel`
    order, axis a (x, y, z) of base_link; zeros when the log has no torque columns. Views of
    the log's own columns when the six topics share increasing stamps and are finite (a
    simulated log: nothing to interpolate or drop), else columns of the interpolated arrays:
    read only.
    """

    t_ns: np.ndarray
    force_n: tuple[tuple[np.ndarray, ...], ...]
    torque_nm: tuple[tuple[np.ndarray, ...], ...]
    has_torque: bool
    motor_reaction: str = "unknown"
    warnings: tuple[str, ...] = ()


def _shared_and_clean(mounts: dict[Wheel, TopicData], names: tuple[str, ...]) -> bool:
    """Whether the six topics share strictly increasing stamps and all `names` are finite."""
    t0 = mounts[WHEELS[0]].stamp_ns
    if t0.size > 1 and not (t0[1:] > t0[:-1]).all():
        return False
    if not all(np.array_equal(mounts[w].stamp_ns, t0) for w in WHEELS[1:]):
        return False
    return all(np.isfinite(mounts[w].column(c)).all() for w in WHEELS for c in names)


def mount_columns(
    mounts: dict[Wheel, TopicData],
    joint_states: TopicData | None = None,
    *,
    with_torque: bool = True,
) -> MountColumns:
    """`align_mounts` as columns, without copies when nothing needs interpolating.

    with_torque False: the torque columns are not read (zeros) unless they must be aligned;
    NaN torques still drop their samples, as in `align_mounts`.
    """
    warnings: list[str] = []
    has_torque = all(all(c in mounts[w].columns for c in _TORQUE) for w in WHEELS)
    if not has_torque:
        warnings.append("mount wrenches carry no torque: caster trail moments are missing")
    names = _FORCE + (_TORQUE if has_torque else ())
    if _shared_and_clean(mounts, names):
        t_ns = np.asarray(mounts[WHEELS[0]].stamp_ns, dtype=np.int64)
        force = tuple(
            tuple(np.asarray(mounts[w].column(c), dtype=float) for c in _FORCE) for w in WHEELS
        )
        if has_torque and with_torque:
            torque = tuple(
                tuple(np.asarray(mounts[w].column(c), dtype=float) for c in _TORQUE) for w in WHEELS
            )
        else:
            zeros = np.zeros(t_ns.size)
            torque = tuple((zeros, zeros, zeros) for _ in WHEELS)
    else:
        t_ns, out = _aligned_array(mounts, names, warnings)
        force = tuple(tuple(out[:, i, a] for a in range(3)) for i in range(len(WHEELS)))
        if has_torque:
            torque = tuple(tuple(out[:, i, 3 + a] for a in range(3)) for i in range(len(WHEELS)))
        else:
            zeros = np.zeros(t_ns.size)
            torque = tuple((zeros, zeros, zeros) for _ in WHEELS)
    reaction = "unknown"
    if joint_states is not None and "effort" in joint_states.columns and t_ns.size:
        effort = np.stack([joint_states.joint("effort", j) for j in topics.DRIVE_JOINTS], 1)
        clean = clean_series(joint_states.topic, joint_states.stamp_ns, effort)
        if clean.t_ns.size >= 2:
            tau = interp_columns(t_ns, clean.t_ns, clean.values)
            tau = np.nan_to_num(tau, nan=0.0)
            if has_torque:
                t_y = np.stack([torque[0][1], torque[1][1]], axis=1)
                reaction = _motor_reaction(t_y, tau)
            else:
                reaction = "added"
            if reaction == "added":
                torque = (
                    (torque[0][0], torque[0][1] - tau[:, 0], torque[0][2]),
                    (torque[1][0], torque[1][1] - tau[:, 1], torque[1][2]),
                    *torque[2:],
                )
                warnings.append(
                    "drive-mount T_y does not follow the motor effort: added -effort as the "
                    "motor's reaction on the chassis"
                )
    return MountColumns(
        t_ns=t_ns,
        force_n=force,
        torque_nm=torque,
        has_torque=has_torque,
        motor_reaction=reaction,
        warnings=tuple(warnings),
    )


def _aligned_array(
    mounts: dict[Wheel, TopicData], names: tuple[str, ...], warnings: list[str]
) -> tuple[np.ndarray, np.ndarray]:
    """Clean each topic, interpolate onto the first one's stamps: (t_ns, (N, 6, k) values)."""
    series = []
    for wheel in WHEELS:
        data = mounts[wheel]
        values = np.stack([data.column(c) for c in names], axis=1)
        clean = clean_series(data.topic, data.stamp_ns, values)
        warnings.extend(clean.warnings)
        series.append(clean)
    t_ns = series[0].t_ns
    out = np.stack([interp_columns(t_ns, s.t_ns, s.values) for s in series], axis=1)
    ok = np.isfinite(out).all(axis=(1, 2))
    if (~ok).any():
        warnings.append(
            f"mount wrenches: dropped {int((~ok).sum())} samples outside the span of all six topics"
        )
        out, t_ns = out[ok], t_ns[ok]
    return t_ns, out


def align_mounts(
    mounts: dict[Wheel, TopicData], joint_states: TopicData | None = None
) -> MountSamples:
    """Interpolate all six wrenches onto the first one's stamps; count what was dropped.

    The drive motors push back on the chassis with -tau about y. A sensor between the chassis
    and a wheel assembly that includes the motor reports that in T_y; one that only sees the
    axle does not. With `joint_states` (effort = commanded torque) the slope of the drive
    mounts' T_y on the effort tells which: about -1 means included, about 0 means missing, and
    then -tau is added here (`MountSamples.motor_reaction`).
    """
    cols = mount_columns(mounts, joint_states)
    n = cols.t_ns.size
    force = np.empty((n, len(WHEELS), 3))
    torque = np.empty((n, len(WHEELS), 3))
    for i in range(len(WHEELS)):
        for a in range(3):
            force[:, i, a] = cols.force_n[i][a]
            torque[:, i, a] = cols.torque_nm[i][a]
    return MountSamples(
        t_ns=cols.t_ns,
        force_n=force,
        torque_nm=torque,
        has_torque=cols.has_torque,
        motor_reaction=cols.motor_reaction,
        warnings=cols.warnings,
    )


def _motor_reaction(t_y_nm: np.ndarray, tau_nm: np.ndarray) -> str:
    """'in_sensor' when T_y ~ -tau, 'added' when T_y does not follow tau, else 'unknown'."""
    x = tau_nm.ravel() - tau_nm.mean()
    y = t_y_nm.ravel() - t_y_nm.mean()
    sxx = float(x @ x)
    if sxx < 1e-6 * x.size:
        return "unknown"  # the effort hardly varies: nothing to tell it by
    slope = float(x @ y) / sxx
    if abs(slope + 1.0) < 0.25:
        return "in_sensor"
    if abs(slope) < 0.25:
        return "added"
    return "unknown"


def net_wrench(samples: MountSamples, mounts_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(S, M): summed force (N, 3) and moment about o' (N, 3) of the six mounts."""
    n_m = samples.force_n.shape[1]
    force = tuple(tuple(samples.force_n[:, i, a] for a in range(3)) for i in range(n_m))
    torque = tuple(tuple(samples.torque_nm[:, i, a] for a in range(3)) for i in range(n_m))
    s, m = _net_wrench_columns(force, torque, mounts_m)
    return np.stack(s, axis=1), np.stack(m, axis=1)


def _net_wrench_columns(
    force: tuple[tuple[np.ndarray, ...], ...],
    torque: tuple[tuple[np.ndarray, ...], ...],
    mounts_m: np.ndarray,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(S, M) as three (N,) columns each: sum_i F_i and sum_i (p_i x F_i) + sum_i T_i.

    The mounts are summed in order, the cross product as np.cross writes it, so the columns
    are those of the (N, 6, 3) form bit for bit.
    """
    s: list[np.ndarray] = []
    for a in range(3):
        acc = force[0][a] + force[1][a]
        for f in force[2:]:
            acc += f[a]
        s.append(acc)
    cross: list[np.ndarray] = []
    for i, f in enumerate(force):
        px, py, pz = mounts_m[i]
        c = (py * f[2] - pz * f[1], pz * f[0] - px * f[2], px * f[1] - py * f[0])
        if i == 0:
            cross = list(c)
        else:
            for a in range(3):
                cross[a] += c[a]
    m: list[np.ndarray] = []
    for a in range(3):
        t_sum = torque[0][a] + torque[1][a]
        for t in torque[2:]:
            t_sum += t[a]
        t_sum += cross[a]  # (sum of crosses) + (sum of torques): commutative, the same bits
        m.append(t_sum)
    return s, m


# --- windows -----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class ComParams:
    """Windowing and classification.

    window_s : window length; sums are averaged per window.
    rest_wheel_speed_radps : at rest when both drive-wheel speeds stay below this.
    rest_gyro_radps : and the IMU yaw rate stays below this.
    rest_accel_std_mps2 : and the horizontal IMU acceleration's scatter stays below this.
    steady_wheel_accel_radps2 : moving windows with a smaller mean wheel acceleration are steady.
    max_height_std_m : above this standard error the height is unobservable (too little
        acceleration); the description's height is used instead.
    min_excitation : nor below this span of a/g over the windows.
    """

    window_s: float = 0.5
    rest_wheel_speed_radps: float = 0.05
    rest_gyro_radps: float = 0.02
    rest_accel_std_mps2: float = 0.3
    steady_wheel_accel_radps2: float = 0.3
    max_height_std_m: float = 0.02
    min_excitation: float = 0.08
    min_samples_per_window: int = 5


def _window_means(index: np.ndarray, n: int, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-window (mean, count) of (N, k) values, windows 0..n-1."""
    counts = np.bincount(index, minlength=n).astype(float)
    sums = np.stack(
        [np.bincount(index, weights=values[:, j], minlength=n) for j in range(values.shape[1])], 1
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        return sums / counts[:, None], counts


def _window_std(index: np.ndarray, n: int, values: np.ndarray) -> np.ndarray:
    mean, _ = _window_means(index, n, values)
    sq, _ = _window_means(index, n, values**2)
    return np.asarray(np.sqrt(np.maximum(sq - mean**2, 0.0)))


def _bins(t_ns: np.ndarray, t0_ns: int, window_ns: int) -> np.ndarray:
    return np.asarray((np.asarray(t_ns) - t0_ns) // window_ns, dtype=np.int64)


def classify_windows(
    n_windows: int,
    t0_ns: int,
    window_ns: int,
    joint_states: TopicData | None,
    imu: TopicData | None,
    params: ComParams,
) -> tuple[np.ndarray, list[str]]:
    """Window kinds 'rest', 'steady', 'accelerating' (or 'unknown' without wheel speeds)."""
    warnings: list[str] = []
    kind = np.full(n_windows, "unknown", dtype=object)
    rest = np.ones(n_windows, dtype=bool)
    if joint_states is not None and "velocity" not in joint_states.columns:
        warnings.append(f"{joint_states.topic} has no velocity: windows classified without it")
        joint_states = None
    imu_fields = ("angular_velocity.z", "linear_acceleration.x", "linear_acceleration.y")
    if imu is not None and not all(f in imu.columns for f in imu_fields):
        warnings.append(
            f"{imu.topic} lacks gyro or accelerometer fields: windows classified without it"
        )
        imu = None
    if joint_states is not None:
        speeds = np.stack([joint_states.joint("velocity", j) for j in topics.DRIVE_JOINTS], 1)
        clean = clean_series(joint_states.topic, joint_states.stamp_ns, speeds)
        warnings.extend(clean.warnings)
        idx = _bins(clean.t_ns, t0_ns, window_ns)
        inside = (idx >= 0) & (idx < n_windows)
        idx, w, t = idx[inside], clean.values[inside], clean.t_ns[inside] * 1e-9
        peak = np.zeros(n_windows)
        np.maximum.at(peak, idx, np.abs(w).max(axis=1))
        rest &= peak < params.rest_wheel_speed_radps
        # Mean wheel acceleration per window: least-squares slope of speed against time.
        tm, cnt = _window_means(idx, n_windows, t[:, None])
        wm, _ = _window_means(idx, n_windows, w)
        dt = t - tm[idx, 0]
        sxx = np.bincount(idx, weights=dt**2, minlength=n_windows)
        sxy = np.stack(
            [
                np.bincount(idx, weights=dt * (w[:, j] - wm[idx, j]), minlength=n_windows)
                for j in range(2)
            ],
            1,
        )
        with np.errstate(invalid="ignore", divide="ignore"):
            slope = np.abs(sxy / sxx[:, None]).max(axis=1)
        steady = np.nan_to_num(slope, nan=np.inf) < params.steady_wheel_accel_radps2
        kind = np.where(rest, "rest", np.where(steady, "steady", "accelerating")).astype(object)
        kind[cnt < 2] = "unknown"
    if imu is not None:
        vals = np.stack(
            [
                imu.column("angular_velocity.z"),
                imu.column("linear_acceleration.x"),
                imu.column("linear_acceleration.y"),
            ],
            1,
        )
        clean = clean_series(imu.topic, imu.stamp_ns, vals)
        warnings.extend(clean.warnings)
        idx = _bins(clean.t_ns, t0_ns, window_ns)
        inside = (idx >= 0) & (idx < n_windows)
        idx, v = idx[inside], clean.values[inside]
        gyro, _ = _window_means(idx, n_windows, v[:, :1])
        acc_std = _window_std(idx, n_windows, v[:, 1:]).max(axis=1)
        quiet = (np.abs(gyro[:, 0]) < params.rest_gyro_radps) & (
            acc_std < params.rest_accel_std_mps2
        )
        demoted = (kind == "rest") & ~np.nan_to_num(quiet, nan=0.0).astype(bool)
        kind[demoted] = "accelerating"
        if joint_states is None:
            kind = np.where(np.nan_to_num(quiet, nan=0.0).astype(bool), "rest", "unknown").astype(
                object
            )
    return kind, warnings


# --- the estimate ------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class ComEstimate:
    """Centre of mass and mass from mount loads.

    com_m, com_std_m : (3,) whole robot in base_link (x = thesis b, y = thesis a, z height
        above o'); z is the description's value (std NaN) when the height was unobservable.
    sensed_com_m : (3,) the sensed body's (chassis + payload) centre of mass.
    height_observed : whether z came from load transfer.
    """

    com_m: np.ndarray
    com_std_m: np.ndarray
    sensed_com_m: np.ndarray
    sensed_mass_kg: float
    sensed_mass_std_kg: float
    total_mass_kg: float
    payload_mass_kg: float
    height_observed: bool
    n_windows: int


def _sensed_to_whole(
    robot: Robot, sensed_com: np.ndarray, sensed_mass: float
) -> tuple[np.ndarray, float]:
    """Whole-robot CoM (..., 3) from the sensed body's, adding the bodies below the sensors."""
    below = [(m, p) for name, m, p in rigid_bodies(robot) if name not in SENSED_BODIES]
    m_below = sum(m for m, _ in below)
    moment = sum((m * p for m, p in below), np.zeros(3))
    total = sensed_mass + m_below
    return (sensed_mass * sensed_com + moment) / total, total


def _sensed_prior_com(robot: Robot) -> np.ndarray:
    sensed = [(m, p) for name, m, p in rigid_bodies(robot) if name in SENSED_BODIES]
    return np.asarray(sum(m * p for m, p in sensed) / sum(m for m, _ in sensed))


def estimate_com(
    robot: Robot,
    s_n: np.ndarray,
    m_nm: np.ndarray,
    *,
    max_height_std_m: float = 0.02,
    min_excitation: float = 0.08,
    sensed_height_m: float | None = None,
) -> ComEstimate:
    """Least squares over window means S (K, 3) and M (K, 3) for the sensed body's c.

    Unknowns (c_x, c_y, c_z) from M_x = c_y S_z - c_z S_y and M_y = c_z S_x - c_x S_z (module
    docstring). Covariance sigma^2 (A^T A)^-1 with sigma^2 from the residuals (windows as
    independent samples). When the fitted height's standard error exceeds `max_height_std_m`,
    c_z is fixed to the description's value and only (c_x, c_y) are fitted; `sensed_height_m`
    fixes it to a given value instead (e.g. at rest, the height fitted over a driving log).
    The height also counts as unobservable when the windows' a/g (S_x/S_z, S_y/S_z) spans less
    than `min_excitation`: the shift it causes (h times that) would then be of the order of the
    sensors' biases, which the residual scatter does not show.
    """
    k = s_n.shape[0]
    zeros = np.zeros(k)
    a = np.concatenate(
        [np.stack([zeros, s_n[:, 2], -s_n[:, 1]], 1), np.stack([-s_n[:, 2], zeros, s_n[:, 0]], 1)]
    )
    b = np.concatenate([m_nm[:, 0], m_nm[:, 1]])
    prior = _sensed_prior_com(robot)

    def solve(cols: list[int], rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        sub = a[:, cols]
        sol, *_ = np.linalg.lstsq(sub, rhs, rcond=None)
        dof = max(rhs.size - len(cols), 1)
        sigma2 = float(np.sum((rhs - sub @ sol) ** 2) / dof)
        cov = sigma2 * np.linalg.pinv(sub.T @ sub)
        return sol, cov

    height_observed = False
    if sensed_height_m is None:
        sol, cov = solve([0, 1, 2], b)
        with np.errstate(invalid="ignore", divide="ignore"):
            ratios = s_n[:, :2] / s_n[:, 2:3]
        excitation = float(np.nanmax(np.ptp(ratios, axis=0))) if k > 1 else 0.0
        height_observed = bool(
            np.isfinite(cov[2, 2])
            and np.sqrt(cov[2, 2]) <= max_height_std_m
            and excitation >= min_excitation
        )
    if height_observed:
        sensed, sensed_std = sol, np.sqrt(np.diag(cov))
    else:
        c_z = prior[2] if sensed_height_m is None else sensed_height_m
        sol2, cov2 = solve([0, 1], b - a[:, 2] * c_z)
        sensed = np.array([sol2[0], sol2[1], c_z])
        sensed_std = np.array([np.sqrt(cov2[0, 0]), np.sqrt(cov2[1, 1]), np.nan])
    masses = s_n[:, 2] / GRAVITY_MPS2
    m_s = float(masses.mean())
    m_s_std = float(masses.std(ddof=1) / np.sqrt(k)) if k > 1 else float("nan")
    whole, total = _sensed_to_whole(robot, sensed, m_s)
    unloaded = total_mass_kg(robot.with_payload(None))
    return ComEstimate(
        com_m=whole,
        com_std_m=sensed_std * m_s / total,
        sensed_com_m=sensed,
        sensed_mass_kg=m_s,
        sensed_mass_std_kg=m_s_std,
        total_mass_kg=total,
        payload_mass_kg=total - unloaded,
        height_observed=height_observed,
        n_windows=k,
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class WindowSums:
    """Per-window means of S and M, window kinds and bounds (only windows with enough samples)."""

    t_start_ns: np.ndarray
    t_end_ns: np.ndarray
    s_n: np.ndarray
    m_nm: np.ndarray
    kind: np.ndarray
    n_samples: np.ndarray
    motor_reaction: str = "unknown"
    warnings: tuple[str, ...] = ()


def window_sums(
    inputs: AnalysisInputs, robot: Robot, params: ComParams, samples: MountSamples | None = None
) -> WindowSums:
    """Average the net mount wrench over fixed windows and classify them."""
    if samples is None:
        cols = mount_columns(inputs.mount_wrenches, inputs.joint_states)
        t_ns, motor_reaction, mount_warnings = cols.t_ns, cols.motor_reaction, cols.warnings
        s, m = _net_wrench_columns(cols.force_n, cols.torque_nm, mount_positions_m(robot))
    else:
        t_ns, motor_reaction, mount_warnings = (
            samples.t_ns,
            samples.motor_reaction,
            samples.warnings,
        )
        s_arr, m_arr = net_wrench(samples, mount_positions_m(robot))
        s, m = [s_arr[:, a] for a in range(3)], [m_arr[:, a] for a in range(3)]
    window_ns = round(params.window_s * 1e9)
    t0 = int(t_ns[0]) if t_ns.size else 0
    idx = _bins(t_ns, t0, window_ns)
    n = int(idx.max()) + 1 if idx.size else 0
    counts = np.bincount(idx, minlength=n).astype(float)
    sums = np.stack([np.bincount(idx, weights=c, minlength=n) for c in s + m], 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = sums / counts[:, None]
    kind, words = classify_windows(n, t0, window_ns, inputs.joint_states, inputs.imu, params)
    keep = counts >= params.min_samples_per_window
    starts = t0 + np.arange(n, dtype=np.int64) * window_ns
    return WindowSums(
        t_start_ns=starts[keep],
        t_end_ns=starts[keep] + window_ns,
        s_n=mean[keep, :3],
        m_nm=mean[keep, 3:],
        kind=kind[keep],
        n_samples=counts[keep].astype(np.int64),
        motor_reaction=motor_reaction,
        warnings=mount_warnings + tuple(words),
    )


def _truth_mean(true_com: TopicData | None, t0_ns: int, t1_ns: int) -> np.ndarray | None:
    if true_com is None:
        return None
    vals = np.stack([true_com.column(f"point.{a}") for a in "xyz"], 1)
    sel = (true_com.stamp_ns >= t0_ns) & (true_com.stamp_ns <= t1_ns) & np.isfinite(vals).all(1)
    if not sel.any():
        return None
    return np.asarray(vals[sel].mean(axis=0))


def _metrics(est: ComEstimate, truth: np.ndarray | None, robot: Robot) -> dict[str, Any]:
    out: dict[str, Any] = {
        "com_m": [float(v) for v in est.com_m],
        "com_std_m": [float(v) for v in est.com_std_m],
        "sensed_mass_kg": est.sensed_mass_kg,
        "sensed_mass_std_kg": est.sensed_mass_std_kg,
        "total_mass_kg": est.total_mass_kg,
        "payload_mass_kg": est.payload_mass_kg,
        "height_observed": est.height_observed,
        "windows": est.n_windows,
    }
    if truth is not None:
        err = est.com_m - truth
        out["true_com_m"] = [float(v) for v in truth]
        out["com_error_m"] = [float(v) for v in err]
        out["com_error_xy_m"] = float(np.hypot(err[0], err[1]))
    true_payload = robot.payload.mass_kg if robot.payload is not None else 0.0
    out["payload_mass_error_kg"] = est.payload_mass_kg - true_payload
    if true_payload > 0:
        out["payload_mass_error_rel"] = (est.payload_mass_kg - true_payload) / true_payload
    return out


def run(inputs: AnalysisInputs) -> ComResult:
    """CoM and mass at rest and over the whole log; a per-window table.

    Window columns: apparent_* is the thesis's load-weighted mean of the sensed loads (with the
    mount moments); sensed_corrected_* removes the load transfer -c_z a/g; corrected_* is that
    converted to the whole robot (the figure comparable with /ground_truth/com).
    """
    robot = inputs.robot
    if robot is None:
        return ComResult(skipped="needs a robot description (log metadata or --robot)")
    skip = missing_mounts(inputs)
    if skip:
        return ComResult(skipped=skip)
    params = ComParams()
    ws = window_sums(inputs, robot, params)
    warnings = list(ws.warnings)
    if ws.s_n.shape[0] < 2:
        return ComResult(
            skipped="needs at least two windows of mount wrenches",
            warnings=tuple(warnings),
        )
    everything = estimate_com(
        robot,
        ws.s_n,
        ws.m_nm,
        max_height_std_m=params.max_height_std_m,
        min_excitation=params.min_excitation,
    )
    truth = _truth_mean(inputs.true_com, int(ws.t_start_ns[0]), int(ws.t_end_ns[-1]))
    fits = {"driving": _metrics(everything, truth, robot)}
    at_rest = ws.kind == "rest"
    best = everything
    if at_rest.sum() >= 2:
        # At rest S_x = S_y = 0: the height hardly matters; use the driving fit's when observed.
        height = everything.sensed_com_m[2] if everything.height_observed else None
        rest = estimate_com(
            robot,
            ws.s_n[at_rest],
            ws.m_nm[at_rest],
            max_height_std_m=0.0,
            sensed_height_m=height,
        )
        rest_truth = _truth_mean(
            inputs.true_com, int(ws.t_start_ns[at_rest][0]), int(ws.t_end_ns[at_rest][-1])
        )
        fits["rest"] = _metrics(rest, rest_truth, robot)
        best = rest
    else:
        warnings.append("no windows at rest: mass and CoM from moving windows only")
    if not everything.height_observed:
        warnings.append(
            "too little acceleration to observe the CoM height: description's height used"
        )

    c_z = everything.sensed_com_m[2]
    s, m = ws.s_n, ws.m_nm
    sensed_x = (c_z * s[:, 0] - m[:, 1]) / s[:, 2]
    sensed_y = (m[:, 0] + c_z * s[:, 1]) / s[:, 2]
    sensed_xyz = np.column_stack([sensed_x, sensed_y, np.full(sensed_x.size, c_z)])
    whole, _ = _sensed_to_whole(robot, sensed_xyz, best.sensed_mass_kg)
    table = pd.DataFrame(
        {
            "t_start_ns": ws.t_start_ns,
            "t_end_ns": ws.t_end_ns,
            "kind": ws.kind.astype(str),
            "samples": ws.n_samples,
            "sensed_mass_kg": s[:, 2] / GRAVITY_MPS2,
            "ax_over_g": s[:, 0] / s[:, 2],
            "ay_over_g": s[:, 1] / s[:, 2],
            "apparent_x_m": -m[:, 1] / s[:, 2],
            "apparent_y_m": m[:, 0] / s[:, 2],
            "sensed_corrected_x_m": sensed_x,
            "sensed_corrected_y_m": sensed_y,
            "corrected_x_m": whole[:, 0],
            "corrected_y_m": whole[:, 1],
        }
    )
    return ComResult(
        windows=table,
        estimate=best,
        source="rest" if best is not everything else "driving",
        fits=fits,
        height_m=float(everything.com_m[2]) if everything.height_observed else None,
        height_std_m=float(everything.com_std_m[2]) if everything.height_observed else None,
        motor_reaction=ws.motor_reaction,
        warnings=tuple(warnings),
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class ComResult:
    """The com estimator's outcome (`run`).

    windows : one row per window (its kind, sums and the apparent and corrected CoM).
    estimate : the reported fit: over the windows at rest when there are two or more
        (`source` "rest"), else over all windows ("driving").
    fits : "driving" (and "rest") -> that fit's figures and its errors against the truth.
    height_m, height_std_m : the whole robot's CoM height from load transfer; None when too
        little acceleration made it unobservable (the estimate then carries the description's).
    motor_reaction : how the mounts carry the drive motors' reaction ("added", "in_sensor").
    """

    skipped: str | None = None
    warnings: tuple[str, ...] = ()
    windows: pd.DataFrame | None = None
    estimate: ComEstimate | None = None
    source: str = ""
    fits: dict[str, dict[str, Any]] = field(default_factory=dict)
    height_m: float | None = None
    height_std_m: float | None = None
    motor_reaction: str = ""

    @property
    def name(self) -> str:
        return NAME

    def to_metrics(self) -> dict[str, Any]:
        best = self.estimate
        if self.skipped is not None or best is None:
            return {}
        return {
            **self.fits,
            "com_m": [float(v) for v in best.com_m],
            "com_std_m": [float(v) for v in best.com_std_m],
            "height_m": self.height_m,
            "height_std_m": self.height_std_m,
            "total_mass_kg": best.total_mass_kg,
            "payload_mass_kg": best.payload_mass_kg,
            "from": self.source,
            "motor_reaction": self.motor_reaction,
        }

    def tables(self) -> dict[str, pd.DataFrame]:
        return {} if self.windows is None else {"windows": self.windows}

    def without_tables(self) -> ComResult:
        return replace(self, windows=None)

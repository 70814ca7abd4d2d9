"""The six wheel-mount wrenches on one time base, their net wrench, and its window means.

The com estimator (`estimators.com`) fits the centre of mass to the net force S = sum_i F_i and
its moment M = sum_i (p_i x F_i + T_i) about o' (mounts p_i in base_link, `Wheel` order). This
module aligns the six mount topics (`mount_columns`: views of the log's columns when they
share stamps, else cleaned and interpolated onto the first one's; the drive motors' reaction
added when the sensors do not carry it), sums them (`_net_wrench_columns`), averages S and M
over fixed windows and classifies each window as at rest, steady or accelerating from the
drive-wheel speeds and the IMU (`window_sums`, `classify_windows`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from amr_tool.datasets import topics
from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.robot import WHEELS, Robot, Wheel, mount_positions_m
from amr_tool.estimators.base import AnalysisInputs
from amr_tool.estimators.signals import clean_series, interp_columns

_FORCE = ("wrench.force.x", "wrench.force.y", "wrench.force.z")
_TORQUE = ("wrench.torque.x", "wrench.torque.y", "wrench.torque.z")


def missing_mounts(inputs: AnalysisInputs) -> str | None:
    """The skip line when a mount wrench topic is absent, else None."""
    for wheel in WHEELS:
        if inputs.mount_wrenches.get(wheel) is None or len(inputs.mount_wrenches[wheel]) == 0:
            return f"needs {topics.mount_wrench_topic(wheel)} ({topics.WRENCH_TYPE})"
    return None


@dataclass(frozen=True, slots=True, kw_only=True)
class MountColumns:
    """The six mount wrenches on one time base, as columns.

    t_ns : (N,) int64.  force_n[i][a], torque_nm[i][a] : (N,) arrays, mount i in `Wheel`
    order, axis a (x, y, z) of base_link; zeros when the log has no torque columns
    (has_torque False). Views of the log's own columns when the six topics share increasing
    stamps and are finite (a simulated log: nothing to interpolate or drop), else columns of
    the interpolated arrays: read only. motor_reaction: see `mount_columns`.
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
    """Interpolate all six wrenches onto the first one's stamps; count what was dropped.

    Without copies when nothing needs interpolating. with_torque False: the torque columns
    are not read (zeros) unless they must be aligned; NaN torques still drop their samples.

    The drive motors push back on the chassis with -tau about y. A sensor between the chassis
    and a wheel assembly that includes the motor reports that in T_y; one that only sees the
    axle does not. With `joint_states` (effort = commanded torque) the slope of the drive
    mounts' T_y on the effort tells which: about -1 means included, about 0 means missing, and
    then -tau is added here (`MountColumns.motor_reaction`).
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


def _net_wrench_columns(
    force: tuple[tuple[np.ndarray, ...], ...],
    torque: tuple[tuple[np.ndarray, ...], ...],
    mounts_m: np.ndarray,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(S, M) as three (N,) columns each: sum_i F_i and sum_i (p_i x F_i) + sum_i T_i, the
    net force and its moment about o' of mounts at mounts_m (6, 3). The mounts are summed in
    `Wheel` order, the cross product term by term as np.cross writes it."""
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


def window_sums(inputs: AnalysisInputs, robot: Robot, params: ComParams) -> WindowSums:
    """Average the net mount wrench over fixed windows and classify them."""
    cols = mount_columns(inputs.mount_wrenches, inputs.joint_states)
    t_ns, motor_reaction, mount_warnings = cols.t_ns, cols.motor_reaction, cols.warnings
    s, m = _net_wrench_columns(cols.force_n, cols.torque_nm, mount_positions_m(robot))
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

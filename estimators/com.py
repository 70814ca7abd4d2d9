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
angular-momentum change, which is bounded), which tames the contact noise of the simulator;
`estimators.com_windows` aligns the mounts and builds the window means and kinds, this module
fits c and the mass to them (`estimate_com`) and reports the fits (`run`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pandas as pd

from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.robot import (
    CASTERS,
    GRAVITY_MPS2,
    WHEELS,
    Robot,
    mount_positions_m,
    rigid_bodies,
    total_mass_kg,
)
from amr_tool.estimators import caster, caster_models
from amr_tool.estimators.base import AnalysisInputs, no_robot_reason
from amr_tool.estimators.com_windows import (
    ComParams,
    WindowSums,
    missing_mounts,
    mount_columns,
    window_sums,
)
from amr_tool.estimators.signals import interp_angles

NAME = "com"
# The `AnalysisInputs` fields `run` reads (analyze lets go of the others it no longer needs).
READS = frozenset(
    {"robot", "urdf", "imu", "joint_states", "mount_wrenches", "true_com", "caster_joint_states"}
)
SENSED_BODIES = ("chassis", "payload")  # above the mount sensors; every other body hangs below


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
    return _estimate(robot, sensed, sensed_std, s_n[:, 2], height_observed=height_observed)


def _estimate(
    robot: Robot,
    sensed: np.ndarray,
    sensed_std: np.ndarray,
    sensed_fz_n: np.ndarray,
    *,
    height_observed: bool,
) -> ComEstimate:
    """The whole robot's CoM from the sensed bodies' CoM `sensed` (3,) m with its std (3,) and
    the sensed vertical load of each of the K windows `sensed_fz_n` (K,) N."""
    k = sensed_fz_n.size
    masses = sensed_fz_n / GRAVITY_MPS2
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


def contact_points_m(robot: Robot, psi_rad: np.ndarray) -> np.ndarray:
    """Where each wheel's vertical load acts, (N, 6, 2) x, y in base_link, `WHEELS` order:
    the drive wheels under their axles, each caster `trail` behind its pivot along its
    rolling direction, pivot - e (cos psi, sin psi). psi_rad (N, 4) in `CASTERS` order."""
    psi = np.asarray(psi_rad, dtype=float)
    points = np.broadcast_to(mount_positions_m(robot)[:, :2], (psi.shape[0], len(WHEELS), 2))
    points = points.copy()
    e = robot.geometry.caster_trail_m
    for j, wheel in enumerate(CASTERS):
        k = WHEELS.index(wheel)
        points[:, k, 0] -= e * np.cos(psi[:, j])
        points[:, k, 1] -= e * np.sin(psi[:, j])
    return points


def _predicted_swivel_rad(inputs: AnalysisInputs, robot: Robot, t_ns: np.ndarray) -> np.ndarray:
    """Swivel angles (N, 4) on t_ns without ground truth: the robot's swivel encoders when its
    description has them, else the exact no-slip model on the drive-wheel speeds from an
    estimated start (`caster_models.initial_angles_rad`; the rest prior, 0, with no encoders)."""
    encoders = caster.swivel_encoders(robot, inputs.caster_joint_states)
    if encoders is not None:
        meas = caster.measured_angles(encoders)
        if meas.t_ns.size >= 2:
            return np.nan_to_num(interp_angles(t_ns, meas.t_ns, meas.values))
    js = inputs.joint_states
    if js is None or "velocity" not in js.columns:
        return np.zeros((t_ns.size, len(CASTERS)))
    motion = caster.motion_from_joint_states(js, robot)
    if motion.t_ns.size < 2:
        return np.zeros((t_ns.size, len(CASTERS)))
    geometry = caster_models.CasterGeometry.from_robot(robot)
    t_s = (motion.t_ns - motion.t_ns[0]) * 1e-9
    psi0, _ = caster_models.initial_angles_rad(motion.v_mps, motion.omega_radps, geometry)
    psi = caster_models.integrate_exact(t_s, motion.v_mps, motion.omega_radps, geometry, psi0)
    # before the first encoder sample: the start; after the last: the last angle
    out = interp_angles(t_ns, motion.t_ns, psi)
    first = t_ns < motion.t_ns[0]
    out[first] = psi0
    out[t_ns > motion.t_ns[-1]] = psi[-1]
    return np.asarray(out)


def forces_only_at_rest(
    inputs: AnalysisInputs, robot: Robot, ws: WindowSums, sensed_height_m: float
) -> ComEstimate | None:
    """The thesis's CoM from the vertical loads alone (no mount moments), over the windows at
    rest: c = sum_i F_z,i q_i / sum_i F_z,i with q_i where wheel i's load acts
    (`contact_points_m`, casters at their predicted angles). None without two rest windows.

    The loads of what hangs below the sensors act at their own centres, not at q_i: about
    0.8 kg x g x (a few cm) per caster against the whole load, below 0.1 mm.
    """
    rest = ws.kind == "rest"
    if rest.sum() < 2:
        return None
    cols = mount_columns(inputs.mount_wrenches, with_torque=False)
    t_ns = cols.t_ns
    k = np.searchsorted(ws.t_start_ns, t_ns, side="right") - 1
    inside = (k >= 0) & (t_ns < ws.t_end_ns[np.clip(k, 0, None)])
    inside &= rest[np.clip(k, 0, None)]
    if not inside.any():
        return None
    at = np.flatnonzero(inside)
    fz = np.stack([cols.force_n[i][2][at] for i in range(len(WHEELS))], 1)  # (n, 6)
    points = contact_points_m(robot, _predicted_swivel_rad(inputs, robot, t_ns[at]))
    s_z = fz.sum(axis=1)
    xy = np.einsum("ni,nia->na", fz, points) / s_z[:, None]
    window = k[at]
    ids, index = np.unique(window, return_inverse=True)
    counts = np.bincount(index).astype(float)
    per_window = np.stack(
        [np.bincount(index, weights=xy[:, a]) / counts for a in range(2)]
        + [np.bincount(index, weights=s_z) / counts],
        1,
    )
    n_w = ids.size
    sensed = np.array([per_window[:, 0].mean(), per_window[:, 1].mean(), sensed_height_m])
    sensed_std = np.array(
        [*(per_window[:, :2].std(axis=0, ddof=1) / np.sqrt(n_w)), np.nan]
        if n_w > 1
        else [np.nan] * 3
    )
    return _estimate(robot, sensed, sensed_std, per_window[:, 2], height_observed=False)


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
        return ComResult(skipped=no_robot_reason(inputs.urdf))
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
        forces_only = forces_only_at_rest(inputs, robot, ws, float(rest.sensed_com_m[2]))
        if forces_only is not None:
            fits["rest_forces_only"] = _metrics(forces_only, rest_truth, robot)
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
    fits : "driving" (and "rest", and "rest_forces_only": the thesis's vertical loads alone,
        `forces_only_at_rest`) -> that fit's figures and its errors against the truth.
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

"""Caster swivel angles in closed form and by the exact no-slip ODE (thesis section 3.3).

Angle convention: psi is the swivel angle of a caster relative to base_link x, positive
counter-clockwise about z, psi = 0 the neutral pose (wheel axle `trail_m` behind the pivot, the
pose a caster takes while the robot drives forward). The caster's rolling direction in base_link
is u(psi) = (cos psi, sin psi); the ground contact point sits at pivot - trail * u(psi).

This module holds the caster geometry and the models' pointwise parts, both driven by the
platform motion (forward speed v of o' and yaw rate omega):

- exact: lateral no-slip at the contact point. With beta = yaw + psi the caster heading in the
  world and n(beta) = (-sin beta, cos beta), beta_dot = (v_P . n(beta)) / e
  (docs/PHYSICS_NOTES.md, "Caster kinematics"). In base_link that is
  psi_dot = (v_P_base . n(psi)) / e - omega, with v_P_base = (v - omega p_y, omega p_x);
  `integrate_exact` integrates it, `final_angle_exact_rad` is its steady-turning fixed point.
- thesis: eq. 3.23's final angle (`final_angle_thesis_rad`: the wheel rolls along the pivot's
  velocity, i.e. perpendicular to the line ICR -> pivot) and the unfolded sine eq. 3.26 moves
  along; `estimators.caster_thesis` chains the model over a motion's manoeuvre segments.

Wrap-around: the ODE state is continuous (a caster flip while reversing takes it through +-pi);
every comparison uses wrapped differences, `wrap_rad(a - b)` in [-pi, pi).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from amr_tool.datasets.frames import wrap_rad
from amr_tool.datasets.robot import CASTERS, Robot, mount_position_m


@dataclass(frozen=True, slots=True, kw_only=True)
class CasterGeometry:
    """Swivel pivots in base_link (x, y), shape (4, 2), rows in `CASTERS` order; trail in m."""

    pivots_m: np.ndarray
    trail_m: float

    def __post_init__(self) -> None:
        if self.pivots_m.ndim != 2 or self.pivots_m.shape[1] != 2:
            raise ValueError(f"pivots_m must be (n, 2), got {self.pivots_m.shape}")
        if not self.trail_m > 0:
            raise ValueError(f"trail_m must be positive, got {self.trail_m}")

    @classmethod
    def from_robot(cls, robot: Robot) -> CasterGeometry:
        pivots = np.stack([mount_position_m(robot, w)[:2] for w in CASTERS])
        return cls(pivots_m=pivots, trail_m=robot.geometry.caster_trail_m)


# --- closed forms ------------------------------------------------------------------------------


def pivot_velocity_base(
    v_mps: np.ndarray, omega_radps: np.ndarray, pivot_m: np.ndarray
) -> np.ndarray:
    """Velocity of a point fixed in base_link, in base_link axes, shape (..., 2)."""
    v = np.asarray(v_mps, dtype=float)
    w = np.asarray(omega_radps, dtype=float)
    return np.stack([v - w * pivot_m[1], w * pivot_m[0]], axis=-1)


def final_angle_thesis_rad(
    v_mps: np.ndarray | float, omega_radps: np.ndarray | float, pivot_m: np.ndarray
) -> np.ndarray:
    """Eq. 3.23 generalised: the wheel points along the pivot's velocity.

    For a left turn about an ICR at distance s on the base_link y axis this is the thesis's
    pi/2 - alpha_i with tan(alpha_i) = (s -+ f)/h (eqs. 3.24, 3.25); the phi term of eq. 3.23 is
    the world yaw, absent in base_link.
    """
    vp = pivot_velocity_base(np.asarray(v_mps), np.asarray(omega_radps), pivot_m)
    return np.asarray(np.arctan2(vp[..., 1], vp[..., 0]))


def final_angle_exact_rad(
    v_mps: np.ndarray | float, omega_radps: np.ndarray | float, pivot_m: np.ndarray, trail_m: float
) -> np.ndarray:
    """Steady-turning fixed point of the no-slip ODE (the stable, trailing one).

    The wheel rolls perpendicular to the line ICR -> contact point: with d = pivot - ICR,
    d . u(psi) = e, and the contact point moves along +u. That gives
    psi = angle(d) + sign(omega) acos(e / |d|). Straight motion (omega = 0): 0 forward, pi in
    reverse. NaN when the ICR lies within the trail circle (no steady rolling solution).
    """
    v = np.asarray(v_mps, dtype=float)
    w = np.asarray(omega_radps, dtype=float)
    v, w = np.broadcast_arrays(v, w)
    turning = w != 0.0
    w_safe = np.where(turning, w, 1.0)
    icr_y = np.where(turning, v / w_safe, 0.0)
    dx = pivot_m[0] * np.ones_like(v)
    dy = pivot_m[1] - icr_y
    dist = np.hypot(dx, dy)
    ratio = np.where(dist > 0, trail_m / np.where(dist > 0, dist, 1.0), np.inf)
    with np.errstate(invalid="ignore"):
        psi = np.arctan2(dy, dx) + np.sign(w) * np.arccos(np.where(ratio <= 1, ratio, np.nan))
    straight = np.where(v >= 0, 0.0, np.pi)
    return np.asarray(wrap_rad(np.where(turning, psi, straight)))


def initial_angles_rad(
    v_mps: np.ndarray, omega_radps: np.ndarray, geometry: CasterGeometry, moving_mps: float = 0.02
) -> tuple[np.ndarray, str]:
    """Swivel angles at a motion's first sample, estimated without measuring them, shape (n_c,).

    A log that starts at rest (every pivot slower than `moving_mps`) gets the prior 0, the
    neutral trailing pose a caster is left in when the robot last drove forward: "rest_prior".
    A log that starts in motion gets the steady angle of its first sample's motion
    (`final_angle_exact_rad`; eq. 3.23's where the ICR lies inside the trail circle), i.e. the
    casters taken as already settled into the motion the log starts in: "settled". Either
    estimate is forgotten as the robot rolls: the no-slip ODE pulls every start towards the same
    angle within a few trails of travel (tan(psi/2) decays as exp(-s / trail) on a straight).
    """
    v = np.asarray(v_mps, dtype=float)
    w = np.asarray(omega_radps, dtype=float)
    n_c = geometry.pivots_m.shape[0]
    if v.size == 0:
        return np.zeros(n_c), "rest_prior"
    v0, w0 = float(v[0]), float(w[0])
    speeds = np.array(
        [np.hypot(*pivot_velocity_base(np.array(v0), np.array(w0), p)) for p in geometry.pivots_m]
    )
    if not np.isfinite(speeds).all() or (speeds < moving_mps).all():
        return np.zeros(n_c), "rest_prior"
    psi = np.array(
        [float(final_angle_exact_rad(v0, w0, p, geometry.trail_m)) for p in geometry.pivots_m]
    )
    fallback = np.array([float(final_angle_thesis_rad(v0, w0, p)) for p in geometry.pivots_m])
    return np.where(np.isfinite(psi), psi, fallback), "settled"


def unfolded_sin(psi_rad: np.ndarray | float) -> np.ndarray:
    """sin psi, continued monotonically past +-90 deg: 2 sign(psi) - sin psi there, in (-2, 2)."""
    psi = wrap_rad(psi_rad)
    s = np.sin(psi)
    return np.asarray(np.where(np.abs(psi) <= np.pi / 2, s, 2.0 * np.sign(psi) - s))


def _clip(x: np.ndarray, low: float, high: float) -> np.ndarray:
    """np.clip's values (NaN passes) without its Python-level overhead on small arrays."""
    return np.minimum(np.maximum(x, low), high)


def unfolded_asin(value: np.ndarray) -> np.ndarray:
    """Inverse of `unfolded_sin` on [-2, 2] -> [-pi, pi]."""
    s = _clip(value, -2.0, 2.0)
    inner = np.arcsin(_clip(s, -1.0, 1.0))
    return np.asarray(
        np.where(
            s > 1.0,
            np.pi - np.arcsin(_clip(2.0 - s, -1.0, 1.0)),
            np.where(s < -1.0, -np.pi + np.arcsin(_clip(2.0 + s, -1.0, 1.0)), inner),
        )
    )


# --- exact ODE ---------------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def _psi_rate(psi: float, v: float, w: float, px: float, py: float, e: float) -> float:
    return (-(v - w * py) * np.sin(psi) + w * px * np.cos(psi)) / e - w


@numba.njit(cache=True, nogil=True)
def _integrate_rk4(
    t_s: np.ndarray,
    v: np.ndarray,
    w: np.ndarray,
    pivots: np.ndarray,
    e: float,
    psi0: np.ndarray,
    max_step: float,
) -> np.ndarray:
    n, m = t_s.shape[0], pivots.shape[0]
    out = np.empty((n, m))
    reach = 0.0
    for j in range(m):
        reach = max(reach, np.hypot(pivots[j, 0], pivots[j, 1]))
    px, py = pivots[:, 0].copy(), pivots[:, 1].copy()
    y = psi0.copy()
    k1, k2, k3, k4 = np.empty(m), np.empty(m), np.empty(m), np.empty(m)
    # Rows copied by element loops, not `out[k] = y`: numba compiles a formatted
    # shape-mismatch message (str, join) into every array-valued slice assignment, most of
    # this kernel's first compile (docs/PERFORMANCE.md, "First run"). The same values.
    for j in range(m):
        out[0, j] = y[j]
    for k in range(n - 1):
        dt = t_s[k + 1] - t_s[k]
        v0, v1, w0, w1 = v[k], v[k + 1], w[k], w[k + 1]
        # Bound on |d psi_dot / d psi| over the interval: substep so that it times h stays
        # small. The same substeps for every caster.
        lip = (max(abs(v0), abs(v1)) + max(abs(w0), abs(w1)) * (reach + e)) / e
        nsub = max(1, int(np.ceil(lip * dt / max_step)))
        h = dt / nsub
        for s in range(nsub):
            a0 = s / nsub
            am = (s + 0.5) / nsub
            a1 = (s + 1.0) / nsub
            va, wa = v0 + (v1 - v0) * a0, w0 + (w1 - w0) * a0
            vm, wm = v0 + (v1 - v0) * am, w0 + (w1 - w0) * am
            vb, wb = v0 + (v1 - v0) * a1, w0 + (w1 - w0) * a1
            # Stage by stage across the casters: their independent chains (each stage waits
            # for the previous one's sin/cos) overlap in one core, which one caster at a time
            # (or one thread per caster) cannot: half the CPU time, the same operations.
            for j in range(m):
                k1[j] = _psi_rate(y[j], va, wa, px[j], py[j], e)
            for j in range(m):
                k2[j] = _psi_rate(y[j] + 0.5 * h * k1[j], vm, wm, px[j], py[j], e)
            for j in range(m):
                k3[j] = _psi_rate(y[j] + 0.5 * h * k2[j], vm, wm, px[j], py[j], e)
            for j in range(m):
                k4[j] = _psi_rate(y[j] + h * k3[j], vb, wb, px[j], py[j], e)
            for j in range(m):
                y[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        for j in range(m):
            out[k + 1, j] = y[j]
    return out


def integrate_exact(
    t_s: np.ndarray,
    v_mps: np.ndarray,
    omega_radps: np.ndarray,
    geometry: CasterGeometry,
    psi0_rad: np.ndarray | None = None,
    *,
    max_step: float = 0.02,
) -> np.ndarray:
    """Integrate the no-slip ODE for every caster, shape (N, n_casters), unwrapped radians.

    RK4 with v and omega linear between samples, substepped so that (Lipschitz bound x step)
    stays below `max_step` (about 1e-9 rad error per metre travelled at the default).
    """
    t = np.ascontiguousarray(t_s, dtype=float)
    n_c = geometry.pivots_m.shape[0]
    psi0 = np.zeros(n_c) if psi0_rad is None else np.asarray(psi0_rad, dtype=float).reshape(n_c)
    if t.size == 0:
        return np.empty((0, n_c))
    return np.asarray(
        _integrate_rk4(
            t,
            np.ascontiguousarray(v_mps, dtype=float),
            np.ascontiguousarray(omega_radps, dtype=float),
            np.ascontiguousarray(geometry.pivots_m, dtype=float),
            float(geometry.trail_m),
            np.ascontiguousarray(psi0),
            float(max_step),
        )
    )

"""Caster swivel-angle prediction (thesis section 3.3): the thesis model and the exact no-slip ODE.

Angle convention: psi is the swivel angle of a caster relative to base_link x, positive
counter-clockwise about z, psi = 0 the neutral pose (wheel axle `trail_m` behind the pivot, the
pose a caster takes while the robot drives forward). The caster's rolling direction in base_link
is u(psi) = (cos psi, sin psi); the ground contact point sits at pivot - trail * u(psi).

Models, both driven by the platform motion (forward speed v of o' and yaw rate omega):

- exact: lateral no-slip at the contact point. With beta = yaw + psi the caster heading in the
  world and n(beta) = (-sin beta, cos beta), beta_dot = (v_P . n(beta)) / e (NOTES.md). In base_link
  that is psi_dot = (v_P_base . n(psi)) / e - omega, with v_P_base = (v - omega p_y, omega p_x).
- thesis: per manoeuvre segment, eq. 3.23 (final angle: the wheel rolls along the pivot's
  velocity, i.e. perpendicular to the line ICR -> pivot), eq. 3.26 (transition from the angle at
  the start of a turn), eq. 3.31 (straight motion: tan(psi/2) = tan(psi_0/2) exp(-s/e)).

Wrap-around: the ODE state is continuous (a caster flip while reversing takes it through +-pi);
every comparison uses wrapped differences, `wrap_rad(a - b)` in [-pi, pi).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from enum import StrEnum

import numba
import numpy as np
import pandas as pd

from amr_tool.datasets import topics
from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.robot import CASTERS, Robot, Wheel, mount_position_m
from amr_tool.estimators.base import AnalysisInputs, Motion

NAME = "caster"
# The `AnalysisInputs` fields `run` reads: analyze lets go of the others before running it
# (tests/estimators/test_analysis_graph.py checks the list against the code).
READS = frozenset({"robot", "joint_states", "true_casters"})


def wrap_rad(angle_rad: np.ndarray | float) -> np.ndarray:
    """Wrap angles into [-pi, pi)."""
    a = np.asarray(angle_rad, dtype=float)
    if a.size < 1 << 15:
        return np.mod(a + np.pi, 2.0 * np.pi) - np.pi
    out = np.empty(a.shape)
    _wrap_into(np.ascontiguousarray(a).reshape(-1), out.reshape(-1))
    return out


@numba.njit(cache=True, nogil=True)
def _wrap_into(angle_rad: np.ndarray, out: np.ndarray) -> None:
    # np.mod's own steps (fmod, then the sign fix-up), so the same bits at twice the speed
    for i in range(angle_rad.size):
        out[i] = np.mod(angle_rad[i] + np.pi, 2.0 * np.pi) - np.pi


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


def straight_return_rad(
    distance_m: np.ndarray, psi_start_rad: float | np.ndarray, trail_m: float
) -> np.ndarray:
    """Eq. 3.31 (exact for straight motion): tan(psi/2) = tan(psi_start/2) exp(-s/e).

    `distance_m` is signed (negative while reversing, when the caster swings towards pi).
    Written with atan2 so that psi_start = pi is handled.
    """
    k = np.clip(np.asarray(distance_m, dtype=float) / (2.0 * trail_m), -300.0, 300.0)
    half = 0.5 * np.asarray(psi_start_rad, dtype=float)
    return np.asarray(2.0 * np.arctan2(np.sin(half) * np.exp(-k), np.cos(half) * np.exp(k)))


def _unfolded_sin(psi_rad: np.ndarray | float) -> np.ndarray:
    """sin psi, continued monotonically past +-90 deg: 2 sign(psi) - sin psi there, in (-2, 2)."""
    psi = wrap_rad(psi_rad)
    s = np.sin(psi)
    return np.asarray(np.where(np.abs(psi) <= np.pi / 2, s, 2.0 * np.sign(psi) - s))


def _clip(x: np.ndarray, low: float, high: float) -> np.ndarray:
    """np.clip's values (NaN passes) without its Python-level overhead on small arrays."""
    return np.minimum(np.maximum(x, low), high)


def _unfolded_asin(value: np.ndarray) -> np.ndarray:
    """Inverse of `_unfolded_sin` on [-2, 2] -> [-pi, pi]."""
    s = _clip(value, -2.0, 2.0)
    inner = np.arcsin(_clip(s, -1.0, 1.0))
    return np.asarray(
        np.where(
            s > 1.0,
            np.pi - np.arcsin(_clip(2.0 - s, -1.0, 1.0)),
            np.where(s < -1.0, -np.pi + np.arcsin(_clip(2.0 + s, -1.0, 1.0)), inner),
        )
    )


def turn_transition_thesis_rad(
    yaw_turned_rad: np.ndarray,
    v_mps: float,
    omega_radps: float,
    pivot_m: np.ndarray,
    trail_m: float,
    psi_init_rad: float,
) -> np.ndarray:
    """Eq. 3.26, generalised to a turn starting at psi_init, ending at the eq. 3.23 angle.

    e (sin psi - sin psi_init) = |l| (sin(gamma + phi) - sin gamma): the lateral displacement of
    the pivot turning about the ICR by phi (gamma: angle of ICR -> pivot from the x axis; the
    thesis's alpha_i - phi with its sign conventions). Final angles beyond 90 deg (the inner
    casters when spinning in place) cannot be reached through sin psi, which turns back at 90 deg;
    there sin psi is continued monotonically (2 - sin psi), so psi passes 90 deg and goes on. psi
    holds the final angle from the first sample that reaches it, and from the start when the
    turn moves it away from the final angle (a case the thesis, starting at neutral, omits).
    """
    phi = np.asarray(yaw_turned_rad, dtype=float)
    psi_f = float(final_angle_thesis_rad(v_mps, omega_radps, pivot_m))
    icr_y = v_mps / omega_radps if omega_radps != 0 else np.inf
    dx, dy = float(pivot_m[0]), float(pivot_m[1] - icr_y)
    dist, gamma = np.hypot(dx, dy), np.arctan2(dy, dx)
    s0 = float(_unfolded_sin(psi_init_rad))
    arg = s0 + dist / trail_m * (np.sin(gamma + phi) - np.sin(gamma))
    span = float(_unfolded_sin(psi_f)) - s0
    # Where the turn starts to move it: towards the final angle, or away (the caster is already
    # past it, e.g. after a small change of turning radius); away, the final angle holds at once.
    towards = dist / trail_m * np.cos(gamma) * np.sign(omega_radps) * span > 0
    if abs(span) < 1e-12 or not towards:
        return np.full(phi.shape, psi_f)
    reached = np.maximum.accumulate((arg - s0) / span >= 1.0) if phi.size else phi > 0
    return np.asarray(np.where(reached, psi_f, _unfolded_asin(arg)))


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
    out[0] = y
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
        out[k + 1] = y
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


# --- segments and the thesis model ------------------------------------------------------------


class SegmentKind(StrEnum):
    STOP = "stop"
    STRAIGHT = "straight"
    TURN = "turn"


@dataclass(frozen=True, slots=True, kw_only=True)
class SegmentParams:
    """How motion is cut into manoeuvres (constant kind, direction and turning radius).

    stop: |v| and |omega| * reach below `stop_speed_mps`; straight: |omega| below
    `straight_yaw_rate_radps`; a turn ends when omega changes sign or the ICR distance v/omega
    moves more than `icr_tolerance_m` + `icr_relative_tolerance` * |R| from the segment's start.
    A change must persist for `min_samples` samples (noise in the estimated motion).
    """

    stop_speed_mps: float = 0.01
    reach_m: float = 0.7
    straight_yaw_rate_radps: float = 0.02
    icr_tolerance_m: float = 0.05
    icr_relative_tolerance: float = 0.1
    min_samples: int = 5


@dataclass(frozen=True, slots=True, kw_only=True)
class Segments:
    """Manoeuvre segments: sample index ranges [start, stop), kind, mean v and omega."""

    start: np.ndarray
    stop: np.ndarray
    kind: tuple[SegmentKind, ...]
    v_mps: np.ndarray
    omega_radps: np.ndarray

    def __len__(self) -> int:
        return int(self.start.size)

    @property
    def icr_m(self) -> np.ndarray:
        """Signed ICR distance on base_link y (left positive); inf when straight or stopped."""
        with np.errstate(divide="ignore", invalid="ignore"):
            r = self.v_mps / self.omega_radps
        turn = np.array([k is SegmentKind.TURN for k in self.kind], dtype=bool)
        return np.where(turn, r, np.inf)


_KIND_CODES = (SegmentKind.STOP, SegmentKind.STRAIGHT, SegmentKind.TURN)


@numba.njit(cache=True, nogil=True)
def _cut(code: np.ndarray, sign: np.ndarray, icr: np.ndarray, tol: float, rel: float, k: int):
    n = code.shape[0]
    starts = np.empty(n, dtype=np.int64)
    n_seg = 0
    if n == 0:
        return starts[:0]
    starts[0] = 0
    n_seg = 1
    ref_code, ref_sign, ref_icr = code[0], sign[0], icr[0]
    i = 1
    while i < n:
        differs = code[i] != ref_code or sign[i] != ref_sign
        if not differs and code[i] == 2:
            differs = abs(icr[i] - ref_icr) > tol + rel * abs(ref_icr)
        if differs:
            # Accept the change only if the next k samples agree with the new sample.
            j_end = min(n, i + k)
            same = True
            for j in range(i, j_end):
                if code[j] != code[i] or sign[j] != sign[i]:
                    same = False
                    break
                if code[i] == 2 and abs(icr[j] - icr[i]) > tol + rel * abs(icr[i]):
                    same = False
                    break
            if same:
                starts[n_seg] = i
                n_seg += 1
                ref_code, ref_sign, ref_icr = code[i], sign[i], icr[i]
        i += 1
    return starts[:n_seg]


@numba.njit(cache=True, nogil=True)
def _pairwise_sum(x: np.ndarray, lo: int, n: int) -> float:
    """numpy's pairwise summation of x[lo:lo + n] (what np.sum and np.mean do), step by step."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += x[i]
        return res
    if n <= 128:
        r = x[lo : lo + 8].copy()
        i = 8
        while i < n - n % 8:
            for j in range(8):
                r[j] += x[lo + i + j]
            i += 8
        res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
        while i < n:
            res += x[lo + i]
            i += 1
        return res
    half = n // 2
    half -= half % 8
    return _pairwise_sum(x, lo, half) + _pairwise_sum(x, lo + half, n - half)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _segment_means(x: np.ndarray, starts: np.ndarray, stops: np.ndarray) -> np.ndarray:
    """x[a:b].mean() for every segment [a, b), the same bits (tests/estimators/test_caster.py)."""
    out = np.empty(starts.size)
    for k in range(starts.size):
        out[k] = _pairwise_sum(x, starts[k], stops[k] - starts[k]) / (stops[k] - starts[k])
    return out


def segment_motion(
    v_mps: np.ndarray, omega_radps: np.ndarray, params: SegmentParams | None = None
) -> Segments:
    """Cut a motion into manoeuvres between changes of kind, direction or turning radius."""
    p = params or SegmentParams()
    v = np.asarray(v_mps, dtype=float)
    w = np.asarray(omega_radps, dtype=float)
    stop = (np.abs(v) < p.stop_speed_mps) & (np.abs(w) * p.reach_m < p.stop_speed_mps)
    straight = ~stop & (np.abs(w) < p.straight_yaw_rate_radps)
    code = np.where(stop, 0, np.where(straight, 1, 2)).astype(np.int64)
    sign = np.where(code == 1, np.sign(v), np.where(code == 2, np.sign(w), 0)).astype(np.int64)
    with np.errstate(divide="ignore", invalid="ignore"):
        icr = np.where(code == 2, v / np.where(w != 0, w, 1.0), 0.0)
    starts = _cut(code, sign, icr, p.icr_tolerance_m, p.icr_relative_tolerance, p.min_samples)
    stops = np.append(starts[1:], v.size).astype(np.int64)
    kinds = tuple(_KIND_CODES[int(code[s])] for s in starts)
    v_mean = _segment_means(np.ascontiguousarray(v), starts, stops)
    w_mean = _segment_means(np.ascontiguousarray(w), starts, stops)
    return Segments(start=starts, stop=stops, kind=kinds, v_mps=v_mean, omega_radps=w_mean)


def _cumulative(t_s: np.ndarray, rate: np.ndarray) -> np.ndarray:
    """Trapezoidal integral from the first sample, shape (N,)."""
    inc = 0.5 * (rate[1:] + rate[:-1]) * np.diff(t_s)
    return np.concatenate([[0.0], np.cumsum(inc)])


def _segment_rows(starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Row indices of the segments [start, start + length), concatenated in order."""
    first = np.cumsum(lengths) - lengths
    return np.arange(int(lengths.sum()), dtype=np.int64) + np.repeat(starts - first, lengths)


def predict_thesis(
    t_s: np.ndarray,
    v_mps: np.ndarray,
    omega_radps: np.ndarray,
    geometry: CasterGeometry,
    psi0_rad: np.ndarray | None = None,
    *,
    segments: Segments | None = None,
) -> np.ndarray:
    """The thesis model over a whole motion, shape (N, n_casters), radians in [-pi, pi).

    Per segment: turn -> eq. 3.26 then eq. 3.23 with the segment's mean v and omega; straight ->
    eq. 3.31 from the angle at the segment start; stop -> hold. Each segment starts from the
    model's own angle at the end of the previous one (the thesis chains its stages this way);
    an empty segment passes the angle on.

    Evaluated as whole-log numpy passes (the angle-independent terms of every segment, then
    every sample) around a short chain over the segments that carries only each segment's end
    angle; the operations are those of `straight_return_rad` and `turn_transition_thesis_rad`,
    element by element, so the angles are the same bits (tests/estimators/test_caster.py).
    """
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(v_mps, dtype=float)
    w = np.asarray(omega_radps, dtype=float)
    pivots, trail = geometry.pivots_m, geometry.trail_m
    n_c = pivots.shape[0]
    seg = segments or segment_motion(v, w)
    psi = np.zeros(n_c) if psi0_rad is None else np.asarray(psi0_rad, dtype=float).copy()
    out = np.empty((t.size, n_c))
    if t.size == 0 or len(seg) == 0:
        return np.asarray(wrap_rad(out))
    start = np.asarray(seg.start, dtype=np.int64)
    length = np.asarray(seg.stop, dtype=np.int64) - start
    code = np.array([_KIND_CODES.index(k) for k in seg.kind], dtype=np.int64)
    code[length <= 0] = -1  # empty: nothing to write, the angle passes on
    distance = _cumulative(t, v)
    yaw = _cumulative(t, w)

    # Straight segments (eq. 3.31): exp(-+k) per sample, independent of the start angle.
    is_str = code == 1
    str_rows = _segment_rows(start[is_str], length[is_str])
    str_len = length[is_str]
    str_first = np.repeat(start[is_str], str_len)
    k = np.clip(
        ((distance[str_rows] - distance[str_first])[:, None]) / (2.0 * trail), -300.0, 300.0
    )
    e_minus, e_plus = np.exp(-k), np.exp(k)
    str_last = np.cumsum(str_len) - 1

    # Turn segments (eq. 3.26 to the eq. 3.23 angle): everything but the start angle's terms.
    is_turn = code == 2
    turn_rows = _segment_rows(start[is_turn], length[is_turn])
    turn_len = length[is_turn]
    v_t = np.asarray(seg.v_mps, dtype=float)[is_turn][:, None]
    w_t = np.asarray(seg.omega_radps, dtype=float)[is_turn][:, None]
    psi_f = np.asarray(final_angle_thesis_rad(v_t, w_t, pivots.T), dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        icr_y = np.where(w_t != 0, v_t / np.where(w_t != 0, w_t, 1.0), np.inf)
    dx, dy = pivots[:, 0], pivots[:, 1] - icr_y
    dist, gamma = np.hypot(dx, dy), np.arctan2(dy, dx)
    reach = dist / trail
    towards_coef = reach * np.cos(gamma) * np.sign(w_t)
    usin_f = _unfolded_sin(psi_f)

    def per_sample(x: np.ndarray) -> np.ndarray:
        """A per-turn-segment array (n_turns, ...) repeated onto the turns' samples."""
        return np.repeat(x, turn_len, axis=0)

    phi = yaw[turn_rows] - yaw[np.repeat(start[is_turn], turn_len)]
    shift = per_sample(reach) * (
        np.sin(per_sample(gamma) + phi[:, None]) - per_sample(np.sin(gamma))
    )
    turn_first = np.cumsum(turn_len) - turn_len
    if turn_len.size:
        shift_max = np.maximum.reduceat(shift, turn_first, axis=0)
        shift_min = np.minimum.reduceat(shift, turn_first, axis=0)
        shift_last = shift[turn_first + turn_len - 1]

    # The chain: each segment's start angle, from the previous segment's end.
    n_seg = code.size
    psi_start = np.empty((n_seg, n_c))
    s0_turn = np.empty((turn_len.size, n_c))
    with np.errstate(divide="ignore", invalid="ignore"):  # held casters' 0 / 0, replaced

        def turn_end(s0: np.ndarray, t: int | slice) -> tuple[np.ndarray, np.ndarray]:
            """(done, end angle where not done) of turn(s) t starting at unfolded sine s0."""
            span = usin_f[t] - s0
            hold = (np.abs(span) < 1e-12) | ~(towards_coef[t] * span > 0)
            # (s0 + x - s0) / span is monotone in x: reached somewhere in the segment iff at
            # its largest (span > 0) or smallest (span < 0) shift.
            extreme = np.where(span > 0, shift_max[t], shift_min[t])
            return hold | (((s0 + extreme) - s0) / span >= 1.0), s0 + shift_last[t]

        # A turn that ends on its final angle hands the next turn exactly psi_f, whose
        # unfolded sine is known: the next turn's outcome is then computed for all at once.
        if turn_len.size:
            done_after, arg_after = turn_end(usin_f[:-1], slice(1, None))
            all_done_after = np.asarray(done_after.all(axis=1))
        on_final = False  # the angle is the previous turn's psi_f (bit for bit)
        i_str = i_turn = 0
        for i in range(n_seg):
            psi_start[i] = psi
            c = code[i]
            if c == 1:
                half = 0.5 * psi
                j = str_last[i_str]
                psi = 2.0 * np.arctan2(np.sin(half) * e_minus[j], np.cos(half) * e_plus[j])
                i_str += 1
                on_final = False
            elif c == 2:
                if on_final:
                    s0_turn[i_turn] = usin_f[i_turn - 1]
                    on_final = bool(all_done_after[i_turn - 1])
                    if not on_final:
                        done, arg = done_after[i_turn - 1], arg_after[i_turn - 1]
                else:
                    s0_turn[i_turn] = s0 = _unfolded_sin(psi)
                    done, arg = turn_end(s0, i_turn)
                    on_final = bool(done.all())
                if on_final:
                    psi = psi_f[i_turn]
                else:
                    psi = np.where(done, psi_f[i_turn], _unfolded_asin(arg))
                i_turn += 1

    # Every sample from its segment's start angle.
    stop_rows = _segment_rows(start[code == 0], length[code == 0])
    out[stop_rows] = np.repeat(psi_start[code == 0], length[code == 0], axis=0)
    half = 0.5 * np.repeat(psi_start[is_str], str_len, axis=0)
    out[str_rows] = 2.0 * np.arctan2(np.sin(half) * e_minus, np.cos(half) * e_plus)
    if turn_len.size:
        span = usin_f - s0_turn
        hold = (np.abs(span) < 1e-12) | ~(towards_coef * span > 0)
        s0 = per_sample(s0_turn)
        arg = s0 + shift
        with np.errstate(divide="ignore", invalid="ignore"):
            hits = np.cumsum((arg - s0) / per_sample(span) >= 1.0, axis=0, dtype=np.int64)
        before = np.concatenate([np.zeros((1, n_c), np.int64), hits])[turn_first]
        # the final angle from the first sample that reaches it; eq. 3.26's inverse only
        # where it is still on its way (few samples)
        moving = ~((hits > per_sample(before)) | per_sample(hold))
        turn_out = per_sample(psi_f)
        turn_out[moving] = _unfolded_asin(arg[moving])
        out[turn_rows] = turn_out
    return np.asarray(wrap_rad(out))


# --- comparison --------------------------------------------------------------------------------


def rmse_rad(predicted_rad: np.ndarray, measured_rad: np.ndarray, axis: int = 0) -> np.ndarray:
    """Root-mean-square of wrapped differences, NaNs ignored."""
    d = wrap_rad(np.asarray(predicted_rad) - np.asarray(measured_rad))
    with np.errstate(invalid="ignore"):
        return np.asarray(np.sqrt(np.nanmean(d**2, axis=axis)))


def _rms(squares: np.ndarray) -> float:
    """sqrt of the mean of squared differences (N,), NaNs ignored: `rmse_rad`'s last step."""
    with np.errstate(invalid="ignore"):
        return float(np.sqrt(np.nanmean(squares, axis=0)))


def _segment_rmse_rad(
    predicted_rad: np.ndarray, measured_rad: np.ndarray, seg: Segments
) -> np.ndarray:
    """`rmse_rad` over each segment's rows [start, stop), shape (n_segments, k), NaNs ignored."""
    return _segment_rms(wrap_rad(np.asarray(predicted_rad) - np.asarray(measured_rad)) ** 2, seg)


def _segment_rms(d2: np.ndarray, seg: Segments) -> np.ndarray:
    """`_segment_rmse_rad` from the squared wrapped differences (N, k)."""
    finite = np.isfinite(d2)
    sums = np.add.reduceat(np.where(finite, d2, 0.0), seg.start, axis=0)
    counts = np.add.reduceat(finite.astype(np.int64), seg.start, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.asarray(np.sqrt(sums / counts))


def time_to_fraction_s(
    t_s: np.ndarray, psi_rad: np.ndarray, fraction: float = 0.9, final_rad: float | None = None
) -> float:
    """Time from t_s[0] until psi first covers `fraction` of the way to its final value.

    The way is measured with wrapped differences from psi[0] to `final_rad` (default: psi[-1]).
    NaN when the angle does not move or never gets there.
    """
    if psi_rad.size == 0:
        return float("nan")
    final = psi_rad[-1] if final_rad is None else final_rad
    span = float(wrap_rad(final - psi_rad[0]))
    if abs(span) < 1e-9:
        return float("nan")
    progress = wrap_rad(psi_rad - psi_rad[0]) / span
    hit = np.flatnonzero(progress >= fraction)
    return float(t_s[hit[0]] - t_s[0]) if hit.size else float("nan")


# --- the four scenarios of section 3.3.3 -------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class CasterScenario:
    """One of the thesis's Fig. 3.5 cases: turn about an ICR `icr_m` left of o'.

    turn_first False: straight, then turn (scenario 1, from neutral); True: turn to steady
    state, then straight (scenario 2).
    """

    name: str
    icr_m: float
    turn_first: bool


SCENARIOS: tuple[CasterScenario, ...] = (
    CasterScenario(name="1a_turn_s0", icr_m=0.0, turn_first=False),
    CasterScenario(name="1b_turn_s344", icr_m=0.344, turn_first=False),
    CasterScenario(name="2c_straight_after_s0", icr_m=0.0, turn_first=True),
    CasterScenario(name="2d_straight_after_s344", icr_m=0.344, turn_first=True),
)


@dataclass(frozen=True, slots=True, kw_only=True)
class ScenarioRun:
    """A scenario's motion and, when simulated, the measured angles (N, 4) on the motion's t_ns.

    t_change_ns: when the manoeuvre under study starts (end of the lead-in).
    """

    scenario: CasterScenario
    motion: pd.DataFrame
    t_change_ns: int
    measured_rad: np.ndarray | None = None


def scenario_motion(
    scenario: CasterScenario,
    *,
    speed_mps: float = 0.3,
    yaw_rate_radps: float = 0.5,
    lead_in_s: float = 4.0,
    duration_s: float = 4.0,
    rate_hz: float = 100.0,
) -> ScenarioRun:
    """The platform motion of a scenario: lead-in phase, then the phase under study.

    Turns run at `yaw_rate_radps` about the ICR (v = omega * icr_m); straight phases at
    `speed_mps`. Velocity steps are instantaneous (the ideal the thesis's model assumes).
    """
    n_lead = round(lead_in_s * rate_hz)
    n = n_lead + round(duration_s * rate_hz) + 1
    t_s = np.arange(n) / rate_hz
    turn_v, turn_w = yaw_rate_radps * scenario.icr_m, yaw_rate_radps
    in_lead = np.arange(n) < n_lead
    turning = in_lead if scenario.turn_first else ~in_lead
    v = np.where(turning, turn_v, speed_mps)
    w = np.where(turning, turn_w, 0.0)
    yaw = _cumulative(t_s, w)
    speed_world = v
    x = _cumulative(t_s, speed_world * np.cos(yaw))
    y = _cumulative(t_s, speed_world * np.sin(yaw))
    t_ns = np.round(t_s * 1e9).astype(np.int64)
    motion = pd.DataFrame(
        {"t_ns": t_ns, "x_m": x, "y_m": y, "yaw_rad": yaw, "v_mps": v, "omega_radps": w}
    )
    return ScenarioRun(scenario=scenario, motion=motion, t_change_ns=int(t_ns[n_lead]))


def caster_scenario_table(
    robot: Robot, runs: Sequence[ScenarioRun], *, fraction: float = 0.9
) -> pd.DataFrame:
    """The thesis's Fig. 3.5 in numbers: one row per scenario and caster.

    Both models are integrated over the whole run from neutral (psi = 0) or from the measured
    angle at the first sample; figures are over the phase after `t_change_ns`. Columns: the
    angle at the change and at the end of the run (measured, thesis model, exact ODE), the
    closed-form steady angles (eq. 3.23, exact) for the final motion, the RMSE of each model
    against the measured angle, and the time to `fraction` of the way from the angle at the
    change to the final angle.
    """
    geometry = CasterGeometry.from_robot(robot)
    rows: list[dict[str, object]] = []
    for run in runs:
        m = run.motion
        t_ns = m["t_ns"].to_numpy(np.int64)
        t_s = (t_ns - t_ns[0]) * 1e-9
        v = m["v_mps"].to_numpy(float)
        w = m["omega_radps"].to_numpy(float)
        psi0 = None if run.measured_rad is None else run.measured_rad[0]
        exact = wrap_rad(integrate_exact(t_s, v, w, geometry, psi0))
        thesis = predict_thesis(t_s, v, w, geometry, psi0)
        after = t_ns >= run.t_change_ns
        t_after = t_s[after]
        v_end, w_end = float(v[-1]), float(w[-1])
        for j, wheel in enumerate(CASTERS):
            pivot = geometry.pivots_m[j]
            row: dict[str, object] = {
                "scenario": run.scenario.name,
                "icr_m": run.scenario.icr_m,
                "caster": wheel.label,
                "final_closed_thesis_rad": float(final_angle_thesis_rad(v_end, w_end, pivot)),
                "final_closed_exact_rad": float(
                    final_angle_exact_rad(v_end, w_end, pivot, geometry.trail_m)
                ),
                "at_change_thesis_rad": float(thesis[after, j][0]),
                "at_change_exact_rad": float(exact[after, j][0]),
                "final_thesis_rad": float(thesis[-1, j]),
                "final_exact_rad": float(exact[-1, j]),
                "t90_thesis_s": time_to_fraction_s(t_after, thesis[after, j], fraction),
                "t90_exact_s": time_to_fraction_s(t_after, exact[after, j], fraction),
            }
            if run.measured_rad is not None:
                meas = run.measured_rad[:, j]
                row |= {
                    "at_change_measured_rad": float(wrap_rad(meas[after][0])),
                    "final_measured_rad": float(wrap_rad(meas[-1])),
                    "t90_measured_s": time_to_fraction_s(t_after, meas[after], fraction),
                    "rmse_thesis_rad": float(rmse_rad(thesis[after, j], meas[after])),
                    "rmse_exact_rad": float(rmse_rad(exact[after, j], meas[after])),
                }
            rows.append(row)
    return pd.DataFrame(rows)


# --- inputs ------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class CleanSeries:
    """Samples kept after dropping NaNs and non-increasing stamps, with the counts dropped."""

    t_ns: np.ndarray
    values: np.ndarray
    dropped_nan: int = 0
    dropped_order: int = 0
    warnings: tuple[str, ...] = field(default=())


def clean_series(topic: str, t_ns: np.ndarray, values: np.ndarray) -> CleanSeries:
    """Drop rows with NaN values, then rows whose stamp does not increase; count both.

    When nothing is dropped the arrays are the inputs themselves (as int64 / float): do not
    write into them.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    vals = np.asarray(values, dtype=float)
    n_nan = n_order = 0
    # Only index (copy) when something is dropped: an hour's log has none to drop.
    if not np.isfinite(vals).all():
        finite = np.isfinite(vals).reshape(vals.shape[0], -1).all(axis=1)
        t, vals = t[finite], vals[finite]
        n_nan = int((~finite).sum())
    if t.size > 1 and not (t[1:] > t[:-1]).all():
        keep = np.ones(t.size, dtype=bool)
        keep[1:] = t[1:] > np.maximum.accumulate(t)[:-1]
        t, vals = t[keep], vals[keep]
        n_order = int((~keep).sum())
    words = []
    if n_nan:
        words.append(f"{topic}: dropped {n_nan} samples with NaN")
    if n_order:
        words.append(f"{topic}: dropped {n_order} samples with non-increasing stamps")
    return CleanSeries(
        t_ns=t,
        values=vals,
        dropped_nan=n_nan,
        dropped_order=n_order,
        warnings=tuple(words),
    )


def motion_from_joint_states(joint_states: TopicData, robot: Robot) -> Motion:
    """Platform motion from the drive-wheel speeds (dead reckoning); its warnings say what the
    cleaning dropped."""
    right = joint_states.joint("velocity", topics.drive_joint(Wheel.RIGHT_DRIVE))
    left = joint_states.joint("velocity", topics.drive_joint(Wheel.LEFT_DRIVE))
    clean = clean_series(topics.JOINT_STATES, joint_states.stamp_ns, np.stack([right, left], 1))
    r, track = robot.geometry.drive_wheel_radius_m, robot.geometry.track_m
    v = r * (clean.values[:, 0] + clean.values[:, 1]) / 2.0
    w = r * (clean.values[:, 0] - clean.values[:, 1]) / track
    t_s = (clean.t_ns - clean.t_ns[0]) * 1e-9 if clean.t_ns.size else np.zeros(0)
    yaw = _cumulative(t_s, w) if t_s.size else t_s
    x = _cumulative(t_s, v * np.cos(yaw)) if t_s.size else t_s
    y = _cumulative(t_s, v * np.sin(yaw)) if t_s.size else t_s
    return Motion(
        t_ns=clean.t_ns,
        x_m=x,
        y_m=y,
        yaw_rad=yaw,
        v_mps=v,
        omega_radps=w,
        warnings=clean.warnings,
    )


def measured_angles(true_casters: TopicData) -> CleanSeries:
    """Swivel angles (N, 4) in `CASTERS` order from a JointState topic, cleaned."""
    cols = np.stack([true_casters.joint("position", name) for name in topics.SWIVEL_JOINTS], 1)
    return clean_series(true_casters.topic, true_casters.stamp_ns, cols)


def interp_angles(t_ns: np.ndarray, src_t_ns: np.ndarray, src_rad: np.ndarray) -> np.ndarray:
    """Interpolate angles (N, k) through their unwrapped form; NaN outside the source span."""
    t = np.asarray(t_ns)
    out = np.empty((t.size, src_rad.shape[1]))
    same = np.array_equal(t, src_t_ns)
    x = (t - src_t_ns[0]).astype(float)
    xs = x if same else (src_t_ns - src_t_ns[0]).astype(float)
    # Column by column (np.unwrap along axis 0 works per column; so does np.interp): the same
    # values with an (N,) rather than (N, k) set of temporaries. At the source's own stamps
    # np.interp returns the knots' values, so it is skipped there.
    for j in range(src_rad.shape[1]):
        unwrapped = np.unwrap(src_rad[:, j])
        out[:, j] = unwrapped if same else np.interp(x, xs, unwrapped, left=np.nan, right=np.nan)
    return np.asarray(wrap_rad(out))


def predict_angles(
    motion: pd.DataFrame,
    robot: Robot,
    psi0_rad: np.ndarray | None = None,
    *,
    segments: Segments | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(thesis, exact) swivel angles on the motion's stamps, each (N, 4) in [-pi, pi).

    segments : the motion's `segment_motion`, if the caller has it (None: cut here).
    """
    geometry = CasterGeometry.from_robot(robot)
    t_ns = motion["t_ns"].to_numpy(np.int64)
    t_s = (t_ns - t_ns[0]) * 1e-9
    v = motion["v_mps"].to_numpy(float)
    w = motion["omega_radps"].to_numpy(float)
    exact = wrap_rad(integrate_exact(t_s, v, w, geometry, psi0_rad))
    thesis = predict_thesis(t_s, v, w, geometry, psi0_rad, segments=segments)
    return thesis, np.asarray(exact)


def run(inputs: AnalysisInputs, *, motion: Motion | None = None) -> CasterResult:
    """Predict swivel angles with both models; RMSE per segment against the measured angles.

    motion : the platform's motion (None: dead reckoning from the drive-wheel speeds).
    """
    robot = inputs.robot
    if robot is None:
        return CasterResult(skipped="needs a robot description (log metadata or --robot)")
    warnings: list[str] = []
    if motion is None:
        if inputs.joint_states is None:
            return CasterResult(
                skipped=(
                    f"needs {topics.JOINT_STATES} ({topics.JOINT_STATE_TYPE}) or a motion estimate"
                ),
            )
        dead_reckoned = motion_from_joint_states(inputs.joint_states, robot)
        warnings.extend(dead_reckoned.warnings)
        frame = dead_reckoned.frame()
        source = "joint_states"
    else:
        clean = clean_series(
            "motion", motion.t_ns, np.column_stack([motion.v_mps, motion.omega_radps])
        )
        warnings.extend(clean.warnings)
        frame = pd.DataFrame(
            {"t_ns": clean.t_ns, "v_mps": clean.values[:, 0], "omega_radps": clean.values[:, 1]}
        )
        source = "motion"
    if len(frame) < 2:
        return CasterResult(skipped="needs at least two motion samples")
    t_ns = frame["t_ns"].to_numpy(np.int64)

    measured: np.ndarray | None = None
    if inputs.true_casters is not None:
        meas = measured_angles(inputs.true_casters)
        warnings.extend(meas.warnings)
        if meas.t_ns.size >= 2:
            measured = interp_angles(t_ns, meas.t_ns, meas.values)
    psi0 = None
    if measured is not None and np.isfinite(measured[0]).all():
        psi0 = measured[0]
    seg = segment_motion(frame["v_mps"].to_numpy(float), frame["omega_radps"].to_numpy(float))
    thesis, exact = predict_angles(frame, robot, psi0, segments=seg)

    columns: dict[str, np.ndarray] = {"t_ns": t_ns}
    for j, wheel in enumerate(CASTERS):
        columns[f"{wheel.label}_thesis_rad"] = thesis[:, j]
        columns[f"{wheel.label}_exact_rad"] = exact[:, j]
        if measured is not None:
            columns[f"{wheel.label}_measured_rad"] = measured[:, j]
    angles = pd.DataFrame(columns)

    # One row per segment and caster (segment-major), built from columns: an hour's log has
    # thousands of segments.
    n_seg, n_c = len(seg), len(CASTERS)
    seg_table: dict[str, object] = {
        "segment": np.repeat(np.arange(n_seg), n_c),
        "kind": [str(k) for k in seg.kind for _ in range(n_c)],
        "t_start_ns": np.repeat(t_ns[seg.start], n_c),
        "t_end_ns": np.repeat(t_ns[seg.stop - 1], n_c),
        "icr_m": np.repeat(seg.icr_m, n_c),
        "caster": [w.label for w in CASTERS] * n_seg,
    }
    rmse_rad = None
    rmse_all_rad = None
    if measured is not None:
        # squared wrapped differences once per model, shared by every RMSE below (the same
        # values `rmse_rad` and `_segment_rmse_rad` compute from the angles)
        d2 = {
            "thesis": wrap_rad(thesis - measured) ** 2,
            "exact": wrap_rad(exact - measured) ** 2,
        }
        for model, sq in d2.items():
            seg_table[f"rmse_{model}_rad"] = _segment_rms(sq, seg).ravel()
        rmse_rad = {
            model: {w.label: _rms(sq[:, j]) for j, w in enumerate(CASTERS)}
            for model, sq in d2.items()
        }
        rmse_all_rad = {model: _rms(sq.ravel()) for model, sq in d2.items()}
    else:
        warnings.append(f"no {topics.TRUE_CASTERS}: predictions only, no RMSE")
    return CasterResult(
        angles=angles,
        segments=pd.DataFrame(seg_table),
        motion_source=source,
        psi0="measured" if psi0 is not None else "neutral",
        n_segments=len(seg),
        rmse_rad=rmse_rad,
        rmse_all_rad=rmse_all_rad,
        warnings=tuple(warnings),
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class CasterResult:
    """The caster estimator's outcome (`run`).

    angles : per motion sample the thesis and exact predictions of each swivel angle (and the
        measured one, when the log has it). segments : one row per manoeuvre segment and
        caster, with the RMSE of each model there.
    motion_source : "motion" or "joint_states"; psi0 : the initial angles, "measured" or
        "neutral"; n_segments : the manoeuvre segments.
    rmse_rad : model -> caster -> RMSE over the log; rmse_all_rad : model -> RMSE over every
        caster (both None without measured angles).
    """

    skipped: str | None = None
    warnings: tuple[str, ...] = ()
    angles: pd.DataFrame | None = None
    segments: pd.DataFrame | None = None
    motion_source: str = ""
    psi0: str = ""
    n_segments: int = 0
    rmse_rad: dict[str, dict[str, float]] | None = None
    rmse_all_rad: dict[str, float] | None = None

    @property
    def name(self) -> str:
        return NAME

    def to_metrics(self) -> dict[str, object]:
        if self.skipped is not None:
            return {}
        metrics: dict[str, object] = {
            "motion_source": self.motion_source,
            "psi0": self.psi0,
            "segments": self.n_segments,
        }
        if self.rmse_rad is not None and self.rmse_all_rad is not None:
            for model, per_caster in self.rmse_rad.items():
                metrics[f"rmse_{model}_rad"] = per_caster
            for model, value in self.rmse_all_rad.items():
                metrics[f"rmse_{model}_all_rad"] = value
        return metrics

    def tables(self) -> dict[str, pd.DataFrame]:
        named = {"angles": self.angles, "segments": self.segments}
        return {name: df for name, df in named.items() if df is not None}

    def without_tables(self) -> CasterResult:
        return replace(self, angles=None, segments=None)

"""The thesis's caster model over a whole motion (thesis section 3.3): manoeuvre segments and
the per-segment equations chained across them.

A motion is cut into manoeuvres of constant kind (stop, straight, turn), direction and turning
radius (`segment_motion`). Per segment the thesis model applies eq. 3.26 (transition from the
angle at the start of a turn towards eq. 3.23's final angle) or eq. 3.31 (straight motion:
tan(psi/2) = tan(psi_0/2) exp(-s/e)), each segment starting from the angle the previous one
ended on (`predict_thesis`). Angle convention and the closed forms: `estimators.caster_models`.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numba
import numpy as np

from amr_tool.datasets.frames import wrap_rad
from amr_tool.estimators.caster_models import (
    CasterGeometry,
    final_angle_thesis_rad,
    unfolded_asin,
    unfolded_sin,
)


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


def cumulative_trapezoid(t_s: np.ndarray, rate: np.ndarray) -> np.ndarray:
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
    angle; the operations are those of eqs. 3.31 and 3.26 evaluated segment by segment,
    element by element, so the angles are the same floats
    (tests/estimators/test_caster.py::test_whole_log_thesis_pass_equals_the_per_segment_formulas).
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
    distance = cumulative_trapezoid(t, v)
    yaw = cumulative_trapezoid(t, w)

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
    usin_f = unfolded_sin(psi_f)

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
        on_final = False  # the angle is exactly the previous turn's psi_f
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
                    s0_turn[i_turn] = s0 = unfolded_sin(psi)
                    done, arg = turn_end(s0, i_turn)
                    on_final = bool(done.all())
                if on_final:
                    psi = psi_f[i_turn]
                else:
                    psi = np.where(done, psi_f[i_turn], unfolded_asin(arg))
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
        turn_out[moving] = unfolded_asin(arg[moving])
        out[turn_rows] = turn_out
    return np.asarray(wrap_rad(out))

"""The logged scenario's reference at a log's control instants, computed in blocks.

The simulator's controller saw `sim.replay_inputs.reference_table(scenario, n_steps, dt_s)`:
the scenario's twist on the 1 ms physics grid and the pose integrated from it as running sums
over the whole grid. A long log's grid has millions of rows, so `reference_rows` evaluates the
same operations block by block, carrying the sums across blocks and keeping only the rows at
the control instants; `_Segments` and `_twist_on` give `Scenario.twist` over sorted times in
one pass, and the compiled passes add the running sums in the same order as `np.cumsum`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from amr_tool.sim.scenarios import Scenario

_CHUNK = 1 << 16  # physics-grid rows per block of the reference (a few MB of temporaries)


@dataclass(frozen=True, slots=True, kw_only=True)
class _Segments:
    """A scenario's segments as `Scenario.twist` walks them: start (accumulated as it adds
    them), ramp, the twist before and the target, each (S,)."""

    start: np.ndarray
    ramp: np.ndarray
    prev_v: np.ndarray
    prev_w: np.ndarray
    speed: np.ndarray
    rate: np.ndarray

    @classmethod
    def of(cls, scenario: Scenario) -> _Segments:
        start, ramp, prev_v, prev_w, speed, rate = [], [], [], [], [], []
        t0 = 0.0
        pv = pw = 0.0
        for seg in scenario.segments:
            start.append(t0)
            ramp.append(min(scenario.ramp_s, seg.duration_s) if scenario.ramp_s > 0 else 0.0)
            prev_v.append(pv)
            prev_w.append(pw)
            speed.append(seg.speed_mps)
            rate.append(seg.yaw_rate_radps)
            pv, pw = seg.speed_mps, seg.yaw_rate_radps
            t0 += seg.duration_s
        return cls(
            start=np.array(start),
            ramp=np.array(ramp),
            prev_v=np.array(prev_v),
            prev_w=np.array(prev_w),
            speed=np.array(speed),
            rate=np.array(rate),
        )


def _twist_on(segs: _Segments, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`Scenario.twist(t)` for sorted t (the same floats), in O(len(t)) instead of one pass
    over all of t per segment: each t takes the formula of the last segment started at or
    before it (the one whose `np.where` wins there), with the same scalar operands."""
    v = np.zeros_like(t)
    w = np.zeros_like(t)
    bounds = np.append(np.searchsorted(t, segs.start, side="left"), t.shape[0])
    for k in np.flatnonzero(bounds[1:] > bounds[:-1]).tolist():
        lo, hi = int(bounds[k]), int(bounds[k + 1])
        ts = t[lo:hi]
        start, ramp = float(segs.start[k]), float(segs.ramp[k])
        prev_v, prev_w = float(segs.prev_v[k]), float(segs.prev_w[k])
        if ramp > 0:
            u = (ts - start) / ramp
            # past the ramp u clips to 1.0: the blend there is one value, taken once
            m = int(np.searchsorted(u, 1.0, side="left"))
            blend = np.empty_like(u)
            blend[:m] = 0.5 - 0.5 * np.cos(np.pi * np.clip(u[:m], 0.0, 1.0))
            blend[m:] = 0.5 - 0.5 * np.cos(np.pi * np.ones(1))
        else:
            blend = (ts >= start).astype(np.float64)
        v[lo:hi] = prev_v + (float(segs.speed[k]) - prev_v) * blend
        w[lo:hi] = prev_w + (float(segs.rate[k]) - prev_w) * blend
    return v, w


@numba.njit(nogil=True, cache=True)
def _yaw_pass(
    t: np.ndarray,
    v: np.ndarray,
    w: np.ndarray,
    first: bool,
    prev_t: float,
    prev_w: float,
    w_last: float,
    prev_v: float,
    prev_yaw: float,
    carry: float,
    yaw0: float,
    lo: int,
    dt_out: np.ndarray,
    yaw_out: np.ndarray,
    yaw_mid_out: np.ndarray,
    v_mid_out: np.ndarray,
) -> float:
    """One block of `Scenario.reference`'s yaw: dt = diff(t, prepend=t[0]), the trapezoid
    terms 0.5 (w + roll(w, 1)) dt (index > 0), their running sum from `carry` (the first
    block from its first term), and the midpoints; the same operations in the same order."""
    cs = carry
    for i in range(t.shape[0]):
        if i == 0:
            tp = t[0] if first else prev_t
            wp = w_last if first else prev_w
            vp = prev_v
            yp = prev_yaw
        else:
            tp = t[i - 1]
            wp = w[i - 1]
            vp = v[i - 1]
            yp = yaw_out[i - 1]
        dt = t[i] - tp
        term = 0.5 * (w[i] + wp) * dt * (1.0 if lo + i > 0 else 0.0)
        cs = term if (first and i == 0) else cs + term
        yaw = yaw0 + cs
        dt_out[i] = dt
        yaw_out[i] = yaw
        if first and i == 0:
            yaw_mid_out[i] = yaw
            v_mid_out[i] = v[i]
        else:
            yaw_mid_out[i] = 0.5 * (yaw + yp)
            v_mid_out[i] = 0.5 * (v[i] + vp)
    return cs


@numba.njit(nogil=True, cache=True)
def _xy_pass(
    v_mid: np.ndarray,
    cos_mid: np.ndarray,
    sin_mid: np.ndarray,
    dt: np.ndarray,
    first: bool,
    carry_x: float,
    carry_y: float,
    x_out: np.ndarray,
    y_out: np.ndarray,
) -> tuple[float, float]:
    """One block of the running sums of v_mid cos(yaw_mid) dt and v_mid sin(yaw_mid) dt."""
    cx, cy = carry_x, carry_y
    for i in range(dt.shape[0]):
        dx = v_mid[i] * cos_mid[i] * dt[i]
        dy = v_mid[i] * sin_mid[i] * dt[i]
        if first and i == 0:
            cx, cy = dx, dy
        else:
            cx, cy = cx + dx, cy + dy
        x_out[i] = cx
        y_out[i] = cy
    return cx, cy


def reference_rows(
    scenario: Scenario, n_steps: int, dt_s: float, steps: np.ndarray, *, chunk: int = _CHUNK
) -> np.ndarray:
    """`sim.replay_inputs.reference_table(scenario, n_steps, dt_s)[steps]`, the same floats
    (tests/estimators/test_replay_compiled.py).

    The table's pose is a running sum over the whole 1 ms grid (millions of rows for a long
    log), so it is computed over the grid, but in blocks of `chunk` rows that carry the sums across
    (`np.cumsum` adds left to right, so a block's sums started from the carry are the whole
    run's), keeping only the rows at `steps` (0 <= steps <= n_steps): no (n_steps, 7) table
    and no pass over the grid per scenario segment. The rates are the table's central
    differences (`np.gradient`'s formulas) at those rows. Returns (len(steps), 7) in
    `REFERENCE_COLUMNS` order.
    """
    steps = np.asarray(steps, dtype=np.int64)
    out = np.empty((steps.shape[0], 7))
    if steps.size == 0:
        return out
    if steps.min() < 0 or steps.max() > n_steps:
        raise ValueError(f"reference_rows: steps outside 0 .. {n_steps}")
    order = np.argsort(steps, kind="stable")
    sorted_steps = steps[order]
    x0, y0, yaw0 = scenario.start_pose_xy_yaw
    n = n_steps + 1
    # the first term of the yaw sum pairs w[0] with w[-1] (np.roll), times dt[0] = 0 and False
    segs = _Segments.of(scenario)
    w_last = _twist_on(segs, np.array([n_steps * dt_s]))[1][0]
    carry_yaw = carry_x = carry_y = 0.0
    prev_t = prev_v = prev_w = prev_yaw = 0.0
    for lo in range(0, n, chunk):
        hi = min(lo + chunk, n)
        first = lo == 0
        # one row of halo on each side (the rates' central differences)
        g_lo, g_hi = max(lo - 1, 0), min(hi + 1, n)
        t_g = np.arange(g_lo, g_hi) * dt_s
        v_g, w_g = _twist_on(segs, t_g)
        a = lo - g_lo  # index of row lo in the halo arrays
        t, v, w = t_g[a : a + hi - lo], v_g[a : a + hi - lo], w_g[a : a + hi - lo]
        # Scenario.reference, term by term (the np.roll / prepend neighbours from the halo);
        # the sums in compiled passes, the cos and sin by numpy as Scenario.reference takes them
        m = hi - lo
        dt, yaw, yaw_mid, v_mid = np.empty(m), np.empty(m), np.empty(m), np.empty(m)
        carry_yaw = _yaw_pass(
            t, v, w, first, prev_t, prev_w, w_last, prev_v, prev_yaw, carry_yaw, yaw0, lo,
            dt, yaw, yaw_mid, v_mid,
        )  # fmt: skip
        cx, cy = np.empty(m), np.empty(m)
        carry_x, carry_y = _xy_pass(
            v_mid, np.cos(yaw_mid), np.sin(yaw_mid), dt, first, carry_x, carry_y, cx, cy
        )
        prev_t, prev_v, prev_w, prev_yaw = t[-1], v[-1], w[-1], yaw[-1]

        i0, i1 = np.searchsorted(sorted_steps, [lo, hi], side="left")
        if i1 == i0:
            continue
        k = sorted_steps[i0:i1]
        j = k - lo
        rows = out[order[i0:i1]]
        rows[:, 0] = x0 + cx[j]
        rows[:, 1] = y0 + cy[j]
        rows[:, 2] = yaw[j]
        rows[:, 3] = v[j]
        rows[:, 4] = w[j]
        if n_steps == 0:
            rows[:, 5:] = 0.0
        else:
            jg = k - g_lo  # np.gradient, edge_order 1: one-sided at the ends
            inner = (k > 0) & (k < n_steps)
            for col, f in ((5, v_g), (6, w_g)):
                rate = np.empty(k.shape[0])
                rate[inner] = (f[jg[inner] + 1] - f[jg[inner] - 1]) / (2.0 * dt_s)
                at0 = k == 0
                rate[at0] = (f[1] - f[0]) / dt_s
                at_n = k == n_steps
                rate[at_n] = (f[jg[at_n]] - f[jg[at_n] - 1]) / dt_s
                rows[:, col] = rate
        out[order[i0:i1]] = rows
    return out

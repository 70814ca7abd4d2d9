"""The closed-loop controller replayed offline over a log's recorded inputs.

`sim.control.controller_step` runs over what the controller saw at each control instant: the
reference (rebuilt from the logged scenario, as the simulator built it), the pose and twist
(the ground-truth odometry samples logged at the control instants, or an EKF's estimate
sampled causally at them), and the measured mount wrenches. Its torques are compared with the
logged commands (`/joint_states` effort at the same stamps). For amr-tool's own logs, with the
logged configuration, they agree bit for bit; any difference is reported with the first time
it appears. With another configuration (force feedback flipped, other gains) the same replay
shows what that controller would have commanded on the same inputs (open loop: the inputs do
not react to the other commands; `amr-tool replay --resimulate` closes the loop).

The loop runs compiled (`sim.control_compiled`, bit for bit the Python step's arithmetic;
`compiled=False` runs `controller_step` itself), and the inputs are built over whole arrays:
an hour at 100 Hz (360 000 steps on a 3.6 M-row physics grid) in well under a second.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numba
import numpy as np
import pandas as pd

from amr_tool.datasets import topics
from amr_tool.datasets.robot import WHEELS
from amr_tool.errors import UsageError
from amr_tool.estimators.base import MOTION_COLUMNS, AnalysisInputs, Motion
from amr_tool.sim import control
from amr_tool.sim.control_compiled import (
    controller_arrays,
    replay_torques,
    yaw_from_quat_xyzw_many,
)
from amr_tool.sim.model import ModelParams
from amr_tool.sim.replay_inputs import reference_sample
from amr_tool.sim.scenarios import Scenario

NAME = "replay"
# The `AnalysisInputs` fields `run` reads.
READS = frozenset(
    {"robot", "controller", "scenario", "run", "true_odom", "joint_states", "mount_wrenches"}
)
POSE_SOURCES = ("truth", "ekf")
_CHUNK = 1 << 16  # physics-grid rows per block of the reference (a few MB of temporaries)


@dataclass(frozen=True, slots=True, kw_only=True)
class ReplayInputs:
    """What the controller saw at each of the n control instants.

    t_ns (n,) log stamps; t_s (n,) seconds from the first control instant (as the loop's
    clock); pose_xy_yaw (n, 3) odom; twist_v_w (n, 2) of o' in base_link; mount_force_n
    (n, 6, 3) in `Wheel` order, base_link axes (`replay_inputs` gives a transposed view of a
    (6, 3, n) array); mount_torque_nm (n, 6, 3) likewise (read by
    the controller only with `com_from_mount_torques`); ref (n, 7) in `REFERENCE_COLUMNS`
    order; torque_nm (n, 2) the logged commands [right, left].
    """

    t_ns: np.ndarray
    t_s: np.ndarray
    pose_xy_yaw: np.ndarray
    twist_v_w: np.ndarray
    mount_force_n: np.ndarray
    mount_torque_nm: np.ndarray
    ref: np.ndarray
    torque_nm: np.ndarray


@dataclass(frozen=True, slots=True, kw_only=True)
class Comparison:
    """Logged vs replayed torques. first_index / first_divergence_t_s: None when equal."""

    reproduced: bool
    max_abs_diff_nm: float
    first_index: int | None
    first_divergence_t_s: float | None
    n_steps: int


def is_controller_config(record: Mapping[str, Any]) -> bool:
    """Whether a controller metadata record is a `ControllerConfig` (not open loop or other)."""
    known = {f for f in control.ControllerConfig().to_dict()}
    return bool(record) and set(record) <= known


def prepare(inputs: AnalysisInputs) -> None:
    """Build what `run` needs that does not depend on the motion, ahead of it: the logged
    controller's fuzzy k5 table (0.2-0.6 s of numpy, cached per process by `sim.fuzzy`).
    analyze calls this while the EKF runs on its thread; `run` gives the same result either
    way. Malformed controller records are left for `run` to report."""
    logged = inputs.controller
    if logged is None or not is_controller_config(logged):
        return
    try:
        controller_config(logged)
    except (UsageError, ValueError, TypeError):
        return


def controller_config(
    logged: Mapping[str, Any], overrides: Mapping[str, Any] | None = None
) -> control.ControllerConfig:
    """The logged `ControllerConfig` with `overrides` (same keys, e.g. force_feedback, k1)."""
    config = control.ControllerConfig.from_dict(dict(logged))
    if overrides:
        known = set(config.to_dict())
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise UsageError(
                f"Controller override '{unknown[0]}' is not a controller setting; known: "
                f"{', '.join(sorted(known))}."
            )
        config = replace(config, **dict(overrides))
    return config


def _at_stamps(what: str, t_ns: np.ndarray, wanted_ns: np.ndarray) -> np.ndarray | slice:
    """Indices into t_ns (sorted) of the exact stamps wanted_ns; UsageError if one is missing.

    A slice of everything when t_ns are the wanted stamps, strictly increasing (a simulated
    log's sensors share the control instants): no search and no gathered copy. (With a
    repeated stamp the search picks the first of the two for both.)"""
    if (
        t_ns.shape == wanted_ns.shape
        and np.array_equal(t_ns, wanted_ns)
        and bool(np.all(t_ns[1:] > t_ns[:-1]))
    ):
        return slice(None)
    idx = np.searchsorted(t_ns, wanted_ns)
    idx = np.minimum(idx, t_ns.shape[0] - 1)
    missing = t_ns[idx] != wanted_ns
    if missing.any():
        first = int(wanted_ns[np.argmax(missing)])
        raise UsageError(
            f"{what} has no sample at control stamp {first} ns ({int(missing.sum())} of "
            f"{wanted_ns.shape[0]} missing); the replay needs one at every control instant."
        )
    return idx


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
    """`Scenario.twist(t)` for sorted t, bit for bit, in O(len(t)) instead of one pass over
    all of t per segment: each t takes the formula of the last segment started at or before
    it (the one whose `np.where` wins there), with the same scalar operands."""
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
    """`sim.replay_inputs.reference_table(scenario, n_steps, dt_s)[steps]`, bit for bit.

    The table's pose is a running sum over the whole 1 ms grid (an hour: 3.6 M rows), so it
    is computed over the grid, but in blocks of `chunk` rows that carry the sums across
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


def replay_inputs(
    inputs: AnalysisInputs, *, pose: str = "truth", motion: pd.DataFrame | None = None
) -> ReplayInputs:
    """Rebuild the controller's inputs at the control instants (the true-odometry stamps).

    pose : "truth" (the logged ground truth, as the controller saw it) or "ekf": pose and
        twist from `motion` (columns `MOTION_COLUMNS`), the last row at or before each
        control instant (what a causal filter would have given; pass the filter's motion for
        that, the smoother's looks ahead).
    """
    if pose not in POSE_SOURCES:
        raise UsageError(f"pose source {pose!r}: choose one of {', '.join(POSE_SOURCES)}.")
    odom, js = inputs.true_odom, inputs.joint_states
    if odom is None or js is None or inputs.scenario is None:
        raise UsageError(
            f"The replay needs {topics.TRUE_ODOM}, {topics.JOINT_STATES} and the scenario "
            "metadata; this log lacks one of them."
        )
    t_ns = odom.stamp_ns.astype(np.int64)
    t0 = int(t_ns[0])  # the loop's t = 0 is its first control instant
    t_s = (t_ns - t0) * 1e-9
    if pose == "truth":
        q = np.column_stack([odom.column(f"pose.pose.orientation.{a}") for a in "xyzw"])
        pose_xy_yaw = np.column_stack(
            [
                odom.column("pose.pose.position.x"),
                odom.column("pose.pose.position.y"),
                yaw_from_quat_xyzw_many(q),
            ]
        )
        twist = np.column_stack(
            [odom.column("twist.twist.linear.x"), odom.column("twist.twist.angular.z")]
        )
    else:
        if motion is None or len(motion) == 0:
            raise UsageError("--pose ekf needs the EKF's motion (the log has no encoders?).")
        m_t = motion["t_ns"].to_numpy(np.int64)
        pick = np.searchsorted(m_t, t_ns, side="right") - 1
        # before the filter's first event: its initial state, zero (odom starts at o')
        cols = {
            c: np.where(pick >= 0, motion[c].to_numpy(np.float64)[np.maximum(pick, 0)], 0.0)
            for c in MOTION_COLUMNS[1:]
        }
        pose_xy_yaw = np.column_stack([cols["x_m"], cols["y_m"], cols["yaw_rad"]])
        twist = np.column_stack([cols["v_mps"], cols["omega_radps"]])
    # filled as (wheel, axis, n), each column one contiguous write, and handed on as its
    # (n, wheel, axis) view: strided writes into an (n, 6, 3) array cost 0.2 s an hour
    forces_t = np.empty((len(WHEELS), 3, t_ns.shape[0]))
    torques_t = np.empty_like(forces_t)
    for i, wheel in enumerate(WHEELS):
        data = inputs.mount_wrenches.get(wheel)
        if data is None:
            forces_t[i] = np.nan  # FF then sees NaN there and falls back, as the controller would
            torques_t[i] = np.nan
            continue
        idx = _at_stamps(data.topic, data.stamp_ns.astype(np.int64), t_ns)
        has_torque = "wrench.torque.x" in data.columns
        for k, a in enumerate("xyz"):
            forces_t[i, k] = data.column(f"wrench.force.{a}")[idx]
            torques_t[i, k] = data.column(f"wrench.torque.{a}")[idx] if has_torque else np.nan
    forces = forces_t.transpose(2, 0, 1)
    mount_torques = torques_t.transpose(2, 0, 1)
    scenario = Scenario.from_dict(inputs.scenario)
    run = inputs.run or {}
    dt = float(run.get("time_step_s", "0.001"))
    steps = np.round((t_ns - t0) / (dt * 1e9)).astype(np.int64)
    ref = reference_rows(scenario, int(steps[-1]), dt, steps)
    idx = _at_stamps(js.topic, js.stamp_ns.astype(np.int64), t_ns)
    effort = np.column_stack([js.joint("effort", name)[idx] for name in topics.DRIVE_JOINTS])
    return ReplayInputs(
        t_ns=t_ns,
        t_s=t_s,
        pose_xy_yaw=pose_xy_yaw,
        twist_v_w=twist,
        mount_force_n=forces,
        mount_torque_nm=mount_torques,
        ref=ref,
        torque_nm=effort,
    )


def replay(
    ri: ReplayInputs,
    config: control.ControllerConfig,
    params: ModelParams,
    *,
    compiled: bool = True,
) -> tuple[np.ndarray, pd.DataFrame]:
    """Run the controller over the inputs: torques (n, 2) and its diagnostics per step.

    compiled : the loop of `sim.control_compiled` (the default); False loops the Python
        `controller_step` itself, one call (~17 us) per instant, as the simulator ran it: the
        reference the compiled loop equals bit for bit (tests/estimators/test_replay_compiled.py).
    """
    # the loop hands the mount torques over only when the configuration reads them
    use_torques = bool(getattr(config, "com_from_mount_torques", False))
    columns = list(control.DIAGNOSTIC_COLUMNS)
    if compiled:
        torques, diag = replay_torques(
            ri.t_s,
            ri.pose_xy_yaw,
            ri.twist_v_w,
            ri.mount_force_n,
            ri.mount_torque_nm if use_torques else None,
            ri.ref,
            controller_arrays(config, params),
        )
        # one column per signal row, no copy (diag is the kernel's (k, n) array, transposed)
        return torques, pd.DataFrame(dict(zip(columns, diag.T, strict=True)), copy=False)
    # The controller is sequential (integral, previous torque and commanded twist carry over).
    state = control.initial_state(config)
    n = ri.t_s.shape[0]
    torques = np.empty((n, 2))
    diags = []
    t_list = ri.t_s.tolist()
    pose_l, twist_l, ref_all = ri.pose_xy_yaw.tolist(), ri.twist_v_w.tolist(), ri.ref
    for i in range(n):
        tau, state, d = control.controller_step(
            t_list[i],
            tuple(pose_l[i]),  # type: ignore[arg-type]
            tuple(twist_l[i]),  # type: ignore[arg-type]
            ri.mount_force_n[i],
            reference_sample(t_list[i], ref_all[i]),
            state,
            config,
            params,
            mount_torques_nm=ri.mount_torque_nm[i] if use_torques else None,
        )
        torques[i] = tau
        diags.append(d)
    return torques, pd.DataFrame(diags, columns=columns)


def compare(t_s: np.ndarray, logged_nm: np.ndarray, replayed_nm: np.ndarray) -> Comparison:
    """Exact comparison (bitwise equal, NaN equal to NaN); the first differing instant."""
    same = (logged_nm == replayed_nm) | (np.isnan(logged_nm) & np.isnan(replayed_nm))
    row_same = same.all(axis=1)
    diff = np.abs(logged_nm - replayed_nm)
    max_diff = float(np.nanmax(diff)) if diff.size else 0.0
    if row_same.all():
        return Comparison(
            reproduced=True,
            max_abs_diff_nm=max_diff,
            first_index=None,
            first_divergence_t_s=None,
            n_steps=int(t_s.shape[0]),
        )
    first = int(np.argmin(row_same))
    return Comparison(
        reproduced=False,
        max_abs_diff_nm=max_diff,
        first_index=first,
        first_divergence_t_s=float(t_s[first]),
        n_steps=int(t_s.shape[0]),
    )


def run(
    inputs: AnalysisInputs,
    *,
    motion: Motion | None = None,
    pose: str = "truth",
    overrides: Mapping[str, Any] | None = None,
    compiled: bool = True,
) -> ReplayResult:
    """The replay estimator: metrics reproduced, max_abs_diff_nm, first_divergence_t_s,
    n_steps (and the configuration used); table `torques` (t_ns, logged and replayed
    torques, their difference, and the replay's diagnostics).

    motion is used only with pose="ekf". compiled: see `replay`. Skipped when the log holds
    no controller configuration (open-loop runs and other robots' logs).
    """
    logged = inputs.controller
    if logged is None or not is_controller_config(logged):
        return ReplayResult(
            skipped=f"needs the controller configuration (metadata {topics.META_CONTROLLER}); "
            "the log has none (not a closed-loop amr-tool run)",
        )
    if inputs.robot is None:
        return ReplayResult(skipped="needs the robot description")
    if inputs.true_odom is None or inputs.joint_states is None or inputs.scenario is None:
        return ReplayResult(
            skipped=f"needs {topics.TRUE_ODOM}, {topics.JOINT_STATES} and the scenario metadata",
        )
    config = controller_config(logged, overrides)
    ri = replay_inputs(inputs, pose=pose, motion=None if motion is None else motion.frame())
    torques, diags = replay(ri, config, ModelParams.from_robot(inputs.robot), compiled=compiled)
    cmp = compare(ri.t_s, ri.torque_nm, torques)
    logged_source = (inputs.run or {}).get("pose_source", "truth")
    logged_nm = np.ascontiguousarray(ri.torque_nm.T)  # (2, n): contiguous columns
    replayed_nm = np.ascontiguousarray(torques.T)
    columns = {
        "t_ns": ri.t_ns,
        "t_s": ri.t_s,
        "logged_tau1_nm": logged_nm[0],
        "logged_tau2_nm": logged_nm[1],
        "replayed_tau1_nm": replayed_nm[0],
        "replayed_tau2_nm": replayed_nm[1],
        "diff_tau1_nm": replayed_nm[0] - logged_nm[0],
        "diff_tau2_nm": replayed_nm[1] - logged_nm[1],
    }
    # the diagnostics' columns as they are (no consolidating copy of 16 x n floats)
    columns.update({c: diags[c].to_numpy() for c in diags.columns})
    table = pd.DataFrame(columns, copy=False)
    warnings: list[str] = []
    if logged_source != pose:
        warnings.append(
            f"the log's controller saw the {logged_source} pose; replayed with the {pose} pose"
        )
    n_nan = int(np.isnan(ri.mount_force_n).any(axis=(1, 2)).sum())
    if n_nan:
        warnings.append(f"{n_nan} control instants without every mount wrench (NaN forces)")
    divergence = None
    if cmp.first_index is not None:
        i = cmp.first_index
        divergence = Divergence(
            t_ns=int(ri.t_ns[i]),
            logged_nm=ri.torque_nm[i].tolist(),
            replayed_nm=torques[i].tolist(),
        )
    return ReplayResult(
        torques=table,
        comparison=cmp,
        pose=pose,
        logged_pose_source=logged_source,
        overrides=dict(overrides or {}),
        config=config,
        first_divergence=divergence,
        warnings=tuple(warnings),
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class Divergence:
    """Where the replayed torques first differ from the logged ones: the stamp and both
    [right, left] torques there, N m."""

    t_ns: int
    logged_nm: list[float]
    replayed_nm: list[float]


@dataclass(frozen=True, slots=True, kw_only=True)
class ReplayResult:
    """The replay estimator's outcome (`run`).

    torques : per control instant the logged and replayed torques, their difference and the
        replay's diagnostics. comparison : logged against replayed.
    pose : the pose source replayed with; logged_pose_source : the one the log's controller
        saw. overrides, config : the settings changed and the configuration replayed.
    first_divergence : None when every torque was reproduced.
    """

    skipped: str | None = None
    warnings: tuple[str, ...] = ()
    torques: pd.DataFrame | None = None
    comparison: Comparison | None = None
    pose: str = ""
    logged_pose_source: str = ""
    overrides: dict[str, Any] = field(default_factory=dict)
    config: control.ControllerConfig | None = None
    first_divergence: Divergence | None = None

    @property
    def name(self) -> str:
        return NAME

    def to_metrics(self) -> dict[str, Any]:
        cmp, config = self.comparison, self.config
        if self.skipped is not None or cmp is None or config is None:
            return {}
        metrics: dict[str, Any] = {
            "reproduced": cmp.reproduced,
            "max_abs_diff_nm": cmp.max_abs_diff_nm,
            "first_divergence_t_s": cmp.first_divergence_t_s,
            "n_steps": cmp.n_steps,
            "pose": self.pose,
            "logged_pose_source": self.logged_pose_source,
            "overrides": self.overrides,
            "config": config.to_dict(),
        }
        if self.first_divergence is not None:
            d = self.first_divergence
            metrics["first_divergence"] = {
                "t_ns": d.t_ns,
                "logged_nm": d.logged_nm,
                "replayed_nm": d.replayed_nm,
            }
        return metrics

    def tables(self) -> dict[str, pd.DataFrame]:
        return {} if self.torques is None else {"torques": self.torques}

    def without_tables(self) -> ReplayResult:
        return replace(self, torques=None)

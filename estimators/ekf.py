"""EKF pose fusion for a differential-drive robot: wheel encoders (or an odometry twist) + IMU gyro.

The state (`State`, names become DataFrame columns) is the planar pose in `odom`, the forward
speed and yaw rate in base_link, the gyro bias and, with encoders, a wheel-radius (travel) scale
and a track scale (defaults; docs/ESTIMATORS.md has the simulator measurements behind them).
Encoders + gyro observe the track/radius ratio but not the radius scale itself, so by default
that scale is "unobserved": it multiplies the distance travelled and only its prior and random
walk enter, which makes the pose covariance grow with the distance driven as the unknown
rolling radius does.
Prediction is a unicycle with constant speed and yaw rate over each interval (process noise on
their rates of change); measurements are processed in stamp order:

- encoders: joint positions differenced over each interval -> mean wheel rates, stamped at the
  interval's midpoint (the mean rate equals the midpoint rate to second order);
- gyro: angular_velocity.z = omega + bias;
- odometry twist (`nav_msgs/Odometry`, when the log has no encoders): linear.x, angular.z.

On a slope the wheel (or twist) speed and the yaw rates are first projected onto the horizontal
plane with the IMU's roll and pitch (`estimators/tilt.py`, `EkfOptions.tilt`), so the planar
pose is the projection of the 3-D path. The accelerometer is not fused as a measurement (its
gravity direction only gives that tilt when the IMU publishes no orientation): with encoders
at 100 Hz the speed is measured directly, and integrating a_x (noise ~0.03 m/s^2 per sample,
an unestimated bias of ~0.02 m/s^2, lever-arm and tilt terms) adds no information the encoders
lack while biasing v if its model is off.

Every measurement is gated on its NIS (chi-square, `EkfOptions.gate_probability`) and rejected
ones are counted. The backward Rauch-Tung-Striebel pass smooths the filter's posteriors over
the linearisations recomputed from them.

Two implementations of the filter and smoother (`EkfImplementation`): `run_lean`, the compiled
kernels of `ekf_compiled.py` (the product, what `run` uses), and `ekf_reference.run_reference`
+ `rts_smooth_reference` on filterpy and numpy (the tested reference, `--reference-ekf`).
`run_lean` runs in checkpointed blocks and keeps no per-event covariance history, which would
grow with the log (n^2 floats per event).

This module is the estimator: `run` turns the topics into the filter and smoother tables, dead
reckoning, NEES/NIS and ATE. Its parts live beside it: the tuning in `ekf_options.py`, the
measurement stream and filter setup in `ekf_prepare.py`, the model and the reference in
`ekf_reference.py`, the layouts and kernels in `ekf_compiled.py`.
"""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Any

import numpy as np
import pandas as pd

from amr_tool.datasets import topics
from amr_tool.datasets.frames import rotate_into_heading, wrap_rad, yaw_from_quat_xyzw
from amr_tool.datasets.logdata import TopicData
from amr_tool.estimators import ekf_compiled
from amr_tool.estimators.base import AnalysisInputs, Motion
from amr_tool.estimators.consistency import ChiSquareStat, chi_square_stat
from amr_tool.estimators.deadreckoning import dead_reckoning, twist_dead_reckoning
from amr_tool.estimators.ekf_compiled import Param, Sensor, State
from amr_tool.estimators.ekf_options import EkfOptions
from amr_tool.estimators.ekf_prepare import MEASUREMENT_DOF, Events, FilterSetup, prepare
from amr_tool.estimators.ekf_reference import rts_smooth_reference, run_reference
from amr_tool.estimators.signals import interp_columns


class EkfImplementation(StrEnum):
    """Which filter and smoother `run` uses: the compiled kernels (the product) or filterpy and
    numpy (the reference, analyze's `--reference-ekf`)."""

    COMPILED = "compiled"
    FILTERPY = "filterpy"


# --- the speed over ground and consistency against ground truth --------------------------------


def in_metres(x: np.ndarray, P: np.ndarray, setup: FilterSetup) -> tuple[np.ndarray, np.ndarray]:
    """States (N, n) and covariances (N, n, n) with V_MPS the speed over ground, k v (copies).

    Only changes anything with an unobserved radius scale k (`FilterSetup.travel_scale_idx`),
    whose state v is the nominal-radius encoder speed: first order, var(k v) adds v^2 var(k).
    The tables and NEES apply the same transform on the fly (`ekf_compiled.block_summary_into`).
    """
    ik = setup.travel_scale_idx
    if ik < 0:
        return x, P
    v, k = x[:, State.V_MPS].copy(), x[:, ik].copy()
    xo = x.copy()
    xo[:, State.V_MPS] = k * v
    # J P J^T with J the identity but row V = (.., k at V, .., v at ik, ..): only row and
    # column V change.
    iv = int(State.V_MPS)
    k3, v3 = k[:, None], v[:, None]
    Po = P.copy()
    Po[:, iv, :] = k3 * Po[:, iv, :] + v3 * Po[:, ik, :]
    Po[:, :, iv] = k3 * Po[:, :, iv] + v3 * Po[:, :, ik]
    return xo, Po


def truth_on(t_ns: np.ndarray, truth: TopicData) -> np.ndarray:
    """Ground truth (x, y, yaw, v, omega) interpolated linearly onto t_ns, shape (N, 5).

    The pose is re-expressed in the frame of truth's pose at t_ns[0] (the filter's odom
    origin); yaw is unwrapped before interpolating. Stamps outside truth's span give NaN.
    """
    tt = truth.stamp_ns.astype(np.int64)
    # A log's truth is in stamp order already: then the stable sort is the identity.
    order: slice | np.ndarray = slice(None)
    if (np.diff(tt) < 0).any():
        order = np.argsort(tt, kind="stable")
        tt = tt[order]
    px = truth.column("pose.pose.position.x")[order]
    py = truth.column("pose.pose.position.y")[order]
    qz = truth.column("pose.pose.orientation.z")[order]
    qw = truth.column("pose.pose.orientation.w")[order]
    qx = truth.column("pose.pose.orientation.x")[order]
    qy = truth.column("pose.pose.orientation.y")[order]
    yaw = np.unwrap(yaw_from_quat_xyzw(qx, qy, qz, qw))
    cols = [px, py, yaw]
    for path in ("twist.twist.linear.x", "twist.twist.angular.z"):
        cols.append(truth.columns.get(path, np.full(len(tt), np.nan))[order])
    t = t_ns.astype(np.int64)
    # column_stack copies, so `out` may be written in place even when interp_columns returns
    # its input (t on truth's own stamps)
    out = interp_columns(t, tt, np.column_stack(cols))
    # The origin: truth's pose at t[0], held at its first sample when t[0] precedes it.
    q0 = (t[:1] - tt[0]).astype(np.float64)
    base = (tt - tt[0]).astype(np.float64)
    x0, y0, yaw0 = (np.interp(q0, base, c)[0] for c in cols[:3])
    out[:, 0], out[:, 1] = rotate_into_heading(yaw0, out[:, 0] - x0, out[:, 1] - y0)
    out[:, 2] = out[:, 2] - yaw0
    return out


_TRUTH_COLUMN = {State.X_M: 0, State.Y_M: 1, State.YAW_RAD: 2, State.V_MPS: 3, State.OMEGA_RADPS: 4}


def _nees_inputs(
    truth_xyyvw: np.ndarray | None, components: tuple[State, ...]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`ekf_compiled.block_summary_into`'s truth (N, 5), idx and truth_col: the states whose
    NEES is taken and their `truth_on` columns. Without truth: empty arrays (no NEES)."""
    with_truth = truth_xyyvw is not None and len(components) > 0
    truth = np.ascontiguousarray(truth_xyyvw if with_truth else np.empty((0, 5)), dtype=float)
    idx = np.asarray([int(c) for c in components] if with_truth else [], dtype=np.int64)
    truth_col = np.asarray([_TRUTH_COLUMN[c] for c in components] if with_truth else [], np.int64)
    return truth, idx, truth_col


# --- the filter and smoother as `run` uses them ------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class EkfRuns:
    """The filter and smoother as `run` uses them (`run_lean`, `reference_runs`).

    filter_block, smoother_block : (2 n + 3, N) blocks of `ekf_compiled.block_summary_into`
    (states with the speed over ground, their std, the pose cross covariances); nees_filter,
    nees_smoother : (N,) per-event NEES (None without truth); the filter's dt_s, nis,
    accepted (N,) and its final state in metres (n,).
    """

    filter_block: np.ndarray
    smoother_block: np.ndarray
    nees_filter: np.ndarray | None
    nees_smoother: np.ndarray | None
    dt_s: np.ndarray
    nis: np.ndarray
    accepted: np.ndarray
    final_x: np.ndarray


def run_lean(
    events: Events,
    setup: FilterSetup,
    truth_xyyvw: np.ndarray | None = None,
    components: tuple[State, ...] = (),
    *,
    block: int = 8192,
    threads: int = 2,
) -> EkfRuns:
    """The compiled filter and smoother, summarised as they go, without keeping P.

    The filter runs in blocks of `block` events, keeping only each block's starting x, P; the
    backward pass re-runs the filter over each block from that checkpoint (the same kernel on
    the same inputs, so the same posteriors as the forward pass) and smooths it in place.
    Memory is O(block) for the covariances instead of N n^2 floats (docs/PERFORMANCE.md has
    the figures), for one more filter pass of CPU. Every output is the same in blocks
    as in one block holding the whole log (tests/estimators/test_ekf_memory.py).

    threads : 2 moves work off the recursion's path onto a second thread (the compiled
        kernels release the GIL): the tables and NEES of block k while the filter runs over
        block k + 1, and, going back, the re-run of block k - 1 and the smoother's tables of
        block k + 1 while block k is smoothed. Each block's arithmetic is the same either
        way, so the results do not depend on it; 1 runs everything on the calling thread.
    """
    N, n = len(events), setup.n
    ik = setup.travel_scale_idx
    t = events.t_ns.astype(np.int64)
    kind = events.kind.astype(np.int64)
    z = np.ascontiguousarray(events.z, dtype=np.float64)
    r = np.ascontiguousarray(events.r_var, dtype=np.float64)
    params = setup.params.astype(np.float64)
    ir, it = setup.idx_radius, setup.idx_track
    starts = np.arange(0, N, block)
    nb = len(starts)
    ck_x, ck_P = np.empty((nb, n)), np.empty((nb, n, n))
    # Three block buffers, block bi in buffer bi % 3: going back, block bi is smoothed while
    # bi - 1 is re-run and bi + 1 summarised. Each with the filter's running x, P.
    slots = 3
    xbs = [np.empty((block + 1, n)) for _ in range(slots)]
    Pbs = [np.empty((block + 1, n, n)) for _ in range(slots)]
    runs_x = [np.empty(n) for _ in range(slots)]
    runs_P = [np.empty((n, n)) for _ in range(slots)]
    dts, nis, acc = np.zeros(N), np.zeros(N), np.ones(N, dtype=bool)
    fblock, sblock = np.empty((2 * n + 3, N)), np.empty((2 * n + 3, N))
    truth, idx, truth_col = _nees_inputs(truth_xyyvw, components)
    nees_f = np.empty(N) if idx.size else None
    nees_s = np.empty(N) if idx.size else None

    def bounds(bi: int) -> tuple[int, int]:
        k0 = int(starts[bi])
        return k0, min(k0 + block, N)

    def segment(bi: int, slot: int) -> None:
        """The filter over block bi into buffer slot, from runs_x/P[slot] (left at its end)."""
        k0, k1 = bounds(bi)
        ekf_compiled.filter_range(
            t, kind, z, r, k0, k1, runs_x[slot], runs_P[slot], params, ir, it,
            xbs[slot], Pbs[slot], dts, nis, acc,
        )  # fmt: skip

    no_nees = np.empty(0)

    def summarise(bi: int, slot: int, out: np.ndarray, nees_out: np.ndarray | None) -> None:
        k0, k1 = bounds(bi)
        m = k1 - k0
        ekf_compiled.block_summary_into(
            xbs[slot][:m], Pbs[slot][:m], ik, out[:, k0:k1], truth[k0:k1], idx, truth_col,
            (no_nees if nees_out is None else nees_out)[k0:k1],
        )  # fmt: skip

    def rerun(bi: int, slot: int) -> None:
        runs_x[slot][:], runs_P[slot][:] = ck_x[bi], ck_P[bi]
        segment(bi, slot)

    def smooth(bi: int, slot: int, next_x: np.ndarray, next_P: np.ndarray) -> None:
        k0, k1 = bounds(bi)
        m = k1 - k0
        xb, Pb = xbs[slot], Pbs[slot]
        if k1 < N:  # the next block's first smoothed state closes this block's recursion
            xb[m], Pb[m] = next_x, next_P
            ekf_compiled.smoother_inplace(
                xb[: m + 1], Pb[: m + 1], dts[k0 : k1 + 1], params, ir, it
            )
        else:
            ekf_compiled.smoother_inplace(xb[:m], Pb[:m], dts[k0:k1], params, ir, it)
        next_x[:], next_P[:] = xb[0], Pb[0]

    with ThreadPoolExecutor(max_workers=1) if threads > 1 else _Inline() as pool:
        # Forward: filter block bi (here) while earlier blocks are summarised (pool).
        busy: list[Future[None] | None] = [None] * slots  # the pool's last use of a buffer

        def free(slot: int) -> None:
            done = busy[slot]
            if done is not None:
                done.result()
                busy[slot] = None

        x, P = runs_x[0], runs_P[0]
        x[:], P[:] = setup.x0, setup.P0
        for bi in range(nb):
            slot = bi % slots
            free(slot)
            ck_x[bi], ck_P[bi] = x, P
            runs_x[slot][:], runs_P[slot][:] = x, P
            segment(bi, slot)
            x, P = runs_x[slot], runs_P[slot]
            busy[slot] = pool.submit(summarise, bi, slot, fblock, nees_f)
        for slot in range(slots):
            free(slot)
        final_x, _ = in_metres(x[None, :].copy(), P[None, :, :].copy(), setup)
        # Backward: smooth block bi (here) while the pool re-runs bi - 1 and summarises bi + 1.
        # The last block's filter posteriors are still in its buffer: no re-run.
        next_x, next_P = np.empty(n), np.empty((n, n))
        for bi in range(nb - 1, -1, -1):
            slot = bi % slots
            free(slot)  # re-run done
            if bi > 0:
                free((bi - 1) % slots)  # the summary of bi + 2 done
                busy[(bi - 1) % slots] = pool.submit(rerun, bi - 1, (bi - 1) % slots)
            smooth(bi, slot, next_x, next_P)
            busy[slot] = pool.submit(summarise, bi, slot, sblock, nees_s)
        for slot in range(slots):
            free(slot)
    return EkfRuns(
        filter_block=fblock,
        smoother_block=sblock,
        nees_filter=nees_f,
        nees_smoother=nees_s,
        dt_s=dts,
        nis=nis,
        accepted=acc,
        final_x=final_x[0],
    )


ENCODER_KINDS = (Sensor.ENCODERS, Sensor.ENC_SPEED, Sensor.ENC_YAW_RATE)
SLIP_COLUMNS = ("start_s", "end_s", "kind", "peak_nis", "events")


def slip_intervals(
    t_ns: np.ndarray,
    kind: np.ndarray,
    nis: np.ndarray,
    accepted: np.ndarray,
    t0_ns: int,
    *,
    max_gap_s: float = 0.1,
) -> pd.DataFrame:
    """The wheels' slip intervals: runs of encoder measurements the NIS gate rejected.

    Per encoder kind, rejected events (N,) closer than max_gap_s to the previous rejected one
    join its interval. Returns one row per interval: start_s, end_s (s after t0_ns, the first
    and last rejected stamp), kind (the Sensor name in lower case), peak_nis and events.
    """
    rows: list[pd.DataFrame] = []
    for sensor in ENCODER_KINDS:
        sel = np.flatnonzero((kind == sensor) & ~accepted)
        if sel.size == 0:
            continue
        t = (t_ns[sel] - t0_ns) * 1e-9
        new = np.concatenate([[True], np.diff(t) > max_gap_s])
        group = np.cumsum(new) - 1
        starts = np.flatnonzero(new)
        ends = np.concatenate([starts[1:], [sel.size]]) - 1
        rows.append(
            pd.DataFrame(
                {
                    "start_s": t[starts],
                    "end_s": t[ends],
                    "kind": sensor.name.lower(),
                    "peak_nis": np.maximum.reduceat(nis[sel], starts),
                    "events": np.bincount(group),
                }
            )
        )
    if not rows:
        return pd.DataFrame({c: pd.Series(dtype=float) for c in SLIP_COLUMNS}).astype(
            {"kind": object, "events": np.int64}
        )
    return pd.concat(rows, ignore_index=True).sort_values("start_s", ignore_index=True)


class _Inline:
    """A one-thread stand-in for ThreadPoolExecutor: runs each submitted call at once."""

    def __enter__(self) -> _Inline:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def submit(self, fn: Any, *args: Any) -> Future[None]:
        future: Future[None] = Future()
        future.set_result(fn(*args))
        return future


def reference_runs(
    events: Events,
    setup: FilterSetup,
    truth_xyyvw: np.ndarray | None = None,
    components: tuple[State, ...] = (),
) -> EkfRuns:
    """`run_lean`'s output from the reference: `run_reference` + `rts_smooth_reference` over
    the whole log (every posterior kept), summarised by the kernel `run_lean` uses per block."""
    frun = run_reference(events, setup)
    srun = rts_smooth_reference(frun, setup)
    N, n = len(events), setup.n
    truth, idx, truth_col = _nees_inputs(truth_xyyvw, components)

    def summary(x: np.ndarray, P: np.ndarray, nees_out: np.ndarray | None) -> np.ndarray:
        out = np.empty((2 * n + 3, N))
        ekf_compiled.block_summary_into(
            x, P, setup.travel_scale_idx, out, truth, idx, truth_col,
            np.empty(0) if nees_out is None else nees_out,
        )  # fmt: skip
        return out

    nees_f = np.empty(N) if idx.size else None
    nees_s = np.empty(N) if idx.size else None
    return EkfRuns(
        filter_block=summary(frun.x, frun.P, nees_f),
        smoother_block=summary(srun.x, srun.P, nees_s),
        nees_filter=nees_f,
        nees_smoother=nees_s,
        dt_s=frun.dt_s,
        nis=frun.nis,
        accepted=frun.accepted,
        final_x=in_metres(frun.x[-1:], frun.P[-1:], setup)[0][0],
    )


# --- tables and the estimator entry point ------------------------------------------------------


def _block_frame(t_ns: np.ndarray, block: np.ndarray, setup: FilterSetup) -> pd.DataFrame:
    """The estimate table from a (2 n + 3, N) block of `ekf_compiled.block_summary_into`
    (kept, not copied): t_ns, one column per state (yaw wrapped), <state>_std per state, and
    the pose covariances cov_x_m_y_m, cov_x_m_yaw_rad, cov_y_m_yaw_rad."""
    names = [s.name.lower() for s in setup.states]
    pose = ((State.X_M, State.Y_M), (State.X_M, State.YAW_RAD), (State.Y_M, State.YAW_RAD))
    # The pose block's cross terms, for error ellipses.
    cov_names = [f"cov_{a.name.lower()}_{b.name.lower()}" for a, b in pose]
    # One (columns, N) block, which pandas keeps as it is (a dict of columns is copied).
    block[State.YAW_RAD] = wrap_rad(block[State.YAW_RAD])
    df = pd.DataFrame(
        block.T, columns=[*names, *(f"{c}_std" for c in names), *cov_names], copy=False
    )
    df.insert(0, "t_ns", t_ns.astype(np.int64))
    return df


def last_per_stamp(table: pd.DataFrame, columns: list[str]) -> pd.DataFrame:
    """`columns` of the last row of each run of equal `t_ns`: the state after every
    measurement at that stamp (encoder and gyro stamps coincide, so the filter and smoother
    tables have a third more rows than stamps). A new frame, its index 0..n-1."""
    last = np.ones(len(table), dtype=bool)
    t = table["t_ns"].to_numpy()
    last[:-1] = t[1:] != t[:-1]
    return table.loc[last, columns].reset_index(drop=True)


def motion_frame(table: pd.DataFrame) -> pd.DataFrame:
    """The `motion` other estimators take: t_ns, x_m, y_m, yaw_rad, v_mps, omega_radps.

    One row per stamp, strictly increasing: where several measurements share a stamp, the
    state after the last of them.
    """
    return last_per_stamp(table, ["t_ns", "x_m", "y_m", "yaw_rad", "v_mps", "omega_radps"])


NAME = "ekf"


# The `AnalysisInputs` fields `run` reads.
def with_urdf_geometry(options: EkfOptions, inputs: AnalysisInputs) -> EkfOptions:
    """The options with a URDF robot's wheel radius, half track and wheel joints where they
    give none, when there is no six-mount description (`inputs.urdf` and no `inputs.robot`)."""
    urdf = inputs.urdf
    if urdf is None or inputs.robot is not None:
        return options
    given = {
        "wheel_radius_m": urdf.wheel_radius_m,
        "half_track_m": urdf.half_track_m,
        "right_joint": urdf.right.joint,
        "left_joint": urdf.left.joint,
    }
    fill = {k: v for k, v in given.items() if getattr(options, k) is None}
    return replace(options, **fill) if fill else options


READS = frozenset(
    {"robot", "urdf", "joint_states", "imu", "wheel_odom", "true_odom", "pose_reference"}
)


def run(
    inputs: AnalysisInputs,
    *,
    options: EkfOptions | None = None,
    implementation: EkfImplementation = EkfImplementation.COMPILED,
    threads: int = 2,
    alignments: tuple[str, ...] = ("origin", "se2"),
) -> EkfResult:
    """The EKF estimator for analyze: filter, smoother, dead reckoning, NEES/NIS, ATE.

    Tables: `filter`, `smoother`, `dead_reckoning` (time series; the smoother's is the motion
    other estimators get, `EkfResult.motion`). threads: the compiled implementation's `run_lean`
    threads (1 or 2; the results are the same). alignments : the ATE's (`metrics.ALIGNMENTS`),
    against `inputs.pose_reference` when given (`reference_pose.compare_at_reference`), else
    against the ground truth (`metrics.compare_trajectories`).
    """
    from amr_tool.estimators import metrics, reference_pose

    options = with_urdf_geometry(options or EkfOptions(), inputs)
    if inputs.joint_states is None and inputs.wheel_odom is None:
        return EkfResult(
            skipped=f"needs {topics.JOINT_STATES} (encoders) or {topics.WHEEL_ODOM} (twist)",
        )
    geometry_known = inputs.robot is not None or (
        options.wheel_radius_m is not None and options.half_track_m is not None
    )
    if inputs.wheel_odom is None and not geometry_known:
        return EkfResult(
            skipped="needs the drive-wheel geometry for the encoders: a robot description "
            "(log metadata or --robot FILE), a URDF (--urdf FILE or the log's "
            "/robot_description) or --wheel-radius-m and --half-track-m",
        )
    prep = prepare(
        robot=inputs.robot,
        joint_states=inputs.joint_states,
        imu=inputs.imu,
        wheel_odom=inputs.wheel_odom,
        options=options,
    )
    setup = prep.setup
    ev = prep.events
    truth: np.ndarray | None = None
    comps: tuple[State, ...] = ()
    if inputs.true_odom is not None:
        truth = truth_on(ev.t_ns, inputs.true_odom)
        comps = (State.X_M, State.Y_M, State.YAW_RAD)
        if np.isfinite(truth[:, 3]).any():
            comps = (*comps, State.V_MPS, State.OMEGA_RADPS)
    # Tables, NEES and the motion handed on carry the speed over ground (`in_metres`, applied
    # on the fly).
    if implementation == EkfImplementation.COMPILED:
        runs = run_lean(ev, setup, truth, comps, threads=threads)
    else:
        runs = reference_runs(ev, setup, truth, comps)
    filt = _block_frame(ev.t_ns, runs.filter_block, setup)
    smooth = _block_frame(ev.t_ns, runs.smoother_block, setup)
    nis_all, accepted, x_end = runs.nis, runs.accepted, runs.final_x
    nees_f, nees_s = runs.nees_filter, runs.nees_smoother
    del runs
    has_truth, truth = truth is not None, None  # (N, 5): not needed past the NEES
    kinds = ev.kind
    filt["kind"] = kinds
    filt["nis"] = nis_all
    filt["accepted"] = accepted
    final_state = {s.name.lower(): float(x_end[i]) for i, s in enumerate(setup.states)}
    if nees_f is not None and nees_s is not None:
        # per step, for the viewer's NEES panel (read by estimators/analysis/recording.py)
        filt["nees"], smooth["nees"] = nees_f, nees_s
    if prep.increments is not None:
        p = prep.setup.params
        dr = dead_reckoning(
            prep.increments, float(p[Param.WHEEL_RADIUS_M]), float(p[Param.HALF_TRACK_M])
        )
    else:
        assert inputs.wheel_odom is not None
        dr = twist_dead_reckoning(inputs.wheel_odom)
    warnings: list[str] = []
    rejected: dict[str, int] = {}
    for sensor in Sensor:
        sel = kinds == sensor
        if sel.any():
            rejected[sensor.name.lower()] = int((~accepted[sel]).sum())
            if rejected[sensor.name.lower()]:
                warnings.append(
                    f"{rejected[sensor.name.lower()]} {sensor.name.lower()} measurements "
                    "rejected by the NIS gate"
                )
    warnings += [f"{n} {what} dropped" for what, n in prep.dropped.items() if n]
    slips = slip_intervals(ev.t_ns, kinds, nis_all, accepted, int(ev.t_ns[0]) if len(ev) else 0)
    nis_stats = {
        Sensor(k).name.lower(): chi_square_stat(nis_all[kinds == k], MEASUREMENT_DOF[Sensor(k)])
        for k in np.unique(kinds)
    }
    nees_stats = None
    trajectory = None
    if has_truth and nees_f is not None and nees_s is not None:
        nees_stats = (chi_square_stat(nees_f, len(comps)), chi_square_stat(nees_s, len(comps)))

    def estimates() -> dict[str, pd.DataFrame]:
        return {"ekf": motion_frame(filt), "smoother": motion_frame(smooth), "dead_reckoning": dr}

    if inputs.pose_reference is not None:
        trajectory = reference_pose.compare_at_reference(
            estimates(), inputs.pose_reference, alignments=alignments
        )
    elif nees_stats is not None:
        assert inputs.true_odom is not None
        trajectory = metrics.compare_trajectories(
            estimates(), inputs.true_odom, alignments=alignments
        )
    return EkfResult(
        filter=filt,
        smoother=smooth,
        dead_reckoning=dr,
        config=prep.resolved,
        events=len(prep.events),
        rejected_by_gate=rejected,
        nis=nis_stats,
        final_state=final_state,
        nees_components=comps if nees_stats is not None else (),
        nees=nees_stats,
        trajectory=trajectory,
        trajectory_reference=(
            inputs.pose_reference.to_metrics() if inputs.pose_reference is not None else None
        ),
        slip=slips,
        slip_count=len(slips),
        warnings=tuple(warnings),
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class EkfResult:
    """The EKF estimator's outcome (`run`).

    filter, smoother : one row per measurement (several per stamp), the state in metres with
        its std and covariance columns; the filter's also `kind`, `nis`, `accepted` (and
        `nees` with a truth). dead_reckoning : the wheel-only pose, one row per stamp.
    config : the resolved configuration (mode, geometry, noise figures).
    events : measurements processed. rejected_by_gate : sensor -> count the NIS gate rejected.
    nis : sensor -> the NIS statistic. final_state : state name -> its last filtered value.
    nees_components, nees : the components the NEES covers and its (filter, smoother)
        statistics; () and None without a ground truth.
    trajectory : ATE and drift of the filter, smoother and dead reckoning against the ground
        truth (`metrics.compare_trajectories`) or the --reference pose topic
        (`reference_pose.compare_at_reference`); None without either.
    trajectory_reference : the --reference topic's record (`PoseReference.to_metrics`), None
        when the metrics are against the ground truth.
    slip : the wheels' slip intervals (`slip_intervals`: start_s, end_s, kind, peak_nis,
        events), the `slip_intervals` table; slip_count, their number, is in metrics.json.
    """

    skipped: str | None = None
    warnings: tuple[str, ...] = ()
    filter: pd.DataFrame | None = None
    smoother: pd.DataFrame | None = None
    dead_reckoning: pd.DataFrame | None = None
    config: dict[str, Any] = field(default_factory=dict)
    events: int = 0
    rejected_by_gate: dict[str, int] = field(default_factory=dict)
    nis: dict[str, ChiSquareStat] = field(default_factory=dict)
    final_state: dict[str, float] = field(default_factory=dict)
    nees_components: tuple[State, ...] = ()
    nees: tuple[ChiSquareStat, ChiSquareStat] | None = None
    trajectory: dict[str, Any] | None = None
    trajectory_reference: dict[str, Any] | None = None
    slip: pd.DataFrame | None = None
    slip_count: int = 0

    @property
    def name(self) -> str:
        return NAME

    def motion(self, *, causal: bool = False) -> Motion:
        """The motion other estimators take: the smoother's, or with `causal` the filter's
        (what an online filter had at each stamp). Needs the tables (`run`'s result)."""
        table = self.filter if causal else self.smoother
        if table is None:
            raise ValueError("the EKF result holds no tables (skipped, or let go of)")
        return Motion.from_frame(motion_frame(table))

    def to_metrics(self) -> dict[str, Any]:
        if self.skipped is not None:
            return {}
        m: dict[str, Any] = {
            "config": self.config,
            "events": self.events,
            "rejected_by_gate": self.rejected_by_gate,
            "nis": {sensor: stat.to_dict() for sensor, stat in self.nis.items()},
            "final_state": self.final_state,
        }
        m["slip_intervals"] = self.slip_count
        if self.nees is not None:
            m["nees"] = {
                "components": [c.name.lower() for c in self.nees_components],
                "filter": self.nees[0].to_dict(),
                "smoother": self.nees[1].to_dict(),
            }
        if self.trajectory is not None:
            m["trajectory"] = self.trajectory
        if self.trajectory_reference is not None:
            m["trajectory_reference"] = self.trajectory_reference
        return m

    def tables(self) -> dict[str, pd.DataFrame]:
        named = {
            "filter": self.filter,
            "smoother": self.smoother,
            "dead_reckoning": self.dead_reckoning,
            "slip_intervals": self.slip,
        }
        return {name: df for name, df in named.items() if df is not None}

    def without_tables(self) -> EkfResult:
        return replace(self, filter=None, smoother=None, dead_reckoning=None, slip=None)

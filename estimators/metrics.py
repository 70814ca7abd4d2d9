"""Trajectory error against ground truth: ATE (RMSE, max, per axis) and relative error per metre.

Estimates are associated with the truth by linear interpolation of the truth onto the estimate
stamps (yaw unwrapped first), never by nearest stamp; estimate stamps outside the truth's span
are left out and counted. Every figure names its alignment:

- "none": estimate and truth share a frame;
- "origin": the estimate is moved so its pose at the first associated stamp equals the truth's
  (for an odometry frame that starts where the robot starts);
- "se2": the yaw + translation minimising the squared position error (Umeyama/Horn in 2-D,
  no scale), for logs without a shared origin.

The relative pose error (`relative_pose_error`) is evo's RPE with the delta in metres along
the truth's path and consecutive pairs (`evo_rpe --delta_unit m --pairs_from_reference`);
`relative_error_per_m` is the older per-metre drift over every start sample.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
import pandas as pd

from amr_tool.datasets.frames import (
    apply_se2,
    rotate_into_heading,
    se2_onto,
    wrap_rad,
    yaw_from_quat_xyzw,
)
from amr_tool.datasets.logdata import TopicData

ALIGNMENTS = ("none", "origin", "se2")


@dataclass(frozen=True, slots=True, kw_only=True)
class Planar:
    """A planar trajectory: t_ns (N,) int64, x_m, y_m, yaw_rad (N,).

    As a reference for `associate`, yaw must be continuous (unwrapped): `from_odometry` does that.
    """

    t_ns: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @classmethod
    def from_frame(cls, df: pd.DataFrame) -> Planar:
        return cls(
            t_ns=df["t_ns"].to_numpy(np.int64),
            x_m=df["x_m"].to_numpy(float),
            y_m=df["y_m"].to_numpy(float),
            yaw_rad=df["yaw_rad"].to_numpy(float),
        )

    @classmethod
    def from_odometry(cls, odom: TopicData) -> Planar:
        """From a nav_msgs/Odometry TopicData (header stamps), sorted by stamp."""
        t = odom.stamp_ns.astype(np.int64)
        o = np.argsort(t, kind="stable")
        c = odom.column
        yaw = yaw_from_quat_xyzw(
            c("pose.pose.orientation.x")[o],
            c("pose.pose.orientation.y")[o],
            c("pose.pose.orientation.z")[o],
            c("pose.pose.orientation.w")[o],
        )
        return cls(
            t_ns=t[o],
            x_m=c("pose.pose.position.x")[o],
            y_m=c("pose.pose.position.y")[o],
            yaw_rad=np.unwrap(yaw),
        )


@dataclass(frozen=True, slots=True, kw_only=True)
class Associated:
    """Estimate and truth at the same stamps: est, ref (N, 3) as x_m, y_m, yaw_rad."""

    t_ns: np.ndarray
    est: np.ndarray
    ref: np.ndarray
    outside: int


def associate(est: Planar, truth: Planar) -> Associated:
    """Interpolate the truth onto the estimate stamps inside the truth's span."""
    return _with_estimate(_truth_on(est.t_ns, truth), est)


@dataclass(frozen=True, slots=True, kw_only=True)
class _TruthOn:
    """The truth side of `associate` for one set of estimate stamps."""

    inside: np.ndarray
    t_ns: np.ndarray
    ref: np.ndarray


def _truth_on(t_ns: np.ndarray, truth: Planar) -> _TruthOn:
    inside = (t_ns >= truth.t_ns[0]) & (t_ns <= truth.t_ns[-1])
    t = t_ns[inside]
    base = truth.t_ns[0]
    q = (t - base).astype(np.float64)
    tt = (truth.t_ns - base).astype(np.float64)
    ref = np.column_stack(
        [
            np.interp(q, tt, truth.x_m),
            np.interp(q, tt, truth.y_m),
            np.interp(q, tt, truth.yaw_rad),
        ]
    )
    return _TruthOn(inside=inside, t_ns=t, ref=ref)


def _with_estimate(on: _TruthOn, est: Planar) -> Associated:
    inside = on.inside
    e = np.column_stack([est.x_m[inside], est.y_m[inside], est.yaw_rad[inside]])
    return Associated(t_ns=on.t_ns, est=e, ref=on.ref, outside=int((~inside).sum()))


def align_se2(est_xy: np.ndarray, ref_xy: np.ndarray) -> tuple[float, np.ndarray]:
    """Yaw and translation (2,) with ref ~ R(yaw) est + t, least squares (2-D Umeyama, no scale)."""
    me, mr = est_xy.mean(axis=0), ref_xy.mean(axis=0)
    a, b = est_xy - me, ref_xy - mr
    # Closed form in 2-D: the angle of sum(conj(a) * b) in complex notation.
    s = float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))
    c = float(np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]))
    yaw = float(np.arctan2(s, c))
    R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    return yaw, mr - R @ me


def aligned(assoc: Associated, alignment: str) -> np.ndarray:
    """The estimate (N, 3) expressed in the truth's frame under `alignment`."""
    if alignment == "none":
        return assoc.est
    if alignment == "origin":
        # move the estimate so that its pose at the first stamp is the truth's
        truth_from_est = se2_onto(assoc.est[0], assoc.ref[0])
        return apply_se2(assoc.est, *truth_from_est)
    if alignment == "se2":
        truth_from_est = align_se2(assoc.est[:, :2], assoc.ref[:, :2])
        return apply_se2(assoc.est, *truth_from_est)
    raise ValueError(f"unknown alignment {alignment!r}; known: {ALIGNMENTS}")


def absolute_error(assoc: Associated, alignment: str) -> dict[str, Any]:
    """ATE: translation RMSE and max, RMSE per axis (x, y in the truth frame) and yaw (wrapped)."""
    e = aligned(assoc, alignment)
    d = e - assoc.ref
    dyaw = wrap_rad(d[:, 2])
    dist = np.hypot(d[:, 0], d[:, 1])
    return {
        "alignment": alignment,
        "samples": len(dist),
        "rmse_m": float(np.sqrt(np.mean(dist**2))),
        "max_m": float(dist.max()),
        "rmse_x_m": float(np.sqrt(np.mean(d[:, 0] ** 2))),
        "rmse_y_m": float(np.sqrt(np.mean(d[:, 1] ** 2))),
        "rmse_yaw_rad": float(np.sqrt(np.mean(dyaw**2))),
        "max_yaw_rad": float(np.abs(dyaw).max()),
    }


def relative_error_per_m(assoc: Associated, segment_m: float = 1.0) -> dict[str, Any]:
    """Drift over segments of `segment_m` travelled (along the truth), per metre.

    For every start sample i, j is the first sample at least segment_m further along; the error
    of the relative pose (ref_i^-1 ref_j)^-1 (est_i^-1 est_j) is divided by the distance
    travelled. Alignment-free (relative poses do not depend on the frame).
    """
    return _relative(assoc.est, _segments(assoc.ref, segment_m))


@dataclass(frozen=True, slots=True, kw_only=True)
class _Segments:
    """The truth side of `relative_error_per_m`: start and end samples i, j (M,), the
    distance travelled between them, and the truth's relative poses (3 columns, M)."""

    segment_m: float
    i: np.ndarray
    j: np.ndarray
    length: np.ndarray
    rel_ref: tuple[np.ndarray, np.ndarray, np.ndarray]


def _segments(ref: np.ndarray, segment_m: float) -> _Segments:
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(ref[:, 0]), np.diff(ref[:, 1])))])
    j = np.searchsorted(s, s + segment_m)
    i = np.nonzero(j < len(s))[0]
    j = j[i]
    length = s[j] - s[i]
    return _Segments(segment_m=segment_m, i=i, j=j, length=length, rel_ref=_rel(ref, i, j))


def _rel(p: np.ndarray, i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The poses j relative to the poses i (x, y in pose i's frame, yaw)."""
    along, left = rotate_into_heading(p[i, 2], p[j, 0] - p[i, 0], p[j, 1] - p[i, 1])
    return along, left, p[j, 2] - p[i, 2]


def _relative(est: np.ndarray, seg: _Segments) -> dict[str, Any]:
    if seg.i.size == 0:
        return {"segment_m": seg.segment_m, "segments": 0}
    r, e = seg.rel_ref, _rel(est, seg.i, seg.j)
    trans = np.hypot(e[0] - r[0], e[1] - r[1]) / seg.length
    yaw = np.abs(wrap_rad(e[2] - r[2])) / seg.length
    return {
        "segment_m": seg.segment_m,
        "segments": int(seg.i.size),
        "translation_error_m_per_m_mean": float(trans.mean()),
        "translation_error_m_per_m_rmse": float(np.sqrt(np.mean(trans**2))),
        "yaw_error_rad_per_m_mean": float(yaw.mean()),
        "yaw_error_rad_per_m_rmse": float(np.sqrt(np.mean(yaw**2))),
    }


@numba.njit(cache=True, nogil=True)
def _path_ids(x_m: np.ndarray, y_m: np.ndarray, delta_m: float) -> np.ndarray:
    # evo's filters.filter_pairs_by_path without all_pairs: the first sample, then each sample
    # at which the path travelled since the previous one reaches delta_m (the sum restarts).
    ids = np.empty(x_m.size, np.int64)
    ids[0] = 0
    k = 1
    path = 0.0
    for i in range(1, x_m.size):
        dx, dy = x_m[i] - x_m[i - 1], y_m[i] - y_m[i - 1]
        path += np.sqrt(dx * dx + dy * dy)
        if path >= delta_m:
            ids[k] = i
            k += 1
            path = 0.0
    return ids[:k]


def relative_pose_error(assoc: Associated, delta_m: float = 1.0) -> dict[str, Any]:
    """RPE per axis over consecutive pairs delta_m apart along the truth's path, as evo's
    `RPE(delta=delta_m, delta_unit=Unit.meters, all_pairs=False, pairs_from_reference=True)`.

    For each pair (i, j) the error pose is E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j), Q the truth and P
    the estimate; x_m, y_m are E's translation (in the truth's relative frame), yaw_rad its
    rotation (wrapped), translation_m the norm (evo's translation_part). Alignment-free.
    """
    ref, est = assoc.ref, assoc.est
    if len(ref) < 2:
        return {"delta_m": delta_m, "pairs": 0}
    ids = _path_ids(
        np.ascontiguousarray(ref[:, 0]), np.ascontiguousarray(ref[:, 1]), float(delta_m)
    )
    i, j = ids[:-1], ids[1:]
    if i.size == 0:
        return {"delta_m": delta_m, "pairs": 0}
    q, p = _rel(ref, i, j), _rel(est, i, j)
    ex, ey = rotate_into_heading(q[2], p[0] - q[0], p[1] - q[1])
    eyaw = wrap_rad(p[2] - q[2])
    trans = np.hypot(ex, ey)

    def rms(a: np.ndarray) -> float:
        return float(np.sqrt(np.mean(a**2)))

    return {
        "delta_m": delta_m,
        "pairs": int(i.size),
        "rmse_m": rms(trans),
        "mean_m": float(trans.mean()),
        "max_m": float(trans.max()),
        "rmse_x_m": rms(ex),
        "rmse_y_m": rms(ey),
        "rmse_yaw_rad": rms(eyaw),
        "max_yaw_rad": float(np.abs(eyaw).max()),
    }


def compare_trajectories(
    estimates: dict[str, pd.DataFrame],
    truth: TopicData,
    *,
    alignments: tuple[str, ...] = ("origin", "se2"),
    segment_m: float = 1.0,
) -> dict[str, Any]:
    """ATE under each alignment and relative error per metre, for each named estimate.

    estimates : name -> DataFrame with t_ns, x_m, y_m, yaw_rad.
    """
    ref = Planar.from_odometry(truth)
    out: dict[str, Any] = {}
    # Estimates on the same stamps (the filter and the smoother) share the truth side: the
    # interpolated truth and its relative poses are computed once (the same numbers).
    t_prev: np.ndarray | None = None
    for name, df in estimates.items():
        est = Planar.from_frame(df)
        if t_prev is None or not np.array_equal(t_prev, est.t_ns):
            t_prev, on, segments = est.t_ns, _truth_on(est.t_ns, ref), None
        assoc = _with_estimate(on, est)
        if len(assoc.t_ns) < 2:
            out[name] = {"samples": len(assoc.t_ns), "outside_truth_span": assoc.outside}
            continue
        if segments is None:
            segments = _segments(assoc.ref, segment_m)
        out[name] = {
            "outside_truth_span": assoc.outside,
            "ate": {a: absolute_error(assoc, a) for a in alignments},
            "relative": _relative(assoc.est, segments),
            "rpe": relative_pose_error(assoc, segment_m),
        }
    return out

"""Any pose topic as the planar reference of the trajectory metrics (no I/O).

`reference_trajectory(log, topic)` turns one of these into a `metrics.Planar` (t_ns, x_m,
y_m, yaw_rad), sorted by header stamp, yaw unwrapped:

- nav_msgs/Odometry: `pose.pose`;
- geometry_msgs/PoseStamped: `pose`;
- geometry_msgs/PoseWithCovarianceStamped (e.g. amcl's `/amcl_pose`): `pose.pose`;
- sensor_msgs/NavSatFix: WGS-84 latitude, longitude, altitude -> ECEF -> local ENU about the
  first fix (x east, y north, REP 103); fixes with `status.status` < 0 (no fix) or non-finite
  coordinates are left out. A fix has no heading: yaw is NaN and `has_yaw` False.

`at_reference(estimate, reference)` associates an estimate with it the other way round from
`metrics.associate`: the estimate (dense, tens to hundreds of Hz) is interpolated linearly
(yaw unwrapped first) at every reference stamp inside the estimate's span (a localiser or a
GNSS receiver publishes at 1 to 10 Hz); reference stamps outside are left out and counted.
The alignments (`metrics.aligned`: none, origin, se2) and the errors
(`metrics.absolute_error`, `metrics.relative_pose_error`) then apply unchanged.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from amr_tool.datasets.frames import yaw_from_quat_xyzw
from amr_tool.datasets.logdata import Log, TopicData
from amr_tool.errors import UsageError
from amr_tool.estimators import metrics
from amr_tool.estimators.metrics import Associated, Planar

# The message types a reference may have (ROS 2 names) and the prefix of their pose fields.
POSE_PREFIX: dict[str, str] = {
    "nav_msgs/msg/Odometry": "pose.pose.",
    "geometry_msgs/msg/PoseStamped": "pose.",
    "geometry_msgs/msg/PoseWithCovarianceStamped": "pose.pose.",
}
NAVSATFIX_TYPE = "sensor_msgs/msg/NavSatFix"
REFERENCE_TYPES: tuple[str, ...] = (*POSE_PREFIX, NAVSATFIX_TYPE)

# WGS-84.
WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)


def ros2_type(msgtype: str) -> str:
    """'pkg/Name' (ROS 1 spelling) -> 'pkg/msg/Name'; ROS 2 names unchanged."""
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else msgtype


@dataclass(frozen=True, slots=True, kw_only=True)
class PoseReference:
    """A reference trajectory and where it came from.

    trajectory : t_ns (N,) int64 sorted, x_m, y_m (N,) in the reference's frame, yaw_rad (N,)
        unwrapped (NaN for NavSatFix). has_yaw : whether yaw is measured. dropped : samples
        left out (no fix, non-finite). origin_lla : the ENU origin (lat_deg, lon_deg, alt_m)
        of a NavSatFix reference, else None.
    """

    topic: str
    msgtype: str
    frame_id: str
    trajectory: Planar
    has_yaw: bool
    dropped: int = 0
    origin_lla: tuple[float, float, float] | None = None
    time_offset_s: float = 0.0  # subtracted from the stamps (`shifted`)

    def to_metrics(self) -> dict[str, object]:
        """metrics.json's record of the reference (its topic, type, frame, sync rule)."""
        out: dict[str, object] = {
            "topic": self.topic,
            "msgtype": self.msgtype,
            "frame_id": self.frame_id,
            "samples": len(self.trajectory),
            "dropped": self.dropped,
            "has_yaw": self.has_yaw,
            "sync": "estimate interpolated linearly at the reference stamps",
        }
        if self.origin_lla is not None:
            out["enu_origin_lat_lon_alt"] = list(self.origin_lla)
        if self.time_offset_s != 0.0:
            out["time_offset_s"] = self.time_offset_s
        return out

    def shifted(self, offset_s: float) -> PoseReference:
        """The reference on the encoders' clock, when its stamps are `offset_s` later:
        t_ns - round(offset_s * 1e9). Zero returns self."""
        if offset_s == 0.0:
            return self
        t = self.trajectory
        moved = dataclasses.replace(t, t_ns=t.t_ns - np.int64(round(offset_s * 1e9)))
        return dataclasses.replace(
            self, trajectory=moved, time_offset_s=self.time_offset_s + offset_s
        )


def ecef_from_geodetic(
    lat_deg: np.ndarray, lon_deg: np.ndarray, alt_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """WGS-84 geodetic (degrees, metres above the ellipsoid) -> ECEF x, y, z (m), (N,) each."""
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    sin_lat, cos_lat = np.sin(lat), np.cos(lat)
    n = WGS84_A_M / np.sqrt(1.0 - WGS84_E2 * sin_lat * sin_lat)  # prime-vertical radius
    x = (n + alt_m) * cos_lat * np.cos(lon)
    y = (n + alt_m) * cos_lat * np.sin(lon)
    z = (n * (1.0 - WGS84_E2) + alt_m) * sin_lat
    return x, y, z


def enu_from_geodetic(
    lat_deg: np.ndarray,
    lon_deg: np.ndarray,
    alt_m: np.ndarray,
    origin: tuple[float, float, float],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """East, north, up (m), (N,) each, of WGS-84 points about origin (lat_deg, lon_deg, alt_m)."""
    x, y, z = ecef_from_geodetic(lat_deg, lon_deg, alt_m)
    x0, y0, z0 = (float(c[0]) for c in ecef_from_geodetic(*(np.array([v]) for v in origin)))
    dx, dy, dz = x - x0, y - y0, z - z0
    lat0, lon0 = np.radians(origin[0]), np.radians(origin[1])
    sl, cl, so, co = np.sin(lat0), np.cos(lat0), np.sin(lon0), np.cos(lon0)
    east = -so * dx + co * dy
    north = -sl * co * dx - sl * so * dy + cl * dz
    up = cl * co * dx + cl * so * dy + sl * dz
    return east, north, up


def from_topic(data: TopicData) -> PoseReference:
    """The planar reference of one read topic (`REFERENCE_TYPES`); UsageError otherwise."""
    msgtype = ros2_type(data.msgtype)
    t = data.stamp_ns.astype(np.int64)
    order = np.argsort(t, kind="stable")
    t = t[order]
    if msgtype in POSE_PREFIX:
        p = POSE_PREFIX[msgtype]
        c = data.column
        x, y = c(p + "position.x")[order], c(p + "position.y")[order]
        yaw = yaw_from_quat_xyzw(*(c(p + f"orientation.{a}")[order] for a in "xyzw"))
        keep = np.isfinite(x) & np.isfinite(y) & np.isfinite(yaw)
        traj = Planar(t_ns=t[keep], x_m=x[keep], y_m=y[keep], yaw_rad=np.unwrap(yaw[keep]))
        return _checked(data, msgtype, traj, True, int((~keep).sum()), None)
    if msgtype == NAVSATFIX_TYPE:
        lat = data.column("latitude")[order]
        lon = data.column("longitude")[order]
        alt = data.column("altitude")[order]
        status = data.columns.get("status.status", np.zeros(len(t)))[order]
        keep = np.isfinite(lat) & np.isfinite(lon) & np.isfinite(alt) & (status >= 0)
        if not keep.any():
            raise UsageError(
                f"Reference topic {data.topic} ({msgtype}) has no usable fix (every message "
                "has status NO_FIX or non-finite coordinates); choose another --reference."
            )
        origin = (float(lat[keep][0]), float(lon[keep][0]), float(alt[keep][0]))
        east, north, _ = enu_from_geodetic(lat[keep], lon[keep], alt[keep], origin)
        nan = np.full(int(keep.sum()), np.nan)
        traj = Planar(t_ns=t[keep], x_m=east, y_m=north, yaw_rad=nan)
        return _checked(data, msgtype, traj, False, int((~keep).sum()), origin)
    raise UsageError(
        f"Reference topic {data.topic} is a {data.msgtype}, which holds no pose amr-tool can "
        f"read; --reference takes a topic of type {', '.join(REFERENCE_TYPES)}."
    )


def _checked(
    data: TopicData,
    msgtype: str,
    traj: Planar,
    has_yaw: bool,
    dropped: int,
    origin: tuple[float, float, float] | None,
) -> PoseReference:
    if len(traj) < 2:
        raise UsageError(
            f"Reference topic {data.topic} has {len(traj)} usable pose(s); trajectory metrics "
            "need at least two. Choose another --reference, or record it for longer."
        )
    return PoseReference(
        topic=data.topic,
        msgtype=msgtype,
        frame_id=data.frame_id,
        trajectory=traj,
        has_yaw=has_yaw,
        dropped=dropped,
        origin_lla=origin,
    )


def reference_trajectory(log: Log, topic: str) -> PoseReference:
    """The planar reference of `topic` in a read log (read it with that topic).

    Raises UsageError naming the log's pose topics when `topic` is absent or not a pose type.
    """
    data = log.get(topic)
    if data is None:
        raise UsageError(missing_reference_message(topic, log.topic_types))
    return from_topic(data)


def missing_reference_message(topic: str, topic_types: dict[str, str]) -> str:
    """The error for a --reference topic the log lacks, naming the topics it could be."""
    usable = sorted(t for t, k in topic_types.items() if ros2_type(k) in REFERENCE_TYPES)
    hint = (
        f"its pose topics are {', '.join(usable)}"
        if usable
        else "it has no topic of a pose type (" + ", ".join(REFERENCE_TYPES) + ")"
    )
    return f"The log has no topic {topic} to use as --reference; {hint}. Give one of those."


def at_reference(estimate: Planar, reference: Planar) -> Associated:
    """The estimate interpolated at the reference stamps inside the estimate's span.

    estimate : yaw may be wrapped (it is unwrapped before interpolating). Returns est, ref
    (M, 3) at the M reference stamps inside; `outside` counts the reference stamps left out.
    """
    te = estimate.t_ns
    inside = (reference.t_ns >= te[0]) & (reference.t_ns <= te[-1])
    t = reference.t_ns[inside]
    q = (t - te[0]).astype(np.float64)
    tt = (te - te[0]).astype(np.float64)
    est = np.column_stack(
        [
            np.interp(q, tt, estimate.x_m),
            np.interp(q, tt, estimate.y_m),
            np.interp(q, tt, np.unwrap(estimate.yaw_rad)),
        ]
    )
    ref = np.column_stack([reference.x_m[inside], reference.y_m[inside], reference.yaw_rad[inside]])
    return Associated(t_ns=t, est=est, ref=ref, outside=int((~inside).sum()))


_YAW_KEYS = ("rmse_yaw_rad", "max_yaw_rad")


def compare_at_reference(
    estimates: dict[str, pd.DataFrame],
    reference: PoseReference,
    *,
    alignments: Sequence[str] = ("origin", "se2"),
    delta_m: float = 1.0,
) -> dict[str, Any]:
    """ATE under each alignment and RPE (`metrics.relative_pose_error`) of each named estimate
    against a pose reference, the estimate interpolated at the reference stamps (`at_reference`).

    estimates : name -> DataFrame with t_ns, x_m, y_m, yaw_rad. Without a reference heading
    (NavSatFix) the yaw figures, the origin alignment and the RPE are left out, saying why.
    """
    out: dict[str, Any] = {}
    for name, df in estimates.items():
        assoc = at_reference(Planar.from_frame(df), reference.trajectory)
        entry: dict[str, Any] = {"outside_estimate_span": assoc.outside}
        if len(assoc.t_ns) < 2:
            out[name] = {**entry, "samples": len(assoc.t_ns)}
            continue
        ate: dict[str, Any] = {}
        for a in alignments:
            if a == "origin" and not reference.has_yaw:
                ate[a] = {"alignment": a, "skipped": _NO_HEADING}
                continue
            ate[a] = metrics.absolute_error(assoc, a)
            if not reference.has_yaw:
                for key in _YAW_KEYS:
                    ate[a].pop(key)
        entry["ate"] = ate
        if reference.has_yaw:
            entry["rpe"] = metrics.relative_pose_error(assoc, delta_m)
        else:
            entry["rpe"] = {"delta_m": delta_m, "skipped": _NO_HEADING}
        out[name] = entry
    return out


_NO_HEADING = "the reference has no heading (NavSatFix): use the se2 alignment"

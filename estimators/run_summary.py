"""A log's run summary: duration, distance, controller tracking error, caster flips.

What `check` (as the ``run`` namespace) and the `batch` fleet table report per log beside the
estimators' metrics. Functions over `AnalysisInputs`, no I/O.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from amr_tool.datasets.frames import rotate_into_heading, yaw_from_quat_xyzw
from amr_tool.datasets.logdata import TopicData
from amr_tool.estimators.base import AnalysisInputs

# A swing of a caster's swivel angle this large (unwrapped max - min) counts as a flip: a
# trailing caster turning round when the robot reverses swings about 180 deg; steady turns
# in the reference scenarios stay under 120 deg.
FLIP_SWING_RAD = np.deg2rad(150.0)


def _yaw(odom: TopicData) -> np.ndarray:
    return yaw_from_quat_xyzw(*(odom.column(f"pose.pose.orientation.{a}") for a in "xyzw"))


def _path_length_m(odom: TopicData) -> float:
    xy = np.column_stack([odom.column("pose.pose.position.x"), odom.column("pose.pose.position.y")])
    return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()) if len(xy) > 1 else 0.0


def tracking_errors(reference: TopicData, pose: TopicData) -> dict[str, Any] | None:
    """Controller tracking error of `pose` (Odometry) against `reference` (Odometry).

    The pose is interpolated onto the reference stamps inside its span; errors are resolved in
    the reference's heading frame: x along track, y across, yaw wrapped to (-pi, pi].
    """
    t_ref = reference.stamp_ns
    t_pose = pose.stamp_ns
    if len(t_ref) < 2 or len(t_pose) < 2:
        return None
    keep = (t_ref >= t_pose[0]) & (t_ref <= t_pose[-1])
    if not keep.any():
        return None
    t = (t_ref[keep] - t_pose[0]).astype(np.float64)
    tp = (t_pose - t_pose[0]).astype(np.float64)
    px = np.interp(t, tp, pose.column("pose.pose.position.x"))
    py = np.interp(t, tp, pose.column("pose.pose.position.y"))
    pyaw = np.interp(t, tp, np.unwrap(_yaw(pose)))
    rx = reference.column("pose.pose.position.x")[keep]
    ry = reference.column("pose.pose.position.y")[keep]
    ryaw = _yaw(reference)[keep]
    dx, dy = px - rx, py - ry
    along, across = rotate_into_heading(ryaw, dx, dy)
    dyaw = np.angle(np.exp(1j * (pyaw - ryaw)))
    dist = np.hypot(dx, dy)
    return {
        "samples": int(keep.sum()),
        "rmse_m": float(np.sqrt(np.mean(dist**2))),
        "max_m": float(dist.max()),
        "rmse_x_m": float(np.sqrt(np.mean(along**2))),
        "rmse_y_m": float(np.sqrt(np.mean(across**2))),
        "rmse_yaw_rad": float(np.sqrt(np.mean(dyaw**2))),
    }


def caster_swings_rad(true_casters: TopicData) -> np.ndarray:
    """Per caster, max - min of the unwrapped swivel angle over the log, (n_casters,)."""
    psi = np.unwrap(np.asarray(true_casters.column("position"), dtype=float), axis=0)
    return np.asarray(np.nanmax(psi, axis=0) - np.nanmin(psi, axis=0))


def run_summary(inputs: AnalysisInputs) -> dict[str, Any]:
    """duration_s (span of the sensor topics), distance_m and where it came from, the
    tracking error (true pose, else the robot's odometry, against /controller/reference), and
    caster swings and flips (from the true swivel angles). Absent inputs give None."""
    spans = [
        (int(d.stamp_ns[0]), int(d.stamp_ns[-1]))
        for d in (inputs.joint_states, inputs.imu, inputs.true_odom)
        if d is not None and len(d) > 0
    ]
    duration = (max(b for _, b in spans) - min(a for a, _ in spans)) * 1e-9 if spans else None
    distance: float | None = None
    source: str | None = None
    pose = inputs.true_odom if inputs.true_odom is not None else inputs.wheel_odom
    if pose is not None:
        distance = _path_length_m(pose)
        source = "ground_truth" if pose is inputs.true_odom else "odom"
    elif inputs.joint_states is not None and inputs.robot is not None:
        js = inputs.joint_states
        radius = inputs.robot.geometry.drive_wheel_radius_m
        travel = np.abs(np.diff(np.asarray(js.column("position"), dtype=float), axis=0))
        distance = float(radius * travel.mean(axis=1).sum()) if len(travel) else 0.0
        source = "encoders"
    tracking = None
    if inputs.reference is not None and pose is not None:
        tracking = tracking_errors(inputs.reference, pose)
    summary: dict[str, Any] = {
        "duration_s": duration,
        "distance_m": distance,
        "distance_from": source,
        "tracking": tracking,
        "tracking_from": (
            None if tracking is None else ("ground_truth" if pose is inputs.true_odom else "odom")
        ),
    }
    if inputs.true_casters is not None and len(inputs.true_casters) > 1:
        swings = caster_swings_rad(inputs.true_casters)
        summary["caster_swing_max_rad"] = float(np.nanmax(swings))
        summary["caster_flips"] = int(np.count_nonzero(swings >= FLIP_SWING_RAD))
    else:
        summary["caster_swing_max_rad"] = None
        summary["caster_flips"] = None
    return summary

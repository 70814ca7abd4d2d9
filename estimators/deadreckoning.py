"""Wheel-only dead reckoning: the baseline the EKF is compared with.

Encoder increments come from differencing the drive-wheel joint positions; the pose is
integrated with the midpoint heading, vectorised over the whole log. An odometry twist
(`nav_msgs/Odometry`) can be integrated the same way when a log has no encoders.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from amr_tool.datasets import topics
from amr_tool.datasets.frames import wrap_rad
from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.robot import Wheel
from amr_tool.errors import UsageError


def _find_joint(names: tuple[str, ...], preferred: str | None, canonical: str, side: str) -> str:
    if preferred is not None:
        if preferred not in names:
            raise UsageError(
                f"Joint '{preferred}' is not in the JointState names {list(names)}; "
                "set the EKF right_joint/left_joint options to names the log has."
            )
        return preferred
    if canonical in names:
        return canonical
    candidates = [n for n in names if side in n.lower() and "wheel" in n.lower()]
    if len(candidates) != 1:
        raise UsageError(
            f"Cannot tell the {side} drive wheel among the JointState names {list(names)}; "
            f"name it '{canonical}' or set the EKF {side}_joint option."
        )
    return candidates[0]


@dataclass(frozen=True, slots=True, kw_only=True)
class WheelIncrements:
    """Encoder increments per interval: t0_ns, t1_ns (M,); dtheta_right/left_rad (M,)."""

    t0_ns: np.ndarray
    t1_ns: np.ndarray
    dtheta_right_rad: np.ndarray
    dtheta_left_rad: np.ndarray
    dropped: int


def wheel_increments(
    joint_states: TopicData, *, right_joint: str | None = None, left_joint: str | None = None
) -> WheelIncrements:
    """Difference the drive-wheel joint positions over each interval (stamp order).

    Samples with a non-finite position or a stamp not after the previous one are dropped and
    counted.
    """
    names = joint_states.names
    right = _find_joint(names, right_joint, topics.drive_joint(Wheel.RIGHT_DRIVE), "right")
    left = _find_joint(names, left_joint, topics.drive_joint(Wheel.LEFT_DRIVE), "left")
    t = joint_states.stamp_ns.astype(np.int64)
    order = np.argsort(t, kind="stable")
    t = t[order]
    th_r = joint_states.joint("position", right)[order]
    th_l = joint_states.joint("position", left)[order]
    keep = np.isfinite(th_r) & np.isfinite(th_l)
    keep[1:] &= np.diff(t) > 0
    dropped = int((~keep).sum())
    t, th_r, th_l = t[keep], th_r[keep], th_l[keep]
    return WheelIncrements(
        t0_ns=t[:-1],
        t1_ns=t[1:],
        dtheta_right_rad=np.diff(th_r),
        dtheta_left_rad=np.diff(th_l),
        dropped=dropped,
    )


def dead_reckoning(inc: WheelIncrements, radius_m: float, half_track_m: float) -> pd.DataFrame:
    """Wheel-only odometry from encoder increments (midpoint heading), vectorised.

    Returns t_ns (int64), x_m, y_m, yaw_rad (wrapped), v_mps, omega_radps, starting at the
    first sample's stamp at the origin.
    """
    ds = radius_m * (inc.dtheta_right_rad + inc.dtheta_left_rad) / 2.0
    dyaw = radius_m * (inc.dtheta_right_rad - inc.dtheta_left_rad) / (2.0 * half_track_m)
    yaw = np.concatenate([[0.0], np.cumsum(dyaw)])
    heading = yaw[:-1] + 0.5 * dyaw
    x = np.concatenate([[0.0], np.cumsum(ds * np.cos(heading))])
    y = np.concatenate([[0.0], np.cumsum(ds * np.sin(heading))])
    dt = (inc.t1_ns - inc.t0_ns) * 1e-9
    v = np.concatenate([[0.0], ds / dt])
    w = np.concatenate([[0.0], dyaw / dt])
    t = np.concatenate([inc.t0_ns[:1], inc.t1_ns])
    return pd.DataFrame(
        {"t_ns": t, "x_m": x, "y_m": y, "yaw_rad": wrap_rad(yaw), "v_mps": v, "omega_radps": w}
    )


def twist_dead_reckoning(odom: TopicData) -> pd.DataFrame:
    """Integrate an odometry twist (trapezoid on v and omega); columns as `dead_reckoning`."""
    t = odom.stamp_ns.astype(np.int64)
    order = np.argsort(t, kind="stable")
    t = t[order]
    v = odom.column("twist.twist.linear.x")[order]
    w = odom.column("twist.twist.angular.z")[order]
    dt = np.diff(t) * 1e-9
    dyaw = 0.5 * (w[1:] + w[:-1]) * dt
    ds = 0.5 * (v[1:] + v[:-1]) * dt
    inc = WheelIncrements(
        t0_ns=t[:-1], t1_ns=t[1:], dtheta_right_rad=ds + dyaw, dtheta_left_rad=ds - dyaw, dropped=0
    )
    df = dead_reckoning(inc, 1.0, 1.0)
    df["v_mps"], df["omega_radps"] = v, w
    return df

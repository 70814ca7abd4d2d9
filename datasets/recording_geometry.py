"""The plain geometry a recording draws: the wheels' ground contacts, the support polygon
(their convex hull, casters trailing), the confidence ellipses of a 2D Gaussian, and the extent
of the trajectories (the floor and the top-down view are sized from it).

Contacts, polygon and ellipses are in base_link (x forward, y left), trajectories in the map
frame; metres. No rerun here (docs/VIEWER.md, "Code").
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd

from amr_tool.datasets.robot import WHEELS, Robot, mount_position_m


def _convex_hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull of (N, 2) points (Andrew's monotone chain), closed."""
    pts = sorted(map(tuple, np.asarray(points, dtype=float)))

    def half(seq: list[tuple[float, float]]) -> list[tuple[float, float]]:
        out: list[tuple[float, float]] = []
        for p in seq:
            while (
                len(out) >= 2
                and (
                    (out[-1][0] - out[-2][0]) * (p[1] - out[-2][1])
                    - (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0])
                )
                <= 0
            ):
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(pts[::-1])
    hull = lower[:-1] + upper[:-1]
    return np.array([*hull, hull[0]])


def contact_points_m(robot: Robot) -> np.ndarray:
    """Wheel ground-contact points in base_link (x, y), casters trailing, shape (6, 2)."""
    pts = _mount_xy(robot)
    for i, wheel in enumerate(WHEELS):
        if wheel.is_caster:
            pts[i, 0] -= robot.geometry.caster_trail_m
    return pts


def _mount_xy(robot: Robot) -> np.ndarray:
    return np.stack([mount_position_m(robot, w)[:2] for w in WHEELS])


def support_polygon_m(robot: Robot) -> np.ndarray:
    """Closed convex hull of `contact_points_m`, counter-clockwise, shape (M + 1, 2)."""
    return _convex_hull(contact_points_m(robot))


def confidence_scale(confidence: float) -> float:
    """Mahalanobis radius of a 2D Gaussian's `confidence` ellipse: sqrt(-2 ln(1 - p))."""
    return float(np.sqrt(-2.0 * np.log1p(-confidence)))


def covariance_ellipses(
    cov_xx: np.ndarray, cov_xy: np.ndarray, cov_yy: np.ndarray, scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """Half axes (N, 2) and orientation angle (N,) of the ellipses x^T P^-1 x = scale^2.

    The first half axis lies along the angle, measured from x towards y.
    """
    cov = np.stack([np.stack([cov_xx, cov_xy], -1), np.stack([cov_xy, cov_yy], -1)], -2)
    eigval, eigvec = np.linalg.eigh(cov)  # ascending
    half = scale * np.sqrt(np.clip(eigval[:, ::-1], 0.0, None))
    major = eigvec[:, :, 1]
    return half, np.arctan2(major[:, 1], major[:, 0])


def trajectory_bounds_m(trajectories: Mapping[str, pd.DataFrame]) -> tuple[np.ndarray, np.ndarray]:
    """Corners (min, max), each (2,), of the box around every finite (x_m, y_m) of the
    trajectories and the origin (so an empty recording still has a box)."""
    xy = [df[["x_m", "y_m"]].to_numpy(dtype=float) for df in trajectories.values() if len(df)]
    pts = np.concatenate([*xy, np.zeros((1, 2))])
    pts = pts[np.isfinite(pts).all(axis=1)]
    return pts.min(axis=0), pts.max(axis=0)

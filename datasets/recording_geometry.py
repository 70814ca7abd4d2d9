"""The plain geometry a recording draws: the wheels' ground contacts, the support polygon
(their convex hull, casters trailing), the confidence ellipses of a 2D Gaussian, and the extent
of the trajectories (the floor and the top-down view are sized from it); and the plain body
(`PlainBody`) drawn for a robot without a six-mount description, from its URDF or as a box on
two wheels.

Contacts, polygon and ellipses are in base_link (x forward, y left), trajectories in the map
frame; metres. No rerun here (docs/VIEWER.md, "Code").
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd

from amr_tool.datasets.robot import WHEELS, Robot, mount_position_m
from amr_tool.datasets.urdf_robot import UrdfRobot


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


@dataclass(frozen=True, slots=True, kw_only=True)
class BodyShape:
    """One solid of a plain body in base_link: kind "box" (size_m = full extents),
    "cylinder" (radius, length, 0; axis along its z) or "sphere" (radius, 0, 0); position_m
    (3,), quat_xyzw (4,)."""

    kind: str
    size_m: tuple[float, float, float]
    position_m: tuple[float, float, float]
    quat_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True, slots=True, kw_only=True)
class PlainBody:
    """A robot drawn without a six-mount description (a URDF robot, or only its wheel radius
    and track known): its solids and two drive wheels, in base_link.

    name : shown in the recording. shapes : the chassis solids. right_wheel_m, left_wheel_m :
    the wheel centres (3,). wheel_radius_m, wheel_width_m : the wheels' cylinder. Derived:
    axle_height_m, the height of base_link's origin above the floor.
    """

    name: str
    shapes: tuple[BodyShape, ...]
    right_wheel_m: tuple[float, float, float]
    left_wheel_m: tuple[float, float, float]
    wheel_radius_m: float
    wheel_width_m: float

    @property
    def axle_height_m(self) -> float:
        """base_link's origin above the floor: the wheel radius less the wheels' mean z."""
        return self.wheel_radius_m - 0.5 * (self.right_wheel_m[2] + self.left_wheel_m[2])


def plain_body(
    wheel_radius_m: float, wheel_separation_m: float, *, name: str = "robot"
) -> PlainBody:
    """A box on two wheels: the box as long as the wheels are apart, 0.8 of that wide (inside
    the wheels), as tall as a wheel's diameter, centred over the axle."""
    r, s = float(wheel_radius_m), float(wheel_separation_m)
    width = 0.8 * s - 0.25 * r
    box = BodyShape(kind="box", size_m=(s, max(width, 0.2 * s), 2.0 * r), position_m=(0, 0, r / 2))
    return PlainBody(
        name=name,
        shapes=(box,),
        right_wheel_m=(0.0, -s / 2, 0.0),
        left_wheel_m=(0.0, s / 2, 0.0),
        wheel_radius_m=r,
        wheel_width_m=max(0.2 * r, 0.01),
    )


def body_from_urdf(urdf: UrdfRobot) -> PlainBody:
    """A URDF robot's visual boxes, cylinders and spheres (not its wheels' own, nor meshes:
    the wheels are drawn as spinning cylinders); a plain box when it has none."""
    wheels = {urdf.right.link, urdf.left.link}
    shapes = tuple(
        BodyShape(kind=v.kind, size_m=v.size_m, position_m=v.position_m, quat_xyzw=v.quat_xyzw)
        for v in urdf.visuals
        if v.link not in wheels
    )
    plain = plain_body(urdf.wheel_radius_m, urdf.wheel_separation_m, name=urdf.name or "robot")
    return PlainBody(
        name=plain.name,
        shapes=shapes or plain.shapes,
        right_wheel_m=urdf.right.position_m,
        left_wheel_m=urdf.left.position_m,
        wheel_radius_m=urdf.wheel_radius_m,
        wheel_width_m=plain.wheel_width_m,
    )

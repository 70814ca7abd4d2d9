"""Frames: quaternions, yaw, angle wrapping and planar (SE(2)) transforms.

Quaternions are in (x, y, z, w) order and say so in their names. Yaw is the rotation about z
(the ZYX convention), counter-clockwise positive. A planar transform `<to>_from_<from>` is a
pair (yaw_rad, t_m): a point p of frame <from> is R(yaw) p + t in frame <to>.

These are the definitions: the compiled kernels that need one of them inline (numba cannot
call a numpy-level function) write the same operations in the same order and say so.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import ArrayLike

# Below this many elements `wrap_rad` calls np.mod itself; above, one compiled loop.
_WRAP_COMPILED_FROM = 1 << 15


def yaw_from_quat_xyzw(x: ArrayLike, y: ArrayLike, z: ArrayLike, w: ArrayLike) -> np.ndarray:
    """Yaw of quaternions (x, y, z, w), radians in [-pi, pi]; arrays of one shape or scalars.

    numpy's arctan2, not libm's `math.atan2`: the two round differently in the last bit for
    some inputs, and the simulator logs yaw computed this way.
    """
    qx, qy, qz, qw = (np.asarray(c) for c in (x, y, z, w))
    return np.asarray(np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz)))


def quat_xyzw_from_yaw(yaw_rad: np.ndarray) -> np.ndarray:
    """Quaternions (N, 4) xyzw of rotations about z by yaw_rad (N,)."""
    q = np.zeros((yaw_rad.shape[0], 4))
    q[:, 2] = np.sin(yaw_rad / 2)
    q[:, 3] = np.cos(yaw_rad / 2)
    return q


def matrix_from_quat_xyzw(q_xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a unit quaternion (4,) in xyzw order."""
    x, y, z, w = q_xyzw
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def wrap_rad(angle_rad: ArrayLike) -> np.ndarray:
    """Angles wrapped into [-pi, pi): mod(a + pi, 2 pi) - pi, as float64."""
    a = np.asarray(angle_rad, dtype=float)
    if a.size < _WRAP_COMPILED_FROM:
        return np.asarray(np.mod(a + np.pi, 2.0 * np.pi) - np.pi)
    out = np.empty(a.shape)
    _wrap_into(np.ascontiguousarray(a).reshape(-1), out.reshape(-1))
    return out


@numba.njit(cache=True, nogil=True)
def _wrap_into(angle_rad: np.ndarray, out: np.ndarray) -> None:
    # numba's np.mod takes numpy's steps (fmod, then the sign fix-up): the same values as
    # the numpy branch (tests/datasets/test_frames.py), in one pass over long arrays
    for i in range(angle_rad.size):
        out[i] = np.mod(angle_rad[i] + np.pi, 2.0 * np.pi) - np.pi


def apply_se2(xyyaw: np.ndarray, yaw_rad: float, t_m: np.ndarray) -> np.ndarray:
    """Poses (N, 3) of x_m, y_m, yaw_rad moved by the transform (yaw_rad, t_m (2,))."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    out = np.empty_like(xyyaw)
    out[:, 0] = c * xyyaw[:, 0] - s * xyyaw[:, 1] + t_m[0]
    out[:, 1] = s * xyyaw[:, 0] + c * xyyaw[:, 1] + t_m[1]
    out[:, 2] = xyyaw[:, 2] + yaw_rad
    return out


def se2_onto(pose: np.ndarray, onto: np.ndarray) -> tuple[float, np.ndarray]:
    """The transform (yaw_rad, t_m (2,)) that moves the pose (3,) onto the pose `onto` (3,).

    Both poses x_m, y_m, yaw_rad in their own frames: the result is `onto`'s frame from
    `pose`'s frame, the one under which the two poses coincide.
    """
    yaw = float(onto[2] - pose[2])
    c, s = np.cos(yaw), np.sin(yaw)
    return yaw, onto[:2] - np.array([c * pose[0] - s * pose[1], s * pose[0] + c * pose[1]])


def rotate_into_heading(
    yaw_rad: ArrayLike, dx: np.ndarray, dy: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Vectors (dx, dy) in world axes expressed in the axes of a frame at heading yaw_rad:
    R(yaw)^T (dx, dy), i.e. (along the heading, to its left). Shapes broadcast."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return c * dx + s * dy, -s * dx + c * dy


def quat_xyzw_multiply(a_xyzw: ArrayLike, b_xyzw: ArrayLike) -> np.ndarray:
    """Hamilton products a * b of quaternions (..., 4) xyzw (broadcast): the rotation b, then a."""
    a, b = np.asarray(a_xyzw, dtype=float), np.asarray(b_xyzw, dtype=float)
    ax, ay, az, aw = (a[..., i] for i in range(4))
    bx, by, bz, bw = (b[..., i] for i in range(4))
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quat_xyzw_conjugate(q_xyzw: ArrayLike) -> np.ndarray:
    """Conjugates (..., 4) xyzw: the inverse rotations of unit quaternions."""
    q = np.array(q_xyzw, dtype=float)
    q[..., :3] *= -1.0
    return q


def quat_xyzw_from_rpy(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """The unit quaternion (4,) xyzw of fixed-axis roll about x, then pitch about y, then yaw
    about z (R = Rz(yaw) Ry(pitch) Rx(roll), as URDF's rpy and tf2's setRPY)."""
    cr, sr = np.cos(roll_rad / 2), np.sin(roll_rad / 2)
    cp, sp = np.cos(pitch_rad / 2), np.sin(pitch_rad / 2)
    cy, sy = np.cos(yaw_rad / 2), np.sin(yaw_rad / 2)
    return np.array(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ]
    )


def rpy_from_quat_xyzw(q_xyzw: ArrayLike) -> np.ndarray:
    """(roll, pitch, yaw) rad (3,) of a unit quaternion (4,) xyzw, the inverse of
    `quat_xyzw_from_rpy` (pitch in [-pi/2, pi/2])."""
    x, y, z, w = (float(c) for c in np.asarray(q_xyzw, dtype=float))
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.array([roll, pitch, yaw])

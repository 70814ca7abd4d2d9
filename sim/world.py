"""The pybullet world: the only module that imports pybullet.

One `World` is one `BulletClient` in DIRECT mode, so several worlds run in one process. The time
step is fixed (default 1 ms) and the world only advances when `step` is called: no real-time
mode. Joints and links are found by name when the URDF is loaded.

Everything leaving this module is a numpy array or a small NamedTuple, in SI units, with
vectors in base_link axes unless the name says `world`.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
import tempfile
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from itertools import chain
from operator import itemgetter
from typing import Any, NamedTuple, cast

import numba
import numpy as np
from numba.extending import intrinsic

from amr_tool.datasets.frames import matrix_from_quat_xyzw
from amr_tool.datasets.robot import (
    CASTERS,
    DRIVE_WHEELS,
    GRAVITY_MPS2,
    WHEELS,
    Robot,
    mount_positions_m,
)
from amr_tool.datasets.topics import caster_wheel_joint, drive_joint, swivel_joint
from amr_tool.sim.urdf import caster_wheel_link, drive_link, robot_urdf


@contextlib.contextmanager
def _c_output_to_devnull() -> Iterator[None]:
    """Point file descriptors 1 and 2 at /dev/null: pybullet's C code prints banners
    ("pybullet build time" on stderr at import, "argv[0]=" on stdout at connect) that are
    not the command's output."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            os.dup2(null.fileno(), 2)
            yield
            ctypes.CDLL(None).fflush(None)
    finally:
        for fd, copy in zip((1, 2), saved, strict=True):
            os.dup2(copy, fd)
            os.close(copy)


with _c_output_to_devnull():
    import pybullet
    from pybullet_utils import bullet_client


@dataclass(frozen=True, slots=True, kw_only=True)
class WorldConfig:
    """Engine settings that are not properties of the robot.

    time_step_s : the fixed physics step.
    solver_iterations : pybullet's constraint-solver iterations per step.
    start_xy_yaw : initial base_link pose in the map (x_m, y_m, yaw_rad).
    start_swivel_rad : initial caster swivel angles, `CASTERS` order; 0 is trailing.
    """

    time_step_s: float = 1e-3
    solver_iterations: int = 50
    start_xy_yaw: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_swivel_rad: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not 0 < self.time_step_s <= 0.01:
            raise ValueError(f"time_step_s must be in (0, 0.01] s, got {self.time_step_s}")


class BaseState(NamedTuple):
    """Ground-truth motion of the base_link origin o' (not of pybullet's CoM frame).

    position_m : (3,) in map.  quat_xyzw : (4,) map_from_base.
    linear_velocity_mps, angular_velocity_radps : (3,) in base_link axes (the ROS twist).
    linear_velocity_world_mps, angular_velocity_world_radps : (3,) the same in map axes.
    """

    position_m: np.ndarray
    quat_xyzw: np.ndarray
    linear_velocity_mps: np.ndarray
    angular_velocity_radps: np.ndarray
    linear_velocity_world_mps: np.ndarray
    angular_velocity_world_radps: np.ndarray

    @property
    def map_from_base(self) -> np.ndarray:
        """Rotation matrix (3, 3)."""
        return matrix_from_quat_xyzw(self.quat_xyzw)


class JointReadout(NamedTuple):
    """Joint angles and rates. drive_* : (2,) [right, left]; swivel_* : (4,) `CASTERS` order."""

    drive_position_rad: np.ndarray
    drive_velocity_radps: np.ndarray
    swivel_rad: np.ndarray
    swivel_velocity_radps: np.ndarray


class MountWrenches(NamedTuple):
    """What each wheel assembly applies to the chassis, at its mount point, base_link axes.

    force_n, torque_nm : (6, 3), rows in `Wheel` order. At rest the z forces sum to +g times
    the mass the wheels carry (chassis and payload).
    """

    force_n: np.ndarray
    torque_nm: np.ndarray


class Contacts(NamedTuple):
    """True ground contact on each wheel, base_link axes, rows in `Wheel` order.

    force_n : (6, 3) force of the floor on the wheel.
    point_m : (6, 3) force-weighted contact point in base_link (NaN without contact).
    n_points : (6,) number of contact points.
    """

    force_n: np.ndarray
    point_m: np.ndarray
    n_points: np.ndarray


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (..., 3) arrays: np.cross's formula term for term (so the
    same bits) without its axis handling (about 50 us a call)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def _point_forces(points: list[tuple]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # type: ignore[type-arg]
    """Contact points of `getContactPoints` -> position on the floor (n, 3), total force of
    the floor on the robot (n, 3), normal force (n,); map axes."""
    # Each point: position on the floor (6), normal on B towards the robot (7), normal
    # force (9), two friction forces (10, 12) along their directions (11, 13).
    data = np.array([(*pt[6], *pt[7], pt[9], pt[10], *pt[11], pt[12], *pt[13]) for pt in points])
    p, normal, fn = data[:, 0:3], data[:, 3:6], data[:, 6]
    f = fn[:, None] * normal + data[:, 7:8] * data[:, 8:11] + data[:, 11:12] * data[:, 12:15]
    return p, f, fn


# One row per contact point of `getContactPoints`: link (3), position on the floor (6), normal
# towards the robot (7), normal force (9), two friction forces (10, 12) along their directions
# (11, 13); as columns: link 0, p 1:4, normal 4:7, fn 7, f1 8, d1 9:12, f2 12, d2 13:16.
_POINT_COLUMNS = 16


def _point_rows(steps: Iterable[tuple[tuple[Any, ...], ...]], n_points: int) -> np.ndarray:
    """The contact points of several steps' `getContactPoints` as one (n_points, 16) array."""
    return np.fromiter(  # ~40 us less than np.array of the row tuples
        chain.from_iterable(
            (pt[3], *pt[6], *pt[7], pt[9], pt[10], *pt[11], pt[12], *pt[13])
            for points in steps
            for pt in points
        ),
        dtype=np.float64,
        count=_POINT_COLUMNS * n_points,
    ).reshape(n_points, _POINT_COLUMNS)


# The kernels below do in one compiled pass what numpy did in many small calls (in the loop
# each costs about 4 us: pybullet's step leaves the caches cold), with the same operations in
# the same order, so the results are the same bits: elementwise IEEE arithmetic without
# fast-math, sums in point order as np.add.at, and the 3-term contractions in the order this
# numpy and its OpenBLAS evaluate them (measured exactly against rational arithmetic;
# tests/sim/test_world_kernels.py checks each against numpy): `R @ v` and stacked `R_k @ v`
# as fma(r2, v2, fma(r0, v0, r1 v1)); `R.T @ v`, `M @ R` and `M @ R.T` as a fused
# multiply-add chain over j = 0, 1, 2; einsum "nji,nj" as (p0 + p1) + p2, "nij,nj" and
# "kij,mj" as (p0 + p2) + p1.


@intrinsic
def _fma_intrinsic(typingctx: Any, a: Any, b: Any, c: Any) -> Any:  # pragma: no cover
    sig = numba.types.float64(numba.types.float64, numba.types.float64, numba.types.float64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        return builder.fma(*args)

    return sig, codegen


# a * b + c rounded once (LLVM's llvm.fma), as OpenBLAS's kernels compute it; compiled code only
_fma = cast(Callable[[float, float, float], float], _fma_intrinsic)


@numba.njit(nogil=True, cache=True)
def _rotation(
    x: float, y: float, z: float, w: float
) -> tuple[float, float, float, float, float, float, float, float, float]:  # pragma: no cover
    """`datasets.frames.matrix_from_quat_xyzw` as nine scalars, row-major: the same
    operations in the same order."""
    return (
        1 - 2 * (y * y + z * z),
        2 * (x * y - z * w),
        2 * (x * z + y * w),
        2 * (x * y + z * w),
        1 - 2 * (x * x + z * z),
        2 * (y * z - x * w),
        2 * (x * z - y * w),
        2 * (y * z + x * w),
        1 - 2 * (x * x + y * y),
    )


@numba.njit(nogil=True, cache=True)
def _base_state_kernel(  # pragma: no cover - compiled
    raw: np.ndarray, offset_m: np.ndarray, out: np.ndarray
) -> None:
    """o''s state from the base's CoM state raw = [com, quat_xyzw, v_com, w] (13,) (map) and
    the inertial offset (3,) (base axes). out (21,): map_from_base (9, row-major), position,
    linear velocity in map, linear and angular velocity in base_link axes."""
    r = _rotation(raw[3], raw[4], raw[5], raw[6])
    for i in range(9):
        out[i] = r[i]
    o = np.empty(3)  # offset in map: R @ offset
    for i in range(3):
        o[i] = _fma(
            r[3 * i + 2], offset_m[2], _fma(r[3 * i], offset_m[0], r[3 * i + 1] * offset_m[1])
        )
    wx, wy, wz = raw[10], raw[11], raw[12]
    out[9] = raw[0] - o[0]
    out[10] = raw[1] - o[1]
    out[11] = raw[2] - o[2]
    vx = raw[7] - (wy * o[2] - wz * o[1])
    vy = raw[8] - (wz * o[0] - wx * o[2])
    vz = raw[9] - (wx * o[1] - wy * o[0])
    out[12], out[13], out[14] = vx, vy, vz
    for i in range(3):  # R.T @ v, R.T @ w
        out[15 + i] = _fma(r[6 + i], vz, _fma(r[3 + i], vy, r[i] * vx))
        out[18 + i] = _fma(r[6 + i], wz, _fma(r[3 + i], wy, r[i] * wx))


@numba.njit(nogil=True, cache=True)
def _point_velocity_kernel(  # pragma: no cover - compiled
    base: np.ndarray, point_m: np.ndarray, out: np.ndarray
) -> None:
    """Map-axes velocity (3,) of the base_link point `point_m` (3,): v + w x (R @ p), with
    the base state `base` (21,) of `_base_state_kernel` and w = raw[10:13] in `out`'s place."""
    r = np.empty(3)
    for i in range(3):
        r[i] = _fma(
            base[3 * i + 2], point_m[2], _fma(base[3 * i], point_m[0], base[3 * i + 1] * point_m[1])
        )
    wx, wy, wz = out[0], out[1], out[2]
    out[0] = base[12] + (wy * r[2] - wz * r[1])
    out[1] = base[13] + (wz * r[0] - wx * r[2])
    out[2] = base[14] + (wx * r[1] - wy * r[0])


@numba.njit(nogil=True, cache=True)
def _assembly_motion_kernel(  # pragma: no cover - compiled
    links: np.ndarray,
    index: np.ndarray,
    inertia: np.ndarray,
    mass: np.ndarray,
    base: np.ndarray,
    mount_pos_m: np.ndarray,
    com: np.ndarray,
    momentum: np.ndarray,
    spin: np.ndarray,
    mount: np.ndarray,
) -> None:
    """The assembly links `index` (L,) of the link states `links` (n, 13) (`_link_states`):
    CoM (L, 3), momentum m v (L, 3), angular momentum R I R^T w about the CoM (L, 3); and the
    mount points (6, 3) in map from the base state `base` (21,) (`_base_state_kernel`)."""
    for k in range(index.shape[0]):
        row = index[k]
        r = _rotation(links[row, 3], links[row, 4], links[row, 5], links[row, 6])
        wx, wy, wz = links[row, 10], links[row, 11], links[row, 12]
        t = np.empty(3)
        for i in range(3):  # I * (R^T w), einsum "nji,nj"
            t[i] = inertia[k, i] * ((r[i] * wx + r[3 + i] * wy) + r[6 + i] * wz)
        for i in range(3):  # einsum "nij,nj"
            spin[k, i] = (r[3 * i] * t[0] + r[3 * i + 2] * t[2]) + r[3 * i + 1] * t[1]
            com[k, i] = links[row, i]
            momentum[k, i] = mass[k] * links[row, 7 + i]
    for m in range(6):  # position + mount_pos @ R.T
        for i in range(3):
            mount[m, i] = base[9 + i] + _fma(
                mount_pos_m[m, 2],
                base[3 * i + 2],
                _fma(mount_pos_m[m, 1], base[3 * i + 1], mount_pos_m[m, 0] * base[3 * i]),
            )


@numba.njit(nogil=True, cache=True)
def _window_sums_kernel(  # pragma: no cover - compiled
    data: np.ndarray,
    counts: np.ndarray,
    poses: np.ndarray,
    offset_m: np.ndarray,
    mount_pos_m: np.ndarray,
    row_of_link: np.ndarray,
    force: np.ndarray,
    moment: np.ndarray,
) -> None:
    """Add each wheel's contact force (6, 3) and its moment about the step's mount point
    (6, 3) over the window's points `data` (n, 16), `counts[s]` of them from step s, taken
    with the base's CoM pose `poses[s]` = [com, quat_xyzw] (7,); map axes."""
    i = 0
    mounts = np.empty((counts.shape[0], 6, 3))
    for step in range(counts.shape[0]):
        r = _rotation(poses[step, 3], poses[step, 4], poses[step, 5], poses[step, 6])
        for a in range(3):  # o' = com - R @ offset; mounts = o' + einsum("kij,mj", R, mount_pos)
            origin = poses[step, a] - _fma(
                r[3 * a + 2], offset_m[2], _fma(r[3 * a], offset_m[0], r[3 * a + 1] * offset_m[1])
            )
            for m in range(6):
                mounts[step, m, a] = origin + (
                    (r[3 * a] * mount_pos_m[m, 0] + r[3 * a + 2] * mount_pos_m[m, 2])
                    + r[3 * a + 1] * mount_pos_m[m, 1]
                )
        for _ in range(counts[step]):
            row = row_of_link[int(data[i, 0]) + 1]
            if row >= 0:
                fn, f1, f2 = data[i, 7], data[i, 8], data[i, 12]
                fx = fn * data[i, 4] + f1 * data[i, 9] + f2 * data[i, 13]
                fy = fn * data[i, 5] + f1 * data[i, 10] + f2 * data[i, 14]
                fz = fn * data[i, 6] + f1 * data[i, 11] + f2 * data[i, 15]
                ax = data[i, 1] - mounts[step, row, 0]
                ay = data[i, 2] - mounts[step, row, 1]
                az = data[i, 3] - mounts[step, row, 2]
                force[row, 0] += fx
                force[row, 1] += fy
                force[row, 2] += fz
                moment[row, 0] += ay * fz - az * fy
                moment[row, 1] += az * fx - ax * fz
                moment[row, 2] += ax * fy - ay * fx
            i += 1


@numba.njit(nogil=True, cache=True, error_model="numpy")
def _contact_sums_kernel(  # pragma: no cover - compiled
    data: np.ndarray,
    row_of_link: np.ndarray,
    base: np.ndarray,
    force_base: np.ndarray,
    point_base: np.ndarray,
    n_points: np.ndarray,
) -> None:
    """Per wheel, from one step's points `data` (n, 16): contact force (6, 3) and the
    normal-force-weighted point (6, 3, NaN without contact) in base_link, point count (6,);
    the base state `base` (21,) as `_base_state_kernel` writes it."""
    force = np.zeros((6, 3))
    normal_sum = np.zeros(6)
    point_sum = np.zeros((6, 3))
    for i in range(data.shape[0]):
        row = row_of_link[int(data[i, 0]) + 1]
        if row >= 0:
            fn, f1, f2 = data[i, 7], data[i, 8], data[i, 12]
            for a in range(3):
                force[row, a] += fn * data[i, 4 + a] + f1 * data[i, 9 + a] + f2 * data[i, 13 + a]
                point_sum[row, a] += fn * data[i, 1 + a]
            normal_sum[row] += fn
            n_points[row] += 1
    for m in range(6):  # (point - position) @ R, force @ R
        d = np.empty(3)
        for a in range(3):
            d[a] = point_sum[m, a] / normal_sum[m] - base[9 + a]
        for a in range(3):
            point_base[m, a] = _fma(d[2], base[6 + a], _fma(d[1], base[3 + a], d[0] * base[a]))
            force_base[m, a] = _fma(
                force[m, 2], base[6 + a], _fma(force[m, 1], base[3 + a], force[m, 0] * base[a])
            )


@numba.njit(nogil=True, cache=True)
def _assembly_wrench_kernel(  # pragma: no cover - compiled
    com0: np.ndarray,
    mount0: np.ndarray,
    com1: np.ndarray,
    mount1: np.ndarray,
    mean_arm: bool,
    momentum0: np.ndarray,
    momentum1: np.ndarray,
    spin0: np.ndarray,
    spin1: np.ndarray,
    duration_s: float,
    mass: np.ndarray,
    row: np.ndarray,
    gravity: np.ndarray,
    force: np.ndarray,
    torque: np.ndarray,
    base: np.ndarray,
    force_base: np.ndarray,
    torque_base: np.ndarray,
) -> None:
    """Add to each mount's contact force and torque (6, 3) its assembly links' weight less the
    rate of change of their momentum, and the moments about the mount point (link CoM arm:
    the mean of its start and end values if `mean_arm`, else the start's); map axes. Links
    (L,): CoMs com0/com1 (L, 3), momenta (L, 3), angular momenta about the CoM (L, 3), at
    the start (0) and the end (1) of `duration_s`; mount points mount0/mount1 (6, 3). The
    sums rotated into base_link axes (`base` as `_base_state_kernel` writes it) go to
    force_base and torque_base (6, 3)."""
    for k in range(row.shape[0]):
        r = row[k]
        if mean_arm:
            rx = 0.5 * (com0[k, 0] - mount0[r, 0]) + 0.5 * (com1[k, 0] - mount1[r, 0])
            ry = 0.5 * (com0[k, 1] - mount0[r, 1]) + 0.5 * (com1[k, 1] - mount1[r, 1])
            rz = 0.5 * (com0[k, 2] - mount0[r, 2]) + 0.5 * (com1[k, 2] - mount1[r, 2])
        else:
            rx = com0[k, 0] - mount0[r, 0]
            ry = com0[k, 1] - mount0[r, 1]
            rz = com0[k, 2] - mount0[r, 2]
        ix = (momentum1[k, 0] - momentum0[k, 0]) / duration_s
        iy = (momentum1[k, 1] - momentum0[k, 1]) / duration_s
        iz = (momentum1[k, 2] - momentum0[k, 2]) / duration_s
        mx = (spin1[k, 0] - spin0[k, 0]) / duration_s + (ry * iz - rz * iy)
        my = (spin1[k, 1] - spin0[k, 1]) / duration_s + (rz * ix - rx * iz)
        mz = (spin1[k, 2] - spin0[k, 2]) / duration_s + (rx * iy - ry * ix)
        wx, wy, wz = mass[k] * gravity[0], mass[k] * gravity[1], mass[k] * gravity[2]
        force[r, 0] += wx - ix
        force[r, 1] += wy - iy
        force[r, 2] += wz - iz
        torque[r, 0] += (ry * wz - rz * wy) - mx
        torque[r, 1] += (rz * wx - rx * wz) - my
        torque[r, 2] += (rx * wy - ry * wx) - mz
    for m in range(6):  # @ R
        for a in range(3):
            force_base[m, a] = _fma(
                force[m, 2], base[6 + a], _fma(force[m, 1], base[3 + a], force[m, 0] * base[a])
            )
            torque_base[m, a] = _fma(
                torque[m, 2], base[6 + a], _fma(torque[m, 1], base[3 + a], torque[m, 0] * base[a])
            )


# getLinkStates fields: CoM position, CoM orientation (xyzw), linear and angular velocity
_LINK_FIELDS = itemgetter(0, 1, 6, 7)
_GRAVITY_MAP_MPS2 = np.array([0.0, 0.0, -GRAVITY_MPS2])
_GRAVITY_MAP_MPS2.setflags(write=False)


class _AssemblyMotion(NamedTuple):
    """Wheel-assembly links at one instant, map axes: CoM (L, 3), linear momentum (L, 3),
    angular momentum about the CoM (L, 3); mount points (6, 3)."""

    com_m: np.ndarray
    momentum_nsec: np.ndarray
    spin_nms: np.ndarray
    mount_m: np.ndarray


@dataclass(slots=True)
class _MountWindow:
    """What one mount-readout averaging window collected, step by step: the base pose before
    each step (CoM position, quat_xyzw) and the contact points the step reported. Kept raw
    and processed at the reading, vectorised: per step it costs two pybullet calls."""

    start: _AssemblyMotion
    base_poses: list[tuple[tuple[float, ...], tuple[float, ...]]]
    points: list[tuple[tuple[Any, ...], ...]]


class _ReadBaseState(BaseState):
    """A `BaseState` that computes `map_from_base` once (the world hands one reading to every
    caller of a physics step, which asks for the matrix about ten times a control period)."""

    @property
    def map_from_base(self) -> np.ndarray:
        rot: np.ndarray | None = self.__dict__.get("_rot")
        if rot is None:
            rot = matrix_from_quat_xyzw(self.quat_xyzw)
            rot.setflags(write=False)
            self.__dict__["_rot"] = rot
        return rot


class _BoundClient:
    """A `BulletClient` whose functions are looked up once: `BulletClient.__getattr__` builds
    a new `functools.partial` on every call (about 3 us; ~50 calls a control period)."""

    def __init__(self, client: bullet_client.BulletClient) -> None:
        self._bullet = client

    def __getattr__(self, name: str) -> Any:
        attribute = getattr(self._bullet, name)
        setattr(self, name, attribute)
        return attribute


def _quiet_client() -> _BoundClient:
    """A DIRECT client, its C banner sent to /dev/null."""
    with _c_output_to_devnull():
        return _BoundClient(bullet_client.BulletClient(connection_mode=pybullet.DIRECT))


class World:
    """The robot on a flat floor.

    Parameters
    ----------
    robot : the description; the URDF is generated from it (`World.urdf`).
    config : engine settings.
    """

    def __init__(self, robot: Robot, config: WorldConfig | None = None) -> None:
        self.robot = robot
        self.config = config or WorldConfig()
        self.urdf = robot_urdf(robot)
        self._client = _quiet_client()
        c = self._client
        c.resetSimulation()
        c.setGravity(0.0, 0.0, -GRAVITY_MPS2)
        c.setTimeStep(self.config.time_step_s)
        c.setRealTimeSimulation(0)
        c.setPhysicsEngineParameter(numSolverIterations=self.config.solver_iterations)
        self._plane = self._make_floor()
        self._body = self._load_urdf()
        self.time_step_s = self.config.time_step_s
        self.t_s = 0.0
        self.steps = 0
        self._base_cache: BaseState | None = None
        # per physics step: every link's [CoM (3), quat_xyzw (4), v (3), w (3)] in map, and
        # the step's contact points (raw, and as rows once converted), None until read
        self._links_cache: np.ndarray | None = None
        self._last_points: tuple[tuple[Any, ...], ...] | None = None
        self._last_point_data: np.ndarray | None = None

        joints = {
            c.getJointInfo(self._body, j)[1].decode(): j for j in range(c.getNumJoints(self._body))
        }
        links = {
            c.getJointInfo(self._body, j)[12].decode(): j for j in range(c.getNumJoints(self._body))
        }
        self._drive_joints = [joints[drive_joint(w)] for w in DRIVE_WHEELS]
        self._swivel_joints = [joints[swivel_joint(w)] for w in CASTERS]
        self._caster_wheel_joints = [joints[caster_wheel_joint(w)] for w in CASTERS]
        # Mount joints in `Wheel` order: drive-wheel joints, then caster swivels.
        self._mount_joints = self._drive_joints + self._swivel_joints
        # Ground-contact links in `Wheel` order.
        self._wheel_links = [links[drive_link(w)] for w in DRIVE_WHEELS] + [
            links[caster_wheel_link(w)] for w in CASTERS
        ]
        self._wheel_row = {link: row for row, link in enumerate(self._wheel_links)}
        # the same as an array indexed by link + 1 (-1: not a wheel)
        self._row_of_link = np.full(c.getNumJoints(self._body) + 1, -1, dtype=np.int64)
        for link, row in self._wheel_row.items():
            self._row_of_link[link + 1] = row
        self._mount_pos_m = mount_positions_m(robot)
        self._all_links = list(range(c.getNumJoints(self._body)))
        self._masses = np.array(
            [c.getDynamicsInfo(self._body, j)[0] for j in [-1, *range(c.getNumJoints(self._body))]]
        )
        # pybullet's base frame is the base link's inertial frame: base_link = com - R @ offset
        # (docs/PHYSICS_NOTES.md, "pybullet").
        self._base_inertial_offset_m = np.array(c.getDynamicsInfo(self._body, -1)[3])
        # pybullet's default linearDamping/angularDamping of 0.04 is a drag on every link that
        # acts outside the mounts and contacts (about 2 N at 0.5 m/s): a robot has no such drag.
        for j in [-1, *range(c.getNumJoints(self._body))]:
            c.changeDynamics(self._body, j, linearDamping=0.0, angularDamping=0.0)
        self._set_contacts()
        self._set_joint_friction()
        self._assemblies = self._mount_assemblies()
        self._assembly_links = [link for links in self._assemblies for link in links]
        self._assembly_row = np.repeat(
            np.arange(len(self._assemblies)), [len(links) for links in self._assemblies]
        )
        self._assembly_mass = self._masses[1:][self._assembly_links]
        self._assembly_index = np.array(self._assembly_links, dtype=np.intp)
        self._total_mass_kg = self._masses.sum()
        self._assembly_inertia = np.array(
            [c.getDynamicsInfo(self._body, j)[2] for j in self._assembly_links]
        )
        self._before_last_step: _AssemblyMotion | None = None
        self._window: _MountWindow | None = None
        self._servo_torque_sum = [0.0, 0.0]
        self._servo_steps = 0
        self._motion_at_reading: tuple[int, _AssemblyMotion] | None = None
        self._set_start()

    # --- construction ----------------------------------------------------------------------

    def _make_floor(self) -> int:
        c = self._client
        shape = c.createCollisionShape(pybullet.GEOM_PLANE)
        plane = c.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape)
        # Lateral friction combines as a product, rolling and spinning as rolling_a * mu_b +
        # rolling_b * mu_a: a floor with mu = 1 and no rolling friction leaves the wheels' values.
        c.changeDynamics(
            plane, -1, lateralFriction=1.0, rollingFriction=0.0, spinningFriction=0.0, restitution=0
        )
        return int(plane)

    def _load_urdf(self) -> int:
        c = self._client
        g = self.robot.geometry
        fd, path = tempfile.mkstemp(suffix=".urdf", prefix="amr_tool_")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(self.urdf)
            x, y, yaw = self.config.start_xy_yaw
            body = c.loadURDF(
                path,
                basePosition=[x, y, g.drive_wheel_radius_m],
                baseOrientation=c.getQuaternionFromEuler([0.0, 0.0, yaw]),
                # Without IMPLICIT_CYLINDER pybullet turns cylinders into polygonal hulls: a
                # rolling wheel then thumps on each facet (drive-wheel load std 81 N driving
                # straight at 0.5 m/s; 7 N with true cylinders).
                flags=pybullet.URDF_USE_INERTIA_FROM_FILE | pybullet.URDF_USE_IMPLICIT_CYLINDER,
            )
        finally:
            os.unlink(path)
        return int(body)

    def _set_contacts(self) -> None:
        c, r = self._client, self.robot
        for wheel, link in zip(WHEELS, self._wheel_links, strict=True):
            contact = r.caster_contact if wheel.is_caster else r.drive_contact
            radius = (
                r.geometry.caster_wheel_radius_m
                if wheel.is_caster
                else r.geometry.drive_wheel_radius_m
            )
            c.changeDynamics(
                self._body,
                link,
                # pybullet has one Coulomb coefficient: the static one bounds sticking.
                lateralFriction=contact.static_friction,
                # Bullet's rolling friction is a torque limit per unit normal force (a length):
                # rolling-resistance coefficient F/N times the wheel radius
                # (docs/PHYSICS_NOTES.md, "pybullet").
                rollingFriction=contact.rolling_resistance * radius,
                spinningFriction=0.0,
                contactStiffness=contact.stiffness_n_per_m,
                contactDamping=contact.damping_n_s_per_m,
                restitution=0.0,
            )

    def _set_joint_friction(self) -> None:
        """Bearing friction as a zero-velocity motor of limited torque; this also replaces
        the default velocity motors, which would lock the passive joints
        (docs/PHYSICS_NOTES.md, "pybullet")."""
        c, r = self._client, self.robot
        frictions = (
            [(j, r.drive_contact.axle_friction_nm) for j in self._drive_joints]
            + [(j, r.caster_contact.swivel_friction_nm) for j in self._swivel_joints]
            + [(j, r.caster_contact.axle_friction_nm) for j in self._caster_wheel_joints]
        )
        for j, friction in frictions:
            c.setJointMotorControl2(
                self._body, j, pybullet.VELOCITY_CONTROL, targetVelocity=0.0, force=friction
            )

    def _mount_assemblies(self) -> list[list[int]]:
        """Links carried by each mount joint (the joint's child and its descendants), `Wheel`
        order: a drive wheel, or a caster's fork and wheel."""
        c = self._client
        parent = {j: c.getJointInfo(self._body, j)[16] for j in range(c.getNumJoints(self._body))}
        out = []
        for mount in self._mount_joints:
            links = []
            for j in parent:
                k = j
                while k != -1 and k != mount:
                    k = parent[k]
                if k == mount:
                    links.append(j)
            out.append(sorted(links))
        return out

    def _set_start(self) -> None:
        c = self._client
        for j, psi in zip(self._swivel_joints, self.config.start_swivel_rad, strict=True):
            c.resetJointState(self._body, j, psi, 0.0)
        self._base_cache = None
        self._links_cache = None

    # --- stepping --------------------------------------------------------------------------

    def step(self, torques_nm: np.ndarray, n: int = 1) -> None:
        """Apply drive torques [right, left] (N m) for `n` steps; torque mode lasts one step."""
        c = self._client
        forces = [float(torques_nm[0]), float(torques_nm[1])]
        if self._window is not None and n > 0:
            self._window_steps(n, forces)
        else:
            for i in range(n):
                c.setJointMotorControlArray(
                    self._body, self._drive_joints, pybullet.TORQUE_CONTROL, forces=forces
                )
                self._physics_step(last=i == n - 1)
        self.steps += n
        self.t_s = self.steps * self.time_step_s

    def _window_steps(self, n: int, forces: list[float]) -> None:
        """`n` torque-mode steps inside an open mount window: `_physics_step`'s window path
        with the pybullet functions and lists bound once (its calls, in its order)."""
        window = self._window
        assert window is not None
        c, body, plane, joints = self._client, self._body, self._plane, self._drive_joints
        motors, step = c.setJointMotorControlArray, c.stepSimulation
        base_pose, contact_points = c.getBasePositionAndOrientation, c.getContactPoints
        poses, steps_points = window.base_poses.append, window.points.append
        points: tuple[tuple[Any, ...], ...] = ()
        for _ in range(n):
            motors(body, joints, pybullet.TORQUE_CONTROL, forces=forces)
            # the pose at which the engine evaluates this step's contacts
            poses(base_pose(body))
            step()
            # (bodyA, bodyB) positional: the keywords cost 1 us a call; the same points
            points = contact_points(body, plane)
            steps_points(points)
        self._before_last_step = None  # the window supersedes it
        self._base_cache = self._links_cache = self._last_point_data = None
        self._last_points = points

    def _physics_step(self, *, last: bool) -> None:
        """One stepSimulation, keeping what the mount readouts need: the assemblies' motion
        before the last step of a `step` call, and the open averaging window's sums."""
        window = self._window
        self._last_point_data = None
        if window is None:
            if last:
                self._before_last_step = self._assembly_motion()  # reads the base: cached
            self._client.stepSimulation()
            self._base_cache = self._links_cache = self._last_points = None
            return
        self._before_last_step = None  # the window supersedes it
        c = self._client
        # the pose at which the engine evaluates this step's contacts
        window.base_poses.append(c.getBasePositionAndOrientation(self._body))
        c.stepSimulation()
        self._base_cache = self._links_cache = None
        # (bodyA, bodyB) positional: the keywords cost 1 us a call; the same points
        self._last_points = points = c.getContactPoints(self._body, self._plane)
        window.points.append(points)

    def step_velocity(self, target_radps: np.ndarray, n: int = 1) -> None:
        """Drive the wheels [right, left] with pybullet's implicit velocity servo, torque limited
        by the motors' max_torque_nm, for `n` steps (open-loop wheel commands)."""
        c = self._client
        limit = self.robot.motors.max_torque_nm
        c.setJointMotorControlArray(
            self._body,
            self._drive_joints,
            pybullet.VELOCITY_CONTROL,
            targetVelocities=[float(target_radps[0]), float(target_radps[1])],
            forces=[limit, limit],
        )
        for i in range(n):
            self._physics_step(last=i == n - 1)
            states = c.getJointStates(self._body, self._drive_joints)
            self._servo_torque_sum[0] += states[0][3]
            self._servo_torque_sum[1] += states[1][3]
            self._servo_steps += 1
        self.steps += n
        self.t_s = self.steps * self.time_step_s

    def mean_servo_torque_nm(self) -> np.ndarray:
        """Mean torque the velocity servo applied [right, left] over the `step_velocity` steps
        since the last call (the mount readouts' averaging, so that effort and mount torques
        describe the same interval; the servo's torque varies from step to step); then
        restarts. Before any such step: the last step's value."""
        if self._servo_steps == 0:
            return self.applied_drive_torque_nm()
        mean = np.array(self._servo_torque_sum) / self._servo_steps
        self._servo_torque_sum = [0.0, 0.0]
        self._servo_steps = 0
        return mean

    def applied_drive_torque_nm(self) -> np.ndarray:
        """Torque the velocity servo applied in the last step, [right, left] (0 in torque mode)."""
        states = self._client.getJointStates(self._body, self._drive_joints)
        return np.array([s[3] for s in states])

    def step_bare(self, n: int, torques_nm: np.ndarray | None = None) -> None:
        """`n` bare `stepSimulation` calls (benchmark reference), each after the drive torque
        command [right, left] if given (torque mode lasts one step); no readouts."""
        c = self._client
        if torques_nm is None:
            for _ in range(n):
                c.stepSimulation()
        else:
            forces = [float(torques_nm[0]), float(torques_nm[1])]
            for _ in range(n):
                c.setJointMotorControlArray(
                    self._body, self._drive_joints, pybullet.TORQUE_CONTROL, forces=forces
                )
                c.stepSimulation()
        self._base_cache = self._links_cache = self._last_points = self._last_point_data = None
        self._before_last_step = None
        self._window = None
        self.steps += n
        self.t_s = self.steps * self.time_step_s

    def settle(self, duration_s: float) -> None:
        """Let the robot sink into its compliant contacts with zero torque; time restarts at 0."""
        self.step(np.zeros(2), round(duration_s / self.time_step_s))
        self._motion_at_reading = None
        self.steps = 0
        self.t_s = 0.0

    # --- readouts --------------------------------------------------------------------------

    def base_state(self) -> BaseState:
        """The base's pose and velocity now; read once per physics step (a control period
        asks for it several times), its arrays read-only so the shared copy stays exact."""
        if self._base_cache is None:
            self._base_cache = self._read_base_state()
        return self._base_cache

    def _read_base_state(self) -> BaseState:
        c = self._client
        com, quat = c.getBasePositionAndOrientation(self._body)
        v_com, w = c.getBaseVelocity(self._body)
        # one array [com, quat_xyzw, v_com, w] (13,) and one for what is computed from it
        # (`_base_state_kernel`), their parts read-only views
        raw = np.array((*com, *quat, *v_com, *w))
        raw.setflags(write=False)
        out = np.empty(21)
        _base_state_kernel(raw, self._base_inertial_offset_m, out)
        out.setflags(write=False)
        state = _ReadBaseState(
            position_m=out[9:12],
            quat_xyzw=raw[3:7],
            linear_velocity_mps=out[15:18],
            angular_velocity_radps=out[18:21],
            linear_velocity_world_mps=out[12:15],
            angular_velocity_world_radps=raw[10:13],
        )
        # what map_from_base would compute from quat_xyzw; the whole array for the kernels
        state.__dict__["_rot"] = out[0:9].reshape(3, 3)
        state.__dict__["_packed"] = out
        return state

    def point_velocity_world_mps(self, point_m: np.ndarray) -> np.ndarray:
        """Velocity (3,) in map axes of a point fixed in base_link (`point_m`, (3,)), now:
        v + w x (map_from_base @ point), as the IMU model needs it."""
        out = np.array(self.base_state().angular_velocity_world_radps)
        _point_velocity_kernel(
            self._packed_base_state(), np.asarray(point_m, dtype=np.float64), out
        )
        return out

    def _packed_base_state(self) -> np.ndarray:
        """The base state now as `_base_state_kernel` writes it, (21,)."""
        packed: np.ndarray = self.base_state().__dict__["_packed"]
        return packed

    def joints(self) -> JointReadout:
        states = self._client.getJointStates(self._body, self._mount_joints)
        position = np.array([s[0] for s in states])  # drive [right, left], then swivels
        velocity = np.array([s[1] for s in states])
        return JointReadout(
            drive_position_rad=position[:2],
            drive_velocity_radps=velocity[:2],
            swivel_rad=position[2:],
            swivel_velocity_radps=velocity[2:],
        )

    def _assembly_motion(self) -> _AssemblyMotion:
        """Positions and momenta of the wheel-assembly links and the mount points, now."""
        n = self._assembly_index.shape[0]
        com, momentum, spin, mount = (
            np.empty((n, 3)),
            np.empty((n, 3)),
            np.empty((n, 3)),
            np.empty((6, 3)),
        )
        _assembly_motion_kernel(
            self._link_states(),
            self._assembly_index,
            self._assembly_inertia,
            self._assembly_mass,
            self._packed_base_state(),
            self._mount_pos_m,
            com,
            momentum,
            spin,
            mount,
        )
        return _AssemblyMotion(com_m=com, momentum_nsec=momentum, spin_nms=spin, mount_m=mount)

    def _link_states(self) -> np.ndarray:
        """Every link's [CoM (3), quat_xyzw (4), linear (3) and angular (3) velocity] in map,
        (n_links, 13), now; one `getLinkStates` a physics step for the mount readouts and the
        CoM (positions with and without computeLinkVelocity are the same numbers)."""
        if self._links_cache is None:
            states = self._client.getLinkStates(self._body, self._all_links, computeLinkVelocity=1)
            self._links_cache = np.fromiter(
                chain.from_iterable(chain.from_iterable(map(_LINK_FIELDS, states))),
                dtype=np.float64,
                count=13 * len(states),
            ).reshape(len(states), 13)
        return self._links_cache

    def start_mount_window(self) -> None:
        """Average the next `mount_wrenches` over the physics steps from now on (a force
        sensor's anti-aliasing: the solver's contact forces vary by about 10 % from one 1 ms
        step to the next, which 100 Hz point samples would alias into the readings)."""
        start = self._motion_at_reading
        if start is None or start[0] != self.steps:
            start = (self.steps, self._assembly_motion())
        self._window = _MountWindow(start=start[1], base_poses=[], points=[])

    def _window_contacts(self, window: _MountWindow) -> tuple[np.ndarray, np.ndarray]:
        """Mean contact force (6, 3) over the window's steps, and the mean of its moment about
        each step's mount points (6, 3), map axes."""
        n_steps = len(window.points)
        force = np.zeros((6, 3))
        moment = np.zeros((6, 3))
        counts = np.fromiter(map(len, window.points), dtype=np.int64, count=n_steps)
        n_points = int(counts.sum())
        if n_points:
            data = _point_rows(window.points, n_points)  # about 100-200 points
            poses = np.fromiter(  # [com, quat_xyzw] of each step
                chain.from_iterable(chain.from_iterable(window.base_poses)),
                dtype=np.float64,
                count=7 * n_steps,
            ).reshape(n_steps, 7)
            _window_sums_kernel(
                data,
                counts,
                poses,
                self._base_inertial_offset_m,
                self._mount_pos_m,
                self._row_of_link,
                force,
                moment,
            )
            if window.points[-1] is self._last_points:  # the step `contacts` would read
                self._last_point_data = data[n_points - int(counts[-1]) :]
        return force / n_steps, moment / n_steps

    def mount_wrenches(self) -> MountWrenches:
        """What each wheel assembly applies to the chassis at its mount point, base_link axes.

        Newton-Euler of each assembly (drive wheel; caster fork + wheel): the floor's contact
        forces and the assemblies' weight, less the rate of change of their momentum and
        angular momentum, by finite differences of what the engine integrated (exact to the
        solver's precision). Over the last physics step, or, after `start_mount_window`, the
        mean over every step since (which closes the window). pybullet's own joint
        force/torque sensors are not used: their second ("constraint") articulated-body pass
        adds every link's velocity-product terms (m w x v, Coriolis) and damping a second
        time, so a spinning wheel's reading is off by about 0.87 m w x v (straight at 2 m/s
        the six vertical mount loads summed to 27.7 of 60 kg; docs/SIMULATOR.md). Before the
        first step the assemblies are taken as unaccelerated.
        """
        now = self._assembly_motion()
        self._motion_at_reading = (self.steps, now)  # the start of a window opened next
        window, self._window = self._window, None
        if window is not None and window.points:
            before = window.start
            duration = len(window.points) * self.time_step_s
            force, torque = self._window_contacts(window)
            # the arms change little over a window (a caster's swivel): their mean
            mean_arm = True
        else:
            before = self._before_last_step or now
            duration = self.time_step_s
            force, moment = self._contact_force_and_moment()
            # forces and moments at the start of the step, when the engine evaluated them
            torque = moment - _cross(before.mount_m, force)
            mean_arm = False
        # + the assemblies' weight - their momentum's rate of change, and the moments
        _assembly_wrench_kernel(
            before.com_m,
            before.mount_m,
            now.com_m,
            now.mount_m,
            mean_arm,
            before.momentum_nsec,
            now.momentum_nsec,
            before.spin_nms,
            now.spin_nms,
            duration,
            self._assembly_mass,
            self._assembly_row,
            _GRAVITY_MAP_MPS2,
            force,
            torque,
            self._packed_base_state(),
            force_base := np.empty((6, 3)),
            torque_base := np.empty((6, 3)),
        )
        return MountWrenches(force_n=force_base, torque_nm=torque_base)

    def _contact_force_and_moment(self) -> tuple[np.ndarray, np.ndarray]:
        """Floor-on-wheel force (6, 3) and its moment about the world origin (6, 3), in map
        axes, from every contact point of the last step."""
        points = self._client.getContactPoints(bodyA=self._body, bodyB=self._plane)
        force = np.zeros((6, 3))
        moment = np.zeros((6, 3))
        rows = [self._wheel_row.get(pt[3]) for pt in points]
        keep = [i for i, row in enumerate(rows) if row is not None]
        if keep:
            idx = np.array([rows[i] for i in keep])
            p, f, _ = _point_forces([points[i] for i in keep])
            np.add.at(force, idx, f)
            np.add.at(moment, idx, _cross(p, f))
        return force, moment

    def contacts(self) -> Contacts:
        """Floor-on-wheel forces from `getContactPoints`, summed per wheel, in base_link axes."""
        data = self._last_point_data  # converted by this step's mount reading
        if data is None:
            points = self._last_points  # the window keeps each step's points
            if points is None:
                points = self._client.getContactPoints(self._body, self._plane)
            data = _point_rows((points,), len(points))
        force, point = np.empty((6, 3)), np.empty((6, 3))
        n_points = np.zeros(6, dtype=np.int64)
        _contact_sums_kernel(
            data, self._row_of_link, self._packed_base_state(), force, point, n_points
        )
        return Contacts(force_n=force, point_m=point, n_points=n_points)

    def com_in_base_m(self) -> np.ndarray:
        """True centre of mass of the whole robot (every link) in base_link, shape (3,)."""
        c = self._client
        # link CoMs (inertial frames) in world, one (n + 1, 3) array
        com_world = np.empty((len(self._all_links) + 1, 3))
        com_world[0] = c.getBasePositionAndOrientation(self._body)[0]
        com_world[1:] = self._link_states()[:, 0:3]
        com = self._masses @ com_world / self._total_mass_kg
        base = self.base_state()
        return np.asarray(base.map_from_base.T @ (com - base.position_m))

    @property
    def mount_positions_m(self) -> np.ndarray:
        """Mount points in base_link, (6, 3), `Wheel` order."""
        return self._mount_pos_m.copy()

    def close(self) -> None:
        self._client.disconnect()

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

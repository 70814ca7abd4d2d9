"""The world's readout arithmetic, without pybullet: pybullet's contact points as rows of one
array, and the compiled kernels (numba) that turn contact points and link states into the base
state, point velocities, per-wheel contact sums and the mount wrenches' Newton-Euler terms.

`sim.world.World` gathers the engine's numbers and calls these. Each kernel keeps the
operation order of the numpy expression it evaluates (the orders are named below;
tests/sim/test_world_kernels.py checks them).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from itertools import chain
from typing import Any, cast

import numba
import numpy as np
from numba.extending import intrinsic


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (..., 3) arrays: np.cross's formula term for term, without
    its axis handling (about 50 us a call)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def point_forces(points: list[tuple]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # type: ignore[type-arg]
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


def point_rows(steps: Iterable[tuple[tuple[Any, ...], ...]], n_points: int) -> np.ndarray:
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


# Each kernel below evaluates in one compiled pass a numpy expression of many small calls (in
# the loop each call costs about 4 us: pybullet's step leaves the caches cold), with the same
# operations in the same order: elementwise IEEE arithmetic without fast-math, sums in point
# order as np.add.at, and the 3-term contractions in the order this numpy and its OpenBLAS
# evaluate them: `R @ v` and stacked `R_k @ v` as fma(r2, v2, fma(r0, v0, r1 v1)); `R.T @ v`,
# `M @ R` and `M @ R.T` as a fused multiply-add chain over j = 0, 1, 2; einsum "nji,nj" as
# (p0 + p1) + p2, "nij,nj" and "kij,mj" as (p0 + p2) + p1. tests/sim/test_world_kernels.py
# checks each kernel against exact rational arithmetic and against numpy.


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
def base_state_kernel(  # pragma: no cover - compiled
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
def point_velocity_kernel(  # pragma: no cover - compiled
    base: np.ndarray, point_m: np.ndarray, out: np.ndarray
) -> None:
    """Map-axes velocity (3,) of the base_link point `point_m` (3,): v + w x (R @ p), with
    the base state `base` (21,) of `base_state_kernel` and w = raw[10:13] in `out`'s place."""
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
def assembly_motion_kernel(  # pragma: no cover - compiled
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
    """The assembly links `index` (L,) of the link states `links` (n, 13) (`World._link_states`):
    CoM (L, 3), momentum m v (L, 3), angular momentum R I R^T w about the CoM (L, 3); and the
    mount points (6, 3) in map from the base state `base` (21,) (`base_state_kernel`)."""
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
def window_sums_kernel(  # pragma: no cover - compiled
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
def contact_sums_kernel(  # pragma: no cover - compiled
    data: np.ndarray,
    row_of_link: np.ndarray,
    base: np.ndarray,
    force_base: np.ndarray,
    point_base: np.ndarray,
    n_points: np.ndarray,
) -> None:
    """Per wheel, from one step's points `data` (n, 16): contact force (6, 3) and the
    normal-force-weighted point (6, 3, NaN without contact) in base_link, point count (6,);
    the base state `base` (21,) as `base_state_kernel` writes it."""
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
def assembly_wrench_kernel(  # pragma: no cover - compiled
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
    sums rotated into base_link axes (`base` as `base_state_kernel` writes it) go to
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

"""The world's compiled readout kernels against independent references.

Each kernel replaces a sequence of numpy calls with one compiled pass. Where the numpy
expression is elementwise (+, -, *, /, np.cross, np.add.at in index order) its result is
fixed by IEEE 754 on any machine, and the kernel must give the same bits. Where it contains
a contraction (`@`, np.einsum), numpy's last bits depend on the BLAS kernel the CPU gets, so
the reference is exact rational arithmetic over the float inputs with a rigorous bound on
the float evaluation's error: a length-n dot product in any order, fused or not, is within
gamma_n sum|a_i b_i| of the exact value (gamma_n = n u / (1 - n u), u = 2**-53; Higham,
Accuracy and Stability of Numerical Algorithms, 2nd ed., eq. 3.5), and every further
elementwise operation adds one rounding, u |result|, on top of the error it propagates (no
underflow at these magnitudes). The kernel and numpy must each be within that bound of the
exact value, hence within twice it of each other.

The kernels evaluate each contraction in a fixed order, that of this numpy and its OpenBLAS
(sim/world_kernels.py names the orders). As an informative check, the bits are compared with
numpy's where numpy's contractions in that very case round exactly as the named order does
(emulated rationally here): on such a machine the kernel must be numpy's bits; elsewhere that
check has nothing to say and only the bounds apply.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import cast

import numba
import numpy as np
import pytest

from amr_tool.datasets.frames import matrix_from_quat_xyzw
from amr_tool.sim import world_kernels as wk

pytestmark = pytest.mark.sim

_U = Fraction(1, 2**53)  # unit roundoff of float64, round to nearest


def _gamma(n: int) -> Fraction:
    return n * _U / (1 - n * _U)


@dataclass(frozen=True, slots=True)
class _Ref:
    """The exact value `x` of a float computation and a rigorous bound `err` on the distance
    of the computed float from it."""

    x: Fraction
    err: Fraction = Fraction(0)

    def __add__(self, other: _Ref) -> _Ref:
        return _rounded(self.x + other.x, self.err + other.err)

    def __sub__(self, other: _Ref) -> _Ref:
        return _rounded(self.x - other.x, self.err + other.err)

    def __mul__(self, other: _Ref) -> _Ref:
        return _rounded(self.x * other.x, _product_err(self, other))


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of 3-vectors, term by term (floats, or `_Ref` objects for the exact side)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _product_err(a: _Ref, b: _Ref) -> Fraction:
    """Bound on |a_hat b_hat - a b| for floats a_hat, b_hat within a.err, b.err of a, b."""
    return abs(a.x) * b.err + abs(b.x) * a.err + a.err * b.err


def _rounded(x: Fraction, err: Fraction) -> _Ref:
    """One rounded operation whose exact-input result is x, its operands' errors giving err:
    the float operation rounds a value within err of x, |fl(y) - y| <= u |y|."""
    return _Ref(x=x, err=err + _U * (abs(x) + err))


def _dot(a: Sequence[_Ref], b: Sequence[_Ref]) -> _Ref:
    """sum_i a_i b_i evaluated in floats in any order, with or without fma."""
    p = [_product_err(ai, bi) for ai, bi in zip(a, b, strict=True)]
    x = sum((ai.x * bi.x for ai, bi in zip(a, b, strict=True)), Fraction(0))
    size = sum((abs(ai.x * bi.x) + pi for ai, bi, pi in zip(a, b, p, strict=True)), Fraction(0))
    return _Ref(x=x, err=sum(p, Fraction(0)) + _gamma(len(a)) * size)


def _exact(a: np.ndarray) -> np.ndarray:
    """Float array -> object array of exact `_Ref`s (no error: these are the inputs)."""
    out = np.empty(np.shape(a), dtype=object)
    for idx in np.ndindex(out.shape):
        out[idx] = _Ref(x=Fraction(float(a[idx])))
    return out


def _dots(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """`_dot` over the last axis of object arrays a (..., n), b (..., n), broadcast."""
    a, b = np.broadcast_arrays(a, b)
    out = np.empty(a.shape[:-1], dtype=object)
    for idx in np.ndindex(out.shape):
        out[idx] = _dot(list(a[idx]), list(b[idx]))
    return out


def _assert_bounded(kernel: np.ndarray, numpy: np.ndarray, ref: np.ndarray) -> None:
    """Kernel and numpy results each within ref.err of the exact ref.x, elementwise, so within
    2 ref.err of each other (the triangle inequality; both may round to either side)."""
    assert kernel.shape == numpy.shape == ref.shape
    for idx in np.ndindex(ref.shape):
        r = cast(_Ref, ref[idx])
        x, err = r.x, r.err
        got, np_got = Fraction(float(kernel[idx])), Fraction(float(numpy[idx]))
        assert abs(got - x) <= err, (idx, float(got), float(x), float(err))
        assert abs(np_got - x) <= err, ("numpy", idx, float(np_got), float(x), float(err))
        assert abs(got - np_got) <= 2 * err, (idx, float(got), float(np_got), float(err))


# The contraction orders the kernels use (sim/world_kernels.py): a chain of fused multiply-adds over
# the products in the given order (the first product rounded alone), or sums of separately
# rounded products paired as ((p_i + p_j) + p_k).
_FMA_ROW = ("fma", (1, 0, 2))  # `R @ v`, stacked `R_k @ v`: fma(r2, v2, fma(r0, v0, r1 v1))
_FMA_COLUMN = ("fma", (0, 1, 2))  # `R.T @ v`, `M @ R`, `M @ R.T`
_EINSUM_NJI = ("sum", (0, 1, 2))  # einsum "nji,nj": (p0 + p1) + p2
_EINSUM_NIJ = ("sum", (0, 2, 1))  # einsum "nij,nj", "kij,mj": (p0 + p2) + p1


def _in_order(a: np.ndarray, b: np.ndarray, order: tuple[str, tuple[int, ...]]) -> np.ndarray:
    """The contraction over the last axis of float arrays a, b (..., 3) rounded as `order`
    prescribes, each operation rounded exactly once from rationals."""
    kind, (i, j, k) = order
    a, b = np.broadcast_arrays(a, b)
    out = np.empty(a.shape[:-1])
    for idx in np.ndindex(out.shape):
        p = [Fraction(float(x)) * Fraction(float(y)) for x, y in zip(a[idx], b[idx], strict=True)]
        if kind == "fma":
            s = float(p[i])
            s = float(p[j] + Fraction(s))
            out[idx] = float(p[k] + Fraction(s))
        else:
            s = float(Fraction(float(p[i])) + Fraction(float(p[j])))
            out[idx] = float(Fraction(s) + Fraction(float(p[k])))
    return out


def _unit_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


@numba.njit
def _fma_array(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    out = np.empty_like(a)
    for i in range(a.shape[0]):
        out[i] = wk._fma(a[i], b[i], c[i])
    return out


def test_fma_rounds_once():
    rng = np.random.default_rng(0)
    a, b, c = rng.normal(size=(3, 2000))
    got = _fma_array(a, b, c)
    exact = [
        float(Fraction(x) * Fraction(y) + Fraction(z)) for x, y, z in zip(a, b, c, strict=True)
    ]
    assert np.array_equal(got, exact)
    assert not np.array_equal(got, a * b + c)  # it is not a multiply then an add


def test_base_state_kernel_against_exact_arithmetic():
    rng = np.random.default_rng(1)
    offset = rng.normal(0, 0.1, 3)
    for q in _unit_quats(rng, 300):
        com, v, om = rng.normal(size=(3, 3))
        raw = np.concatenate([com, q, v, om])
        out = np.empty(21)
        wk.base_state_kernel(raw, offset, out)
        rot = matrix_from_quat_xyzw(q)
        assert np.array_equal(out[0:9].reshape(3, 3), rot)  # elementwise
        offset_world = rot @ offset
        v_world = v - _cross3(om, offset_world)
        numpy = np.concatenate([com - offset_world, v_world, rot.T @ v_world, rot.T @ om])
        rot_x, om_x = _exact(rot), _exact(om)
        offset_world_x = _dots(rot_x, _exact(offset))
        v_world_x = _exact(v) - _cross3(om_x, offset_world_x)
        ref = np.concatenate(
            [
                _exact(com) - offset_world_x,
                v_world_x,
                _dots(rot_x.T, v_world_x),
                _dots(rot_x.T, om_x),
            ]
        )
        _assert_bounded(out[9:21], numpy, ref)
        numpy_in_order = (
            np.array_equal(offset_world, _in_order(rot, offset, _FMA_ROW))
            and np.array_equal(rot.T @ v_world, _in_order(rot.T, v_world, _FMA_COLUMN))
            and np.array_equal(rot.T @ om, _in_order(rot.T, om, _FMA_COLUMN))
        )
        if numpy_in_order:
            assert np.array_equal(out[9:21], numpy)


def _packed(rng: np.random.Generator) -> np.ndarray:
    out = np.empty(21)
    raw = np.concatenate([rng.normal(size=3), _unit_quats(rng, 1)[0], rng.normal(size=6)])
    wk.base_state_kernel(raw, rng.normal(0, 0.1, 3), out)
    return out


def test_assembly_motion_kernel_against_exact_arithmetic():
    rng = np.random.default_rng(2)
    n_links, index = 11, np.array([0, 1, 2, 3, 4, 5, 6, 7, 8, 9], dtype=np.intp)
    inertia, mass = rng.uniform(0.001, 0.05, (10, 3)), rng.uniform(0.2, 3.0, 10)
    mount_pos = rng.normal(0, 0.3, (6, 3))
    for _ in range(100):
        links = np.column_stack(
            [
                rng.normal(size=(n_links, 3)),
                _unit_quats(rng, n_links),
                rng.normal(size=(n_links, 6)),
            ]
        )
        base = _packed(rng)
        com, momentum, spin = np.empty((10, 3)), np.empty((10, 3)), np.empty((10, 3))
        mount = np.empty((6, 3))
        wk.assembly_motion_kernel(
            links, index, inertia, mass, base, mount_pos, com, momentum, spin, mount
        )
        sel = links[index]
        assert np.array_equal(com, sel[:, 0:3])  # elementwise
        assert np.array_equal(momentum, mass[:, None] * sel[:, 7:10])
        rot = np.array([matrix_from_quat_xyzw(q) for q in sel[:, 3:7]])
        omega = np.ascontiguousarray(sel[:, 10:13])
        local_w = np.einsum("nji,nj->ni", rot, omega)
        numpy_spin = np.einsum("nij,nj->ni", rot, inertia * local_w)
        rot_x = _exact(rot)
        t_x = _exact(inertia) * _dots(rot_x.transpose(0, 2, 1), _exact(omega)[:, None, :])
        _assert_bounded(spin, numpy_spin, _dots(rot_x, t_x[:, None, :]))
        base_rot = base[0:9].reshape(3, 3)
        numpy_mount = base[9:12] + mount_pos @ base_rot.T
        mount_x = _exact(base[9:12]) + _dots(
            _exact(mount_pos)[:, None, :], _exact(base_rot)[None, :, :]
        )
        _assert_bounded(mount, numpy_mount, mount_x)
        if np.array_equal(
            local_w, _in_order(rot.transpose(0, 2, 1), omega[:, None, :], _EINSUM_NJI)
        ):
            t = inertia * local_w
            if np.array_equal(numpy_spin, _in_order(rot, t[:, None, :], _EINSUM_NIJ)):
                assert np.array_equal(spin, numpy_spin)
        in_order = _in_order(mount_pos[:, None, :], base_rot[None, :, :], _FMA_COLUMN)
        if np.array_equal(mount_pos @ base_rot.T, in_order):
            assert np.array_equal(mount, numpy_mount)


def test_window_kernel_sums_every_point_about_its_steps_mount():
    rng = np.random.default_rng(3)
    row_of_link = np.array([-1, 0, -1, 1, 2, -1, 3, 4, 5, -1], dtype=np.int64)  # link + 1
    offset, mount_pos = rng.normal(0, 0.1, 3), rng.normal(0, 0.3, (6, 3))
    for _ in range(50):
        counts = rng.integers(0, 25, 10).astype(np.int64)
        n = int(counts.sum())
        data = rng.normal(size=(n, 16))
        data[:, 0] = rng.integers(-1, 9, n)
        poses = np.column_stack([rng.normal(size=(10, 3)), _unit_quats(rng, 10)])
        force, moment = np.zeros((6, 3)), np.zeros((6, 3))
        wk.window_sums_kernel(data, counts, poses, offset, mount_pos, row_of_link, force, moment)
        # numpy: the expressions the kernel replaced
        rot = np.array([matrix_from_quat_xyzw(q) for q in poses[:, 3:7]])
        origin = poses[:, 0:3] - rot @ offset
        mounts = origin[:, None, :] + np.einsum("kij,mj->kmi", rot, mount_pos)
        rows = row_of_link[data[:, 0].astype(np.int64) + 1]
        keep = rows >= 0
        step = np.repeat(np.arange(10), counts)[keep]
        d, rows = data[keep], rows[keep]
        f = d[:, 7:8] * d[:, 4:7] + d[:, 8:9] * d[:, 9:12] + d[:, 12:13] * d[:, 13:16]
        want_f, want_m = np.zeros((6, 3)), np.zeros((6, 3))
        np.add.at(want_f, rows, f)
        np.add.at(want_m, rows, np.cross(d[:, 1:4] - mounts[step, rows], f))
        assert np.array_equal(force, want_f)  # elementwise, sums in point order
        # the moments: the same sums over mounts from contractions
        rot_x, mount_pos_x = _exact(rot), _exact(mount_pos)
        origin_x = _exact(poses[:, 0:3]) - _dots(rot_x, _exact(offset))
        mounts_x = origin_x[:, None, :] + _dots(rot_x[:, None, :, :], mount_pos_x[None, :, None, :])
        moment_x = _exact(np.zeros((6, 3)))
        np.add.at(moment_x, rows, np.cross(_exact(d[:, 1:4]) - mounts_x[step, rows], _exact(f)))
        _assert_bounded(moment, want_m, moment_x)
        if np.array_equal(rot @ offset, _in_order(rot, offset, _FMA_ROW)) and np.array_equal(
            np.einsum("kij,mj->kmi", rot, mount_pos),
            _in_order(rot[:, None, :, :], mount_pos[None, :, None, :], _EINSUM_NIJ),
        ):
            assert np.array_equal(moment, want_m)


def test_contact_kernel_matches_the_per_point_sums_and_leaves_nan_without_contact():
    rng = np.random.default_rng(4)
    row_of_link = np.array([-1, 0, 1, 2, 3, 4, 5], dtype=np.int64)
    for _ in range(50):
        data = rng.normal(size=(20, 16))
        data[:, 0] = rng.choice([-1, 0, 1, 2, 3, 5], 20)  # link 4 (row 4) never touches
        base = _packed(rng)
        force, point, n_points = np.empty((6, 3)), np.empty((6, 3)), np.zeros(6, dtype=np.int64)
        wk.contact_sums_kernel(data, row_of_link, base, force, point, n_points)
        rows = row_of_link[data[:, 0].astype(np.int64) + 1]
        keep = rows >= 0
        d, rows = data[keep], rows[keep]
        fn = d[:, 7]
        f = fn[:, None] * d[:, 4:7] + d[:, 8:9] * d[:, 9:12] + d[:, 12:13] * d[:, 13:16]
        fw, ns, ps = np.zeros((6, 3)), np.zeros(6), np.zeros((6, 3))
        np.add.at(fw, rows, f)
        np.add.at(ns, rows, fn)
        np.add.at(ps, rows, fn[:, None] * d[:, 1:4])
        rot = base[0:9].reshape(3, 3)
        with np.errstate(invalid="ignore", divide="ignore"):
            pw = ps / ns[:, None]
        arm = pw - base[9:12]  # elementwise, NaN for a wheel without contact
        touching = ns != 0
        assert np.array_equal(np.isnan(point), np.broadcast_to(~touching[:, None], (6, 3)))
        assert np.isnan(point[4]).all() and n_points[4] == 0
        assert np.array_equal(n_points, np.bincount(rows, minlength=6))
        rot_x = _exact(rot).T[None, :, :]  # M @ R: row m, column a is sum_j M[m, j] R[j, a]
        _assert_bounded(force, fw @ rot, _dots(_exact(fw)[:, None, :], rot_x))
        _assert_bounded(
            point[touching], (arm @ rot)[touching], _dots(_exact(arm[touching])[:, None, :], rot_x)
        )
        if np.array_equal(fw @ rot, _in_order(fw[:, None, :], rot.T[None], _FMA_COLUMN)):
            assert np.array_equal(force, fw @ rot)
        numpy_point = (arm @ rot)[touching]
        in_order = _in_order(arm[touching][:, None, :], rot.T[None], _FMA_COLUMN)
        if np.array_equal(numpy_point, in_order):
            assert np.array_equal(point[touching], numpy_point)


def test_assembly_wrench_kernel_is_newton_euler_as_numpy_wrote_it():
    rng = np.random.default_rng(5)
    row = np.array([0, 1, 2, 2, 3, 3, 4, 4, 5, 5], dtype=np.int64)
    mass = rng.uniform(0.2, 3.0, 10)
    gravity = np.array([0.0, 0.0, -9.80665])
    for mean_arm in (True, False):
        for _ in range(50):
            com0, com1, p0, p1, h0, h1 = rng.normal(size=(6, 10, 3))
            mount0, mount1, contact_f, contact_t = rng.normal(size=(4, 6, 3))
            base = _packed(rng)
            force, torque = contact_f.copy(), contact_t.copy()
            fb, tb = np.empty((6, 3)), np.empty((6, 3))
            wk.assembly_wrench_kernel(
                com0,
                mount0,
                com1,
                mount1,
                mean_arm,
                p0,
                p1,
                h0,
                h1,
                0.01,
                mass,
                row,
                gravity,
                force,
                torque,
                base,
                fb,
                tb,
            )
            if mean_arm:
                arm = 0.5 * (com0 - mount0[row]) + 0.5 * (com1 - mount1[row])
            else:
                arm = com0 - mount0[row]
            weight = mass[:, None] * gravity
            inertial = (p1 - p0) / 0.01
            inertial_moment = (h1 - h0) / 0.01 + np.cross(arm, inertial)
            want_f, want_t = contact_f.copy(), contact_t.copy()
            np.add.at(want_f, row, weight - inertial)
            np.add.at(want_t, row, np.cross(arm, weight) - inertial_moment)
            assert np.array_equal(force, want_f)  # elementwise, in the links' order
            assert np.array_equal(torque, want_t)
            rot = base[0:9].reshape(3, 3)
            rot_x = _exact(rot).T[None, :, :]
            _assert_bounded(fb, want_f @ rot, _dots(_exact(want_f)[:, None, :], rot_x))
            _assert_bounded(tb, want_t @ rot, _dots(_exact(want_t)[:, None, :], rot_x))
            for got, want in ((fb, want_f), (tb, want_t)):
                if np.array_equal(
                    want @ rot, _in_order(want[:, None, :], rot.T[None], _FMA_COLUMN)
                ):
                    assert np.array_equal(got, want @ rot)


def test_point_velocity_kernel_against_exact_arithmetic():
    rng = np.random.default_rng(6)
    for _ in range(300):
        base, point = _packed(rng), rng.normal(0, 0.3, 3)
        om = rng.normal(size=3)
        out = om.copy()
        wk.point_velocity_kernel(base, point, out)
        rot = base[0:9].reshape(3, 3)
        numpy = base[12:15] + _cross3(om, rot @ point)
        ref = _exact(base[12:15]) + _cross3(_exact(om), _dots(_exact(rot), _exact(point)))
        _assert_bounded(out, numpy, ref)
        if np.array_equal(rot @ point, _in_order(rot, point, _FMA_ROW)):
            assert np.array_equal(out, numpy)

"""The world's compiled readout kernels against independent references.

Each kernel replaces a sequence of numpy calls (and BLAS/einsum contractions) with one compiled
pass meant to give the same bits. The references here are numpy itself (the expressions the
kernels replaced) and exact rational arithmetic for the fused multiply-add; if this numpy or
its BLAS evaluates a contraction in another order (another machine, another OpenBLAS kernel),
the equality tests say so: the simulator's numbers then differ from a numpy evaluation in the
last bit, which only matters for comparing logs bit for bit across machines.
"""

from __future__ import annotations

from fractions import Fraction

import numba
import numpy as np
import pytest

from amr_tool.sim import world as w

pytestmark = pytest.mark.sim


def _unit_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


@numba.njit
def _fma_array(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    out = np.empty_like(a)
    for i in range(a.shape[0]):
        out[i] = w._fma(a[i], b[i], c[i])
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


def test_base_state_kernel_is_the_numpy_expressions_bit_for_bit():
    rng = np.random.default_rng(1)
    offset = rng.normal(0, 0.1, 3)
    for q in _unit_quats(rng, 300):
        com, v, om = rng.normal(size=(3, 3))
        raw = np.concatenate([com, q, v, om])
        out = np.empty(21)
        w._base_state_kernel(raw, offset, out)
        rot = w.quat_xyzw_to_matrix(q)
        offset_world = rot @ offset
        v_world = v - w.cross3(om, offset_world)
        assert np.array_equal(out[0:9].reshape(3, 3), rot)
        assert np.array_equal(out[9:12], com - offset_world)
        assert np.array_equal(out[12:15], v_world)
        assert np.array_equal(out[15:18], rot.T @ v_world)
        assert np.array_equal(out[18:21], rot.T @ om)


def _packed(rng: np.random.Generator) -> np.ndarray:
    out = np.empty(21)
    raw = np.concatenate([rng.normal(size=3), _unit_quats(rng, 1)[0], rng.normal(size=6)])
    w._base_state_kernel(raw, rng.normal(0, 0.1, 3), out)
    return out


def test_assembly_motion_kernel_is_the_numpy_expressions_bit_for_bit():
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
        w._assembly_motion_kernel(
            links, index, inertia, mass, base, mount_pos, com, momentum, spin, mount
        )
        sel = links[index]
        rot = np.array([w.quat_xyzw_to_matrix(q) for q in sel[:, 3:7]])
        local_w = np.einsum("nji,nj->ni", rot, np.ascontiguousarray(sel[:, 10:13]))
        assert np.array_equal(spin, np.einsum("nij,nj->ni", rot, inertia * local_w))
        assert np.array_equal(com, sel[:, 0:3])
        assert np.array_equal(momentum, mass[:, None] * sel[:, 7:10])
        base_rot = base[0:9].reshape(3, 3)
        assert np.array_equal(mount, base[9:12] + mount_pos @ base_rot.T)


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
        w._window_sums_kernel(data, counts, poses, offset, mount_pos, row_of_link, force, moment)
        # numpy: the expressions the kernel replaced
        rot = np.array([w.quat_xyzw_to_matrix(q) for q in poses[:, 3:7]])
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
        assert np.array_equal(force, want_f)
        assert np.array_equal(moment, want_m)


def test_contact_kernel_matches_the_per_point_sums_and_leaves_nan_without_contact():
    rng = np.random.default_rng(4)
    row_of_link = np.array([-1, 0, 1, 2, 3, 4, 5], dtype=np.int64)
    for _ in range(50):
        data = rng.normal(size=(20, 16))
        data[:, 0] = rng.choice([-1, 0, 1, 2, 3, 5], 20)  # link 4 (row 4) never touches
        base = _packed(rng)
        force, point, n_points = np.empty((6, 3)), np.empty((6, 3)), np.zeros(6, dtype=np.int64)
        w._contact_sums_kernel(data, row_of_link, base, force, point, n_points)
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
        assert np.array_equal(force, fw @ rot)
        assert np.array_equal(point, (pw - base[9:12]) @ rot, equal_nan=True)
        assert np.isnan(point[4]).all() and n_points[4] == 0
        assert np.array_equal(n_points, np.bincount(rows, minlength=6))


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
            w._assembly_wrench_kernel(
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
            rot = base[0:9].reshape(3, 3)
            assert np.array_equal(fb, want_f @ rot)
            assert np.array_equal(tb, want_t @ rot)


def test_point_velocity_kernel_is_the_numpy_expression_bit_for_bit():
    rng = np.random.default_rng(6)
    for _ in range(300):
        base, point = _packed(rng), rng.normal(0, 0.3, 3)
        om = rng.normal(size=3)
        out = om.copy()
        w._point_velocity_kernel(base, point, out)
        rot = base[0:9].reshape(3, 3)
        assert np.array_equal(out, base[12:15] + w.cross3(om, rot @ point))

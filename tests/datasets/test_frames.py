"""Quaternions, yaw, angle wrapping and SE(2) against scipy's rotations, closed forms, and
CPython's own float arithmetic."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from amr_tool.datasets import frames

FINITE = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


def _unit_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _homogeneous(yaw: float, t: np.ndarray) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, t[0]], [s, c, t[1]], [0.0, 0.0, 1.0]])


def test_yaw_is_scipys_zyx_yaw() -> None:
    q = _unit_quats(np.random.default_rng(1), 2000)
    want = Rotation.from_quat(q).as_euler("ZYX")[:, 0]  # scipy's quaternions are xyzw
    got = frames.yaw_from_quat_xyzw(q[:, 0], q[:, 1], q[:, 2], q[:, 3])
    np.testing.assert_allclose(np.angle(np.exp(1j * (got - want))), 0.0, atol=1e-9)


def test_yaw_of_a_planar_quaternion_is_its_angle() -> None:
    yaw = np.linspace(-np.pi + 1e-9, np.pi - 1e-9, 1001)
    q = frames.quat_xyzw_from_yaw(yaw)
    got = frames.yaw_from_quat_xyzw(q[:, 0], q[:, 1], q[:, 2], q[:, 3])
    np.testing.assert_allclose(got, yaw, atol=1e-12)


def test_yaw_of_arrays_equals_yaw_of_each_row_as_python_floats() -> None:
    """The simulator takes yaw per control step from Python floats, a replay over the whole
    logged columns: the same bits (numpy's arctan2 both times; libm's differs)."""
    rng = np.random.default_rng(5)
    q = _unit_quats(rng, 5000)
    q[:1000, :2] = 0.0  # planar ones, as the logs hold
    q[1000:1010] = [0.0, 0.0, 0.0, -1.0]  # yaw +-pi
    q[1010] = np.nan
    want = np.array([float(frames.yaw_from_quat_xyzw(*(float(c) for c in row))) for row in q])
    got = frames.yaw_from_quat_xyzw(q[:, 0], q[:, 1], q[:, 2], q[:, 3])
    assert got.tobytes() == want.tobytes()


def test_quaternion_from_yaw_is_scipys() -> None:
    yaw = np.random.default_rng(2).uniform(-np.pi, np.pi, 500)
    want = Rotation.from_euler("z", yaw[:, None]).as_quat()
    want *= np.sign(want[:, 3:4])  # q and -q are the same rotation; ours has w >= 0 here
    np.testing.assert_allclose(frames.quat_xyzw_from_yaw(yaw), want, atol=1e-15)


def test_matrix_is_scipys() -> None:
    for q in _unit_quats(np.random.default_rng(3), 200):
        np.testing.assert_allclose(
            frames.matrix_from_quat_xyzw(q), Rotation.from_quat(q).as_matrix(), atol=1e-15
        )


@given(st.lists(FINITE, min_size=1, max_size=50))
def test_wrap_is_cpythons_float_remainder(angles: list[float]) -> None:
    """mod(a + pi, 2 pi) - pi: CPython's float % (its own fmod and sign fix-up) gives the
    same bits, and the result is a in [-pi, pi] up to whole turns."""
    got = frames.wrap_rad(np.array(angles))
    want = np.array([(a + math.pi) % (2.0 * math.pi) - math.pi for a in angles])
    assert got.tobytes() == want.tobytes()
    assert np.all((got >= -np.pi) & (got <= np.pi))
    turns = (np.array(angles) - got) / (2.0 * np.pi)
    np.testing.assert_allclose(turns, np.round(turns), atol=1e-6)


def test_wrap_of_a_scalar() -> None:
    assert float(frames.wrap_rad(3.0 * np.pi / 2.0)) == pytest.approx(-np.pi / 2.0)
    assert float(frames.wrap_rad(-np.pi)) == -np.pi


def test_wrap_rad_of_long_arrays_is_numpys_mod_formula() -> None:
    """Long arrays go through a compiled loop; it must give np.mod's bits, signed zeros and
    non-finite values included, and land in [-pi, pi)."""
    rng = np.random.default_rng(3)
    special = [np.nan, np.inf, -np.inf, 0.0, -0.0, np.pi, -np.pi, 3 * np.pi, 1e300, -5e-324]
    x = np.concatenate([rng.normal(0.0, 20.0, 100_000), special]).reshape(-1, 2)
    got = frames.wrap_rad(x)
    with np.errstate(invalid="ignore"):
        expected = np.mod(x + np.pi, 2.0 * np.pi) - np.pi
    assert got.shape == x.shape
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(np.signbit(got), np.signbit(expected))
    finite = np.isfinite(got)
    assert np.all((got[finite] >= -np.pi) & (got[finite] < np.pi))


@given(FINITE, FINITE, st.floats(-10.0, 10.0), FINITE, FINITE, st.floats(-10.0, 10.0))
def test_se2_onto_moves_the_pose_onto_the_other(
    x0: float, y0: float, a0: float, x1: float, y1: float, a1: float
) -> None:
    pose, onto = np.array([x0, y0, a0]), np.array([x1, y1, a1])
    yaw, t = frames.se2_onto(pose, onto)
    tol = 1e-9 * (1.0 + abs(x0) + abs(y0) + abs(x1) + abs(y1))
    # as homogeneous matrices: T(onto) = M T(pose)
    want = _homogeneous(a1, onto[:2])
    np.testing.assert_allclose(_homogeneous(yaw, t) @ _homogeneous(a0, pose[:2]), want, atol=tol)
    moved = frames.apply_se2(pose[None, :], yaw, t)[0]
    np.testing.assert_allclose(moved[:2], onto[:2], atol=tol)
    assert moved[2] == pytest.approx(a1, abs=1e-12)


def test_apply_se2_is_the_homogeneous_product() -> None:
    rng = np.random.default_rng(4)
    poses = rng.normal(size=(100, 3))
    yaw, t = 0.8, np.array([1.5, -2.0])
    got = frames.apply_se2(poses, yaw, t)
    for p, g in zip(poses, got, strict=True):
        np.testing.assert_allclose(
            _homogeneous(yaw, t) @ _homogeneous(p[2], p[:2]), _homogeneous(g[2], g[:2]), atol=1e-12
        )


def test_rotate_into_heading_is_the_transposed_rotation() -> None:
    rng = np.random.default_rng(6)
    yaw, d = rng.uniform(-4, 4, 300), rng.normal(size=(300, 2))
    along, left = frames.rotate_into_heading(yaw, d[:, 0], d[:, 1])
    for k in range(300):
        r = _homogeneous(yaw[k], np.zeros(2))[:2, :2]
        np.testing.assert_allclose([along[k], left[k]], r.T @ d[k], atol=1e-14)

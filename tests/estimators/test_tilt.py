"""Tilt (issue 16 item 4): roll and pitch from the IMU orientation or the accelerometer, and the
wheel motion projected onto the horizontal plane, against scipy's rotations and a 3-D path on
an inclined plane differentiated numerically."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.robot import GRAVITY_MPS2
from amr_tool.estimators import ekf_prepare
from amr_tool.estimators.tilt import (
    Tilt,
    TiltSource,
    from_accelerometer,
    path_acceleration,
    published_orientation,
    roll_pitch_from_quat,
    tilt_of_imu,
)


def test_roll_and_pitch_of_quaternions_are_scipys_zyx_euler_angles() -> None:
    rng = np.random.default_rng(0)
    euler = np.column_stack(
        [rng.uniform(-np.pi, np.pi, 200), rng.uniform(-1.2, 1.2, 200), rng.uniform(-1, 1, 200)]
    )  # yaw, pitch, roll
    q = Rotation.from_euler("ZYX", euler).as_quat()  # xyzw
    roll, pitch = roll_pitch_from_quat(q)
    np.testing.assert_allclose(pitch, euler[:, 1], atol=1e-12)
    np.testing.assert_allclose(roll, euler[:, 2], atol=1e-12)


def _imu(t_ns: np.ndarray, accel: np.ndarray, gyro: np.ndarray, quat: np.ndarray) -> TopicData:
    cols = {f"linear_acceleration.{a}": accel[:, i] for i, a in enumerate("xyz")}
    cols |= {f"angular_velocity.{a}": gyro[:, i] for i, a in enumerate("xyz")}
    cols |= {f"orientation.{a}": quat[:, i] for i, a in enumerate("xyzw")}
    return TopicData(
        topic="/imu/data", msgtype="sensor_msgs/msg/Imu", log_time_ns=t_ns, stamp_ns=t_ns,
        columns=cols,
    )  # fmt: skip


def test_accelerometer_gives_roll_and_pitch_at_rest_and_ignores_accelerating_samples() -> None:
    """At rest on a slope the specific force is R^T (0, 0, g) (scipy's rotation): roll and
    pitch within the noise. During a forward acceleration of 1 m/s^2 (which changes |f| by only
    0.05 m/s^2 and would read as a 5.8 deg pitch) the wheels' path acceleration excludes the
    samples and the estimate holds."""
    rng = np.random.default_rng(1)
    n, dt = 1000, 0.01
    t_ns = (np.arange(n) * dt * 1e9).astype(np.int64)
    roll0, pitch0 = np.radians(3.0), np.radians(-8.0)
    R = Rotation.from_euler("ZYX", [[0.4, pitch0, roll0]] * n)
    f = R.inv().apply(np.array([0.0, 0.0, GRAVITY_MPS2]))
    a = np.where((t_ns * 1e-9 > 4.0) & (t_ns * 1e-9 < 6.0), 1.0, 0.0)
    f[:, 0] += a  # forward acceleration along body x
    f += rng.normal(0.0, 0.02, size=f.shape)
    gyro = rng.normal(0.0, 0.002, size=(n, 3))
    # the wheels' distance: s = integral of v, v = integral of a
    v = np.cumsum(a) * dt
    s = np.cumsum(v) * dt
    path_acc = path_acceleration(t_ns, t_ns, s, gyro[:, 2])
    common = {"accel_tolerance_mps2": 0.3, "gyro_tolerance_radps": 0.05, "time_constant_s": 0.5}
    roll, pitch, used = from_accelerometer(
        t_ns, f, gyro, path_accel_mps2=path_acc, path_tolerance_mps2=0.05, **common
    )
    settled = t_ns * 1e-9 > 2.0
    assert np.abs(pitch[settled] - pitch0).max() < np.radians(0.2)
    assert np.abs(roll[settled] - roll0).max() < np.radians(0.2)
    assert 0.6 < used < 0.8  # the accelerating 2 s and the window's edges are left out
    # Without the wheels' test the accelerating samples pass |f| ~ g and bias the pitch.
    _, pitch_blind, _ = from_accelerometer(t_ns, f, gyro, **common)
    assert np.abs(pitch_blind[settled] - pitch0).max() > np.radians(4.0)


def test_orientation_is_used_when_published_and_an_identity_placeholder_is_not() -> None:
    n = 50
    t_ns = (np.arange(n) * 1e7).astype(np.int64)
    pitch = np.radians(-10.0) + np.random.default_rng(2).normal(0.0, 0.005, n)  # AHRS noise
    euler = np.column_stack([np.ones(n), pitch, np.full(n, np.radians(2.0))])
    q = Rotation.from_euler("ZYX", euler).as_quat()
    f = np.tile([0.0, 0.0, GRAVITY_MPS2], (n, 1))  # a level accelerometer: disagrees on purpose
    gyro = np.zeros((n, 3))
    kw = {"accel_tolerance_mps2": 0.3, "gyro_tolerance_radps": 0.05, "time_constant_s": 0.5}
    kw["path_tolerance_mps2"] = 0.05
    tilt = tilt_of_imu(_imu(t_ns, f, gyro, q), TiltSource.AUTO, **kw)
    assert tilt is not None and tilt.source == "orientation"
    np.testing.assert_allclose(tilt.pitch_rad, pitch, atol=1e-12)
    placeholder = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    assert published_orientation(_imu(t_ns, f, gyro, placeholder)) is None
    # the placeholder turned into base_link by a rotated mount (roll +90, yaw -90) is constant
    turned = np.tile(Rotation.from_euler("xyz", [np.pi / 2, 0.0, -np.pi / 2]).as_quat(), (n, 1))
    assert published_orientation(_imu(t_ns, f, gyro, turned)) is None
    tilt = tilt_of_imu(_imu(t_ns, f, gyro, placeholder), TiltSource.AUTO, **kw)
    assert tilt is not None and tilt.source == "accelerometer"
    np.testing.assert_allclose(tilt.pitch_rad, 0.0, atol=1e-12)
    assert tilt_of_imu(_imu(t_ns, f, gyro, q), TiltSource.OFF, **kw) is None


@pytest.mark.parametrize("slope_deg", [5.0, 10.0, 20.0])
def test_projected_wheel_rates_give_the_horizontal_speed_and_heading_rate(slope_deg) -> None:
    """A robot circling on a plane inclined by slope_deg (no slip): its 3-D path is built in
    the plane's coordinates and rotated into the world with scipy; the horizontal speed and
    the heading rate d(yaw)/dt are taken by finite differences of that path. The wheel rates
    it would measure (body speed and body-z rate), projected with the body's roll and pitch,
    give those through the encoder model (v +- omega c) / r."""
    r, c = 0.1, 0.25
    slope = Rotation.from_euler("y", -np.radians(slope_deg))  # rising towards +x
    dt = 1e-4
    t = np.arange(0.0, 6.0, dt)
    v_b, w_b = 0.5, 0.4  # speed along body x and rate about body z (the plane's normal)
    phi = w_b * t  # heading in the plane
    p_plane = np.column_stack([v_b / w_b * np.sin(phi), v_b / w_b * (1 - np.cos(phi)), 0 * t])
    p_world = slope.apply(p_plane)
    body = slope * Rotation.from_euler("z", phi[:, None])
    yaw, pitch, roll = body.as_euler("ZYX").T
    v_true = np.hypot(*np.gradient(p_world[:, :2], dt, axis=0).T)  # horizontal speed
    yaw_rate = np.gradient(np.unwrap(yaw), dt)
    rates = np.tile([(v_b + w_b * c) / r, (v_b - w_b * c) / r], (len(t), 1))
    t_ns = (t * 1e9).astype(np.int64)
    tilt = Tilt(t_ns=t_ns, roll_rad=roll, pitch_rad=pitch, source="test", used_fraction=1.0)
    z, _ = ekf_prepare.project_wheel_rates(rates, np.ones(len(t)), tilt, t_ns)
    inner = slice(10, -10)
    v_est = r * 0.5 * (z[:, 0] + z[:, 1])
    w_est = r * 0.5 * (z[:, 0] - z[:, 1]) / c
    np.testing.assert_allclose(v_est[inner], v_true[inner], rtol=1e-6)
    np.testing.assert_allclose(w_est[inner], yaw_rate[inner], rtol=1e-5)
    # the projection matters: the body speed is off by v (1 - cos slope) at the climb
    assert np.abs(v_true - v_b).max() > 0.9 * v_b * (1.0 - np.cos(np.radians(slope_deg)))


def test_a_level_floor_gets_no_projection_below_the_minimum_tilt() -> None:
    """Roll and pitch below min_tilt_rad over the whole log: None (nothing projected); a 3 deg
    slope: projected."""
    n = 400
    t_ns = (np.arange(n) * 1e7).astype(np.int64)
    rng = np.random.default_rng(3)
    gyro = rng.normal(0.0, 0.002, size=(n, 3))
    none = np.zeros((n, 4))
    kw = {"accel_tolerance_mps2": 0.3, "gyro_tolerance_radps": 0.05, "time_constant_s": 0.5}
    kw |= {"path_tolerance_mps2": 0.05, "min_tilt_rad": np.radians(1.0)}
    for pitch_deg, projected in ((0.3, False), (3.0, True)):
        R = Rotation.from_euler("ZYX", [[0.0, np.radians(pitch_deg), 0.0]] * n)
        f = R.inv().apply(np.array([0.0, 0.0, GRAVITY_MPS2])) + rng.normal(0, 0.02, (n, 3))
        tilt = tilt_of_imu(_imu(t_ns, f, gyro, none), TiltSource.AUTO, **kw)
        assert (tilt is not None) == projected, pitch_deg

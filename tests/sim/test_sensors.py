"""Sensor models against their definitions: quantisation, gravity, noise statistics."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from amr_tool.datasets.robot import GRAVITY_MPS2, thesis_robot
from amr_tool.sim import sensors

pytestmark = pytest.mark.sim


def test_encoders_quantise_to_whole_counts():
    spec = thesis_robot().sensors.encoders
    rng = np.random.default_rng(0)
    truth = np.cumsum(rng.uniform(0, 0.05, size=(500, 2)), axis=0)
    out = sensors.encoders(truth, 0.01, spec)
    step = 2 * np.pi / spec.counts_per_rev
    # Positions are whole multiples of one count, never above the truth, less than a count below.
    np.testing.assert_allclose(
        out.position_rad / step, np.round(out.position_rad / step), atol=1e-9
    )
    assert np.all(out.position_rad <= truth + 1e-12)
    assert np.all(truth - out.position_rad < step)
    # Velocity from counts: a count difference over the period.
    np.testing.assert_allclose(out.velocity_radps[1:], np.diff(out.counts, axis=0) * step / 0.01)
    assert np.all(np.abs(out.velocity_radps[1:] - np.diff(truth, axis=0) / 0.01) < 2 * step / 0.01)


def test_accelerometer_at_rest_reads_plus_g_in_a_level_frame():
    n = 1000
    v = np.zeros((n + 1, 3))
    rot = np.broadcast_to(np.eye(3), (n, 3, 3))
    f = sensors.specific_force_mps2(v, rot, 0.005)
    np.testing.assert_allclose(f, np.tile([0.0, 0.0, GRAVITY_MPS2], (n, 1)))


def test_accelerometer_of_a_tilted_sensor_sees_gravity_rotated():
    # Rolled by +90 deg about x: the body y axis points up, so the floor's push reads on +y.
    c, s = np.cos(np.pi / 2), np.sin(np.pi / 2)
    map_from_body = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    f = sensors.specific_force_mps2(np.zeros((2, 3)), map_from_body.T[None], 0.005)
    np.testing.assert_allclose(f[0], [0.0, GRAVITY_MPS2, 0.0], atol=1e-12)


def test_accelerometer_sees_a_constant_acceleration():
    t = np.arange(11) * 0.005
    v = np.column_stack([2.0 * t, np.zeros_like(t), np.zeros_like(t)])
    f = sensors.specific_force_mps2(v, np.broadcast_to(np.eye(3), (10, 3, 3)), 0.005)
    np.testing.assert_allclose(f[:, 0], 2.0)


def test_gyro_noise_and_bias_statistics_match_the_specification():
    spec = thesis_robot().sensors.imu
    n, dt = 200_000, 1.0 / spec.rate_hz
    rng = np.random.default_rng(42)
    out = sensors.imu(rng, np.zeros((n, 3)), np.zeros((n, 3)), spec)
    noise = out.angular_velocity_radps - out.gyro_bias_radps
    # White noise: std = density / sqrt(dt) (independent of the code: the definition of a
    # density), within the chi-square spread of 600 k samples.
    expected_std = spec.gyro_noise_density_radps_per_sqrthz / np.sqrt(dt)
    assert noise.std() == pytest.approx(expected_std, rel=0.01)
    # Bias random walk: increments have std = walk density * sqrt(dt) and are uncorrelated.
    inc = np.diff(out.gyro_bias_radps, axis=0)
    assert inc.std() == pytest.approx(
        spec.gyro_bias_random_walk_radps2_per_sqrthz * np.sqrt(dt), rel=0.01
    )
    lag1 = np.corrcoef(inc[:-1, 0], inc[1:, 0])[0, 1]
    assert abs(lag1) < 0.01
    # The Allan variance of the raw signal at tau = dt is the white-noise variance.
    avar = 0.5 * np.mean(np.diff(out.angular_velocity_radps[:, 0]) ** 2)
    assert avar == pytest.approx(expected_std**2, rel=0.03)


def test_initial_bias_spread_matches_the_specification():
    spec = thesis_robot().sensors.imu
    b0 = np.array(
        [
            sensors.imu(
                np.random.default_rng(s), np.zeros((2, 3)), np.zeros((2, 3)), spec
            ).gyro_bias_radps[0]
            for s in range(2000)
        ]
    )
    assert b0.std() == pytest.approx(spec.gyro_bias_initial_std_radps, rel=0.05)


def test_same_seed_same_noise_and_noise_free_spec_is_exact():
    spec = thesis_robot().sensors.imu
    w = np.ones((50, 3))
    a = sensors.imu(np.random.default_rng(7), w, w, spec)
    b = sensors.imu(np.random.default_rng(7), w, w, spec)
    np.testing.assert_array_equal(a.angular_velocity_radps, b.angular_velocity_radps)
    quiet = dataclasses.replace(
        spec,
        gyro_noise_density_radps_per_sqrthz=0.0,
        gyro_bias_random_walk_radps2_per_sqrthz=0.0,
        gyro_bias_initial_std_radps=0.0,
        accel_noise_density_mps2_per_sqrthz=0.0,
        accel_bias_random_walk_mps3_per_sqrthz=0.0,
        accel_bias_initial_std_mps2=0.0,
    )
    c = sensors.imu(np.random.default_rng(7), w, w, quiet)
    np.testing.assert_array_equal(c.angular_velocity_radps, w)


def test_force_noise_has_the_specified_spread():
    spec = thesis_robot().sensors.force
    noise = sensors.force_noise_n(np.random.default_rng(1), (50_000, 6, 3), spec)
    assert noise.std() == pytest.approx(spec.noise_std_n, rel=0.01)
    assert abs(noise.mean()) < 0.01

"""Sensor models: pure numpy over whole sample arrays, seeded by the caller's generator.

Every function takes true signals sampled at the sensor's own rate and returns what the sensor
reports. Noise follows the usual continuous-time specification: white noise of density D gives
a per-sample standard deviation D / sqrt(dt); a bias random walk of density B adds B sqrt(dt) per
sample, starting from a draw of the initial bias standard deviation.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from amr_tool.datasets.robot import GRAVITY_MPS2, Encoders, ForceSensors, Imu


class EncoderReadout(NamedTuple):
    """counts : int64 (n, k); position_rad, velocity_radps : (n, k) from the counts."""

    counts: np.ndarray
    position_rad: np.ndarray
    velocity_radps: np.ndarray


class ImuReadout(NamedTuple):
    """Samples in imu_link axes (aligned with base_link), shape (n, 3) each."""

    angular_velocity_radps: np.ndarray
    linear_acceleration_mps2: np.ndarray
    gyro_bias_radps: np.ndarray
    accel_bias_mps2: np.ndarray


def encoders(position_rad: np.ndarray, dt_s: float, spec: Encoders) -> EncoderReadout:
    """Quantise true wheel angles (n, k) to whole counts; velocity by backward difference.

    The first velocity sample is 0 (no earlier count). Truncation towards -inf, as an
    incremental encoder counting edges reports the last edge passed.
    """
    position_rad = np.asarray(position_rad, dtype=np.float64)
    counts = np.floor(position_rad / spec.rad_per_count).astype(np.int64)
    quantised = counts * spec.rad_per_count
    velocity = np.zeros_like(quantised)
    velocity[1:] = np.diff(counts, axis=0) * spec.rad_per_count / dt_s
    return EncoderReadout(counts=counts, position_rad=quantised, velocity_radps=velocity)


def bias_random_walk(
    rng: np.random.Generator, n: int, dt_s: float, initial_std: float, walk_density: float
) -> np.ndarray:
    """A (n, 3) random-walk bias: b0 ~ N(0, initial_std^2), increments N(0, walk^2 dt)."""
    b0 = rng.normal(0.0, initial_std, size=(1, 3))
    steps = rng.normal(0.0, walk_density * np.sqrt(dt_s), size=(n, 3))
    steps[0] = 0.0
    return b0 + np.cumsum(steps, axis=0)


def white_noise(rng: np.random.Generator, n: int, dt_s: float, density: float) -> np.ndarray:
    """(n, 3) samples of white noise of the given density (unit / sqrt(Hz))."""
    return rng.normal(0.0, density / np.sqrt(dt_s), size=(n, 3))


def specific_force_mps2(
    velocity_world_mps: np.ndarray, base_from_map: np.ndarray, dt_s: float
) -> np.ndarray:
    """True accelerometer signal from the IMU point's world velocity.

    velocity_world_mps : (n + 1, 3), the IMU point's velocity at the sample instants and one
        interval before the first; the mean acceleration over each interval is what an IMU's
        integrating front end reports.
    base_from_map : (n, 3, 3) rotations at the sample instants.
    Returns (n, 3): R^T (a - g) with g = (0, 0, -9.80665), so at rest z reads +g.
    """
    accel_world = np.diff(velocity_world_mps, axis=0) / dt_s
    accel_world[:, 2] += GRAVITY_MPS2
    return np.einsum("nij,nj->ni", base_from_map, accel_world)


class ImuNoise(NamedTuple):
    """Additive IMU noise drawn up front, (n, 3) each: biases and white noise."""

    gyro_bias_radps: np.ndarray
    accel_bias_mps2: np.ndarray
    gyro_white_radps: np.ndarray
    accel_white_mps2: np.ndarray


def imu_noise(rng: np.random.Generator, n: int, spec: Imu) -> ImuNoise:
    """The noise of n IMU samples at `spec.rate_hz`, drawn in the order `imu` draws it."""
    dt = 1.0 / spec.rate_hz
    gyro_bias = bias_random_walk(
        rng, n, dt, spec.gyro_bias_initial_std_radps, spec.gyro_bias_random_walk_radps2_per_sqrthz
    )
    accel_bias = bias_random_walk(
        rng, n, dt, spec.accel_bias_initial_std_mps2, spec.accel_bias_random_walk_mps3_per_sqrthz
    )
    gyro_white = white_noise(rng, n, dt, spec.gyro_noise_density_radps_per_sqrthz)
    accel_white = white_noise(rng, n, dt, spec.accel_noise_density_mps2_per_sqrthz)
    return ImuNoise(gyro_bias, accel_bias, gyro_white, accel_white)


def imu_with_noise(
    angular_velocity_radps: np.ndarray, specific_force_true_mps2: np.ndarray, noise: ImuNoise
) -> ImuReadout:
    """True signals (n, 3) plus rows of pre-drawn noise (n, 3): the same sums as `imu`, so a
    run processed in blocks reads what one call over the whole run reads
    (tests/sim/test_streaming.py)."""
    gyro = angular_velocity_radps + noise.gyro_bias_radps + noise.gyro_white_radps
    accel = specific_force_true_mps2 + noise.accel_bias_mps2 + noise.accel_white_mps2
    return ImuReadout(
        angular_velocity_radps=gyro,
        linear_acceleration_mps2=accel,
        gyro_bias_radps=noise.gyro_bias_radps,
        accel_bias_mps2=noise.accel_bias_mps2,
    )


def imu(
    rng: np.random.Generator,
    angular_velocity_radps: np.ndarray,
    specific_force_true_mps2: np.ndarray,
    spec: Imu,
) -> ImuReadout:
    """Gyro and accelerometer with white noise and bias random walk, at `spec.rate_hz`.

    angular_velocity_radps, specific_force_true_mps2 : (n, 3) true values in imu_link axes.
    """
    noise = imu_noise(rng, angular_velocity_radps.shape[0], spec)
    return imu_with_noise(angular_velocity_radps, specific_force_true_mps2, noise)


def force_noise_n(
    rng: np.random.Generator, shape: tuple[int, ...], spec: ForceSensors
) -> np.ndarray:
    """Additive white force-sensor noise of `spec.noise_std_n`, any shape (e.g. (n, 6, 3))."""
    return rng.normal(0.0, spec.noise_std_n, size=shape)

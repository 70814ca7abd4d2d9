"""Synthetic logs against closed forms, an ODE solver, finite differences and static balance."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import read_log
from amr_tool.datasets.robot import (
    GRAVITY_MPS2,
    WHEELS,
    Payload,
    Robot,
    Wheel,
    mount_positions_m,
    thesis_robot,
)
from amr_tool.datasets.synthetic import (
    SyntheticConfig,
    TopicColumns,
    TwistProfile,
    integrate,
    make_profile,
    sprung_body,
    static_mount_loads_n,
    synthetic_topics,
    write_synthetic_log,
)
from amr_tool.errors import UsageError


def _noise_free(robot: Robot) -> Robot:
    s = robot.sensors
    imu = dataclasses.replace(
        s.imu,
        gyro_noise_density_radps_per_sqrthz=0.0,
        gyro_bias_random_walk_radps2_per_sqrthz=0.0,
        gyro_bias_initial_std_radps=0.0,
        accel_noise_density_mps2_per_sqrthz=0.0,
        accel_bias_random_walk_mps3_per_sqrthz=0.0,
        accel_bias_initial_std_mps2=0.0,
    )
    force = dataclasses.replace(s.force, noise_std_n=0.0)
    return dataclasses.replace(robot, sensors=dataclasses.replace(s, imu=imu, force=force))


def _topics(robot: Robot, config: SyntheticConfig) -> dict[str, TopicColumns]:
    return {tc.topic: tc for tc in synthetic_topics(robot, config)}


def test_steady_circle_matches_the_closed_form() -> None:
    v, radius = 0.8, 2.0
    t_knots = np.linspace(0.0, 30.0, 301)
    profile = TwistProfile(t_s=t_knots, v_mps=np.full(301, v), omega_radps=np.full(301, v / radius))
    t = np.linspace(0.0, 30.0, 1237)
    traj = integrate(profile, t)
    w = v / radius
    np.testing.assert_allclose(traj.x_m, radius * np.sin(w * t), atol=1e-12)
    np.testing.assert_allclose(traj.y_m, radius * (1 - np.cos(w * t)), atol=1e-12)
    np.testing.assert_allclose(traj.yaw_rad, w * t, atol=1e-12)
    np.testing.assert_allclose(traj.distance_m, v * t, atol=1e-12)


def test_figure_eight_matches_an_ode_solver() -> None:
    fine = make_profile(SyntheticConfig(duration_s=40.0, profile="figure_eight"))
    # It is a figure eight: both turning directions, starting and ending at rest.
    assert fine.omega_radps.max() > 0.3 and fine.omega_radps.min() < -0.3
    assert fine.v_mps[0] == 0.0 and fine.v_mps[-1] == pytest.approx(0.0, abs=1e-12)
    # The same shape on 0.5 s knots, solved knot interval by knot interval (smooth inside).
    tk = np.arange(0.0, 40.01, 0.5)
    profile = TwistProfile(
        t_s=tk,
        v_mps=np.interp(tk, fine.t_s, fine.v_mps),
        omega_radps=np.interp(tk, fine.t_s, fine.omega_radps),
    )
    state = np.zeros(3)
    expected = [state]
    for j in range(len(tk) - 1):
        a = (profile.v_mps[j + 1] - profile.v_mps[j]) / 0.5
        b = (profile.omega_radps[j + 1] - profile.omega_radps[j]) / 0.5

        def rhs(t: float, x: np.ndarray, j: int = j, a: float = a, b: float = b) -> np.ndarray:
            tau = t - tk[j]
            v = profile.v_mps[j] + a * tau
            return np.array([v * np.cos(x[2]), v * np.sin(x[2]), profile.omega_radps[j] + b * tau])

        sol = solve_ivp(rhs, (tk[j], tk[j + 1]), state, method="DOP853", rtol=1e-13, atol=1e-13)
        state = sol.y[:, -1]
        expected.append(state)
    ref = np.array(expected)
    traj = integrate(profile, tk)
    np.testing.assert_allclose(traj.x_m, ref[:, 0], atol=1e-10)
    np.testing.assert_allclose(traj.y_m, ref[:, 1], atol=1e-10)
    np.testing.assert_allclose(traj.yaw_rad, ref[:, 2], atol=1e-10)
    assert np.ptp(traj.y_m) > 1.0  # it really went somewhere


def test_accelerometer_is_the_second_derivative_of_the_imu_point() -> None:
    robot = _noise_free(thesis_robot())
    config = SyntheticConfig(duration_s=12.0, profile="figure_eight", speed_mps=0.7)
    imu = _topics(robot, config)[topics.IMU]
    t = (imu.t_ns - config.start_ns) * 1e-9
    inner = (t > 0.1) & (t < 11.9)
    t = t[inner][::7]
    acc = np.stack(
        [imu.columns[f"linear_acceleration.{a}"][inner][::7] for a in "xyz"],
        axis=1,
    )
    px, py, _ = robot.sensors.imu.position_m
    profile = make_profile(config)
    h = 1e-3

    def imu_world(ts: np.ndarray) -> np.ndarray:
        tr = integrate(profile, ts)
        c, s = np.cos(tr.yaw_rad), np.sin(tr.yaw_rad)
        return np.stack([tr.x_m + c * px - s * py, tr.y_m + s * px + c * py], axis=1)

    a_world = (imu_world(t + h) - 2 * imu_world(t) + imu_world(t - h)) / h**2
    yaw = integrate(profile, t).yaw_rad
    c, s = np.cos(yaw), np.sin(yaw)
    a_body = np.stack(
        [c * a_world[:, 0] + s * a_world[:, 1], -s * a_world[:, 0] + c * a_world[:, 1]], axis=1
    )
    # Central second differences (h = 1 ms) of the exact trajectory: measured 1.2e-6 m/s^2
    # apart (the difference's truncation error where the twist bends at knots).
    np.testing.assert_allclose(acc[:, :2], a_body, atol=5e-6)
    np.testing.assert_allclose(acc[:, 2], GRAVITY_MPS2)
    gyro_z = imu.columns["angular_velocity.z"][inner][::7]
    np.testing.assert_allclose(gyro_z, np.interp(t, profile.t_s, profile.omega_radps), atol=1e-12)


def test_imu_noise_has_the_specified_density() -> None:
    robot = thesis_robot()
    imu_spec = dataclasses.replace(
        robot.sensors.imu,
        gyro_bias_random_walk_radps2_per_sqrthz=0.0,
        gyro_bias_initial_std_radps=0.0,
    )
    robot = dataclasses.replace(robot, sensors=dataclasses.replace(robot.sensors, imu=imu_spec))
    config = SyntheticConfig(duration_s=60.0, profile="straight", seed=3)
    imu = _topics(robot, config)[topics.IMU]
    gyro_x = imu.columns["angular_velocity.x"]
    expected = imu_spec.gyro_noise_density_radps_per_sqrthz * np.sqrt(imu_spec.rate_hz)
    assert np.std(gyro_x) == pytest.approx(expected, rel=0.05)  # 12,001 samples: 0.6 % std error


def test_encoders_are_quantised_wheel_angles() -> None:
    robot = thesis_robot()
    config = SyntheticConfig(duration_s=20.0, profile="circle", speed_mps=0.6, radius_m=1.0)
    js = _topics(robot, config)[topics.JOINT_STATES]
    assert js.names == topics.DRIVE_JOINTS
    pos = js.columns["position"]
    step = robot.sensors.encoders.rad_per_count
    counts = pos / step
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    t = (js.t_ns - config.start_ns) * 1e-9
    traj = integrate(make_profile(config), t)
    r, c = robot.geometry.drive_wheel_radius_m, robot.geometry.half_track_m
    # Odometry from the counts: distance and heading within one count of the truth.
    distance = r * (pos[:, 0] + pos[:, 1]) / 2
    heading = r * (pos[:, 0] - pos[:, 1]) / (2 * c)
    assert np.max(np.abs(distance - traj.distance_m)) <= r * step
    assert np.max(np.abs(heading - traj.yaw_rad)) <= r * step / c
    # The right wheel is outside on a left (positive) turn.
    assert pos[-1, 0] > pos[-1, 1]


def test_static_loads_balance_the_sprung_mass() -> None:
    robot = thesis_robot().with_payload(
        Payload(mass_kg=20.0, position_m=(0.40, 0.20), size_m=(0.3, 0.3, 0.2))
    )
    loads = static_mount_loads_n(robot)
    mass, com = sprung_body(robot)
    p = mount_positions_m(robot)
    assert loads.sum() == pytest.approx(mass * GRAVITY_MPS2, rel=1e-12)
    assert p[:, 0] @ loads / loads.sum() == pytest.approx(com[0], abs=1e-12)
    assert p[:, 1] @ loads / loads.sum() == pytest.approx(com[1], abs=1e-12)
    assert np.all(loads > 0)
    # Independently: a rigid plate on six springs, solved for sink and tilts directly.
    k = np.array(
        [
            robot.caster_contact.stiffness_n_per_m
            if w.is_caster
            else robot.drive_contact.stiffness_n_per_m
            for w in WHEELS
        ]
    )
    basis = np.stack([np.ones(6), p[:, 1], -p[:, 0]], axis=1)  # sink, roll, pitch
    stiffness = basis.T @ (k[:, None] * basis)
    weight = mass * GRAVITY_MPS2
    load_vector = np.array([weight, weight * com[1], -weight * com[0]])
    q = np.linalg.solve(stiffness, load_vector)
    np.testing.assert_allclose(loads, k * (basis @ q), rtol=1e-10)


def test_unloaded_thesis_robot_is_symmetric_left_right() -> None:
    loads = dict(zip(WHEELS, static_mount_loads_n(thesis_robot()), strict=True))
    assert loads[Wheel.RIGHT_DRIVE] == pytest.approx(loads[Wheel.LEFT_DRIVE])
    assert loads[Wheel.FRONT_RIGHT_CASTER] == pytest.approx(loads[Wheel.FRONT_LEFT_CASTER])


def test_log_round_trip_and_rates(tmp_path: Path) -> None:
    robot = thesis_robot()
    config = SyntheticConfig(duration_s=4.0, seed=11)
    path = tmp_path / "syn.mcap"
    counts = write_synthetic_log(path, robot, config)
    log = read_log(path)
    assert not log.damaged and not log.warnings
    expected = _topics(robot, config)
    assert set(log.topics) == set(expected) == set(counts)
    for topic, tc in expected.items():
        td = log.topics[topic]
        np.testing.assert_array_equal(td.stamp_ns, tc.t_ns)
        for name, values in tc.columns.items():
            np.testing.assert_array_equal(td.column(name), values)
        assert td.frame_id == tc.frame_id
    assert counts[topics.IMU] == 4 * 200 + 1
    assert counts[topics.JOINT_STATES] == 4 * 100 + 1
    assert log.metadata[topics.META_ROBOT]["toml"] == robot.source
    assert log.metadata[topics.META_RUN]["seed"] == "11"
    # At rest (the first sample) the mount z forces carry the sprung weight, within noise.
    fz = sum(log.topics[t].column("wrench.force.z")[0] for t in topics.MOUNT_WRENCHES)
    mass, _ = sprung_body(robot)
    assert fz == pytest.approx(
        mass * GRAVITY_MPS2, abs=6 * robot.sensors.force.noise_std_n * 6**0.5
    )


def test_seed_reproduces_and_changes_the_noise() -> None:
    robot = thesis_robot()
    a = _topics(robot, SyntheticConfig(duration_s=2.0, seed=1))[topics.IMU]
    b = _topics(robot, SyntheticConfig(duration_s=2.0, seed=1))[topics.IMU]
    c = _topics(robot, SyntheticConfig(duration_s=2.0, seed=2))[topics.IMU]
    gyro = "angular_velocity.z"
    np.testing.assert_array_equal(a.columns[gyro], b.columns[gyro])
    assert not np.array_equal(a.columns[gyro], c.columns[gyro])


def test_bad_config_is_a_usage_error() -> None:
    with pytest.raises(UsageError, match="profile"):
        SyntheticConfig(profile="spiral")
    with pytest.raises(UsageError, match="duration_s"):
        SyntheticConfig(duration_s=0.0)

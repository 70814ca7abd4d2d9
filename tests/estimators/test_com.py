"""Centre of mass from mount loads: rigid-body loads with a known answer, and the simulator.

The synthetic loads are built from Newton-Euler for the sensed body (chassis + payload) with the
vertical loads acting at points of our choosing (caster loads at the contact point, trail behind
the pivot), distributed by a minimum-norm solve, then reported as a sensor would: force at the
mount plus the moment of moving it there. The estimator never sees those points.
"""

from __future__ import annotations

import numpy as np
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.robot import (
    GRAVITY_MPS2,
    WHEELS,
    Payload,
    com_in_base_m,
    mount_positions_m,
    rigid_bodies,
    thesis_robot,
    total_mass_kg,
)
from amr_tool.estimators import com, com_windows
from amr_tool.estimators.base import AnalysisInputs

PAYLOAD = Payload(mass_kg=20.0, position_m=(0.4, 0.2), size_m=(0.3, 0.3, 0.2))
RATE_HZ = 100.0


def _td(topic: str, t_ns: np.ndarray, columns: dict[str, np.ndarray], names=()) -> TopicData:
    return TopicData(
        topic=topic,
        msgtype=topics.TOPIC_TYPES.get(topic, ""),
        log_time_ns=t_ns,
        stamp_ns=t_ns,
        columns=columns,
        names=tuple(names),
    )


def synthetic_loads(
    robot,
    sensed_com_m: np.ndarray,
    sensed_mass_kg: float,
    accel_mps2: np.ndarray,
    *,
    rng: np.random.Generator,
    noise_n: float = 0.5,
    motor_reaction: bool = True,
) -> AnalysisInputs:
    """Mount wrenches (and matching wheel speeds, efforts, IMU) for a body with accel (N, 2)."""
    n = accel_mps2.shape[0]
    t_ns = np.arange(n, dtype=np.int64) * round(1e9 / RATE_HZ)
    mounts = mount_positions_m(robot)
    trail = robot.geometry.caster_trail_m
    act = mounts.copy()
    act[2:, 0] -= trail  # casters trailing: loads act at the contact point
    act[:, 2] = 0.0
    s = sensed_mass_kg * np.column_stack([accel_mps2, np.full(n, GRAVITY_MPS2)])
    m = np.cross(sensed_com_m[None, :], s)  # required moment about o'
    # Horizontal forces: the drive wheels push (at mount height z = 0, no moment about x or y).
    fx = np.zeros((n, 6))
    fy = np.zeros((n, 6))
    fx[:, :2] = s[:, :1] / 2
    fy[:, :2] = s[:, 1:2] / 2
    # Drive torque that produces the drive wheels' push: tau = r F_x (no losses here); the
    # motors push back on the chassis with -tau about y.
    r = robot.geometry.drive_wheel_radius_m
    tau = r * fx[:, :2]
    # Vertical loads at the action points: sum = S_z, and the x and y moments as required
    # (the y moment net of the motors' reaction).
    a = np.vstack([np.ones(6), act[:, 1], -act[:, 0]])
    rhs = np.column_stack([s[:, 2], m[:, 0], m[:, 1] + tau.sum(axis=1)])
    fz = (np.linalg.pinv(a) @ rhs.T).T
    force = np.stack([fx, fy, fz], axis=2)
    torque = np.cross((act - mounts)[None, :, :], force)
    if motor_reaction:
        torque[:, :2, 1] -= tau
    force = force + rng.normal(0, noise_n, force.shape)
    inputs_mounts = {
        w: _td(
            topics.mount_wrench_topic(w),
            t_ns,
            {
                **{f"wrench.force.{ax}": force[:, i, k] for k, ax in enumerate("xyz")},
                **{f"wrench.torque.{ax}": torque[:, i, k] for k, ax in enumerate("xyz")},
            },
        )
        for i, w in enumerate(WHEELS)
    }
    # Wheel speeds consistent with the longitudinal acceleration, from rest.
    v = np.cumsum(accel_mps2[:, 0]) / RATE_HZ
    wheel = np.column_stack([v, v]) / r
    js = _td(
        topics.JOINT_STATES,
        t_ns,
        {"position": np.cumsum(wheel, 0) / RATE_HZ, "velocity": wheel, "effort": tau},
        topics.DRIVE_JOINTS,
    )
    imu = _td(
        topics.IMU,
        t_ns,
        {
            "angular_velocity.z": np.zeros(n),
            "linear_acceleration.x": accel_mps2[:, 0],
            "linear_acceleration.y": accel_mps2[:, 1],
            "linear_acceleration.z": np.full(n, GRAVITY_MPS2),
        },
    )
    return AnalysisInputs(robot=robot, joint_states=js, imu=imu, mount_wrenches=inputs_mounts)


def _accel_profile() -> np.ndarray:
    """2 s rest, then 1 s blocks of a_x = +-0.8, +-0.4 m/s^2 and a_y = +-0.5 (0.5 s windows)."""
    blocks = [(0.0, 0.0)] * 2 + [(0.8, 0), (-0.8, 0), (0.4, 0), (-0.4, 0), (0, 0.5), (0, -0.5)]
    return np.concatenate([np.tile(b, (round(RATE_HZ), 1)) for b in blocks])


def test_recovers_com_height_and_mass_from_rigid_body_loads() -> None:
    robot = thesis_robot().with_payload(PAYLOAD)
    sensed = np.array([0.12, -0.07, 0.09])
    inputs = synthetic_loads(robot, sensed, 80.0, _accel_profile(), rng=np.random.default_rng(3))
    ws = com_windows.window_sums(inputs, robot, com_windows.ComParams())
    est = com.estimate_com(robot, ws.s_n, ws.m_nm)
    assert est.height_observed
    np.testing.assert_allclose(est.sensed_com_m, sensed, atol=1e-3)
    assert abs(est.sensed_mass_kg - 80.0) < 0.01
    # The standard errors are honest: the truth lies within 4 of them.
    assert np.all(np.abs(est.sensed_com_m - sensed) < 4 * est.com_std_m * est.total_mass_kg / 80.0)


def test_apparent_shift_is_minus_height_times_a_over_g() -> None:
    """The thesis's load-weighted mean moves by -h a/g while accelerating (its omission)."""
    robot = thesis_robot()
    sensed = np.array([0.0, 0.0, 0.15])
    inputs = synthetic_loads(
        robot, sensed, 60.0, _accel_profile(), rng=np.random.default_rng(4), noise_n=0.0
    )
    table = com.run(inputs).tables()["windows"]
    slope_x = np.polyfit(table["ax_over_g"], table["apparent_x_m"], 1)[0]
    slope_y = np.polyfit(table["ay_over_g"], table["apparent_y_m"], 1)[0]
    assert slope_x == pytest.approx(-0.15, abs=1e-6)
    assert slope_y == pytest.approx(-0.15, abs=1e-6)
    np.testing.assert_allclose(table["sensed_corrected_x_m"], 0.0, atol=1e-6)


def test_whole_robot_com_and_payload_mass_match_the_description() -> None:
    """Loads from the description's own sensed body give its whole-robot CoM and payload mass."""
    robot = thesis_robot().with_payload(PAYLOAD)
    chassis = np.asarray(robot.mass.chassis_com_m)
    payload_com = np.array([0.4, 0.2, robot.geometry.tray_top_m + 0.1])
    m_s = robot.mass.chassis_kg + PAYLOAD.mass_kg
    sensed = (robot.mass.chassis_kg * chassis + PAYLOAD.mass_kg * payload_com) / m_s
    inputs = synthetic_loads(robot, sensed, m_s, _accel_profile(), rng=np.random.default_rng(5))
    result = com.run(inputs)
    np.testing.assert_allclose(result.to_metrics()["com_m"], com_in_base_m(robot), atol=1e-3)
    assert result.to_metrics()["total_mass_kg"] == pytest.approx(total_mass_kg(robot), abs=0.01)
    assert result.to_metrics()["payload_mass_kg"] == pytest.approx(20.0, abs=0.01)
    assert result.to_metrics()["from"] == "rest"
    windows = result.tables()["windows"]
    np.testing.assert_allclose(windows["corrected_x_m"], com_in_base_m(robot)[0], atol=1e-3)
    np.testing.assert_allclose(windows["corrected_y_m"], com_in_base_m(robot)[1], atol=1e-3)
    assert result.to_metrics()["height_m"] == pytest.approx(com_in_base_m(robot)[2], abs=0.005)


def test_rest_windows_come_from_wheel_speeds_and_imu() -> None:
    robot = thesis_robot()
    inputs = synthetic_loads(
        robot, np.array([0, 0, 0.05]), 60.0, _accel_profile(), rng=np.random.default_rng(6)
    )
    kinds = com.run(inputs).tables()["windows"]["kind"].tolist()
    assert kinds[:4] == ["rest"] * 4
    # The a_x blocks (windows 4 to 11); the a_y blocks that follow slide sideways without wheel
    # speed or yaw rate, which no robot does, so they are not asked about.
    assert "rest" not in kinds[4:12]


def test_missing_motor_reaction_is_detected_and_added() -> None:
    robot = thesis_robot()
    sensed = np.array([0.05, 0.02, 0.12])
    kwargs = {"rng": np.random.default_rng(7), "noise_n": 0.0}
    accel = _accel_profile()
    with_reaction = synthetic_loads(robot, sensed, 60.0, accel, motor_reaction=True, **kwargs)
    without = synthetic_loads(robot, sensed, 60.0, accel, motor_reaction=False, **kwargs)
    a = com_windows.mount_columns(with_reaction.mount_wrenches, with_reaction.joint_states)
    b = com_windows.mount_columns(without.mount_wrenches, without.joint_states)
    assert (a.motor_reaction, b.motor_reaction) == ("in_sensor", "added")
    np.testing.assert_allclose(np.array(a.torque_nm), np.array(b.torque_nm), atol=1e-12)


def test_skips_without_a_mount_topic_and_counts_nans() -> None:
    robot = thesis_robot()
    inputs = synthetic_loads(
        robot, np.zeros(3), 60.0, _accel_profile(), rng=np.random.default_rng(8)
    )
    partial = dict(inputs.mount_wrenches)
    del partial[WHEELS[4]]
    skipped = com.run(AnalysisInputs(robot=robot, mount_wrenches=partial))
    assert skipped.skipped == f"needs {topics.mount_wrench_topic(WHEELS[4])} ({topics.WRENCH_TYPE})"
    data = inputs.mount_wrenches[WHEELS[0]]
    fz = data.columns["wrench.force.z"].copy()
    fz[[10, 20, 30]] = np.nan
    damaged = dict(inputs.mount_wrenches)
    damaged[WHEELS[0]] = _td(data.topic, data.stamp_ns, {**data.columns, "wrench.force.z": fz})
    result = com.run(
        AnalysisInputs(robot=robot, joint_states=inputs.joint_states, mount_wrenches=damaged)
    )
    assert any("dropped 3 samples with NaN" in w for w in result.warnings)


@pytest.fixture(scope="module")
def sim_inputs(tmp_path_factory: pytest.TempPathFactory) -> AnalysisInputs:
    """Stop-and-go with a 20 kg off-centre payload, simulated, written as MCAP and read back."""
    from amr_tool.datasets.mcap import read_log
    from amr_tool.estimators.inputs import inputs_from_log
    from amr_tool.sim import scenarios
    from amr_tool.sim.run import simulate

    path = tmp_path_factory.mktemp("com") / "stop_and_go.mcap"
    scenario = scenarios.stop_and_go(speed_mps=0.8, go_s=2.0, stop_s=2.0)
    simulate(
        scenario,
        thesis_robot().with_payload(PAYLOAD),
        None,
        duration_s=8.0,
        seed=11,
        out_path=path,
    )
    return inputs_from_log(read_log(path), None, topics.TopicMap())


@pytest.mark.sim
@pytest.mark.slow
def test_simulator_com_and_payload_mass(sim_inputs: AnalysisInputs) -> None:
    result = com.run(sim_inputs)
    rest, driving = result.to_metrics()["rest"], result.to_metrics()["driving"]
    assert rest["com_error_xy_m"] < 0.005
    assert driving["com_error_xy_m"] < 0.02
    assert abs(rest["payload_mass_error_rel"]) < 0.02
    assert result.to_metrics()["motor_reaction"] in ("added", "in_sensor")


def test_runs_with_a_gyro_only_imu_and_no_wheel_speeds() -> None:
    """Without wheel speeds or accelerometer there are no rest windows: whole-log fit, warned."""
    robot = thesis_robot()
    sensed = np.array([0.03, -0.02, 0.1])
    inputs = synthetic_loads(robot, sensed, 60.0, _accel_profile(), rng=np.random.default_rng(9))
    imu = inputs.imu
    js = inputs.joint_states
    assert imu is not None and js is not None
    gyro_only = _td(
        imu.topic, imu.stamp_ns, {"angular_velocity.z": imu.columns["angular_velocity.z"]}
    )
    no_speed = _td(js.topic, js.stamp_ns, {"effort": js.columns["effort"]}, js.names)
    result = com.run(
        AnalysisInputs(
            robot=robot, joint_states=no_speed, imu=gyro_only, mount_wrenches=inputs.mount_wrenches
        )
    )
    assert result.skipped is None
    assert result.to_metrics()["from"] == "driving"
    assert any("lacks gyro or accelerometer" in w for w in result.warnings)
    assert any("has no velocity" in w for w in result.warnings)
    # Whole robot: the sensed body plus every description body but the chassis (unloaded robot).
    parts = [(m, p) for name, m, p in rigid_bodies(robot) if name != "chassis"] + [(60.0, sensed)]
    expected = sum(m * p for m, p in parts) / sum(m for m, _ in parts)
    np.testing.assert_allclose(result.to_metrics()["driving"]["com_m"], expected, atol=1e-3)


def test_height_needs_enough_acceleration() -> None:
    """a/g spanning 0.04 (+-0.2 m/s^2) leaves the height to the description, and says so."""
    robot = thesis_robot()
    accel = np.concatenate([np.tile(b, (100, 1)) for b in [(0, 0), (0.2, 0), (-0.2, 0)] * 2])
    sensed = np.array([0.02, 0.01, 0.2])
    inputs = synthetic_loads(robot, sensed, 60.0, accel, rng=np.random.default_rng(10))
    result = com.run(inputs)
    assert result.to_metrics()["height_m"] is None
    assert any("CoM height" in w for w in result.warnings)
    # x and y stay right at rest, where the height does not enter.
    parts = [(m, p) for name, m, p in rigid_bodies(robot) if name != "chassis"] + [(60.0, sensed)]
    expected = sum(m * p for m, p in parts) / sum(m for m, _ in parts)
    np.testing.assert_allclose(result.to_metrics()["rest"]["com_m"][:2], expected[:2], atol=1e-3)

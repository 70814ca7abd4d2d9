"""The simulator's opt-in outputs: the AHRS orientation and /odom as diff_drive_controller
publishes it. Checked against the ground truth and a second derivation (exact arcs), streamed
in blocks against one whole-record write, and a default write against a write without them."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import LogWriter, read_log
from amr_tool.datasets.robot import thesis_robot
from amr_tool.sim.control import ControllerConfig
from amr_tool.sim.extra_outputs import (
    ODOM_POSE_COVARIANCE_DIAGONAL,
    ExtraOutputs,
    ExtraWriter,
)
from amr_tool.sim.log_writer import write_block, write_header, write_log
from amr_tool.sim.record import SimRecord
from amr_tool.sim.run import ClosedLoop, run_world
from amr_tool.sim.scenarios import circle

pytestmark = pytest.mark.sim

EXTRAS = ExtraOutputs(
    imu_mount_rpy_rad=(math.pi / 2, 0.0, -math.pi / 2), imu_orientation=True, wheel_odom=True
)


@pytest.fixture(scope="module")
def run() -> tuple[SimRecord, list[SimRecord]]:
    robot = thesis_robot()
    blocks: list[SimRecord] = []
    record = run_world(
        circle(),
        robot,
        ClosedLoop(ControllerConfig(), robot),
        duration_s=3.0,
        seed=5,
        block_sink=blocks.append,
    )
    return record, blocks


@pytest.fixture(scope="module")
def logs(run: tuple[SimRecord, list[SimRecord]], tmp_path_factory: pytest.TempPathFactory):
    record, blocks = run
    out = tmp_path_factory.mktemp("extras")
    whole, streamed, plain = out / "whole.mcap", out / "streamed.mcap", out / "plain.mcap"
    write_log(record, whole, extras=EXTRAS)
    state = ExtraWriter(EXTRAS, record.robot, record.seed)
    with LogWriter(streamed) as log:
        write_header(log, record, EXTRAS)
        for block in blocks:
            write_block(log, block, state)
    write_log(record, plain)
    return read_log(whole), read_log(streamed), read_log(plain)


def test_streamed_blocks_write_what_one_whole_write_writes(logs) -> None:
    whole, streamed, _ = logs
    assert len(streamed.topics) == len(whole.topics)
    for name in (topics.IMU, topics.WHEEL_ODOM, topics.TF_STATIC):
        a, b = whole.topics[name], streamed.topics[name]
        np.testing.assert_array_equal(a.stamp_ns, b.stamp_ns)
        assert a.columns.keys() == b.columns.keys()
        for key in a.columns:
            np.testing.assert_array_equal(a.columns[key], b.columns[key], err_msg=key)


def test_the_other_topics_equal_a_default_write(logs) -> None:
    whole, _, plain = logs
    assert topics.WHEEL_ODOM not in plain.topics
    for name, data in plain.topics.items():
        if name == topics.IMU:
            continue
        for key, values in data.columns.items():
            np.testing.assert_array_equal(whole.topics[name].columns[key], values, err_msg=name)


def test_ahrs_orientation_is_the_true_attitude_plus_its_stated_noise(logs) -> None:
    whole, _, _ = logs
    imu, truth = whole.topics[topics.IMU], whole.topics[topics.TRUE_ODOM]
    q_sensor = np.column_stack([imu.column(f"orientation.{a}") for a in "xyzw"])
    # The orientation is imu_link's in the world: the base's is q_ws * q_bs^-1 (scipy's).
    world_from_base = (
        Rotation.from_quat(q_sensor) * Rotation.from_euler("xyz", EXTRAS.imu_mount_rpy_rad).inv()
    )
    q_true = np.column_stack([truth.column(f"pose.pose.orientation.{a}") for a in "xyzw"])
    t_true = truth.stamp_ns.astype(float)
    # truth at the IMU stamps: the nearest 100 Hz sample before (attitude moves < 3 mrad in 10 ms)
    k = np.clip(np.searchsorted(t_true, imu.stamp_ns.astype(float), side="right") - 1, 0, None)
    err = (Rotation.from_quat(q_true[k]).inv() * world_from_base).as_euler("xyz")
    n = len(err)
    tilt = EXTRAS.ahrs_tilt_std_rad
    for axis in (0, 1):  # flat floor: roll and pitch errors are the white noise
        assert abs(err[:, axis].mean()) < 4 * tilt / math.sqrt(n)
        assert err[:, axis].std() == pytest.approx(tilt, rel=0.15)
    # yaw: drift + white noise; its spread about the truth within the stated covariance
    cov = imu.column("orientation_covariance")
    assert np.all(cov[:, 8] > EXTRAS.ahrs_yaw_std_rad**2)
    assert np.mean(err[:, 2] ** 2 / cov[:, 8]) < 3.0
    np.testing.assert_array_equal(cov[:, 0], tilt**2)
    spec = thesis_robot().sensors.imu
    gyro_cov = imu.column("angular_velocity_covariance")
    np.testing.assert_allclose(
        gyro_cov[:, 0], spec.gyro_noise_density_radps_per_sqrthz**2 * spec.rate_hz
    )


def test_wheel_odom_is_diff_drive_odometry_of_the_encoders(logs) -> None:
    whole, _, _ = logs
    odom, enc = whole.topics[topics.WHEEL_ODOM], whole.topics[topics.JOINT_STATES]
    assert (odom.frame_id, odom.child_frame_id) == (topics.ODOM_FRAME, topics.BASE_FRAME)
    np.testing.assert_array_equal(odom.stamp_ns, enc.stamp_ns)
    g = thesis_robot().geometry
    # Second derivation: exact arcs (diff_drive_controller's integrateExact) of the same counts.
    angles = enc.column("position")
    d = np.diff(angles, axis=0, prepend=angles[:1]) * g.drive_wheel_radius_m
    ds, dyaw = (d[:, 0] + d[:, 1]) / 2, (d[:, 0] - d[:, 1]) / (2 * g.half_track_m)
    yaw = np.cumsum(dyaw)
    yaw0 = yaw - dyaw
    safe = np.where(np.abs(dyaw) > 1e-12, dyaw, 1.0)
    dx = np.where(np.abs(dyaw) > 1e-12, ds / safe * (np.sin(yaw) - np.sin(yaw0)),
                  ds * np.cos(yaw0))  # fmt: skip
    dy = np.where(np.abs(dyaw) > 1e-12, -ds / safe * (np.cos(yaw) - np.cos(yaw0)),
                  ds * np.sin(yaw0))  # fmt: skip
    # RK2 moves ds along the mid heading, the exact arc's chord is ds sinc(dyaw / 2): their
    # difference per step is at most ds dyaw^2 / 24, and the heading is the same for both.
    bound = np.cumsum(np.abs(ds) * dyaw**2 / 24) + 1e-12
    x_odom, y_odom = odom.column("pose.pose.position.x"), odom.column("pose.pose.position.y")
    gap = np.hypot(x_odom - np.cumsum(dx), y_odom - np.cumsum(dy))
    assert np.all(gap <= bound * 1.001)
    assert gap.max() > 0  # RK2, not the exact arcs
    q = [odom.column(f"pose.pose.orientation.{a}") for a in "xyzw"]
    np.testing.assert_allclose(2 * np.arctan2(q[2], q[3]), yaw, atol=1e-12)
    cov = odom.column("pose.covariance").reshape(-1, 6, 6)
    np.testing.assert_array_equal(
        np.diagonal(cov, axis1=1, axis2=2)[0], ODOM_POSE_COVARIANCE_DIAGONAL
    )
    # Against the ground truth (no slip on this floor): the pose in odom moved onto the start.
    truth = whole.topics[topics.TRUE_ODOM]
    t = truth.stamp_ns
    x0, y0 = truth.column("pose.pose.position.x")[0], truth.column("pose.pose.position.y")[0]
    qt = [truth.column(f"pose.pose.orientation.{a}") for a in "xyzw"]
    yaw_t = np.unwrap(2 * np.arctan2(qt[2], qt[3]))
    c, s = np.cos(yaw_t[0]), np.sin(yaw_t[0])
    dxw, dyw = truth.column("pose.pose.position.x") - x0, truth.column("pose.pose.position.y") - y0
    x_true, y_true = c * dxw + s * dyw, -s * dxw + c * dyw
    on = np.searchsorted(odom.stamp_ns, t).clip(0, len(odom) - 1)
    err = np.hypot(odom.column("pose.pose.position.x")[on] - x_true,
                   odom.column("pose.pose.position.y")[on] - y_true)  # fmt: skip
    assert err.max() < 0.005  # 5 mm over 3 s of a 0.5 m/s circle
    v_true = truth.column("twist.twist.linear.x")
    assert np.median(np.abs(odom.column("twist.twist.linear.x")[on] - v_true)[10:]) < 0.01

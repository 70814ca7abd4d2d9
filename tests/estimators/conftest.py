"""A synthetic differential-drive run with known truth, written independently of the EKF.

Truth: speed and yaw rate are Brownian (the EKF's process model, so a correctly tuned filter is
consistent), the pose is integrated exactly (arcs) on a 1 kHz grid. Sensors sample it at jittered
stamps: wheel angles (increments carry white rate noise), gyro = yaw rate + constant bias + white
noise. Ground truth is an Odometry-like TopicData at 100 Hz.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.robot import Robot, Wheel, thesis_robot
from amr_tool.estimators.base import AnalysisInputs


@dataclass(frozen=True)
class SyntheticRun:
    inputs: AnalysisInputs
    robot: Robot
    gyro_bias_radps: float
    encoder_std_radps: float
    gyro_std_radps: float
    accel_psd: float
    yaw_accel_psd: float


def _stamps(rng: np.random.Generator, rate_hz: float, t_end: float, jitter: float) -> np.ndarray:
    n = int(t_end * rate_hz)
    t = (np.arange(1, n) / rate_hz) + rng.uniform(-jitter, jitter, n - 1) / rate_hz
    return np.sort(t[(t > 0) & (t < t_end)])


def make_run(
    seed: int = 1,
    duration_s: float = 60.0,
    *,
    gyro_bias_radps: float = 0.01,
    accel_psd: float = 0.05,
    yaw_accel_psd: float = 0.05,
    encoder_std_radps: float = 0.05,
    gyro_std_radps: float = 0.003,
    track_error: float = 1.0,
    radius_error: float = 1.0,
    truth_every: int = 1,
) -> SyntheticRun:
    """`track_error`, `radius_error` scale the true half track and rolling radius (the EKF is
    told the nominal ones)."""
    rng = np.random.default_rng(seed)
    robot = thesis_robot()
    r = robot.geometry.drive_wheel_radius_m * radius_error
    c = robot.geometry.half_track_m * track_error
    dt = 1e-3
    n = int(duration_s / dt) + 1
    t = np.arange(n) * dt
    # Brownian v and omega around a gentle mean, clipped: a robot that drives and turns.
    v = 0.5 + np.cumsum(rng.normal(0, np.sqrt(accel_psd * dt), n))
    w = np.cumsum(rng.normal(0, np.sqrt(yaw_accel_psd * dt), n))
    # Exact arc integration with v, w held over each 1 ms step.
    yaw = np.concatenate([[0.0], np.cumsum(w[:-1] * dt)])
    with np.errstate(divide="ignore", invalid="ignore"):
        small = np.abs(w[:-1]) < 1e-9
        sinc = np.where(small, 1.0, np.sin(w[:-1] * dt / 2) / (w[:-1] * dt / 2))
    head = yaw[:-1] + w[:-1] * dt / 2
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * dt * sinc * np.cos(head))])
    y = np.concatenate([[0.0], np.cumsum(v[:-1] * dt * sinc * np.sin(head))])
    th_r = np.concatenate([[0.0], np.cumsum((v[:-1] + w[:-1] * c) / r * dt)])
    th_l = np.concatenate([[0.0], np.cumsum((v[:-1] - w[:-1] * c) / r * dt)])

    t_enc = _stamps(rng, 100.0, duration_s, 0.2)
    t_enc = np.concatenate([[0.0], t_enc])
    enc_r = np.interp(t_enc, t, th_r)
    enc_l = np.interp(t_enc, t, th_l)
    d = np.diff(t_enc)
    # White noise on each interval's mean rate: what the EKF's encoder model assumes.
    enc_r[1:] += np.cumsum(rng.normal(0, encoder_std_radps, d.size) * d)
    enc_l[1:] += np.cumsum(rng.normal(0, encoder_std_radps, d.size) * d)
    js = TopicData(
        topic=topics.JOINT_STATES,
        msgtype=topics.JOINT_STATE_TYPE,
        log_time_ns=np.round(t_enc * 1e9).astype(np.int64),
        stamp_ns=np.round(t_enc * 1e9).astype(np.int64),
        columns={"position": np.column_stack([enc_r, enc_l])},
        names=(topics.drive_joint(Wheel.RIGHT_DRIVE), topics.drive_joint(Wheel.LEFT_DRIVE)),
    )
    t_imu = _stamps(rng, 200.0, duration_s, 0.2)
    gyro = np.interp(t_imu, t, w) + gyro_bias_radps + rng.normal(0, gyro_std_radps, t_imu.size)
    imu = TopicData(
        topic=topics.IMU,
        msgtype=topics.IMU_TYPE,
        log_time_ns=np.round(t_imu * 1e9).astype(np.int64),
        stamp_ns=np.round(t_imu * 1e9).astype(np.int64),
        columns={"angular_velocity.z": gyro},
    )
    sel = slice(0, n, truth_every)
    zeros = np.zeros(t[sel].size)
    truth = TopicData(
        topic=topics.TRUE_ODOM,
        msgtype=topics.ODOM_TYPE,
        log_time_ns=np.round(t[sel] * 1e9).astype(np.int64),
        stamp_ns=np.round(t[sel] * 1e9).astype(np.int64),
        columns={
            "pose.pose.position.x": x[sel],
            "pose.pose.position.y": y[sel],
            "pose.pose.position.z": zeros,
            "pose.pose.orientation.x": zeros,
            "pose.pose.orientation.y": zeros,
            "pose.pose.orientation.z": np.sin(yaw[sel] / 2),
            "pose.pose.orientation.w": np.cos(yaw[sel] / 2),
            "twist.twist.linear.x": v[sel],
            "twist.twist.angular.z": w[sel],
        },
    )
    return SyntheticRun(
        inputs=AnalysisInputs(robot=robot, joint_states=js, imu=imu, true_odom=truth),
        robot=robot,
        gyro_bias_radps=gyro_bias_radps,
        encoder_std_radps=encoder_std_radps,
        gyro_std_radps=gyro_std_radps,
        accel_psd=accel_psd,
        yaw_accel_psd=yaw_accel_psd,
    )


@pytest.fixture(name="make_run", scope="session")
def make_run_fixture() -> Callable[..., SyntheticRun]:
    """The `make_run` function (conftest modules cannot be imported by name)."""
    return make_run

"""Topics found by message type when a log lacks the canonical names (docs/LOG_FORMAT.md,
"Topics found by type"): the rules on plain topic -> type tables, and one written log whose IMU
is `/imu` analyzed without a topic map."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import LogWriter
from amr_tool.datasets.topics import TopicMap
from amr_tool.errors import ExitCode, UsageError
from amr_tool.estimators.analysis import AnalysisConfig, EstimatorName, analyze_to_directory
from amr_tool.estimators.inputs import discover_topics, is_ground_truth_topic

IMU = "sensor_msgs/msg/Imu"
JOINTS = "sensor_msgs/msg/JointState"
ODOM = "nav_msgs/msg/Odometry"
TURTLEBOT3 = Path("/work/shared/data/turtlebot3/turtlebot3.mcap")


NO_MAP = TopicMap()


def _entries(scan: dict[str, str], topic_map: TopicMap = NO_MAP, **kw) -> dict[str, tuple]:
    assignment = discover_topics(scan, topic_map, **kw)
    return {c: (a, how) for c, a, how in assignment.entries}


def test_one_imu_is_the_imu() -> None:
    got = _entries({"/imu": IMU, "/joint_states": JOINTS})
    assert got["/imu/data"] == ("/imu", "type")
    assert got["/joint_states"] == ("/joint_states", "name")


def test_two_imus_are_an_error_naming_both() -> None:
    with pytest.raises(UsageError) as info:
        discover_topics({"/imu": IMU, "/camera/imu": IMU}, NO_MAP)
    message = str(info.value)
    assert "/imu" in message and "/camera/imu" in message and "--topics" in message
    assert info.value.exit_code == ExitCode.USAGE


@pytest.mark.parametrize(
    "name", ["/ground_truth/odom", "/base_pose_ground_truth", "/odom_gt", "/gt/odom", "/truth"]
)
def test_ground_truth_odometry_is_not_taken(name: str) -> None:
    assert is_ground_truth_topic(name)
    assert "/odom" not in _entries({name: ODOM})


def test_the_one_sensor_odometry_beside_ground_truth_is_odom() -> None:
    got = _entries({"/ground_truth/odom": ODOM, "/wheel/odometry": ODOM})
    assert got["/odom"] == ("/wheel/odometry", "type")
    assert got["/ground_truth/odom"] == ("/ground_truth/odom", "name")


def test_two_sensor_odometries_are_an_error_naming_both() -> None:
    with pytest.raises(UsageError, match="/a/odom, /b/odom"):
        discover_topics({"/a/odom": ODOM, "/b/odom": ODOM, "/odom_gt": ODOM}, NO_MAP)


def test_the_controller_reference_is_not_the_odometry() -> None:
    assert "/odom" not in _entries({"/controller/reference": ODOM})


def test_a_topic_map_wins_over_discovery() -> None:
    scan = {"/imu": IMU, "/imu_raw": IMU}
    got = _entries(scan, TopicMap(renames=(("/imu/data", "/imu_raw"),)))
    assert got["/imu/data"] == ("/imu_raw", "map")


def test_canonical_names_are_untouched() -> None:
    scan = {"/imu/data": IMU, "/imu": IMU, "/joint_states": JOINTS, "/gripper_joints": JOINTS}
    got = _entries(scan)
    assert got == {"/imu/data": ("/imu/data", "name"), "/joint_states": ("/joint_states", "name")}


def test_joint_states_chosen_by_their_wheel_joints() -> None:
    scan = {"/arm/joints": JOINTS, "/base/joints": JOINTS}
    names = {"/arm/joints": ("shoulder", "elbow"), "/base/joints": ("wheel_right", "wheel_left")}
    got = _entries(scan, joint_names=names)
    assert got["/joint_states"] == ("/base/joints", "type")
    with pytest.raises(UsageError, match="/arm/joints, /base/joints"):
        discover_topics(scan, NO_MAP)  # names unknown: both could be the encoders


def test_the_ekf_joint_options_name_the_wheels() -> None:
    scan = {"/arm/joints": JOINTS, "/base/joints": JOINTS}
    names = {"/arm/joints": ("a", "b"), "/base/joints": ("motor_r", "motor_l")}
    got = _entries(scan, joint_names=names, wheel_joints=("motor_r", "motor_l"))
    assert got["/joint_states"] == ("/base/joints", "type")


def _write_renamed_imu_log(path: Path, run) -> None:
    """The synthetic run written as a robot would record it, its IMU published on /imu."""
    inputs = run.inputs
    with LogWriter(path) as w:
        for data, topic in (
            (inputs.joint_states, topics.JOINT_STATES),
            (inputs.imu, "/imu"),
            (inputs.true_odom, topics.TRUE_ODOM),
        ):
            w.write_columns(
                topic,
                data.msgtype,
                data.stamp_ns,
                data.columns,
                names=data.names,
                frame_id=data.frame_id,
                child_frame_id=data.child_frame_id,
            )


def test_renamed_imu_is_fused_without_a_topic_map(
    tmp_path: Path, make_run: Callable[..., object]
) -> None:
    run = make_run(5, 20.0)
    log = tmp_path / "renamed_imu.mcap"
    _write_renamed_imu_log(log, run)
    config = AnalysisConfig(robot=run.robot, only=(EstimatorName.EKF,))
    analyze_to_directory(log, tmp_path / "out", config)
    report = json.loads((tmp_path / "out" / "metrics.json").read_text(encoding="utf-8"))
    assert report["estimators"]["ekf"]["config"]["uses_gyro"] is True
    assert report["configuration"]["topic_assignment"]["/imu/data"] == {
        "topic": "/imu",
        "found_by": "type",
    }
    ekf = report["estimators"]["ekf"]
    smoother_ate = ekf["trajectory"]["smoother"]["ate"]["origin"]["rmse_m"]
    dead_reckoning_ate = ekf["trajectory"]["dead_reckoning"]["ate"]["origin"]["rmse_m"]
    assert smoother_ate < dead_reckoning_ate  # the gyro is what beats the wheels' heading


@pytest.mark.skipif(not TURTLEBOT3.exists(), reason="the TurtleBot3 log is not on this machine")
def test_turtlebot3_imu_found_by_type() -> None:
    from amr_tool.datasets.mcap import scan_log

    scan = {t.topic: t.msgtype for t in scan_log(TURTLEBOT3).topics}
    got = _entries(scan)
    assert got["/imu/data"] == ("/imu", "type")
    assert got["/joint_states"] == ("/joint_states", "name")
    assert got["/odom"] == ("/odom", "name")


def test_run_summary_finds_the_odometry_by_type(tmp_path: Path) -> None:
    from amr_tool.estimators.analysis import log_run_summary

    log = tmp_path / "odometry.mcap"
    t_ns = np.arange(1, 11, dtype=np.int64) * 100_000_000
    with LogWriter(log) as w:
        w.write_columns(
            "/diff_drive/odometry",
            topics.ODOM_TYPE,
            t_ns,
            {"pose.pose.position.x": np.arange(10) * 0.5},
            frame_id="odom",
            child_frame_id="base_link",
        )
    summary = log_run_summary(log)
    assert summary["distance_from"] == "odom"
    assert summary["distance_m"] == pytest.approx(4.5)

"""A robot without a six-mount description in a recording: its URDF's solids or a box on two
wheels, no casters, support polygon, true CoM or empty panels."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from amr_tool.datasets import rerun_recording as rrec
from amr_tool.datasets import topics
from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.recording_geometry import body_from_urdf, plain_body
from amr_tool.datasets.urdf_robot import parse_urdf
from amr_tool.estimators.analysis.recording import RecordingBuilder
from amr_tool.estimators.base import AnalysisInputs

TB3_RADIUS_M, TB3_SEPARATION_M = 0.033, 0.287  # as tests/conftest.py's URDF states them
Urdf = Callable[..., str]

N = 200
T_NS = 10**18 + np.arange(N, dtype=np.int64) * 33_333_333


def _joint_states() -> TopicData:
    """The TurtleBot3's encoders as its log has them: its joint names, no efforts."""
    angle = np.linspace(0.0, 20.0, N)
    return TopicData(
        topic=topics.JOINT_STATES,
        msgtype=topics.JOINT_STATE_TYPE,
        log_time_ns=T_NS,
        stamp_ns=T_NS,
        names=("wheel_right_joint", "wheel_left_joint"),
        columns={"position": np.c_[angle, 0.5 * angle], "effort": np.zeros((N, 0))},
    )


def _odom() -> TopicData:
    x = np.linspace(0.0, 2.0, N)
    z = np.zeros(N)
    return TopicData(
        topic=topics.TRUE_ODOM,
        msgtype=topics.ODOM_TYPE,
        log_time_ns=T_NS,
        stamp_ns=T_NS,
        columns={
            "pose.pose.position.x": x,
            "pose.pose.position.y": z,
            "pose.pose.orientation.x": z,
            "pose.pose.orientation.y": z,
            "pose.pose.orientation.z": z,
            "pose.pose.orientation.w": z + 1.0,
        },
    )


def test_plain_body_sits_on_its_wheels(turtlebot3_urdf: Urdf) -> None:
    body = plain_body(0.05, 0.4)
    assert body.axle_height_m == pytest.approx(0.05)
    assert body.right_wheel_m == (0.0, -0.2, 0.0) and body.left_wheel_m == (0.0, 0.2, 0.0)
    # The TurtleBot3's URDF: base_link 0.010 m above base_footprint (its base_joint), which
    # is also the wheel radius less the wheels' joint height (0.033 - 0.023).
    urdf = body_from_urdf(parse_urdf(turtlebot3_urdf(), "tb3.urdf"))
    assert urdf.axle_height_m == pytest.approx(0.010, abs=1e-12)
    assert urdf.left_wheel_m[1] - urdf.right_wheel_m[1] == pytest.approx(TB3_SEPARATION_M)
    assert urdf.wheel_radius_m == TB3_RADIUS_M
    assert [s.kind for s in urdf.shapes] == ["box"]


def test_turtlebot3_recording_draws_its_urdf_and_no_empty_panels(
    tmp_path: Path, turtlebot3_urdf: Urdf
) -> None:
    urdf = parse_urdf(turtlebot3_urdf(), "tb3.urdf")
    inputs = AnalysisInputs(robot=None, urdf=urdf, joint_states=_joint_states(), true_odom=_odom())
    rec = RecordingBuilder(inputs).build()
    assert rec.robot is None and rec.body is not None
    assert "controller/torques" not in rec.series  # the log has no efforts
    assert rec.wheel_angles is not None
    np.testing.assert_array_equal(rec.wheel_angles["right_drive_rad"], np.linspace(0, 20, N))
    summary = rrec.write_recording(tmp_path / "tb3.rrd", rec)
    entities = set(summary.entities)
    assert "world/robot/body/boxes" in entities
    assert {"world/robot/right_drive/spin", "world/robot/left_drive/spin"} <= entities
    # nothing of the thesis robot: no chassis of its, casters, support view, true CoM, loads
    assert not any(e.startswith("support") for e in entities)
    assert not any("caster" in e or "com" in e.split("/") for e in entities)
    assert "world/robot/chassis" not in entities
    assert summary.panels == ()


def test_without_any_geometry_a_nominal_body_is_drawn(tmp_path: Path) -> None:
    inputs = AnalysisInputs(robot=None, joint_states=_joint_states())
    rec = RecordingBuilder(inputs).build()
    assert rec.body is not None and "unknown" in rec.body.name
    # the wheels are found by their names (right/left and wheel)
    assert rec.wheel_angles is not None and "left_drive_rad" in rec.wheel_angles
    summary = rrec.write_recording(tmp_path / "plain.rrd", rec)
    assert "world/robot/body/boxes" in summary.entities

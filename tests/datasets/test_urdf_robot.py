"""A URDF robot: the TurtleBot3's published wheel radius and separation parsed from a URDF file
and from a log's /robot_description, the IMU mount against scipy's rotations, and the errors."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from mcap_ros2.writer import Writer as Ros2Writer
from scipy.spatial.transform import Rotation

from amr_tool.cli.main import main
from amr_tool.datasets.messages import MSGDEFS
from amr_tool.datasets.urdf_robot import UrdfError, parse_urdf
from amr_tool.errors import ExitCode

TURTLEBOT3_LOG = Path("/work/shared/data/turtlebot3/turtlebot3.mcap")
# TurtleBot3 Waffle's published figures (its README and e-manual): wheel radius 0.033 m,
# wheel separation 0.287 m (tests/conftest.py's URDF states them).
TB3_RADIUS_M, TB3_SEPARATION_M = 0.033, 0.287
Urdf = Callable[..., str]


def test_turtlebot3_wheel_radius_separation_and_imu(turtlebot3_urdf: Urdf) -> None:
    urdf = parse_urdf(turtlebot3_urdf(), "tb3.urdf")
    assert urdf.base_link == "base_link"
    assert urdf.right.joint == "wheel_right_joint" and urdf.left.joint == "wheel_left_joint"
    assert urdf.wheel_radius_m == pytest.approx(TB3_RADIUS_M, abs=1e-12)
    assert urdf.wheel_separation_m == pytest.approx(TB3_SEPARATION_M, abs=1e-12)
    assert urdf.half_track_m == pytest.approx(TB3_SEPARATION_M / 2, abs=1e-12)
    assert urdf.imu_frame == "imu_link"
    np.testing.assert_allclose(urdf.imu_position_m, [-0.032, 0.0, 0.068], atol=1e-12)
    np.testing.assert_allclose(urdf.imu_quat_xyzw, [0, 0, 0, 1], atol=1e-12)
    # the base box is drawn; the mesh tyres are not
    kinds = {(v.link, v.kind) for v in urdf.visuals}
    assert kinds == {("base_link", "box")}


def test_imu_mount_through_a_rotated_bracket_matches_scipy(turtlebot3_urdf: Urdf) -> None:
    bracket = """
  <joint name="bracket_joint" type="fixed">
    <parent link="base_link"/><child link="bracket"/><origin xyz="0.1 0.02 0.2" rpy="0.3 -0.2 1.1"/>
  </joint>
  <link name="bracket"/>
  <joint name="imu_joint" type="fixed">
    <parent link="bracket"/><child link="imu_link"/>
    <origin xyz="0.05 -0.01 0.03" rpy="1.5708 0 -1.5708"/>
  </joint>
  <link name="imu_link"/>"""
    urdf = parse_urdf(turtlebot3_urdf(bracket), "bracket.urdf")
    # URDF rpy is extrinsic roll about x, then pitch about y, then yaw about z: scipy's "xyz".
    r1 = Rotation.from_euler("xyz", [0.3, -0.2, 1.1])
    r2 = Rotation.from_euler("xyz", [1.5708, 0.0, -1.5708])
    position = np.array([0.1, 0.02, 0.2]) + r1.apply([0.05, -0.01, 0.03])
    quat = (r1 * r2).as_quat()  # xyzw
    quat = quat if quat[3] >= 0 else -quat
    np.testing.assert_allclose(urdf.imu_position_m, position, atol=1e-12)
    np.testing.assert_allclose(urdf.imu_quat_xyzw, quat, atol=1e-12)


@pytest.mark.parametrize(
    ("text", "old", "new", "says"),
    [
        ("<robot><link name='a'>", "", "", "not well-formed XML"),
        ("<model name='x'/>", "", "", "not <robot>"),
        ("<robot><link name='base_link'/></robot>", "", "", "found none"),
        (None, 'radius="0.033"', 'radius="0"', "no cylinder or sphere"),
        (None, 'xyz="0.0 0.1435 0.023"', 'xyz="0.0 a 0.023"', "numbers"),
    ],
)
def test_broken_urdf_is_a_one_paragraph_error(
    turtlebot3_urdf: Urdf, text: str | None, old: str, new: str, says: str
) -> None:
    if text is None:
        text = turtlebot3_urdf()
        assert old in text
        text = text.replace(old, new)
    with pytest.raises(UrdfError, match=says) as exc:
        parse_urdf(text, "bad.urdf")
    assert "\n" not in exc.value.message and "--wheel-radius-m" in exc.value.message


def _write_log(path: Path, urdf_text: str) -> None:
    """5 s of the TurtleBot3 driving straight at 0.2 m/s: encoders, a still gyro, and its URDF
    latched on /robot_description, written with mcap_ros2's writer."""
    with path.open("wb") as f:
        writer = Ros2Writer(f)
        string = writer.register_msgdef("std_msgs/msg/String", "string data\n")
        writer.write_message("/robot_description", string, {"data": urdf_text}, log_time=10**18)
        js = writer.register_msgdef(
            "sensor_msgs/msg/JointState", MSGDEFS["sensor_msgs/msg/JointState"]
        )
        for k in range(151):
            t = 10**18 + k * 33_333_333
            angle = 0.2 * (t - 10**18) * 1e-9 / TB3_RADIUS_M
            writer.write_message(
                "/joint_states",
                js,
                {
                    "header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": ""},
                    "name": ["wheel_left_joint", "wheel_right_joint"],
                    "position": [angle, angle],
                    "velocity": [],
                    "effort": [],
                },
                log_time=t,
            )
        writer.finish()


def test_the_logs_robot_description_gives_the_ekf_its_geometry(
    tmp_path: Path, turtlebot3_urdf: Urdf
) -> None:
    log = tmp_path / "tb3.mcap"
    _write_log(log, turtlebot3_urdf())
    out = tmp_path / "out"
    main(["analyze", str(log), "-o", str(out)])
    report = json.loads((out / "metrics.json").read_text())
    urdf = report["configuration"]["urdf"]
    assert urdf["from"].endswith("(topic /robot_description)")
    assert urdf["wheel_radius_m"] == pytest.approx(TB3_RADIUS_M, abs=1e-12)
    assert urdf["wheel_separation_m"] == pytest.approx(TB3_SEPARATION_M, abs=1e-12)
    ekf = report["estimators"]["ekf"]
    assert ekf["config"]["wheel_radius_m"] == pytest.approx(TB3_RADIUS_M, abs=1e-12)
    assert ekf["config"]["half_track_m"] == pytest.approx(TB3_SEPARATION_M / 2, abs=1e-12)
    # Driving straight for 5 s at 0.2 m/s: the radius is right when the distance is 1 m.
    assert ekf["final_state"]["x_m"] == pytest.approx(1.0, abs=0.01)
    for name in ("com", "dissipative", "caster"):
        assert "six-mount" in report["skipped"][name], name


def test_a_broken_urdf_file_exits_with_one_paragraph(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], turtlebot3_urdf: Urdf
) -> None:
    log = tmp_path / "tb3.mcap"
    _write_log(log, turtlebot3_urdf())
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot><link name='base_link'>")
    with pytest.raises(SystemExit) as exc:
        main(["analyze", str(log), "-o", str(tmp_path / "o"), "--urdf", str(bad)])
    assert exc.value.code == ExitCode.BAD_INPUT
    err = capsys.readouterr().err.strip()
    assert err.startswith("amr-tool: error: URDF") and "\n" not in err
    assert "Traceback" not in err


@pytest.mark.skipif(not TURTLEBOT3_LOG.is_file(), reason="the shared TurtleBot3 log is absent")
def test_turtlebot3_log_with_urdf_equals_the_options(tmp_path: Path, turtlebot3_urdf: Urdf) -> None:
    urdf = tmp_path / "tb3.urdf"
    urdf.write_text(turtlebot3_urdf())
    a, b = tmp_path / "a", tmp_path / "b"
    main(["analyze", str(TURTLEBOT3_LOG), "-o", str(a), "--only", "ekf", "--urdf", str(urdf)])
    main(
        [
            "analyze",
            str(TURTLEBOT3_LOG),
            "-o",
            str(b),
            "--only",
            "ekf",
            "--wheel-radius-m",
            str(TB3_RADIUS_M),
            "--half-track-m",
            str(TB3_SEPARATION_M / 2),
        ]
    )
    ra, rb = (json.loads((d / "metrics.json").read_text()) for d in (a, b))
    assert ra["configuration"]["urdf"]["from"] == str(urdf)
    assert ra["estimators"]["ekf"]["final_state"] == rb["estimators"]["ekf"]["final_state"]

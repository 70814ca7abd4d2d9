"""IMU readings rotated into base_link: against scipy's rotations and a second derivation; the
mount's sources (TF, the robot description) and a frame without a transform (warning, or an
error with --strict-frames)."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from amr_tool.cli.main import main
from amr_tool.datasets import topics
from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.robot import parse_robot, thesis_robot
from amr_tool.datasets.synthetic import SyntheticConfig, synthetic_topics, write_synthetic_log
from amr_tool.datasets.transforms import Transform
from amr_tool.errors import ExitCode, UsageError
from amr_tool.estimators.sensor_frames import base_orientation, imu_in_base, imu_mount

MOUNT_RPY = (np.pi / 2, 0.0, -np.pi / 2)  # roll +90 deg, yaw -90 deg


def _imu(rng: np.random.Generator, n: int, frame: str) -> tuple[TopicData, np.ndarray, np.ndarray]:
    """An IMU topic in `frame` whose base_link readings are the returned (n, 3) arrays."""
    w_base, f_base = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    sensor_from_base = Rotation.from_euler("xyz", MOUNT_RPY).inv()
    w_s, f_s = sensor_from_base.apply(w_base), sensor_from_base.apply(f_base)
    cols = {f"angular_velocity.{a}": w_s[:, i] for i, a in enumerate("xyz")}
    cols.update({f"linear_acceleration.{a}": f_s[:, i] for i, a in enumerate("xyz")})
    t = np.arange(n, dtype=np.int64) * 5_000_000
    data = TopicData(
        topic=topics.IMU, msgtype=topics.IMU_TYPE, log_time_ns=t, stamp_ns=t, frame_id=frame,
        columns=cols,
    )  # fmt: skip
    return data, w_base, f_base


def _tree() -> dict[str, Transform]:
    q = Rotation.from_euler("xyz", MOUNT_RPY).as_quat()
    return {
        topics.IMU_FRAME: Transform(
            parent=topics.BASE_FRAME, child=topics.IMU_FRAME, translation_m=(0.1, 0.0, 0.06),
            rotation_xyzw=tuple(float(v) for v in q), source=topics.TF_STATIC,  # type: ignore[arg-type]
        )
    }  # fmt: skip


def test_rates_and_accelerations_come_back_in_base_link() -> None:
    imu, w_base, f_base = _imu(np.random.default_rng(1), 50, topics.IMU_FRAME)
    mount = imu_mount(imu.topic, imu.frame_id, _tree(), None)
    assert mount.source == topics.TF_STATIC and mount.warning is None
    out = imu_in_base(imu, mount)
    assert out.frame_id == topics.BASE_FRAME
    got_w = np.column_stack([out.column(f"angular_velocity.{a}") for a in "xyz"])
    got_f = np.column_stack([out.column(f"linear_acceleration.{a}") for a in "xyz"])
    np.testing.assert_allclose(got_w, w_base, atol=1e-14)
    np.testing.assert_allclose(got_f, f_base, atol=1e-14)
    # This mount by hand: imu x = base -y, imu y = base z, imu z = base -x.
    np.testing.assert_allclose(imu.column("angular_velocity.z"), -w_base[:, 0], atol=1e-14)
    np.testing.assert_allclose(imu.column("angular_velocity.y"), w_base[:, 2], atol=1e-14)
    np.testing.assert_allclose(imu.column("angular_velocity.x"), -w_base[:, 1], atol=1e-14)


def test_orientation_of_the_base_from_the_sensors() -> None:
    world_from_base = Rotation.random(20, random_state=3)
    base_from_sensor = Rotation.from_euler("xyz", MOUNT_RPY)
    world_from_sensor = world_from_base * base_from_sensor  # what the IMU reports
    got = base_orientation(world_from_sensor.as_quat(), base_from_sensor.as_quat())
    assert all(Rotation.from_quat(got).approx_equal(world_from_base, atol=1e-12))


def test_the_robot_description_states_the_mount_for_logs_without_tf() -> None:
    text = thesis_robot().source.replace(
        "accel_bias_initial_std_mps2 = 2.0e-2",
        "accel_bias_initial_std_mps2 = 2.0e-2\nmount_rpy_rad = [1.5707963267948966, 0.0, "
        "-1.5707963267948966]",
    )
    robot = parse_robot(text)
    imu, w_base, _ = _imu(np.random.default_rng(3), 10, "some_imu")
    mount = imu_mount(imu.topic, imu.frame_id, {}, robot)
    assert mount.source == "robot description" and mount.warning is None
    out = imu_in_base(imu, mount)
    got = np.column_stack([out.column(f"angular_velocity.{a}") for a in "xyz"])
    np.testing.assert_allclose(got, w_base, atol=1e-14)
    assert mount.translation_m == robot.sensors.imu.position_m


def test_a_named_frame_without_transform_warns_or_is_an_error_when_strict() -> None:
    imu, _, _ = _imu(np.random.default_rng(4), 5, "imu_sensor")
    mount = imu_mount(imu.topic, imu.frame_id, _tree(), thesis_robot())
    assert mount.source == "missing (identity assumed)"
    assert mount.warning is not None and "imu_sensor" in mount.warning
    assert imu_in_base(imu, mount) is imu
    with pytest.raises(UsageError, match="imu_sensor"):
        imu_mount(imu.topic, imu.frame_id, _tree(), thesis_robot(), strict=True)
    # base_link, or no frame named: identity without a word.
    for frame in ("", topics.BASE_FRAME):
        assert imu_mount(imu.topic, frame, {}, None).warning is None


@pytest.fixture(scope="module")
def unknown_frame_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    robot = thesis_robot()
    config = SyntheticConfig(duration_s=4.0, seed=2)
    stream = (
        dataclasses.replace(tc, frame_id="imu_sensor") if tc.topic == topics.IMU else tc
        for tc in synthetic_topics(robot, config)
    )
    path = tmp_path_factory.mktemp("frames") / "unknown_frame.mcap"
    write_synthetic_log(path, robot, config, topic_stream=stream)
    return path


def test_analyze_warns_names_the_transform_and_fails_under_strict_frames(
    unknown_frame_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "a"
    main(["analyze", str(unknown_frame_log), "-o", str(out), "--only", "ekf"])
    report = json.loads((out / "metrics.json").read_text())
    frame = report["configuration"]["sensor_frames"][topics.IMU]
    assert frame["frame_id"] == "imu_sensor"
    assert frame["source"] == "missing (identity assumed)"
    text = json.dumps(report["warnings"])
    assert "imu_sensor" in text and "identity assumed" in text
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        main(["analyze", str(unknown_frame_log), "-o", str(tmp_path / "b"), "--strict-frames"])
    assert exc.value.code == ExitCode.USAGE
    err = capsys.readouterr().err
    assert "imu_sensor" in err and "mount_rpy_rad" in err and "Traceback" not in err


def test_a_urdf_imu_link_is_the_mount_when_the_log_has_no_transform(
    turtlebot3_urdf: Callable[..., str],
) -> None:
    from amr_tool.datasets.urdf_robot import parse_urdf

    rpy = " ".join(repr(float(v)) for v in MOUNT_RPY)
    bracket = f"""
  <joint name="imu_joint" type="fixed">
    <parent link="base_link"/><child link="imu_link"/>
    <origin xyz="0.1 0 0.06" rpy="{rpy}"/>
  </joint>
  <link name="imu_link"/>"""
    urdf = parse_urdf(turtlebot3_urdf(bracket), "rotated_imu.urdf")
    imu, w_base, _ = _imu(np.random.default_rng(2), 30, topics.IMU_FRAME)
    mount = imu_mount(imu.topic, imu.frame_id, {}, None, urdf=urdf)
    assert mount.source == "URDF" and mount.warning is None
    got = imu_in_base(imu, mount)
    w = np.column_stack([got.column(f"angular_velocity.{a}") for a in "xyz"])
    np.testing.assert_allclose(w, w_base, atol=1e-12)
    # the log's own transform wins over the URDF's
    assert imu_mount(imu.topic, imu.frame_id, _tree(), None, urdf=urdf).source == topics.TF_STATIC


def test_base_footprint_is_base_links_axes_unless_the_log_says_otherwise() -> None:
    imu, _, _ = _imu(np.random.default_rng(4), 10, topics.IMU_FRAME)
    mount = imu_mount(imu.topic, "base_footprint", {}, None, strict=True)
    assert mount.source == "REP 120 base_footprint" and mount.warning is None
    assert mount.rotation_xyzw == (0.0, 0.0, 0.0, 1.0)
    tilted = Transform(
        parent=topics.BASE_FRAME, child="base_footprint", translation_m=(0.0, 0.0, -0.01),
        rotation_xyzw=(0.0, 0.0, 0.7071067811865476, 0.7071067811865476), source=topics.TF_STATIC,
    )  # fmt: skip
    stated = imu_mount(imu.topic, "base_footprint", {"base_footprint": tilted}, None)
    assert stated.source == topics.TF_STATIC

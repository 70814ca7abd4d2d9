"""Any pose topic as the metrics' reference: ATE and RPE against evo's APE and RPE, WGS-84 ENU
against closed forms, and the errors for unusable references."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap_ros2.writer import Writer as Ros2Writer

from amr_tool.cli.main import main
from amr_tool.datasets import topics
from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.messages import MSGDEFS
from amr_tool.datasets.robot import thesis_robot
from amr_tool.datasets.synthetic import (
    SyntheticConfig,
    integrate,
    make_profile,
    synthetic_topics,
)
from amr_tool.errors import ExitCode, UsageError
from amr_tool.estimators import metrics, reference_pose
from amr_tool.estimators.metrics import Planar

PWCS = "geometry_msgs/msg/PoseWithCovarianceStamped"
PWCS_DEF = (
    "std_msgs/Header header\ngeometry_msgs/PoseWithCovariance pose\n"
    + "=" * 80
    + "\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
    + "=" * 80
    + "\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
    + "=" * 80
    + "\nMSG: geometry_msgs/PoseWithCovariance\ngeometry_msgs/Pose pose\nfloat64[36] covariance\n"
    + "=" * 80
    + "\nMSG: geometry_msgs/Pose\ngeometry_msgs/Point position\n"
    "geometry_msgs/Quaternion orientation\n"
    + "=" * 80
    + "\nMSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n"
    + "=" * 80
    + "\nMSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"
)
MAP_FROM_ODOM = (0.4, np.array([2.0, -1.0]))  # the reference's map frame, from odom
EVERY = 10  # one reference pose per ten IMU samples (20 Hz)


def _evo_traj(t_ns: np.ndarray, x: np.ndarray, y: np.ndarray, yaw: np.ndarray):  # type: ignore[no-untyped-def]
    from evo.core.trajectory import PoseTrajectory3D

    xyz = np.column_stack([x, y, np.zeros_like(x)])
    wxyz = np.column_stack([np.cos(yaw / 2), np.zeros_like(x), np.zeros_like(x), np.sin(yaw / 2)])
    return PoseTrajectory3D(positions_xyz=xyz, orientations_quat_wxyz=wxyz, timestamps=t_ns * 1e-9)


def _evo_ape(ref, est, alignment: str) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    """evo's translation and rotation-angle APE RMSE after its association and alignment."""
    import copy

    from evo.core import metrics as evo_metrics
    from evo.core import sync

    ref_s, est_s = sync.associate_trajectories(ref, est, max_diff=1e-6)
    est_s = copy.deepcopy(est_s)
    if alignment == "origin":
        est_s.align_origin(ref_s)
    elif alignment == "se2":
        est_s.align(ref_s, correct_scale=False)
    out = []
    for relation in (
        evo_metrics.PoseRelation.translation_part,
        evo_metrics.PoseRelation.rotation_angle_rad,
    ):
        ape = evo_metrics.APE(relation)
        ape.process_data((ref_s, est_s))
        out.append(ape.get_statistic(evo_metrics.StatisticsType.rmse))
    return out[0], out[1]


def _evo_rpe(ref, est, delta_m: float) -> tuple[float, float, int]:  # type: ignore[no-untyped-def]
    from evo.core import metrics as evo_metrics
    from evo.core import sync

    ref_s, est_s = sync.associate_trajectories(ref, est, max_diff=1e-6)
    out = []
    for relation in (
        evo_metrics.PoseRelation.translation_part,
        evo_metrics.PoseRelation.rotation_angle_rad,
    ):
        rpe = evo_metrics.RPE(
            relation,
            delta=delta_m,
            delta_unit=evo_metrics.Unit.meters,
            all_pairs=False,
            pairs_from_reference=True,
        )
        rpe.process_data((ref_s, est_s))
        out.append(rpe.get_statistic(evo_metrics.StatisticsType.rmse))
    return out[0], out[1], len(rpe.error)


def _figure_eight(t_s: np.ndarray) -> np.ndarray:
    x = 3.0 * np.sin(0.2 * t_s)
    y = 1.5 * np.sin(0.4 * t_s)
    yaw = np.unwrap(np.arctan2(0.6 * np.cos(0.4 * t_s), 0.6 * np.cos(0.2 * t_s)))
    return np.column_stack([x, y, yaw])


def _in_map(pose: np.ndarray) -> np.ndarray:
    yaw, t = MAP_FROM_ODOM
    c, s = np.cos(yaw), np.sin(yaw)
    return np.column_stack(
        [
            c * pose[:, 0] - s * pose[:, 1] + t[0],
            s * pose[:, 0] + c * pose[:, 1] + t[1],
            pose[:, 2] + yaw,
        ]
    )


def _arrays() -> tuple[Planar, Planar]:
    """A drifting estimate at 100 Hz in odom; a noisy reference in map at every 10th stamp."""
    rng = np.random.default_rng(3)
    t_ns = 1_000_000_000 + np.arange(6001, dtype=np.int64) * 10_000_000
    truth = _figure_eight(t_ns * 1e-9)
    drift = np.cumsum(rng.normal(0.0, 2e-3, size=(len(t_ns), 3)), axis=0)
    est = truth + drift
    noise = rng.normal(0.0, [0.02, 0.02, 0.01], (len(t_ns[::EVERY]), 3))
    ref_pose = _in_map(truth[::EVERY]) + noise
    estimate = Planar(t_ns=t_ns, x_m=est[:, 0], y_m=est[:, 1], yaw_rad=_wrap(est[:, 2]))
    reference = Planar(
        t_ns=t_ns[::EVERY], x_m=ref_pose[:, 0], y_m=ref_pose[:, 1], yaw_rad=ref_pose[:, 2]
    )
    return estimate, reference


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.mod(a + np.pi, 2 * np.pi) - np.pi


@pytest.mark.parametrize("alignment", ["none", "origin", "se2"])
def test_ate_equals_evo_ape(alignment: str) -> None:
    estimate, reference = _arrays()
    assoc = reference_pose.at_reference(estimate, reference)
    ours = metrics.absolute_error(assoc, alignment)
    evo_t, evo_r = _evo_ape(
        _evo_traj(reference.t_ns, reference.x_m, reference.y_m, reference.yaw_rad),
        _evo_traj(estimate.t_ns, estimate.x_m, estimate.y_m, estimate.yaw_rad),
        alignment,
    )
    assert ours["samples"] == len(reference)
    assert ours["rmse_m"] == pytest.approx(evo_t, abs=1e-6)
    assert ours["rmse_yaw_rad"] == pytest.approx(evo_r, abs=1e-6)
    if alignment == "none":
        assert ours["rmse_m"] > 1.0  # the map frame is 2.2 m and 0.4 rad away: not a no-op


def test_rpe_equals_evo_rpe() -> None:
    estimate, reference = _arrays()
    assoc = reference_pose.at_reference(estimate, reference)
    ours = metrics.relative_pose_error(assoc, 1.0)
    evo_t, evo_r, pairs = _evo_rpe(
        _evo_traj(reference.t_ns, reference.x_m, reference.y_m, reference.yaw_rad),
        _evo_traj(estimate.t_ns, estimate.x_m, estimate.y_m, estimate.yaw_rad),
        1.0,
    )
    assert ours["pairs"] == pairs > 10
    assert ours["rmse_m"] == pytest.approx(evo_t, abs=1e-9)
    assert ours["rmse_yaw_rad"] == pytest.approx(evo_r, abs=1e-9)
    # per axis: the translation's components square-sum to it
    assert ours["rmse_x_m"] ** 2 + ours["rmse_y_m"] ** 2 == pytest.approx(ours["rmse_m"] ** 2)


def test_estimate_is_interpolated_at_the_reference_stamps() -> None:
    # A straight line at 1 m/s sampled at 10 Hz; reference stamps halfway and one beyond.
    t = np.arange(11, dtype=np.int64) * 100_000_000
    est = Planar(t_ns=t, x_m=t * 1e-9, y_m=np.zeros(11), yaw_rad=np.zeros(11))
    tr = np.array([50_000_000, 550_000_000, 2_000_000_000])
    ref = Planar(t_ns=tr, x_m=tr * 1e-9, y_m=np.zeros(3), yaw_rad=np.zeros(3))
    assoc = reference_pose.at_reference(est, ref)
    assert assoc.outside == 1
    np.testing.assert_allclose(assoc.est[:, 0], [0.05, 0.55], atol=1e-15)


def test_enu_matches_the_local_radii_of_curvature() -> None:
    # Small steps north and east of a fix: the meridian and prime-vertical radii (closed form).
    lat0, lon0, alt0 = 48.137, 11.575, 520.0
    a, e2 = 6378137.0, 0.00669437999014
    phi = np.radians(lat0)
    m = a * (1 - e2) / (1 - e2 * np.sin(phi) ** 2) ** 1.5
    n = a / np.sqrt(1 - e2 * np.sin(phi) ** 2)
    d = 1e-5  # degrees: about 1.1 m
    e, no, u = reference_pose.enu_from_geodetic(
        np.array([lat0 + d, lat0, lat0]),
        np.array([lon0, lon0 + d, lon0]),
        np.array([alt0, alt0, alt0 + 10.0]),
        (lat0, lon0, alt0),
    )
    np.testing.assert_allclose(no[0], (m + alt0) * np.radians(d), rtol=1e-6)
    np.testing.assert_allclose(e[1], (n + alt0) * np.cos(phi) * np.radians(d), rtol=1e-6)
    np.testing.assert_allclose([e[0], no[1], e[2], no[2]], 0.0, atol=1e-6)
    np.testing.assert_allclose(u[2], 10.0, atol=1e-9)
    # The equator at the prime meridian is (a, 0, 0) in ECEF.
    x, y, z = reference_pose.ecef_from_geodetic(np.zeros(1), np.zeros(1), np.zeros(1))
    np.testing.assert_allclose([x[0], y[0], z[0]], [a, 0.0, 0.0], atol=1e-9)


def _navsat(lat: np.ndarray, lon: np.ndarray, status: np.ndarray) -> TopicData:
    t = np.arange(len(lat), dtype=np.int64) * 1_000_000_000
    return TopicData(
        topic="/gps/fix",
        msgtype="sensor_msgs/msg/NavSatFix",
        log_time_ns=t,
        stamp_ns=t,
        columns={
            "latitude": lat,
            "longitude": lon,
            "altitude": np.full(len(lat), 100.0),
            "status.status": status,
        },
    )


def test_navsatfix_becomes_enu_about_the_first_fix_and_drops_no_fix() -> None:
    lat = np.array([10.0, 10.0, 10.00001, np.nan])
    lon = np.array([20.0, 20.00001, 20.0, 20.0])
    ref = reference_pose.from_topic(_navsat(lat, lon, np.array([-1.0, 0.0, 0.0, 0.0])))
    assert ref.dropped == 2 and not ref.has_yaw
    assert ref.origin_lla == (10.0, 20.00001, 100.0)
    assert ref.trajectory.x_m[0] == 0.0 and ref.trajectory.y_m[0] == 0.0
    assert ref.trajectory.x_m[1] < -1.0 and ref.trajectory.y_m[1] > 1.0
    # No heading: origin alignment and RPE are left out with the reason, se2 runs.
    t = np.arange(3, dtype=np.int64) * 1_000_000_000
    import pandas as pd

    est = pd.DataFrame(
        {"t_ns": t, "x_m": [0.0, 1.0, 2.0], "y_m": [0.0, 0.5, 0.0], "yaw_rad": np.zeros(3)}
    )
    out = reference_pose.compare_at_reference({"ekf": est}, ref, alignments=("origin", "se2"))[
        "ekf"
    ]
    assert "skipped" in out["ate"]["origin"] and "skipped" in out["rpe"]
    assert "rmse_yaw_rad" not in out["ate"]["se2"] and out["ate"]["se2"]["samples"] == 2


def test_a_topic_without_a_pose_is_a_usage_error() -> None:
    data = TopicData(
        topic="/cmd_vel",
        msgtype="geometry_msgs/msg/Twist",
        log_time_ns=np.zeros(2, np.int64),
        stamp_ns=np.zeros(2, np.int64),
    )
    with pytest.raises(UsageError, match="holds no pose"):
        reference_pose.from_topic(data)
    message = reference_pose.missing_reference_message(
        "/nope", {"/amcl_pose": PWCS, "/imu": topics.IMU_TYPE}
    )
    assert "/amcl_pose" in message and "/imu" not in message


# --- end to end: a log with a PoseWithCovarianceStamped reference, through `analyze` ---------


def _write_log(path: Path) -> None:
    """Encoders and IMU of the synthetic thesis robot (its description in the metadata) and
    /amcl_pose, the truth in a shifted map frame with noise at every 10th IMU stamp, all
    written with mcap_ros2's writer."""
    robot = thesis_robot()
    config = SyntheticConfig(duration_s=20.0, seed=5)
    rng = np.random.default_rng(11)
    with path.open("wb") as f:
        writer = Ros2Writer(f)
        writer.add_metadata(topics.META_ROBOT, {"toml": robot.source})
        imu_ns = None
        for tc in synthetic_topics(robot, config):
            if tc.topic == topics.JOINT_STATES:
                schema = writer.register_msgdef("sensor_msgs/msg/JointState", MSGDEFS[tc.msgtype])
                for k, t in enumerate(tc.t_ns):
                    writer.write_message(
                        tc.topic,
                        schema,
                        {
                            "header": _header(int(t), ""),
                            "name": list(tc.names),
                            "position": tc.columns["position"][k].tolist(),
                            "velocity": tc.columns["velocity"][k].tolist(),
                            "effort": tc.columns["effort"][k].tolist(),
                        },
                        log_time=int(t),
                    )
            elif tc.topic == topics.IMU:
                imu_ns = tc.t_ns
                schema = writer.register_msgdef("sensor_msgs/msg/Imu", MSGDEFS[tc.msgtype])
                c = tc.columns
                for k, t in enumerate(tc.t_ns):
                    writer.write_message(
                        tc.topic,
                        schema,
                        {
                            "header": _header(int(t), tc.frame_id),
                            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                            "orientation_covariance": [-1.0] + [0.0] * 8,
                            "angular_velocity": {
                                a: float(c[f"angular_velocity.{a}"][k]) for a in "xyz"
                            },
                            "angular_velocity_covariance": [0.0] * 9,
                            "linear_acceleration": {
                                a: float(c[f"linear_acceleration.{a}"][k]) for a in "xyz"
                            },
                            "linear_acceleration_covariance": [0.0] * 9,
                        },
                        log_time=int(t),
                    )
        assert imu_ns is not None
        t_ref = imu_ns[::EVERY]
        truth = integrate(make_profile(config), (t_ref - config.start_ns) * 1e-9)
        pose = _in_map(np.column_stack([truth.x_m, truth.y_m, truth.yaw_rad]))
        pose += rng.normal(0.0, [0.02, 0.02, 0.01], pose.shape)
        schema = writer.register_msgdef(PWCS, PWCS_DEF)
        for k, t in enumerate(t_ref):
            writer.write_message(
                "/amcl_pose",
                schema,
                {
                    "header": _header(int(t), "map"),
                    "pose": {
                        "pose": {
                            "position": {"x": pose[k, 0], "y": pose[k, 1], "z": 0.0},
                            "orientation": {
                                "x": 0.0,
                                "y": 0.0,
                                "z": float(np.sin(pose[k, 2] / 2)),
                                "w": float(np.cos(pose[k, 2] / 2)),
                            },
                        },
                        "covariance": [0.0] * 36,
                    },
                },
                log_time=int(t),
            )
        writer.finish()


def _header(t_ns: int, frame: str) -> dict[str, object]:
    return {"stamp": {"sec": t_ns // 10**9, "nanosec": t_ns % 10**9}, "frame_id": frame}


def _reference_from_log(path: Path):  # type: ignore[no-untyped-def]
    """/amcl_pose as an evo trajectory, read with mcap_ros2's decoder (not amr-tool's)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    rows = []
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(topics=["/amcl_pose"]):
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            t = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            rows.append((t, p.x, p.y, 2 * np.arctan2(q.z, q.w)))
    a = np.array(rows)
    return _evo_traj(a[:, 0].astype(np.int64), a[:, 1], a[:, 2], a[:, 3])


@pytest.fixture(scope="module")
def analyzed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    path = tmp_path_factory.mktemp("log") / "amcl.mcap"
    _write_log(path)
    out = path.with_name("out")
    main(
        [
            "analyze",
            str(path),
            "-o",
            str(out),
            "--only",
            "ekf",
            "--reference",
            "/amcl_pose",
            "--align",
            "none,origin,se2",
        ]
    )
    return path, out


@pytest.mark.parametrize("alignment", ["none", "origin", "se2"])
def test_analyze_ate_against_a_pose_topic_equals_evo(
    analyzed: tuple[Path, Path], alignment: str
) -> None:
    from evo.tools import file_interface

    path, out = analyzed
    report = json.loads((out / "metrics.json").read_text())
    ekf = report["estimators"]["ekf"]
    assert ekf["trajectory_reference"]["topic"] == "/amcl_pose"
    assert ekf["trajectory_reference"]["msgtype"] == PWCS
    smoother = ekf["trajectory"]["smoother"]
    assert smoother["outside_estimate_span"] == 0
    ref = _reference_from_log(path)
    est = file_interface.read_tum_trajectory_file(str(out / "ekf_smoother.tum"))
    evo_t, evo_r = _evo_ape(ref, est, alignment)
    ours = smoother["ate"][alignment]
    assert ours["samples"] == ref.num_poses
    assert ours["rmse_m"] == pytest.approx(evo_t, abs=1e-6)
    assert ours["rmse_yaw_rad"] == pytest.approx(evo_r, abs=1e-6)
    if alignment == "none":
        assert ours["rmse_m"] > 1.0


def test_analyze_rpe_against_a_pose_topic_equals_evo(analyzed: tuple[Path, Path]) -> None:
    from evo.tools import file_interface

    path, out = analyzed
    smoother = json.loads((out / "metrics.json").read_text())["estimators"]["ekf"]["trajectory"][
        "smoother"
    ]
    est = file_interface.read_tum_trajectory_file(str(out / "ekf_smoother.tum"))
    evo_t, evo_r, pairs = _evo_rpe(_reference_from_log(path), est, 1.0)
    assert smoother["rpe"]["pairs"] == pairs > 3
    assert smoother["rpe"]["rmse_m"] == pytest.approx(evo_t, abs=1e-6)
    assert smoother["rpe"]["rmse_yaw_rad"] == pytest.approx(evo_r, abs=1e-6)


def test_a_missing_reference_topic_is_one_paragraph(
    analyzed: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, _ = analyzed
    with pytest.raises(SystemExit) as exc:
        main(["analyze", str(path), "-o", str(tmp_path / "o"), "--reference", "/nope"])
    assert exc.value.code == ExitCode.USAGE
    err = capsys.readouterr().err
    assert "/nope" in err and "/amcl_pose" in err and "Traceback" not in err
    with pytest.raises(SystemExit) as exc:
        main(["analyze", str(path), "-o", str(tmp_path / "o2"), "--align", "sim3"])
    assert exc.value.code == ExitCode.USAGE


def test_pose_stamped_yaw_is_the_zyx_yaw_of_a_tilted_pose() -> None:
    from scipy.spatial.transform import Rotation

    euler_zyx = np.array([[1.0, 0.2, -0.1], [2.5, -0.3, 0.25], [-2.9, 0.1, 0.4]])
    q = Rotation.from_euler("ZYX", euler_zyx).as_quat()  # xyzw
    t = np.array([3, 1, 2], dtype=np.int64) * 1_000_000_000  # out of order: sorted by stamp
    data = TopicData(
        topic="/pose",
        msgtype="geometry_msgs/PoseStamped",  # the ROS 1 spelling is accepted too
        log_time_ns=t,
        stamp_ns=t,
        frame_id="map",
        columns={
            "pose.position.x": np.array([3.0, 1.0, 2.0]),
            "pose.position.y": np.zeros(3),
            **{f"pose.orientation.{a}": q[:, k] for k, a in enumerate("xyzw")},
        },
    )
    ref = reference_pose.from_topic(data)
    assert ref.msgtype == "geometry_msgs/msg/PoseStamped" and ref.frame_id == "map"
    np.testing.assert_array_equal(ref.trajectory.x_m, [1.0, 2.0, 3.0])
    yaw = np.unwrap(euler_zyx[[1, 2, 0], 0])
    np.testing.assert_allclose(ref.trajectory.yaw_rad, yaw, atol=1e-12)


def test_a_late_reference_moved_back_by_its_offset_scores_as_the_punctual_one() -> None:
    """A reference stamped 40 ms late (its clock against the estimate's), shifted by
    --reference-time-offset-s 0.04, gives the punctual reference's figures exactly; unshifted,
    the lag shows as error."""
    import dataclasses

    import pandas as pd

    estimate, reference = _arrays()
    frame = pd.DataFrame(
        {"t_ns": estimate.t_ns, "x_m": estimate.x_m, "y_m": estimate.y_m,
         "yaw_rad": estimate.yaw_rad}
    )  # fmt: skip
    punctual = reference_pose.PoseReference(
        topic="/amcl_pose", msgtype=PWCS, frame_id="map", trajectory=reference, has_yaw=True
    )
    late_t = dataclasses.replace(reference, t_ns=reference.t_ns + 40_000_000)
    late = dataclasses.replace(punctual, trajectory=late_t)
    want = reference_pose.compare_at_reference({"est": frame}, punctual)
    got = reference_pose.compare_at_reference({"est": frame}, late.shifted(0.04))
    assert got == want
    lagged = reference_pose.compare_at_reference({"est": frame}, late)
    assert lagged["est"]["ate"]["se2"]["rmse_m"] != want["est"]["ate"]["se2"]["rmse_m"]
    assert late.shifted(0.04).to_metrics()["time_offset_s"] == 0.04
    assert late.shifted(0.0) is late


def test_a_reference_time_offset_needs_a_reference_topic() -> None:
    from amr_tool.estimators.analysis.config import AnalysisConfig

    with pytest.raises(UsageError, match="--reference TOPIC"):
        AnalysisConfig.from_options(reference_time_offset_s=0.05)
    config = AnalysisConfig.from_options(reference_topic="/odom", reference_time_offset_s=0.05)
    assert config.key()["reference_time_offset_s"] == 0.05
    assert "reference_time_offset_s" not in AnalysisConfig().key()

"""`amr-tool calibrate` through the real entry point, on synthetic logs whose sensors come from a
true robot that differs from the description the log carries (`datasets.synthetic`, exact
kinematics), and `analyze --robot CALIBRATED.toml` using what it wrote."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator
from pathlib import Path

import pytest

from amr_tool.cli.main import main
from amr_tool.datasets import topics
from amr_tool.datasets.robot import Robot, load_robot, thesis_robot
from amr_tool.datasets.synthetic import (
    SyntheticConfig,
    TopicColumns,
    synthetic_topics,
    write_synthetic_log,
)
from amr_tool.errors import ExitCode

NOMINAL = thesis_robot()
G = NOMINAL.geometry
TRUE_RADIUS = 0.98 * G.drive_wheel_radius_m
TRUE_TRACK = 1.05 * G.track_m


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    try:
        main(argv)
        code = 0
    except SystemExit as exc:
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def _true_robot() -> Robot:
    geometry = dataclasses.replace(G, drive_wheel_radius_m=TRUE_RADIUS, half_track_m=TRUE_TRACK / 2)
    return dataclasses.replace(NOMINAL, geometry=geometry)


def _write(path: Path, *, sensors: Robot, profile: str, imu_delay_ns: int = 0) -> Path:
    cfg = SyntheticConfig(duration_s=20.0, profile=profile, radius_m=1.0, seed=2)

    def stream() -> Iterator[TopicColumns]:
        for tc in synthetic_topics(sensors, cfg):
            if tc.topic == topics.IMU and imu_delay_ns:
                tc = dataclasses.replace(tc, t_ns=tc.t_ns + imu_delay_ns)  # stamped late
            yield tc

    write_synthetic_log(path, NOMINAL, cfg, topic_stream=stream())  # the log: nominal robot
    return path


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("calibrate")
    return {
        "miscalibrated": _write(d / "mis.mcap", sensors=_true_robot(), profile="figure_eight"),
        "nominal": _write(d / "nom.mcap", sensors=NOMINAL, profile="figure_eight"),
        "delayed": _write(
            d / "late.mcap", sensors=NOMINAL, profile="figure_eight", imu_delay_ns=35_000_000
        ),
        "straight": _write(d / "straight.mcap", sensors=NOMINAL, profile="straight"),
    }


def _dead_reckoning_ate(metrics_dir: Path) -> float:
    m = json.loads((metrics_dir / "metrics.json").read_text())
    return float(m["estimators"]["ekf"]["trajectory"]["dead_reckoning"]["ate"]["origin"]["rmse_m"])


def test_calibrate_with_reference_then_analyze_uses_the_calibrated_robot(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, robot_file = tmp_path / "cal", tmp_path / "calibrated.toml"
    code, _, err = _run(
        [
            "calibrate",
            str(logs["miscalibrated"]),
            "--reference",
            topics.TRUE_ODOM,
            "-o",
            str(out),
            "--write-robot",
            str(robot_file),
        ],
        capsys,
    )
    assert code == 0, err
    report = json.loads((out / "calibration.json").read_text())
    assert (out / "calibration.png").stat().st_size > 1000
    assert report["mode"] == "reference"
    est = report["estimates"]
    for side in ("right_radius_m", "left_radius_m"):
        assert est[side]["value"] == pytest.approx(TRUE_RADIUS, rel=0.002)
        lo, hi = est[side]["ci95"]
        assert lo <= TRUE_RADIUS <= hi
    assert est["track_m"]["value"] == pytest.approx(TRUE_TRACK, rel=0.005)
    n = len(report["correlation"]["parameters"])
    assert len(report["correlation"]["matrix"]) == n
    ate = report["ate_encoder_odometry"]
    assert ate["nominal"]["origin"]["rmse_m"] >= 5 * ate["calibrated"]["origin"]["rmse_m"]

    cal = load_robot(robot_file).calibration
    assert cal is not None
    assert cal.right_wheel_radius_m == pytest.approx(TRUE_RADIUS, rel=0.002)
    assert cal.effective_track_m == pytest.approx(TRUE_TRACK, rel=0.005)

    before, after = tmp_path / "a_nominal", tmp_path / "a_calibrated"
    for target, extra in ((before, []), (after, ["--robot", str(robot_file)])):
        code, _, err = _run(
            ["analyze", str(logs["miscalibrated"]), "--only", "ekf", "-o", str(target), *extra],
            capsys,
        )
        assert code == 0, err
    config = json.loads((after / "metrics.json").read_text())["estimators"]["ekf"]["config"]
    mean_radius = (cal.right_wheel_radius_m + cal.left_wheel_radius_m) / 2
    assert config["wheel_radius_m"] == pytest.approx(mean_radius, rel=1e-12)
    assert config["half_track_m"] == pytest.approx(cal.effective_track_m / 2, rel=1e-12)
    assert _dead_reckoning_ate(before) >= 5 * _dead_reckoning_ate(after)


def test_imu_delay_estimated_and_handed_to_the_ekf(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The estimate, and the EKF reading it from the calibrated robot (the EKF's ATE after the
    correction is scored on the simulator's logs: tests/sim/test_calibrate_sim.py)."""
    robot_file = tmp_path / "late.toml"
    code, _, err = _run(
        [
            "calibrate",
            str(logs["delayed"]),
            "-o",
            str(tmp_path / "c"),
            "--write-robot",
            str(robot_file),
        ],
        capsys,
    )
    assert code == 0, err
    cal = load_robot(robot_file).calibration
    assert cal is not None
    assert cal.imu_time_offset_s == pytest.approx(0.035, abs=0.002)
    code, _, err = _run(
        [
            "analyze",
            str(logs["delayed"]),
            "--robot",
            str(robot_file),
            "--only",
            "ekf",
            "-o",
            str(tmp_path / "a"),
        ],
        capsys,
    )
    assert code == 0, err
    config = json.loads((tmp_path / "a" / "metrics.json").read_text())["estimators"]["ekf"]
    assert config["config"]["calibration"]["imu_time_offset_s"] == cal.imu_time_offset_s


def test_straight_log_warns_and_gives_no_track(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "s"
    code, stdout, err = _run(
        ["calibrate", str(logs["straight"]), "--reference", topics.TRUE_ODOM, "-o", str(out)],
        capsys,
    )
    assert code == 0, err
    assert "poor excitation" in err
    track = json.loads((out / "calibration.json").read_text())["estimates"]["track_m"]
    assert track["value"] is None and track["identifiable"] is False
    assert "track_m" in stdout and "not identifiable" in stdout


def test_unknown_reference_topic_is_one_paragraph(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, err = _run(
        ["calibrate", str(logs["nominal"]), "--reference", "/nope", "-o", str(tmp_path / "x")],
        capsys,
    )
    assert code == ExitCode.USAGE
    assert err.startswith("amr-tool: error: The log has no topic /nope to use as --reference")
    assert "/ground_truth/odom" in err and "Traceback" not in err


def test_write_robot_urdf_snippet_has_the_calibrated_wheels(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--write-robot FILE.urdf: a URDF snippet whose wheel links' radii and joints' separation
    along y are the true robot's (read with ElementTree, then with analyze's URDF reader)."""
    import xml.etree.ElementTree as ET

    from amr_tool.datasets.urdf_robot import parse_urdf

    urdf = tmp_path / "wheels.urdf"
    code, _, err = _run(
        [
            "calibrate",
            str(logs["miscalibrated"]),
            "--reference",
            topics.TRUE_ODOM,
            "-o",
            str(tmp_path / "c"),
            "--write-robot",
            str(urdf),
        ],
        capsys,
    )
    assert code == 0, err
    root = ET.fromstring(urdf.read_text())
    radii = {
        link.get("name"): float(link.find("collision/geometry/cylinder").get("radius"))  # type: ignore[union-attr]
        for link in root.findall("link")
        if link.find("collision") is not None
    }
    assert len(radii) == 2
    for r in radii.values():
        assert r == pytest.approx(TRUE_RADIUS, rel=0.002)
    ys = {
        j.get("name"): float(j.find("origin").get("xyz").split()[1])  # type: ignore[union-attr]
        for j in root.findall("joint")
    }
    assert set(ys) == {"right_wheel_joint", "left_wheel_joint"}
    assert ys["left_wheel_joint"] > 0 > ys["right_wheel_joint"]
    assert ys["left_wheel_joint"] - ys["right_wheel_joint"] == pytest.approx(TRUE_TRACK, rel=0.005)
    parsed = parse_urdf(urdf.read_text(), str(urdf))
    assert parsed.wheel_separation_m == pytest.approx(TRUE_TRACK, rel=0.005)
    assert parsed.wheel_radius_m == pytest.approx(TRUE_RADIUS, rel=0.002)

"""`amr-tool info` and `amr-tool demo-log` through the real entry point."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from amr_tool.cli.main import main
from amr_tool.datasets import topics
from amr_tool.errors import ExitCode

TURTLEBOT = Path("/work/shared/data/turtlebot3/turtlebot3.mcap")


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    try:
        main(argv)
        code = 0
    except SystemExit as exc:
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("demo") / "demo.mcap"
    try:
        main(["demo-log", "-o", str(path), "--duration", "3", "--seed", "5"])
    except SystemExit as exc:  # click may exit 0 after a command
        assert not exc.code
    return path


def test_demo_log_then_info_json(demo: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _run(["info", str(demo), "--json"], capsys)
    assert code == 0
    report = json.loads(out)
    by_topic = {t["topic"]: t for t in report["topics"]}
    # 3 s sampled at the thesis robot's rates, both ends included.
    assert by_topic[topics.IMU]["message_count"] == 601
    assert by_topic[topics.IMU]["rate_hz"] == pytest.approx(200.0)
    assert by_topic[topics.JOINT_STATES]["message_count"] == 301
    assert all(by_topic[t]["message_count"] == 301 for t in topics.MOUNT_WRENCHES)
    assert by_topic[topics.IMU]["gaps_over_5x_period"] == 0
    assert report["robot"]["name"] == "thesis_amr"
    assert report["scenario"]["seed"] == 5 and report["scenario"]["duration_s"] == 3.0
    assert report["run"]["created_by"] == "amr-tool demo-log"
    assert report["message_count"] == sum(t["message_count"] for t in report["topics"])
    assert report["duration_s"] == pytest.approx(3.0)
    assert by_topic[topics.IMU]["span_s"] == pytest.approx(3.0)
    assert report["damaged"] is False


def test_info_text_names_topics_and_robot(demo: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = _run(["info", str(demo)], capsys)
    assert code == 0 and not err
    assert "thesis_amr" in out
    line = next(ln for ln in out.splitlines() if ln.startswith(topics.IMU + " "))
    assert topics.IMU_TYPE in line and "601" in line and "200.00" in line


def test_info_on_turtlebot3(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _run(["info", str(TURTLEBOT), "--json"], capsys)
    assert code == 0
    counts = {t["topic"]: t["message_count"] for t in json.loads(out)["topics"]}
    assert counts == {
        "/joint_states": 2741,
        "/imu": 2253,
        "/odom": 2741,
        "/cmd_vel": 2335,
        "/scan": 457,
    }


def test_info_on_a_truncated_log_prints_and_exits_3(
    demo: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cut = tmp_path / "cut.mcap"
    data = demo.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    code, out, err = _run(["info", str(cut)], capsys)
    assert code == ExitCode.DAMAGED_INPUT
    assert topics.IMU in out  # what could be read is still shown
    assert "warning:" in err and "damaged" in err


def test_info_on_unusable_input_exits_4(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap at all")
    code, _, err = _run(["info", str(junk)], capsys)
    assert code == ExitCode.BAD_INPUT
    assert "magic" in err and "Traceback" not in err
    code, _, err = _run(["info", str(tmp_path / "missing.mcap")], capsys)
    assert code == ExitCode.BAD_INPUT and "does not exist" in err


def test_demo_log_refuses_to_overwrite(demo: Path, capsys: pytest.CaptureFixture[str]) -> None:
    before = os.stat(demo).st_mtime_ns
    code, _, err = _run(["demo-log", "-o", str(demo)], capsys)
    assert code == ExitCode.USAGE and "exists" in err
    assert os.stat(demo).st_mtime_ns == before

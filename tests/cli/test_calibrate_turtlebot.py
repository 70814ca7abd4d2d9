"""`amr-tool calibrate` on the shared TurtleBot3 log (Gazebo; its /odom is the simulator's world
pose, so the reference): radius and track with their intervals, encoder-only ATE against /odom
before and after. Skipped when the file is absent."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from amr_tool.cli.main import main

TURTLEBOT = Path("/work/shared/data/turtlebot3/turtlebot3.mcap")

pytestmark = pytest.mark.skipif(not TURTLEBOT.exists(), reason="shared TurtleBot3 log absent")


def test_turtlebot3_radius_track_and_ate(tmp_path: Path) -> None:
    out = tmp_path / "tb3"
    try:
        main(
            [
                "calibrate",
                str(TURTLEBOT),
                "--reference",
                "/odom",
                "--wheel-radius-m",
                "0.033",
                "--half-track-m",
                "0.1435",
                "-o",
                str(out),
            ]
        )
    except SystemExit as exc:
        assert not exc.code
    report = json.loads((out / "calibration.json").read_text())
    assert report["topics"]["imu"] == "/imu"  # found by type
    est = report["estimates"]
    for name in ("right_radius_m", "left_radius_m", "track_m"):
        e = est[name]
        assert e["identifiable"], e
        lo, hi = e["ci95"]
        assert lo < e["value"] < hi
    # the published Waffle figures are 0.033 m and 0.287 m; a twist fit gives 0.0325 and 0.294
    for name in ("right_radius_m", "left_radius_m"):
        assert 0.031 < est[name]["value"] < 0.034
    assert 0.27 < est["track_m"]["value"] < 0.30
    ate = report["ate_encoder_odometry"]
    for kind in (ate, ate["encoder_distance_gyro_heading"]):
        assert (
            kind["nominal"]["origin"]["rmse_m"] > 0 and kind["calibrated"]["origin"]["rmse_m"] > 0
        )
    # with the gyro's heading the calibrated odometry is the better one (0.043 -> 0.038 m)
    gyro = ate["encoder_distance_gyro_heading"]
    assert gyro["calibrated"]["origin"]["rmse_m"] < gyro["nominal"]["origin"]["rmse_m"]

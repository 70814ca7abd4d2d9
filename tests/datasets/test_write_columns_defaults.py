"""`LogWriter.write_columns` fills array fields from a scalar, one row, or nothing (defaults);
read back with mcap_ros2's own decoder, not ours."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import LogWriter

T0 = 1_700_000_000 * 10**9


def _decoded(path: Path) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append(msg)
    return out


def test_scalar_row_and_missing_array_fields(tmp_path: Path) -> None:
    n = 4
    t = T0 + np.arange(n, dtype=np.int64) * 10_000_000
    row = np.arange(9.0)
    path = tmp_path / "defaults.mcap"
    with LogWriter(path) as w:
        w.write_columns(
            "/odom",
            topics.ODOM_TYPE,
            t,
            {"pose.pose.position.x": np.arange(n, dtype=float), "pose.covariance": 0.25},
            frame_id="map",
            child_frame_id="base_link",
        )
        w.write_columns(
            "/imu",
            topics.IMU_TYPE,
            t,
            {"angular_velocity.z": np.ones(n), "linear_acceleration_covariance": row},
            frame_id="imu_link",
        )
    got = _decoded(path)
    for k, msg in enumerate(got["/odom"]):
        assert msg.pose.pose.position.x == k
        assert list(msg.pose.covariance) == [0.25] * 36  # scalar broadcast
        assert list(msg.twist.covariance) == [0.0] * 36  # missing: zeros
        assert msg.pose.pose.orientation.w == 1.0  # missing quaternion: identity
    for msg in got["/imu"]:
        assert list(msg.linear_acceleration_covariance) == row.tolist()  # one row for all
        assert list(msg.angular_velocity_covariance) == [0.0] * 9
        # no orientation (REP 145): orientation_covariance[0] = -1
        assert list(msg.orientation_covariance) == [-1.0] + [0.0] * 8

"""The reader's element subsets (`skip_fields` entries "field[i,j]": only those elements of an
array read), as analyze reads the covariances (`inputs.UNREAD_FIELDS`), against the values
mcap_ros2's writer encoded, over two frame_id lengths (two fixed layouts)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from mcap_ros2.writer import Writer as Ros2Writer

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import read_log
from amr_tool.datasets.messages import MSGDEFS
from amr_tool.estimators.inputs import UNREAD_FIELDS

T0 = 1_700_000_000_000_000_000


def _xyz(v: np.ndarray) -> dict[str, float]:
    return {a: float(x) for a, x in zip("xyz", v, strict=True)}


def test_covariance_elements_read_as_written(tmp_path: Path) -> None:
    rng = np.random.default_rng(8)
    n = 60
    twist_cov = rng.normal(size=(n, 36))
    ocov = np.tile(rng.normal(size=9), (n, 1))  # one constant matrix: no memory per message
    gcov = rng.normal(size=(n, 9))
    path = tmp_path / "cov.mcap"
    with open(path, "wb") as f:
        w = Ros2Writer(f, chunk_size=4096)
        odom = w.register_msgdef(topics.ODOM_TYPE, MSGDEFS[topics.ODOM_TYPE])
        imu = w.register_msgdef(topics.IMU_TYPE, MSGDEFS[topics.IMU_TYPE])
        for k in range(n):
            t = T0 + k * 10_000_000
            header = {
                "stamp": {"sec": t // 10**9, "nanosec": t % 10**9},
                "frame_id": "odom" if k % 2 else "odometry_frame",
            }
            w.write_message(
                topics.WHEEL_ODOM,
                odom,
                {
                    "header": header,
                    "child_frame_id": "base_link",
                    "pose": {
                        "pose": {
                            "position": _xyz(np.zeros(3)),
                            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                        },
                        "covariance": [0.0] * 36,
                    },
                    "twist": {
                        "twist": {
                            "linear": _xyz(rng.normal(size=3)),
                            "angular": _xyz(rng.normal(size=3)),
                        },
                        "covariance": twist_cov[k].tolist(),
                    },
                },
                log_time=t,
            )
            w.write_message(
                topics.IMU,
                imu,
                {
                    "header": {**header, "frame_id": "imu_link" if k % 2 else "imu"},
                    "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                    "orientation_covariance": ocov[k].tolist(),
                    "angular_velocity": _xyz(rng.normal(size=3)),
                    "angular_velocity_covariance": gcov[k].tolist(),
                    "linear_acceleration": _xyz(rng.normal(size=3)),
                    "linear_acceleration_covariance": [0.0] * 9,
                },
                log_time=t,
            )
        w.finish()
    log = read_log(path, [topics.WHEEL_ODOM, topics.IMU], skip_fields=UNREAD_FIELDS)
    o, i = log.topics[topics.WHEEL_ODOM], log.topics[topics.IMU]
    np.testing.assert_array_equal(o.columns["twist.covariance"], twist_cov[:, [0, 35]])
    np.testing.assert_array_equal(i.columns["orientation_covariance"], ocov[:, [0, 4, 8]])
    np.testing.assert_array_equal(i.columns["angular_velocity_covariance"], gcov[:, [0, 4, 8]])
    assert i.columns["orientation_covariance"].strides[0] == 0  # a broadcast of one row
    assert i.columns["angular_velocity_covariance"].strides[0] > 0
    assert "pose.covariance" not in o.columns
    assert "linear_acceleration_covariance" not in i.columns
    full = read_log(path, [topics.WHEEL_ODOM], skip_fields=())
    np.testing.assert_array_equal(
        full.topics[topics.WHEEL_ODOM].columns["twist.covariance"], twist_cov
    )

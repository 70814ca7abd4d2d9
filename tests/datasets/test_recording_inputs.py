"""The plain data of a recording: validation, the default sources, and the rate rule of the
views (docs/VIEWER.md, "Rates"), checked against stamps worked out by hand."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from amr_tool.datasets.recording_inputs import (
    PALETTE,
    TRAJECTORY_COLORS,
    RecordingInputs,
    named_color,
    rows_at_rate,
)
from amr_tool.datasets.robot import thesis_robot

T0_NS = 1_700_000_000_123_456_789


def _pose(t_ns: list[int]) -> pd.DataFrame:
    n = len(t_ns)
    return pd.DataFrame({"t_ns": t_ns, "x_m": [0.0] * n, "y_m": [0.0] * n, "yaw_rad": [0.0] * n})


def test_bad_inputs_name_the_missing_column() -> None:
    robot = thesis_robot()
    with pytest.raises(ValueError, match=r"trajectories\['ekf'\] lacks columns \['yaw_rad'\]"):
        RecordingInputs(
            robot=robot,
            trajectories={"ekf": pd.DataFrame({"t_ns": [0], "x_m": [0.0], "y_m": [0.0]})},
        )
    with pytest.raises(ValueError, match="pose_source"):
        RecordingInputs(robot=robot, pose_source="truth")
    with pytest.raises(ValueError, match="series panel"):
        RecordingInputs(robot=robot, series={"ekf/": pd.DataFrame({"t_ns": [0]})})


def test_sources_default_to_truth_then_ekf_and_t0_to_the_earliest_stamp() -> None:
    robot = thesis_robot()
    both = RecordingInputs(
        robot=robot, trajectories={"ekf": _pose([5, 6]), "truth": _pose([7]), "odom": _pose([])}
    )
    assert both.chosen_pose_source == "truth"
    assert both.earliest_ns() == 5
    only_odom = RecordingInputs(robot=robot, trajectories={"odom": _pose([3])})
    assert only_odom.chosen_pose_source == "odom"
    assert RecordingInputs(robot=robot).chosen_pose_source is None
    assert RecordingInputs(robot=robot).earliest_ns() is None


def test_known_names_keep_their_colour_and_others_cycle_the_palette() -> None:
    assert named_color("truth", TRAJECTORY_COLORS, 5) == TRAJECTORY_COLORS["truth"]
    assert named_color("other", TRAJECTORY_COLORS, 1) == PALETTE[1]
    assert named_color("other", TRAJECTORY_COLORS, len(PALETTE) + 2) == PALETTE[2]


def test_a_view_at_30_hz_keeps_the_first_sample_of_each_interval_from_t0() -> None:
    t = T0_NS + np.arange(20, dtype=np.int64) * 10_000_000  # 100 Hz
    # 1/30 s = 33 333 333 ns: sample i at 10 i ms opens interval k when i = ceil(10 k / 3)
    np.testing.assert_array_equal(rows_at_rate(t, T0_NS, 30.0), [0, 4, 7, 10, 14, 17])
    # the intervals are counted from t0, not from the first stamp: with t0 5 ms earlier sample
    # i is at 10 i + 5 ms and opens interval k when 10 i + 5 >= 100 k / 3
    np.testing.assert_array_equal(rows_at_rate(t, T0_NS - 5_000_000, 30.0), [0, 3, 7, 10, 13, 17])
    ok = np.ones(20, dtype=bool)
    ok[[4, 5]] = False  # the next finite sample of the interval takes the place of row 4
    np.testing.assert_array_equal(rows_at_rate(t, T0_NS, 30.0, ok), [0, 6, 7, 10, 14, 17])
    np.testing.assert_array_equal(rows_at_rate(t, T0_NS, None, ok), np.flatnonzero(ok))
    assert rows_at_rate(t[:0], T0_NS, 30.0).size == 0


def test_unsorted_stamps_keep_the_first_row_of_each_interval_in_row_order() -> None:
    t = T0_NS + np.array([50, 0, 60, 10, 120], dtype=np.int64) * 1_000_000
    # 20 Hz, 50 ms intervals: rows 0 and 2 share [50, 100) ms, rows 1 and 3 share [0, 50) ms
    np.testing.assert_array_equal(rows_at_rate(t, T0_NS, 20.0), [0, 1, 4])

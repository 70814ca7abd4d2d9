"""Trajectory metrics against closed forms and against evo (a second implementation)."""

from __future__ import annotations

import numpy as np
import pytest

from amr_tool.estimators import metrics
from amr_tool.estimators.metrics import Associated, Planar


def _figure_eight(n: int = 2000, seed: int = 0) -> np.ndarray:
    t = np.linspace(0.0, 60.0, n)
    x = 3.0 * np.sin(0.2 * t)
    y = 1.5 * np.sin(0.4 * t)
    yaw = np.unwrap(np.arctan2(np.gradient(y), np.gradient(x)))
    return np.column_stack([x, y, yaw])


def _assoc(est: np.ndarray, ref: np.ndarray) -> Associated:
    t = np.arange(len(ref), dtype=np.int64) * 10_000_000
    return Associated(t_ns=t, est=est, ref=ref, outside=0)


def test_known_offset_gives_known_ate() -> None:
    ref = _figure_eight()
    est = ref + np.array([0.1, -0.2, 0.05])
    ate = metrics.absolute_error(_assoc(est, ref), "none")
    assert ate["rmse_m"] == pytest.approx(np.hypot(0.1, 0.2), abs=1e-12)
    assert ate["max_m"] == pytest.approx(np.hypot(0.1, 0.2), abs=1e-12)
    assert ate["rmse_x_m"] == pytest.approx(0.1, abs=1e-12)
    assert ate["rmse_y_m"] == pytest.approx(0.2, abs=1e-12)
    assert ate["rmse_yaw_rad"] == pytest.approx(0.05, abs=1e-12)
    assert ate["alignment"] == "none"


def test_yaw_error_is_wrapped() -> None:
    ref = _figure_eight()
    est = ref.copy()
    est[:, 2] += 2 * np.pi + 0.01
    assert metrics.absolute_error(_assoc(est, ref), "none")["rmse_yaw_rad"] == pytest.approx(0.01)


@pytest.mark.parametrize("alignment", ["se2", "origin"])
def test_alignment_recovers_a_known_transform(alignment: str) -> None:
    ref = _figure_eight()
    yaw, t = 0.7, np.array([4.0, -2.5])
    # The estimate lives in a frame rotated and shifted from the truth's: est = T^-1 ref.
    c, s = np.cos(-yaw), np.sin(-yaw)
    shifted = ref[:, :2] - t
    est = np.column_stack(
        [
            c * shifted[:, 0] - s * shifted[:, 1],
            s * shifted[:, 0] + c * shifted[:, 1],
            ref[:, 2] - yaw,
        ]
    )
    ate = metrics.absolute_error(_assoc(est, ref), alignment)
    assert ate["rmse_m"] < 1e-12 and ate["rmse_yaw_rad"] < 1e-12
    if alignment == "se2":
        got_yaw, got_t = metrics.align_se2(est[:, :2], ref[:, :2])
        assert got_yaw == pytest.approx(yaw, abs=1e-12)
        np.testing.assert_allclose(got_t, t, atol=1e-12)
    assert metrics.absolute_error(_assoc(est, ref), "none")["rmse_m"] > 1.0


def test_association_interpolates_instead_of_taking_the_nearest_stamp() -> None:
    # Truth at 10 Hz along a straight line at 1 m/s; estimate stamps halfway between samples.
    t_truth = np.arange(0, 101) * 100_000_000
    truth = Planar(t_ns=t_truth, x_m=t_truth * 1e-9, y_m=np.zeros(101), yaw_rad=np.zeros(101))
    t_est = t_truth[:-1] + 50_000_000
    est = Planar(t_ns=t_est, x_m=t_est * 1e-9, y_m=np.zeros(100), yaw_rad=np.zeros(100))
    assoc = metrics.associate(est, truth)
    ate = metrics.absolute_error(assoc, "none")
    assert ate["rmse_m"] < 1e-12  # nearest stamp would give 0.05 m
    late = Planar(t_ns=t_est + 10_000_000_000, x_m=est.x_m, y_m=est.y_m, yaw_rad=est.yaw_rad)
    assert metrics.associate(late, truth).outside == 100


def test_relative_error_per_metre_closed_form() -> None:
    # Odometry that overestimates distance by 2 % on a straight line: 0.02 m per m travelled.
    s = np.linspace(0.0, 20.0, 2001)
    ref = np.column_stack([s, np.zeros_like(s), np.zeros_like(s)])
    est = np.column_stack([1.02 * s, np.zeros_like(s), np.zeros_like(s)])
    rel = metrics.relative_error_per_m(_assoc(est, ref), segment_m=1.0)
    assert rel["translation_error_m_per_m_mean"] == pytest.approx(0.02, rel=1e-9)
    assert rel["yaw_error_rad_per_m_mean"] == pytest.approx(0.0, abs=1e-15)
    # A heading that drifts 0.01 rad per metre.
    est = np.column_stack([s, np.zeros_like(s), 0.01 * s])
    rel = metrics.relative_error_per_m(_assoc(est, ref), segment_m=2.0)
    assert rel["yaw_error_rad_per_m_mean"] == pytest.approx(0.01, rel=1e-6)


def _evo_traj(xyyaw: np.ndarray, t_s: np.ndarray):
    from evo.core.trajectory import PoseTrajectory3D

    xyz = np.column_stack([xyyaw[:, 0], xyyaw[:, 1], np.zeros(len(xyyaw))])
    h = xyyaw[:, 2] / 2
    wxyz = np.column_stack([np.cos(h), np.zeros_like(h), np.zeros_like(h), np.sin(h)])
    return PoseTrajectory3D(positions_xyz=xyz, orientations_quat_wxyz=wxyz, timestamps=t_s)


@pytest.mark.parametrize("alignment", ["none", "se2"])
def test_ate_matches_evo(alignment: str) -> None:
    from evo.core import metrics as evo_metrics

    rng = np.random.default_rng(3)
    ref = _figure_eight(1500)
    c, s = np.cos(0.3), np.sin(0.3)
    est = np.column_stack(
        [
            c * ref[:, 0] - s * ref[:, 1] + 1.0 + rng.normal(0, 0.05, len(ref)),
            s * ref[:, 0] + c * ref[:, 1] - 0.5 + rng.normal(0, 0.05, len(ref)),
            ref[:, 2] + 0.3 + rng.normal(0, 0.02, len(ref)),
        ]
    )
    ours = metrics.absolute_error(_assoc(est, ref), alignment)
    t_s = np.arange(len(ref)) * 0.01
    traj_ref, traj_est = _evo_traj(ref, t_s), _evo_traj(est, t_s)
    if alignment == "se2":
        traj_est.align(traj_ref, correct_scale=False)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((traj_ref, traj_est))
    assert ours["rmse_m"] == pytest.approx(
        ape.get_statistic(evo_metrics.StatisticsType.rmse), rel=1e-9
    )
    assert ours["max_m"] == pytest.approx(
        ape.get_statistic(evo_metrics.StatisticsType.max), rel=1e-9
    )
    rot = evo_metrics.APE(evo_metrics.PoseRelation.rotation_angle_rad)
    rot.process_data((traj_ref, traj_est))
    assert ours["rmse_yaw_rad"] == pytest.approx(
        rot.get_statistic(evo_metrics.StatisticsType.rmse), rel=1e-6
    )

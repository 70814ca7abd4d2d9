"""Estimator results -> RecordingInputs, checked against closed forms and invariances."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import pytest
from scipy.stats import norm

from amr_tool.datasets import topics
from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.recording_inputs import (
    RecordingInputs,
    caster_column,
    dissipative_columns,
    load_column,
)
from amr_tool.datasets.robot import CASTERS, WHEELS, Wheel, thesis_robot
from amr_tool.estimators.analysis.recording import recording_inputs_from_results, tracking_error
from amr_tool.estimators.base import AnalysisInputs
from amr_tool.estimators.caster import CasterResult
from amr_tool.estimators.com import ComEstimate, ComResult
from amr_tool.estimators.dissipative import DissipativeResult
from amr_tool.estimators.ekf import EkfResult

N = 300
T_NS = 5_000_000_000 + np.arange(N, dtype=np.int64) * 10_000_000
S = (T_NS - T_NS[0]) * 1e-9


def _circle() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    yaw = 0.6 * S
    return 2.0 * np.sin(yaw), 2.0 * (1 - np.cos(yaw)), yaw


def _odometry(x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> TopicData:
    zeros = np.zeros_like(x)
    return TopicData(
        topic=topics.TRUE_ODOM,
        msgtype=topics.ODOM_TYPE,
        log_time_ns=T_NS,
        stamp_ns=T_NS,
        columns={
            "pose.pose.position.x": x,
            "pose.pose.position.y": y,
            "pose.pose.orientation.x": zeros,
            "pose.pose.orientation.y": zeros,
            "pose.pose.orientation.z": np.sin(yaw / 2),
            "pose.pose.orientation.w": np.cos(yaw / 2),
        },
    )


def _se2(
    x: np.ndarray, y: np.ndarray, yaw: np.ndarray, a: float, t: tuple[float, float]
) -> pd.DataFrame:
    c, s = np.cos(a), np.sin(a)
    return pd.DataFrame(
        {"t_ns": T_NS, "x_m": c * x - s * y + t[0], "y_m": s * x + c * y + t[1], "yaw_rad": yaw + a}
    )


def _inputs() -> AnalysisInputs:
    return AnalysisInputs(robot=thesis_robot(), true_odom=_odometry(*_circle()))


def test_ekf_in_its_own_odom_frame_lands_on_the_truth() -> None:
    """An estimate that is the truth seen from another frame (a rigid SE(2) move) is shown on
    the truth exactly, with zero error; the 3-sigma band is 3 x the std columns."""
    x, y, yaw = _circle()
    filt = _se2(x, y, yaw, 0.7, (-1.0, 3.0))
    filt["x_m_std"], filt["y_m_std"], filt["yaw_rad_std"] = 0.01, 0.02, 0.003
    filt["kind"] = np.arange(N) % 2  # encoders, gyro alternating
    filt["nis"] = 1.0 + S
    dr = _se2(x, y, yaw, -0.2, (0.5, 0.5))
    result = EkfResult(filter=filt, smoother=filt.copy(), dead_reckoning=dr)
    rec = recording_inputs_from_results(_inputs(), {"ekf": result})
    assert set(rec.trajectories) == {"truth", "ekf", "smoother", "dead_reckoning"}
    for name in ("ekf", "dead_reckoning"):
        got = rec.trajectories[name]
        np.testing.assert_allclose(got["x_m"], x, atol=1e-12)
        np.testing.assert_allclose(got["y_m"], y, atol=1e-12)
        np.testing.assert_allclose(np.cos(got["yaw_rad"] - yaw), 1.0, atol=1e-12)
    panel = rec.series["ekf/error_y"]
    np.testing.assert_allclose(panel["ekf_m"], 0.0, atol=1e-12)
    np.testing.assert_allclose(panel["ekf_m_upper"], 0.06)
    np.testing.assert_allclose(panel["ekf_m_lower"], -0.06)
    np.testing.assert_allclose(
        rec.series["ekf/error_yaw/dead_reckoning"]["dead_reckoning_rad"], 0.0, atol=1e-12
    )
    # NIS bounds, two-sided 95 %: 2 dof (encoders) in closed form -2 ln(1 - p); 1 dof (gyro)
    # is a squared standard normal.
    enc, gyro = rec.series["ekf/nis_encoders"], rec.series["ekf/nis_gyro"]
    assert len(enc) == len(gyro) == N // 2
    np.testing.assert_allclose(enc["nis_upper"], -2 * np.log(0.025), rtol=1e-12)
    np.testing.assert_allclose(enc["nis_lower"], -2 * np.log(0.975), rtol=1e-12)
    np.testing.assert_allclose(gyro["nis_upper"], norm.ppf(0.9875) ** 2, rtol=1e-10)
    np.testing.assert_array_equal(gyro["t_ns"], T_NS[1::2])


def test_tracking_error_of_a_reference_ahead_and_to_the_left() -> None:
    x, y, yaw = _circle()
    ahead, left = 0.2, -0.05
    ref = pd.DataFrame(
        {
            "t_ns": T_NS,
            "x_m": x + ahead * np.cos(yaw) - left * np.sin(yaw),
            "y_m": y + ahead * np.sin(yaw) + left * np.cos(yaw),
            "yaw_rad": yaw + 0.1,
        }
    )
    actual = pd.DataFrame({"t_ns": T_NS, "x_m": x, "y_m": y, "yaw_rad": yaw})
    err = tracking_error(ref, actual)
    np.testing.assert_allclose(err["e_x_m"], ahead, rtol=1e-9)
    np.testing.assert_allclose(err["e_y_m"], left, rtol=1e-9)
    np.testing.assert_allclose(err["e_yaw_rad"], 0.1, rtol=1e-9)


def test_caster_predictions_keep_the_logs_measured_angles() -> None:
    measured = TopicData(
        topic=topics.TRUE_CASTERS,
        msgtype=topics.JOINT_STATE_TYPE,
        log_time_ns=T_NS,
        stamp_ns=T_NS,
        columns={"position": np.tile(np.arange(4.0), (N, 1)) * 0.1},
        names=topics.SWIVEL_JOINTS,
    )
    table = pd.DataFrame(
        {"t_ns": T_NS[::2]}
        | {
            f"{w.label}_{m}_rad": S[::2] * (k + 1)
            for k, w in enumerate(CASTERS)
            for m in ("thesis", "exact", "measured")
        }
    )
    result = CasterResult(angles=table)
    inputs = AnalysisInputs(robot=thesis_robot(), true_casters=measured)
    rec = recording_inputs_from_results(inputs, {"caster": result})
    assert set(rec.caster_angles) == {"measured", "thesis", "exact"}
    np.testing.assert_array_equal(
        rec.caster_angles["measured"][caster_column(Wheel.REAR_LEFT_CASTER)], 3 * 0.1
    )
    assert len(rec.caster_angles["measured"]) == N  # the log's full rate, not the table's
    np.testing.assert_array_equal(
        rec.caster_angles["exact"][caster_column(Wheel.FRONT_LEFT_CASTER)], 2 * S[::2]
    )


def test_dissipative_force_opposes_each_wheels_travel() -> None:
    rng = np.random.default_rng(3)
    samples: dict[str, np.ndarray] = {"t_ns": T_NS}
    speed = {w: rng.choice([-1.0, 1.0], N) * rng.uniform(0.1, 1.0, N) for w in WHEELS}
    psi = {w: rng.uniform(-np.pi, np.pi, N) for w in CASTERS}
    for w in WHEELS:
        samples[f"{w.label}_dissipative_n"] = rng.uniform(0.5, 3.0, N)  # positive: resisting
        samples[f"{w.label}_rolling_speed_mps"] = speed[w]
        samples[f"{w.label}_normal_n"] = np.full(N, 100.0 + w)
    for w in CASTERS:
        samples[f"{w.label}_psi_rad"] = psi[w]
    result = DissipativeResult(samples=pd.DataFrame(samples))
    rec = recording_inputs_from_results(_inputs(), {"dissipative": result})
    assert rec.dissipative_n is not None and rec.wheel_loads_n is not None
    for w in WHEELS:
        fx, fy = (rec.dissipative_n[c].to_numpy() for c in dissipative_columns(w))
        # The wheel's velocity at the contact, in base_link: speed along its rolling direction.
        ux, uy = (np.cos(psi[w]), np.sin(psi[w])) if w.is_caster else (1.0, 0.0)
        vx, vy = speed[w] * ux, speed[w] * uy
        np.testing.assert_allclose(
            np.hypot(fx, fy), samples[f"{w.label}_dissipative_n"], rtol=1e-12
        )
        np.testing.assert_allclose(
            (fx * vx + fy * vy) / np.hypot(fx, fy) / np.hypot(vx, vy), -1.0, atol=1e-12
        )
        np.testing.assert_array_equal(rec.wheel_loads_n[load_column(w)], 100.0 + w)


def test_com_windows_over_time_and_the_final_estimate() -> None:
    windows = pd.DataFrame(
        {
            "t_start_ns": T_NS[:10],
            "t_end_ns": T_NS[1:11],
            "kind": ["rest"] * 10,
            "sensed_mass_kg": np.full(10, 80.0),
            "apparent_x_m": np.linspace(0.0, 0.1, 10),
            "apparent_y_m": np.zeros(10),
            "corrected_x_m": np.full(10, 0.09),
            "corrected_y_m": np.full(10, 0.045),
        }
    )
    estimate = ComEstimate(
        com_m=np.array([0.09, 0.045, 0.05]),
        com_std_m=np.array([0.002, 0.001, float("nan")]),
        sensed_com_m=np.array([0.09, 0.045, 0.3]),
        sensed_mass_kg=80.0,
        sensed_mass_std_kg=0.1,
        total_mass_kg=90.0,
        payload_mass_kg=0.0,
        height_observed=False,
        n_windows=10,
    )
    result = ComResult(windows=windows, estimate=estimate, source="rest")
    rec = recording_inputs_from_results(_inputs(), {"com": result})
    assert rec.com_estimate is not None
    np.testing.assert_array_equal(rec.com_estimate["t_ns"], T_NS[1:11])  # stamped at window ends
    np.testing.assert_array_equal(rec.com_estimate["x_m"], 0.09)
    assert rec.com_final_m == (0.09, 0.045)
    assert rec.com_final_cov_m2 == pytest.approx((4e-6, 0.0, 1e-6))
    assert list(rec.series["com/sensed_mass"].columns) == ["t_ns", "sensed_mass_kg"]


@dataclass(frozen=True, slots=True, kw_only=True)
class _FutureResult:
    """An estimator the recording does not know: only the result protocol."""

    frames: dict[str, pd.DataFrame] = field(default_factory=dict)
    skipped: str | None = None
    warnings: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        return "future"

    def to_metrics(self) -> dict[str, object]:
        return {}

    def tables(self) -> dict[str, pd.DataFrame]:
        return dict(self.frames)

    def without_tables(self) -> _FutureResult:
        return _FutureResult(skipped=self.skipped, warnings=self.warnings)


def test_unknown_estimators_become_panels_and_skipped_ones_vanish() -> None:
    table = pd.DataFrame({"t_ns": T_NS, "gain": S, "label": ["a"] * N, "ok": [True] * N})
    results = {
        "future": _FutureResult(frames={"trace": table, "summary": pd.DataFrame({"a": [1]})}),
        "ekf": EkfResult(skipped="needs /joint_states"),
    }
    rec = recording_inputs_from_results(_inputs(), results)
    assert list(rec.series) == ["future/trace"]
    assert list(rec.series["future/trace"].columns) == ["t_ns", "gain"]
    assert "ekf" not in rec.trajectories


def test_without_a_robot_a_plain_body_is_drawn() -> None:
    # a recording draws a six-mount robot or a plain body, never neither nor both
    with pytest.raises(ValueError, match="robot"):
        RecordingInputs()
    rec = recording_inputs_from_results(AnalysisInputs(robot=None), {})
    assert rec.robot is None and rec.body is not None
    rec = recording_inputs_from_results(AnalysisInputs(robot=None), {}, robot=thesis_robot())
    assert rec.robot == thesis_robot() and rec.body is None

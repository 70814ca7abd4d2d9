"""Calibration against closed-form kinematics: the motion comes from `datasets.synthetic`'s exact
integration of a twist profile (Gauss-Legendre, independent of calibration's midpoint
odometry); wheel angles, gyro and reference are generated here from the true parameters."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from amr_tool.datasets.synthetic import SyntheticConfig, integrate, make_profile, sample_times_s
from amr_tool.errors import UsageError
from amr_tool.estimators.calibration import (
    CalibrationInputs,
    Series,
    calibrate,
    coarse_offset_s,
)

R_NOM, TRACK_NOM = 0.0825, 0.5
COUNT_RAD = 2 * np.pi / 16384


def _log(
    *,
    r_right: float = R_NOM,
    r_left: float = R_NOM,
    track: float = TRACK_NOM,
    gyro_scale: float = 1.0,
    bias: float = 0.004,
    imu_delay_s: float = 0.0,
    profile: str = "figure_eight",
    duration_s: float = 40.0,
    slip_windows: int = 0,
    seed: int = 3,
) -> dict[str, Series]:
    cfg = SyntheticConfig(duration_s=duration_s, profile=profile, radius_m=1.0, speed_mps=0.5)
    prof = make_profile(cfg)
    rng = np.random.default_rng(seed)

    def ns(t: np.ndarray) -> np.ndarray:
        return np.round(t * 1e9).astype(np.int64)

    te = sample_times_s(100.0, duration_s)
    m = integrate(prof, te)
    c = track / 2
    th = np.column_stack(
        [(m.distance_m + c * m.yaw_rad) / r_right, (m.distance_m - c * m.yaw_rad) / r_left]
    )
    if slip_windows:
        # wheel spin: the right wheel turns 0.3 rad extra within 0.2 s, ground motion unchanged
        for start in rng.choice(np.arange(200, len(te) - 100, 150), slip_windows, replace=False):
            th[start : start + 20, 0] += np.linspace(0, 0.3, 20)
            th[start + 20 :, 0] += 0.3
    th = np.floor(th / COUNT_RAD) * COUNT_RAD
    tg = sample_times_s(200.0, duration_s)
    omega = integrate(prof, tg - imu_delay_s).omega_radps  # stamped imu_delay_s late
    gyro = gyro_scale * omega + bias + rng.normal(0.0, 2.4e-4 * np.sqrt(200.0), len(tg))
    ref = integrate(prof, sample_times_s(100.0, duration_s))
    return {
        "encoders": Series(t_ns=ns(te), values=th),
        "gyro": Series(t_ns=ns(tg), values=gyro),
        "reference": Series(
            t_ns=ns(ref.t_s), values=np.column_stack([ref.x_m, ref.y_m, ref.yaw_rad])
        ),
    }


def _inputs(series: dict[str, Series], *, reference: bool) -> CalibrationInputs:
    return CalibrationInputs(
        encoders=series["encoders"],
        gyro=series["gyro"],
        reference=series["reference"] if reference else None,
        nominal_radius_m=R_NOM,
        nominal_track_m=TRACK_NOM,
    )


def _covers(est: object, truth: float) -> bool:
    lo, hi = est.ci95  # type: ignore[attr-defined]
    return bool(lo <= truth <= hi)


def test_with_reference_recovers_every_parameter_and_its_interval_covers_it() -> None:
    truth = {
        "right_radius_m": R_NOM,
        "left_radius_m": 0.98 * R_NOM,
        "track_m": 1.05 * TRACK_NOM,
        "gyro_scale": 1.01,
        "gyro_bias_radps": 0.004,
        "imu_time_offset_s": 0.035,
    }
    series = _log(
        r_left=truth["left_radius_m"],
        track=truth["track_m"],
        gyro_scale=truth["gyro_scale"],
        imu_delay_s=0.035,
    )
    res = calibrate(_inputs(series, reference=True))
    assert res.mode == "reference" and not res.warnings
    e = res.estimates
    for name in ("right_radius_m", "left_radius_m"):
        assert e[name].value == pytest.approx(truth[name], rel=0.002)
    assert e["track_m"].value == pytest.approx(truth["track_m"], rel=0.005)
    assert e["gyro_scale"].value == pytest.approx(truth["gyro_scale"], rel=0.005)
    assert e["imu_time_offset_s"].value == pytest.approx(0.035, abs=0.002)
    for name, value in truth.items():
        assert _covers(e[name], value), (name, e[name], value)
    # the reference shares the encoders' clock here
    assert _covers(e["reference_time_offset_s"], 0.0)
    corr = res.correlation
    assert corr.shape == (7, 7)
    np.testing.assert_allclose(np.diag(corr), 1.0, atol=1e-9)


def test_without_reference_only_ratios_are_identified() -> None:
    r_left, track = 0.98 * R_NOM, 1.05 * TRACK_NOM
    res = calibrate(_inputs(_log(r_left=r_left, track=track), reference=False))
    e = res.estimates
    assert res.mode == "no_reference"
    for name in ("right_radius_m", "left_radius_m", "track_m", "gyro_scale"):
        assert not e[name].identifiable and e[name].value is None and e[name].reason
    true_ratio = track / ((R_NOM + r_left) / 2)
    est = e["track_to_radius_if_nominal_gyro_scale"]
    assert est.value == pytest.approx(true_ratio, rel=0.005)
    assert _covers(est, true_ratio)
    assert e["left_to_right_radius"].value == pytest.approx(0.98, rel=0.002)


def test_without_reference_gyro_scale_when_the_geometry_is_nominal() -> None:
    res = calibrate(_inputs(_log(gyro_scale=1.02), reference=False))
    est = res.estimates["gyro_scale_if_nominal_track_to_radius"]
    assert est.value == pytest.approx(1.02, rel=0.005)
    assert _covers(est, 1.02)


def test_time_offset_without_reference() -> None:
    res = calibrate(_inputs(_log(imu_delay_s=0.035), reference=False))
    assert res.estimates["imu_time_offset_s"].value == pytest.approx(0.035, abs=0.002)


def test_robust_loss_keeps_the_estimate_through_wheel_spin() -> None:
    truth_left, truth_track = 0.98 * R_NOM, 1.05 * TRACK_NOM
    series = _log(r_left=truth_left, track=truth_track, slip_windows=6)
    e = calibrate(_inputs(series, reference=True)).estimates
    assert e["left_radius_m"].value == pytest.approx(truth_left, rel=0.002)
    assert e["right_radius_m"].value == pytest.approx(R_NOM, rel=0.002)
    assert e["track_m"].value == pytest.approx(truth_track, rel=0.005)


def test_straight_only_log_warns_and_gives_no_track() -> None:
    series = _log(r_left=0.98 * R_NOM, profile="straight", duration_s=20.0)
    res = calibrate(_inputs(series, reference=True))
    track = res.estimates["track_m"]
    assert not track.identifiable and track.value is None and track.ci95 is None
    assert "poor excitation" in track.reason
    assert any("poor excitation" in w for w in res.warnings)
    assert any(w.startswith("track_m not estimated") for w in res.warnings)
    # straight runs still give the radii against the reference
    assert res.estimates["left_radius_m"].value == pytest.approx(0.98 * R_NOM, rel=0.002)


def test_coarse_offset_of_a_shifted_signal() -> None:
    t = np.arange(0.0, 30.0, 0.01)
    a = np.sin(0.7 * t) + 0.5 * np.sign(np.sin(0.23 * t))
    tb = np.arange(0.0, 30.0, 0.005)
    b = np.interp(tb - 0.0432, t, a)  # b(t) = a(t - 43.2 ms)
    assert coarse_offset_s(t, a, tb, b) == pytest.approx(0.0432, abs=0.003)


def test_needs_a_gyro_or_a_reference() -> None:
    series = _log(duration_s=10.0)
    inputs = CalibrationInputs(
        encoders=series["encoders"], nominal_radius_m=R_NOM, nominal_track_m=TRACK_NOM
    )
    with pytest.raises(UsageError, match="gyro"):
        calibrate(inputs)


def _odometry_yaw_rate(*, delay_s: float, scale: float, duration_s: float = 40.0) -> Series:
    """A driver's /odom yaw rate at 50 Hz: the true rate times `scale` (its own geometry),
    stamped delay_s late, with 0.01 rad/s of noise."""
    cfg = SyntheticConfig(duration_s=duration_s, profile="figure_eight", radius_m=1.0)
    t = sample_times_s(50.0, duration_s)
    w = integrate(make_profile(cfg), t - delay_s).omega_radps
    noise = np.random.default_rng(5).normal(0.0, 0.01, len(t))
    return Series(t_ns=np.round(t * 1e9).astype(np.int64), values=scale * w + noise)


@pytest.mark.parametrize("reference", [True, False], ids=["reference", "no_reference"])
def test_odometry_time_offset_with_its_interval(reference: bool) -> None:
    """The wheel odometry's offset is fitted with the others (not only cross-correlated):
    20 ms late, its yaw 1.05x the truth (a driver with the nominal track of a 1.05x robot)."""
    series = _log(track=1.05 * TRACK_NOM, imu_delay_s=0.035)
    inputs = _inputs(series, reference=reference)
    odom = _odometry_yaw_rate(delay_s=0.020, scale=1.05)
    res = calibrate(dataclasses.replace(inputs, odom_omega=odom))
    e = res.estimates
    est = e["odometry_time_offset_s"]
    assert est.identifiable and est.value == pytest.approx(0.020, abs=0.002)
    assert _covers(est, 0.020), est
    assert e["imu_time_offset_s"].value == pytest.approx(0.035, abs=0.002)
    if reference:  # against the true yaw; without a reference against the encoders' (1.05x)
        assert e["odometry_yaw_scale"].value == pytest.approx(1.05, rel=0.005)
        assert _covers(e["odometry_yaw_scale"], 1.05)
    without = calibrate(inputs).estimates["odometry_time_offset_s"]
    assert not without.identifiable and without.reason == "the log has no wheel odometry"

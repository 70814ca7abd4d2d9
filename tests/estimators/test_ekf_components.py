"""Per-component encoder fusion (issue 16, item 5): the wheel rates as a speed and a yaw-rate
component, each gated on its own, the slip-inflated yaw-rate noise, and the slip intervals,
against closed forms on synthetic runs (conftest.make_run) and the TurtleBot3 log."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from amr_tool.estimators import ekf, ekf_compiled, ekf_prepare
from amr_tool.estimators.ekf_compiled import Sensor, State
from amr_tool.estimators.ekf_options import EkfOptions, EncoderFusion, RadiusScale

SyntheticRun = Any
TURTLEBOT = Path("/work/shared/data/turtlebot3/turtlebot3.mcap")


def _options(run: SyntheticRun, **kw: object) -> EkfOptions:
    """Options that model the synthetic run (its noise and PSDs, nominal geometry)."""
    base: dict[str, object] = {
        "radius_scale": RadiusScale.OFF,
        "estimate_track_scale": False,
        "accel_psd_m2ps3": run.accel_psd,
        "yaw_accel_psd_rad2ps3": run.yaw_accel_psd,
        "gyro_std_radps": run.gyro_std_radps,
        "encoder_slip_std_radps": run.encoder_std_radps,
        "gyro_bias_psd_rad2ps3": 1e-14,
        "gyro_bias_initial_std_radps": 0.02,
    }
    base.update(kw)
    return EkfOptions(**base)  # type: ignore[arg-type]


def _filter(run: SyntheticRun, options: EkfOptions) -> tuple[Any, ...]:
    i = run.inputs
    prep = ekf_prepare.prepare(
        robot=i.robot, joint_states=i.joint_states, imu=i.imu, wheel_odom=None, options=options
    )
    ev, s = prep.events, prep.setup
    out = ekf_compiled.filter_loop(
        ev.t_ns, ev.kind, ev.z, ev.r_var, s.x0, s.P0, s.params, s.idx_radius, s.idx_track
    )
    return prep, *out


def _with_positions(run: SyntheticRun, position: np.ndarray) -> SyntheticRun:
    js = dataclasses.replace(run.inputs.joint_states, columns={"position": position})
    return dataclasses.replace(run, inputs=dataclasses.replace(run.inputs, joint_states=js))


def test_components_without_gate_equal_the_joint_update(make_run) -> None:
    """For two independent wheels of equal variance, the half sum and half difference are
    uncorrelated with half the variance each, so their two sequential scalar updates are the
    joint 2-dof update (linear measurement, fixed geometry): the same posteriors."""
    run = make_run(5, 5.0)
    no_gate = {"gate_probability": 1.0, "gyro_gate_probability": 1.0}
    _, xj, Pj, *_ = _filter(run, _options(run, encoder_fusion=EncoderFusion.JOINT, **no_gate))
    prep, xc, Pc, *_ = _filter(
        run,
        _options(
            run, encoder_fusion=EncoderFusion.COMPONENTS, encoder_yaw_slip_fraction=0.0, **no_gate
        ),
    )
    # The joint run has one row per encoder interval, the component run two: compare after
    # the yaw-rate component (the second of each pair) and at the gyro events.
    kind = prep.events.kind
    keep = kind != Sensor.ENC_SPEED
    np.testing.assert_allclose(xc[keep], xj, rtol=0, atol=1e-9)
    np.testing.assert_allclose(Pc[keep], Pj, rtol=0, atol=1e-9)


def test_yaw_rate_outlier_keeps_the_speed_and_is_reported_as_slip(make_run) -> None:
    """Skidding wheels for 0.3 s (an extra +-1 rad/s yaw differential, 33 sigma of the yaw-rate
    component): per-component gating rejects the yaw-rate components of exactly those intervals
    and keeps every speed component; joint gating loses the speed too. The slip table has one
    interval, within one encoder period (10 ms) of the truth."""
    run = make_run(6, 6.0, gyro_bias_radps=0.0)
    js = run.inputs.joint_states
    t_s = js.stamp_ns * 1e-9
    skid = np.clip(t_s - 3.0, 0.0, 0.3)  # seconds of skid so far
    pos = js.columns["position"].copy()
    pos[:, 0] += 1.0 * skid
    pos[:, 1] -= 1.0 * skid
    spoiled_run = _with_positions(run, pos)
    opts = _options(run, encoder_fusion=EncoderFusion.COMPONENTS, encoder_yaw_slip_fraction=0.0)
    prep, _, _, _, nis, acc = _filter(spoiled_run, opts)
    kind, t = prep.events.kind, prep.events.t_ns * 1e-9
    inside = (t > 3.0) & (t < 3.3)
    yaw_rate = kind == Sensor.ENC_YAW_RATE
    assert (~acc[kind == Sensor.ENC_SPEED]).sum() == 0
    rejected = yaw_rate & ~acc
    assert rejected[yaw_rate & inside].all()
    assert not rejected[~inside].any()
    slips = ekf.slip_intervals(prep.events.t_ns, kind, nis, acc, 0)
    assert len(slips) == 1
    row = slips.iloc[0]
    assert row["kind"] == "enc_yaw_rate"
    assert abs(row["start_s"] - 3.0) < 0.01 and abs(row["end_s"] - 3.3) < 0.01
    assert row["peak_nis"] > 100.0
    _, _, _, _, _, acc_j = _filter(spoiled_run, dataclasses.replace(opts, encoder_fusion="joint"))
    assert (~acc_j).sum() >= rejected.sum()  # the joint gate drops both rates of each


def test_systematic_skid_pose_follows_the_gyro(make_run) -> None:
    """Wheels whose yaw differential is off in proportion to how fast they turn (a skid: 0.2
    rad of chassis yaw per metre driven) and an unbiased gyro: with the slip-inflated yaw-rate
    noise the heading follows the gyro (closed form: a wheel-led estimate would be off by the
    integrated skid, 0.2 rad/m x the distance), the skid is not learned as a gyro bias, and
    the speed is fused throughout."""
    duration = 20.0
    run = make_run(7, duration, gyro_bias_radps=0.0)
    js = run.inputs.joint_states
    c, r = run.robot.geometry.half_track_m, run.robot.geometry.drive_wheel_radius_m
    pos = js.columns["position"].copy()
    step = np.abs(np.diff(pos, axis=0)).mean(axis=1) * r  # metres driven per interval
    skid_rad = np.concatenate([[0.0], np.cumsum(0.2 * step)])  # chassis yaw the wheels add
    pos[:, 0] += skid_rad * c / r
    pos[:, 1] -= skid_rad * c / r
    spoiled = _with_positions(run, pos)
    truth = spoiled.inputs.true_odom
    wheel_led = float(skid_rad[-1])
    assert wheel_led > 1.0
    yaw_err = {}
    bias = {}
    for mode, fraction in ((EncoderFusion.JOINT, 10.0), (EncoderFusion.COMPONENTS, 10.0)):
        opts = _options(run, encoder_fusion=mode, encoder_yaw_slip_fraction=fraction)
        prep, x, _, _, _, acc = _filter(spoiled, opts)
        true = ekf.truth_on(prep.events.t_ns, truth)
        yaw_err[mode] = float(np.max(np.abs(np.angle(np.exp(1j * (x[:, 2] - true[:, 2]))))))
        bias[mode] = float(x[-1, State.GYRO_BIAS_RADPS])
        if mode == EncoderFusion.COMPONENTS:
            assert acc[prep.events.kind == Sensor.ENC_SPEED].all()
            speed_err = x[:, State.V_MPS] - true[:, 3]
            assert np.sqrt(np.mean(speed_err[100:] ** 2)) < 0.05
    # Gyro-led: a tenth of the wheel-led error (measured 0.058 of 1.23 rad: where the Brownian
    # speed passes near zero the wheels' yaw rate counts again and brings some skid in).
    assert yaw_err[EncoderFusion.COMPONENTS] < 0.1 * wheel_led, (yaw_err, wheel_led)
    assert abs(bias[EncoderFusion.COMPONENTS]) < 5e-3, bias  # 5 % of the skid at 0.5 m/s
    # The joint model follows the wheels' yaw for most of the skid.
    assert yaw_err[EncoderFusion.JOINT] > 0.5 * wheel_led, (yaw_err, wheel_led)


@pytest.mark.skipif(not TURTLEBOT.exists(), reason="third-party TurtleBot3 log not present")
def test_turtlebot3_encoders_follow_the_gyro_as_the_no_filter_sum() -> None:
    """TurtleBot3 (no robot description: encoder_fusion auto -> components): the smoother's
    ATE against /odom (both from their first pose) is within 10 % of the no-filter sum,
    computed here independently (encoder distance integrated along the raw gyro heading), and
    25 times better than the joint model, which learns the wheels' skid as a gyro bias."""
    from amr_tool.datasets import topics
    from amr_tool.datasets.mcap import read_log
    from amr_tool.estimators import metrics
    from amr_tool.estimators.deadreckoning import wheel_increments
    from amr_tool.estimators.inputs import inputs_from_log

    log = read_log(TURTLEBOT, [topics.WHEEL_ODOM, "/imu", topics.JOINT_STATES])
    inputs = inputs_from_log(log, None, topics.TopicMap(renames=((topics.IMU, "/imu"),)))
    inputs = dataclasses.replace(inputs, true_odom=inputs.wheel_odom, wheel_odom=None)
    geometry = {"wheel_radius_m": 0.033, "half_track_m": 0.1435}
    result = ekf.run(inputs, options=EkfOptions(**geometry))  # type: ignore[arg-type]
    assert result.config["encoder_fusion"] == EncoderFusion.COMPONENTS
    ate = result.trajectory["smoother"]["ate"]["origin"]["rmse_m"]  # type: ignore[index]
    joint = ekf.run(inputs, options=EkfOptions(**geometry, encoder_fusion="joint"))  # type: ignore[arg-type]
    ate_joint = joint.trajectory["smoother"]["ate"]["origin"]["rmse_m"]  # type: ignore[index]

    # The no-filter sum.
    inc = wheel_increments(inputs.joint_states)
    imu = inputs.imu
    t_imu = imu.stamp_ns.astype(np.int64)
    gyro = imu.column("angular_velocity.z")
    heading = np.concatenate(
        [[0.0], np.cumsum(0.5 * (gyro[1:] + gyro[:-1]) * np.diff(t_imu) * 1e-9)]
    )
    t_mid = (inc.t0_ns + (inc.t1_ns - inc.t0_ns) // 2).astype(np.int64)
    yaw_mid = np.interp((t_mid - t_imu[0]).astype(float), (t_imu - t_imu[0]).astype(float), heading)
    d = 0.033 * 0.5 * (inc.dtheta_right_rad + inc.dtheta_left_rad)
    x = np.concatenate([[0.0], np.cumsum(d * np.cos(yaw_mid))])
    y = np.concatenate([[0.0], np.cumsum(d * np.sin(yaw_mid))])
    t = np.concatenate([inc.t0_ns[:1], inc.t1_ns]).astype(np.int64)
    yaw_t = np.interp((t - t_imu[0]).astype(float), (t_imu - t_imu[0]).astype(float), heading)
    est = metrics.Planar(t_ns=t, x_m=x, y_m=y, yaw_rad=yaw_t)
    truth = metrics.Planar.from_odometry(inputs.true_odom)
    sum_ate = metrics.absolute_error(metrics.associate(est, truth), "origin")["rmse_m"]
    assert 0.03 < sum_ate < 0.06, sum_ate
    assert ate <= 1.1 * sum_ate, (ate, sum_ate)
    assert ate_joint > 25 * ate, (ate, ate_joint)
    assert abs(result.final_state["gyro_bias_radps"]) < 1e-3


def test_one_spinning_wheel_leaves_the_speed_measured(make_run) -> None:
    """The right wheel spins 3 rad/s faster than the ground for 0.4 s (what the loaded no-FF
    circle does): the joint gate rejects those intervals, and the wheel fallback fuses the
    left wheel alone, whose rate with the gyro's yaw rate gives the speed (v = r wL + omega c):
    the speed error inside the spin is a tenth of the error without the fallback, where the
    speed is not measured and drifts with the robot's acceleration."""
    run = make_run(8, 6.0, accel_psd=0.5, yaw_accel_psd=0.05, gyro_bias_radps=0.0)
    js = run.inputs.joint_states
    t_s = js.stamp_ns * 1e-9
    pos = js.columns["position"].copy()
    pos[:, 0] += 3.0 * np.clip(t_s - 3.0, 0.0, 0.4)
    spoiled = _with_positions(run, pos)
    err = {}
    for fallback in (True, False):
        opts = _options(
            run,
            encoder_fusion=EncoderFusion.JOINT,
            encoder_wheel_fallback=fallback,
            wheel_fallback_max_streak_s=0.0,  # no streak limit: fused through the whole spin
        )
        prep, x, _, _, _, acc = _filter(spoiled, opts)
        t = prep.events.t_ns * 1e-9
        inside = (t > 3.0) & (t < 3.4)
        enc = prep.events.kind == Sensor.ENCODERS
        assert (~acc[enc & inside]).sum() >= 35  # of 40: the joint gate trips
        true = ekf.truth_on(prep.events.t_ns, spoiled.inputs.true_odom)
        err[fallback] = float(np.sqrt(np.mean((x[inside, State.V_MPS] - true[inside, 3]) ** 2)))
    # Measured 0.044 against 0.49 m/s: the first intervals of the spin pass the joint gate
    # (their innovation still small) and pull the speed before it trips.
    assert err[True] < 0.05 and err[True] < 0.1 * err[False], err


def test_the_fallback_stops_once_the_rejection_streak_is_older_than_its_limit(make_run) -> None:
    """Both wheels spinning for long (the reference `reverse`): the fallback fires only while
    the streak of rejected encoder intervals is at most `wheel_fallback_max_streak_s` old.
    Second derivation: the same run with every encoder interval older than that in the streak
    made unusable (1e6 rad/s on both wheels: no gate and no wheel passes) gives the same
    states, so those intervals were not fused; and the intervals inside the limit were (making
    them unusable too changes the states)."""
    run = make_run(8, 6.0, accel_psd=0.5, yaw_accel_psd=0.05, gyro_bias_radps=0.0)
    js = run.inputs.joint_states
    t_s = js.stamp_ns * 1e-9
    pos = js.columns["position"].copy()
    pos[:, 0] += 3.0 * np.clip(t_s - 3.0, 0.0, 0.6)  # the right wheel spins for 0.6 s
    spoiled = _with_positions(run, pos)
    opts = _options(run, encoder_fusion=EncoderFusion.JOINT)
    assert opts.encoder_wheel_fallback and opts.wheel_fallback_max_streak_s == 0.2
    prep, x, P, _, _, acc = _filter(spoiled, opts)
    ev = prep.events
    enc = np.flatnonzero((ev.kind == Sensor.ENCODERS) & ~acc)
    start = ev.t_ns[enc[0]]
    late = enc[(ev.t_ns[enc] - start) * 1e-9 > 0.2]
    early = enc[(ev.t_ns[enc] - start) * 1e-9 <= 0.2]
    assert late.size >= 30 and early.size >= 15

    def unusable(rows: np.ndarray) -> tuple[np.ndarray, ...]:
        z = ev.z.copy()
        z[rows] = 1e6
        s = prep.setup
        return ekf_compiled.filter_loop(
            ev.t_ns, ev.kind, z, ev.r_var, s.x0, s.P0, s.params, s.idx_radius, s.idx_track
        )

    x_late, P_late, *_ = unusable(late)
    np.testing.assert_array_equal(x_late, x)
    np.testing.assert_array_equal(P_late, P)
    x_all, *_ = unusable(np.concatenate([early, late]))
    assert np.abs(x_all[:, State.V_MPS] - x[:, State.V_MPS]).max() > 0.05

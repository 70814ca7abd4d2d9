"""Message covariances (robot_localization's conventions) and the IMU orientation's yaw.

Closed forms: a 1-dof update from the prior gives the gain P / (P + R); each covariance
convention (-1 absent, zeros unknown, >= 1e3 not measured, stated) is checked element by
element on a synthetic log; the compiled kernels equal the filterpy reference to 1e-9 on the
new measurement kinds (odometry speed and yaw rate, IMU yaw, with an angle wrap)."""

from __future__ import annotations

import numpy as np
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.frames import quat_xyzw_from_yaw
from amr_tool.datasets.logdata import TopicData
from amr_tool.estimators import ekf_compiled, ekf_prepare, ekf_reference
from amr_tool.estimators.ekf_compiled import Sensor, State
from amr_tool.estimators.ekf_options import CovarianceSource, EkfOptions, ImuOrientation

N = 200
DT_NS = 10_000_000


def _odom(v: np.ndarray, w: np.ndarray, cov_v: np.ndarray, cov_w: np.ndarray) -> TopicData:
    """/odom with twist.covariance as the reader gives it under UNREAD_FIELDS (elements 0, 35)."""
    t = np.arange(len(v), dtype=np.int64) * DT_NS
    return TopicData(
        topic=topics.WHEEL_ODOM,
        msgtype=topics.ODOM_TYPE,
        log_time_ns=t,
        stamp_ns=t,
        columns={
            "twist.twist.linear.x": v,
            "twist.twist.angular.z": w,
            "twist.covariance": np.column_stack([cov_v, cov_w]),
        },
    )


def _imu(yaw: np.ndarray, rate: np.ndarray, yaw_var: float, gyro_var: float) -> TopicData:
    """/imu/data in base_link with orientation and full 3x3 covariances (width 9)."""
    n = len(yaw)
    t = np.arange(n, dtype=np.int64) * DT_NS + DT_NS // 2
    q = quat_xyzw_from_yaw(yaw)
    ocov = np.zeros((n, 9))
    ocov[:, [0, 4, 8]] = yaw_var
    gcov = np.zeros((n, 9))
    gcov[:, [0, 4, 8]] = gyro_var
    cols = {f"orientation.{a}": q[:, i] for i, a in enumerate("xyzw")}
    cols.update(
        {
            "angular_velocity.z": rate,
            "orientation_covariance": ocov,
            "angular_velocity_covariance": gcov,
        }
    )
    return TopicData(
        topic=topics.IMU, msgtype=topics.IMU_TYPE, log_time_ns=t, stamp_ns=t, columns=cols
    )


def _prep(odom=None, imu=None, **options):
    return ekf_prepare.prepare(
        robot=None, joint_states=None, imu=imu, wheel_odom=odom, options=EkfOptions(**options)
    )


def test_twist_covariance_conventions_element_by_element() -> None:
    """Four blocks of 50 samples: -1 (absent), zeros (unknown), >= 1e3 on the yaw rate (not
    measured), stated. Absent and unknown take the options' variance, the stated one is used
    as is, and the not-measured yaw rate is not fused while its speed is."""
    v = np.full(N, 0.5)
    w = np.full(N, 0.1)
    cov_v = np.r_[np.full(50, -1.0), np.zeros(50), np.full(50, 4e-4), np.full(50, 4e-4)]
    cov_w = np.r_[np.zeros(50), np.zeros(50), np.full(50, 1e3), np.full(50, 9e-4)]
    prep = _prep(_odom(v, w, cov_v, cov_w), odom_twist_std=(0.01, 0.02))
    ev = prep.events
    speed = ev.kind == Sensor.ODOM_SPEED
    yaw_rate = ev.kind == Sensor.ODOM_YAW_RATE
    t_speed = ev.t_ns[speed] // DT_NS
    t_rate = ev.t_ns[yaw_rate] // DT_NS
    np.testing.assert_array_equal(t_speed, np.arange(N))
    np.testing.assert_array_equal(t_rate, np.r_[np.arange(100), np.arange(150, 200)])
    np.testing.assert_array_equal(ev.r_var[speed, 0], np.r_[np.full(100, 1e-4), np.full(100, 4e-4)])
    np.testing.assert_array_equal(
        ev.r_var[yaw_rate, 0], np.r_[np.full(100, 4e-4), np.full(50, 9e-4)]
    )
    sensors = prep.resolved["covariance"]["sensors"]
    assert sensors["odom_speed"] == {
        "source": "message+options", "message": 100, "options": 100, "not_measured": 0,
    }  # fmt: skip
    assert sensors["odom_yaw_rate"]["not_measured"] == 50
    assert prep.resolved["odom_twist_fusion"] == "components"
    # covariance = "options": the messages are not read at all.
    opt = _prep(_odom(v, w, cov_v, cov_w), covariance=CovarianceSource.OPTIONS)
    assert opt.resolved["odom_twist_fusion"] == "joint"
    assert (opt.events.kind == Sensor.ODOM_TWIST).sum() == N
    np.testing.assert_array_equal(opt.events.r_var, np.tile([1e-4, 4e-4], (N, 1)))


def test_a_stated_variance_gives_the_closed_form_one_dof_gain() -> None:
    """One odometry speed z = 1 m/s with a stated variance R at t = 0 (no prediction): the
    posterior is z P / (P + R) with variance P R / (P + R), P the prior's 1 (m/s)^2."""
    R = 0.25
    prep = _prep(
        _odom(np.ones(1), np.zeros(1), np.full(1, R), np.full(1, 1e6)), initial_rate_std=(1.0, 1.0)
    )
    ev, s = prep.events, prep.setup
    assert list(ev.kind) == [Sensor.ODOM_SPEED]
    x, P, *_ = ekf_compiled.filter_loop(
        ev.t_ns, ev.kind, ev.z, ev.r_var, s.x0, s.P0, s.params, s.idx_radius, s.idx_track
    )
    assert x[0, State.V_MPS] == pytest.approx(1.0 / (1.0 + R), rel=1e-12)
    assert P[0, State.V_MPS, State.V_MPS] == pytest.approx(R / (1.0 + R), rel=1e-12)


def test_imu_covariance_conventions_and_the_orientation_absent() -> None:
    """Gyro: a stated variance is used per sample; zeros take gyro_std_radps. Orientation: a
    first element -1 means no orientation (nothing fused); >= 1e3 on the yaw means not
    measured (no yaw events); zeros take imu_yaw_std_rad."""
    yaw = np.full(N, 0.3)
    rate = np.zeros(N)
    imu = _imu(yaw, rate, yaw_var=4e-4, gyro_var=1e-6)
    prep = _prep(imu=imu, odom=_odom(np.zeros(N), np.zeros(N), np.zeros(N), np.zeros(N)))
    ev = prep.events
    np.testing.assert_array_equal(ev.r_var[ev.kind == Sensor.GYRO, 0], np.full(N, 1e-6))
    np.testing.assert_array_equal(ev.r_var[ev.kind == Sensor.IMU_YAW, 0], np.full(N, 4e-4))
    cols = dict(imu.columns)
    for value, expect in ((-1.0, 0), (1e3, 0), (0.0, N)):
        ocov = cols["orientation_covariance"].copy()
        ocov[:, 0] = value if value == -1.0 else ocov[:, 0]
        ocov[:, 8] = value
        gcov = np.zeros((N, 9))
        other = TopicData(
            topic=imu.topic,
            msgtype=imu.msgtype,
            log_time_ns=imu.log_time_ns,
            stamp_ns=imu.stamp_ns,
            columns={**cols, "orientation_covariance": ocov, "angular_velocity_covariance": gcov},
        )
        p = _prep(imu=other, odom=_odom(np.zeros(N), np.zeros(N), np.zeros(N), np.zeros(N)),
                  gyro_std_radps=0.003, imu_yaw_std_rad=0.04)  # fmt: skip
        e = p.events
        assert (e.kind == Sensor.IMU_YAW).sum() == expect, value
        np.testing.assert_array_equal(e.r_var[e.kind == Sensor.GYRO, 0], np.full(N, 0.003**2))
        if expect:
            np.testing.assert_array_equal(e.r_var[e.kind == Sensor.IMU_YAW, 0], np.full(N, 0.04**2))


def test_absolute_and_relative_orientation_set_the_initial_yaw() -> None:
    """Absolute (REP 103 ENU): the estimate starts at the IMU's first yaw; relative: at zero,
    and the yaw measured is the change since the first orientation."""
    yaw = 2.0 + 0.2 * np.arange(N) * 0.01
    rate = np.full(N, 0.2)
    imu = _imu(yaw, rate, yaw_var=1e-4, gyro_var=1e-6)
    odom = _odom(np.zeros(N), np.zeros(N), np.full(N, 1e-4), np.full(N, 1e6))
    for mode, start in ((ImuOrientation.ABSOLUTE, 2.0), (ImuOrientation.RELATIVE, 0.0)):
        prep = _prep(odom, imu, imu_orientation=mode)
        assert prep.setup.x0[State.YAW_RAD] == pytest.approx(start, abs=1e-12)
        z = prep.events.z[prep.events.kind == Sensor.IMU_YAW, 0]
        np.testing.assert_allclose(z, yaw - 2.0 + start, atol=1e-12)
        ev, s = prep.events, prep.setup
        x, *_, acc = ekf_compiled.filter_loop(
            ev.t_ns, ev.kind, ev.z, ev.r_var, s.x0, s.P0, s.params, s.idx_radius, s.idx_track
        )
        assert acc.all()
        assert abs(x[-1, State.YAW_RAD] - (yaw[-1] - 2.0 + start)) < 0.01
    off = _prep(odom, imu, imu_orientation=ImuOrientation.OFF)
    assert (off.events.kind == Sensor.IMU_YAW).sum() == 0


def test_compiled_equals_filterpy_reference_on_the_new_kinds() -> None:
    """Odometry speed (some samples not measured), IMU yaw crossing +-pi (the wrapped
    innovation) and the gyro, with outliers so both implementations gate: equal to 1e-9."""
    rng = np.random.default_rng(4)
    n = 300
    t = np.arange(n) * 0.01
    true_yaw = 3.0 + 0.5 * t  # crosses pi at t = 0.28 s
    yaw_meas = np.mod(true_yaw + rng.normal(0, 0.01, n) + np.pi, 2 * np.pi) - np.pi
    yaw_meas[150:153] += 1.0  # outliers the gate rejects
    rate = 0.5 + rng.normal(0, 0.003, n)
    imu = _imu(yaw_meas, rate, yaw_var=1e-4, gyro_var=1e-5)
    v = 0.4 + rng.normal(0, 0.01, n)
    cov_w = np.where(np.arange(n) % 3 == 0, 1e6, 4e-4)
    odom = _odom(v, 0.5 + rng.normal(0, 0.02, n), np.full(n, 1e-4), cov_w)
    prep = _prep(odom, imu)
    ev, s = prep.events, prep.setup
    assert {Sensor.ODOM_SPEED, Sensor.ODOM_YAW_RATE, Sensor.IMU_YAW, Sensor.GYRO} <= set(
        Sensor(k) for k in np.unique(ev.kind)
    )
    ref = ekf_reference.run_reference(ev, s)
    x, P, dts, nis, acc = ekf_compiled.filter_loop(
        ev.t_ns, ev.kind, ev.z, ev.r_var, s.x0, s.P0, s.params, s.idx_radius, s.idx_track
    )
    assert 3 <= (~ref.accepted).sum() <= 10
    assert ref.accepted[ev.kind == Sensor.IMU_YAW].sum() >= n - 5  # no streak at the wrap
    np.testing.assert_array_equal(acc, ref.accepted)
    np.testing.assert_allclose(x, ref.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(P, ref.P, rtol=0, atol=1e-9)
    np.testing.assert_allclose(nis, ref.nis, rtol=1e-9, atol=1e-9)
    xs, Ps = x.copy(), P.copy()
    ekf_compiled.smoother_inplace(xs, Ps, dts, s.params, s.idx_radius, s.idx_track)
    sref = ekf_reference.rts_smooth_reference(ref, s)
    np.testing.assert_allclose(xs, sref.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(Ps, sref.P, rtol=0, atol=1e-9)
    err = np.mod(x[:, State.YAW_RAD] - np.interp(ev.t_ns * 1e-9, t + 0.005, true_yaw) + np.pi,
                 2 * np.pi) - np.pi  # fmt: skip
    assert np.abs(err[50:]).max() < 0.05


def test_a_joint_twist_cannot_leave_a_component_out() -> None:
    """odom_twist_fusion = joint with a yaw rate stated not measured: a UsageError naming the
    fix (components, or covariance=options), not a NaN from an infinite variance."""
    from amr_tool.errors import UsageError
    from amr_tool.estimators.ekf_options import EncoderFusion

    odom = _odom(np.zeros(N), np.zeros(N), np.full(N, 1e-4), np.full(N, 1e6))
    with pytest.raises(UsageError, match="odom_twist_fusion=components"):
        _prep(odom, odom_twist_fusion=EncoderFusion.JOINT)
    with pytest.raises(UsageError, match="covariance must be message or options"):
        EkfOptions(covariance="both")  # type: ignore[arg-type]


def test_a_correlation_time_scales_the_yaw_variance_by_the_samples_it_spans() -> None:
    """imu_yaw_correlation_s = 0.5 at 100 Hz: each yaw variance times 50 (0.5 s / 10 ms), so
    50 samples weigh as one; the gyro's variance is untouched."""
    imu = _imu(np.full(N, 0.3), np.zeros(N), yaw_var=4e-4, gyro_var=1e-6)
    odom = _odom(np.zeros(N), np.zeros(N), np.zeros(N), np.zeros(N))
    ev = _prep(odom, imu, imu_yaw_correlation_s=0.5).events
    np.testing.assert_allclose(ev.r_var[ev.kind == Sensor.IMU_YAW, 0], 4e-4 * 50, rtol=1e-12)
    np.testing.assert_array_equal(ev.r_var[ev.kind == Sensor.GYRO, 0], np.full(N, 1e-6))

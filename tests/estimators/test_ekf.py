"""EKF against known answers: synthetic runs with a correctly modelled truth (conftest.make_run),
the filterpy reference implementation, and a third-party log (TurtleBot3 in Gazebo)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.stats import chi2

from amr_tool.estimators import ekf, ekf_compiled, ekf_prepare, ekf_reference
from amr_tool.estimators.ekf_compiled import Param, Sensor, State
from amr_tool.estimators.ekf_options import EkfOptions, EncoderFusion, OdomTwistUse, RadiusScale

SyntheticRun = Any  # conftest.SyntheticRun (conftest modules are not importable by name)

TURTLEBOT = Path("/work/shared/data/turtlebot3/turtlebot3.mcap")
POSE = (State.X_M, State.Y_M, State.YAW_RAD)


def _fine_encoders(run: SyntheticRun) -> SyntheticRun:
    """The synthetic encoders carry white rate noise only: switch the quantisation term off."""
    robot = run.robot
    enc = dataclasses.replace(robot.sensors.encoders, counts_per_rev=2**30)
    robot = dataclasses.replace(robot, sensors=dataclasses.replace(robot.sensors, encoders=enc))
    return dataclasses.replace(
        run, robot=robot, inputs=dataclasses.replace(run.inputs, robot=robot)
    )


def _matched_options(run: SyntheticRun, **kw: object) -> EkfOptions:
    """Options that model the synthetic run exactly (its noise levels and process PSDs, and
    its geometry: the synthetic wheels roll at the nominal radius and track, so no scales)."""
    base: dict[str, object] = {
        "radius_scale": RadiusScale.OFF,
        "estimate_track_scale": False,
        "accel_psd_m2ps3": run.accel_psd,
        "yaw_accel_psd_rad2ps3": run.yaw_accel_psd,
        "gyro_std_radps": run.gyro_std_radps,
        "encoder_slip_std_radps": run.encoder_std_radps,
        "gyro_bias_psd_rad2ps3": 1e-14,
        "gyro_bias_initial_std_radps": 0.02,
        "encoder_fusion": EncoderFusion.JOINT,
        "encoder_wheel_fallback": True,
    }
    base.update(kw)
    return EkfOptions(**base)  # type: ignore[arg-type]


def _prepare(run: SyntheticRun, options: EkfOptions) -> ekf_prepare.PreparedInputs:
    i = run.inputs
    return ekf_prepare.prepare(
        robot=i.robot,
        joint_states=i.joint_states,
        imu=i.imu,
        wheel_odom=i.wheel_odom,
        options=options,
    )


def _compiled_runs(
    prep: ekf_prepare.PreparedInputs,
) -> tuple[ekf_reference.FilterRun, ekf_reference.SmootherRun]:
    """The compiled kernels over the whole log, every posterior kept (`run_lean` keeps none):
    `filter_loop`, then `smoother_inplace` on a copy of its posteriors."""
    ev, setup = prep.events, prep.setup
    x, P, dts, nis, acc = ekf_compiled.filter_loop(
        ev.t_ns, ev.kind, ev.z, ev.r_var, setup.x0, setup.P0, setup.params,
        setup.idx_radius, setup.idx_track,
    )  # fmt: skip
    f = ekf_reference.FilterRun(
        t_ns=ev.t_ns, kind=ev.kind, x=x, P=P, dt_s=dts, nis=nis, accepted=acc
    )
    xs, Ps = x.copy(), P.copy()
    ekf_compiled.smoother_inplace(xs, Ps, dts, setup.params, setup.idx_radius, setup.idx_track)
    return f, ekf_reference.SmootherRun(t_ns=ev.t_ns, x=xs, P=Ps)


def _nees(
    x: np.ndarray, P: np.ndarray, truth: np.ndarray, components: tuple[State, ...]
) -> np.ndarray:
    """Per-row NEES over `components` with numpy's solve; truth as `ekf.truth_on` gives it
    (columns x, y, yaw, v, omega: the first five states' indices)."""
    idx = [int(c) for c in components]
    err = x[:, idx] - truth[:, idx]
    for j, c in enumerate(components):
        if c == State.YAW_RAD:
            err[:, j] = (err[:, j] + np.pi) % (2.0 * np.pi) - np.pi
    sub = P[:, idx][:, :, idx]
    return np.einsum("ni,ni->n", err, np.linalg.solve(sub, err[:, :, None])[:, :, 0])


def _twist_topic(run: SyntheticRun):  # the truth's twist as a robot's /odom
    from amr_tool.datasets import topics

    return dataclasses.replace(run.inputs.true_odom, topic=topics.WHEEL_ODOM)


def test_compiled_equals_filterpy_reference(make_run) -> None:
    run = _fine_encoders(make_run(3, 4.0, accel_psd=0.05, yaw_accel_psd=0.05))
    # Outliers on both sensors so the gate's branch is exercised by both implementations.
    imu = run.inputs.imu
    assert imu is not None
    gyro = imu.columns["angular_velocity.z"].copy()
    gyro[100:110] += 1.0
    imu = dataclasses.replace(imu, columns={"angular_velocity.z": gyro})
    # One wheel spinning for 0.35 s (the right one 2 rad/s fast): the joint gate's wheel
    # fallback, and past its 0.2 s streak limit the branch that stops it.
    js = run.inputs.joint_states
    assert js is not None
    pos = js.columns["position"].copy()
    pos[:, 0] += 2.0 * np.clip(js.stamp_ns * 1e-9 - 2.0, 0.0, 0.35)
    js = dataclasses.replace(js, columns={"position": pos})
    run = dataclasses.replace(run, inputs=dataclasses.replace(run.inputs, imu=imu, joint_states=js))
    for options, odom in (
        (_matched_options(run, radius_scale=RadiusScale.ESTIMATE, estimate_track_scale=True), None),
        (
            _matched_options(run, radius_scale=RadiusScale.UNOBSERVED, estimate_track_scale=True),
            None,
        ),
        (_matched_options(run, use_odom_twist=OdomTwistUse.ALWAYS), _twist_topic(run)),
        (
            _matched_options(
                run,
                radius_scale=RadiusScale.ESTIMATE,
                estimate_track_scale=True,
                encoder_fusion=EncoderFusion.COMPONENTS,
                encoder_yaw_slip_fraction=0.05,
            ),
            None,
        ),
        (
            _matched_options(
                run,
                radius_scale=RadiusScale.UNOBSERVED,
                estimate_track_scale=True,
                encoder_fusion=EncoderFusion.COMPONENTS,
            ),
            None,
        ),
    ):
        i = run.inputs
        prep = ekf_prepare.prepare(
            robot=i.robot, joint_states=i.joint_states, imu=imu, wheel_odom=odom, options=options
        )
        ref = ekf_reference.run_reference(prep.events, prep.setup)
        fast, s_fast = _compiled_runs(prep)
        assert (~ref.accepted).sum() >= 10
        if options.encoder_fusion == EncoderFusion.JOINT and odom is None:
            enc = prep.events.kind == Sensor.ENCODERS
            assert (~ref.accepted[enc]).sum() >= 5  # the fallback's branch ran
        np.testing.assert_array_equal(fast.accepted, ref.accepted)
        np.testing.assert_allclose(fast.x, ref.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(fast.P, ref.P, rtol=0, atol=1e-9)
        np.testing.assert_allclose(fast.nis, ref.nis, rtol=1e-9, atol=1e-9)
        s_ref = ekf_reference.rts_smooth_reference(ref, prep.setup)
        np.testing.assert_allclose(s_fast.x, s_ref.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(s_fast.P, s_ref.P, rtol=0, atol=1e-9)


def _monte_carlo(make_run, runs: int, duration_s: float, psd: float):
    checkpoints_s = np.arange(2.0, duration_s, 1.0)
    nees_f = np.zeros((runs, checkpoints_s.size))
    nees_s = np.zeros_like(nees_f)
    nis: dict[int, list[np.ndarray]] = {int(Sensor.ENCODERS): [], int(Sensor.GYRO): []}
    rmse_f, rmse_s, gap_eig = [], [], []
    for m in range(runs):
        run = _fine_encoders(make_run(300 + m, duration_s, accel_psd=psd, yaw_accel_psd=psd))
        prep = _prepare(run, _matched_options(run))
        f, s = _compiled_runs(prep)
        assert run.inputs.true_odom is not None
        truth = ekf.truth_on(f.t_ns, run.inputs.true_odom)
        k = np.searchsorted(f.t_ns, checkpoints_s * 1e9, "right") - 1
        nees_f[m] = _nees(f.x[k], f.P[k], truth[k], POSE)
        nees_s[m] = _nees(s.x[k], s.P[k], truth[k], POSE)
        late = f.t_ns > 2e9  # after the start-up transient, whose errors are smaller than P0
        for kind in nis:
            nis[kind].append(f.nis[(f.kind == kind) & late])
        rmse_f.append(np.sqrt(np.mean(np.sum((f.x[:, :2] - truth[:, :2]) ** 2, axis=1))))
        rmse_s.append(np.sqrt(np.mean(np.sum((s.x[:, :2] - truth[:, :2]) ** 2, axis=1))))
        # Smoothing adds information: P_filter - P_smoother is positive semi-definite.
        gap_eig.append(np.linalg.eigvalsh(f.P[::50] - s.P[::50]).min())
    nis_pooled = {k: np.concatenate(v) for k, v in nis.items()}
    return nees_f, nees_s, nis_pooled, (rmse_f, rmse_s, gap_eig)


@pytest.fixture(scope="module")
def monte_carlo(make_run):
    return _monte_carlo(make_run, runs=20, duration_s=20.0, psd=5e-5)


def test_nees_consistent_over_monte_carlo_runs(monte_carlo) -> None:
    """Bar-Shalom's test: the NEES averaged over M independent runs at a checkpoint is
    chi2(3M)/M; 95 % two-sided bounds, at 18 checkpoints."""
    nees_f, nees_s = monte_carlo[0], monte_carlo[1]
    runs = nees_f.shape[0]
    lo, hi = chi2.ppf([0.025, 0.975], 3 * runs) / runs
    for nees in (nees_f, nees_s):
        mean = nees.mean(axis=0)
        inside = (mean >= lo) & (mean <= hi)
        assert inside.mean() >= 0.9, (mean, lo, hi)
        assert 2.5 < nees.mean() < 3.5


def test_nis_consistent(monte_carlo) -> None:
    """Innovations of a consistent filter are white: the pooled mean NIS is chi2(N m)/N.

    95 % two-sided bounds. (Seeds 100-119 gave a gyro NIS of 0.988, 2.3 sigma low; seeds
    300-319 and 500-519 give 1.006 and 1.007, the encoders 2.00 in all three: chance, not model.)
    """
    nis = monte_carlo[2]
    for kind, values in nis.items():
        dof = 1 if kind == Sensor.GYRO else 2
        lo, hi = chi2.ppf([0.025, 0.975], dof * values.size) / values.size
        assert lo <= values.mean() <= hi, (Sensor(kind).name, values.mean(), lo, hi)


def test_smoother_beats_filter(monte_carlo) -> None:
    rmse_f, rmse_s, gap_eig = monte_carlo[3]
    # Better on average over runs (not necessarily in every single run).
    assert np.mean(np.square(rmse_s)) < 0.8 * np.mean(np.square(rmse_f))
    assert min(gap_eig) > -1e-12


def test_gyro_bias_converges_to_truth(make_run) -> None:
    run = _fine_encoders(make_run(7, 60.0, gyro_bias_radps=-0.012, accel_psd=5e-4))
    prep = _prepare(run, _matched_options(run))
    f, _ = _compiled_runs(prep)
    b, sd = (
        f.x[-1, State.GYRO_BIAS_RADPS],
        np.sqrt(f.P[-1, State.GYRO_BIAS_RADPS, State.GYRO_BIAS_RADPS]),
    )
    assert sd < 2e-4
    assert abs(b - run.gyro_bias_radps) < 3 * sd


def test_nis_gate_rejects_injected_outliers_and_counts_them(make_run) -> None:
    run = _fine_encoders(make_run(11, 30.0, accel_psd=5e-4, yaw_accel_psd=5e-4))
    rng = np.random.default_rng(5)
    imu, js = run.inputs.imu, run.inputs.joint_states
    assert imu is not None and js is not None
    gyro = imu.columns["angular_velocity.z"].copy()
    bad_gyro = rng.choice(np.arange(500, gyro.size - 1), 30, replace=False)
    gyro[bad_gyro] += rng.choice([-1, 1], 30) * 0.3  # 100 sigma
    pos = js.columns["position"].copy()
    bad_enc = rng.choice(np.arange(200, pos.shape[0] - 1), 20, replace=False)
    pos[bad_enc, 0] += 0.3  # a glitch: a sample jumps; the intervals around it see +-30 rad/s
    glitched = np.zeros(pos.shape[0], dtype=bool)
    glitched[bad_enc] = True
    spoiled = int((glitched[1:] != glitched[:-1]).sum())
    dirty = dataclasses.replace(
        run.inputs,
        imu=dataclasses.replace(imu, columns={"angular_velocity.z": gyro}),
        joint_states=dataclasses.replace(js, columns={"position": pos}),
    )
    result = ekf.run(dirty, options=_matched_options(run))
    rejected = result.to_metrics()["rejected_by_gate"]
    # A few false alarms at p = 0.9999 over ~9000 events are allowed.
    assert 30 <= rejected["gyro"] <= 33
    assert spoiled <= rejected["encoders"] <= spoiled + 3
    assert any("gyro measurements rejected" in w for w in result.warnings)
    table = result.tables()["filter"]
    gyro_rows = table[table["kind"] == Sensor.GYRO]
    imu_t = imu.stamp_ns[bad_gyro]
    assert not gyro_rows.set_index("t_ns").loc[imu_t, "accepted"].any()
    clean = ekf.run(run.inputs, options=_matched_options(run))
    ungated = ekf.run(dirty, options=_matched_options(run, gate_probability=1.0))
    ate = {
        name: r.to_metrics()["trajectory"]["ekf"]["ate"]["origin"]["rmse_m"]
        for name, r in (("clean", clean), ("gated", result), ("ungated", ungated))
    }
    assert ate["gated"] < 1.2 * ate["clean"]
    assert ate["ungated"] > 2 * ate["gated"], ate


def test_ekf_beats_dead_reckoning_and_finds_the_track_scale(make_run) -> None:
    """True half track 3 % wider than the robot description says: dead reckoning's heading
    drifts, the gyro fixes it, and the track-scale state recovers 1.03."""
    run = _fine_encoders(make_run(21, 60.0, track_error=1.03, accel_psd=5e-4))
    result = ekf.run(run.inputs, options=_matched_options(run, estimate_track_scale=True))
    traj = result.to_metrics()["trajectory"]
    ekf_ate = traj["ekf"]["ate"]["origin"]["rmse_m"]
    dr_ate = traj["dead_reckoning"]["ate"]["origin"]["rmse_m"]
    assert ekf_ate < 0.2 * dr_ate, (ekf_ate, dr_ate)
    assert traj["smoother"]["ate"]["origin"]["rmse_m"] < ekf_ate
    final = result.tables()["filter"].iloc[-1]
    assert abs(final["track_scale"] - 1.03) < 3 * final["track_scale_std"]
    assert final["track_scale_std"] < 0.005


def test_estimate_table_carries_per_step_covariance(make_run) -> None:
    run = _fine_encoders(make_run(2, 5.0))
    result = ekf.run(run.inputs, options=_matched_options(run))
    table = result.tables()["filter"]
    for s in (State.X_M, State.YAW_RAD, State.GYRO_BIAS_RADPS):
        assert f"{s.name.lower()}_std" in table
    # No absolute position measurement: position uncertainty grows from its tiny initial value.
    assert table["x_m_std"].iloc[-1] > 10 * table["x_m_std"].iloc[0]
    # A (nearly) constant bias: every update adds information, so its std never grows.
    assert (table["gyro_bias_radps_std"].diff().iloc[1:] <= 1e-12).all()


@pytest.mark.skipif(not TURTLEBOT.exists(), reason="third-party TurtleBot3 log not present")
def test_odometry_twist_mode_on_turtlebot3() -> None:
    """A log with only /odom twist and IMU: the EKF (twist + gyro) must reproduce the robot's own
    /odom pose (Gazebo integrates the same twist), and find a near-zero gyro bias."""
    from amr_tool.datasets import topics
    from amr_tool.datasets.mcap import read_log
    from amr_tool.estimators.inputs import inputs_from_log

    log = read_log(TURTLEBOT, [topics.WHEEL_ODOM, "/imu"])
    inputs = inputs_from_log(log, None, topics.TopicMap(renames=((topics.IMU, "/imu"),)))
    assert inputs.joint_states is None and inputs.wheel_odom is not None
    inputs = dataclasses.replace(inputs, true_odom=inputs.wheel_odom)
    result = ekf.run(inputs)
    assert result.to_metrics()["config"]["mode"] == "odom_twist"
    # The log states its twist and IMU covariances and publishes an orientation: the twist is
    # fused as its two components and the IMU's yaw too (covariance "message", the default).
    rejected = result.to_metrics()["rejected_by_gate"]
    assert rejected == {"gyro": 0, "odom_speed": 0, "odom_yaw_rate": 0, "imu_yaw": 0}
    ate = result.to_metrics()["trajectory"]["ekf"]["ate"]["origin"]
    assert ate["samples"] > 4900
    assert ate["rmse_m"] < 0.03 and ate["rmse_yaw_rad"] < np.deg2rad(1.0)
    assert abs(result.to_metrics()["final_state"]["gyro_bias_radps"]) < 1e-3
    motion = ekf.motion_frame(result.tables()["smoother"])
    assert list(motion.columns) == ["t_ns", "x_m", "y_m", "yaw_rad", "v_mps", "omega_radps"]
    assert motion["t_ns"].dtype == np.int64


@pytest.mark.skipif(not TURTLEBOT.exists(), reason="third-party TurtleBot3 log not present")
def test_encoder_mode_on_turtlebot3_beats_wheel_odometry() -> None:
    """Encoders + gyro against the log's /odom pose (which the gyro matches to 0.0065 rad/s while
    the slipping Gazebo wheels are off by 0.12 rad/s): fusion beats wheel-only dead reckoning
    with the nominal Waffle geometry, and more so with the encoder noise set to the slip level."""
    from amr_tool.datasets import topics
    from amr_tool.datasets.mcap import read_log
    from amr_tool.estimators.inputs import inputs_from_log

    log = read_log(TURTLEBOT, [topics.WHEEL_ODOM, "/imu", topics.JOINT_STATES])
    inputs = inputs_from_log(log, None, topics.TopicMap(renames=((topics.IMU, "/imu"),)))
    inputs = dataclasses.replace(inputs, true_odom=inputs.wheel_odom)
    ate = {}
    for slip in (0.02, 1.0):
        options = EkfOptions(wheel_radius_m=0.033, half_track_m=0.1435, encoder_slip_std_radps=slip)
        result = ekf.run(inputs, options=options)
        assert result.to_metrics()["config"]["mode"] == "encoders"
        traj = result.to_metrics()["trajectory"]
        ate[slip] = traj["smoother"]["ate"]["origin"]["rmse_m"]
        dead_reckoning = traj["dead_reckoning"]["ate"]["origin"]["rmse_m"]
    assert ate[0.02] < 0.9 * dead_reckoning
    assert ate[1.0] < 0.5 * dead_reckoning, (ate, dead_reckoning)


def test_speed_in_metres_is_the_first_order_transform_of_the_state() -> None:
    """in_metres against J P J^T written out with numpy (v_true = k v)."""
    rng = np.random.default_rng(3)
    setup = ekf_prepare.prepare(
        robot=None,
        joint_states=None,
        imu=None,
        wheel_odom=_odom_stub(),
        options=EkfOptions(use_odom_twist=OdomTwistUse.ALWAYS),
    ).setup
    n = 8
    params = setup.params.copy()
    params[Param.RADIUS_UNOBSERVED] = 1.0  # the radius scale scales the travel
    setup = dataclasses.replace(
        setup,
        x0=np.zeros(n),
        P0=np.eye(n),
        idx_radius=State.RADIUS_SCALE,
        idx_track=State.TRACK_SCALE,
        params=params,
    )
    x = rng.normal(size=(4, n))
    A = rng.normal(size=(4, n, n))
    P = A @ A.transpose(0, 2, 1)
    xo, Po = ekf.in_metres(x, P, setup)
    k = State.RADIUS_SCALE
    for i in range(4):
        J = np.eye(n)
        J[State.V_MPS, State.V_MPS] = x[i, k]
        J[State.V_MPS, k] = x[i, State.V_MPS]
        np.testing.assert_allclose(Po[i], J @ P[i] @ J.T, rtol=1e-12, atol=1e-12)
        assert xo[i, State.V_MPS] == x[i, k] * x[i, State.V_MPS]


def _odom_stub():
    from amr_tool.datasets import topics
    from amr_tool.datasets.logdata import TopicData

    t = np.array([0, 10_000_000], dtype=np.int64)
    z = np.zeros(2)
    return TopicData(
        topic=topics.WHEEL_ODOM,
        msgtype=topics.ODOM_TYPE,
        log_time_ns=t,
        stamp_ns=t,
        columns={"twist.twist.linear.x": z, "twist.twist.angular.z": z},
    )


def test_unobserved_radius_scale_makes_the_pose_covariance_honest(make_run) -> None:
    """True rolling radius 2 % larger than the description's: encoders + gyro cannot see it.
    Without the radius scale the filter claims millimetres and is off by 2 % of the distance;
    with it unobserved (default) the error is inside the covariance, the scale never moves and
    no measurement correlates with it."""
    run = _fine_encoders(make_run(31, 30.0, radius_error=1.02, accel_psd=5e-4))
    assert run.inputs.true_odom is not None
    end = {}
    for mode in (RadiusScale.OFF, RadiusScale.UNOBSERVED):
        # The track scale takes the 2 % the wheels' yaw is off (ratio track / radius).
        options = _matched_options(
            run, radius_scale=mode, estimate_track_scale=True, radius_scale_initial_std=0.03
        )
        prep = _prepare(run, options)
        f, _ = _compiled_runs(prep)
        x, P = ekf.in_metres(f.x, f.P, prep.setup)
        truth = ekf.truth_on(f.t_ns, run.inputs.true_odom)
        end[mode] = _nees(x[-1:], P[-1:], truth[-1:], (State.X_M, State.Y_M))[0]
        if mode == RadiusScale.UNOBSERVED:
            ik = prep.setup.idx_radius
            assert (f.x[:, ik] == 1.0).all()
            others = [
                int(State.V_MPS),
                int(State.OMEGA_RADPS),
                int(State.GYRO_BIAS_RADPS),
                prep.setup.idx_track,
            ]
            assert (f.P[:, ik][:, others] == 0.0).all()
            # the speed over ground is 2 % above the encoders' nominal-radius speed: inside
            # the reported std (0.03 of v), and the raw state is off by those 2 %
            v_err = x[:, State.V_MPS] - truth[:, 3]
            late = f.t_ns > f.t_ns[0] + 5e9
            assert np.all(np.abs(v_err[late]) < 3.0 * np.sqrt(P[late, State.V_MPS, 3]))
    assert end[RadiusScale.OFF] > 100.0, end
    assert end[RadiusScale.UNOBSERVED] < chi2.ppf(0.99, 2), end

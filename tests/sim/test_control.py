"""The controller: fuzzy gain vs an independent Mamdani, closed loops on the scipy-integrated
model (zero-order hold at the controller rate), FF vs no-FF, chattering, determinism."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from amr_tool.datasets.robot import GRAVITY_MPS2, Payload, thesis_robot
from amr_tool.errors import UsageError
from amr_tool.sim import model
from amr_tool.sim import reference as ref
from amr_tool.sim.control import (
    DIAGNOSTIC_COLUMNS,
    ControllerConfig,
    ControllerState,
    controller_step,
    initial_state,
)
from amr_tool.sim.fuzzy import TABLE_TOLERANCE, FuzzySets
from amr_tool.sim.model import ModelParams

ROBOT = thesis_robot()
UNLOADED = ModelParams.from_robot(ROBOT)
LOADED = ModelParams.from_robot(
    ROBOT.with_payload(Payload(mass_kg=20.0, position_m=(0.4, 0.2), size_m=(0.3, 0.3, 0.2)))
)
# unbalanced caster drag (right casters drag more), N, base_link x; and drive-wheel drag
CASTER_DRAG = np.array([[0, 0], [0, 0], [-15, 0], [-5, 0], [-15, 0], [-5, 0]], dtype=float)
DRIVE_DRAG = np.array([3.0, 3.0])
# stronger kinematic gains for convergence from an offset (Table 5.2's k1 = k2 = 0.008 give a
# lateral-error pole near -v_r k2 / k3 = -0.0016 1/s at 1 m/s: a 10-minute time constant)
FAST_KINEMATICS = {"k1": 1.0, "k2": 4.0, "k3": 4.0}


def measured_forces(p: ModelParams, tau, theta_ddot, caster_drag, drive_drag) -> np.ndarray:
    """What the six mount sensors read on the model plant, shape (6, 3).

    Vertical: a load set balancing the platform weight about o' with the CoM at p's and the
    motors' reaction -(tau1 + tau2) about +y (minimum-norm; the real split is indeterminate).
    Casters: their drag. Drive wheels: the wheel's free body, F_h = tau / r - F_D - (I_s / r
    + m_w r) theta_ddot (ground force from the spin equation, minus the wheel's inertia).
    """
    mounts = np.array(p.mount_xy_m)
    weight = p.platform_mass_kg * GRAVITY_MPS2
    a = np.vstack([np.ones(6), mounts[:, 0], mounts[:, 1]])
    rhs = np.array([weight, weight * p.com_x_m - tau[0] - tau[1], weight * p.com_y_m])
    out = np.zeros((6, 3))
    out[:, 2] = np.linalg.lstsq(a, rhs, rcond=None)[0]
    out[:, :2] = caster_drag
    r = p.wheel_radius_m
    inertia = p.wheel_spin_inertia_kgm2 / r + p.wheel_mass_kg * r
    for j in (0, 1):
        out[j, 0] = tau[j] / r - drive_drag[j] - inertia * theta_ddot[j]
        out[j, 1] = 0.0
    return out


def closed_loop(traj, config, plant, duration_s, pose0=(0.0, 0.0, 0.0), disturbed=False):
    """Controller + model plant, scipy between steps with the torques held (ZOH).

    Returns (diagnostics rows as an array over DIAGNOSTIC_COLUMNS, torques (N, 2), inputs).
    """
    caster = CASTER_DRAG if disturbed else np.zeros((6, 2))
    drive = DRIVE_DRAG if disturbed else np.zeros(2)
    mounts = np.array(plant.mount_xy_m)
    q_true = model.generalized_force_nm(caster, mounts, plant) - plant.wheel_radius_m * drive
    dt = 1.0 / config.rate_hz
    x = np.zeros(model.N_STATE)
    x[:3] = pose0
    state, tau = initial_state(config), np.zeros(2)
    s_map = model.twist_map(plant)
    rows, torques, inputs = [], [], []
    for k in range(round(duration_s * config.rate_hz)):
        t = k * dt
        theta_dot = x[model.State.THETA1_DOT_RADPS :]
        v, w = s_map @ theta_dot
        acc = model.wheel_acceleration_radps2(theta_dot, tau + q_true, plant)
        forces = measured_forces(plant, tau, acc, caster, drive)
        sample = traj.at(t)
        pose = (float(x[0]), float(x[1]), float(x[2]))
        inputs.append((t, pose, (float(v), float(w)), forces, sample))
        tau, state, diag = controller_step(
            t, pose, (float(v), float(w)), forces, sample, state, config, plant
        )
        rows.append(tuple(getattr(diag, c) for c in DIAGNOSTIC_COLUMNS))
        torques.append(tau)
        sol = solve_ivp(
            model.state_derivative, (t, t + dt), x, args=(tau + q_true, plant), rtol=1e-8,
            atol=1e-10,
        )  # fmt: skip
        x = sol.y[:, -1]
    return np.array(rows), np.array(torques), inputs


def col(rows: np.ndarray, name: str) -> np.ndarray:
    return rows[:, DIAGNOSTIC_COLUMNS.index(name)]


def pose_errors(rows):
    return np.stack([col(rows, "e_x_m"), col(rows, "e_y_m"), col(rows, "e_yaw_rad")], axis=1)


# --- fuzzy gain -----------------------------------------------------------------------------


def reference_mamdani(e: float, sets: FuzzySets) -> float:
    """A second, scalar Mamdani implementation (min, max, centroid on a 100001-point grid)."""

    def mu(x, a, b, c, d):
        if x < a or x > d:
            return 0.0
        if x < b:
            return (x - a) / (b - a)
        if x <= c:
            return 1.0
        return (d - x) / (d - c)

    lo, hi = sets.input_range
    e = min(max(e, lo), hi)
    strengths = [0.0] * len(sets.output_sets)
    for trap, out in zip(sets.input_sets, sets.rules, strict=True):  # e is clamped: no 0/0
        strengths[out] = max(strengths[out], mu(e, *trap))
    k = np.linspace(*sets.output_range, 100001)
    agg = np.zeros_like(k)
    for level, (a, b, c, d) in zip(strengths, sets.output_sets, strict=True):
        rise = np.ones_like(k) if b == a else np.clip((k - a) / (b - a), 0, 1)
        fall = np.ones_like(k) if d == c else np.clip((d - k) / (d - c), 0, 1)
        agg = np.maximum(agg, np.minimum(level, np.minimum(rise, fall)))
    return float(np.sum(agg * k) / np.sum(agg))


def test_fuzzy_table_equals_direct_mamdani_inference():
    config = ControllerConfig()
    rng = np.random.default_rng(11)
    points = np.concatenate([rng.uniform(-2.7, 2.7, 150), [0.0, 0.013, -0.5, 1.0, 2.0, 2.6]])
    worst = max(abs(config.k5_of(e) - reference_mamdani(e, config.fuzzy_sets)) for e in points)
    assert worst < TABLE_TOLERANCE


def test_fuzzy_gain_shape():
    config = ControllerConfig()
    e = np.linspace(0, 2.5, 1001)
    k5 = np.array([config.k5_of(x) for x in e])
    # zero error: the inference gives exactly 0 (section 5.1.4: "very small or zero"); the
    # table is within its tolerance of it
    assert abs(k5[0]) < TABLE_TOLERANCE
    assert reference_mamdani(0.0, config.fuzzy_sets) == pytest.approx(0.0, abs=1e-5)
    assert np.all(np.diff(k5) >= -1e-12)  # grows with |e_v|
    np.testing.assert_allclose(k5, [config.k5_of(-x) for x in e], atol=1e-9)  # symmetric
    assert 0.0 <= k5.min() and k5.max() <= 20.0
    assert k5[-1] > 15.0


# --- kinematic level ------------------------------------------------------------------------


def kinematic_loop(body_frame: bool, duration_s=40.0, rate_hz=100.0):
    """Ideal dynamics (twist = command): the unicycle driven by the kinematic law alone."""
    config = ControllerConfig(**FAST_KINEMATICS)
    traj = ref.circle(radius_m=2.0, speed_mps=1.0)
    x, y, yaw = 0.4, -0.3, 0.3
    state = initial_state(config)
    errors = []
    dt = 1.0 / rate_hz
    for k in range(round(duration_s * rate_hz)):
        s = traj.at(k * dt)
        if body_frame:
            _, state, d = controller_step(
                k * dt, (x, y, yaw), (0.0, 0.0), None, s, state, config, UNLOADED
            )
            v, w = d.v_cmd_mps, d.omega_cmd_radps
        else:  # eq. 5.1 as printed: the world-frame difference fed to eq. 5.4
            ex, ey, eyaw = s.x_m - x, s.y_m - y, math.remainder(s.yaw_rad - yaw, 2 * math.pi)
            v = s.v_mps * math.cos(eyaw) + config.k1 * ex
            w = s.omega_radps + s.v_mps * (config.k2 * ey + config.k3 * math.sin(eyaw))
        errors.append(math.hypot(s.x_m - x, s.y_m - y))
        # exact arc for the held twist
        half = w * dt / 2
        chord = v * dt * (math.sin(half) / half if half else 1.0)
        x, y, yaw = x + chord * math.cos(yaw + half), y + chord * math.sin(yaw + half), yaw + w * dt
    return np.array(errors)


def test_body_frame_error_converges_world_frame_error_does_not():
    body = kinematic_loop(body_frame=True)
    world = kinematic_loop(body_frame=False)
    assert body[0] == world[0] == pytest.approx(0.5)
    assert body[-500:].max() < 1e-4
    assert world[-500:].max() > 0.1


# --- closed loop on the dynamic model ---------------------------------------------------------


@pytest.mark.slow
def test_closed_loop_tracks_a_circle_from_an_offset():
    config = ControllerConfig(**FAST_KINEMATICS)
    traj = ref.circle(radius_m=2.0, speed_mps=1.0)
    rows, _, _ = closed_loop(traj, config, UNLOADED, 20.0, pose0=(-0.3, 0.4, 0.3))
    err = np.abs(pose_errors(rows))
    assert err[0].max() > 0.3
    # measured: below 1e-5 m and rad after 10 s
    assert err[-500:].max() < 1e-4
    assert err[500:].max() < err[:100].max() / 10


@pytest.mark.slow
def test_closed_loop_tracks_a_figure_eight_from_an_offset():
    config = ControllerConfig(**FAST_KINEMATICS)
    traj = ref.figure_eight(size_m=3.0, period_s=30.0)
    rows, _, _ = closed_loop(traj, config, LOADED, 30.0, pose0=(-0.3, 0.4, 0.3), disturbed=True)
    err = np.abs(pose_errors(rows))
    assert err[0].max() > 0.3
    # measured: about 6e-4 m / rad at worst over the last 5 s (the curvature keeps changing)
    assert err[-500:].max() < 2e-3


@pytest.mark.slow
def test_force_feedback_rejects_a_dissipative_disturbance_better():
    traj = ref.circle(radius_m=2.0, speed_mps=1.0, ramp_s=3.0)
    rms = {}
    for ff in (True, False):
        config = ControllerConfig(force_feedback=ff)  # Table 5.2 gains
        rows, _, _ = closed_loop(traj, config, LOADED, 15.0, disturbed=True)
        rms[ff] = np.sqrt(np.mean(pose_errors(rows)[500:] ** 2, axis=0))
        if ff:  # the CoM from the loads is the true one
            assert col(rows, "com_x_m")[-1] == pytest.approx(LOADED.com_x_m, abs=1e-9)
            assert col(rows, "com_y_m")[-1] == pytest.approx(LOADED.com_y_m, abs=1e-9)
    # measured (x, y, yaw rms): FF about (0.6, 0.5) mm and 2e-6 rad; no-FF (9, 17) mm, 1.7e-3 rad
    assert np.all(rms[True] < rms[False] / 5)


@pytest.mark.slow
def test_fuzzy_k5_chatters_less_than_a_fixed_large_k5():
    traj = ref.circle(radius_m=2.0, speed_mps=1.0)
    figures = {}
    for k5 in ("fuzzy", 20.0):
        config = ControllerConfig(k5=k5, force_feedback=False, **FAST_KINEMATICS)
        rows, torques, _ = closed_loop(traj, config, LOADED, 8.0, disturbed=True)
        late = slice(300, None)
        changes = sum(
            np.count_nonzero(np.diff(np.sign(col(rows, name)[late])))
            for name in ("s_v_mps", "s_omega_radps")
        )
        seconds = (len(rows) - 300) / config.rate_hz
        figures[k5] = (changes / seconds, np.sqrt(np.mean(np.diff(torques[late], axis=0) ** 2)))
    # measured: fuzzy about 0 sign changes/s and 0.01 N m rms torque step; fixed 20: about
    # 90/s and 76 N m (bang-bang between the 40 N m limits)
    assert figures["fuzzy"][0] < figures[20.0][0] / 4
    assert figures["fuzzy"][1] < figures[20.0][1] / 100


# --- the pure function ------------------------------------------------------------------------


def test_replay_reproduces_the_commands_bit_for_bit():
    config = ControllerConfig()
    traj = ref.figure_eight(size_m=2.0, period_s=20.0)
    _, torques, inputs = closed_loop(traj, config, LOADED, 1.0, pose0=(0.1, 0.0, 0.0))
    state = initial_state(config)
    replayed = []
    for t, pose, twist, forces, sample in inputs:
        tau, state, _ = controller_step(
            t, pose, twist, forces.copy(), sample, state, config, LOADED
        )
        replayed.append(tau)
    assert np.array_equal(np.array(replayed), torques)


def test_equivalent_control_realises_the_intended_acceleration():
    # one step, k5 = 0, no saturation: with FF and exact sensors, the plant's twist
    # acceleration must equal qdd_c + k4 e (here qdd_c = the reference's, on the first step)
    config = ControllerConfig(k5=0.0, max_torque_nm=1e6)
    rng = np.random.default_rng(12)
    mounts = np.array(LOADED.mount_xy_m)
    s_map = model.twist_map(LOADED)
    for _ in range(10):
        drag = rng.normal(0, 10, (6, 2))
        drag[:2] = 0.0
        drive = rng.normal(0, 5, 2)
        theta_dot = rng.normal(0, 5, 2)
        prev_tau = rng.normal(0, 10, 2)
        state = ControllerState(tau1_nm=prev_tau[0], tau2_nm=prev_tau[1])
        forces = measured_forces(LOADED, prev_tau, np.zeros(2), drag, drive)
        sample = ref.ReferenceSample(
            t_s=0.0, x_m=0.2, y_m=-0.1, yaw_rad=0.3, v_mps=0.8, omega_radps=0.4,
            v_dot_mps2=0.3, omega_dot_radps2=-0.2,
        )  # fmt: skip
        v, w = s_map @ theta_dot
        tau, _, d = controller_step(
            0.0, (0.0, 0.0, 0.1), (v, w), forces, sample, state, config, LOADED
        )
        q_true = model.generalized_force_nm(drag, mounts, LOADED) - LOADED.wheel_radius_m * drive
        acc = s_map @ model.wheel_acceleration_radps2(theta_dot, tau + q_true, LOADED)
        intended = [0.3 + config.k4 * d.e_v_mps, -0.2 + config.k4 * d.e_omega_radps]
        np.testing.assert_allclose(acc, intended, rtol=1e-9, atol=1e-9)


def test_no_ff_assumes_the_com_at_the_origin_and_no_dissipation():
    config = ControllerConfig(force_feedback=False)
    forces = measured_forces(LOADED, np.zeros(2), np.zeros(2), CASTER_DRAG, DRIVE_DRAG)
    sample = ref.circle(radius_m=2.0, speed_mps=1.0).at(0.0)
    args = (0.0, (0.0, 0.0, 0.0), (0.5, 0.1))
    a = controller_step(*args, forces, sample, initial_state(config), config, LOADED)
    b = controller_step(*args, None, sample, initial_state(config), config, LOADED)
    assert np.array_equal(a[0], b[0])
    assert (a[2].com_x_m, a[2].com_y_m, a[2].q_d1_nm) == (0.0, 0.0, 0.0)


def test_torques_saturate_at_the_robot_motor_limit():
    config = ControllerConfig()
    sample = ref.straight(speed_mps=2.0).at(0.0)
    tau, state, d = controller_step(
        0.0, (-5.0, 0.0, 0.0), (0.0, 0.0), None, sample, initial_state(config), config, UNLOADED
    )
    assert np.array_equal(np.abs(tau), [ROBOT.motors.max_torque_nm] * 2)
    assert d.tau1_unclipped_nm > ROBOT.motors.max_torque_nm and state.saturated


def test_config_round_trip_and_validation():
    config = ControllerConfig(k5=7.5, force_feedback=False, k1=0.5)
    d = json.loads(json.dumps(config.to_dict()))
    assert ControllerConfig.from_dict(d) == config
    fuzzy = ControllerConfig()
    assert ControllerConfig.from_dict(json.loads(json.dumps(fuzzy.to_dict()))) == fuzzy
    assert ControllerConfig().k1 == 0.008 and ControllerConfig().k4 == 19.8
    with pytest.raises(UsageError, match="unknown key 'k6'"):
        ControllerConfig.from_dict({"k6": 1.0})
    with pytest.raises(UsageError, match="k5"):
        ControllerConfig(k5="adaptive")
    with pytest.raises(UsageError, match="k4"):
        ControllerConfig(k4=0.0)


def test_a_sensor_dropout_falls_back_instead_of_propagating_nan():
    config = ControllerConfig()
    forces = measured_forces(LOADED, np.zeros(2), np.zeros(2), CASTER_DRAG, DRIVE_DRAG)
    forces[3, :] = np.nan
    sample = ref.circle(radius_m=2.0, speed_mps=1.0).at(0.0)
    tau, _, d = controller_step(
        0.0, (0.0, 0.0, 0.0), (0.5, 0.1), forces, sample, initial_state(config), config, LOADED
    )
    assert np.all(np.isfinite(tau))
    assert (d.com_x_m, d.com_y_m, d.q_d1_nm) == (LOADED.com_x_m, LOADED.com_y_m, 0.0)


def test_drive_dissipation_estimate_is_bounded_by_grip() -> None:
    """A wheel in the air (no load) that was driven hard has no dissipative force at all."""
    params = UNLOADED
    config = ControllerConfig(force_feedback=True, dissipative_filter_s=0.0)
    forces = np.zeros((6, 3))
    forces[2:, 2] = 150.0  # the casters carry the robot; both drive mounts read nothing
    state = initial_state(config)._replace(t_s=0.0, tau1_nm=40.0, tau2_nm=40.0, v_mps=0.0,
                                          omega_radps=0.0)  # fmt: skip
    sample = ref.straight(speed_mps=0.0).at(0.01)
    _, _, diag = controller_step(0.01, (0.0, 0.0, 0.0), (0.0, 0.0), forces, sample, state,
                                 config, params)  # fmt: skip
    # tau / r - F_h alone would read 400 N of "dissipation" per wheel; the ground can hold at
    # most mu (m_w g) = 0.4 * 29.4 N on an unloaded wheel: q_d <= r * mu * m_w g per wheel.
    bound = params.wheel_radius_m * params.drive_friction * params.wheel_mass_kg * GRAVITY_MPS2
    assert abs(diag.q_d1_nm) <= bound + 1e-12
    assert abs(diag.q_d2_nm) <= bound + 1e-12


def _ff_com(params: ModelParams, loads_z_n: np.ndarray, tau_prev_nm=(0.0, 0.0)):
    """The CoM (b, a) the FF controller takes from six vertical mount loads (Wheel order),
    after a step that sent the torques `tau_prev_nm`."""
    config = ControllerConfig()
    forces = np.zeros((6, 3))
    forces[:, 2] = loads_z_n
    state = initial_state(config)._replace(tau1_nm=tau_prev_nm[0], tau2_nm=tau_prev_nm[1])
    sample = ref.straight(speed_mps=0.0).at(0.0)
    _, _, d = controller_step(
        0.0, (0.0, 0.0, 0.0), (0.0, 0.0), forces, sample, state, config, params
    )
    return d.com_x_m, d.com_y_m


def test_com_from_loads_recovers_the_balance_point():
    mounts = np.array(UNLOADED.mount_xy_m)
    rng = np.random.default_rng(6)
    for _ in range(10):
        weight, com = rng.uniform(400, 900), rng.uniform(-0.3, 0.3, 2)
        # any load set satisfying force and moment balance (here the minimum-norm one)
        a = np.vstack([np.ones(6), mounts[:, 0], mounts[:, 1]])
        loads = np.linalg.lstsq(a, weight * np.array([1.0, com[0], com[1]]), rcond=None)[0]
        assert _ff_com(UNLOADED, loads) == pytest.approx((com[0], com[1]), rel=1e-10)


def test_com_from_loads_accounts_for_the_motor_reaction():
    # a tricycle: axle at x = 0, one caster at x = L. Moments about the caster contact point,
    # a different point from the model's o'. About +y there: the axle load gives +L F_axle,
    # the weight (x_c - L) W, the motors' reaction on the chassis -tau (nose-up: it unloads
    # the caster). Sum zero: F_axle = (W (L - x_c) + tau) / L.
    length, weight, x_c, tau = 0.6, 500.0, 0.15, 12.0
    f_axle = (weight * (length - x_c) + tau) / length
    f_caster = weight - f_axle
    loads = np.array([f_axle / 2, f_axle / 2, f_caster, 0.0, 0.0, 0.0])
    mounts = ((0.0, -0.3), (0.0, 0.3), (length, 0.0), (1.0, 1.0), (1.0, -1.0), (-1.0, 1.0))
    tricycle = dataclasses.replace(UNLOADED, mount_xy_m=mounts)
    x, y = _ff_com(tricycle, loads, tau_prev_nm=(tau / 2, tau / 2))
    assert x == pytest.approx(x_c, rel=1e-12)
    assert y == pytest.approx(0.0, abs=1e-12)
    x_naive, _ = _ff_com(tricycle, loads)
    assert x_naive < x_c - 0.01

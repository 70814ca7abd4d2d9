"""The compiled controller loop against a loop of the Python `controller_step`: bit for bit
(int64 views of the floats, so even signed zeros must agree) over random configurations and
inputs that reach every branch, and the same ValueError where the Python step raises."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from amr_tool.datasets.robot import Payload, thesis_robot
from amr_tool.sim import control
from amr_tool.sim.control_compiled import (
    N_DIAGNOSTICS,
    CompiledStep,
    controller_arrays,
    replay_torques,
)
from amr_tool.sim.model import ModelParams
from amr_tool.sim.replay_inputs import reference_sample

ROBOT = thesis_robot()
UNLOADED = ModelParams.from_robot(ROBOT)
LOADED = ModelParams.from_robot(
    ROBOT.with_payload(Payload(mass_kg=20.0, position_m=(0.4, 0.2), size_m=(0.3, 0.3, 0.2)))
)


def python_loop(t_s, pose, twist, forces, mtorques, ref, config, params):
    """The reference: `controller_step` from `initial_state`, as the simulator runs it.

    Returns (torques (n, 2), diagnostics (n, 16), None) or (None, None, (step, error text))
    when a step raises ValueError."""
    state = control.initial_state(config)
    n = t_s.shape[0]
    torques = np.empty((n, 2))
    diags = np.empty((n, N_DIAGNOSTICS))
    for i in range(n):
        try:
            tau, state, d = control.controller_step(
                float(t_s[i]),
                tuple(float(v) for v in pose[i]),
                tuple(float(v) for v in twist[i]),
                None if forces is None else forces[i],
                reference_sample(float(t_s[i]), ref[i]),
                state,
                config,
                params,
                mount_torques_nm=mtorques[i] if config.com_from_mount_torques else None,
            )
        except ValueError as exc:
            return None, None, (i, str(exc))
        torques[i] = tau
        diags[i] = d
    return torques, diags, None


def assert_bitwise(a: np.ndarray, b: np.ndarray) -> None:
    assert a.shape == b.shape and a.dtype == b.dtype == np.float64
    nan_a, nan_b = np.isnan(a), np.isnan(b)
    np.testing.assert_array_equal(nan_a, nan_b)
    # outside NaNs: the same bits (0.0 and -0.0 differ here)
    bits_a, bits_b = a.view(np.int64), b.view(np.int64)
    bad = (bits_a != bits_b) & ~nan_a
    assert not bad.any(), f"{int(bad.sum())} differ, first at {np.argwhere(bad)[0]}"


def make_inputs(rng: np.random.Generator, n: int, params: ModelParams, *, nan_rate: float):
    """Inputs near a tracking robot, with gaps, repeated and backward stamps, large errors,
    small total loads (CoM fallback) and NaN readings."""
    dt = 0.01
    steps = np.ones(n)
    kind = rng.random(n)
    steps[kind < 0.05] = 0.0  # a repeated stamp: dt = 0
    steps[(kind >= 0.05) & (kind < 0.08)] = 15.0  # a gap longer than 10 nominal periods
    steps[(kind >= 0.08) & (kind < 0.10)] = -1.0  # backwards
    steps[(kind >= 0.10) & (kind < 0.15)] = rng.uniform(
        0.3, 3.0, int(((kind >= 0.10) & (kind < 0.15)).sum())
    )
    t_s = np.cumsum(steps * dt) + rng.uniform(-1.0, 1.0)
    # a smooth reference (random walks), with a jump of a few radians in yaw now and then
    walk = np.cumsum(rng.normal(0, 0.01, (n, 7)), axis=0)
    start = np.array([rng.normal(0, 3), rng.normal(0, 3), rng.uniform(-4, 4), 0.5, 0, 0, 0])
    ref = walk + start
    ref[:, 2] += np.cumsum(rng.random(n) < 0.02) * 2.5  # past +-pi: the remainder's wrap
    scale = rng.choice([0.001, 0.01, 0.3, 3.0], n)[:, None]  # small and large tracking errors
    pose = ref[:, :3] + rng.normal(0, 1, (n, 3)) * scale
    # exactly half a turn off now and then: the remainder's tie case
    tie = rng.random(n) < 0.03
    pose[tie, 2] = ref[tie, 2] - math.pi * rng.choice([-1.0, 1.0, 3.0], int(tie.sum()))
    twist = ref[:, 3:5] + rng.normal(0, 1, (n, 2)) * scale
    twist[rng.random(n) < 0.05] = 0.0
    mounts = np.array(params.mount_xy_m)
    weight = params.platform_mass_kg * 9.80665
    forces = np.zeros((n, 6, 3))
    forces[:, :, 2] = weight / 6 + rng.normal(0, 30, (n, 6))
    low = rng.random(n) < 0.05
    forces[low, :, 2] = rng.normal(2.0, 5.0, (int(low.sum()), 6))  # below com_min_weight_n
    forces[:, :, :2] = rng.normal(0, 20, (n, 6, 2))
    forces[:, :2, 0] += rng.normal(0, 200, (n, 2))  # traction, some of it past the grip
    neg = rng.random(n) < 0.03
    forces[neg, :2, 2] = -50.0  # a drive wheel lifting: max(load, 0) and zero grip
    mtorques = rng.normal(0, 2.0, (n, 6, 3))
    mtorques[:, :, 1] += 0.05 * forces[:, :, 2] * (mounts[:, 0] != 0)
    if nan_rate > 0:
        hole = rng.random((n, 6, 3)) < nan_rate
        forces[hole] = np.nan
        mtorques[rng.random((n, 6, 3)) < nan_rate] = np.nan
    return t_s, pose, twist, forces, mtorques, ref


configs = st.builds(
    control.ControllerConfig,
    k1=st.sampled_from([0.008, 1.0]),
    k2=st.sampled_from([0.008, 4.0]),
    k3=st.sampled_from([5.0, 0.5]),
    k4=st.sampled_from([19.8, 2.0]),
    sigma1=st.sampled_from([1.0, 0.3]),
    sigma2=st.sampled_from([1.0, 2.0]),
    k5=st.sampled_from(["fuzzy", 0.0, 3.5, 2]),
    force_feedback=st.booleans(),
    rate_hz=st.sampled_from([100.0, 50, 200.0]),
    max_torque_nm=st.sampled_from([None, 2.0, 15.0]),
    anti_windup=st.booleans(),
    com_min_weight_n=st.sampled_from([50.0, 0.0, 300.0]),
    dissipative_filter_s=st.sampled_from([0.2, 0.0, 0.03]),
    com_from_mount_torques=st.booleans(),
)
params_st = st.sampled_from(
    [UNLOADED, LOADED, dataclasses.replace(LOADED, drive_friction=float("inf"), max_torque_nm=8.0)]
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    config=configs,
    params=params_st,
    seed=st.integers(0, 2**32 - 1),
    nan_rate=st.sampled_from([0.0, 0.0, 0.01]),
    no_forces=st.sampled_from([False, False, False, True]),
)
def test_compiled_loop_equals_the_python_controller_bit_for_bit(
    config, params, seed, nan_rate, no_forces
):
    rng = np.random.default_rng(seed)
    t_s, pose, twist, forces, mtorques, ref = make_inputs(rng, 300, params, nan_rate=nan_rate)
    if no_forces:
        forces = None
    want_tau, want_diag, want_err = python_loop(
        t_s, pose, twist, forces, mtorques, ref, config, params
    )
    arrays = controller_arrays(config, params)
    if want_err is not None:  # pragma: no cover - not drawn without NaN twists
        with pytest.raises(ValueError, match=f"controller step {want_err[0]} "):
            replay_torques(t_s, pose, twist, forces, mtorques, ref, arrays)
        return
    tau, diag = replay_torques(t_s, pose, twist, forces, mtorques, ref, arrays)
    assert_bitwise(tau, want_tau)
    assert_bitwise(diag, want_diag)


def test_the_random_inputs_reach_every_branch():
    # Not a tautology check of the kernel: it makes sure the equality test above exercises
    # saturation, the CoM fallback, the grip clamp, the NaN fallback and the k5 table ends.
    rng = np.random.default_rng(3)
    t_s, pose, twist, forces, mtorques, ref = make_inputs(rng, 2000, LOADED, nan_rate=0.01)
    config = control.ControllerConfig(max_torque_nm=15.0)
    tau, diag, err = python_loop(t_s, pose, twist, forces, mtorques, ref, config, LOADED)
    assert err is None
    cols = {c: diag[:, i] for i, c in enumerate(control.DIAGNOSTIC_COLUMNS)}
    unclipped = np.column_stack([cols["tau1_unclipped_nm"], cols["tau2_unclipped_nm"]])
    assert (np.abs(unclipped) > 15.0).any(axis=1).mean() > 0.05  # saturation and anti-windup
    assert (np.abs(unclipped) < 15.0).all(axis=1).mean() > 0.05
    assert (cols["com_x_m"] == LOADED.com_x_m).any()  # weight below com_min_weight_n
    k5 = cols["k5"]
    assert k5.max() == pytest.approx(17.9, abs=0.1) and (k5 < 5).any()
    assert np.isfinite(tau).all()  # the NaN forces fell back
    tau2, diag2 = replay_torques(
        t_s, pose, twist, forces, mtorques, ref, controller_arrays(config, LOADED)
    )
    assert_bitwise(tau2, tau)
    assert_bitwise(diag2, diag)
    # unfiltered, a step with a NaN force has no dissipative estimate at all
    unfiltered = dataclasses.replace(config, dissipative_filter_s=0.0)
    _, diag, _ = python_loop(t_s, pose, twist, forces, mtorques, ref, unfiltered, LOADED)
    q_d1 = diag[:, control.DIAGNOSTIC_COLUMNS.index("q_d1_nm")]
    has_nan = np.isnan(forces).any(axis=(1, 2))
    assert has_nan.sum() > 20 and (q_d1[has_nan] == 0.0).mean() > 0.5


@pytest.mark.parametrize("k5", ["fuzzy", 1.5])
def test_non_finite_pose_and_twist_raise_or_propagate_as_in_python(k5):
    rng = np.random.default_rng(11)
    config = control.ControllerConfig(k5=k5)
    t_s, pose, twist, forces, mtorques, ref = make_inputs(rng, 60, UNLOADED, nan_rate=0.0)
    arrays = controller_arrays(config, UNLOADED)
    nan_twist = twist.copy()
    nan_twist[40, 0] = np.nan  # e_v NaN: the fuzzy table's int(nan) raises, a fixed k5 not
    inf_yaw = pose.copy()
    inf_yaw[25, 2] = np.inf  # math.cos(inf): ValueError
    inf_ref = ref.copy()
    inf_ref[33, 2] = -np.inf  # math.remainder(-inf, 2 pi): ValueError
    for p, tw, rf in ((pose, nan_twist, ref), (inf_yaw, twist, ref), (pose, twist, inf_ref)):
        want_tau, want_diag, err = python_loop(t_s, p, tw, forces, mtorques, rf, config, UNLOADED)
        if err is not None:
            with pytest.raises(ValueError, match=f"controller step {err[0]} "):
                replay_torques(t_s, p, tw, forces, mtorques, rf, arrays)
        else:
            tau, diag = replay_torques(t_s, p, tw, forces, mtorques, rf, arrays)
            assert_bitwise(tau, want_tau)
            assert_bitwise(diag, want_diag)
            assert np.isnan(tau[40]).all() and np.isfinite(tau[:40]).all()


def test_force_feedback_without_mount_positions_is_refused():
    bare = dataclasses.replace(UNLOADED, mount_xy_m=())
    with pytest.raises(ValueError, match="mount_xy_m"):
        controller_arrays(control.ControllerConfig(), bare)
    controller_arrays(control.ControllerConfig(force_feedback=False), bare)


def closed_loop_run(t_s, pose, twist, forces, mtorques, ref, config, params, *, fallback):
    """The simulate loop's controller (`ClosedLoop`, compiled steps) over the inputs: torques
    (n, 2), diagnostics (n, 16), the state after each step (n, 12), or (step, error text).
    fallback False: the Python step must not run (every step went through the kernel)."""
    from types import SimpleNamespace

    from amr_tool.sim.run import ClosedLoop

    loop = ClosedLoop(config, ROBOT)
    loop.params = params  # the model the steps use (the Python fallback reads this one)
    loop._compiled = CompiledStep(config, params)
    if not fallback:

        def refuse(*args, **kwargs):
            raise AssertionError("the Python controller_step ran")

        loop._control = SimpleNamespace(
            ControllerDiagnostics=control.ControllerDiagnostics, controller_step=refuse
        )
    n = t_s.shape[0]
    torques = np.empty((n, 2))
    states = np.empty((n, len(control.ControllerState._fields)))
    for i in range(n):
        try:
            torques[i] = loop.step(
                float(t_s[i]), pose[i], twist[i], forces[i].copy(), ref[i], mtorques[i].copy()
            )
        except ValueError as exc:
            return None, None, None, (i, str(exc))
        states[i] = [float(v) for v in loop.state]
    diags = np.array([tuple(d) for d in loop.diagnostics], dtype=np.float64)
    return torques, diags, states, None


def python_states(t_s, pose, twist, forces, mtorques, ref, config, params):
    """The Python `controller_step`'s state after each step, (n, 12) floats."""
    state = control.initial_state(config)
    out = []
    for i in range(t_s.shape[0]):
        _, state, _ = control.controller_step(
            float(t_s[i]),
            tuple(float(v) for v in pose[i]),
            tuple(float(v) for v in twist[i]),
            forces[i],
            reference_sample(float(t_s[i]), ref[i]),
            state,
            config,
            params,
            mount_torques_nm=mtorques[i] if config.com_from_mount_torques else None,
        )
        out.append([float(v) for v in state])
    return np.array(out)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    config=configs,
    params=params_st,
    seed=st.integers(0, 2**32 - 1),
    nan_rate=st.sampled_from([0.0, 0.0, 0.01]),
)
def test_the_simulate_loops_compiled_steps_equal_the_python_controller_bit_for_bit(
    config, params, seed, nan_rate
):
    # One kernel call per step, the state carried in between through its array: the
    # torques, diagnostics and state after every step are the Python step's bits.
    rng = np.random.default_rng(seed)
    t_s, pose, twist, forces, mtorques, ref = make_inputs(rng, 150, params, nan_rate=nan_rate)
    want_tau, want_diag, want_err = python_loop(
        t_s, pose, twist, forces, mtorques, ref, config, params
    )
    assert want_err is None
    tau, diag, states, err = closed_loop_run(
        t_s, pose, twist, forces, mtorques, ref, config, params, fallback=False
    )
    assert err is None
    assert_bitwise(tau, want_tau)
    assert_bitwise(diag, want_diag)
    assert_bitwise(states, python_states(t_s, pose, twist, forces, mtorques, ref, config, params))


@pytest.mark.parametrize("k5", ["fuzzy", 1.5])
def test_the_simulate_loop_raises_the_python_controllers_error(k5):
    # Where controller_step raises, the loop's step raises the same error at the same step
    # (the kernel refuses, the Python step runs from the kernel's state and raises).
    rng = np.random.default_rng(12)
    config = control.ControllerConfig(k5=k5)
    t_s, pose, twist, forces, mtorques, ref = make_inputs(rng, 60, UNLOADED, nan_rate=0.0)
    nan_twist = twist.copy()
    nan_twist[40, 0] = np.nan
    inf_yaw = pose.copy()
    inf_yaw[25, 2] = np.inf
    for p, tw in ((pose, nan_twist), (inf_yaw, twist)):
        want_tau, want_diag, want = python_loop(t_s, p, tw, forces, mtorques, ref, config, UNLOADED)
        tau, diag, _, got = closed_loop_run(
            t_s, p, tw, forces, mtorques, ref, config, UNLOADED, fallback=True
        )
        assert got == want
        if want is None:
            assert_bitwise(tau, want_tau)
            assert_bitwise(diag, want_diag)

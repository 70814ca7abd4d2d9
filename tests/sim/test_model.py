"""The kinematic and dynamic model against closed forms, sympy and energy balances."""

from __future__ import annotations

import importlib.util
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from amr_tool.datasets.robot import Payload, thesis_robot
from amr_tool.sim import model
from amr_tool.sim.model import ModelParams, State

REPO = Path(__file__).resolve().parents[2]


def offset_params(com=(0.25, 0.12)) -> ModelParams:
    return ModelParams(
        wheel_radius_m=0.1,
        track_m=0.688,
        platform_mass_kg=72.0,
        com_x_m=com[0],
        com_y_m=com[1],
        platform_yaw_inertia_kgm2=13.0,
        wheel_mass_kg=3.0,
        wheel_spin_inertia_kgm2=0.015,
        wheel_yaw_inertia_kgm2=0.0081,
        max_torque_nm=40.0,
    )


@cache
def sympy_model():
    spec = importlib.util.spec_from_file_location(
        "dynamics_sympy", REPO / "docs" / "derivations" / "dynamics_sympy.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    f, _ = module.derive()
    return f


def body_kinetic_energy(theta_dot, p: ModelParams) -> float:
    """Sum over bodies of 1/2 m v^2 + 1/2 I w^2, from rigid-body velocities (not from I)."""
    r, c = p.wheel_radius_m, p.half_track_m
    v = r * (theta_dot[0] + theta_dot[1]) / 2
    w = r * (theta_dot[0] - theta_dot[1]) / (2 * c)
    omega = np.array([0.0, 0.0, w])
    v_o = np.array([v, 0.0, 0.0])
    v_com = v_o + np.cross(omega, [p.com_x_m, p.com_y_m, 0.0])
    v_right = v_o + np.cross(omega, [0.0, -c, 0.0])
    v_left = v_o + np.cross(omega, [0.0, c, 0.0])
    return float(
        0.5 * p.platform_mass_kg * v_com @ v_com
        + 0.5 * p.platform_yaw_inertia_kgm2 * w * w
        + 0.5 * p.wheel_mass_kg * (v_right @ v_right + v_left @ v_left)
        + 0.5 * p.wheel_spin_inertia_kgm2 * (theta_dot[0] ** 2 + theta_dot[1] ** 2)
        + p.wheel_yaw_inertia_kgm2 * w * w
    )


def test_positive_yaw_when_the_right_wheel_is_faster():
    p = offset_params()
    v, w = model.twist_map(p) @ np.array([2.0, 1.0])
    assert w > 0 and v > 0


def test_numeric_model_equals_the_sympy_lagrangian():
    f = sympy_model()
    rng = np.random.default_rng(2)
    for _ in range(25):
        com = rng.uniform(-0.4, 0.4, 2)
        p = offset_params(com=tuple(com))
        theta_dot = rng.normal(0, 8, 2)
        tau = rng.normal(0, 20, 2)
        force = rng.normal(0, 30, 2)
        point = rng.uniform(-0.7, 0.7, 2)
        yaw = rng.uniform(-np.pi, np.pi)
        expected = f(
            yaw,
            *theta_dot,
            *tau,
            *force,
            *point,
            p.wheel_radius_m,
            p.half_track_m,
            p.platform_mass_kg,
            p.com_x_m,
            p.com_y_m,
            p.platform_yaw_inertia_kgm2,
            p.wheel_mass_kg,
            p.wheel_spin_inertia_kgm2,
            p.wheel_yaw_inertia_kgm2,
        )
        u = tau + model.generalized_force_nm(force[None, :], point[None, :], p)
        got = model.wheel_acceleration_radps2(theta_dot, u, p)
        np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-10)


def test_generalized_inertia_is_the_kinetic_energy_hessian():
    p = offset_params()
    rng = np.random.default_rng(3)
    for _ in range(10):
        td = rng.normal(0, 5, 2)
        energy = 0.5 * td @ model.generalized_inertia(p) @ td
        assert energy == pytest.approx(body_kinetic_energy(td, p), rel=1e-12)


def test_convective_term_does_no_work():
    p = offset_params()
    rng = np.random.default_rng(4)
    for _ in range(10):
        td = rng.normal(0, 5, 2)
        h = model.convective_torque_nm(td, p)
        assert abs(td @ h) < 1e-10 * (1 + np.abs(h).max() * np.abs(td).max())


def test_free_motion_conserves_kinetic_energy():
    p = offset_params(com=(0.35, -0.2))
    x0 = np.zeros(model.N_STATE)
    x0[State.THETA1_DOT_RADPS :] = (9.0, -4.0)
    sol = solve_ivp(
        model.state_derivative,
        (0.0, 10.0),
        x0,
        args=(np.zeros(2), p),
        rtol=1e-11,
        atol=1e-12,
        dense_output=False,
        t_eval=np.linspace(0, 10, 201),
    )
    assert sol.success
    energy = np.array(
        [body_kinetic_energy(sol.y[State.THETA1_DOT_RADPS :, k], p) for k in range(sol.y.shape[1])]
    )
    # the wheel rates do change (the offset CoM couples them), so this is not trivial
    assert np.ptp(sol.y[State.THETA1_DOT_RADPS]) > 0.5
    assert np.max(np.abs(energy / energy[0] - 1)) < 1e-8


def test_power_in_equals_rate_of_kinetic_energy():
    p = offset_params(com=(-0.3, 0.25))

    def torques(t):
        return np.array([8.0 * np.sin(1.3 * t) + 2.0, -5.0 * np.cos(0.7 * t)])

    def augmented(t, z):
        tau = torques(t)
        dx = model.state_derivative(t, z[:-1], tau, p)
        return np.append(dx, tau @ z[State.THETA1_DOT_RADPS : model.N_STATE])

    z0 = np.zeros(model.N_STATE + 1)
    z0[State.THETA1_DOT_RADPS : model.N_STATE] = (1.0, 2.0)
    sol = solve_ivp(augmented, (0.0, 6.0), z0, rtol=1e-11, atol=1e-12, t_eval=[0.0, 3.0, 6.0])
    assert sol.success
    rates = sol.y[State.THETA1_DOT_RADPS : model.N_STATE]
    energy = [body_kinetic_energy(rates[:, k], p) for k in range(3)]
    work = sol.y[-1]
    for k in (1, 2):
        assert energy[k] - energy[0] == pytest.approx(work[k], rel=1e-8, abs=1e-8)
        assert abs(work[k]) > 10.0


def test_from_robot_masses_and_payload_inertia():
    robot = thesis_robot()
    p0 = ModelParams.from_robot(robot)
    payload = Payload(mass_kg=20.0, position_m=(0.4, 0.2), size_m=(0.3, 0.3, 0.2))
    p1 = ModelParams.from_robot(robot.with_payload(payload))
    assert p1.total_mass_kg - p0.total_mass_kg == pytest.approx(20.0)
    # platform CoM by the lever rule on the payload alone
    expected_x = (p0.platform_mass_kg * p0.com_x_m + 20.0 * 0.4) / p1.platform_mass_kg
    expected_y = (p0.platform_mass_kg * p0.com_y_m + 20.0 * 0.2) / p1.platform_mass_kg
    assert (p1.com_x_m, p1.com_y_m) == pytest.approx((expected_x, expected_y), abs=1e-12)
    # the payload adds its own box inertia plus m d^2 about o'
    added = 20.0 * (0.3**2 + 0.3**2) / 12 + 20.0 * (0.4**2 + 0.2**2)
    assert p1.yaw_inertia_about_origin_kgm2 - p0.yaw_inertia_about_origin_kgm2 == pytest.approx(
        added, rel=1e-12
    )
    assert p0.max_torque_nm == robot.motors.max_torque_nm
    assert ModelParams.from_robot(robot, com_offset_m=np.array([0.1, -0.05, 0.2])).com_y_m == -0.05

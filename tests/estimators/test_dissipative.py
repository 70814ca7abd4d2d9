"""Dissipative forces: sign conventions on closed-form wheel dynamics, eq. 4.12 against the cross
product, coefficients on synthetic steady rolling, and the simulator against its contact forces."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.robot import (
    CASTERS,
    GRAVITY_MPS2,
    WHEELS,
    Payload,
    Robot,
    com_in_base_m,
    thesis_robot,
)
from amr_tool.estimators import caster_models, dissipative
from amr_tool.estimators.base import AnalysisInputs

# a payload off the centre line, so that the CoM has both a lateral and a longitudinal offset
ROBOT = thesis_robot().with_payload(
    Payload(mass_kg=20.0, position_m=(0.4, 0.2), size_m=(0.3, 0.3, 0.2))
)


def with_swivel_encoders(robot: Robot) -> Robot:
    """The same robot, described as having swivel encoders (`sensors.swivel_encoders`)."""
    return dataclasses.replace(
        robot, sensors=dataclasses.replace(robot.sensors, swivel_encoders=True)
    )


def test_eq_4_15_sign_convention_on_wheel_dynamics() -> None:
    """A wheel driven by tau against a loss torque, on an accelerating chassis (closed form)."""
    robot = thesis_robot()
    r = robot.geometry.drive_wheel_radius_m
    m_w = robot.mass.drive_wheel_kg
    spin_inertia = robot.mass.drive_wheel_inertia_kgm2[1]
    t = np.linspace(0, 4, 401)
    accel = 0.6 * np.sin(t)  # chassis (and wheel centre) acceleration, m/s^2
    theta_ddot = accel / r  # rolling without slip
    tau = 3.0 + np.cos(2 * t)
    loss_nm = 0.4  # rolling resistance moment while rolling forward
    # Spin: I theta_ddot = tau - r F_g - loss; translation: m_w a = F_g - F_h (wheel on chassis)
    f_g = (tau - loss_nm - spin_inertia * theta_ddot) / r
    f_h = f_g - m_w * accel
    corrected = dissipative.drive_dissipative_n(
        tau[:, None], f_h[:, None], robot, theta_ddot[:, None]
    )
    np.testing.assert_allclose(corrected, loss_nm / r, atol=1e-12)
    raw = dissipative.drive_dissipative_n(tau[:, None], f_h[:, None], robot)
    np.testing.assert_allclose(raw[:, 0], loss_nm / r + (spin_inertia / r + m_w * r) * theta_ddot)


def _one_window_inputs(force_n: np.ndarray, psi_rad: np.ndarray) -> AnalysisInputs:
    """Mount forces (n, 6, 3) and swivel angles (n, 4) at 100 Hz, the drive wheels idle.

    Under one 0.5 s window, so com has too few windows and the CoM is the description's.
    """
    n = force_n.shape[0]
    assert n < 50
    t_ns = np.arange(n, dtype=np.int64) * 10_000_000
    mounts = {
        w: _td(
            topics.mount_wrench_topic(w),
            t_ns,
            {f"wrench.force.{ax}": force_n[:, i, k] for k, ax in enumerate("xyz")},
        )
        for i, w in enumerate(WHEELS)
    }
    idle = {q: np.zeros((n, 2)) for q in ("position", "velocity", "effort")}
    js = _td(topics.JOINT_STATES, t_ns, idle, topics.DRIVE_JOINTS)
    casters = _td(topics.CASTER_JOINT_STATES, t_ns, {"position": psi_rad}, topics.SWIVEL_JOINTS)
    return AnalysisInputs(
        robot=with_swivel_encoders(ROBOT),
        joint_states=js,
        mount_wrenches=mounts,
        caster_joint_states=casters,
    )


def _motion(n: int, v_mps: float, omega_radps: float) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "t_ns": np.arange(n, dtype=np.int64) * 10_000_000,
            "v_mps": np.full(n, v_mps),
            "omega_radps": np.full(n, omega_radps),
        }
    )


def test_caster_force_components_along_and_across_the_rolling_direction() -> None:
    rng = np.random.default_rng(1)
    n = 30
    psi = rng.uniform(-np.pi, np.pi, (n, 4))
    psi[0] = np.deg2rad([30.0, 180.0, -90.0, 0.0])
    force = rng.normal(0.0, 5.0, (n, 6, 3))
    samples = dissipative.run(_one_window_inputs(force, psi), motion=_motion(n, 0.3, 0.1))
    samples = samples.tables()["samples"]
    for j, wheel in enumerate(CASTERS):
        u = np.stack([np.cos(psi[:, j]), np.sin(psi[:, j])], -1)
        normal = np.stack([-np.sin(psi[:, j]), np.cos(psi[:, j])], -1)
        f = force[:, WHEELS.index(wheel), :2]
        np.testing.assert_allclose(samples[f"{wheel.label}_along_n"], (f * u).sum(1), atol=1e-12)
        np.testing.assert_allclose(
            samples[f"{wheel.label}_across_n"], (f * normal).sum(1), atol=1e-12
        )


def test_rolling_speed_in_steady_turn_is_omega_times_icr_to_contact() -> None:
    """In the steady turn the contact point moves on a circle about the ICR, along u(psi)."""
    geometry = caster_models.CasterGeometry.from_robot(ROBOT)
    e = geometry.trail_m
    n = 10
    for icr in (0.0, 0.344, -1.2):
        w = 0.5
        v = w * icr
        psi = np.array(
            [float(caster_models.final_angle_exact_rad(v, w, p, e)) for p in geometry.pivots_m]
        )
        force = np.zeros((n, 6, 3))
        force[..., 2] = 100.0
        result = dissipative.run(
            _one_window_inputs(force, np.tile(psi, (n, 1))), motion=_motion(n, v, w)
        )
        contact = geometry.pivots_m - e * np.column_stack([np.cos(psi), np.sin(psi)])
        radius = np.hypot(contact[:, 0], contact[:, 1] - icr)
        for j, wheel in enumerate(CASTERS):
            speed = result.tables()["samples"][f"{wheel.label}_rolling_speed_mps"]
            np.testing.assert_allclose(speed, w * radius[j], rtol=1e-12)


def _eq_4_12(
    f_h: np.ndarray, f_l: np.ndarray, *, a: float, b: float, f: float, h1: float, h2: float
) -> np.ndarray:
    """Eq. 4.12 as printed; f_h, f_l (N, 4) for sensors 3..6, a lateral and b longitudinal CoM."""
    return (
        (f_h[:, 0] + f_h[:, 2]) * (f + a)
        + (f_l[:, 0] + f_l[:, 1]) * (h2 - b)
        - (f_h[:, 1] + f_h[:, 3]) * (f - a)
        - (f_l[:, 2] + f_l[:, 3]) * (h1 + b)
    )


def test_yaw_moment_is_eq_4_12_with_front_and_rear_distances_swapped() -> None:
    """Cross product = eq. 4.12 only with h2 = the front distance (the print has h1 = 631 front)."""
    g = ROBOT.geometry
    rng = np.random.default_rng(2)
    n = 40
    force = rng.normal(0, 5, (n, 6, 3))
    force[..., 2] += 120.0
    result = dissipative.run(
        _one_window_inputs(force, np.zeros((n, 4))), motion=_motion(n, 0.3, 0.0)
    )
    assert result.to_metrics()["com"] == "description"
    b, a = com_in_base_m(ROBOT)[:2]  # a lateral (y), b longitudinal (x)
    assert abs(a) > 0.01 and abs(b) > 0.01
    ours = result.tables()["samples"]["yaw_moment_casters_nm"].to_numpy()
    f = force[:, [WHEELS.index(w) for w in CASTERS], :2]
    common = {"a": a, "b": b, "f": g.caster_lateral_m}
    swapped = _eq_4_12(
        f[..., 0], f[..., 1], h1=g.rear_caster_behind_m, h2=g.front_caster_ahead_m, **common
    )
    as_printed = _eq_4_12(
        f[..., 0], f[..., 1], h1=g.front_caster_ahead_m, h2=g.rear_caster_behind_m, **common
    )
    np.testing.assert_allclose(ours, swapped, atol=1e-12)
    assert np.max(np.abs(ours - as_printed)) > 0.1


def _td(topic: str, t_ns: np.ndarray, columns: dict[str, np.ndarray], names=()) -> TopicData:
    return TopicData(
        topic=topic,
        msgtype=topics.TOPIC_TYPES.get(topic, ""),
        log_time_ns=t_ns,
        stamp_ns=t_ns,
        columns=columns,
        names=tuple(names),
    )


def steady_rolling_inputs(
    mu_drive: float,
    mu_caster: float,
    *,
    with_swivel: bool,
    seed: int = 1,
    speeds_mps: tuple[float, ...] = (0.5,),
    viscous_s_per_m: float = 0.0,
) -> AnalysisInputs:
    """Straight for 10 s at `speeds_mps` (equal blocks); casters trailing; the floor's force is
    -(mu + viscous |v|) N along the motion."""
    robot = thesis_robot()
    rng = np.random.default_rng(seed)
    rate = 100.0
    n = 1000
    t_ns = np.arange(n, dtype=np.int64) * 10_000_000
    r = robot.geometry.drive_wheel_radius_m
    # Speed steps mid-window (a physical wheel cannot step; those windows are not steady).
    speed = np.roll(np.repeat(speeds_mps, n // len(speeds_mps)), 25)[:, None]
    mount_fz = np.array([150.0, 150.0, 72.0, 72.0, 72.0, 72.0])  # some load split
    below = np.array([dissipative.below_mass_kg(robot, w) for w in WHEELS])
    normal = mount_fz + below * GRAVITY_MPS2
    caster_fx = -(mu_caster + viscous_s_per_m * speed) * normal[None, 2:]
    # Steady: the drive wheels' push balances the casters' drag.
    drive_fx = -caster_fx.sum(axis=1, keepdims=True) / 2
    tau = r * (drive_fx + (mu_drive + viscous_s_per_m * speed) * normal[None, :2])  # eq. 4.15
    fx = np.concatenate([np.repeat(drive_fx, 2, axis=1), caster_fx], axis=1)
    force = np.stack([fx, np.zeros((n, 6)), np.broadcast_to(mount_fz, (n, 6))], -1)
    force = force + rng.normal(0, 0.5, force.shape)
    mounts = {
        w: _td(
            topics.mount_wrench_topic(w),
            t_ns,
            {f"wrench.force.{ax}": force[:, i, k] for k, ax in enumerate("xyz")},
        )
        for i, w in enumerate(WHEELS)
    }
    wheel = np.repeat(speed / r, 2, axis=1)
    js = _td(
        topics.JOINT_STATES,
        t_ns,
        {
            "position": np.cumsum(wheel, 0) / rate,
            "velocity": wheel,
            "effort": tau,
        },
        topics.DRIVE_JOINTS,
    )
    swivel = (
        _td(topics.CASTER_JOINT_STATES, t_ns, {"position": np.zeros((n, 4))}, topics.SWIVEL_JOINTS)
        if with_swivel
        else None
    )
    return AnalysisInputs(
        robot=with_swivel_encoders(robot) if with_swivel else robot,
        joint_states=js,
        mount_wrenches=mounts,
        caster_joint_states=swivel,
    )


@pytest.mark.parametrize("with_swivel", [True, False])
def test_coefficients_recover_the_synthetic_rolling_resistance(with_swivel: bool) -> None:
    result = dissipative.run(steady_rolling_inputs(0.015, 0.03, with_swivel=with_swivel))
    table = result.tables()["coefficients"].set_index("wheel")
    for wheel in WHEELS:
        row = table.loc[wheel.label]
        truth = 0.03 if wheel.is_caster else 0.015
        assert row["coefficient"] == pytest.approx(truth, abs=5e-4)
        assert row["ci_low"] <= truth <= row["ci_high"]
        assert row["windows"] == 20
    assert result.to_metrics()["swivel_angles"] == (
        "swivel_encoders" if with_swivel else "exact_model"
    )


def test_swivel_angles_are_never_taken_from_ground_truth() -> None:
    """Without swivel encoders in the description, a log's true angles and its
    /caster_joint_states are both ignored: the angles are predicted, the result unchanged."""
    plain = steady_rolling_inputs(0.015, 0.03, with_swivel=False)
    n = len(plain.mount_wrenches[WHEELS[0]])
    t_ns = plain.mount_wrenches[WHEELS[0]].stamp_ns
    wrong = {"position": np.full((n, 4), 1.0)}  # 57 deg off the trailing pose the motion gives
    tainted = dataclasses.replace(
        plain,
        true_casters=_td(topics.TRUE_CASTERS, t_ns, wrong, topics.SWIVEL_JOINTS),
        caster_joint_states=_td(topics.CASTER_JOINT_STATES, t_ns, wrong, topics.SWIVEL_JOINTS),
    )
    a, b = dissipative.run(plain), dissipative.run(tainted)
    assert b.swivel_angles == "exact_model"
    pd.testing.assert_frame_equal(a.tables()["coefficients"], b.tables()["coefficients"])
    # with encoders declared, the same readings are used (and move the caster figures)
    declared = dataclasses.replace(tainted, robot=with_swivel_encoders(plain.robot))
    c = dissipative.run(declared)
    assert c.swivel_angles == "swivel_encoders"
    assert not c.tables()["coefficients"].equals(a.tables()["coefficients"])


def test_speed_fit_separates_viscous_losses() -> None:
    """mu = mu_0 + k v over blocks at four speeds: the fit returns mu_0 and k."""
    inputs = steady_rolling_inputs(
        0.01, 0.02, with_swivel=True, speeds_mps=(0.25, 0.5, 0.75, 1.0), viscous_s_per_m=0.05
    )
    table = dissipative.run(inputs).tables()["coefficients"].set_index("wheel")
    for wheel in WHEELS:
        row = table.loc[wheel.label]
        assert row["at_zero_speed"] == pytest.approx(0.02 if wheel.is_caster else 0.01, abs=1e-3)
        assert row["per_speed_s_per_m"] == pytest.approx(0.05, abs=2e-3)


def test_skips_without_effort() -> None:
    inputs = steady_rolling_inputs(0.01, 0.02, with_swivel=True)
    js = inputs.joint_states
    assert js is not None
    no_effort = _td(js.topic, js.stamp_ns, {"velocity": js.columns["velocity"]}, js.names)
    result = dissipative.run(
        AnalysisInputs(
            robot=inputs.robot, joint_states=no_effort, mount_wrenches=inputs.mount_wrenches
        )
    )
    assert result.skipped is not None and topics.JOINT_STATES in result.skipped


@pytest.fixture(scope="module")
def sim_inputs(tmp_path_factory: pytest.TempPathFactory) -> AnalysisInputs:
    from amr_tool.datasets.mcap import read_log
    from amr_tool.estimators.inputs import inputs_from_log
    from amr_tool.sim import scenarios
    from amr_tool.sim.run import simulate

    path = tmp_path_factory.mktemp("dissipative") / "straight.mcap"
    simulate(
        scenarios.straight(0.5, 5.0), thesis_robot(), None, duration_s=5.0, seed=5, out_path=path
    )
    return inputs_from_log(read_log(path), None, topics.TopicMap())


@pytest.mark.sim
@pytest.mark.slow
def test_simulator_dissipation_balances_the_motor_effort(sim_inputs: AnalysisInputs) -> None:
    """Steady straight rolling: the chassis does not accelerate, so the motors' push sum(tau)/r
    is spent on the six wheels' losses, sum F_D. That ties both sign conventions (drive and
    caster) to the logged effort."""
    result = dissipative.run(sim_inputs)
    samples = result.tables()["samples"]
    js = sim_inputs.joint_states
    assert js is not None
    t0 = js.stamp_ns[0] + 1_500_000_000  # after the run-in ramp
    sel = samples["t_ns"].to_numpy() >= t0
    losses = sum(samples[f"{w.label}_dissipative_n"].to_numpy()[sel].mean() for w in WHEELS)
    r = thesis_robot().geometry.drive_wheel_radius_m
    push = js.column("effort")[js.stamp_ns >= t0].sum(axis=1).mean() / r
    assert losses == pytest.approx(push, rel=0.05)


@pytest.mark.sim
@pytest.mark.slow
def test_simulator_caster_coefficients_match_its_contact_forces(sim_inputs: AnalysisInputs) -> None:
    """Independent reference: the floor's force on each trailing caster from pybullet's contact
    points, -F_x / F_z.

    Not for the drive wheels: there pybullet's mount F_x exceeds the contact F_x by about 0.5 N
    at steady speed (a wheel cannot be in equilibrium with both), which is the whole loss signal
    (about 0.5 N of 4 N push). Measured here at 0.5 m/s: drive 0.003, casters 0.014, against
    the configured 0.01 and 0.02: pybullet's rollingFriction is a torque limit
    (docs/PHYSICS_NOTES.md, "pybullet").
    """
    result = dissipative.run(sim_inputs)
    table = result.tables()["coefficients"].set_index("wheel")
    js = sim_inputs.joint_states
    assert js is not None
    t0 = js.stamp_ns[0] + 1_500_000_000
    for wheel in CASTERS:
        contact = sim_inputs.true_contacts[wheel]
        sel = contact.stamp_ns >= t0
        reference = -contact.column("wrench.force.x")[sel].mean() / (
            contact.column("wrench.force.z")[sel].mean()
        )
        row = table.loc[wheel.label]
        assert row["windows"] >= 5
        assert row["coefficient"] == pytest.approx(reference, rel=0.15)


def _accelerating_log(robot: Robot) -> tuple[AnalysisInputs, np.ndarray]:
    """A straight run in closed form with known masses and inertias, 100 Hz, noise-free:
    v = 0.5 + 0.3 sin(pi t) m/s, so a = 0.3 pi cos(pi t) (up to 0.94 m/s^2) throughout.

    Casters (trailing) pass on the floor's resistance c N + axle / r_c and their own inertia
    (m_c + I_c / r_c^2) a; the sensed body (chassis, payload) needs m_s a in all; the two
    drive mounts share the rest. Each drive wheel's torque then follows from its spin and
    translation: tau = r (F_h + F_loss) + (I + m_w r^2) theta_ddot. Returns the inputs and the
    drive wheels' loss force F_loss (2,), N.
    """
    g, m, dc, cc = robot.geometry, robot.mass, robot.drive_contact, robot.caster_contact
    r, r_c = g.drive_wheel_radius_m, g.caster_wheel_radius_m
    t = np.arange(0.0, 8.0, 0.01)
    t_ns = np.round(t * 1e9).astype(np.int64)
    v = 0.5 + 0.3 * np.sin(np.pi * t)
    a = 0.3 * np.pi * np.cos(np.pi * t)
    theta_dot, theta_ddot = v / r, a / r
    n_drive, n_caster = 260.0, 60.0  # normal loads, N
    below = np.array([dissipative.below_mass_kg(robot, w) for w in WHEELS])
    normal = np.array([n_drive, n_drive, n_caster, n_caster, n_caster, n_caster])
    mount_fz = normal - below * GRAVITY_MPS2
    caster_fx = (
        -(cc.rolling_resistance * n_caster + cc.axle_friction_nm / r_c)
        - (m.caster_fork_kg + m.caster_wheel_kg + m.caster_wheel_inertia_kgm2[1] / r_c**2) * a
    )
    sensed_kg = m.chassis_kg + (robot.payload.mass_kg if robot.payload else 0.0)
    drive_fh = (sensed_kg * a - 4 * caster_fx) / 2  # each drive mount's F_x
    loss = dc.rolling_resistance * n_drive + dc.axle_friction_nm / r
    tau = r * (drive_fh + loss) + (m.drive_wheel_inertia_kgm2[1] + m.drive_wheel_kg * r**2) * (
        theta_ddot
    )
    fx = np.column_stack([drive_fh, drive_fh, *(caster_fx for _ in range(4))])
    force = np.stack([fx, np.zeros_like(fx), np.broadcast_to(mount_fz, fx.shape)], -1)
    mounts = {
        w: _td(
            topics.mount_wrench_topic(w),
            t_ns,
            {f"wrench.force.{ax}": force[:, i, k] for k, ax in enumerate("xyz")},
        )
        for i, w in enumerate(WHEELS)
    }
    theta = np.cumsum(theta_dot) * 0.01
    js = _td(
        topics.JOINT_STATES,
        t_ns,
        {
            "position": np.column_stack([theta, theta]),
            "velocity": np.column_stack([theta_dot, theta_dot]),
            "effort": np.column_stack([tau, tau]),
        },
        topics.DRIVE_JOINTS,
    )
    return AnalysisInputs(robot=robot, joint_states=js, mount_wrenches=mounts), np.array(
        [loss, loss]
    )


def test_whole_estimator_under_acceleration_against_the_closed_form() -> None:
    """`dissipative.run` on a log that accelerates all the time: every sample's drive-wheel
    dissipative force is the loss alone. The inertial share (I / r + m_w r) theta_ddot is up
    to 4.2 N here; one sample late it is off by up to 0.13 N, removed by all of it, while the
    numerical derivative errs by about 1e-3 N: the bound 0.02 N tells them apart (both bugs
    were planted in `dissipative.run` and failed this test, and only this one)."""
    robot = ROBOT
    inputs, loss = _accelerating_log(robot)
    result = dissipative.run(inputs)
    assert result.skipped is None
    samples = result.tables()["samples"]
    inner = slice(2, -2)  # np.gradient's one-sided ends
    for j, wheel in enumerate(WHEELS[:2]):
        f_d = samples[f"{wheel.label}_dissipative_n"].to_numpy()[inner]
        np.testing.assert_allclose(f_d, loss[j], atol=0.02)

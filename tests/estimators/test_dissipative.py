"""Dissipative forces: sign conventions on closed-form wheel dynamics, eq. 4.12 against the cross
product, coefficients on synthetic steady rolling, and the simulator against its contact forces."""

from __future__ import annotations

import numpy as np
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.robot import (
    CASTERS,
    GRAVITY_MPS2,
    WHEELS,
    mount_positions_m,
    thesis_robot,
)
from amr_tool.estimators import caster, dissipative
from amr_tool.estimators.base import AnalysisInputs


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


def test_caster_force_components_and_rolling_speed() -> None:
    psi = np.deg2rad(np.array([[30.0, 180.0]]))
    u = np.stack([np.cos(psi), np.sin(psi)], -1)
    n = np.stack([-np.sin(psi), np.cos(psi)], -1)
    force = -4.0 * u + 2.0 * n
    along, across = dissipative.caster_force_components(force, psi)
    np.testing.assert_allclose(along, -4.0)
    np.testing.assert_allclose(across, 2.0)


def test_rolling_speed_in_steady_turn_is_omega_times_icr_to_contact() -> None:
    """In the steady turn the contact point moves on a circle about the ICR, along u(psi)."""
    robot = thesis_robot()
    geometry = caster.CasterGeometry.from_robot(robot)
    e = geometry.trail_m
    for icr in (0.0, 0.344, -1.2):
        w = 0.5
        v = w * icr
        psi = np.array(
            [[float(caster.final_angle_exact_rad(v, w, p, e)) for p in geometry.pivots_m]]
        )
        speed = dissipative.caster_rolling_speed_mps(
            np.array([v]), np.array([w]), psi, geometry.pivots_m
        )
        contact = geometry.pivots_m - e * np.column_stack([np.cos(psi[0]), np.sin(psi[0])])
        radius = np.hypot(contact[:, 0], contact[:, 1] - icr)
        np.testing.assert_allclose(speed[0], w * radius, rtol=1e-12)


def test_yaw_moment_is_eq_4_12_with_front_and_rear_distances_swapped() -> None:
    """Cross product = eq. 4.12 only with h2 = the front distance (the print has h1 = 631 front)."""
    robot = thesis_robot()
    g = robot.geometry
    rng = np.random.default_rng(2)
    f = rng.normal(0, 5, (50, 4, 2))
    a, b = 0.08, 0.15  # a lateral (y), b longitudinal (x)
    mounts = mount_positions_m(robot)[[WHEELS.index(w) for w in CASTERS]]
    ours = dissipative.yaw_moment_nm(f, mounts, np.array([b, a]))
    common = {"a": a, "b": b, "f": g.caster_lateral_m}
    swapped = dissipative.yaw_moment_eq_4_12(
        f[..., 0], f[..., 1], h1=g.rear_caster_behind_m, h2=g.front_caster_ahead_m, **common
    )
    as_printed = dissipative.yaw_moment_eq_4_12(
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
        _td(topics.TRUE_CASTERS, t_ns, {"position": np.zeros((n, 4))}, topics.SWIVEL_JOINTS)
        if with_swivel
        else None
    )
    return AnalysisInputs(robot=robot, joint_states=js, mount_wrenches=mounts, true_casters=swivel)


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
    assert result.to_metrics()["swivel_angles"] == ("measured" if with_swivel else "exact_model")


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
    from amr_tool.datasets.mcap_log import read_log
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
    the configured 0.01 and 0.02: pybullet's rollingFriction is a torque limit (PITFALLS.md).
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

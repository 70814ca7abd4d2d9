"""Caster swivel-angle models against closed forms, the printed equations, the simulator."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.frames import wrap_rad
from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.robot import CASTERS, thesis_robot
from amr_tool.estimators import caster, caster_models, caster_thesis
from amr_tool.estimators.base import AnalysisInputs, Motion

ROBOT = thesis_robot()
GEOMETRY = caster_models.CasterGeometry.from_robot(ROBOT)
E = GEOMETRY.trail_m


def _straight_closed_form(s_m: np.ndarray, psi0: np.ndarray) -> np.ndarray:
    """tan(psi/2) = tan(psi0/2) exp(-s/e) (docs/PHYSICS_NOTES.md, "Caster kinematics")."""
    return 2.0 * np.arctan(np.tan(psi0[None, :] / 2.0) * np.exp(-s_m[:, None] / E))


@pytest.mark.parametrize("rate_hz", [50.0, 100.0, 400.0])
def test_ode_matches_the_straight_closed_form(rate_hz: float) -> None:
    t = np.arange(0, 4.0, 1 / rate_hz)
    v = np.full_like(t, 0.6)
    psi0 = np.array([1.0, -2.0, 2.9, -0.3])
    psi = caster_models.integrate_exact(t, v, np.zeros_like(t), GEOMETRY, psi0)
    np.testing.assert_allclose(psi, _straight_closed_form(0.6 * t, psi0), atol=1e-6)


def test_ode_reversing_flips_towards_pi() -> None:
    t = np.arange(0, 2.0, 0.01)
    psi0 = np.array([0.05, -0.05, 0.05, -0.05])
    psi = caster_models.integrate_exact(t, np.full_like(t, -0.3), np.zeros_like(t), GEOMETRY, psi0)
    closed = _straight_closed_form(-0.3 * t, psi0)
    np.testing.assert_allclose(wrap_rad(psi - closed), 0.0, atol=1e-6)
    assert np.all(np.abs(wrap_rad(psi[-1])) > np.pi - 1e-3)


@pytest.mark.parametrize("icr_m", [0.0, 0.344, 1.5, -0.8])
def test_ode_steady_turn_rolls_perpendicular_to_icr_contact_line(icr_m: float) -> None:
    w = 0.5
    t = np.arange(0, 20.0, 0.01)
    psi = caster_models.integrate_exact(t, np.full_like(t, w * icr_m), np.full_like(t, w), GEOMETRY)
    final = wrap_rad(psi[-1])
    # Independent check of the fixed point: contact point C = P - e u, (C - ICR) . u = 0.
    u = np.column_stack([np.cos(final), np.sin(final)])
    contact = GEOMETRY.pivots_m - E * u
    radial = contact - np.array([0.0, icr_m])
    np.testing.assert_allclose(np.sum(radial * u, axis=1), 0.0, atol=1e-6)
    closed = [caster_models.final_angle_exact_rad(w * icr_m, w, p, E) for p in GEOMETRY.pivots_m]
    np.testing.assert_allclose(wrap_rad(final - np.array(closed)), 0.0, atol=1e-6)


def test_eq_3_23_is_perpendicular_to_icr_pivot_line_and_differs_by_2_to_3_5_deg() -> None:
    """3.23 uses the pivot, not the contact point: 2-3.5 deg off for s = 0 and 344 mm
    (docs/PHYSICS_NOTES.md, "Caster kinematics")."""
    g = ROBOT.geometry
    h1, f = g.front_caster_ahead_m, g.caster_lateral_m
    found = []
    for s in (0.0, 0.344):
        w = 0.5
        thesis = np.array(
            [caster_models.final_angle_thesis_rad(w * s, w, p) for p in GEOMETRY.pivots_m]
        )
        exact = np.array(
            [caster_models.final_angle_exact_rad(w * s, w, p, E) for p in GEOMETRY.pivots_m]
        )
        # Eqs. 3.23 and 3.25 as printed for the front casters, phi = 0: pi/2 - atan((s +- f)/h1).
        np.testing.assert_allclose(thesis[0], np.pi / 2 - np.arctan((s + f) / h1), atol=1e-12)
        np.testing.assert_allclose(thesis[1], np.pi / 2 - np.arctan((s - f) / h1), atol=1e-12)
        found.append(np.rad2deg(wrap_rad(thesis - exact)))
    diff = np.concatenate(found)
    # Measured: s = 0: 2.87 (front), 3.17 (rear); s = 344 mm: 2.25, 3.06, 2.38, 3.42 deg.
    assert np.all((diff > 2.2) & (diff < 3.5)), diff
    np.testing.assert_allclose(found[0], [2.871, 2.871, 3.169, 3.169], atol=1e-3)


def _spin(phi_rad: np.ndarray, omega_radps: float = 0.5) -> np.ndarray:
    """The thesis model's angles (N, 4) spinning on the spot from neutral, at yaw phi_rad (N,)."""
    t = phi_rad / omega_radps
    return caster_thesis.predict_thesis(t, np.zeros_like(t), np.full_like(t, omega_radps), GEOMETRY)


def test_eq_3_26_transition_as_printed_for_small_turns() -> None:
    """sin psi = (|l|/e)(sin alpha - sin(alpha - phi)) for the front-right caster, s = 0.

    The print has (sin(alpha - phi) - sin alpha): its psi is positive clockwise for this caster.
    """
    g = ROBOT.geometry
    h1, f = g.front_caster_ahead_m, g.caster_lateral_m
    alpha = np.arctan(f / h1)
    length = np.hypot(h1, f)
    phi = np.linspace(0, 0.04, 9)
    psi = _spin(phi)[:, 0]
    expected = np.arcsin(length / E * (np.sin(alpha) - np.sin(alpha - phi)))
    np.testing.assert_allclose(psi, expected, atol=1e-12)
    phi = np.linspace(0, 0.5, 51)
    held = _spin(phi)[:, 0][phi >= 0.1]
    np.testing.assert_allclose(held, np.pi / 2 - alpha)


def test_thesis_model_reaches_angles_beyond_90_deg() -> None:
    """Spinning on the spot, the inner casters end at about 112 deg: 3.26 continued past 90."""
    out = _spin(np.linspace(0, 0.3, 301))[:, 1]
    assert np.all(np.diff(out) >= -1e-12)
    assert out[-1] == pytest.approx(
        float(caster_models.final_angle_thesis_rad(0.0, 0.5, GEOMETRY.pivots_m[1]))
    )
    assert np.rad2deg(out[-1]) > 110


def test_thesis_straight_stage_equals_the_ode() -> None:
    t = np.arange(0, 3.0, 0.01)
    v = np.full_like(t, 0.3)
    psi0 = np.array([0.8, -1.1, 2.0, -2.5])
    thesis = caster_thesis.predict_thesis(t, v, np.zeros_like(t), GEOMETRY, psi0)
    exact = caster_models.integrate_exact(t, v, np.zeros_like(t), GEOMETRY, psi0)
    np.testing.assert_allclose(wrap_rad(thesis - exact), 0.0, atol=1e-6)


def test_segments_follow_manoeuvres() -> None:
    rate = 100
    plan = [(0.4, 0.0), (0.0, 0.0), (0.172, 0.5), (0.0, 0.5), (0.0, -0.5), (-0.3, 0.0)]
    v = np.concatenate([np.full(2 * rate, p[0]) for p in plan])
    w = np.concatenate([np.full(2 * rate, p[1]) for p in plan])
    seg = caster_thesis.segment_motion(v, w)
    assert [str(k) for k in seg.kind] == ["straight", "stop", "turn", "turn", "turn", "straight"]
    np.testing.assert_array_equal(seg.start, np.arange(6) * 2 * rate)
    np.testing.assert_allclose(seg.icr_m[2:5], [0.344, 0.0, 0.0])


def test_rmse_uses_wrapped_differences() -> None:
    a = np.array([np.pi - 0.01, -np.pi + 0.02])
    b = np.array([-np.pi + 0.01, np.pi - 0.02])
    assert caster.rmse_rad(a, b) == pytest.approx(np.sqrt((0.02**2 + 0.04**2) / 2))


def _trapezoid(t_s: np.ndarray, rate: np.ndarray) -> np.ndarray:
    """Running trapezoidal integral from the first sample."""
    return np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t_s))])


def _scenario_motion(
    scenario: caster.CasterScenario,
    *,
    speed_mps: float = 0.3,
    yaw_rate_radps: float = 0.5,
    lead_in_s: float = 4.0,
    duration_s: float = 4.0,
    rate_hz: float = 100.0,
) -> caster.ScenarioRun:
    """The platform motion of a scenario: lead-in phase, then the phase under study.

    Turns run at `yaw_rate_radps` about the ICR (v = omega * icr_m); straight phases at
    `speed_mps`. Velocity steps are instantaneous (the ideal the thesis's model assumes).
    """
    n_lead = round(lead_in_s * rate_hz)
    n = n_lead + round(duration_s * rate_hz) + 1
    t_s = np.arange(n) / rate_hz
    turn_v, turn_w = yaw_rate_radps * scenario.icr_m, yaw_rate_radps
    in_lead = np.arange(n) < n_lead
    turning = in_lead if scenario.turn_first else ~in_lead
    v = np.where(turning, turn_v, speed_mps)
    w = np.where(turning, turn_w, 0.0)
    yaw = _trapezoid(t_s, w)
    x = _trapezoid(t_s, v * np.cos(yaw))
    y = _trapezoid(t_s, v * np.sin(yaw))
    t_ns = np.round(t_s * 1e9).astype(np.int64)
    motion = pd.DataFrame(
        {"t_ns": t_ns, "x_m": x, "y_m": y, "yaw_rad": yaw, "v_mps": v, "omega_radps": w}
    )
    return caster.ScenarioRun(scenario=scenario, motion=motion, t_change_ns=int(t_ns[n_lead]))


def test_scenario_table_final_angles_and_settling() -> None:
    runs = [_scenario_motion(s) for s in caster.SCENARIOS]
    table = caster.caster_scenario_table(ROBOT, runs).set_index(["scenario", "caster"])
    turn = table.loc["1a_turn_s0"]
    np.testing.assert_allclose(turn["final_exact_rad"], turn["final_closed_exact_rad"], atol=1e-6)
    np.testing.assert_allclose(turn["final_thesis_rad"], turn["final_closed_thesis_rad"])
    after = table.loc["2d_straight_after_s344"]
    np.testing.assert_allclose(after[["final_exact_rad", "final_thesis_rad"]], 0.0, atol=1e-3)
    # Straight at 0.3 m/s from ~45-84 deg: 90 % of the return takes about 0.3 s (s/e ~ 2.5).
    assert after["t90_exact_s"].between(0.2, 0.4).all()


def _true_casters(t_ns: np.ndarray, psi: np.ndarray) -> TopicData:
    return TopicData(
        topic=topics.TRUE_CASTERS,
        msgtype=topics.JOINT_STATE_TYPE,
        log_time_ns=t_ns,
        stamp_ns=t_ns,
        columns={"position": psi},
        names=topics.SWIVEL_JOINTS,
    )


def test_run_against_closed_form_measurements() -> None:
    """Straight at 0.3 m/s, the casters really starting at up to 1 rad: the estimator cannot
    know that (it never reads the true start), so it starts settled (0) and its RMSE is the
    closed form's own distance from 0; the true angle decays onto the prediction."""
    t = np.arange(0, 3.0, 0.01)
    t_ns = np.round(t * 1e9).astype(np.int64)
    psi0 = np.array([1.0, -1.0, 0.5, -0.5])
    measured = _straight_closed_form(0.3 * t, psi0)
    motion = Motion(
        t_ns=t_ns,
        x_m=0.3 * t,
        y_m=0 * t,
        yaw_rad=0 * t,
        v_mps=np.full_like(t, 0.3),
        omega_radps=0 * t,
    )
    measured_noisy = measured.copy()
    measured_noisy[290, 0] = np.nan  # where psi is flat, so interpolating over it costs nothing
    inputs = AnalysisInputs(robot=ROBOT, true_casters=_true_casters(t_ns, measured_noisy))
    result = caster.run(inputs, motion=motion)
    assert result.skipped is None
    metrics = result.to_metrics()
    assert metrics["psi0"] == "settled"
    angles = result.tables()["angles"]
    for j, wheel in enumerate(CASTERS):
        np.testing.assert_allclose(angles[f"{wheel.label}_exact_rad"], 0.0, atol=1e-9)
        expected = np.sqrt(np.mean(measured[:, j] ** 2))
        assert metrics["rmse_exact_rad"][wheel.label] == pytest.approx(expected, rel=1e-6)
    # after 0.3 m (many trails) the true angle has forgotten its start
    late = 0.3 * t > 0.3
    assert np.abs(measured[late]).max() < 1e-3
    assert any("dropped 1 samples with NaN" in w for w in result.warnings)
    seg = result.tables()["segments"]
    assert len(seg) == len(CASTERS)  # one straight segment, four casters


def test_initial_angles_without_measuring_them() -> None:
    """At rest: the trailing prior 0. Turning on the spot from the first sample: the ODE's
    fixed point, i.e. the exact no-slip rate is zero there (checked on the ODE directly)."""
    psi0, how = caster_models.initial_angles_rad(np.zeros(5), np.zeros(5), GEOMETRY)
    assert how == "rest_prior"
    np.testing.assert_array_equal(psi0, 0.0)
    w = 0.5
    psi0, how = caster_models.initial_angles_rad(np.zeros(5), np.full(5, w), GEOMETRY)
    assert how == "settled"
    for j, (px, py) in enumerate(GEOMETRY.pivots_m):
        # psi_dot = (v_P . n(psi)) / e - omega with v_P = (-w py, w px), n = (-sin, cos)
        c, s_ = np.cos(psi0[j]), np.sin(psi0[j])
        rate = ((-w * py) * -s_ + (w * px) * c) / E - w
        assert rate == pytest.approx(0.0, abs=1e-9)
        # the stable (trailing) fixed point: the contact point lags behind the pivot
        contact = np.array([px, py]) - E * np.array([c, s_])
        vel_contact = np.array([-w * contact[1], w * contact[0]])
        assert vel_contact @ np.array([c, s_]) > 0


def test_run_skips_without_motion_or_joint_states() -> None:
    result = caster.run(AnalysisInputs(robot=ROBOT))
    assert result.skipped is not None and topics.JOINT_STATES in result.skipped


def test_long_motion_is_fast() -> None:
    """Ten minutes at 100 Hz: about 0.25 s on an idle machine, so an hour takes seconds. The
    bound is loose (CI shares cores); plain Python would take minutes."""
    import time

    n = 60_000
    t = np.arange(n) / 100.0
    v = 0.5 + 0.3 * np.sin(t / 7)
    w = 0.4 * np.sin(t / 3)
    caster_models.integrate_exact(t[:10], v[:10], w[:10], GEOMETRY)  # compile (cached)
    start = time.perf_counter()
    caster_models.integrate_exact(t, v, w, GEOMETRY)
    assert time.perf_counter() - start < 10.0


@pytest.fixture(scope="module")
def sim_inputs(tmp_path_factory: pytest.TempPathFactory) -> AnalysisInputs:
    from amr_tool.datasets.mcap import read_log
    from amr_tool.estimators.inputs import inputs_from_log
    from amr_tool.sim import scenarios
    from amr_tool.sim.run import simulate

    path = tmp_path_factory.mktemp("caster") / "turn.mcap"
    simulate(
        scenarios.caster_turn(0.344, straight_after=True),
        ROBOT,
        None,
        duration_s=10.0,
        seed=3,
        out_path=path,
    )
    return inputs_from_log(read_log(path), None, topics.TopicMap())


def _true_motion(inputs: AnalysisInputs) -> Motion:
    odom = inputs.true_odom
    assert odom is not None
    return Motion(
        t_ns=odom.stamp_ns,
        x_m=odom.column("pose.pose.position.x"),
        y_m=odom.column("pose.pose.position.y"),
        yaw_rad=0.0 * odom.column("pose.pose.position.x"),
        v_mps=odom.column("twist.twist.linear.x"),
        omega_radps=odom.column("twist.twist.angular.z"),
    )


@pytest.mark.sim
@pytest.mark.slow
def test_simulator_swivel_angles(sim_inputs: AnalysisInputs) -> None:
    """Turn about the left drive wheel, then straight: the exact model tracks pybullet."""
    result = caster.run(sim_inputs, motion=_true_motion(sim_inputs))
    assert result.to_metrics()["rmse_exact_all_rad"] < np.deg2rad(5.0)
    assert result.to_metrics()["rmse_exact_all_rad"] < result.to_metrics()["rmse_thesis_all_rad"]


def test_motion_from_joint_states_turns_left_when_the_right_wheel_is_faster() -> None:
    """Positive yaw when the right wheel turns faster; omega = r (w_R - w_L) / track
    (docs/PHYSICS_NOTES.md, "Conventions")."""
    t_ns = np.arange(100, dtype=np.int64) * 10_000_000
    wheel = np.column_stack([np.full(100, 6.0), np.full(100, 4.0)])  # right, left (rad/s)
    js = TopicData(
        topic=topics.JOINT_STATES,
        msgtype=topics.JOINT_STATE_TYPE,
        log_time_ns=t_ns,
        stamp_ns=t_ns,
        columns={"velocity": wheel},
        names=topics.DRIVE_JOINTS,
    )
    motion = caster.motion_from_joint_states(js, ROBOT)
    g = ROBOT.geometry
    np.testing.assert_allclose(motion.v_mps, 5.0 * g.drive_wheel_radius_m)
    np.testing.assert_allclose(motion.omega_radps, 2.0 * g.drive_wheel_radius_m / g.track_m)
    assert motion.y_m[-1] > 0  # drifting left
    assert motion.warnings == ()


# The thesis's per-segment formulas, written as the equations read: the reference for
# `caster_thesis.predict_thesis`, which evaluates the same operations over whole logs.


def _straight_return_rad(
    distance_m: np.ndarray, psi_start_rad: float | np.ndarray, trail_m: float
) -> np.ndarray:
    """Eq. 3.31 (exact for straight motion): tan(psi/2) = tan(psi_start/2) exp(-s/e).

    `distance_m` is signed (negative while reversing, when the caster swings towards pi).
    Written with atan2 so that psi_start = pi is handled.
    """
    k = np.clip(np.asarray(distance_m, dtype=float) / (2.0 * trail_m), -300.0, 300.0)
    half = 0.5 * np.asarray(psi_start_rad, dtype=float)
    return np.asarray(2.0 * np.arctan2(np.sin(half) * np.exp(-k), np.cos(half) * np.exp(k)))


def _turn_transition_thesis_rad(
    yaw_turned_rad: np.ndarray,
    v_mps: float,
    omega_radps: float,
    pivot_m: np.ndarray,
    trail_m: float,
    psi_init_rad: float,
) -> np.ndarray:
    """Eq. 3.26, generalised to a turn starting at psi_init, ending at the eq. 3.23 angle.

    e (sin psi - sin psi_init) = |l| (sin(gamma + phi) - sin gamma): the lateral displacement of
    the pivot turning about the ICR by phi (gamma: angle of ICR -> pivot from the x axis; the
    thesis's alpha_i - phi with its sign conventions). Final angles beyond 90 deg (the inner
    casters when spinning in place) cannot be reached through sin psi, which turns back at 90 deg;
    there sin psi is continued monotonically (2 - sin psi), so psi passes 90 deg and goes on. psi
    holds the final angle from the first sample that reaches it, and from the start when the
    turn moves it away from the final angle (a case the thesis, starting at neutral, omits).
    """
    phi = np.asarray(yaw_turned_rad, dtype=float)
    psi_f = float(caster_models.final_angle_thesis_rad(v_mps, omega_radps, pivot_m))
    icr_y = v_mps / omega_radps if omega_radps != 0 else np.inf
    dx, dy = float(pivot_m[0]), float(pivot_m[1] - icr_y)
    dist, gamma = np.hypot(dx, dy), np.arctan2(dy, dx)
    s0 = float(caster_models.unfolded_sin(psi_init_rad))
    arg = s0 + dist / trail_m * (np.sin(gamma + phi) - np.sin(gamma))
    span = float(caster_models.unfolded_sin(psi_f)) - s0
    # Where the turn starts to move it: towards the final angle, or away (the caster is already
    # past it, e.g. after a small change of turning radius); away, the final angle holds at once.
    towards = dist / trail_m * np.cos(gamma) * np.sign(omega_radps) * span > 0
    if abs(span) < 1e-12 or not towards:
        return np.full(phi.shape, psi_f)
    reached = np.maximum.accumulate((arg - s0) / span >= 1.0) if phi.size else phi > 0
    return np.asarray(np.where(reached, psi_f, caster_models.unfolded_asin(arg)))


def _thesis_per_segment(
    t: np.ndarray, v: np.ndarray, w: np.ndarray, psi0: np.ndarray, seg: caster_thesis.Segments
) -> np.ndarray:
    """The thesis model segment by segment and caster by caster, from the per-segment
    formulas (eqs. 3.31 and 3.26 to 3.23); an empty segment passes the angle on."""
    distance = caster_thesis.cumulative_trapezoid(t, v)
    yaw = caster_thesis.cumulative_trapezoid(t, w)
    out = np.full((t.size, 4), np.nan)
    psi = psi0.copy()
    for a, b, kind, v_seg, w_seg in zip(
        seg.start, seg.stop, seg.kind, seg.v_mps, seg.omega_radps, strict=True
    ):
        if b <= a:
            continue
        for j in range(4):
            if kind is caster_thesis.SegmentKind.STOP:
                out[a:b, j] = psi[j]
            elif kind is caster_thesis.SegmentKind.STRAIGHT:
                out[a:b, j] = _straight_return_rad(distance[a:b] - distance[a], psi[j], E)
            else:
                out[a:b, j] = _turn_transition_thesis_rad(
                    yaw[a:b] - yaw[a], v_seg, w_seg, GEOMETRY.pivots_m[j], E, psi[j]
                )
        psi = out[b - 1].copy()
    return wrap_rad(out)


# straight forward, reverse, turns left and right about several radii, spins, stops
_MANOEUVRES = [(0.4, 0.0), (-0.3, 0.0), (0.2, 0.5), (-0.1, -0.4), (0.0, 0.8), (0.0, -0.6)]
_MANOEUVRES += [(0.5, 0.1), (0.0, 0.0), (0.3, -1.0)]


@pytest.mark.parametrize("seed", range(6))
def test_whole_log_thesis_pass_equals_the_per_segment_formulas(seed: int) -> None:
    """The vectorised chain in `predict_thesis` gives the same bits as eqs. 3.23/3.26/3.31
    applied segment by segment, on random segment tables with empty segments and every kind of
    change (straight, turn, reverse, spin, stop), starting from random angles."""
    rng = np.random.default_rng(seed)
    n = 3000
    t = np.cumsum(rng.uniform(0.004, 0.012, n))
    plan = rng.integers(0, len(_MANOEUVRES), 40)
    piece = np.sort(rng.integers(0, n, 39))
    which = plan[np.searchsorted(piece, np.arange(n), side="right")]
    v = np.array([_MANOEUVRES[i][0] for i in which]) + rng.normal(0, 0.01, n)
    w = np.array([_MANOEUVRES[i][1] for i in which]) + rng.normal(0, 0.01, n)
    psi0 = rng.uniform(-np.pi, np.pi, 4)
    # the segments of the motion, and a random table: random cuts (some repeated: empty
    # segments, also first and last), random kinds and means
    cuts = np.sort(np.concatenate([[0, 0], rng.integers(0, n, 60), [n, n]]))
    kinds = tuple(list(caster_thesis.SegmentKind)[i] for i in rng.integers(0, 3, cuts.size - 1))
    tables = [
        caster_thesis.segment_motion(v, w),
        caster_thesis.Segments(
            start=cuts[:-1],
            stop=cuts[1:],
            kind=kinds,
            v_mps=rng.uniform(-0.5, 0.5, cuts.size - 1),
            omega_radps=rng.choice([0.05, 0.3, -0.7, 1.2], cuts.size - 1),
        ),
    ]
    for seg in tables:
        assert any(k is caster_thesis.SegmentKind.TURN for k in seg.kind)
        expected = _thesis_per_segment(t, v, w, psi0, seg)
        got = caster_thesis.predict_thesis(t, v, w, GEOMETRY, psi0, segments=seg)
        np.testing.assert_array_equal(got, expected)


def test_segment_means_are_numpys_means() -> None:
    """Segment means come from a compiled pass of numpy's pairwise summation: the same bits as
    x[a:b].mean() for short and long segments (the 8-wide blocks, the 128 split, the rest)."""
    rng = np.random.default_rng(4)
    x = rng.normal(size=200_000) * 10.0 ** rng.uniform(-6, 6, 200_000)
    cuts = np.unique(np.concatenate([[0, 10, 11, 12], rng.integers(13, 140_000, 3000)]))
    cuts = np.concatenate([cuts, [140_000, x.size]])
    starts, stops = cuts[:-1], cuts[1:]
    expected = np.array([x[a:b].mean() for a, b in zip(starts, stops, strict=True)])
    assert (stops - starts).max() >= 60_000 and (stops - starts).min() == 1
    np.testing.assert_array_equal(caster_thesis._segment_means(x, starts, stops), expected)

"""Caster swivel-angle models against closed forms, the printed equations, the simulator."""

from __future__ import annotations

import numpy as np
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.robot import CASTERS, thesis_robot
from amr_tool.estimators import caster
from amr_tool.estimators.base import AnalysisInputs, Motion

ROBOT = thesis_robot()
GEOMETRY = caster.CasterGeometry.from_robot(ROBOT)
E = GEOMETRY.trail_m


def _straight_closed_form(s_m: np.ndarray, psi0: np.ndarray) -> np.ndarray:
    """tan(psi/2) = tan(psi0/2) exp(-s/e) (NOTES.md), written directly."""
    return 2.0 * np.arctan(np.tan(psi0[None, :] / 2.0) * np.exp(-s_m[:, None] / E))


@pytest.mark.parametrize("rate_hz", [50.0, 100.0, 400.0])
def test_ode_matches_the_straight_closed_form(rate_hz: float) -> None:
    t = np.arange(0, 4.0, 1 / rate_hz)
    v = np.full_like(t, 0.6)
    psi0 = np.array([1.0, -2.0, 2.9, -0.3])
    psi = caster.integrate_exact(t, v, np.zeros_like(t), GEOMETRY, psi0)
    np.testing.assert_allclose(psi, _straight_closed_form(0.6 * t, psi0), atol=1e-6)


def test_ode_reversing_flips_towards_pi() -> None:
    t = np.arange(0, 2.0, 0.01)
    psi0 = np.array([0.05, -0.05, 0.05, -0.05])
    psi = caster.integrate_exact(t, np.full_like(t, -0.3), np.zeros_like(t), GEOMETRY, psi0)
    closed = _straight_closed_form(-0.3 * t, psi0)
    np.testing.assert_allclose(caster.wrap_rad(psi - closed), 0.0, atol=1e-6)
    assert np.all(np.abs(caster.wrap_rad(psi[-1])) > np.pi - 1e-3)


@pytest.mark.parametrize("icr_m", [0.0, 0.344, 1.5, -0.8])
def test_ode_steady_turn_rolls_perpendicular_to_icr_contact_line(icr_m: float) -> None:
    w = 0.5
    t = np.arange(0, 20.0, 0.01)
    psi = caster.integrate_exact(t, np.full_like(t, w * icr_m), np.full_like(t, w), GEOMETRY)
    final = caster.wrap_rad(psi[-1])
    # Independent check of the fixed point: contact point C = P - e u, (C - ICR) . u = 0.
    u = np.column_stack([np.cos(final), np.sin(final)])
    contact = GEOMETRY.pivots_m - E * u
    radial = contact - np.array([0.0, icr_m])
    np.testing.assert_allclose(np.sum(radial * u, axis=1), 0.0, atol=1e-6)
    closed = [caster.final_angle_exact_rad(w * icr_m, w, p, E) for p in GEOMETRY.pivots_m]
    np.testing.assert_allclose(caster.wrap_rad(final - np.array(closed)), 0.0, atol=1e-6)


def test_eq_3_23_is_perpendicular_to_icr_pivot_line_and_differs_by_2_to_3_5_deg() -> None:
    """NOTES.md: 3.23 uses the pivot, not the contact point: 2-3.5 deg off for s = 0 and 344 mm."""
    g = ROBOT.geometry
    h1, f = g.front_caster_ahead_m, g.caster_lateral_m
    found = []
    for s in (0.0, 0.344):
        w = 0.5
        thesis = np.array([caster.final_angle_thesis_rad(w * s, w, p) for p in GEOMETRY.pivots_m])
        exact = np.array([caster.final_angle_exact_rad(w * s, w, p, E) for p in GEOMETRY.pivots_m])
        # Eqs. 3.23 and 3.25 as printed for the front casters, phi = 0: pi/2 - atan((s +- f)/h1).
        np.testing.assert_allclose(thesis[0], np.pi / 2 - np.arctan((s + f) / h1), atol=1e-12)
        np.testing.assert_allclose(thesis[1], np.pi / 2 - np.arctan((s - f) / h1), atol=1e-12)
        found.append(np.rad2deg(caster.wrap_rad(thesis - exact)))
    diff = np.concatenate(found)
    # Measured: s = 0: 2.87 (front), 3.17 (rear); s = 344 mm: 2.25, 3.06, 2.38, 3.42 deg.
    assert np.all((diff > 2.2) & (diff < 3.5)), diff
    np.testing.assert_allclose(found[0], [2.871, 2.871, 3.169, 3.169], atol=1e-3)


def test_eq_3_26_transition_as_printed_for_small_turns() -> None:
    """sin psi = (|l|/e)(sin alpha - sin(alpha - phi)) for the front-right caster, s = 0.

    The print has (sin(alpha - phi) - sin alpha): its psi is positive clockwise for this caster.
    """
    g = ROBOT.geometry
    h1, f = g.front_caster_ahead_m, g.caster_lateral_m
    alpha = np.arctan(f / h1)
    length = np.hypot(h1, f)
    phi = np.linspace(0, 0.04, 9)
    psi = caster.turn_transition_thesis_rad(phi, 0.0, 0.5, GEOMETRY.pivots_m[0], E, 0.0)
    expected = np.arcsin(length / E * (np.sin(alpha) - np.sin(alpha - phi)))
    np.testing.assert_allclose(psi, expected, atol=1e-12)
    held = caster.turn_transition_thesis_rad(
        np.array([0.1, 0.5]), 0.0, 0.5, GEOMETRY.pivots_m[0], E, 0.0
    )
    np.testing.assert_allclose(held, np.pi / 2 - alpha)


def test_thesis_model_reaches_angles_beyond_90_deg() -> None:
    """Spinning on the spot, the inner casters end at about 112 deg: 3.26 continued past 90."""
    phi = np.linspace(0, 0.3, 301)
    out = caster.turn_transition_thesis_rad(phi, 0.0, 0.5, GEOMETRY.pivots_m[1], E, 0.0)
    assert np.all(np.diff(out) >= -1e-12)
    assert out[-1] == pytest.approx(
        float(caster.final_angle_thesis_rad(0.0, 0.5, GEOMETRY.pivots_m[1]))
    )
    assert np.rad2deg(out[-1]) > 110


def test_thesis_straight_stage_equals_the_ode() -> None:
    t = np.arange(0, 3.0, 0.01)
    v = np.full_like(t, 0.3)
    psi0 = np.array([0.8, -1.1, 2.0, -2.5])
    thesis = caster.predict_thesis(t, v, np.zeros_like(t), GEOMETRY, psi0)
    exact = caster.integrate_exact(t, v, np.zeros_like(t), GEOMETRY, psi0)
    np.testing.assert_allclose(caster.wrap_rad(thesis - exact), 0.0, atol=1e-6)


def test_segments_follow_manoeuvres() -> None:
    rate = 100
    plan = [(0.4, 0.0), (0.0, 0.0), (0.172, 0.5), (0.0, 0.5), (0.0, -0.5), (-0.3, 0.0)]
    v = np.concatenate([np.full(2 * rate, p[0]) for p in plan])
    w = np.concatenate([np.full(2 * rate, p[1]) for p in plan])
    seg = caster.segment_motion(v, w)
    assert [str(k) for k in seg.kind] == ["straight", "stop", "turn", "turn", "turn", "straight"]
    np.testing.assert_array_equal(seg.start, np.arange(6) * 2 * rate)
    np.testing.assert_allclose(seg.icr_m[2:5], [0.344, 0.0, 0.0])


def test_rmse_uses_wrapped_differences() -> None:
    a = np.array([np.pi - 0.01, -np.pi + 0.02])
    b = np.array([-np.pi + 0.01, np.pi - 0.02])
    assert caster.rmse_rad(a, b) == pytest.approx(np.sqrt((0.02**2 + 0.04**2) / 2))


def test_scenario_table_final_angles_and_settling() -> None:
    runs = [caster.scenario_motion(s) for s in caster.SCENARIOS]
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
    """Straight at 0.3 m/s from 1 rad: measured = closed form; both models track it."""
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
    assert max(result.to_metrics()["rmse_exact_rad"].values()) < 1e-6
    assert max(result.to_metrics()["rmse_thesis_rad"].values()) < 1e-6
    assert any("dropped 1 samples with NaN" in w for w in result.warnings)
    seg = result.tables()["segments"]
    assert len(seg) == len(CASTERS)  # one straight segment, four casters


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
    caster.integrate_exact(t[:10], v[:10], w[:10], GEOMETRY)  # compile (cached)
    start = time.perf_counter()
    caster.integrate_exact(t, v, w, GEOMETRY)
    assert time.perf_counter() - start < 10.0


@pytest.fixture(scope="module")
def sim_inputs(tmp_path_factory: pytest.TempPathFactory) -> AnalysisInputs:
    from amr_tool.datasets.mcap_log import read_log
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
    """NOTES.md: positive yaw when the right wheel turns faster; omega = r (w_R - w_L) / track."""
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


def _thesis_per_segment(
    t: np.ndarray, v: np.ndarray, w: np.ndarray, psi0: np.ndarray, seg: caster.Segments
) -> np.ndarray:
    """The thesis model segment by segment and caster by caster, from the module's per-segment
    formulas (eqs. 3.31 and 3.26 to 3.23); an empty segment passes the angle on."""
    distance = caster._cumulative(t, v)
    yaw = caster._cumulative(t, w)
    out = np.full((t.size, 4), np.nan)
    psi = psi0.copy()
    for a, b, kind, v_seg, w_seg in zip(
        seg.start, seg.stop, seg.kind, seg.v_mps, seg.omega_radps, strict=True
    ):
        if b <= a:
            continue
        for j in range(4):
            if kind is caster.SegmentKind.STOP:
                out[a:b, j] = psi[j]
            elif kind is caster.SegmentKind.STRAIGHT:
                out[a:b, j] = caster.straight_return_rad(distance[a:b] - distance[a], psi[j], E)
            else:
                out[a:b, j] = caster.turn_transition_thesis_rad(
                    yaw[a:b] - yaw[a], v_seg, w_seg, GEOMETRY.pivots_m[j], E, psi[j]
                )
        psi = out[b - 1].copy()
    return caster.wrap_rad(out)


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
    kinds = tuple(list(caster.SegmentKind)[i] for i in rng.integers(0, 3, cuts.size - 1))
    tables = [
        caster.segment_motion(v, w),
        caster.Segments(
            start=cuts[:-1],
            stop=cuts[1:],
            kind=kinds,
            v_mps=rng.uniform(-0.5, 0.5, cuts.size - 1),
            omega_radps=rng.choice([0.05, 0.3, -0.7, 1.2], cuts.size - 1),
        ),
    ]
    for seg in tables:
        assert any(k is caster.SegmentKind.TURN for k in seg.kind)
        expected = _thesis_per_segment(t, v, w, psi0, seg)
        got = caster.predict_thesis(t, v, w, GEOMETRY, psi0, segments=seg)
        np.testing.assert_array_equal(got, expected)


def test_wrap_rad_of_long_arrays_is_numpys_mod_formula() -> None:
    """Long arrays go through a compiled loop; it must give np.mod's bits, signed zeros and
    non-finite values included, and land in [-pi, pi)."""
    rng = np.random.default_rng(3)
    special = [np.nan, np.inf, -np.inf, 0.0, -0.0, np.pi, -np.pi, 3 * np.pi, 1e300, -5e-324]
    x = np.concatenate([rng.normal(0.0, 20.0, 100_000), special]).reshape(-1, 2)
    got = caster.wrap_rad(x)
    with np.errstate(invalid="ignore"):
        expected = np.mod(x + np.pi, 2.0 * np.pi) - np.pi
    assert got.shape == x.shape
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(np.signbit(got), np.signbit(expected))
    finite = np.isfinite(got)
    assert np.all((got[finite] >= -np.pi) & (got[finite] < np.pi))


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
    np.testing.assert_array_equal(caster._segment_means(x, starts, stops), expected)

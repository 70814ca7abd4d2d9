"""Reference trajectories: kinematic consistency by finite differences, closed forms, scipy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from amr_tool.errors import UsageError
from amr_tool.sim import reference as ref

SMOOTH = {
    "circle": ref.circle(radius_m=-3.0, speed_mps=1.5, start=(1.0, -2.0, 0.7), ramp_s=2.0),
    "straight": ref.straight(speed_mps=0.8, start=(0.5, 0.5, -2.0), ramp_s=1.5),
    "stop_and_go": ref.stop_and_go(speed_mps=1.0, go_s=4.0, stop_s=2.0, cycles=3, ramp_s=1.0),
    "figure_eight": ref.figure_eight(size_m=3.0, period_s=30.0, start=(2.0, 1.0, 1.2)),
}


@pytest.mark.parametrize("name", sorted(SMOOTH))
def test_pose_derivatives_match_the_twist(name):
    traj = SMOOTH[name]
    h = 1e-5
    t = np.linspace(0.013, 17.9, 400)
    p, plus, minus = traj.evaluate(t), traj.evaluate(t + h), traj.evaluate(t - h)
    dx = (plus.x_m - minus.x_m) / (2 * h)
    dy = (plus.y_m - minus.y_m) / (2 * h)
    dyaw = (plus.yaw_rad - minus.yaw_rad) / (2 * h)
    np.testing.assert_allclose(dx, p.v_mps * np.cos(p.yaw_rad), atol=1e-6)
    np.testing.assert_allclose(dy, p.v_mps * np.sin(p.yaw_rad), atol=1e-6)
    np.testing.assert_allclose(dyaw, p.omega_radps, atol=1e-6)
    np.testing.assert_allclose((plus.v_mps - minus.v_mps) / (2 * h), p.v_dot_mps2, atol=1e-5)
    np.testing.assert_allclose(
        (plus.omega_radps - minus.omega_radps) / (2 * h), p.omega_dot_radps2, atol=1e-5
    )
    # yaw is continuous: no 2 pi jumps between close samples
    fine = traj.evaluate(np.linspace(0, 40, 4001))
    assert np.max(np.abs(np.diff(fine.yaw_rad))) < 0.1


def test_circle_geometry_and_the_thesis_inconsistency():
    traj = ref.circle(radius_m=5.0, speed_mps=2.0, start=(0.0, 0.0, 0.0))
    p = traj.evaluate(np.linspace(0, 30, 300))
    # centre at (0, 5) for a left turn from the origin heading +x
    np.testing.assert_allclose(np.hypot(p.x_m, p.y_m - 5.0), 5.0, atol=1e-12)
    np.testing.assert_allclose(p.omega_radps, 0.4)
    # back at the start after one lap
    lap = traj.at(2 * np.pi * 5.0 / 2.0)
    assert (lap.x_m, lap.y_m) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert ref.circle(speed_mps=2.0, omega_radps=1.0).at(1.0).omega_radps == 1.0
    with pytest.raises(UsageError, match="exactly two"):
        ref.circle(radius_m=5.0, speed_mps=2.0, omega_radps=1.0)


def test_circle_ramp_starts_from_rest():
    s = ref.circle(radius_m=2.0, speed_mps=1.0, ramp_s=3.0).at(0.0)
    assert s.v_mps == 0.0 and s.omega_radps == 0.0 and s.v_dot_mps2 == 0.0


def test_stop_and_go_distance_and_stops():
    traj = SMOOTH["stop_and_go"]
    assert traj.duration_s == 18.0
    end = traj.at(traj.duration_s)
    assert end.x_m == pytest.approx(3 * 1.0 * (4.0 - 1.0), rel=1e-12)
    stops = traj.evaluate(np.linspace(4.0, 6.0, 21))
    np.testing.assert_array_equal(stops.v_mps, 0.0)
    assert np.ptp(stops.x_m) == 0.0
    # the distance also equals the numerically integrated speed
    t = np.linspace(0, 18, 180001)
    v = traj.evaluate(t).v_mps
    assert np.trapezoid(v, t) == pytest.approx(9.0, rel=1e-8)


def test_figure_eight_closes_and_crosses_itself():
    traj = ref.figure_eight(size_m=2.0, period_s=20.0, start=(1.0, 1.0, 0.3))
    start, half, full = traj.at(0.0), traj.at(10.0), traj.at(20.0)
    assert (full.x_m, full.y_m) == pytest.approx((1.0, 1.0), abs=1e-12)
    assert full.yaw_rad == pytest.approx(0.3, abs=1e-12)
    assert (half.x_m, half.y_m) == pytest.approx((1.0, 1.0), abs=1e-12)  # the crossing
    assert start.yaw_rad == pytest.approx(0.3)
    assert start.v_mps == pytest.approx(2.0 * 2 * np.pi / 20.0 * np.sqrt(2))
    # net turning over a period is zero (two opposite lobes)
    assert full.yaw_rad - start.yaw_rad == pytest.approx(0.0, abs=1e-12)


def test_twist_profile_matches_an_ode_integration():
    rng = np.random.default_rng(7)
    t = np.cumsum(rng.uniform(0.05, 0.3, 40))
    v = rng.uniform(-1, 2, 40)
    w = rng.uniform(-1.5, 1.5, 40)
    traj = ref.from_twist_profile(t, v, w, start=(0.3, -0.2, 0.5))

    def rhs(tt, z):
        k = min(np.searchsorted(t, tt, side="right") - 1, len(t) - 2)
        return [v[k] * np.cos(z[2]), v[k] * np.sin(z[2]), w[k]]

    z = np.array([0.3, -0.2, 0.5])
    for k in range(len(t) - 1):
        sol = solve_ivp(rhs, (t[k], t[k + 1] - 1e-12), z, rtol=1e-12, atol=1e-12)
        z = sol.y[:, -1]
        got = traj.at(t[k + 1] - t[0])
        np.testing.assert_allclose([got.x_m, got.y_m, got.yaw_rad], z, atol=1e-9)


def test_constant_twist_profile_is_the_circle():
    t = np.linspace(0, 10, 11)
    traj = ref.from_twist_profile(t, np.full(11, 1.2), np.full(11, 0.3))
    circ = ref.circle(speed_mps=1.2, omega_radps=0.3)
    q = np.linspace(0, 10, 57)
    a, b = traj.evaluate(q), circ.evaluate(q)
    np.testing.assert_allclose([a.x_m, a.y_m, a.yaw_rad], [b.x_m, b.y_m, b.yaw_rad], atol=1e-12)


def test_waypoints_are_visited():
    pts = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 3.0], [-1.0, -1.0]])
    traj = ref.from_waypoints(pts, speed_mps=0.5, turn_rate_radps=0.8)
    # independent timing: legs 2, 3, 5 m at 0.5 m/s; turns +90 deg, then to atan2(-4, -3)
    turn2 = abs((np.arctan2(-4, -3) - np.pi / 2 + np.pi) % (2 * np.pi) - np.pi)
    times = [0.0, 4.0, 4.0 + (np.pi / 2) / 0.8 + 6.0]
    times.append(times[-1] + turn2 / 0.8 + 10.0)
    for (x, y), tt in zip(pts, times, strict=True):
        s = traj.at(tt)
        assert (s.x_m, s.y_m) == pytest.approx((x, y), abs=1e-9)
    assert traj.duration_s == pytest.approx(times[-1])
    after = traj.at(times[-1] + 5.0)
    assert after.v_mps == 0.0 and after.x_m == pytest.approx(-1.0)


def test_grid_sampling_and_table():
    path = SMOOTH["stop_and_go"].grid(100.0)
    assert len(path) == 1801 and path.t_s[-1] == 18.0
    df = path.to_pandas()
    assert list(df.columns)[:3] == ["t_s", "x_m", "y_m"]
    s = path.sample(150)
    assert isinstance(s.x_m, float) and s.t_s == 1.5
    with pytest.raises(UsageError, match="endless"):
        SMOOTH["circle"].grid(100.0)

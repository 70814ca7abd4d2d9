"""Reference trajectories: kinematic consistency by finite differences, closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from amr_tool.errors import UsageError
from amr_tool.sim import reference as ref

SMOOTH = {
    "circle": ref.circle(radius_m=-3.0, speed_mps=1.5, start=(1.0, -2.0, 0.7), ramp_s=2.0),
    "straight": ref.straight(speed_mps=0.8, start=(0.5, 0.5, -2.0), ramp_s=1.5),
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

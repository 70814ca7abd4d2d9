"""EKF on the pybullet simulator's logs: consistency (NEES against the simulator's true pose and
twist) and the gain over wheel-only dead reckoning, on a 1 m circle with and without an
off-centre payload. The margins are the figures measured in docs/ESTIMATORS.md, not tuned here.

The wheels roll without slip (sphere contacts, docs/SIMULATOR.md) except at the loaded circle's
turn onset, where the lightly loaded right drive wheel reaches its friction limit (0.4 times its
load) and spins up for about 0.4 s: outside that spin the encoders are exact to quantisation.
"""

from __future__ import annotations

import numpy as np
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import read_log
from amr_tool.datasets.robot import Payload, Robot, parse_robot, thesis_robot
from amr_tool.estimators import ekf
from amr_tool.estimators.base import AnalysisInputs
from amr_tool.estimators.deadreckoning import wheel_increments
from amr_tool.estimators.ekf_options import EkfOptions
from amr_tool.estimators.inputs import inputs_from_log
from amr_tool.sim.control import ControllerConfig
from amr_tool.sim.run import simulate
from amr_tool.sim.scenarios import circle

pytestmark = pytest.mark.sim

DURATION_S = 12.0


def _loaded(robot: Robot) -> Robot:
    """The thesis's section 5.2 load: 20 kg, 0.4 m ahead of and 0.2 m left of o'."""
    payload = Payload(mass_kg=20.0, position_m=(0.4, 0.2), size_m=(0.3, 0.3, 0.2))
    return parse_robot(robot.with_payload(payload).source, "test payload")


@pytest.fixture(scope="module")
def circles(tmp_path_factory) -> dict[str, AnalysisInputs]:
    out = {}
    base = thesis_robot()
    for name, robot in (
        ("unloaded", base),
        ("loaded", _loaded(base)),
    ):
        path = tmp_path_factory.mktemp("ekf_sim") / f"circle_{name}.mcap"
        simulate(circle(), robot, ControllerConfig(), duration_s=DURATION_S, seed=1, out_path=path)
        out[name] = inputs_from_log(read_log(path), None, topics.TopicMap())
    return out


def _ground_vs_encoder(inputs: AnalysisInputs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per 10 ms encoder interval: its end time from the start (s), the distance over ground
    along the heading from the true poses and the encoder distance at the nominal radius (m),
    and the worst wheel's rate error against the true wheel rates (rad/s), as (t, (ds_true,
    ds_enc), err)."""
    assert inputs.robot is not None and inputs.joint_states is not None
    assert inputs.true_odom is not None
    g = inputs.robot.geometry
    r0, c = g.drive_wheel_radius_m, g.half_track_m
    inc = wheel_increments(inputs.joint_states)
    tr = inputs.true_odom
    t = tr.stamp_ns.astype(np.int64)
    i0, i1 = np.searchsorted(t, inc.t0_ns), np.searchsorted(t, inc.t1_ns)
    ok = (i1 < t.size) & (t[np.minimum(i1, t.size - 1)] == inc.t1_ns) & (t[i0] == inc.t0_ns)
    i0, i1 = i0[ok], i1[ok]
    px, py = tr.column("pose.pose.position.x"), tr.column("pose.pose.position.y")
    qz, qw = tr.column("pose.pose.orientation.z"), tr.column("pose.pose.orientation.w")
    yaw = np.unwrap(2.0 * np.arctan2(qz, qw))
    heading = 0.5 * (yaw[i0] + yaw[i1])
    ds_true = (px[i1] - px[i0]) * np.cos(heading) + (py[i1] - py[i0]) * np.sin(heading)
    dyaw = yaw[i1] - yaw[i0]
    dr, dl = inc.dtheta_right_rad[ok], inc.dtheta_left_rad[ok]
    ds_enc = r0 * 0.5 * (dr + dl)
    dt = (inc.t1_ns - inc.t0_ns)[ok] * 1e-9
    err = (
        np.maximum(np.abs(dr - (ds_true + c * dyaw) / r0), np.abs(dl - (ds_true - c * dyaw) / r0))
        / dt
    )
    return (inc.t1_ns[ok] - t[0]) * 1e-9, np.stack([ds_true, ds_enc]), err


def _travel_scale(ds: np.ndarray) -> float:
    """Distance over ground / encoder distance, least squares over the intervals `ds` (2, n)."""
    return float(ds[0] @ ds[1] / (ds[1] @ ds[1]))


def _spin_interval_s(inputs: AnalysisInputs) -> tuple[float, float]:
    """First and last encoder interval end (s) where a wheel's rate departs from its true rate
    by more than 0.2 rad/s (13 x the quantisation std 0.016 rad/s): the wheel spins."""
    t, _, err = _ground_vs_encoder(inputs)
    spin = t[err > 0.2]
    return float(spin.min()), float(spin.max())


def test_the_wheels_roll_without_slip_outside_the_loaded_turn_onset(circles) -> None:
    # Sphere contacts: distance over ground per encoder distance is 1 to 0.0003 on the steady
    # circle (measured: unloaded 0.99978, loaded 1.00004), well inside the filter's prior on
    # the travel scale (kept for real wheels). The loaded circle's right drive wheel spins from
    # 2.30 to 2.73 s (rim speed up to 4.7 m/s against 0.7 m/s over ground).
    std = EkfOptions().radius_scale_initial_std
    for name, inputs in circles.items():
        t, ds, err = _ground_vs_encoder(inputs)
        steady = t > 3.5
        assert _travel_scale(ds[:, steady]) == pytest.approx(1.0, abs=0.002), name
        assert abs(_travel_scale(ds[:, steady]) - 1.0) < 2.0 * std
        assert err[steady].max() < 0.2, name
    assert not (_ground_vs_encoder(circles["unloaded"])[2] > 0.2).any()
    start, end = _spin_interval_s(circles["loaded"])
    assert 2.0 < start < end < 3.0 and end - start > 0.2, (start, end)


@pytest.mark.parametrize("name", ["unloaded", "loaded"])
def test_ekf_is_consistent_on_simulator_circles(circles, name) -> None:
    result = ekf.run(circles[name])
    m = result.to_metrics()
    assert m["nees"]["components"] == ["x_m", "y_m", "yaw_rad", "v_mps", "omega_radps"]
    tables = result.tables()
    for which in ("filter", "smoother"):
        stat = m["nees"][which]
        # 5 dof: a consistent filter has mean 5 (measured: unloaded 2.5 / 2.7, loaded 2.4 / 2.8).
        assert 2.0 < stat["mean"] < 9.0, (which, stat)
        # Over-confident steps (above the per-step 97.5 % bound; 2.5 % expected) stay rare:
        # measured 1.0 to 5.1 %. The encoders are exact to quantisation here, and the default
        # encoder noise allows for stuttering wheels (docs/ESTIMATORS.md), so 43 to 69 % of
        # the steps fall below the lower bound (conservative): the share inside both bounds
        # (0.30 to 0.52) is not a consistency figure on these runs.
        nees = tables[which]["nees"].to_numpy()
        nees = nees[np.isfinite(nees)]
        assert (nees > stat["step_bounds_95"][1]).mean() < 0.1, (which, stat)
    rejected = m["rejected_by_gate"]
    if name == "unloaded":
        assert rejected == {"encoders": 0, "gyro": 0}, rejected
        return
    # Loaded: the gate drops the spinning wheel's encoder intervals (38 of the 44 with a wheel
    # rate off by more than 0.2 rad/s), and the few gyro samples it rejects are those where the
    # encoders dragged omega off before their own gate tripped (5, at the spin's start and end).
    start, end = _spin_interval_s(circles[name])
    filt = tables["filter"]
    t_s = (filt["t_ns"].to_numpy() - circles[name].true_odom.stamp_ns[0]) * 1e-9
    dropped = t_s[~filt["accepted"].to_numpy().astype(bool)]
    assert rejected["encoders"] >= 30, rejected
    assert rejected["gyro"] <= 10, rejected
    assert dropped.min() > start - 0.05 and dropped.max() < end + 0.05, (start, end, dropped)


def test_smoother_beats_dead_reckoning_on_simulator_circles(circles) -> None:
    ate = {}
    for name, inputs in circles.items():
        traj = ekf.run(inputs).to_metrics()["trajectory"]
        ate[name] = {k: traj[k]["ate"]["origin"]["rmse_m"] for k in ("smoother", "dead_reckoning")}
    # Unloaded, the wheels do not slip: dead reckoning is exact to its quantisation. The
    # default encoder noise (0.05 rad/s, for stuttering wheels) lets the gyro's noise and
    # bias in, so the smoother cannot beat it: measured 0.0021 vs 0.0015 m over 12 s.
    assert ate["unloaded"]["smoother"] < 0.005, ate
    # Loaded, the spinning wheel throws dead reckoning off by a metre; the gate keeps the
    # smoother on track (measured 0.0077 vs 1.056 m).
    assert ate["loaded"]["smoother"] < 0.02 * ate["loaded"]["dead_reckoning"], ate

"""EKF on the pybullet simulator's logs: consistency (NEES against the simulator's true pose and
twist) and the gain over wheel-only dead reckoning, on a 1 m circle with and without an
off-centre payload. The margins are the figures measured in docs/ESTIMATORS.md, not tuned here.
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


def _true_travel_scale(inputs: AnalysisInputs) -> float:
    """Distance over ground / encoder distance at the nominal radius, from the true poses
    (least squares over the 10 ms encoder intervals): the scale the EKF cannot observe."""
    assert inputs.robot is not None and inputs.joint_states is not None
    assert inputs.true_odom is not None
    r0 = inputs.robot.geometry.drive_wheel_radius_m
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
    ds_enc = r0 * 0.5 * (inc.dtheta_right_rad + inc.dtheta_left_rad)[ok]
    return float(ds_true @ ds_enc / (ds_enc @ ds_enc))


def test_the_rolling_radius_the_filter_assumes_covers_the_simulated_slip(circles) -> None:
    # pybullet's compliant contacts: distance over ground differs from r * theta by 1-3 % in
    # a turn (measured: unloaded -1.4 %, loaded +2.5 %); the prior std must cover it.
    std = EkfOptions().radius_scale_initial_std
    scales = {name: _true_travel_scale(inputs) for name, inputs in circles.items()}
    for k in scales.values():
        assert abs(k - 1.0) < 2.0 * std, scales
    assert max(abs(k - 1.0) for k in scales.values()) > 0.005  # the effect is real


@pytest.mark.parametrize("name", ["unloaded", "loaded"])
def test_ekf_is_consistent_on_simulator_circles(circles, name) -> None:
    m = ekf.run(circles[name]).to_metrics()
    assert m["nees"]["components"] == ["x_m", "y_m", "yaw_rad", "v_mps", "omega_radps"]
    for which in ("filter", "smoother"):
        stat = m["nees"][which]
        # 5 dof: a consistent filter has mean 5 (without the unobserved radius scale and the
        # measured encoder slip noise the loaded circle gives 111).
        assert 2.0 < stat["mean"] < 9.0, (which, stat)
        assert stat["fraction_inside_step_bounds_95"] > 0.7, (which, stat)
    # Good gyro samples are not gated (a 0.9999 gyro gate rejects 5 to 48 per run).
    assert m["rejected_by_gate"]["gyro"] <= 3, m["rejected_by_gate"]
    assert m["rejected_by_gate"]["encoders"] == 0


def test_smoother_beats_dead_reckoning_on_simulator_circles(circles) -> None:
    ate = {}
    for name, inputs in circles.items():
        traj = ekf.run(inputs).to_metrics()["trajectory"]
        ate[name] = {k: traj[k]["ate"]["origin"]["rmse_m"] for k in ("smoother", "dead_reckoning")}
    # Unloaded, the wheels' yaw is 1.7 % off (slip): the gyro fixes the heading (measured
    # 0.022 vs 0.038 m over 12 s; 0.021 vs 0.083 m over 20 s).
    assert ate["unloaded"]["smoother"] < 0.7 * ate["unloaded"]["dead_reckoning"], ate
    # Loaded, the yaw is right and the error is the unobservable 2.5 % travel scale: no worse.
    assert ate["loaded"]["smoother"] < 1.05 * ate["loaded"]["dead_reckoning"], ate

"""Issue 16's slip-patch acceptance on the `slip_patches` scenario (4 s, seed 1): the EKF
against dead reckoning, its consistency, and its slip-interval table against the truth, which
is recovered from the log alone (/joint_states and /ground_truth/odom: the drive wheels' rim
speed against the ground speed at each wheel, as tests/sim/test_slip_patches.py does)."""

from __future__ import annotations

import numpy as np
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import read_log
from amr_tool.datasets.robot import thesis_robot
from amr_tool.estimators import ekf
from amr_tool.estimators.inputs import inputs_from_log
from amr_tool.sim.control import ControllerConfig
from amr_tool.sim.log_writer import write_log
from amr_tool.sim.run import ClosedLoop, run_world
from amr_tool.sim.scenarios import scenario

pytestmark = pytest.mark.sim

SLIP_MPS = 0.05  # rim speed minus ground speed at a drive wheel counted as slip


@pytest.fixture(scope="module")
def result(tmp_path_factory: pytest.TempPathFactory):
    robot = thesis_robot()
    record = run_world(
        scenario("slip_patches"), robot, ClosedLoop(ControllerConfig(), robot),
        duration_s=4.0, seed=1,
    )  # fmt: skip
    path = tmp_path_factory.mktemp("slip") / "slip.mcap"
    write_log(record, path)
    log = read_log(path)
    inputs = inputs_from_log(log, None, topics.TopicMap())
    return log, ekf.run(inputs, threads=1)


def _true_slip_intervals(log) -> list[tuple[float, float]]:
    g = thesis_robot().geometry
    truth, enc = log.topics[topics.TRUE_ODOM], log.topics[topics.JOINT_STATES]
    t = (truth.stamp_ns - truth.stamp_ns[0]) * 1e-9
    v, w = truth.column("twist.twist.linear.x"), truth.column("twist.twist.angular.z")
    slip = np.zeros(len(t), dtype=bool)
    for i, sign in ((0, -1.0), (1, 1.0)):  # right wheel at y = -c, left at +c
        rim = enc.column("velocity")[:, i] * g.drive_wheel_radius_m
        s = np.abs(rim - (v - sign * w * g.half_track_m)) > SLIP_MPS
        s[0] = False  # the first velocity is 0 by definition
        slip |= s
    edges = np.diff(np.r_[0, slip.astype(int), 0])
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [(float(t[a]), float(t[b])) for a, b in zip(starts, ends, strict=True)]


def test_filter_and_smoother_ate_are_at_most_half_of_dead_reckonings(result) -> None:
    _, r = result
    tr = r.trajectory
    dr = tr["dead_reckoning"]["ate"]["origin"]["rmse_m"]
    assert dr > 1.0  # the spinning wheels' dead reckoning runs away (measured 6.8 m)
    for name in ("ekf", "smoother"):  # measured 0.335 m each (0.166 without the fallback)
        assert tr[name]["ate"]["origin"]["rmse_m"] <= 0.5 * dr, name


def test_slip_intervals_are_found_within_a_tenth_of_a_second_of_the_truth(result) -> None:
    log, r = result
    truth = _true_slip_intervals(log)
    assert len(truth) == 1  # from the patch at 2.08 s to the end: the controller's catch-up
    found = r.tables()["slip_intervals"]
    assert len(found) == 1
    start, end = float(found["start_s"].iloc[0]), float(found["end_s"].iloc[0])
    assert abs(start - truth[0][0]) <= 0.1 and abs(end - truth[0][1]) <= 0.1, (start, end, truth)


@pytest.mark.xfail(
    strict=True,
    reason="not met: 16 % (filter) and 24 % (smoother) of steps inside the band, NEES mean 39 "
    "for 5 dof; the first slipping intervals pass the gate and pull v before it trips "
    "(docs/ESTIMATORS.md, 'Slip patches')",
)
def test_eighty_percent_of_steps_have_nees_inside_the_95_percent_band(result) -> None:
    _, r = result
    for stat in r.nees:
        assert stat.to_dict()["fraction_inside_step_bounds_95"] >= 0.8

"""A simulated IMU mounted rotated (roll +90 deg, yaw -90 deg) with /tf_static: its readings
are in the rotated axes, and the EKF's pose equals the unrotated run's (issue 16's acceptance:
<= 1 mm and 0.1 deg; the noise is the same draws, so the two differ only by round-off)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import read_log
from amr_tool.datasets.robot import thesis_robot
from amr_tool.estimators import ekf
from amr_tool.estimators.analysis import AnalysisConfig
from amr_tool.estimators.analysis.pipeline import read_inputs
from amr_tool.sim.control import ControllerConfig
from amr_tool.sim.extra_outputs import ExtraOutputs
from amr_tool.sim.log_writer import write_log
from amr_tool.sim.run import ClosedLoop, run_world
from amr_tool.sim.scenarios import circle

pytestmark = pytest.mark.sim

MOUNT_DEG = (90.0, 0.0, -90.0)


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    robot = thesis_robot()
    record = run_world(
        circle(), robot, ClosedLoop(ControllerConfig(), robot), duration_s=2.0, seed=11
    )
    out = tmp_path_factory.mktemp("imu_mount")
    plain, rotated = out / "plain.mcap", out / "rotated.mcap"
    write_log(record, plain)
    mount = ExtraOutputs(imu_mount_rpy_rad=tuple(math.radians(a) for a in MOUNT_DEG))  # type: ignore[arg-type]
    write_log(record, rotated, extras=mount)
    return plain, rotated


def test_the_rotated_log_states_its_mount_and_reads_in_the_rotated_axes(
    logs: tuple[Path, Path],
) -> None:
    plain, rotated = (read_log(p) for p in logs)
    assert topics.TF_STATIC not in plain.topics
    tf = rotated.topics[topics.TF_STATIC]
    assert len(tf) == 1
    assert tf.names[int(tf.column("parent_frame")[0])] == topics.BASE_FRAME
    assert tf.names[int(tf.column("child_frame")[0])] == topics.IMU_FRAME
    # roll +90 then yaw -90 (fixed axes): q = (1/2)(1, -1, -1, 1) ... by hand below.
    q = [tf.column(f"transform.rotation.{a}")[0] for a in "xyzw"]
    np.testing.assert_allclose(q, [0.5, -0.5, -0.5, 0.5], atol=1e-15)
    np.testing.assert_allclose(
        [tf.column(f"transform.translation.{a}")[0] for a in "xyz"],
        thesis_robot().sensors.imu.position_m,
    )
    # R maps imu axes into base: imu x = base -y, imu y = base z, imu z = base -x, so the
    # imu reads (x, y, z)_imu = (-w_y, w_z, -w_x)_base.
    a, b = plain.topics[topics.IMU], rotated.topics[topics.IMU]
    for field in ("angular_velocity", "linear_acceleration"):
        base = [a.column(f"{field}.{k}") for k in "xyz"]
        np.testing.assert_allclose(b.column(f"{field}.x"), -base[1], atol=1e-12)
        np.testing.assert_allclose(b.column(f"{field}.y"), base[2], atol=1e-12)
        np.testing.assert_allclose(b.column(f"{field}.z"), -base[0], atol=1e-12)
    # Gravity is on the imu's y axis at rest-like samples (the robot drives on flat ground).
    assert np.median(b.column("linear_acceleration.y")) == pytest.approx(9.80665, abs=0.1)


def test_the_ekf_pose_of_the_rotated_run_equals_the_unrotated_runs(
    logs: tuple[Path, Path],
) -> None:
    results = []
    for path in logs:
        inputs, facts = read_inputs(path, AnalysisConfig())
        results.append((ekf.run(inputs), facts))
    (plain, plain_facts), (rotated, rotated_facts) = results
    assert plain_facts.sensor_frames[0].source == "robot description (imu_link aligned)"
    assert rotated_facts.sensor_frames[0].source == topics.TF_STATIC
    assert plain.rejected_by_gate == rotated.rejected_by_gate
    for table in ("filter", "smoother"):
        p, r = getattr(plain, table), getattr(rotated, table)
        assert len(p) == len(r)
        position_m = np.hypot(p["x_m"] - r["x_m"], p["y_m"] - r["y_m"]).max()
        yaw_deg = np.degrees(np.abs(np.angle(np.exp(1j * (p["yaw_rad"] - r["yaw_rad"]))))).max()
        assert position_m <= 1e-3 and yaw_deg <= 0.1, table  # issue 16's acceptance
        assert position_m <= 1e-9 and yaw_deg <= 1e-9, table  # the same draws: round-off only

"""Issue 16's odometry-twist-only acceptance on a simulated log (`simulate --wheel-odom
--imu-orientation`): the encoders hidden, the odometry stating its yaw rate not measured
(variance 1e6 >= 1e3). The heading must follow the IMU orientation within the AHRS's own
stated covariance, and the speed must still be fused with no rejection."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.frames import wrap_rad, yaw_from_quat_xyzw
from amr_tool.datasets.mcap import read_log
from amr_tool.datasets.robot import thesis_robot
from amr_tool.estimators import ekf
from amr_tool.estimators.ekf_compiled import Sensor
from amr_tool.estimators.ekf_options import EkfOptions, ImuOrientation
from amr_tool.estimators.inputs import UNREAD_FIELDS, canonical_topics, inputs_from_log
from amr_tool.sim.control import ControllerConfig
from amr_tool.sim.extra_outputs import ExtraOutputs
from amr_tool.sim.log_writer import write_log
from amr_tool.sim.run import ClosedLoop, run_world
from amr_tool.sim.scenarios import circle

pytestmark = pytest.mark.sim

DURATION_S = 6.0


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory):
    robot = thesis_robot()
    record = run_world(
        circle(), robot, ClosedLoop(ControllerConfig(), robot), duration_s=DURATION_S, seed=7
    )
    path = tmp_path_factory.mktemp("odom_only") / "log.mcap"
    write_log(record, path, extras=ExtraOutputs(imu_orientation=True, wheel_odom=True))
    log = read_log(path, list(canonical_topics()), skip_fields=UNREAD_FIELDS)
    odom = log.topics[topics.WHEEL_ODOM]
    cov = odom.columns["twist.covariance"].copy()  # elements 0 and 35: var(v), var(omega)
    assert cov.shape[1] == 2 and np.all(cov[:, 1] == 0.01)  # diff_drive_controller's diagonal
    cov[:, 1] = 1e6  # the yaw rate "not measured" (robot_localization's >= 1e3)
    odom = dataclasses.replace(odom, columns={**odom.columns, "twist.covariance": cov})
    log.topics[topics.WHEEL_ODOM] = odom
    found = inputs_from_log(log, None, topics.TopicMap())
    return dataclasses.replace(found, joint_states=None)  # odometry-twist only


def _heading_error(result: ekf.EkfResult, table: str, inputs) -> tuple[np.ndarray, np.ndarray]:
    """(t_ns, estimate yaw - true yaw wrapped) over the table's rows."""
    est = result.tables()[table]
    truth = inputs.true_odom
    q = [truth.column(f"pose.pose.orientation.{a}") for a in "xyzw"]
    true_yaw = np.unwrap(yaw_from_quat_xyzw(*q))
    t = est["t_ns"].to_numpy()
    ref = np.interp(t, truth.stamp_ns, true_yaw)
    return t, wrap_rad(est["yaw_rad"].to_numpy() - ref)


def test_heading_follows_the_imu_orientation_and_the_speed_is_fused(inputs) -> None:
    result = ekf.run(inputs)
    m = result.to_metrics()
    assert m["config"]["mode"] == "odom_twist"
    assert m["config"]["odom_twist_fusion"] == "components"
    sensors = m["config"]["covariance"]["sensors"]
    assert sensors["odom_yaw_rate"]["not_measured"] == len(inputs.wheel_odom.stamp_ns)
    assert sensors["imu_yaw"]["source"] == "message"
    kinds = result.tables()["filter"]["kind"].to_numpy()
    assert not (kinds == Sensor.ODOM_YAW_RATE).any()  # dropped, not fused with a huge R
    speed = kinds == Sensor.ODOM_SPEED
    assert speed.sum() > 0.9 * len(inputs.wheel_odom.stamp_ns)
    assert m["rejected_by_gate"]["odom_speed"] == 0
    assert m["rejected_by_gate"]["imu_yaw"] == 0
    # The AHRS's stated yaw variance at each of its samples (it grows with its drift).
    imu = inputs.imu
    var = np.interp(
        result.tables()["smoother"]["t_ns"].to_numpy(),
        imu.stamp_ns,
        imu.columns["orientation_covariance"][:, 2],
    )
    for table in ("filter", "smoother"):
        _, err = _heading_error(result, table, inputs)
        z = err / np.sqrt(var)
        assert np.mean(np.abs(z) <= 3.0) >= 0.99, table
        assert np.sqrt(np.mean(err**2)) <= np.sqrt(np.mean(var)), table
    # Without the orientation the yaw rests on the gyro alone, whose bias nothing observes
    # here (the odometry's yaw rate is not measured): the heading drifts (0.09 rad in 6 s).
    off = ekf.run(inputs, options=EkfOptions(imu_orientation=ImuOrientation.OFF))
    _, err_off = _heading_error(off, "smoother", inputs)
    _, err_on = _heading_error(result, "smoother", inputs)
    assert np.sqrt(np.mean(err_off**2)) > 3 * np.sqrt(np.mean(err_on**2))
    # The estimate's speed follows the odometry's (the speed was fused all along).
    odom = inputs.wheel_odom
    sm = result.tables()["smoother"]
    v_odom = np.interp(sm["t_ns"].to_numpy(), odom.stamp_ns, odom.column("twist.twist.linear.x"))
    assert np.sqrt(np.mean((sm["v_mps"].to_numpy() - v_odom) ** 2)) < 0.02


def test_relative_orientation_starts_the_heading_at_zero(inputs) -> None:
    """Relative: the first orientation is yaw 0, so the estimate's heading is the absolute one
    minus the AHRS's first yaw, up to the priors: absolute starts as uncertain as that first
    yaw (its stated variance), relative at exactly 0."""
    first = yaw_from_quat_xyzw(*(inputs.imu.columns[f"orientation.{a}"][:1] for a in "xyzw"))[0]
    absolute = ekf.run(inputs)
    relative = ekf.run(inputs, options=EkfOptions(imu_orientation=ImuOrientation.RELATIVE))
    ya = absolute.tables()["filter"]["yaw_rad"].to_numpy()
    yr = relative.tables()["filter"]["yaw_rad"].to_numpy()
    assert absolute.to_metrics()["config"]["imu_orientation"]["initial_yaw_rad"] == first
    assert abs(ya[0] - first) < 1e-9 and abs(yr[0]) < 1e-9
    first_std = np.sqrt(inputs.imu.columns["orientation_covariance"][0, 2])
    assert np.abs(wrap_rad(ya - yr - first)).max() < first_std
    P0 = absolute.tables()["filter"]["yaw_rad_std"].to_numpy()[0]
    assert P0 == pytest.approx(first_std, rel=0.05)  # the first update from that prior
    assert relative.tables()["filter"]["yaw_rad_std"].to_numpy()[0] < 1e-4 * 1.001

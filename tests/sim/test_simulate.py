"""`simulate` end to end: the log read back with the reader, determinism, sensors at rest."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from amr_tool.datasets import topics as tp
from amr_tool.datasets.mcap import read_log
from amr_tool.datasets.robot import GRAVITY_MPS2, Payload, parse_robot, thesis_robot
from amr_tool.sim.record import EPOCH_NS
from amr_tool.sim.run import simulate
from amr_tool.sim.scenarios import SCENARIOS, Scenario, scenario, stop_and_go
from amr_tool.sim.urdf import robot_urdf

pytestmark = pytest.mark.sim


def _robot():
    payload = Payload(mass_kg=20.0, position_m=(0.4, 0.2), size_m=(0.3, 0.3, 0.2))
    return thesis_robot().with_payload(payload)


def _open_loop_stop_and_go() -> Scenario:
    # Open loop, so it needs no controller: 1 s standing still, then 1 s driving.
    base = stop_and_go(speed_mps=0.3, go_s=1.0, stop_s=1.0)
    segs = (dataclasses.replace(base.segments[1], duration_s=1.0), *base.segments[:2])
    return dataclasses.replace(base, segments=segs, open_loop=True)


@pytest.fixture(scope="session")
def short_log(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "short.mcap"
    summary = simulate(
        _open_loop_stop_and_go(), _robot(), None, duration_s=3.0, seed=11, out_path=out
    )
    return summary, read_log(out)


def test_log_has_every_topic_at_its_rate(short_log):
    summary, log = short_log
    assert not log.damaged and not log.warnings
    expected = {
        tp.JOINT_STATES: 100.0,
        tp.IMU: 200.0,
        tp.TRUE_ODOM: 100.0,
        tp.REFERENCE: 100.0,
        tp.TRUE_CASTERS: 100.0,
        tp.TRUE_COM: 100.0,
        **{t: 100.0 for t in tp.MOUNT_WRENCHES},
        **{t: 100.0 for t in tp.TRUE_CONTACTS},
    }
    for topic, rate in expected.items():
        data = log.topics[topic]
        assert log.topic_types[topic] == tp.TOPIC_TYPES[topic]
        np.testing.assert_allclose(np.diff(data.stamp_ns), 1e9 / rate)
        assert data.stamp_ns[0] >= EPOCH_NS
    assert summary.messages == sum(len(d) for d in log.topics.values())


def test_metadata_reproduces_the_run(short_log):
    _, log = short_log
    robot = parse_robot(log.metadata[tp.META_ROBOT]["toml"])
    assert robot == _robot()
    scen = Scenario.from_dict(json.loads(log.metadata[tp.META_SCENARIO]["json"]))
    assert scen == _open_loop_stop_and_go()
    assert log.metadata[tp.META_RUN]["seed"] == "11"
    assert log.attachments[tp.URDF_ATTACHMENT].decode() == robot_urdf(robot)


def test_imu_at_rest_reads_gravity_and_a_small_bias(short_log):
    _, log = short_log
    imu = log.topics[tp.IMU]
    t = (imu.stamp_ns - EPOCH_NS) * 1e-9
    still = (t > 0.1) & (t < 1.0)
    acc = np.column_stack([imu.column(f"linear_acceleration.{a}")[still] for a in "xyz"])
    gyro = np.column_stack([imu.column(f"angular_velocity.{a}")[still] for a in "xyz"])
    spec = _robot().sensors.imu
    # Mean over 180 samples: noise averages to 0.002 m/s^2; bias within 4 sigma of its prior.
    assert np.linalg.norm(
        acc.mean(axis=0) - [0, 0, GRAVITY_MPS2]
    ) < 4 * spec.accel_bias_initial_std_mps2 * np.sqrt(3)
    assert np.all(np.abs(gyro.mean(axis=0)) < 4 * spec.gyro_bias_initial_std_radps)
    # The spread is the white noise of the specification (the true body is still).
    assert gyro.std(axis=0).mean() == pytest.approx(
        spec.gyro_noise_density_radps_per_sqrthz * np.sqrt(spec.rate_hz), rel=0.2
    )


def test_encoders_are_quantised_and_efforts_are_the_commands(short_log):
    _, log = short_log
    js = log.topics[tp.JOINT_STATES]
    assert js.names == tp.DRIVE_JOINTS
    step = 2 * np.pi / _robot().sensors.encoders.counts_per_rev
    counts = js.column("position") / step
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    assert np.abs(js.column("position")[-1]).min() > 0.5  # it drove
    assert np.any(js.column("effort") != 0)


def test_true_com_and_contacts_are_logged(short_log):
    _, log = short_log
    from amr_tool.datasets.robot import com_in_base_m, total_mass_kg

    com = np.column_stack([log.topics[tp.TRUE_COM].column(f"point.{a}") for a in "xyz"])
    np.testing.assert_allclose(com[:50].mean(axis=0), com_in_base_m(_robot()), atol=3e-3)
    fz = sum(log.topics[t].column("wrench.force.z") for t in tp.TRUE_CONTACTS)
    assert fz[20:100].mean() == pytest.approx(total_mass_kg(_robot()) * GRAVITY_MPS2, rel=0.005)


def test_same_inputs_and_seed_give_identical_messages(tmp_path):
    def run(path, seed):
        simulate(
            scenario("caster_turn_s0"),
            thesis_robot(),
            None,
            duration_s=1.0,
            seed=seed,
            out_path=path,
        )
        return read_log(path)

    a, b, c = run(tmp_path / "a.mcap", 5), run(tmp_path / "b.mcap", 5), run(tmp_path / "c.mcap", 6)
    assert a.topics.keys() == b.topics.keys()
    for topic, da in a.topics.items():
        db = b.topics[topic]
        np.testing.assert_array_equal(da.stamp_ns, db.stamp_ns)
        for col, values in da.columns.items():
            np.testing.assert_array_equal(values, db.columns[col], err_msg=f"{topic} {col}")
    # A different seed changes the noise, not the (noise-free) ground truth's existence.
    assert not np.array_equal(
        a.topics[tp.IMU].column("angular_velocity.z"), c.topics[tp.IMU].column("angular_velocity.z")
    )


def test_scenarios_round_trip_through_json():
    for name, make in SCENARIOS.items():
        s = make()
        assert Scenario.from_dict(json.loads(s.to_json())) == s, name
        assert s.duration_s > 0


def test_scenario_reference_integrates_the_twist_exactly_on_a_circle():
    s = scenario("circle")
    t = np.arange(0, s.duration_s, 1e-3)
    ref = s.reference(t)
    # Independent: after the run-in the path is a circle of radius v / w around (x1, y1 + R).
    r = s.params["radius_m"]
    on = t > 2.0 + s.ramp_s
    x1 = ref["x_m"][np.searchsorted(t, 2.0 + s.ramp_s)]
    y1 = ref["y_m"][np.searchsorted(t, 2.0 + s.ramp_s)]
    yaw1 = ref["yaw_rad"][np.searchsorted(t, 2.0 + s.ramp_s)]
    cx, cy = x1 - r * np.sin(yaw1), y1 + r * np.cos(yaw1)
    dist = np.hypot(ref["x_m"][on] - cx, ref["y_m"][on] - cy)
    np.testing.assert_allclose(dist, r, atol=1e-5)


def test_twist_and_waypoint_csvs(tmp_path):
    twist = tmp_path / "twist.csv"
    twist.write_text("t_s,speed_mps,yaw_rate_radps\n0,0.5,0\n2,0.5,0.5\n")
    s = scenario(f"twist:{twist}")
    v, w = s.twist(np.array([1.0, 2.9]))
    np.testing.assert_allclose([v[0], w[1]], [0.5, 0.5])
    way = tmp_path / "way.csv"
    way.write_text("x_m,y_m\n0,0\n1,0\n1,1\n")
    s = scenario(f"waypoints:{way}")
    t = np.arange(0, s.duration_s + 1e-9, 1e-3)
    ref = s.reference(t)
    assert ref["x_m"][-1] == pytest.approx(1.0, abs=2e-3)
    assert ref["y_m"][-1] == pytest.approx(1.0, abs=2e-3)


def _cli(args, capsys):
    from amr_tool.cli.main import main

    with pytest.raises(SystemExit) as exc:
        main(args)
        raise SystemExit(0)
    captured = capsys.readouterr()
    return exc.value.code, captured.out, captured.err


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--scenario", "nope"], "Known: circle"),
        (["--scenario", "circle", "--payload-at", "0.4,0.2"], "without --payload-kg"),
        (["--scenario", "circle", "--payload-kg", "20", "--payload-at", "3,0"], "off the tray"),
        (["--scenario", "circle", "--payload-kg", "20", "--payload-at", "0.4"], "X,Y"),
        (["--scenario", "circle", "--duration", "-1"], "positive"),
    ],
)
def test_cli_rejects_bad_options_with_one_paragraph(tmp_path, capsys, args, needle):
    code, _, err = _cli(["simulate", *args, "-o", str(tmp_path / "x.mcap")], capsys)
    assert code == 2
    assert needle in err and err.count("\n") == 1
    assert not (tmp_path / "x.mcap").exists()


def test_cli_simulates_and_prints_one_summary_line(tmp_path, capsys):
    out = tmp_path / "cli.mcap"
    args = ["simulate", "--scenario", "caster_turn_s0", "--duration", "0.5", "--seed", "3"]
    args += ["--payload-kg", "10", "--payload-at", "0.2,-0.1", "-o", str(out)]
    code, stdout, err = _cli(args, capsys)
    assert code == 0, err
    assert stdout.count("\n") == 1 and "caster_turn_s0" in stdout
    assert "simulating" in err  # the progress bar (its label off a terminal), on stderr
    log = read_log(out)
    robot = parse_robot(log.metadata[tp.META_ROBOT]["toml"])
    assert robot.payload is not None and robot.payload.position_m == (0.2, -0.1)


@pytest.fixture(scope="session")
def circle_log(tmp_path_factory):
    from amr_tool.sim.control import ControllerConfig

    out = tmp_path_factory.mktemp("sim") / "circle.mcap"
    # 2 s run-in and 10 s (0.8 laps) of the default circle, closed loop with force feedback,
    # the default (unloaded) robot.
    summary = simulate(
        scenario("circle"),
        thesis_robot(),
        ControllerConfig(),
        duration_s=12.0,
        seed=2,
        out_path=out,
    )
    return summary, read_log(out)


@pytest.mark.slow
def test_closed_loop_tracks_the_default_circle(circle_log):
    summary, log = circle_log
    odom, ref = log.topics[tp.TRUE_ODOM], log.topics[tp.REFERENCE]
    err = np.hypot(
        odom.column("pose.pose.position.x") - ref.column("pose.pose.position.x"),
        odom.column("pose.pose.position.y") - ref.column("pose.pose.position.y"),
    )
    rmse = float(np.sqrt(np.mean(err**2)))
    assert rmse == pytest.approx(summary.tracking_rmse_m)
    # Measured (docs/SIMULATOR.md): RMSE 0.45 mm over the whole 27 s circle (seed 0).
    assert rmse < 0.005
    assert err.max() < 0.02
    # It went round: 10 s on a 1 m circle at 0.5 m/s turns the heading by 5 rad.
    yaw = np.unwrap(
        2
        * np.arctan2(odom.column("pose.pose.orientation.z"), odom.column("pose.pose.orientation.w"))
    )
    assert yaw[-1] - yaw[0] == pytest.approx(5.0, abs=0.3)


@pytest.mark.slow
def test_logged_inputs_replay_the_controller_bit_for_bit(circle_log):
    from amr_tool.datasets.topics import TopicMap
    from amr_tool.estimators import replay
    from amr_tool.estimators.inputs import inputs_from_log
    from amr_tool.sim.model import ModelParams

    _, log = circle_log
    analysis = inputs_from_log(log, None, TopicMap())
    ri = replay.replay_inputs(analysis)
    config = replay.controller_config(analysis.controller)
    # the simulator's Python controller wrote these torques: the replay reproduces them
    torques, _ = replay.replay(ri, config, ModelParams.from_robot(analysis.robot))
    np.testing.assert_array_equal(torques, ri.torque_nm)
    assert np.abs(ri.torque_nm).max() > 0.1


@pytest.mark.slow
def test_imu_sees_the_centripetal_acceleration_of_the_circle(circle_log):
    _, log = circle_log
    imu = log.topics[tp.IMU]
    t = (imu.stamp_ns - EPOCH_NS) * 1e-9
    steady = t > 6.0  # well after the 2 s run-in and its ramp
    acc = np.column_stack([imu.column(f"linear_acceleration.{a}")[steady] for a in "xyz"])
    gyro_z = imu.column("angular_velocity.z")[steady]
    # Rigid body on a circle, v = 0.5 m/s, w = 0.5 rad/s: o' accelerates v w to the left; the
    # IMU point at x = 0.1 m adds -w^2 x forward. Plus +g on z.
    v, w = 0.5, 0.5
    x_imu = thesis_robot().sensors.imu.position_m[0]
    expected = np.array([-(w**2) * x_imu, v * w, GRAVITY_MPS2])
    # Allowance: 3 sigma of the accelerometer's initial bias (0.02 m/s^2 per axis). Measured
    # with seed 2: (-0.044, 0.239, 9.816).
    np.testing.assert_allclose(acc.mean(axis=0), expected, atol=0.06)
    assert gyro_z.mean() == pytest.approx(w, abs=0.03)


def test_an_interrupted_run_leaves_a_readable_partial_log(tmp_path):
    out = tmp_path / "cut.mcap"

    def stop_at_half_a_second(t_s: float, total_s: float) -> None:
        if t_s >= 0.5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        simulate(
            scenario("caster_turn_s0"),
            thesis_robot(),
            None,
            duration_s=3.0,
            seed=1,
            out_path=out,
            progress=stop_at_half_a_second,
        )
    assert not out.exists()
    log = read_log(str(out) + ".partial")
    odom = log.topics[tp.TRUE_ODOM]
    assert 0.5 <= (odom.stamp_ns[-1] - EPOCH_NS) * 1e-9 < 0.6
    imu_end_s = (log.topics[tp.IMU].stamp_ns[-1] - EPOCH_NS) * 1e-9
    assert 0.5 <= imu_end_s < 0.6
    for topic in tp.MOUNT_WRENCHES:
        assert len(log.topics[topic]) == len(odom)

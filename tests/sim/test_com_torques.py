"""The FF centre of mass with the mount torques (`com_from_mount_torques`), in the engine."""

from __future__ import annotations

import numpy as np
import pytest

from amr_tool.datasets.mcap import read_log
from amr_tool.datasets.robot import Payload, rigid_bodies, thesis_robot
from amr_tool.datasets.topics import TopicMap
from amr_tool.estimators import replay
from amr_tool.estimators.inputs import inputs_from_log
from amr_tool.sim import control
from amr_tool.sim.model import ModelParams
from amr_tool.sim.run import ClosedLoop, run_world, simulate
from amr_tool.sim.scenarios import scenario

pytestmark = pytest.mark.sim


def _loaded():
    return thesis_robot().with_payload(
        Payload(mass_kg=20.0, position_m=(0.4, 0.2), size_m=(0.3, 0.3, 0.2))
    )


@pytest.mark.slow
def test_mount_torques_remove_the_caster_trail_bias():
    """Independent truth: the CoM of what the mounts carry (chassis and payload) from the
    description. Forces only, each trailing caster's load is taken at its pivot instead of its
    contact point e behind it: b is biased by e times the casters' share of the load."""
    robot = _loaded()
    carried = [
        (m, np.asarray(p)[:2]) for n, m, p in rigid_bodies(robot) if n in ("chassis", "payload")
    ]
    truth = sum(m * p for m, p in carried) / sum(m for m, _ in carried)
    com = {}
    for with_torques in (False, True):
        config = control.ControllerConfig(com_from_mount_torques=with_torques)
        rec = run_world(
            scenario("straight"), robot, ClosedLoop(config, robot), duration_s=3.0, seed=3
        )
        late = rec.ctrl_t_s > 2.0
        com[with_torques] = np.array(
            [rec.diagnostics["com_x_m"][late].mean(), rec.diagnostics["com_y_m"][late].mean()]
        )
        fz = rec.mount_force_n[late][:, :, 2]
        caster_share = fz[:, 2:].sum() / fz.sum()
    e = robot.geometry.caster_trail_m
    # measured (seed 0, 4 s): with torques (+0.1, +0.1) mm off; forces only (+20.3, +0.1) mm,
    # the x bias e * share
    assert np.abs(com[True] - truth).max() < 0.002
    assert com[False][0] - truth[0] == pytest.approx(e * caster_share, abs=0.003)


@pytest.mark.slow
def test_logged_mount_torques_replay_the_controller_bit_for_bit(tmp_path):
    out = tmp_path / "torques.mcap"
    config = control.ControllerConfig(com_from_mount_torques=True)
    simulate(scenario("circle"), _loaded(), config, duration_s=3.0, seed=4, out_path=out)
    analysis = inputs_from_log(read_log(out), None, TopicMap())
    logged = replay.controller_config(analysis.controller)
    assert logged.com_from_mount_torques
    ri = replay.replay_inputs(analysis)
    assert np.isfinite(ri.mount_torque_nm).all()
    # the simulator's Python controller wrote these torques: the replay reproduces them
    torques, _ = replay.replay(ri, logged, ModelParams.from_robot(analysis.robot))
    np.testing.assert_array_equal(torques, ri.torque_nm)


def test_config_without_the_key_is_the_forces_only_balance():
    """Logs written before the key existed replay as they ran: forces only."""
    d = control.ControllerConfig().to_dict()
    del d["com_from_mount_torques"]
    assert not control.ControllerConfig.from_dict(d).com_from_mount_torques

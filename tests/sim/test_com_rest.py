"""The thesis's CoM from vertical loads alone (no mount moments), at rest, in the simulator:
each caster's load taken at its contact point, trail behind the pivot at the predicted swivel
angle (`com.forces_only_at_rest`), against /ground_truth/com."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import read_log
from amr_tool.datasets.robot import (
    GRAVITY_MPS2,
    WHEELS,
    Payload,
    mount_positions_m,
    thesis_robot,
)
from amr_tool.estimators import com
from amr_tool.estimators.inputs import inputs_from_log
from amr_tool.sim.run import simulate
from amr_tool.sim.scenarios import Scenario, Segment

pytestmark = pytest.mark.sim

# At rest, a turn on the spot (the casters swing to near +-90 deg), at rest again: the second
# rest needs the predicted angles, the first the rest prior.
REST_TURN_REST = Scenario(
    name="rest_turn_rest",
    description="at rest, a turn on the spot at 0.5 rad/s, at rest",
    open_loop=True,
    segments=(
        Segment(duration_s=1.0, speed_mps=0.0, yaw_rate_radps=0.0),
        Segment(duration_s=2.0, speed_mps=0.0, yaw_rate_radps=0.5),
        Segment(duration_s=2.0, speed_mps=0.0, yaw_rate_radps=0.0),
    ),
)


@pytest.mark.parametrize(
    "payload",
    [
        Payload(mass_kg=20.0, position_m=(0.2, 0.15), size_m=(0.3, 0.3, 0.2)),
        Payload(mass_kg=35.0, position_m=(0.0, 0.25), size_m=(0.3, 0.3, 0.2)),
    ],
    ids=["20kg", "35kg_y0.25"],
)
def test_forces_only_com_at_rest_within_5_mm(tmp_path: Path, payload: Payload) -> None:
    robot = thesis_robot().with_payload(payload)
    out = tmp_path / "rest.mcap"
    simulate(REST_TURN_REST, robot, None, duration_s=5.0, seed=2, out_path=out)
    inputs = inputs_from_log(read_log(out), None, topics.TopicMap())
    result = com.run(inputs)
    fit = result.fits["rest_forces_only"]
    # measured: within 0.05 mm (x) and 0.12 mm (y)
    assert np.abs(fit["com_error_m"][:2]).max() < 0.005, fit["com_error_m"]
    assert fit["windows"] >= 4  # both rests, before and after the turn

    # The same loads with the casters' contacts misplaced, from the log directly: at the
    # pivots at the first rest (trailing casters: the +18 mm trail bias), and in the neutral
    # pose at the second rest (after the turn the casters stand near +-90 deg). Both are off
    # by more than 5 mm, so the bound above needs the trail and the predicted angles.
    wrench = {w: inputs.mount_wrenches[w] for w in WHEELS}
    truth = np.array(fit["true_com_m"][:2])
    t = wrench[WHEELS[0]].stamp_ns
    fz_all = np.stack([np.asarray(wrench[w].column("wrench.force.z")) for w in WHEELS], 1)
    pivots = mount_positions_m(robot)[:, :2]
    neutral = com.contact_points_m(robot, np.zeros((1, 4)))[0]
    for rest, points in ((t < t[0] + 0.8e9, pivots), (t > t[0] + 4.0e9, neutral)):
        fz = fz_all[rest]
        sensed_xy = (fz @ points).sum(0) / fz.sum()
        sensed_kg = fz.sum(1).mean() / GRAVITY_MPS2
        misplaced, _ = com._sensed_to_whole(robot, np.array([*sensed_xy, 0.0]), sensed_kg)
        assert np.abs(misplaced[:2] - truth).max() > 0.005, misplaced[:2] - truth

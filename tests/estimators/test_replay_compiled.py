"""The replay's fast paths against the simulator's own functions: the blocked reference
against `reference_table` (bit for bit), and the compiled replay against the Python loop of
`controller_step` on the reference logs (which the simulator wrote with that Python loop)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.mcap_log import read_log
from amr_tool.estimators import replay
from amr_tool.estimators.inputs import inputs_from_log
from amr_tool.sim.replay_inputs import reference_table
from amr_tool.sim.scenarios import SCENARIOS, Scenario, Segment

REFERENCE_DIR = Path(__file__).resolve().parents[2] / "datasets" / "reference"
REFERENCE_LOGS = sorted(REFERENCE_DIR.glob("*.mcap"))


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and bool(np.array_equal(a.view(np.int64), b.view(np.int64)))


def _random_scenario(rng: np.random.Generator, n_segments: int) -> Scenario:
    durations = rng.choice([0.0, 0.0004, 0.3, 1.7, 4.0], n_segments)
    segments = tuple(
        Segment(duration_s=float(d), speed_mps=float(v), yaw_rate_radps=float(w))
        for d, v, w in zip(
            durations, rng.normal(0.3, 0.5, n_segments), rng.normal(0, 0.7, n_segments),
            strict=True,
        )
    )  # fmt: skip
    return Scenario(
        name="random",
        description="",
        segments=segments,
        ramp_s=float(rng.choice([0.0, 0.5, 1.5])),
        start_pose_xy_yaw=(float(rng.normal()), -0.0, float(rng.choice([-0.0, 2.5]))),
    )


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_reference_rows_equal_the_reference_table_for_the_named_scenarios(name):
    scenario = SCENARIOS[name]()
    dt = 0.001
    n_steps = round(min(scenario.duration_s, 30.0) / dt) + 2500  # past the end too
    want = reference_table(scenario, n_steps, dt)
    steps = np.arange(0, n_steps + 1, 10)
    got = replay.reference_rows(scenario, n_steps, dt, steps, chunk=4096)
    assert _same_bits(got, want[steps])


@pytest.mark.parametrize("seed", range(6))
def test_reference_rows_equal_the_reference_table_for_random_scenarios(seed):
    rng = np.random.default_rng(seed)
    scenario = _random_scenario(rng, int(rng.integers(1, 40)))
    dt = float(rng.choice([0.001, 0.002, 0.0005]))
    n_steps = int(rng.integers(1, 20000))
    want = reference_table(scenario, n_steps, dt)
    # every row, and a shuffled subset with repeats and both ends, across block edges
    every = np.arange(n_steps + 1)
    assert _same_bits(replay.reference_rows(scenario, n_steps, dt, every, chunk=777), want)
    picks = np.concatenate([[n_steps, 0], rng.integers(0, n_steps + 1, 500), [n_steps]])
    got = replay.reference_rows(scenario, n_steps, dt, picks, chunk=int(rng.integers(2, 3000)))
    assert _same_bits(got, want[picks])


def test_reference_rows_at_a_single_step():
    scenario = _random_scenario(np.random.default_rng(9), 3)
    assert _same_bits(
        replay.reference_rows(scenario, 0, 0.001, np.array([0])),
        reference_table(scenario, 0, 0.001),
    )
    with pytest.raises(ValueError, match="outside"):
        replay.reference_rows(scenario, 5, 0.001, np.array([6]))


def _closed_loop_inputs():
    out = []
    for path in REFERENCE_LOGS:
        inputs = inputs_from_log(read_log(path), None, topics.TopicMap())
        if inputs.controller is not None and replay.is_controller_config(inputs.controller):
            out.append(pytest.param(inputs, id=path.stem))
    return out


@pytest.fixture(scope="module", params=_closed_loop_inputs())
def logged(request):
    return request.param


def test_the_reference_logs_replay_bit_for_bit_compiled_and_in_python(logged):
    fast = replay.run(logged)
    slow = replay.run(logged, compiled=False)
    # the simulator's Python controller wrote these torques: the compiled loop reproduces them
    assert fast.to_metrics()["reproduced"] is True, fast.to_metrics()
    assert fast.to_metrics() == slow.to_metrics()
    pd.testing.assert_frame_equal(
        fast.tables()["torques"], slow.tables()["torques"], check_exact=True
    )
    for column in fast.tables()["torques"].columns:
        a = fast.tables()["torques"][column].to_numpy()
        b = slow.tables()["torques"][column].to_numpy()
        assert a.dtype == b.dtype and np.array_equal(a.view(np.int64), b.view(np.int64)), column


def test_overrides_replay_the_same_compiled_and_in_python(logged):
    for overrides in ({"force_feedback": False}, {"k5": 2.0, "anti_windup": False}):
        fast = replay.run(logged, overrides=overrides)
        slow = replay.run(logged, overrides=overrides, compiled=False)
        assert fast.to_metrics() == slow.to_metrics()
        pd.testing.assert_frame_equal(
            fast.tables()["torques"], slow.tables()["torques"], check_exact=True
        )

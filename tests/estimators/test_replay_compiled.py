"""The replay's fast paths against the simulator's own functions: the blocked reference
(`estimators.replay_reference`) against `reference_table`, and the compiled replay against a
Python loop of `controller_step` on the reference logs (the loop the simulator wrote them
with), both bitwise."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import read_log
from amr_tool.estimators import replay
from amr_tool.estimators.inputs import inputs_from_log
from amr_tool.estimators.replay_reference import reference_rows
from amr_tool.sim import control
from amr_tool.sim.model import ModelParams
from amr_tool.sim.replay_inputs import reference_sample, reference_table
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
    got = reference_rows(scenario, n_steps, dt, steps, chunk=4096)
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
    assert _same_bits(reference_rows(scenario, n_steps, dt, every, chunk=777), want)
    picks = np.concatenate([[n_steps, 0], rng.integers(0, n_steps + 1, 500), [n_steps]])
    got = reference_rows(scenario, n_steps, dt, picks, chunk=int(rng.integers(2, 3000)))
    assert _same_bits(got, want[picks])


def test_reference_rows_at_a_single_step():
    scenario = _random_scenario(np.random.default_rng(9), 3)
    assert _same_bits(
        reference_rows(scenario, 0, 0.001, np.array([0])),
        reference_table(scenario, 0, 0.001),
    )
    with pytest.raises(ValueError, match="outside"):
        reference_rows(scenario, 5, 0.001, np.array([6]))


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


def _python_replay(
    ri: replay.ReplayInputs, config: control.ControllerConfig, params: ModelParams
) -> tuple[np.ndarray, pd.DataFrame]:
    """The simulator's controller loop over the replay's inputs: one `controller_step` per
    control instant, its state carried over (integral, previous torque and commanded twist),
    the arrays handed over as Python floats as the simulate loop hands them."""
    use_torques = bool(getattr(config, "com_from_mount_torques", False))
    state = control.initial_state(config)
    n = ri.t_s.shape[0]
    torques = np.empty((n, 2))
    diags = []
    t_list = ri.t_s.tolist()
    pose_l, twist_l = ri.pose_xy_yaw.tolist(), ri.twist_v_w.tolist()
    for i in range(n):
        tau, state, d = control.controller_step(
            t_list[i],
            tuple(pose_l[i]),
            tuple(twist_l[i]),
            ri.mount_force_n[i],
            reference_sample(t_list[i], ri.ref[i]),
            state,
            config,
            params,
            mount_torques_nm=ri.mount_torque_nm[i] if use_torques else None,
        )
        torques[i] = tau
        diags.append(d)
    return torques, pd.DataFrame(diags, columns=list(control.DIAGNOSTIC_COLUMNS))


def _assert_compiled_equals_python(inputs, overrides=None) -> None:
    ri = replay.replay_inputs(inputs)
    config = replay.controller_config(inputs.controller, overrides)
    params = ModelParams.from_robot(inputs.robot)
    torques, diags = replay.replay(ri, config, params)
    want_torques, want_diags = _python_replay(ri, config, params)
    assert _same_bits(torques, want_torques)
    assert list(diags.columns) == list(want_diags.columns)
    for column in diags.columns:
        a, b = diags[column].to_numpy(), want_diags[column].to_numpy()
        assert a.dtype == b.dtype and _same_bits(a, b), column


def test_the_reference_logs_replay_the_same_compiled_and_in_python(logged):
    # the simulator's Python controller wrote these torques: the compiled loop reproduces them
    m = replay.run(logged).to_metrics()
    assert m["reproduced"] is True, m
    _assert_compiled_equals_python(logged)


def test_overrides_replay_the_same_compiled_and_in_python(logged):
    for overrides in ({"force_feedback": False}, {"k5": 2.0, "anti_windup": False}):
        _assert_compiled_equals_python(logged, overrides)

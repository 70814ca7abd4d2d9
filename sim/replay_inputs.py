"""The controller's inputs as pure functions, shared by the simulate loop and offline replay.

`sim/run.py` (which imports the pybullet world) and `estimators/replay.py` (which must not)
both build the controller's reference and yaw with these, so a replay sees the floats the loop
saw (tests/sim/test_simulate.py::test_logged_inputs_replay_the_controller_bit_for_bit).
"""

from __future__ import annotations

import numpy as np

from amr_tool.sim.reference import ReferenceSample
from amr_tool.sim.scenarios import Scenario

REFERENCE_COLUMNS = (
    "x_m",
    "y_m",
    "yaw_rad",
    "speed_mps",
    "yaw_rate_radps",
    "speed_rate_mps2",
    "yaw_accel_radps2",
)


def yaw_from_quat_xyzw(q: np.ndarray) -> float:
    """The controller's yaw of one quaternion q (4,) xyzw: `datasets.frames.yaw_from_quat_xyzw`
    of its components, as a float (replay takes the same function over the logged columns)."""
    # frames.yaw_from_quat_xyzw's operations on floats (IEEE double either way, the same
    # order), then numpy's arctan2 as there: the same float, without 0-d arrays (~8 us a call)
    x, y, z, w = (float(v) for v in q)
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def reference_table(scenario: Scenario, n_steps: int, dt_s: float) -> np.ndarray:
    """The reference on the physics grid, (n_steps + 1, 7) in `REFERENCE_COLUMNS` order.

    Twist rates by central differences of the (smooth) ramps on the 1 ms grid. Pure and
    deterministic: a replay rebuilds it from the logged scenario (`estimators.replay`
    takes its rows in blocks; tests/estimators/test_replay_compiled.py compares the two).
    """
    t = np.arange(n_steps + 1) * dt_s
    ref = scenario.reference(t)
    table = np.stack([ref[c] for c in REFERENCE_COLUMNS[:5]], axis=1)
    rates = np.gradient(table[:, 3:5], dt_s, axis=0) if n_steps > 0 else np.zeros((1, 2))
    return np.concatenate([table, rates], axis=1)


def reference_sample(t_s: float, ref_row: np.ndarray) -> ReferenceSample:
    """A `sim.reference.ReferenceSample` from a `reference_table` row."""
    x, y, yaw, v, w, v_dot, w_dot = (float(c) for c in ref_row)
    return ReferenceSample(
        t_s=t_s,
        x_m=x,
        y_m=y,
        yaw_rad=yaw,
        v_mps=v,
        omega_radps=w,
        v_dot_mps2=v_dot,
        omega_dot_radps2=w_dot,
    )

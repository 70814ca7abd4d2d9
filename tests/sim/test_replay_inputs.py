"""The simulate loop's scalar yaw and reference row against their definitions, bit for bit.

`sim.replay_inputs.yaw_from_quat_xyzw` computes in Python floats what
`datasets.frames.yaw_from_quat_xyzw` computes with numpy arrays; the logged inputs must replay
the controller bit for bit, so the two must give the same float for every quaternion.
"""

from __future__ import annotations

import numpy as np

from amr_tool.datasets import frames
from amr_tool.sim.replay_inputs import reference_sample, yaw_from_quat_xyzw


def _quaternions() -> np.ndarray:
    rng = np.random.default_rng(7)
    q = rng.normal(size=(20000, 4))
    # nearly planar, as a robot on a floor: small x, y
    planar = rng.normal(size=(20000, 4)) * np.array([1e-4, 1e-4, 1.0, 1.0])
    special = np.array(
        [
            [0.0, 0.0, 0.0, 1.0],
            [0.0, 0.0, 1.0, 0.0],  # yaw = pi
            [0.0, 0.0, -1.0, 0.0],
            [0.0, 0.0, 0.0, -1.0],
            [0.0, 0.0, np.sin(0.3), -np.cos(0.3)],
            [-0.0, -0.0, -0.0, 1.0],
        ]
    )
    q = np.concatenate([q, planar, special])
    return q / np.linalg.norm(q, axis=1)[:, None]


def test_scalar_yaw_is_the_definitions_float() -> None:
    q = _quaternions()
    got = np.array([yaw_from_quat_xyzw(row) for row in q])
    # the definition on 0-d arrays (what the loop called before), and on whole columns
    scalar = np.array([float(frames.yaw_from_quat_xyzw(*(float(c) for c in row))) for row in q])
    column = frames.yaw_from_quat_xyzw(q[:, 0], q[:, 1], q[:, 2], q[:, 3])
    assert got.tobytes() == scalar.tobytes()
    assert got.tobytes() == column.tobytes()


def test_reference_sample_takes_the_rows_floats() -> None:
    row = np.array([1.5, -2.25, 0.1, 0.7, -0.3, 1e-17, -0.0])
    sample = reference_sample(0.01, row)
    got = (
        sample.x_m,
        sample.y_m,
        sample.yaw_rad,
        sample.v_mps,
        sample.omega_radps,
        sample.v_dot_mps2,
        sample.omega_dot_radps2,
    )
    assert all(type(v) is float for v in got)
    assert np.array(got).tobytes() == row.tobytes()
    assert reference_sample(0.01, list(row)) == sample

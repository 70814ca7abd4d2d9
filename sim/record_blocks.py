"""A run's samples as `SimRecord` blocks: the simulate loop appends raw samples to lists, and
`RecordBlocks` cuts them into blocks as the run goes, applying the sensor models with the state
they carry across a block boundary, so the blocks concatenate to the record of the whole run.

Used by `sim/run.py`; no pybullet.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from amr_tool.datasets.robot import Robot
from amr_tool.sim import sensors
from amr_tool.sim.record import SimRecord
from amr_tool.sim.replay_inputs import REFERENCE_COLUMNS
from amr_tool.sim.scenarios import Scenario
from amr_tool.sim.truth import SensorTruth

# Trailing shape of one sample of each record list.
_TAIL: dict[str, tuple[int, ...]] = {
    "ctrl_t": (),
    "pos": (3,),
    "quat": (4,),
    "lin": (3,),
    "ang": (3,),
    "mf": (6, 3),
    "mt": (6, 3),
    "tq": (2,),
    "ref": (len(REFERENCE_COLUMNS),),
    "enc_t": (),
    "enc_pos": (2,),
    "enc_eff": (2,),
    "imu_t": (),
    "imu_v": (3,),
    "imu_rot": (3, 3),
    "imu_w": (3,),
    "gt_t": (),
    "gt_pos": (3,),
    "gt_quat": (4,),
    "gt_lin": (3,),
    "gt_ang": (3,),
    "gt_swivel": (4,),
    "gt_swivel_v": (4,),
    "gt_drive": (2,),
    "gt_com": (3,),
    "gt_cf": (6, 3),
    "gt_cp": (6, 3),
    "mount_true": (6, 3),
}


def _stack(rows: list[Any], key: str) -> np.ndarray:
    return np.array(rows, dtype=np.float64).reshape(-1, *_TAIL[key])


class RecordBlocks:
    """Turns the loop's sample lists into `SimRecord` blocks as the run goes.

    Each `cut` takes the samples appended since the last one and applies the sensor models
    with what they carry across a block boundary (the last encoder angle for the velocity,
    the last IMU-point velocity for the acceleration, the IMU noise row), so the blocks
    concatenate to what one pass over the whole run computes
    (tests/sim/test_streaming.py::test_blocks_concatenate_to_the_returned_record).
    """

    def __init__(
        self,
        *,
        robot: Robot,
        scenario: Scenario,
        controller: dict[str, Any],
        seed: int,
        urdf: str,
        time_step_s: float,
        pose_source: str,
        enc_dt_s: float,
        imu_dt_s: float,
        imu_noise: sensors.ImuNoise,
        diagnostics: list[Any],
        sink: Callable[[SimRecord], None] | None,
        wall0: float,
        truth: SensorTruth | None = None,
    ) -> None:
        self._fixed: dict[str, Any] = {
            "robot": robot,
            "scenario": scenario,
            "controller": controller,
            "seed": seed,
            "urdf": urdf,
            "time_step_s": time_step_s,
            "pose_source": pose_source,
        }
        self._enc_dt_s = enc_dt_s
        self._imu_dt_s = imu_dt_s
        self._noise = imu_noise
        self._diagnostics = diagnostics
        self._sink = sink
        self._wall0 = wall0
        self._truth = truth
        self._start = dict.fromkeys(RECORD_LISTS, 0)
        self._enc_prev: np.ndarray | None = None
        self._blocks: list[SimRecord] = []

    def cut(self, out: dict[str, list[Any]], steps: int, *, interrupted: bool = False) -> None:
        lo = self._start
        a = {k: _stack(out[k][lo[k] :], k) for k in RECORD_LISTS if k != "imu_v"}
        n_i0, n_i1 = lo["imu_t"], len(out["imu_t"])
        imu_v = _stack(out["imu_v"][n_i0 : n_i1 + 1], "imu_v")
        n_c0, n_c1 = lo["ctrl_t"], len(out["ctrl_t"])
        self._start = {k: len(out[k]) for k in RECORD_LISTS}
        self._start["imu_v"] = n_i1

        s = self._fixed["robot"].sensors
        enc_true = a["enc_pos"]
        truth = self._truth
        if truth is not None and truth.changes_encoders:
            g = self._fixed["robot"].geometry
            enc_true = truth.encoder_angles(enc_true, g.drive_wheel_radius_m, g.half_track_m)
        if self._enc_prev is not None:
            enc = sensors.encoders(
                np.vstack([self._enc_prev, enc_true]), self._enc_dt_s, s.encoders
            )
            enc_pos, enc_vel = enc.position_rad[1:], enc.velocity_radps[1:]
        else:
            enc = sensors.encoders(enc_true, self._enc_dt_s, s.encoders)
            enc_pos, enc_vel = enc.position_rad, enc.velocity_radps
        if enc_true.shape[0]:
            self._enc_prev = enc_true[-1:]
        if imu_v.shape[0] > 1:
            f_true = sensors.specific_force_mps2(imu_v, a["imu_rot"], self._imu_dt_s)
        else:
            f_true = np.zeros((0, 3))
        noise = sensors.ImuNoise(*(part[n_i0:n_i1] for part in self._noise))
        imu_w, imu_t = a["imu_w"], a["imu_t"]
        if truth is not None:
            imu_w = imu_w.copy()
            imu_w[:, 2] *= truth.gyro_scale
            imu_t = imu_t + truth.imu_delay_s
        imu = sensors.imu_with_noise(imu_w, f_true, noise)
        # imu_link axes are those of base_link (description), so body rates need no rotation.
        block = SimRecord(
            **self._fixed,
            ctrl_t_s=a["ctrl_t"],
            base_position_m=a["pos"],
            base_quat_xyzw=a["quat"],
            base_linear_velocity_mps=a["lin"],
            base_angular_velocity_radps=a["ang"],
            mount_force_n=a["mf"],
            mount_torque_nm=a["mt"],
            torque_nm=a["tq"],
            ref=a["ref"],
            enc_t_s=a["enc_t"],
            enc_position_rad=enc_pos,
            enc_velocity_radps=enc_vel,
            enc_effort_nm=a["enc_eff"],
            imu_t_s=imu_t,
            imu_gyro_radps=imu.angular_velocity_radps,
            imu_accel_mps2=imu.linear_acceleration_mps2,
            gt_t_s=a["gt_t"],
            gt_position_m=a["gt_pos"],
            gt_quat_xyzw=a["gt_quat"],
            gt_linear_velocity_mps=a["gt_lin"],
            gt_angular_velocity_radps=a["gt_ang"],
            gt_swivel_rad=a["gt_swivel"],
            gt_swivel_velocity_radps=a["gt_swivel_v"],
            gt_drive_position_rad=a["gt_drive"],
            gt_com_m=a["gt_com"],
            gt_contact_force_n=a["gt_cf"],
            gt_contact_point_m=a["gt_cp"],
            mount_force_true_n=a["mount_true"],
            steps=steps,
            wall_s=time.perf_counter() - self._wall0,
            diagnostics=_diagnostic_columns(self._diagnostics[n_c0:n_c1]),
            interrupted=interrupted,
        )
        self._blocks.append(block)
        if self._sink is not None:
            self._sink(block)

    def record(self, *, steps: int, interrupted: bool) -> SimRecord:
        """All blocks as one record."""
        arrays: dict[str, Any] = {}
        for f in dataclasses.fields(SimRecord):
            first = getattr(self._blocks[0], f.name)
            if isinstance(first, np.ndarray):
                arrays[f.name] = np.concatenate([getattr(b, f.name) for b in self._blocks])
        names = [b.diagnostics for b in self._blocks if b.diagnostics]
        diagnostics = {k: np.concatenate([d[k] for d in names]) for k in names[0]} if names else {}
        return SimRecord(
            **self._fixed,
            **arrays,
            steps=steps,
            wall_s=time.perf_counter() - self._wall0,
            diagnostics=diagnostics,
            interrupted=interrupted,
        )


# Lists appended together at one instant; an interrupt may fall between two appends.
_RECORD_GROUPS = (
    ("ctrl_t", "pos", "quat", "lin", "ang", "mf", "mt", "tq", "ref"),
    ("enc_t", "enc_pos", "enc_eff"),
    ("imu_t", "imu_rot", "imu_w"),
    (
        "gt_t",
        "gt_pos",
        "gt_quat",
        "gt_lin",
        "gt_ang",
        "gt_swivel",
        "gt_swivel_v",
        "gt_drive",
        "gt_com",
        "gt_cf",
        "gt_cp",
    ),
)


def trim_groups(out: dict[str, list[Any]]) -> None:
    """Cut each group of lists to its shortest member (and imu_v to one more than imu_t)."""
    for group in _RECORD_GROUPS:
        n = min(len(out[k]) for k in group)
        for k in group:
            del out[k][n:]
    del out["imu_v"][len(out["imu_t"]) + 1 :]


RECORD_LISTS = (
    "ctrl_t pos quat lin ang mf mt tq ref enc_t enc_pos enc_eff imu_t imu_v imu_rot imu_w "
    "gt_t gt_pos gt_quat gt_lin gt_ang gt_swivel gt_swivel_v gt_drive gt_com gt_cf gt_cp "
    "mount_true"
).split()


def _diagnostic_columns(rows: list[Any]) -> dict[str, np.ndarray]:
    """Per-step controller diagnostics (NamedTuples or dataclasses) as named columns, (n_c,)."""
    if not rows:
        return {}
    first = rows[0]
    names = (
        list(first._fields)
        if hasattr(first, "_fields")
        else [f.name for f in dataclasses.fields(first)]
    )
    return {name: np.array([getattr(r, name) for r in rows], dtype=np.float64) for name in names}

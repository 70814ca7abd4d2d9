"""A `SimRecord` as an MCAP log: metadata and the URDF attachment (`write_header`), every
topic of a record or of one block of it, written in bulk one topic at a time (`write_block`),
and both for a whole record (`write_log`). Topic names and frames are `datasets/topics.py`'s.

`sim/run.py`'s `simulate` streams its blocks through `write_block`; `amr-tool replay` writes
records with `write_log`. No pybullet.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from amr_tool.datasets import frames
from amr_tool.datasets.robot import WHEELS, mount_positions_m
from amr_tool.sim.extra_outputs import NO_EXTRAS, ExtraOutputs, ExtraWriter
from amr_tool.sim.record import EPOCH_NS, SimRecord


def _ns(t_s: np.ndarray) -> np.ndarray:
    """Seconds from the start -> absolute int64 stamps from EPOCH_NS (exact to the ms grid)."""
    return EPOCH_NS + np.round(np.asarray(t_s) * 1e9).astype(np.int64)


def _odom_columns(
    position: np.ndarray, quat: np.ndarray, linear: np.ndarray, angular: np.ndarray
) -> dict[str, np.ndarray]:
    cols: dict[str, np.ndarray] = {}
    for i, a in enumerate("xyz"):
        cols[f"pose.pose.position.{a}"] = position[:, i]
        cols[f"twist.twist.linear.{a}"] = linear[:, i]
        cols[f"twist.twist.angular.{a}"] = angular[:, i]
    for i, a in enumerate("xyzw"):
        cols[f"pose.pose.orientation.{a}"] = quat[:, i]
    return cols  # covariances: the writer's default, zeros


def _wrench_columns(force: np.ndarray, torque: np.ndarray) -> dict[str, np.ndarray]:
    cols = {f"wrench.force.{a}": force[:, i] for i, a in enumerate("xyz")}
    cols.update({f"wrench.torque.{a}": torque[:, i] for i, a in enumerate("xyz")})
    return cols


def write_log(
    record: SimRecord,
    out_path: str | Path,
    *,
    overwrite: bool = False,
    extras: ExtraOutputs = NO_EXTRAS,
) -> int:
    """Write a record as an MCAP log (topics from `datasets/topics.py`); returns the message
    count. Written in bulk, one topic at a time. An interrupted record is left as
    `out_path + ".partial"` (no summary; the reader's streaming path reads it)."""
    from amr_tool.datasets.mcap import LogWriter

    with LogWriter(out_path, overwrite=overwrite) as log:
        write_header(log, record, extras)
        count = write_block(log, record, ExtraWriter(extras, record.robot, record.seed))
        if record.interrupted:
            log.abandon()
    return count


def write_header(log: Any, r: SimRecord, extras: ExtraOutputs = NO_EXTRAS) -> None:
    """Metadata and the URDF attachment: everything but the sensor messages (and /tf_static,
    when `extras` mounts the IMU rotated)."""
    from amr_tool.datasets import topics as tp
    from amr_tool.datasets.mcap import run_metadata

    run_meta = run_metadata(seed=r.seed, created_by="amr-tool simulate")
    run_meta["time_step_s"] = repr(r.time_step_s)
    run_meta["pose_source"] = r.pose_source
    log.add_metadata(tp.META_RUN, run_meta)
    log.add_metadata(tp.META_ROBOT, {"toml": r.robot.source})
    log.add_metadata(tp.META_SCENARIO, {"json": r.scenario.to_json()})
    log.add_metadata(tp.META_CONTROLLER, {"json": json.dumps(r.controller, sort_keys=True)})
    log.add_attachment(tp.URDF_ATTACHMENT, r.urdf.encode(), "application/xml", log_time_ns=EPOCH_NS)
    q = extras.imu_mount_xyzw()
    if q is not None:
        log.write_transforms(
            tp.TF_STATIC,
            EPOCH_NS,
            [(tp.BASE_FRAME, tp.IMU_FRAME, r.robot.sensors.imu.position_m, tuple(q))],
        )


def write_block(log: Any, r: SimRecord, extras: ExtraWriter | None = None) -> int:
    """Every topic of a record (the whole run or one block of it), vectorised per topic;
    returns the message count. extras : the opt-in outputs with their state across blocks
    (one `ExtraWriter` per log; None: none)."""
    opted = extras.extras if extras is not None else NO_EXTRAS
    from amr_tool.datasets import topics as tp

    count = 0
    t_c = _ns(r.ctrl_t_s)
    n_c = t_c.shape[0]
    if n_c:
        # What the controller saw: true pose and twist ...
        log.write_columns(
            tp.TRUE_ODOM,
            tp.ODOM_TYPE,
            t_c,
            _odom_columns(
                r.base_position_m,
                r.base_quat_xyzw,
                r.base_linear_velocity_mps,
                r.base_angular_velocity_radps,
            ),
            frame_id=tp.MAP_FRAME,
            child_frame_id=tp.BASE_FRAME,
        )
        # ... the measured mount wrenches ...
        for i, wheel in enumerate(WHEELS):
            log.write_columns(
                tp.mount_wrench_topic(wheel),
                tp.WRENCH_TYPE,
                t_c,
                _wrench_columns(r.mount_force_n[:, i], r.mount_torque_nm[:, i]),
                frame_id=tp.mount_frame(wheel),
            )
        # ... and the reference.
        ref_pos = np.column_stack([r.ref[:, 0], r.ref[:, 1], np.zeros(n_c)])
        ref_lin = np.column_stack([r.ref[:, 3], np.zeros((n_c, 2))])
        ref_ang = np.column_stack([np.zeros((n_c, 2)), r.ref[:, 4]])
        log.write_columns(
            tp.REFERENCE,
            tp.ODOM_TYPE,
            t_c,
            _odom_columns(ref_pos, frames.quat_xyzw_from_yaw(r.ref[:, 2]), ref_lin, ref_ang),
            frame_id=tp.ODOM_FRAME,
            child_frame_id=tp.BASE_FRAME,
        )
        count += n_c * 8
    # Encoders, with effort = the commanded torque (pybullet reports 0 in torque mode).
    log.write_columns(
        tp.JOINT_STATES,
        tp.JOINT_STATE_TYPE,
        _ns(r.enc_t_s),
        {
            "position": r.enc_position_rad,
            "velocity": r.enc_velocity_radps,
            "effort": r.enc_effort_nm,
        },
        names=tp.DRIVE_JOINTS,
    )
    gyro, accel = r.imu_gyro_radps, r.imu_accel_mps2
    q_mount = opted.imu_mount_xyzw()
    if q_mount is not None:
        # v_imu = R^T v_base, R = imu_link's orientation in base_link; rows: v_base @ R.
        rot = frames.matrix_from_quat_xyzw(q_mount)
        gyro, accel = gyro @ rot, accel @ rot
    imu_cols = {f"angular_velocity.{a}": gyro[:, i] for i, a in enumerate("xyz")}
    imu_cols.update({f"linear_acceleration.{a}": accel[:, i] for i, a in enumerate("xyz")})
    if extras is not None and opted.imu_orientation:
        imu_cols.update(extras.imu_orientation(r))
    n_i = r.imu_t_s.shape[0]
    log.write_columns(tp.IMU, tp.IMU_TYPE, _ns(r.imu_t_s), imu_cols, frame_id=tp.IMU_FRAME)
    count += r.enc_t_s.shape[0] + n_i
    if extras is not None and opted.wheel_odom and r.enc_t_s.shape[0]:
        log.write_columns(
            tp.WHEEL_ODOM,
            tp.ODOM_TYPE,
            _ns(r.enc_t_s),
            extras.wheel_odom(r),
            frame_id=tp.ODOM_FRAME,
            child_frame_id=tp.BASE_FRAME,
        )
        count += r.enc_t_s.shape[0]

    t_g = _ns(r.gt_t_s)
    if t_g.shape[0] == 0:
        return count
    log.write_columns(
        tp.TRUE_CASTERS,
        tp.JOINT_STATE_TYPE,
        t_g,
        {"position": r.gt_swivel_rad, "velocity": r.gt_swivel_velocity_radps},
        names=tp.SWIVEL_JOINTS,
    )
    log.write_columns(
        tp.TRUE_COM,
        tp.POINT_TYPE,
        t_g,
        {f"point.{a}": r.gt_com_m[:, i] for i, a in enumerate("xyz")},
        frame_id=tp.BASE_FRAME,
    )
    mounts = mount_positions_m(r.robot)
    for i, wheel in enumerate(WHEELS):
        force = r.gt_contact_force_n[:, i]
        # Torque: moment of the contact force about the wheel's mount point (0 when the
        # wheel is off the floor and the point is undefined).
        arm = np.nan_to_num(r.gt_contact_point_m[:, i] - mounts[i])
        log.write_columns(
            tp.contact_wrench_topic(wheel),
            tp.WRENCH_TYPE,
            t_g,
            _wrench_columns(force, np.cross(arm, force)),
            frame_id=tp.BASE_FRAME,
        )
    return count + t_g.shape[0] * 8

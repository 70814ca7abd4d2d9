"""IMU readings rotated from their sensor frame into base_link (REP 105), before any estimator
sees them. Pure functions, no I/O.

Which transform base_link <- sensor frame applies (`imu_mount`), in this order:
1. the frame is base_link, or the message names none: identity;
2. the log's fixed transforms (/tf_static, unchanging /tf) connect the two frames;
2b. a URDF (--urdf, the log's /robot_description) has the frame as its IMU link;
2c. the frame is base_footprint (REP 120: base_link's axes on a planar robot): identity;
3. the robot description states the mount (`[sensors.imu] mount_rpy_rad`, with `position_m`);
4. the frame is the description's own IMU frame (`imu_link`, axes aligned with base_link);
5. otherwise identity, with a warning (an error when `strict`).

Only the rotation is applied: vectors v_base = R v_sensor (angular velocity, specific force;
the lever arm's omega x (omega x r) and alpha x r terms of a mount away from o' are not added),
their 3x3 covariances R C R^T, and the orientation q_world_base = q_world_sensor * q_sensor_base
(the Imu orientation is the sensor frame's orientation in the world frame).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from amr_tool.datasets import frames, topics
from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.robot import Robot
from amr_tool.datasets.transforms import Transform, resolve
from amr_tool.datasets.urdf_robot import UrdfRobot
from amr_tool.errors import UsageError

FOOTPRINT_FRAME = "base_footprint"  # REP 120

_VECTORS = ("angular_velocity", "linear_acceleration")
_COVARIANCES = ("angular_velocity_covariance", "linear_acceleration_covariance")
_ORIENTATION = tuple(f"orientation.{a}" for a in "xyzw")


@dataclass(frozen=True, slots=True, kw_only=True)
class SensorFrame:
    """The transform used for one sensor topic: base_link <- frame_id.

    source : "identity" (base_link or no frame named), "/tf_static", "/tf" (or both, "+"),
        "robot description", "robot description (imu_link aligned)", "missing (identity
        assumed)".
    rotation_xyzw (4,), translation_m (3,): the transform; warning: set when it was assumed.
    """

    topic: str
    frame_id: str
    source: str
    rotation_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    translation_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    warning: str | None = None

    @property
    def is_identity(self) -> bool:
        return self.rotation_xyzw == (0.0, 0.0, 0.0, 1.0)

    def to_metrics(self) -> dict[str, Any]:
        """Its entry in metrics.json's "sensor_frames"."""
        rpy = frames.rpy_from_quat_xyzw(self.rotation_xyzw)
        return {
            "frame_id": self.frame_id,
            "source": self.source,
            "rotation_xyzw": list(self.rotation_xyzw),
            "rpy_deg": [float(np.degrees(a)) for a in rpy],
            "translation_m": list(self.translation_m),
        }


def imu_mount(
    topic: str,
    frame_id: str,
    tree: Mapping[str, Transform],
    robot: Robot | None,
    *,
    urdf: UrdfRobot | None = None,
    strict: bool = False,
) -> SensorFrame:
    """The transform base_link <- frame_id for the IMU topic (rules in the module docstring;
    a URDF's IMU link, when it is `frame_id`, comes after the log's transforms).

    Raises UsageError when `strict` and no transform is known for a named frame.
    """
    if frame_id in ("", topics.BASE_FRAME):
        return SensorFrame(topic=topic, frame_id=frame_id, source="identity")
    found = resolve(tree, topics.BASE_FRAME, frame_id)
    if found is not None:
        return SensorFrame(
            topic=topic,
            frame_id=frame_id,
            source=found.source or "identity",
            rotation_xyzw=found.rotation_xyzw,
            translation_m=found.translation_m,
        )
    if urdf is not None and urdf.imu_frame == frame_id and urdf.imu_quat_xyzw is not None:
        return SensorFrame(
            topic=topic,
            frame_id=frame_id,
            source="URDF",
            rotation_xyzw=urdf.imu_quat_xyzw,
            translation_m=urdf.imu_position_m or (0.0, 0.0, 0.0),
        )
    if frame_id == FOOTPRINT_FRAME:
        # REP 120: base_footprint is base_link projected on the floor, with base_link's yaw;
        # on a planar robot their axes coincide (the TurtleBot3's IMU is published in it)
        return SensorFrame(topic=topic, frame_id=frame_id, source="REP 120 base_footprint")
    if robot is not None:
        spec = robot.sensors.imu
        if spec.mount_rpy_rad is not None:
            q = frames.quat_xyzw_from_rpy(*spec.mount_rpy_rad)
            return SensorFrame(
                topic=topic,
                frame_id=frame_id,
                source="robot description",
                rotation_xyzw=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
                translation_m=spec.position_m,
            )
        if frame_id == topics.IMU_FRAME:
            return SensorFrame(
                topic=topic,
                frame_id=frame_id,
                source="robot description (imu_link aligned)",
                translation_m=spec.position_m,
            )
    known = sorted({*tree, *(t.parent for t in tree.values())})
    what = (
        f"{topic} is in frame '{frame_id}', and the log has no fixed transform from it to "
        f"{topics.BASE_FRAME} (frames in /tf_static and /tf: {', '.join(known) or 'none'})"
        + ("" if robot is None else ", nor does the robot description state the IMU mount")
    )
    fix = (
        "State the mount in the robot description ([sensors.imu] mount_rpy_rad = [roll, "
        "pitch, yaw] in rad, with position_m), or record /tf_static with the transform"
    )
    if strict:
        raise UsageError(f"{what}. {fix}; without --strict-frames identity is assumed.")
    return SensorFrame(
        topic=topic,
        frame_id=frame_id,
        source="missing (identity assumed)",
        warning=f"{what}: identity assumed (its axes taken as base_link's). {fix}.",
    )


def rotate_vectors(q_base_sensor_xyzw: np.ndarray, v_sensor: np.ndarray) -> np.ndarray:
    """Vectors (N, 3) of sensor axes in base_link axes: R v, R the rotation of the quaternion."""
    r = frames.matrix_from_quat_xyzw(np.asarray(q_base_sensor_xyzw, dtype=float))
    return np.asarray(v_sensor @ r.T)


def rotate_covariances(q_base_sensor_xyzw: np.ndarray, cov_sensor: np.ndarray) -> np.ndarray:
    """Row-major 3x3 covariances (N, 9) of sensor axes in base_link axes: R C R^T."""
    r = frames.matrix_from_quat_xyzw(np.asarray(q_base_sensor_xyzw, dtype=float))
    c = cov_sensor.reshape(-1, 3, 3)
    return np.asarray(np.einsum("ij,njk,lk->nil", r, c, r).reshape(-1, 9))


def rotate_diagonals(q_base_sensor_xyzw: np.ndarray, diag_sensor: np.ndarray) -> np.ndarray:
    """Diagonals (N, 3) of covariances read as their diagonal only (the reader's
    `element_subsets`), in base_link axes: diag(R diag(d) R^T)_i = sum_j R_ij^2 d_j (the
    unread off-diagonal terms taken as zero). A row whose first element is -1 (absent) stays."""
    r = frames.matrix_from_quat_xyzw(np.asarray(q_base_sensor_xyzw, dtype=float))
    out = np.asarray(diag_sensor @ (r**2).T)
    absent = diag_sensor[:, 0] == -1.0
    out[absent] = diag_sensor[absent]
    return out


def base_orientation(q_world_sensor_xyzw: np.ndarray, q_base_sensor_xyzw: np.ndarray) -> np.ndarray:
    """Orientations (N, 4) xyzw of base_link in the world from the sensor frame's (N, 4):
    q_world_base = q_world_sensor * q_sensor_base, q_sensor_base = conj(q_base_sensor)."""
    return frames.quat_xyzw_multiply(
        q_world_sensor_xyzw, frames.quat_xyzw_conjugate(q_base_sensor_xyzw)
    )


def imu_in_base(imu: TopicData, mount: SensorFrame) -> TopicData:
    """The IMU topic with its readings in base_link (frame_id base_link); unchanged when the
    mount's rotation is the identity.

    Rotates angular_velocity and linear_acceleration (all three components must be present),
    their covariances and the orientation when the topic has them. An orientation whose
    covariance[0] is -1 (REP 145: not provided) is rotated too; its values mean nothing.
    """
    if mount.is_identity:
        return imu
    q = np.asarray(mount.rotation_xyzw)
    columns = dict(imu.columns)
    for name in _VECTORS:
        paths = [f"{name}.{a}" for a in "xyz"]
        missing = [p for p in paths if p not in columns]
        if missing:
            raise UsageError(
                f"{imu.topic} must be rotated from frame '{mount.frame_id}' into base_link, "
                f"but {', '.join(missing)} was not read. Read the topic with all three axes."
            )
        v = rotate_vectors(q, np.column_stack([columns[p] for p in paths]))
        columns.update({p: v[:, i] for i, p in enumerate(paths)})
    for name in _COVARIANCES:
        if name in columns:
            c = columns[name]
            columns[name] = rotate_diagonals(q, c) if c.shape[1] == 3 else rotate_covariances(q, c)
    if all(p in columns for p in _ORIENTATION):
        qs = np.column_stack([columns[p] for p in _ORIENTATION])
        qb = base_orientation(qs, q)
        columns.update({p: qb[:, i] for i, p in enumerate(_ORIENTATION)})
    return dataclasses.replace(imu, columns=columns, frame_id=topics.BASE_FRAME)

"""Topic names, frame ids, joint names and metadata keys of amr-tool logs: defined once.

Names follow what a ROS 2 driver stack would publish (REP 105 frames). Ground truth that a real
robot cannot measure lives under `/ground_truth/`, so it is never mistaken for a sensor.
"""

from __future__ import annotations

from dataclasses import dataclass

from amr_tool.datasets.robot import CASTERS, DRIVE_WHEELS, WHEELS, Wheel

LOG_FORMAT_VERSION = 1

# Frames (REP 103/105).
MAP_FRAME = "map"
ODOM_FRAME = "odom"
BASE_FRAME = "base_link"
IMU_FRAME = "imu_link"


def mount_frame(wheel: Wheel) -> str:
    """Frame of a wheel's force sensor: at the mount, axes aligned with base_link."""
    return f"{wheel.label}_mount"


def drive_joint(wheel: Wheel) -> str:
    """Joint name of a drive wheel, as in the URDF and the JointState messages."""
    return {Wheel.RIGHT_DRIVE: "right_wheel_joint", Wheel.LEFT_DRIVE: "left_wheel_joint"}[wheel]


def swivel_joint(wheel: Wheel) -> str:
    return f"{wheel.label}_swivel_joint"


def caster_wheel_joint(wheel: Wheel) -> str:
    return f"{wheel.label}_wheel_joint"


DRIVE_JOINTS: tuple[str, ...] = tuple(drive_joint(w) for w in DRIVE_WHEELS)
SWIVEL_JOINTS: tuple[str, ...] = tuple(swivel_joint(w) for w in CASTERS)

# Sensor topics: what a real robot of this kind records.
JOINT_STATES = "/joint_states"  # sensor_msgs/msg/JointState: encoders; effort = commanded torque
IMU = "/imu/data"  # sensor_msgs/msg/Imu, frame imu_link
WHEEL_ODOM = "/odom"  # nav_msgs/msg/Odometry: a robot's own odometry, if it publishes one
# sensor_msgs/msg/JointState: swivel encoders (position, rad), read only when the robot
# description says it has them (`sensors.swivel_encoders`); SWIVEL_JOINTS names.
CASTER_JOINT_STATES = "/caster_joint_states"


def mount_wrench_topic(wheel: Wheel) -> str:
    """geometry_msgs/msg/WrenchStamped: force the wheel assembly applies to the chassis."""
    return f"/wheel_mounts/{wheel.label}/wrench"


MOUNT_WRENCHES: tuple[str, ...] = tuple(mount_wrench_topic(w) for w in WHEELS)

# The controller's reference trajectory (nav_msgs/msg/Odometry in odom, child base_link).
REFERENCE = "/controller/reference"

# Simulator ground truth.
TRUE_ODOM = "/ground_truth/odom"  # nav_msgs/msg/Odometry, map -> base_link
TRUE_CASTERS = "/ground_truth/caster_joint_states"  # sensor_msgs/msg/JointState, swivel angles
TRUE_COM = "/ground_truth/com"  # geometry_msgs/msg/PointStamped, whole-robot CoM in base_link


def contact_wrench_topic(wheel: Wheel) -> str:
    """geometry_msgs/msg/WrenchStamped: true ground contact force on the wheel, base_link axes."""
    return f"/ground_truth/contacts/{wheel.label}/wrench"


TRUE_CONTACTS: tuple[str, ...] = tuple(contact_wrench_topic(w) for w in WHEELS)

JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
IMU_TYPE = "sensor_msgs/msg/Imu"
WRENCH_TYPE = "geometry_msgs/msg/WrenchStamped"
ODOM_TYPE = "nav_msgs/msg/Odometry"
POINT_TYPE = "geometry_msgs/msg/PointStamped"
TF_TYPE = "tf2_msgs/msg/TFMessage"

# Transforms (tf2): /tf_static holds the fixed ones (latched; a log may hold several messages),
# /tf the moving ones; a /tf transform that never changes counts as fixed.
TF = "/tf"
TF_STATIC = "/tf_static"

TOPIC_TYPES: dict[str, str] = {
    JOINT_STATES: JOINT_STATE_TYPE,
    IMU: IMU_TYPE,
    CASTER_JOINT_STATES: JOINT_STATE_TYPE,
    WHEEL_ODOM: ODOM_TYPE,
    REFERENCE: ODOM_TYPE,
    TRUE_ODOM: ODOM_TYPE,
    TRUE_CASTERS: JOINT_STATE_TYPE,
    TRUE_COM: POINT_TYPE,
    **{t: WRENCH_TYPE for t in MOUNT_WRENCHES},
    **{t: WRENCH_TYPE for t in TRUE_CONTACTS},
}

# MCAP metadata record names. Each record is a str -> str map.
META_RUN = "amr_tool.run"  # tool_version, log_format_version, seed, created_by
META_ROBOT = "amr_tool.robot"  # {"toml": robot description text}
META_SCENARIO = "amr_tool.scenario"  # {"json": scenario configuration}
META_CONTROLLER = "amr_tool.controller"  # {"json": controller configuration}
# {"json": the true sensors of a simulated run whose wheels or IMU differ from its description}
META_TRUTH = "amr_tool.truth"
URDF_ATTACHMENT = "robot.urdf"


@dataclass(frozen=True, slots=True)
class TopicMap:
    """Maps this tool's canonical topic names onto the names a given bag uses."""

    renames: tuple[tuple[str, str], ...] = ()

    def actual(self, canonical: str) -> str:
        return dict(self.renames).get(canonical, canonical)

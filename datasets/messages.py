"""ROS 2 Humble message definitions (`ros2msg` schema text) of the five types amr-tool logs.

Each schema is the main definition, then for every dependency (depth first, in order of first
use) a line of 80 `=` signs, a line `MSG: pkg/Name` and its fields: the form rosbag2, rosbags,
Foxglove and rerun read. Field lists are the Humble `.msg` files without their comments.
"""

from __future__ import annotations

from amr_tool.datasets import topics

_SEPARATOR = "=" * 80

# Field lists of every type involved, keyed by the short `pkg/Name` used inside definitions.
_FIELDS: dict[str, str] = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n",
    "geometry_msgs/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
    "geometry_msgs/PoseWithCovariance": "geometry_msgs/Pose pose\nfloat64[36] covariance\n",
    "geometry_msgs/Twist": "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n",
    "geometry_msgs/TwistWithCovariance": "geometry_msgs/Twist twist\nfloat64[36] covariance\n",
    "geometry_msgs/Wrench": "geometry_msgs/Vector3 force\ngeometry_msgs/Vector3 torque\n",
    "geometry_msgs/WrenchStamped": "std_msgs/Header header\ngeometry_msgs/Wrench wrench\n",
    "geometry_msgs/PointStamped": "std_msgs/Header header\ngeometry_msgs/Point point\n",
    "sensor_msgs/JointState": (
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
        "float64[] effort\n"
    ),
    "sensor_msgs/Imu": (
        "std_msgs/Header header\ngeometry_msgs/Quaternion orientation\n"
        "float64[9] orientation_covariance\ngeometry_msgs/Vector3 angular_velocity\n"
        "float64[9] angular_velocity_covariance\ngeometry_msgs/Vector3 linear_acceleration\n"
        "float64[9] linear_acceleration_covariance\n"
    ),
    "geometry_msgs/Transform": (
        "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n"
    ),
    "geometry_msgs/TransformStamped": (
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n"
    ),
    "tf2_msgs/TFMessage": "geometry_msgs/TransformStamped[] transforms\n",
    "nav_msgs/Odometry": (
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
        "geometry_msgs/TwistWithCovariance twist\n"
    ),
}


def _short(msgtype: str) -> str:
    """`sensor_msgs/msg/Imu` -> `sensor_msgs/Imu`."""
    pkg, _, name = msgtype.split("/")
    return f"{pkg}/{name}"


def _dependencies(short: str) -> list[str]:
    """Complex types `short` uses, depth first, each once, in order of first use."""
    seen: list[str] = []

    def visit(name: str) -> None:
        for line in _FIELDS[name].splitlines():
            ftype = line.split()[0].split("[")[0]
            if "/" in ftype and ftype not in seen:
                seen.append(ftype)
                visit(ftype)

    visit(short)
    return seen


def msgdef(msgtype: str) -> str:
    """The `ros2msg` schema text of `msgtype` (e.g. `sensor_msgs/msg/Imu`)."""
    short = _short(msgtype)
    parts = [_FIELDS[short]]
    for dep in _dependencies(short):
        parts.append(f"{_SEPARATOR}\nMSG: {dep}\n{_FIELDS[dep]}")
    return "".join(parts)


MESSAGE_TYPES: tuple[str, ...] = (
    topics.JOINT_STATE_TYPE,
    topics.IMU_TYPE,
    topics.WRENCH_TYPE,
    topics.ODOM_TYPE,
    topics.POINT_TYPE,
)

MSGDEFS: dict[str, str] = {t: msgdef(t) for t in (*MESSAGE_TYPES, topics.TF_TYPE)}

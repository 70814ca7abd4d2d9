"""From a read `Log` to the `AnalysisInputs` every estimator takes (no I/O).

Topics are looked up under the names `TopicMap` gives (canonical name -> the bag's name);
`discover_topics` finds the IMU, the encoders' JointState and the robot's odometry by message
type when the log lacks their canonical names and no map names them (docs/LOG_FORMAT.md,
"Topics found by type"). The robot description comes from the given `Robot` (``--robot``) or
else the log's metadata record `topics.META_ROBOT` {"toml": ...}; the scenario and controller
configurations from their JSON metadata records.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from amr_tool.datasets import topics
from amr_tool.datasets.logdata import Log, TopicData
from amr_tool.datasets.robot import WHEELS, Robot, parse_robot
from amr_tool.datasets.transforms import fixed_transforms
from amr_tool.datasets.urdf_robot import (
    ROBOT_DESCRIPTION_TOPIC,
    STRING_TYPE,
    UrdfRobot,
    parse_urdf,
)
from amr_tool.errors import LogReadError, UsageError
from amr_tool.estimators.base import AnalysisInputs
from amr_tool.estimators.sensor_frames import SensorFrame, imu_in_base, imu_mount

# Fields no estimator and no recording panel reads: left out by the reader (an hour's
# Odometry and Imu covariances are 0.7 GB of memory; the odometry's out-of-plane components
# another ~40 MB). The robot is planar: yaw comes from the odometry's quaternion. The IMU's
# three axes and its orientation are read: an IMU mounted rotated has base_link's yaw rate on
# another axis (`estimators/sensor_frames.py` rotates them into base_link). Of the
# covariances the EKF uses (`EkfOptions.covariance = "message"`) only the diagonal elements
# it needs are read (`datasets/mcap/decode.element_subsets`): the twist's linear x and angular
# z variances, and the diagonals of the IMU's angular-velocity and orientation covariances
# (element 0 also says "absent" when it is -1).
TWIST_VARIANCE_ELEMENTS = (0, 35)  # twist.covariance (6x6 row-major): var(v_x), var(omega_z)
IMU_DIAGONAL_ELEMENTS = (0, 4, 8)  # a 3x3 row-major covariance's diagonal
UNREAD_FIELDS = (
    "pose.covariance",
    "twist.covariance[0,35]",
    "orientation_covariance[0,4,8]",
    "angular_velocity_covariance[0,4,8]",
    "linear_acceleration_covariance",
    "pose.pose.position.z",
    "twist.twist.linear.y",
    "twist.twist.linear.z",
    "twist.twist.angular.x",
    "twist.twist.angular.y",
)


def canonical_topics() -> tuple[str, ...]:
    """Every topic name `inputs_from_log` looks for, in canonical form."""
    return (
        topics.JOINT_STATES,
        topics.IMU,
        topics.WHEEL_ODOM,
        topics.CASTER_JOINT_STATES,
        *topics.MOUNT_WRENCHES,
        topics.REFERENCE,
        topics.TRUE_ODOM,
        topics.TRUE_CASTERS,
        topics.TRUE_COM,
        *topics.TRUE_CONTACTS,
        topics.TF_STATIC,
        topics.TF,
    )


# The canonical topics found by message type when the log lacks them, in assignment order.
DISCOVERED_TOPICS: tuple[tuple[str, str], ...] = (
    (topics.IMU, topics.IMU_TYPE),
    (topics.JOINT_STATES, topics.JOINT_STATE_TYPE),
    (topics.WHEEL_ODOM, topics.ODOM_TYPE),
)
_TRUTH_WORDS = frozenset({"gt", "truth"})


@dataclass(frozen=True, slots=True, kw_only=True)
class TopicAssignment:
    """Which of the log's topics each canonical topic is read from, and how it was found.

    entries : (canonical, actual, how) for every canonical topic the log has, `canonical_topics`
        order; how is "name" (the log uses the canonical name), "map" (a topic map names it) or
        "type" (`discover_topics` found it by message type).
    """

    entries: tuple[tuple[str, str, str], ...] = ()

    @property
    def found_by_name_only(self) -> bool:
        """True when every topic was found under its canonical name (nothing to report)."""
        return all(how == "name" for _, _, how in self.entries)

    def topic_map(self, given: topics.TopicMap) -> topics.TopicMap:
        """`given` with the topics found by type added: the map `inputs_from_log` reads by."""
        renames = dict(given.renames)
        renames.update((c, a) for c, a, how in self.entries if how == "type")
        return topics.TopicMap(renames=tuple(sorted(renames.items())))

    def to_metrics(self) -> dict[str, dict[str, str]]:
        """canonical -> {"topic": the log's name, "found_by": how}, as metrics.json holds it."""
        return {c: {"topic": a, "found_by": how} for c, a, how in self.entries}

    def describe(self) -> str:
        """One console line on the topics not found under their canonical names."""
        parts = [f"{c} = {a} (by {how})" for c, a, how in self.entries if how != "name"]
        return "topics: " + ", ".join(parts)


def is_ground_truth_topic(name: str) -> bool:
    """True for `/ground_truth/...` and names with a word like gt, truth or ground_truth."""
    lowered = name.lower()
    if "ground_truth" in lowered or "groundtruth" in lowered:
        return True
    return any(word in _TRUTH_WORDS for word in re.split(r"[^a-z0-9]+", lowered))


def carries_wheel_joints(names: Sequence[str], wheel_joints: Sequence[str]) -> bool:
    """True when `names` holds all of `wheel_joints`, or a right and a left wheel by name (as
    the EKF finds them: "right"/"left" and "wheel" in the joint name)."""
    if all(j in names for j in wheel_joints):
        return True
    lowered = [n.lower() for n in names]
    return all(any(side in n and "wheel" in n for n in lowered) for side in ("right", "left"))


def discovery_candidates(
    scan_topics: Mapping[str, str], topic_map: topics.TopicMap
) -> dict[str, tuple[str, ...]]:
    """Per canonical topic to be found by type (absent, not in `topic_map`): the log's topics
    of its message type that are neither ground truth nor read as another canonical topic.

    scan_topics : topic -> message type, every channel of the log.
    """
    mapped = dict(topic_map.renames)
    taken = {mapped.get(c, c) for c in canonical_topics()}
    out = {}
    for canonical, msgtype in DISCOVERED_TOPICS:
        if canonical in mapped or canonical in scan_topics:
            continue
        out[canonical] = tuple(
            sorted(
                t
                for t, kind in scan_topics.items()
                if kind == msgtype and t not in taken and not is_ground_truth_topic(t)
            )
        )
    return out


def discover_topics(
    scan_topics: Mapping[str, str],
    topic_map: topics.TopicMap,
    *,
    wheel_joints: Sequence[str] = topics.DRIVE_JOINTS,
    joint_names: Mapping[str, Sequence[str]] | None = None,
) -> TopicAssignment:
    """Assign the log's topics to canonical names: map first, then name, then message type.

    scan_topics : topic -> message type, every channel of the log (`Log.topic_types`).
    wheel_joints : the drive wheels' joint names (the EKF's right_joint/left_joint).
    joint_names : JointState topic -> its joint names, where known; a JointState candidate is
        kept when its names are unknown or `carries_wheel_joints`.
    Raises UsageError when a canonical topic has two or more candidates.
    """
    mapped = dict(topic_map.renames)
    found: dict[str, tuple[str, str]] = {}
    for canonical in canonical_topics():
        if canonical in mapped:
            if mapped[canonical] in scan_topics:
                found[canonical] = (mapped[canonical], "map")
        elif canonical in scan_topics:
            found[canonical] = (canonical, "name")
    names = joint_names if joint_names is not None else {}
    for canonical, candidates in discovery_candidates(scan_topics, topic_map).items():
        if canonical == topics.JOINT_STATES:
            candidates = tuple(
                t
                for t in candidates
                if t not in names or carries_wheel_joints(names[t], wheel_joints)
            )
        if len(candidates) == 1:
            found[canonical] = (candidates[0], "type")
        elif candidates:
            msgtype = scan_topics[candidates[0]]
            raise UsageError(
                f"The log has no {canonical} and {len(candidates)} {msgtype} topics that could "
                f"stand for it: {', '.join(candidates)}. amr-tool cannot tell which one to "
                f"read; name it in a topic map (--topics FILE with [topics] "
                f'"{canonical}" = "{candidates[0]}", or the [topics] table of --config).'
            )
    return TopicAssignment(entries=tuple((c, *found[c]) for c in canonical_topics() if c in found))


def _json_record(log: Log, name: str) -> dict[str, Any] | None:
    record = log.metadata.get(name)
    if record is None or "json" not in record:
        return None
    try:
        value = json.loads(record["json"])
    except json.JSONDecodeError as exc:
        raise LogReadError(
            log.path,
            f"its metadata record '{name}' is not valid JSON ({exc})",
            "Rewrite the log, or remove that record.",
        ) from None
    return value if isinstance(value, dict) else {"value": value}


def robot_from_log(log: Log) -> Robot | None:
    """The robot description stored in the log's metadata, or None."""
    record = log.metadata.get(topics.META_ROBOT)
    if record is None or "toml" not in record:
        return None
    return parse_robot(record["toml"], f"{log.path} (metadata record {topics.META_ROBOT})")


def inputs_from_log(
    log: Log,
    robot: Robot | None,
    topic_map: topics.TopicMap,
    *,
    reference_topic: str | None = None,
    reference_time_offset_s: float = 0.0,
    urdf: UrdfRobot | None = None,
    strict_frames: bool = False,
) -> AnalysisInputs:
    """Map a log's topics onto canonical names; `robot` (if given) wins over the log's own.

    reference_topic : a pose topic for the trajectory metrics (`reference_pose`); UsageError
    when the log lacks it or it holds no pose; reference_time_offset_s : its stamps minus
    the encoders' clock (s), taken off its stamps. urdf : a URDF robot (--urdf, or the log's
    /robot_description that the caller parsed: `urdf_from_log`).

    The IMU's readings are rotated from its header.frame_id into base_link
    (`sensor_frames.imu_mount`: the log's fixed transforms, else the description's mount); a
    named frame without a transform is a warning with identity assumed, or, with
    `strict_frames`, a UsageError.
    """
    from amr_tool.estimators.reference_pose import reference_trajectory

    def get(canonical: str) -> TopicData | None:
        return log.get(topic_map.actual(canonical))

    if robot is None:
        robot = robot_from_log(log)
    imu = get(topics.IMU)
    mounts: tuple[SensorFrame, ...] = ()
    if imu is not None:
        tree = fixed_transforms(get(topics.TF_STATIC), get(topics.TF))
        mount = imu_mount(imu.topic, imu.frame_id, tree, robot, urdf=urdf, strict=strict_frames)
        imu = imu_in_base(imu, mount)
        mounts = (mount,)

    wrenches = {w: d for w in WHEELS if (d := get(topics.mount_wrench_topic(w))) is not None}
    contacts = {w: d for w in WHEELS if (d := get(topics.contact_wrench_topic(w))) is not None}
    robot = robot if robot is not None else robot_from_log(log)
    # Swivel angles are a sensor only on a robot that says it has swivel encoders.
    swivels = robot is not None and robot.sensors.swivel_encoders
    return AnalysisInputs(
        robot=robot,
        joint_states=get(topics.JOINT_STATES),
        imu=imu,
        wheel_odom=get(topics.WHEEL_ODOM),
        caster_joint_states=get(topics.CASTER_JOINT_STATES) if swivels else None,
        mount_wrenches=wrenches,
        reference=get(topics.REFERENCE),
        true_odom=get(topics.TRUE_ODOM),
        true_casters=get(topics.TRUE_CASTERS),
        true_com=get(topics.TRUE_COM),
        true_contacts=contacts,
        scenario=_json_record(log, topics.META_SCENARIO),
        controller=_json_record(log, topics.META_CONTROLLER),
        run=log.metadata.get(topics.META_RUN),
        pose_reference=(
            reference_trajectory(log, reference_topic).shifted(reference_time_offset_s)
            if reference_topic is not None
            else None
        ),
        urdf=urdf,
        sensor_frames=mounts,
    )


def has_robot_description_topic(topic_types: Mapping[str, str]) -> bool:
    """True when the log has a std_msgs/String `/robot_description` (a latched URDF)."""
    kind = topic_types.get(ROBOT_DESCRIPTION_TOPIC)
    return kind is not None and kind.replace("/msg/", "/") == STRING_TYPE.replace("/msg/", "/")


def urdf_from_text(text: str | None, log_path: str) -> UrdfRobot | None:
    """The URDF robot of a log's /robot_description text (None when it had no message)."""
    if text is None:
        return None
    return parse_urdf(text, f"{log_path} (topic {ROBOT_DESCRIPTION_TOPIC})")


def parse_topic_map(text: str, origin: str = "<string>") -> topics.TopicMap:
    """Parse a topic map: a TOML `[topics]` table, canonical name -> the bag's name.

    Example::

        [topics]
        "/imu/data" = "/imu"
        "/joint_states" = "/wheel_encoders"

    Unknown tables, unknown canonical names and non-string values are errors.
    """
    import tomllib

    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"Topic map {origin} is not valid TOML: {exc}.") from None
    extra = sorted(set(table) - {"topics"})
    if extra:
        raise UsageError(
            f"Topic map {origin}: unknown table or key '{extra[0]}'; the file holds one [topics] "
            "table of canonical name = actual name."
        )
    return topic_map_from_table(table.get("topics", {}), f"Topic map {origin}")


def topic_map_from_table(renames: Mapping[str, Any], origin: str) -> topics.TopicMap:
    """A topic map from a parsed `[topics]` table; `origin` begins the error messages."""
    known = set(canonical_topics())
    for canonical, actual in renames.items():
        if canonical not in known:
            raise UsageError(
                f"{origin}: '{canonical}' is not a topic amr-tool reads; known: "
                f"{', '.join(sorted(known))}."
            )
        if not isinstance(actual, str) or not actual:
            raise UsageError(f"{origin}: the value for '{canonical}' must be a topic name string.")
    return topics.TopicMap(renames=tuple(sorted(renames.items())))

"""From a read `Log` to the `AnalysisInputs` every estimator takes (no I/O).

Topics are looked up under the names `TopicMap` gives (canonical name -> the bag's name). The
robot description comes from the given `Robot` (``--robot``) or else the log's metadata record
`topics.META_ROBOT` {"toml": ...}; the scenario and controller configurations from their JSON
metadata records.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

from amr_tool.datasets import topics
from amr_tool.datasets.logdata import Log, TopicData
from amr_tool.datasets.robot import WHEELS, Robot, parse_robot
from amr_tool.errors import LogReadError, UsageError
from amr_tool.estimators.base import AnalysisInputs

# Fields no estimator and no recording panel reads: left out by the reader (an hour's
# Odometry and Imu covariances are 0.7 GB of memory; the IMU's orientation, the out-of-plane
# rates and accelerations and the odometry's out-of-plane components another ~75 MB). The
# robot is planar: yaw comes from the odometry's quaternion, rates about z, accelerations in x-y.
UNREAD_FIELDS = (
    "pose.covariance",
    "twist.covariance",
    "orientation_covariance",
    "angular_velocity_covariance",
    "linear_acceleration_covariance",
    "orientation.x",
    "orientation.y",
    "orientation.z",
    "orientation.w",
    "angular_velocity.x",
    "angular_velocity.y",
    "linear_acceleration.z",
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
        *topics.MOUNT_WRENCHES,
        topics.REFERENCE,
        topics.TRUE_ODOM,
        topics.TRUE_CASTERS,
        topics.TRUE_COM,
        *topics.TRUE_CONTACTS,
    )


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


def inputs_from_log(log: Log, robot: Robot | None, topic_map: topics.TopicMap) -> AnalysisInputs:
    """Map a log's topics onto canonical names; `robot` (if given) wins over the log's own."""

    def get(canonical: str) -> TopicData | None:
        return log.get(topic_map.actual(canonical))

    wrenches = {w: d for w in WHEELS if (d := get(topics.mount_wrench_topic(w))) is not None}
    contacts = {w: d for w in WHEELS if (d := get(topics.contact_wrench_topic(w))) is not None}
    return AnalysisInputs(
        robot=robot if robot is not None else robot_from_log(log),
        joint_states=get(topics.JOINT_STATES),
        imu=get(topics.IMU),
        wheel_odom=get(topics.WHEEL_ODOM),
        mount_wrenches=wrenches,
        reference=get(topics.REFERENCE),
        true_odom=get(topics.TRUE_ODOM),
        true_casters=get(topics.TRUE_CASTERS),
        true_com=get(topics.TRUE_COM),
        true_contacts=contacts,
        scenario=_json_record(log, topics.META_SCENARIO),
        controller=_json_record(log, topics.META_CONTROLLER),
        run=log.metadata.get(topics.META_RUN),
    )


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

"""inputs_from_log and the topic map: remapping, robot precedence, metadata, rejected keys."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.logdata import Log, TopicData
from amr_tool.datasets.robot import thesis_robot
from amr_tool.errors import UsageError
from amr_tool.estimators.inputs import inputs_from_log, parse_topic_map


def _topic(name: str, msgtype: str, n: int = 3) -> TopicData:
    t = np.arange(n, dtype=np.int64)
    return TopicData(topic=name, msgtype=msgtype, log_time_ns=t, stamp_ns=t)


def _log(**metadata: dict[str, str]) -> Log:
    data = {
        "/imu": _topic("/imu", topics.IMU_TYPE),
        topics.JOINT_STATES: _topic(topics.JOINT_STATES, topics.JOINT_STATE_TYPE),
        topics.WHEEL_ODOM: _topic(topics.WHEEL_ODOM, topics.ODOM_TYPE, 0),  # empty: absent
    }
    return Log(
        path="x.mcap",
        topics=data,
        topic_types={k: v.msgtype for k, v in data.items()},
        metadata=dict(metadata),
    )


def test_topic_map_renames_and_empty_topics_are_absent() -> None:
    tm = parse_topic_map('[topics]\n"/imu/data" = "/imu"\n')
    inputs = inputs_from_log(_log(), None, tm)
    assert inputs.imu is not None and inputs.imu.topic == "/imu"
    assert inputs.joint_states is not None
    assert inputs.wheel_odom is None and inputs.true_odom is None
    assert inputs_from_log(_log(), None, topics.TopicMap()).imu is None


def test_robot_from_metadata_unless_given() -> None:
    robot = thesis_robot()
    scenario = {"kind": "synthetic", "duration_s": 5.0}
    log = _log(
        **{
            topics.META_ROBOT: {"toml": robot.source},
            topics.META_SCENARIO: {"json": json.dumps(scenario)},
        }
    )
    inputs = inputs_from_log(log, None, topics.TopicMap())
    assert inputs.robot == robot
    assert inputs.scenario == scenario and inputs.controller is None
    other = dataclasses.replace(robot, name="x")
    assert inputs_from_log(log, other, topics.TopicMap()).robot.name == "x"  # type: ignore[union-attr]


@pytest.mark.parametrize(
    "text",
    [
        '[topics]\n"/not/a/topic" = "/imu"\n',
        '[topics]\n"/imu/data" = 3\n',
        '[remap]\n"/imu/data" = "/imu"\n',
        "[topics\n",
    ],
)
def test_bad_topic_maps_are_rejected(text: str) -> None:
    with pytest.raises(UsageError):
        parse_topic_map(text, "map.toml")


def test_caster_joint_states_are_read_only_with_swivel_encoders() -> None:
    """/caster_joint_states is a sensor only on a robot whose description says it has swivel
    encoders; otherwise the analysis does not read it at all."""
    log = _log()
    log.topics[topics.CASTER_JOINT_STATES] = _topic(
        topics.CASTER_JOINT_STATES, topics.JOINT_STATE_TYPE
    )
    plain = thesis_robot()
    assert inputs_from_log(log, plain, topics.TopicMap()).caster_joint_states is None
    with_encoders = dataclasses.replace(
        plain, sensors=dataclasses.replace(plain.sensors, swivel_encoders=True)
    )
    read = inputs_from_log(log, with_encoders, topics.TopicMap()).caster_joint_states
    assert read is not None and read.topic == topics.CASTER_JOINT_STATES

"""The MCAP package (`datasets/mcap/`) against independent readers and encoders: mcap,
mcap_ros2 (its writer and decoder), rosbags."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as Ros2Writer
from rosbags.rosbag2.storage_mcap import McapReader
from rosbags.typesys import Stores, get_typestore

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import (
    LogWriter,
    read_log,
    scan_log,
    summarize_times,
)
from amr_tool.datasets.messages import MSGDEFS
from amr_tool.errors import LogReadError, UsageError

TURTLEBOT = Path("/work/shared/data/turtlebot3/turtlebot3.mcap")
T0 = 1_700_000_000_123_456_789
FRAMES = ["", "a", "ab", "abc", "abcd", "abcde", "abcdef", "abcdefg", "base_link", "größe_帧"]


def _raw_messages(path: Path) -> list[tuple[str, int, bytes]]:
    """(topic, log_time, payload) through mcap's own indexed reader."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        return [(c.topic, m.log_time, m.data) for _, c, m in reader.iter_messages()]


def _decoded(path: Path) -> dict[str, list[Any]]:
    """Decoded messages per topic through mcap_ros2's decoder."""
    out: dict[str, list[Any]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append(msg)
    return out


def _header(t_ns: int, frame: str) -> dict[str, Any]:
    return {"stamp": {"sec": t_ns // 10**9, "nanosec": t_ns % 10**9}, "frame_id": frame}


def _vec(v: Any) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _encode_all(msgtype: str, msgs: list[dict[str, Any]]) -> list[bytes]:
    """CDR payloads of `msgs` as mcap_ros2's writer encodes them."""
    buf = io.BytesIO()
    writer = Ros2Writer(buf)
    schema = writer.register_msgdef(msgtype, MSGDEFS[msgtype])
    for k, msg in enumerate(msgs):
        writer.write_message("/x", schema, msg, log_time=k)
    writer.finish()
    buf.seek(0)
    return [m.data for _, _, m in make_reader(buf).iter_messages(log_time_order=True)]


def _encode(msgtype: str, msg: dict[str, Any]) -> bytes:
    (data,) = _encode_all(msgtype, [msg])
    return data


def _cols(prefix: str, values: Any, axes: str = "xyz") -> dict[str, float]:
    """Columns `prefix.x`, `prefix.y`, ... of one message."""
    return {f"{prefix}.{a}": float(v) for a, v in zip(axes, values, strict=True)}


def _write_one(
    w: LogWriter, topic: str, msgtype: str, t_ns: int, columns: dict[str, Any], **kw: Any
) -> None:
    """One message through `write_columns` (each column one row)."""
    rows = {k: np.asarray(v, dtype=float)[None] for k, v in columns.items()}
    w.write_columns(topic, msgtype, np.array([t_ns]), rows, **kw)


def _write_every_type(path: Path, rng: np.random.Generator) -> list[tuple[str, str, dict]]:
    """One message of each type and layout per frame_id; returns (topic, type, ros dict)."""
    written: list[tuple[str, str, dict]] = []
    with LogWriter(path) as w:
        t = T0
        for i, frame in enumerate(FRAMES):
            child = FRAMES[-1 - i]
            t += 10_000_000
            f, tq = rng.normal(size=3), rng.normal(size=3)
            wrench = {**_cols("wrench.force", f), **_cols("wrench.torque", tq)}
            _write_one(w, f"/w{i}", topics.WRENCH_TYPE, t, wrench, frame_id=frame)
            written.append(
                (
                    f"/w{i}",
                    topics.WRENCH_TYPE,
                    {"header": _header(t, frame), "wrench": {"force": _vec(f), "torque": _vec(tq)}},
                )
            )
            p = rng.normal(size=3)
            _write_one(w, f"/p{i}", topics.POINT_TYPE, t, _cols("point", p), frame_id=frame)
            written.append(
                (f"/p{i}", topics.POINT_TYPE, {"header": _header(t, frame), "point": _vec(p)})
            )
            gyro, acc, quat = rng.normal(size=3), rng.normal(size=3), rng.normal(size=4)
            covs = [rng.normal(size=9) for _ in range(3)]
            imu = {
                **_cols("orientation", quat, "xyzw"),
                "orientation_covariance": covs[0],
                **_cols("angular_velocity", gyro),
                "angular_velocity_covariance": covs[1],
                **_cols("linear_acceleration", acc),
                "linear_acceleration_covariance": covs[2],
            }
            _write_one(w, f"/i{i}", topics.IMU_TYPE, t, imu, frame_id=frame)
            written.append(
                (
                    f"/i{i}",
                    topics.IMU_TYPE,
                    {
                        "header": _header(t, frame),
                        "orientation": dict(zip("xyzw", map(float, quat), strict=True)),
                        "orientation_covariance": covs[0].tolist(),
                        "angular_velocity": _vec(gyro),
                        "angular_velocity_covariance": covs[1].tolist(),
                        "linear_acceleration": _vec(acc),
                        "linear_acceleration_covariance": covs[2].tolist(),
                    },
                )
            )
            pos, q, lin, ang = (rng.normal(size=k) for k in (3, 4, 3, 3))
            pc, tc = rng.normal(size=36), rng.normal(size=36)
            odom = {
                **_cols("pose.pose.position", pos),
                **_cols("pose.pose.orientation", q, "xyzw"),
                "pose.covariance": pc,
                **_cols("twist.twist.linear", lin),
                **_cols("twist.twist.angular", ang),
                "twist.covariance": tc,
            }
            _write_one(w, f"/o{i}", topics.ODOM_TYPE, t, odom, frame_id=frame, child_frame_id=child)
            written.append(
                (
                    f"/o{i}",
                    topics.ODOM_TYPE,
                    {
                        "header": _header(t, frame),
                        "child_frame_id": child,
                        "pose": {
                            "pose": {
                                "position": _vec(pos),
                                "orientation": dict(zip("xyzw", map(float, q), strict=True)),
                            },
                            "covariance": pc.tolist(),
                        },
                        "twist": {
                            "twist": {"linear": _vec(lin), "angular": _vec(ang)},
                            "covariance": tc.tolist(),
                        },
                    },
                )
            )
            for n_joints in (0, 1, 2, 4):
                names = [f"j{k}" * (k + 1) for k in range(n_joints)]
                pos_j = rng.normal(size=n_joints)
                vel = rng.normal(size=n_joints) if i % 2 else np.zeros(0)
                eff = rng.normal(size=n_joints)
                topic = f"/j{i}_{n_joints}"
                joints = {"position": pos_j, "velocity": vel, "effort": eff}
                _write_one(
                    w, topic, topics.JOINT_STATE_TYPE, t, joints, frame_id=frame, names=names
                )
                written.append(
                    (
                        topic,
                        topics.JOINT_STATE_TYPE,
                        {
                            "header": _header(t, frame),
                            "name": names,
                            "position": pos_j.tolist(),
                            "velocity": vel.tolist(),
                            "effort": eff.tolist(),
                        },
                    )
                )
    return written


def test_schemas_are_the_ros2_humble_definitions() -> None:
    store = get_typestore(Stores.ROS2_HUMBLE)
    for msgtype, text in MSGDEFS.items():
        reference, _ = store.generate_msgdef(msgtype, ros_version=2)
        assert text == reference, msgtype


def test_hand_packed_cdr_is_byte_identical_to_mcap_ros2(tmp_path: Path) -> None:
    path = tmp_path / "all.mcap"
    written = _write_every_type(path, np.random.default_rng(1))
    raw = {topic: data for topic, _, data in _raw_messages(path)}
    assert len(raw) == len(written)
    for topic, msgtype, msg in written:
        assert raw[topic] == _encode(msgtype, msg), topic


def test_bulk_packing_of_many_rows_and_defaults_is_byte_identical_to_mcap_ros2(
    tmp_path: Path,
) -> None:
    rng = np.random.default_rng(2)
    n = 50
    t = T0 + np.arange(n) * 5_000_000
    force, torque = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    pos, vel = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    q = rng.normal(size=(n, 4))
    bulk = tmp_path / "bulk.mcap"
    with LogWriter(bulk) as w:
        cols = {f"wrench.force.{a}": force[:, i] for i, a in enumerate("xyz")}
        cols.update({f"wrench.torque.{a}": torque[:, i] for i, a in enumerate("xyz")})
        w.write_columns("/w", topics.WRENCH_TYPE, t, cols, frame_id="abc")
        w.write_columns(
            "/j",
            topics.JOINT_STATE_TYPE,
            t,
            {"position": pos, "velocity": vel},
            names=("l", "rr", "sss"),
        )
        odom = {f"pose.pose.position.{a}": pos[:, i] for i, a in enumerate("xyz")}
        odom.update({f"pose.pose.orientation.{a}": q[:, i] for i, a in enumerate("xyzw")})
        odom.update({f"twist.twist.linear.{a}": vel[:, i] for i, a in enumerate("xyz")})
        odom.update({f"twist.twist.angular.{a}": force[:, i] for i, a in enumerate("xyz")})
        w.write_columns(
            "/o", topics.ODOM_TYPE, t, odom, frame_id="odom", child_frame_id="base_link"
        )
        imu = {f"angular_velocity.{a}": vel[:, i] for i, a in enumerate("xyz")}
        imu.update({f"linear_acceleration.{a}": force[:, i] for i, a in enumerate("xyz")})
        w.write_columns("/i", topics.IMU_TYPE, t, imu, frame_id="imu_link")

    # The same messages as ROS dicts; the columns not given are the writer's defaults: zero,
    # a unit quaternion's w, and for Imu orientation_covariance[0] = -1 (no orientation).
    quat = [dict(zip("xyzw", map(float, v), strict=True)) for v in q]
    zeros9, zeros36 = [0.0] * 9, [0.0] * 36
    expected = {
        "/w": (
            topics.WRENCH_TYPE,
            [
                {
                    "header": _header(int(t[k]), "abc"),
                    "wrench": {"force": _vec(force[k]), "torque": _vec(torque[k])},
                }
                for k in range(n)
            ],
        ),
        "/j": (
            topics.JOINT_STATE_TYPE,
            [
                {
                    "header": _header(int(t[k]), ""),
                    "name": ["l", "rr", "sss"],
                    "position": pos[k].tolist(),
                    "velocity": vel[k].tolist(),
                    "effort": [],
                }
                for k in range(n)
            ],
        ),
        "/o": (
            topics.ODOM_TYPE,
            [
                {
                    "header": _header(int(t[k]), "odom"),
                    "child_frame_id": "base_link",
                    "pose": {
                        "pose": {"position": _vec(pos[k]), "orientation": quat[k]},
                        "covariance": zeros36,
                    },
                    "twist": {
                        "twist": {"linear": _vec(vel[k]), "angular": _vec(force[k])},
                        "covariance": zeros36,
                    },
                }
                for k in range(n)
            ],
        ),
        "/i": (
            topics.IMU_TYPE,
            [
                {
                    "header": _header(int(t[k]), "imu_link"),
                    "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                    "orientation_covariance": [-1.0] + [0.0] * 8,
                    "angular_velocity": _vec(vel[k]),
                    "angular_velocity_covariance": zeros9,
                    "linear_acceleration": _vec(force[k]),
                    "linear_acceleration_covariance": zeros9,
                }
                for k in range(n)
            ],
        ),
    }
    raw: dict[str, list[tuple[int, bytes]]] = {}
    for topic, log_time, data in _raw_messages(bulk):
        raw.setdefault(topic, []).append((log_time, data))
    assert set(raw) == set(expected)
    for topic, (msgtype, msgs) in expected.items():
        assert [lt for lt, _ in raw[topic]] == t.tolist(), topic
        assert [data for _, data in raw[topic]] == _encode_all(msgtype, msgs), topic


def _assert_equal_decoded(td: Any, msgs: list[Any], msgtype: str) -> None:
    """Our columns against mcap_ros2's decoded objects, field by field."""
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in msgs]
    np.testing.assert_array_equal(td.stamp_ns, stamps)
    assert td.frame_id == msgs[0].header.frame_id
    for path, column in td.columns.items():
        expected = []
        for m in msgs:
            value: Any = m
            for part in path.split("."):
                value = getattr(value, part)
            expected.append(value)
        np.testing.assert_array_equal(
            column, np.asarray(expected, dtype=float).reshape(column.shape)
        )
    if msgtype == topics.ODOM_TYPE:
        assert td.child_frame_id == msgs[0].child_frame_id
    if msgtype == topics.JOINT_STATE_TYPE:
        assert list(td.names) == list(msgs[0].name)


def test_fast_decoder_equals_mcap_ros2_decoder(tmp_path: Path) -> None:
    path = tmp_path / "all.mcap"
    written = _write_every_type(path, np.random.default_rng(3))
    log = read_log(path)
    assert not log.damaged and not log.warnings
    reference = _decoded(path)
    types = {topic: msgtype for topic, msgtype, _ in written}
    assert set(log.topics) == set(reference) == set(types)
    for topic, td in log.topics.items():
        assert td.msgtype == types[topic]
        _assert_equal_decoded(td, reference[topic], td.msgtype)


def test_skip_fields_leaves_them_out_and_decodes_the_rest_like_mcap_ros2(tmp_path: Path) -> None:
    path = tmp_path / "all.mcap"
    _write_every_type(path, np.random.default_rng(5))
    skip = ("pose.covariance", "twist.covariance", "angular_velocity_covariance", "point.y")
    log = read_log(path, skip_fields=skip)
    full = read_log(path)
    reference = _decoded(path)
    for topic, td in log.topics.items():
        assert not set(skip) & set(td.columns)
        assert set(td.columns) == set(full.topics[topic].columns) - set(skip)
        _assert_equal_decoded(td, reference[topic], td.msgtype)


def test_fast_decoder_on_many_messages_with_mixed_layouts(tmp_path: Path) -> None:
    """One topic whose frame_id changes length, interleaved with another topic in the chunks
    of a third-party writer: every layout is found, order kept."""
    path = tmp_path / "mixed.mcap"
    rng = np.random.default_rng(4)
    with open(path, "wb") as f:
        writer = Ros2Writer(f, chunk_size=16 * 1024)
        wrench = writer.register_msgdef(topics.WRENCH_TYPE, MSGDEFS[topics.WRENCH_TYPE])
        imu = writer.register_msgdef(topics.IMU_TYPE, MSGDEFS[topics.IMU_TYPE])
        for k in range(400):
            t = T0 + k * 1_000_000
            force, torque = rng.normal(size=3), rng.normal(size=3)
            msg = {
                "header": _header(t, FRAMES[k % 5]),
                "wrench": {"force": _vec(force), "torque": _vec(torque)},
            }
            writer.write_message("/w", wrench, msg, log_time=t)
            gyro, acc = rng.normal(size=3), rng.normal(size=3)
            msg = {
                "header": _header(t, "imu_link"),
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                "orientation_covariance": [-1.0] + [0.0] * 8,
                "angular_velocity": _vec(gyro),
                "angular_velocity_covariance": [0.0] * 9,
                "linear_acceleration": _vec(acc),
                "linear_acceleration_covariance": [0.0] * 9,
            }
            writer.write_message("/i", imu, msg, log_time=t)
        writer.finish()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.chunk_indexes) > 4
    log = read_log(path)
    reference = _decoded(path)
    for topic in ("/w", "/i"):
        _assert_equal_decoded(log.topics[topic], reference[topic], log.topics[topic].msgtype)
    np.testing.assert_array_equal(np.diff(log.topics["/w"].log_time_ns), 1_000_000)


def test_rosbags_reads_our_log(tmp_path: Path) -> None:
    path = tmp_path / "all.mcap"
    written = _write_every_type(path, np.random.default_rng(5))
    store = get_typestore(Stores.ROS2_HUMBLE)
    reader = McapReader(path)
    reader.open()
    try:
        got = {
            conn.topic: store.deserialize_cdr(bytes(data), conn.msgtype)
            for conn, _, data in reader.messages(reader.connections)
        }
    finally:
        reader.close()
    assert len(got) == len(written)
    for topic, msgtype, msg in written:
        m = got[topic]
        assert m.header.frame_id == msg["header"]["frame_id"]
        assert m.header.stamp.sec == msg["header"]["stamp"]["sec"]
        if msgtype == topics.WRENCH_TYPE:
            assert m.wrench.torque.z == msg["wrench"]["torque"]["z"]
        elif msgtype == topics.ODOM_TYPE:
            assert m.child_frame_id == msg["child_frame_id"]
            np.testing.assert_array_equal(m.twist.covariance, msg["twist"]["covariance"])
        elif msgtype == topics.JOINT_STATE_TYPE:
            assert list(m.name) == msg["name"]
            np.testing.assert_array_equal(m.effort, msg["effort"])
        elif msgtype == topics.IMU_TYPE:
            np.testing.assert_array_equal(
                m.linear_acceleration_covariance, msg["linear_acceleration_covariance"]
            )


def test_summary_and_metadata_read_by_mcap(tmp_path: Path) -> None:
    path = tmp_path / "meta.mcap"
    with LogWriter(path, chunk_interval_s=0.5) as w:
        w.add_metadata(topics.META_RUN, {"seed": "7", "created_by": "test"})
        w.add_attachment(topics.URDF_ATTACHMENT, b"<robot name='x'/>", "application/xml")
        t = T0 + np.arange(300) * 10_000_000  # 3 s at 100 Hz
        w.write_columns(
            topics.TRUE_COM,
            topics.POINT_TYPE,
            t,
            {"point.x": np.arange(300.0)},
            frame_id="base_link",
        )
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == 300
        spans = [c.message_end_time - c.message_start_time for c in summary.chunk_indexes]
        assert len(spans) == 6 and max(spans) < 500_000_000  # closed every 0.5 s of log time
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        atts = {a.name: a.data for a in reader.iter_attachments()}
        assert reader.get_header().profile == "ros2"
    assert meta[topics.META_RUN] == {"seed": "7", "created_by": "test"}
    log = read_log(path)
    assert log.metadata == meta
    assert log.attachments == atts


def test_selection_by_topic_and_time(tmp_path: Path) -> None:
    path = tmp_path / "sel.mcap"
    with LogWriter(path) as w:
        t = T0 + np.arange(100) * 10_000_000
        w.write_columns("/a", topics.POINT_TYPE, t, {"point.x": np.arange(100.0)})
        w.write_columns("/b", topics.POINT_TYPE, t, {"point.x": -np.arange(100.0)})
    log = read_log(path, ["/a", "/missing"], start_ns=int(t[10]), end_ns=int(t[20]))
    assert list(log.topics) == ["/a"]
    np.testing.assert_array_equal(log.topics["/a"].column("point.x"), np.arange(10.0, 20.0))
    assert set(log.topic_types) == {"/a", "/b"}


def test_turtlebot3_counts_and_values_against_rosbags() -> None:
    log = read_log(TURTLEBOT)
    assert not log.damaged, log.warnings
    counts = {topic: len(td) for topic, td in log.topics.items()}
    assert counts == {
        "/joint_states": 2741,
        "/imu": 2253,
        "/odom": 2741,
        "/cmd_vel": 2335,
        "/scan": 457,
    }
    store = get_typestore(Stores.ROS2_HUMBLE)
    reader = McapReader(TURTLEBOT)
    reader.open()
    try:
        ref: dict[str, list[Any]] = {}
        for conn, _, data in reader.messages(reader.connections):
            ref.setdefault(conn.topic, []).append(store.deserialize_cdr(bytes(data), conn.msgtype))
    finally:
        reader.close()
    odom = log.topics["/odom"]
    np.testing.assert_array_equal(
        odom.column("pose.pose.position.x"), [m.pose.pose.position.x for m in ref["/odom"]]
    )
    np.testing.assert_array_equal(
        odom.column("twist.covariance"), [m.twist.covariance for m in ref["/odom"]]
    )
    assert odom.child_frame_id == "base_footprint"
    js = log.topics["/joint_states"]
    assert js.names == ("wheel_right_joint", "wheel_left_joint")
    np.testing.assert_array_equal(js.column("position"), [m.position for m in ref["/joint_states"]])
    assert js.column("velocity").shape == (2741, 0)
    imu = log.topics["/imu"]
    np.testing.assert_array_equal(
        imu.column("angular_velocity.z"), [m.angular_velocity.z for m in ref["/imu"]]
    )
    # Types without a fast path go through the generic decoder.
    scan = log.topics["/scan"]
    np.testing.assert_array_equal(scan.column("ranges"), [m.ranges for m in ref["/scan"]])
    np.testing.assert_array_equal(
        log.topics["/cmd_vel"].column("angular.z"), [m.angular.z for m in ref["/cmd_vel"]]
    )


# --- damage -------------------------------------------------------------------------------


def _small_log(path: Path, n: int = 60) -> None:
    t = T0 + np.arange(n) * 10_000_000
    k = np.arange(float(n))
    with LogWriter(path, chunk_interval_s=0.1) as w:
        w.add_metadata(topics.META_RUN, {"seed": "0"})
        w.write_columns(
            topics.MOUNT_WRENCHES[0], topics.WRENCH_TYPE, t, {"wrench.force.x": k}, frame_id="m"
        )
        w.write_columns(
            topics.JOINT_STATES,
            topics.JOINT_STATE_TYPE,
            t,
            {"position": np.stack([k, k], axis=1)},
            names=("a", "b"),
        )


def _message_count(log: Any) -> int:
    return sum(len(td) for td in log.topics.values())


def test_unusable_inputs_raise_log_read_error(tmp_path: Path) -> None:
    with pytest.raises(LogReadError, match="does not exist"):
        read_log(tmp_path / "nope.mcap")
    with pytest.raises(LogReadError, match="directory"):
        read_log(tmp_path)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(LogReadError, match="empty"):
        read_log(empty)
    text = tmp_path / "notes.mcap"
    text.write_text("hello, this is not an MCAP file")
    with pytest.raises(LogReadError, match="magic"):
        read_log(text)
    if os.geteuid() != 0:  # root reads anything
        locked = tmp_path / "locked.mcap"
        _small_log(locked)
        locked.chmod(0)
        with pytest.raises(LogReadError, match="cannot be opened"):
            read_log(locked)


def test_truncation_at_every_byte(tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    _small_log(full, n=20)
    data = full.read_bytes()
    total = _message_count(read_log(full))
    assert total == 40
    footer = len(data) - 8 - 29
    data_end = int.from_bytes(data[footer + 9 : footer + 17], "little") - 13
    assert data[data_end] == 0x0F
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data)
    following = total
    for size in range(len(data), 0, -1):  # truncate in place: cheaper than rewriting
        os.truncate(cut, size)
        if size < 8:
            with pytest.raises(LogReadError):
                read_log(cut)
            continue
        log = read_log(cut)
        count = _message_count(log)
        assert count <= following, size  # recovered messages never decrease with the size
        following = count
        if size < data_end + 13:  # cut inside the data section: the loss is reported
            assert log.damaged and log.warnings, size
        else:  # cut inside the summary: every message is still there
            assert count == total and not log.damaged, size
            assert bool(log.warnings) == (size < len(data)), size
    assert following == 0


_T50, _X50 = T0 + np.arange(50) * 10_000_000, {"point.x": np.arange(50.0)}  # 0.5 s at 100 Hz


def test_crc_mismatch_skips_that_chunk_only(tmp_path: Path) -> None:
    path = tmp_path / "crc.mcap"
    with LogWriter(path, chunk_interval_s=0.1, compression="none") as w:
        w.write_columns("/p", topics.POINT_TYPE, _T50, _X50, frame_id="base_link")
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes  # type: ignore[union-attr]
    assert len(chunks) == 5
    victim = chunks[2]
    data = bytearray(path.read_bytes())
    data[victim.chunk_start_offset + victim.chunk_length - 5] ^= 0xFF
    path.write_bytes(bytes(data))
    log = read_log(path)
    assert log.damaged
    assert any(f"byte {victim.chunk_start_offset}" in w and "CRC" in w for w in log.warnings)
    x = log.topics["/p"].column("point.x")
    np.testing.assert_array_equal(x, [k for k in range(50) if not 20 <= k < 30])


def test_bad_record_inside_an_unchecked_chunk_stays_in_that_chunk(tmp_path: Path) -> None:
    path = tmp_path / "inner.mcap"
    with LogWriter(path, chunk_interval_s=0.1, compression="none") as w:
        w.write_columns("/p", topics.POINT_TYPE, _T50, _X50, frame_id="base_link")
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes  # type: ignore[union-attr]
    victim = chunks[1].chunk_start_offset
    data = bytearray(path.read_bytes())
    data[victim + 33 : victim + 37] = bytes(4)  # CRC 0: "not computed", so nothing catches it
    # The third message record's length now runs 1 kB past its chunk (and into the next).
    first = victim + 49
    third = first + 2 * (9 + int.from_bytes(data[first + 1 : first + 9], "little"))
    assert data[third] == 0x05
    length = int.from_bytes(data[third + 1 : third + 9], "little")
    data[third + 1 : third + 9] = (length + 1000).to_bytes(8, "little")
    path.write_bytes(bytes(data))
    log = read_log(path)
    assert log.damaged
    assert any(f"chunk at byte {victim}" in w and "overruns" in w for w in log.warnings)
    x = log.topics["/p"].column("point.x")
    np.testing.assert_array_equal(x, [k for k in range(50) if k not in range(12, 20)])


def test_length_beyond_the_file_is_truncation_not_allocation(tmp_path: Path) -> None:
    path = tmp_path / "huge.mcap"
    _small_log(path)
    data = path.read_bytes()
    # The DataEnd record (13 bytes just before the summary) now claims 2**62 bytes.
    footer = len(data) - 8 - 29
    assert data[footer] == 0x02
    data_end = int.from_bytes(data[footer + 9 : footer + 17], "little") - 13
    assert data[data_end] == 0x0F
    bad = data[: data_end + 1] + (2**62).to_bytes(8, "little") + data[data_end + 9 :]
    path.write_bytes(bad)
    log = read_log(path)
    assert log.damaged and any("claims" in w for w in log.warnings)
    assert _message_count(log) == 120


@pytest.mark.parametrize("claimed", [2**40, 1_500_000_000])
def test_absurd_uncompressed_size_is_not_allocated(tmp_path: Path, claimed: int) -> None:
    path = tmp_path / "size.mcap"
    _small_log(path)
    with open(path, "rb") as f:
        first = make_reader(f).get_summary().chunk_indexes[0]  # type: ignore[union-attr]
    data = bytearray(path.read_bytes())
    field = first.chunk_start_offset + 9 + 16  # opcode, length, start and end times
    data[field : field + 8] = claimed.to_bytes(8, "little")
    path.write_bytes(bytes(data))
    log = read_log(path)
    assert log.damaged
    assert any(f"chunk at byte {first.chunk_start_offset}" in w for w in log.warnings)
    assert 0 < _message_count(log) < 120


def test_unknown_compression_is_named(tmp_path: Path) -> None:
    path = tmp_path / "comp.mcap"
    _small_log(path)
    data = path.read_bytes().replace(b"\x04\x00\x00\x00zstd", b"\x04\x00\x00\x00brot", 1)
    path.write_bytes(data)
    log = read_log(path)
    assert log.damaged
    assert any("'brot'" in w for w in log.warnings)
    assert 0 < _message_count(log) < 120


def _foreign_log(path: Path, *, with_ros2: bool) -> None:
    with open(path, "wb") as f:
        w = McapWriter(f)
        w.start(profile="", library="test")
        sid = w.register_schema("Thing", "jsonschema", b"{}")
        cid = w.register_channel("/json", "json", sid)
        for k in range(5):
            w.add_message(cid, log_time=k, publish_time=k, data=b'{"x": 1}')
        if with_ros2:
            rid = w.register_schema(
                topics.POINT_TYPE, "ros2msg", MSGDEFS[topics.POINT_TYPE].encode()
            )
            rcid = w.register_channel("/p", "cdr", rid)
            good = _encode(topics.POINT_TYPE, {"header": _header(5, "f"), "point": _vec((1, 2, 3))})
            for k in range(4):
                w.add_message(rcid, log_time=k, publish_time=k, data=good)
            w.add_message(rcid, log_time=9, publish_time=9, data=good[:13])  # cut payload
        w.finish()


def test_non_ros2_mcap(tmp_path: Path) -> None:
    only_json = tmp_path / "json.mcap"
    _foreign_log(only_json, with_ros2=False)
    with pytest.raises(LogReadError, match="ROS 2"):
        read_log(only_json)
    mixed = tmp_path / "mixed.mcap"
    _foreign_log(mixed, with_ros2=True)
    log = read_log(mixed)
    assert "/json" not in log.topics
    assert any("/json" in w and "json" in w for w in log.warnings)
    # The cut payload is skipped and counted; the four good messages are read.
    assert len(log.topics["/p"]) == 4
    assert any("/p: 1 messages do not match" in w for w in log.warnings)


_KILLED_WRITER = """
import sys, time
import numpy as np
from amr_tool.datasets import topics
from amr_tool.datasets.mcap import LogWriter
w = LogWriter(sys.argv[1])
t = 10**18 + np.arange(500) * 10_000_000
for a in range(0, 500, 100):  # second by second, as the simulator streams
    x = {"point.x": np.arange(a, a + 100.0)}
    w.write_columns("/p", topics.POINT_TYPE, t[a : a + 100], x, frame_id="base_link")
print("ready", flush=True)
time.sleep(60)
"""


def test_sigkilled_writer_leaves_a_readable_partial(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(_KILLED_WRITER), str(path)],
        stdout=subprocess.PIPE,
        text=True,
    )
    with proc:
        try:
            assert proc.stdout is not None
            assert proc.stdout.readline().strip() == "ready"
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    partial = Path(str(path) + ".partial")
    assert partial.exists() and not path.exists()
    log = read_log(partial)
    assert log.damaged
    # 5 s at 100 Hz, every second's chunk flushed when written: all five on disk.
    np.testing.assert_array_equal(log.topics["/p"].column("point.x"), np.arange(500.0))


def test_writer_refuses_overwrite_and_renames_on_close(tmp_path: Path) -> None:
    path = tmp_path / "out.mcap"
    with LogWriter(path) as w:
        assert w.partial_path == Path(str(path) + ".partial")
        assert w.partial_path.exists() and not path.exists()
        w.write_columns("/p", topics.POINT_TYPE, np.array([T0]), {"point.x": np.array([0.0])})
    assert path.exists() and not w.partial_path.exists()
    with pytest.raises(UsageError, match="exists"):
        LogWriter(path)
    with LogWriter(path, overwrite=True) as w:
        w.write_columns("/p", topics.POINT_TYPE, np.array([T0]), {"point.x": np.array([1.0])})
    assert read_log(path).topics["/p"].column("point.x").tolist() == [1.0]
    with pytest.raises(RuntimeError), LogWriter(tmp_path / "boom.mcap") as w:
        w.write_columns("/p", topics.POINT_TYPE, np.array([T0]), {"point.x": np.array([2.0])})
        raise RuntimeError("simulated crash")
    assert not (tmp_path / "boom.mcap").exists()
    kept = read_log(tmp_path / "boom.mcap.partial")
    assert kept.damaged and kept.topics["/p"].column("point.x").tolist() == [2.0]


def test_scan_counts_rates_and_gaps(tmp_path: Path) -> None:
    path = tmp_path / "gaps.mcap"
    t = T0 + np.arange(200) * 10_000_000
    t[100:] += 2_000_000_000  # one 2.01 s gap
    with LogWriter(path) as w:
        w.write_columns("/p", topics.POINT_TYPE, t, {})
    scan = scan_log(path)
    (summary,) = scan.topics
    assert summary.message_count == 200
    assert summary.max_gap_s == pytest.approx(2.01)
    assert summary.gaps_over_5x_period == 1
    assert summary.rate_hz == pytest.approx(199 / 3.99)
    same = summarize_times("/p", topics.POINT_TYPE, t[::-1])
    assert same == summary


def test_read_throughput_smoke(tmp_path: Path) -> None:
    """A 100 k-message bulk log reads in well under a second of CPU (an hour is ~4.3 M)."""
    path = tmp_path / "big.mcap"
    n = 100_000
    t = T0 + np.arange(n) * 5_000_000
    with LogWriter(path) as w:
        w.write_columns(
            "/i",
            topics.IMU_TYPE,
            t,
            {"angular_velocity.z": np.arange(n) * 1e-3},
            frame_id="imu_link",
        )
    start = time.process_time()  # CPU time: robust to a busy machine
    log = read_log(path)
    elapsed = time.process_time() - start
    np.testing.assert_array_equal(
        log.topics["/i"].column("angular_velocity.z"), np.arange(n) * 1e-3
    )
    assert elapsed < 2.0


def test_joint_arrays_must_match_the_names(tmp_path: Path) -> None:
    with LogWriter(tmp_path / "j.mcap") as w:
        with pytest.raises(ValueError, match="2 joint names"):
            w.write_columns(
                "/j",
                topics.JOINT_STATE_TYPE,
                np.array([T0]),
                {"position": np.zeros((1, 3))},
                names=("a", "b"),
            )
        with pytest.raises(ValueError, match="1 joint names"):
            w.write_columns(
                "/j",
                topics.JOINT_STATE_TYPE,
                np.array([T0]),
                {"position": np.zeros((1, 2))},
                names=("a",),
            )


def test_topics_come_back_in_log_time_order(tmp_path: Path) -> None:
    path = tmp_path / "order.mcap"
    t = T0 + np.arange(20) * 10_000_000
    with LogWriter(path) as w:  # the later half first: its chunks precede in the file
        w.write_columns("/p", topics.POINT_TYPE, t[10:], {"point.x": np.arange(10.0, 20.0)})
        w.write_columns("/p", topics.POINT_TYPE, t[:10], {"point.x": np.arange(10.0)})
    td = read_log(path).topics["/p"]
    np.testing.assert_array_equal(td.log_time_ns, t)
    np.testing.assert_array_equal(td.column("point.x"), np.arange(20.0))


def test_unchunked_file_from_another_writer(tmp_path: Path) -> None:
    path = tmp_path / "flat.mcap"
    msgs = [{"header": _header(T0 + k, "map"), "point": _vec((k, -k, 0.5))} for k in range(30)]
    payloads = _encode_all(topics.POINT_TYPE, msgs)
    with open(path, "wb") as f:
        w = McapWriter(f, use_chunking=False)
        w.start(profile="ros2", library="test")
        sid = w.register_schema(topics.POINT_TYPE, "ros2msg", MSGDEFS[topics.POINT_TYPE].encode())
        cid = w.register_channel("/p", "cdr", sid)
        for k, data in enumerate(payloads):
            w.add_message(cid, log_time=T0 + k, publish_time=T0 + k, data=data)
        w.finish()
    td = read_log(path).topics["/p"]
    np.testing.assert_array_equal(td.column("point.y"), -np.arange(30.0))
    np.testing.assert_array_equal(td.stamp_ns, T0 + np.arange(30))
    assert td.frame_id == "map"

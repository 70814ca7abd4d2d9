"""The reader's batched, threaded and preallocated paths against mcap's own readers and
mcap_ros2's per-message decoder (issue 9): multi-chunk logs larger than one batch, a log
without a summary (a killed writer's `.partial`), a corrupted chunk inside a batch, and
concurrent reads."""

from __future__ import annotations

import struct
import threading
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory

from amr_tool.datasets import topics
from amr_tool.datasets.logdata import Log, TopicData
from amr_tool.datasets.mcap import PARTIAL_SUFFIX, LogWriter, read_log

T0 = 1_767_225_600_000_000_000
RATE_HZ = 1000  # 1 s chunks of 1000 messages: a few hundred kB each


def _bulk_log(path: Path, rng: np.random.Generator, n: int = 16_000) -> None:
    """Three topics written in bulk (one topic per chunk, chunks interleaved in time), about
    13 MB of records: more than one 8 MiB batch, so the worker pool is used."""
    t = T0 + np.arange(n, dtype=np.int64) * (1_000_000_000 // RATE_HZ)
    imu = {
        f"{field}.{a}": rng.normal(size=n)
        for field in ("orientation", "angular_velocity", "linear_acceleration")
        for a in ("xyzw" if field == "orientation" else "xyz")
    }
    imu["angular_velocity_covariance"] = rng.normal(size=(n, 9))
    wrench = {f"wrench.{f}.{a}": rng.normal(size=n) for f in ("force", "torque") for a in "xyz"}
    joints = {"position": rng.normal(size=(n, 2)), "velocity": rng.normal(size=(n, 2))}
    odom = {f"pose.pose.position.{a}": rng.normal(size=n) for a in "xyz"}
    odom["twist.covariance"] = rng.normal(size=(n, 36))
    with LogWriter(path, chunk_interval_s=1.0) as w:
        for a in range(0, n, RATE_HZ):  # per second, so that chunks of topics interleave
            s = slice(a, a + RATE_HZ)
            w.write_columns(
                "/imu", topics.IMU_TYPE, t[s], {k: v[s] for k, v in imu.items()}, frame_id="imu"
            )
            w.write_columns(
                "/w", topics.WRENCH_TYPE, t[s], {k: v[s] for k, v in wrench.items()}, frame_id="m"
            )
            w.write_columns(
                "/js",
                topics.JOINT_STATE_TYPE,
                t[s],
                {k: v[s] for k, v in joints.items()},
                names=("right", "left"),
            )
            if a % (4 * RATE_HZ) == 0:  # a sparser topic: not in every batch
                w.write_columns(
                    "/odom",
                    topics.ODOM_TYPE,
                    t[s],
                    {k: v[s] for k, v in odom.items()},
                    frame_id="odom",
                    child_frame_id="base_link",
                )


def _reference_indexed(path: Path) -> dict[str, list[tuple[int, Any]]]:
    """(log time, decoded message) per topic through mcap's indexed reader and mcap_ros2."""
    out: dict[str, list[tuple[int, Any]]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message, msg in reader.iter_decoded_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append((message.log_time, msg))
    return out


def _reference_streamed(path: Path) -> dict[str, list[tuple[int, Any]]]:
    """The same through mcap's streaming reader (needs no summary or footer)."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    decoders: dict[int, Any] = {}
    factory = DecoderFactory()
    out: dict[str, list[tuple[int, Any]]] = {}
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    channel = channels[record.channel_id]
                    if record.channel_id not in decoders:
                        schema = schemas[channel.schema_id]
                        decoders[record.channel_id] = factory.decoder_for("cdr", schema)
                    msg = decoders[record.channel_id](record.data)
                    out.setdefault(channel.topic, []).append((record.log_time, msg))
        except EndOfFile:  # the streaming reader's end of a file without a footer
            pass
    for msgs in out.values():
        msgs.sort(key=lambda m: m[0])  # stable: log-time order, as read_log returns topics
    return out


def _field(msg: Any, path: str) -> Any:
    for part in path.split("."):
        msg = getattr(msg, part)
    return msg


def _assert_matches(td: TopicData, msgs: list[tuple[int, Any]]) -> None:
    """Columns bit for bit equal to the decoder's floats; stamps, times and names equal."""
    np.testing.assert_array_equal(td.log_time_ns, [t for t, _ in msgs])
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in msgs]
    np.testing.assert_array_equal(td.stamp_ns, stamps)
    assert td.frame_id == msgs[0][1].header.frame_id
    if td.msgtype == topics.JOINT_STATE_TYPE:
        assert list(td.names) == list(msgs[0][1].name)
    assert td.columns
    for path, column in td.columns.items():
        expected = np.asarray([_field(m, path) for _, m in msgs], dtype=np.float64)
        assert column.dtype == np.float64
        assert column.tobytes() == expected.reshape(column.shape).tobytes(), (td.topic, path)


def _assert_same(a: Log, b: Log) -> None:
    """Two reads of the same messages: identical topics, arrays (bitwise) and strings."""
    assert list(a.topics) == list(b.topics)
    for topic, x in a.topics.items():
        y = b.topics[topic]
        assert (x.frame_id, x.child_frame_id, x.names) == (y.frame_id, y.child_frame_id, y.names)
        assert x.log_time_ns.tobytes() == y.log_time_ns.tobytes()
        assert x.stamp_ns.tobytes() == y.stamp_ns.tobytes()
        assert list(x.columns) == list(y.columns)
        for k, v in x.columns.items():
            assert v.shape == y.columns[k].shape and v.tobytes() == y.columns[k].tobytes()


@pytest.fixture(scope="module")
def bulk_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("bulk") / "bulk.mcap"
    _bulk_log(path, np.random.default_rng(9))
    return path


@pytest.fixture(scope="module")
def bulk_reference(bulk_log: Path) -> dict[str, list[tuple[int, Any]]]:
    return _reference_indexed(bulk_log)


def test_multi_batch_log_equals_mcap_ros2(
    bulk_log: Path, bulk_reference: dict[str, list[tuple[int, Any]]]
) -> None:
    with open(bulk_log, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    assert sum(c.uncompressed_size for c in summary.chunk_indexes) > 9 * 2**20  # > 1 batch
    assert summary.statistics.chunk_count > 40
    log = read_log(bulk_log)
    assert not log.damaged and not log.warnings
    assert set(log.topics) == set(bulk_reference)
    for topic, td in log.topics.items():
        _assert_matches(td, bulk_reference[topic])


def test_selection_and_skipped_fields_equal_mcap_ros2(
    bulk_log: Path, bulk_reference: dict[str, list[tuple[int, Any]]]
) -> None:
    skip = ("angular_velocity_covariance", "twist.covariance", "orientation.w")
    log = read_log(bulk_log, ["/imu", "/odom"], skip_fields=skip)
    assert set(log.topics) == {"/imu", "/odom"}
    for topic, td in log.topics.items():
        assert not set(skip) & set(td.columns)
        _assert_matches(td, bulk_reference[topic])
    window = read_log(bulk_log, ["/w"], start_ns=T0 + 2_500_000_000, end_ns=T0 + 9_000_000_000)
    kept = [(t, m) for t, m in bulk_reference["/w"] if T0 + 2_500_000_000 <= t < T0 + 9_000_000_000]
    _assert_matches(window.topics["/w"], kept)


def test_log_without_summary_equals_mcap_streaming_reader(bulk_log: Path, tmp_path: Path) -> None:
    """A writer that died: chunks up to the last one, no data end, summary or footer. Read
    without the summary's counts, it must equal both mcap's streaming reader and the read of
    the complete file cut to the same messages."""
    data = bulk_log.read_bytes()
    with open(bulk_log, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    cut = sorted(c.chunk_start_offset for c in summary.chunk_indexes)[-7]  # drop 7 chunks
    partial = tmp_path / ("died.mcap" + PARTIAL_SUFFIX)
    partial.write_bytes(data[:cut])
    log = read_log(partial)
    assert log.damaged and any("without a footer" in w for w in log.warnings)
    reference = _reference_streamed(partial)
    assert set(log.topics) == set(reference)
    for topic, td in log.topics.items():
        _assert_matches(td, reference[topic])
    whole = read_log(bulk_log)
    assert sum(map(len, log.topics.values())) < sum(map(len, whole.topics.values()))
    for topic, td in log.topics.items():
        n = len(td.log_time_ns)
        assert 0 < n <= len(whole.topics[topic].log_time_ns)
        for k, v in td.columns.items():
            assert v.tobytes() == whole.topics[topic].columns[k][:n].tobytes()


def test_corrupt_chunk_inside_a_batch_loses_that_chunk_only(
    bulk_log: Path, bulk_reference: dict[str, list[tuple[int, Any]]], tmp_path: Path
) -> None:
    """A flipped byte in one compressed chunk mid-file: its CRC (or zstd) check fails, the
    chunk's messages are missing, every other message is read as mcap_ros2 decodes it."""
    data = bytearray(bulk_log.read_bytes())
    with open(bulk_log, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    bad = chunks[len(chunks) // 2]
    body = bad.chunk_start_offset + 9
    (uncompressed_crc,) = struct.unpack_from("<I", data, body + 24)
    assert uncompressed_crc != 0
    data[body + bad.chunk_length - 9 - 100] ^= 0x5A  # in the compressed records
    path = tmp_path / "flipped.mcap"
    path.write_bytes(bytes(data))
    log = read_log(path)
    assert log.damaged
    assert [w for w in log.warnings if f"chunk at byte {bad.chunk_start_offset}" in w]
    (cid,) = bad.message_index_offsets
    lost_topic = summary.channels[cid].topic
    for topic, td in log.topics.items():
        expected = bulk_reference[topic]
        if topic == lost_topic:
            expected = [
                (t, m)
                for t, m in expected
                if not bad.message_start_time <= t <= bad.message_end_time
            ]
            assert len(expected) < len(bulk_reference[topic])
        _assert_matches(td, expected)
    assert zlib.crc32(bytes(data)) != zlib.crc32(bulk_log.read_bytes())


def test_concurrent_reads_equal_a_sequential_read(bulk_log: Path) -> None:
    """No state shared between reads: two threads reading at once get what one read gets."""
    alone = read_log(bulk_log)
    results: list[Log] = []
    errors: list[BaseException] = []

    def read() -> None:
        try:
            results.append(read_log(bulk_log))
        except BaseException as exc:  # re-raised below, in the test's thread
            errors.append(exc)

    threads = [threading.Thread(target=read) for _ in range(2)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert not errors and len(results) == 2
    for log in results:
        _assert_same(alone, log)

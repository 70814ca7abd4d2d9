"""The MCAP log writer: CDR packed by hand, chunks closed by log time, `.partial` until closed.

`LogWriter.write_columns` packs N messages of one topic at once with numpy (a layout
template per message type, `datasets/mcap/cdr.py`) and writes them as chunks of that topic
alone, each closed at least every `chunk_interval_s` of log time and flushed, so a killed
writer leaves a `.partial` file readable up to its last chunk. Control records use
`mcap.records`.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import lz4.frame
import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from amr_tool import __version__
from amr_tool.datasets import topics
from amr_tool.datasets.mcap.cdr import SPECS, Column, Layout, build_layout
from amr_tool.datasets.mcap.format import (
    MAGIC,
    MESSAGE_ENCODING,
    NS,
    PROFILE,
    REC,
    SCHEMA_ENCODING,
    U16,
    U32,
    U64,
)
from amr_tool.datasets.messages import MSGDEFS
from amr_tool.errors import UsageError

COMPRESSIONS = ("zstd", "lz4", "none")
PARTIAL_SUFFIX = ".partial"
_MAX_CHUNK_BYTES = 16 * 1024 * 1024  # uncompressed; bounds writer memory at high rates

# Values written where a bulk caller gives no column (a unit quaternion, REP 145's -1).
_DEFAULTS: dict[str, dict[str, float | tuple[float, ...]]] = {
    topics.IMU_TYPE: {
        "orientation.w": 1.0,
        "orientation_covariance": (-1.0,) + (0.0,) * 8,
    },
    topics.ODOM_TYPE: {"pose.pose.orientation.w": 1.0},
}


class LogWriter:
    """Writes an amr-tool MCAP log; use as a context manager.

    The file is written to `path + ".partial"` and renamed to `path` on a clean `close()`.
    Every `write_columns` call writes and flushes its chunks before it returns; on an
    exception inside the `with` block the `.partial` file (no summary) is left, readable up
    to the last chunk written. Times are int nanoseconds; the log time of a message is its
    header stamp unless `log_time_ns` is given.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        chunk_interval_s: float = 1.0,
        compression: str = "zstd",
        overwrite: bool = False,
    ) -> None:
        self.path = Path(path)
        self.partial_path = Path(str(path) + PARTIAL_SUFFIX)
        if compression not in COMPRESSIONS:
            raise UsageError(f"Unknown compression '{compression}'; use one of {COMPRESSIONS}.")
        if not chunk_interval_s > 0:
            raise UsageError(f"chunk_interval_s must be positive (got {chunk_interval_s}).")
        for target in (self.path, self.partial_path):
            if target.is_dir():
                raise UsageError(f"Cannot write log {target}: it is a directory.")
            if target.exists() and not overwrite:
                raise UsageError(
                    f"Cannot write log {target}: the file exists. Choose another output path "
                    "or pass overwrite=True (--overwrite) to replace it."
                )
        if not self.path.parent.is_dir():
            raise UsageError(
                f"Cannot write log {self.path}: directory {self.path.parent} is missing."
            )
        self._compression = compression
        self._zstd = zstandard.ZstdCompressor(level=3)
        self._interval_ns = round(chunk_interval_s * NS)
        self._f = open(self.partial_path, "wb")
        self._closed = False
        self._schemas: dict[str, Schema] = {}
        self._channels: dict[str, tuple[Channel, str]] = {}
        self._sequence: dict[int, int] = defaultdict(int)
        self._message_counts: dict[int, int] = defaultdict(int)
        self._layouts: dict[tuple[Any, ...], Layout] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._first_ns: int | None = None
        self._last_ns = 0
        self._f.write(MAGIC)
        self._write_record(Header(profile=PROFILE, library=f"amr-tool {__version__}"))

    # --- context manager and lifecycle ---

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abandon()

    def close(self) -> None:
        """Write the summary and footer, and rename the `.partial` file to `path`."""
        if self._closed:
            return
        self._write_record(DataEnd(data_section_crc=0))
        self._write_summary()
        self._f.write(MAGIC)
        self._f.close()
        self._closed = True
        os.replace(self.partial_path, self.path)

    def abandon(self) -> None:
        """Close, leaving the `.partial` file (every chunk written, no summary)."""
        if self._closed:
            return
        self._f.close()
        self._closed = True

    # --- metadata and attachments ---

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A metadata record (`topics.META_*`); every value must be a string."""
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
            raise TypeError(f"metadata {name}: keys and values must be str")
        offset = self._f.tell()
        length = self._write_record(Metadata(name=name, metadata=dict(data)))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def add_attachment(
        self, name: str, data: bytes, media_type: str, *, log_time_ns: int = 0
    ) -> None:
        offset = self._f.tell()
        record = Attachment(
            create_time=log_time_ns,
            log_time=log_time_ns,
            name=name,
            media_type=media_type,
            data=bytes(data),
        )
        length = self._write_record(record)
        self._attachment_indexes.append(
            AttachmentIndex(
                offset=offset,
                length=length,
                log_time=log_time_ns,
                create_time=log_time_ns,
                data_size=len(data),
                name=name,
                media_type=media_type,
            )
        )

    # --- messages ---

    def write_columns(
        self,
        topic: str,
        msgtype: str,
        t_ns: np.ndarray,
        columns: Mapping[str, np.ndarray],
        *,
        frame_id: str = "",
        child_frame_id: str = "",
        names: Sequence[str] = (),
        log_time_ns: np.ndarray | None = None,
    ) -> None:
        """Write N messages of one topic at once, packed with numpy.

        t_ns : int64 (N,), header stamps, non-decreasing.
        columns : the reader's field paths -> (N,) or (N, k) arrays (JointState: position,
            velocity, effort as (N, n_joints)). Missing columns are written as 0, except a unit
            quaternion's w and, for Imu, orientation_covariance[0] = -1 (no orientation).
        """
        stamps = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        log_times = stamps if log_time_ns is None else np.asarray(log_time_ns, dtype=np.int64)
        n = stamps.shape[0]
        if log_times.shape != (n,):
            raise ValueError(f"{topic}: log_time_ns must have shape ({n},)")
        if n == 0:
            return
        if np.any(np.diff(log_times) < 0):
            raise ValueError(f"{topic}: log times must be non-decreasing")
        if msgtype not in SPECS:
            raise ValueError(f"{topic}: no packer for {msgtype}; known: {sorted(SPECS)}")
        counts: dict[str, int] = {}
        if msgtype == topics.JOINT_STATE_TYPE:
            for key in ("position", "velocity", "effort"):
                col = columns.get(key)
                counts[key] = 0 if col is None else int(np.asarray(col).reshape(n, -1).shape[1])
            _check_joint_counts(topic, names, counts)
        strings = {"frame_id": frame_id}
        if msgtype == topics.ODOM_TYPE:
            strings["child_frame_id"] = child_frame_id
        layout = self._layout(msgtype, strings, tuple(names), counts)
        defaults = _DEFAULTS.get(msgtype, {})
        unknown = set(columns) - {c.name for c in layout.columns}
        if unknown:
            raise ValueError(f"{topic}: unknown columns for {msgtype}: {sorted(unknown)}")

        size = layout.size
        rec_size = 31 + size
        rec = np.empty((n, rec_size), dtype=np.uint8)
        rec[:, 31:] = np.frombuffer(layout.template, dtype=np.uint8)
        payload = rec[:, 31:]
        sec, nsec = np.divmod(stamps, NS)
        payload[:, 4:8] = sec.astype("<i4").view(np.uint8).reshape(n, 4)
        payload[:, 8:12] = nsec.astype("<u4").view(np.uint8).reshape(n, 4)
        for c in layout.columns:
            if c.width == 0:
                continue
            value = columns.get(c.name, defaults.get(c.name, 0.0))
            block = _column_block(topic, c, value, n)
            payload[:, c.offset : c.offset + 8 * c.width] = (
                np.ascontiguousarray(block).view(np.uint8).reshape(n, 8 * c.width)
            )
        channel = self._channel(topic, msgtype)
        cid = channel.id
        seq0 = self._sequence[cid]
        rec[:, 0] = Opcode.MESSAGE
        rec[:, 1:9] = np.array([22 + size], dtype="<u8").view(np.uint8)
        rec[:, 9:11] = np.array([cid], dtype="<u2").view(np.uint8)
        seqs = (seq0 + np.arange(n, dtype=np.int64)).astype("<u4")
        rec[:, 11:15] = seqs.view(np.uint8).reshape(n, 4)
        times = log_times.astype("<u8").view(np.uint8).reshape(n, 8)
        rec[:, 15:23] = times
        rec[:, 23:31] = times
        self._sequence[cid] = seq0 + n
        self._message_counts[cid] += n

        window = (log_times - log_times[0]) // self._interval_ns
        per_chunk = max(1, _MAX_CHUNK_BYTES // rec_size)
        window = window * (n // per_chunk + 1) + np.arange(n) // per_chunk
        # chunk starts: where the window changes (np.r_ costs ~50 us a call, twice per topic
        # and block in a simulate run)
        change = np.empty(n, dtype=bool)
        change[0] = True
        np.not_equal(window[1:], window[:-1], out=change[1:])
        starts = np.flatnonzero(change).tolist()
        for a, b in zip(starts, [*starts[1:], n], strict=True):
            index = np.empty((b - a, 2), dtype="<u8")  # (log time, offset) pairs
            index[:, 0] = log_times[a:b]
            index[:, 1] = np.arange(b - a, dtype=np.uint64) * np.uint64(rec_size)
            self._write_chunk(
                rec[a:b].tobytes(),
                int(log_times[a:b].min()),
                int(log_times[a:b].max()),
                {cid: index.tobytes()},
            )
        self._note_times(int(log_times.min()), int(log_times.max()))

    def write_transforms(
        self,
        topic: str,
        t_ns: int,
        transforms: Sequence[tuple[str, str, Sequence[float], Sequence[float]]],
    ) -> None:
        """Write one tf2_msgs/msg/TFMessage (e.g. the /tf_static of a log) at t_ns.

        transforms : (parent frame, child frame, translation xyz m (3,), rotation xyzw (4,))
            per transform, each stamped t_ns.
        """
        payload = tf_message_cdr(t_ns, transforms)
        channel = self._channel(topic, topics.TF_TYPE)
        cid = channel.id
        seq = self._sequence[cid]
        rec = (
            REC.pack(Opcode.MESSAGE, 22 + len(payload))
            + U16.pack(cid)
            + U32.pack(seq & 0xFFFFFFFF)
            + U64.pack(t_ns)
            + U64.pack(t_ns)
            + payload
        )
        self._sequence[cid] = seq + 1
        self._message_counts[cid] += 1
        self._write_chunk(rec, t_ns, t_ns, {cid: struct.pack("<QQ", t_ns, 0)})
        self._note_times(t_ns, t_ns)

    # --- internals ---

    def _layout(
        self,
        msgtype: str,
        strings: Mapping[str, str],
        names: tuple[str, ...],
        counts: Mapping[str, int],
    ) -> Layout:
        key = (msgtype, tuple(strings.items()), names, tuple(counts.items()))
        layout = self._layouts.get(key)
        if layout is None:
            raw = {k: v.encode("utf-8") + b"\0" for k, v in strings.items()}
            encoded = [nm.encode("utf-8") + b"\0" for nm in names]
            layout = build_layout(msgtype, raw, encoded, counts)
            self._layouts[key] = layout
        return layout

    def _channel(self, topic: str, msgtype: str) -> Channel:
        known = self._channels.get(topic)
        if known is not None:
            if known[1] != msgtype:
                raise ValueError(f"topic {topic} is {known[1]}, not {msgtype}")
            return known[0]
        schema = self._schemas.get(msgtype)
        if schema is None:
            schema = Schema(
                id=len(self._schemas) + 1,
                name=msgtype,
                encoding=SCHEMA_ENCODING,
                data=MSGDEFS[msgtype].encode(),
            )
            self._schemas[msgtype] = schema
            self._write_record(schema)
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding=MESSAGE_ENCODING,
            metadata={},
            schema_id=schema.id,
        )
        self._channels[topic] = (channel, msgtype)
        # Outside chunks, so that losing a chunk never loses a channel definition.
        self._write_record(channel)
        return channel

    def _note_times(self, lo: int, hi: int) -> None:
        self._first_ns = lo if self._first_ns is None else min(self._first_ns, lo)
        self._last_ns = max(self._last_ns, hi)

    def _write_chunk(
        self, data: bytes, start_ns: int, end_ns: int, indexes: Mapping[int, bytes]
    ) -> None:
        """One chunk record and its message index records; `indexes` holds (t, offset) u64 pairs."""
        if self._compression == "zstd":
            packed = self._zstd.compress(data)
        elif self._compression == "lz4":
            packed = lz4.frame.compress(data)
        else:
            packed = data
        name = "" if self._compression == "none" else self._compression
        head = (
            struct.pack("<QQQI", start_ns, end_ns, len(data), zlib.crc32(data))
            + U32.pack(len(name))
            + name.encode()
            + U64.pack(len(packed))
        )
        chunk_start = self._f.tell()
        self._f.write(REC.pack(Opcode.CHUNK, len(head) + len(packed)))
        self._f.write(head)
        self._f.write(packed)
        chunk_length = self._f.tell() - chunk_start
        index_start = self._f.tell()
        offsets: dict[int, int] = {}
        for cid, pairs in indexes.items():
            offsets[cid] = self._f.tell()
            self._f.write(REC.pack(Opcode.MESSAGE_INDEX, 2 + 4 + len(pairs)))
            self._f.write(U16.pack(cid) + U32.pack(len(pairs)))
            self._f.write(pairs)
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=start_ns,
                message_end_time=end_ns,
                chunk_start_offset=chunk_start,
                chunk_length=chunk_length,
                message_index_offsets=offsets,
                message_index_length=self._f.tell() - index_start,
                compression=name,
                compressed_size=len(packed),
                uncompressed_size=len(data),
            )
        )
        self._f.flush()  # a SIGKILL after this keeps the chunk

    def _write_record(self, record: Any) -> int:
        builder = RecordBuilder()
        record.write(builder)
        data = builder.end()
        self._f.write(data)
        return len(data)

    def _write_summary(self) -> None:
        summary_start = self._f.tell()
        builder = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records: Iterable[Any]) -> None:
            start = builder.count
            for record in records:
                record.write(builder)
            if builder.count > start:
                offsets.append(
                    SummaryOffset(
                        group_opcode=opcode,
                        group_start=summary_start + start,
                        group_length=builder.count - start,
                    )
                )

        group(Opcode.SCHEMA, self._schemas.values())
        group(Opcode.CHANNEL, (c for c, _ in self._channels.values()))
        stats = Statistics(
            attachment_count=len(self._attachment_indexes),
            channel_count=len(self._channels),
            channel_message_counts=dict(self._message_counts),
            chunk_count=len(self._chunk_indexes),
            message_count=sum(self._message_counts.values()),
            message_end_time=self._last_ns,
            message_start_time=self._first_ns or 0,
            metadata_count=len(self._metadata_indexes),
            schema_count=len(self._schemas),
        )
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + builder.count
        for offset in offsets:
            offset.write(builder)
        summary = builder.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(
            struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start), crc
        )
        self._f.write(summary)
        self._write_record(
            Footer(
                summary_start=summary_start,
                summary_offset_start=summary_offset_start,
                summary_crc=crc,
            )
        )


def _check_joint_counts(topic: str, names: Sequence[str], counts: Mapping[str, int]) -> None:
    """JointState arrays are empty or one value per joint name (sensor_msgs/JointState)."""
    bad = {k: n for k, n in counts.items() if n not in (0, len(names))}
    if bad:
        raise ValueError(f"{topic}: {len(names)} joint names but array lengths {bad}")


def _column_block(topic: str, c: Column, value: Any, n: int) -> np.ndarray:
    """A column value as (n, width) float64: a scalar, one row for all, or one per message."""
    arr = np.asarray(value, dtype="<f8")
    if arr.ndim == 0 or arr.shape == (c.width,):
        arr = arr.reshape(-1 if arr.ndim else 1)
        return np.broadcast_to(
            arr if arr.size == c.width else np.full(c.width, arr[0]), (n, c.width)
        )
    if arr.shape == (n,) and c.width == 1 and not c.is_array:
        return arr.reshape(n, 1)
    if arr.shape == (n, c.width):
        return arr
    raise ValueError(f"{topic}: column {c.name} has shape {arr.shape}; expected ({n}, {c.width})")


def tf_message_cdr(
    t_ns: int, transforms: Sequence[tuple[str, str, Sequence[float], Sequence[float]]]
) -> bytes:
    """The CDR payload (little-endian, with its encapsulation header) of a TFMessage whose
    transforms (parent, child, translation (3,), rotation xyzw (4,)) are all stamped t_ns."""
    body = bytearray()

    def align(n: int) -> None:
        body.extend(b"\0" * (-len(body) % n))

    def string(text: str) -> None:
        raw = text.encode("utf-8") + b"\0"
        align(4)
        body.extend(U32.pack(len(raw)) + raw)

    sec, nsec = divmod(int(t_ns), NS)
    body.extend(U32.pack(len(transforms)))
    for parent, child, xyz, q in transforms:
        align(4)
        body.extend(struct.pack("<iI", sec, nsec))
        string(parent)
        string(child)
        align(8)
        body.extend(struct.pack("<7d", *(float(v) for v in (*xyz, *q))))
    return b"\0\1\0\0" + bytes(body)


def run_metadata(*, seed: int | None, created_by: str) -> dict[str, str]:
    """The `topics.META_RUN` record every amr-tool log carries."""
    return {
        "tool_version": __version__,
        "log_format_version": str(topics.LOG_FORMAT_VERSION),
        "seed": "" if seed is None else str(seed),
        "created_by": created_by,
    }

"""The one module that writes and reads MCAP logs (ROS 2 profile, CDR messages, zstd chunks).

Writing: `LogWriter` packs CDR by hand (a template per message layout, numbers filled in with
`struct` per message or with numpy for whole columns) and writes its own chunks, so that a
chunk is closed at least every `chunk_interval_s` of log time and a killed writer leaves a
`.partial` file readable up to its last chunk. Control records use `mcap.records`.

Reading: `read_log` walks the records itself (no footer or index needed), checks chunk CRCs,
and decodes the five amr-tool types vectorised: for given strings and array lengths a CDR
message has a fixed layout, so equal-length payloads are stacked and sliced with numpy.
Other types go through `mcap_ros2`'s generic decoder and are flattened into columns by path.
Damage is reported in `Log.warnings` and `Log.damaged`; unusable files raise `LogReadError`.
The walk's loops are compiled (numba, `nogil`); chunks are decompressed, CRC-checked and
scanned in groups of about one batch on two worker threads a little ahead of the main thread,
which consumes them in file order (so warnings and results do not depend on the threads).
When the summary's statistics give message counts, each topic is decoded straight into
columns preallocated for them. Nothing is kept between calls: reads may run concurrently.
"""

from __future__ import annotations

import contextlib
import gc
import io
import mmap
import os
import stat
import struct
import zlib
from array import array
from collections import defaultdict
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from types import TracebackType
from typing import Any

import lz4.frame
import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap_ros2._dynamic import generate_dynamic

from amr_tool import __version__
from amr_tool.datasets import topics
from amr_tool.datasets.logdata import Log, TopicData, TopicSummary
from amr_tool.datasets.messages import MSGDEFS
from amr_tool.errors import LogReadError, UsageError

MAGIC = b"\x89MCAP0\r\n"
PROFILE = "ros2"
MESSAGE_ENCODING = "cdr"
SCHEMA_ENCODING = "ros2msg"
COMPRESSIONS = ("zstd", "lz4", "none")
PARTIAL_SUFFIX = ".partial"
_ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR little endian, no options
_MAX_CHUNK_BYTES = 16 * 1024 * 1024  # uncompressed; bounds writer memory at high rates
_MAX_UNCOMPRESSED = 1 << 31  # a chunk claiming more than this is treated as damaged
_NS = 1_000_000_000
_BATCH_BYTES = 8 * 1024 * 1024  # decompressed chunk data walked and gathered at once

_REC = struct.Struct("<BQ")
_MSG_HDR = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log_time, publish_time
_MSG_FIELDS = struct.Struct("<HIQQ")
_STAMP = struct.Struct("<iI")
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")


# --- CDR layouts -----------------------------------------------------------------------------
# A message spec is a list of ops: ("stamp",), ("string", name), ("f8", (column, ...)),
# ("f8arr", column, k), ("strseq", name), ("f8seq", column).


def _vec(prefix: str, axes: str = "xyz") -> tuple[str, ...]:
    return tuple(f"{prefix}.{a}" for a in axes)


_HEADER_OPS: list[tuple[Any, ...]] = [("stamp",), ("string", "frame_id")]
_SPECS: dict[str, list[tuple[Any, ...]]] = {
    topics.JOINT_STATE_TYPE: [
        *_HEADER_OPS,
        ("strseq", "name"),
        ("f8seq", "position"),
        ("f8seq", "velocity"),
        ("f8seq", "effort"),
    ],
    topics.IMU_TYPE: [
        *_HEADER_OPS,
        ("f8", _vec("orientation", "xyzw")),
        ("f8arr", "orientation_covariance", 9),
        ("f8", _vec("angular_velocity")),
        ("f8arr", "angular_velocity_covariance", 9),
        ("f8", _vec("linear_acceleration")),
        ("f8arr", "linear_acceleration_covariance", 9),
    ],
    topics.WRENCH_TYPE: [*_HEADER_OPS, ("f8", _vec("wrench.force") + _vec("wrench.torque"))],
    topics.ODOM_TYPE: [
        *_HEADER_OPS,
        ("string", "child_frame_id"),
        ("f8", _vec("pose.pose.position") + _vec("pose.pose.orientation", "xyzw")),
        ("f8arr", "pose.covariance", 36),
        ("f8", _vec("twist.twist.linear") + _vec("twist.twist.angular")),
        ("f8arr", "twist.covariance", 36),
    ],
    topics.POINT_TYPE: [*_HEADER_OPS, ("f8", _vec("point"))],
}
# Values written where a bulk caller gives no column (a unit quaternion, REP 145's -1).
_DEFAULTS: dict[str, dict[str, float | tuple[float, ...]]] = {
    topics.IMU_TYPE: {
        "orientation.w": 1.0,
        "orientation_covariance": (-1.0,) + (0.0,) * 8,
    },
    topics.ODOM_TYPE: {"pose.pose.orientation.w": 1.0},
}


@dataclass(frozen=True, slots=True)
class _Column:
    name: str
    offset: int  # byte offset in the payload (encapsulation header included)
    width: int  # number of float64
    is_array: bool  # (N, width) rather than (N,)


@dataclass(frozen=True, slots=True)
class _Layout:
    """The fixed byte layout of one message type for given strings and array lengths."""

    msgtype: str
    size: int
    template: bytes  # a whole payload with every number zero
    columns: tuple[_Column, ...]
    runs: tuple[tuple[int, int], ...]  # (offset, count) of contiguous float64 runs
    const_idx: np.ndarray  # byte positions that must equal the template (strings, counts)
    strings: tuple[tuple[str, bytes], ...]  # raw string bytes incl. terminator
    names: tuple[bytes, ...]

    def string(self, name: str) -> str:
        raw = dict(self.strings).get(name, b"")
        return raw.rstrip(b"\0").decode("utf-8", errors="replace")


def _build_layout(
    msgtype: str,
    strings: Mapping[str, bytes],
    names: Sequence[bytes],
    counts: Mapping[str, int],
) -> _Layout:
    """Layout of `msgtype`; strings are raw (with their NUL), counts are float64[] lengths."""
    body = bytearray()
    const: list[int] = [0, 1]
    columns: list[_Column] = []

    def align(n: int) -> None:
        body.extend(b"\0" * (-len(body) % n))

    def put_const(data: bytes) -> None:
        start = 4 + len(body)
        body.extend(data)
        const.extend(range(start, start + len(data)))

    for op in _SPECS[msgtype]:
        kind = op[0]
        if kind == "stamp":
            body.extend(b"\0" * 8)
        elif kind == "string":
            align(4)
            raw = strings[op[1]]
            put_const(_U32.pack(len(raw)) + raw)
        elif kind == "f8":
            align(8)
            for name in op[1]:
                columns.append(_Column(name, 4 + len(body), 1, False))
                body.extend(b"\0" * 8)
        elif kind == "f8arr":
            align(8)
            columns.append(_Column(op[1], 4 + len(body), op[2], True))
            body.extend(b"\0" * (8 * op[2]))
        elif kind == "strseq":
            align(4)
            put_const(_U32.pack(len(names)))
            for raw in names:
                align(4)
                put_const(_U32.pack(len(raw)) + raw)
        elif kind == "f8seq":
            align(4)
            n = counts.get(op[1], 0)
            put_const(_U32.pack(n))
            if n:  # an empty sequence has no alignment padding (mcap_ros2, Fast-CDR)
                align(8)
            columns.append(_Column(op[1], 4 + len(body), n, True))
            body.extend(b"\0" * (8 * n))
    runs: list[list[int]] = []
    for c in columns:
        if c.width == 0:
            continue
        if runs and runs[-1][0] + 8 * runs[-1][1] == c.offset:
            runs[-1][1] += c.width
        else:
            runs.append([c.offset, c.width])
    template = _ENCAPSULATION + bytes(body)
    return _Layout(
        msgtype=msgtype,
        size=len(template),
        template=template,
        columns=tuple(columns),
        runs=tuple((a, b) for a, b in runs),
        const_idx=np.array(const, dtype=np.intp),
        strings=tuple((k, bytes(v)) for k, v in strings.items()),
        names=tuple(bytes(n) for n in names),
    )


class _Malformed(Exception):
    """A record or payload shorter than its own fields claim (internal to this module)."""


def _probe(msgtype: str, payload: bytes) -> _Layout | None:
    """The layout of one payload of `msgtype`, or None if it does not parse as that type."""
    n = len(payload)
    if n < 4 or payload[1] != 1:  # only CDR little endian has a fast path
        return None
    pos = 0
    strings: dict[str, bytes] = {}
    names: list[bytes] = []
    counts: dict[str, int] = {}

    def u32() -> int:
        nonlocal pos
        pos += -pos % 4
        if 4 + pos + 4 > n:
            raise _Malformed
        value = int(_U32.unpack_from(payload, 4 + pos)[0])
        pos += 4
        return value

    def raw_string() -> bytes:
        nonlocal pos
        length = u32()
        if 4 + pos + length > n:
            raise _Malformed
        raw = payload[4 + pos : 4 + pos + length]
        pos += length
        return raw

    try:
        for op in _SPECS[msgtype]:
            kind = op[0]
            if kind == "stamp":
                pos += 8
            elif kind == "string":
                strings[op[1]] = raw_string()
            elif kind == "f8":
                pos += -pos % 8 + 8 * len(op[1])
            elif kind == "f8arr":
                pos += -pos % 8 + 8 * op[2]
            elif kind == "strseq":
                count = u32()
                if count > n:
                    raise _Malformed
                names.extend(raw_string() for _ in range(count))
            elif kind == "f8seq":
                count = u32()
                if count > n:
                    raise _Malformed
                counts[op[1]] = count
                if count:
                    pos += -pos % 8 + 8 * count
    except _Malformed:
        return None
    layout = _build_layout(msgtype, strings, names, counts)
    # Some serialisers pad the end to a multiple of 4 or 8; anything longer is not this type.
    return layout if layout.size <= n < layout.size + 8 else None


def _decode_rows(
    layout: _Layout, rows: np.ndarray, skip: frozenset[str] = frozenset()
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Stamps (int64 ns) and float64 columns of (N, >= size) payload rows of one layout.

    skip : column names left out (not copied: an Odometry's two covariances are 72 of its 85
        floats).
    """
    n = len(rows)
    stamp = np.ascontiguousarray(rows[:, 4:12])
    sec = stamp[:, :4].copy().view("<i4")[:, 0].astype(np.int64)
    nsec = stamp[:, 4:].copy().view("<u4")[:, 0].astype(np.int64)
    columns: dict[str, np.ndarray] = {}
    if skip:
        for c in layout.columns:
            if c.name in skip:
                continue
            block = np.ascontiguousarray(rows[:, c.offset : c.offset + 8 * c.width])
            values = block.view("<f8").reshape(n, c.width)
            columns[c.name] = values if c.is_array else values[:, 0]
        return sec * _NS + nsec, columns
    blocks = [
        (off, np.ascontiguousarray(rows[:, off : off + 8 * count]).view("<f8").reshape(n, count))
        for off, count in layout.runs
    ]
    for c in layout.columns:
        if c.width == 0:
            columns[c.name] = np.zeros((n, 0))
            continue
        off, block = next((o, b) for o, b in blocks if o <= c.offset < o + 8 * b.shape[1])
        j = (c.offset - off) // 8
        # Views into the run's block: `_assemble` makes them contiguous in its one copy.
        columns[c.name] = block[:, j : j + c.width] if c.is_array else block[:, j]
    return sec * _NS + nsec, columns


# --- writing ---------------------------------------------------------------------------------


class LogWriter:
    """Writes an amr-tool MCAP log; use as a context manager.

    The file is written to `path + ".partial"` and renamed to `path` on a clean `close()`.
    On an exception inside the `with` block the last chunk is flushed and the `.partial`
    file is left, readable up to that chunk. Times are int nanoseconds; the log time of a
    message is its header stamp unless `log_time_ns` is given.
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
        self._interval_ns = round(chunk_interval_s * _NS)
        self._f = open(self.partial_path, "wb")
        self._closed = False
        self._schemas: dict[str, Schema] = {}
        self._channels: dict[str, tuple[Channel, str]] = {}
        self._sequence: dict[int, int] = defaultdict(int)
        self._message_counts: dict[int, int] = defaultdict(int)
        self._layouts: dict[tuple[Any, ...], _Layout] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._first_ns: int | None = None
        self._last_ns = 0
        self._buf = bytearray()
        self._index: dict[int, array[int]] = {}
        self._chunk_first_ns = 0
        self._chunk_min_ns = 0
        self._chunk_max_ns = 0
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
        self._finish_chunk()
        self._write_record(DataEnd(data_section_crc=0))
        self._write_summary()
        self._f.write(MAGIC)
        self._f.close()
        self._closed = True
        os.replace(self.partial_path, self.path)

    def abandon(self) -> None:
        """Flush the last chunk and close, leaving the `.partial` file (no summary)."""
        if self._closed:
            return
        self._finish_chunk()
        self._f.close()
        self._closed = True

    # --- metadata and attachments ---

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A metadata record (`topics.META_*`); every value must be a string."""
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
            raise TypeError(f"metadata {name}: keys and values must be str")
        from mcap.records import Metadata

        offset = self._f.tell()
        length = self._write_record(Metadata(name=name, metadata=dict(data)))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def add_attachment(
        self, name: str, data: bytes, media_type: str, *, log_time_ns: int = 0
    ) -> None:
        from mcap.records import Attachment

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

    # --- per-message API (the simulator's path) ---

    def write_joint_state(
        self,
        topic: str,
        t_ns: int,
        names: Sequence[str],
        position: Sequence[float] | np.ndarray,
        velocity: Sequence[float] | np.ndarray = (),
        effort: Sequence[float] | np.ndarray = (),
        frame_id: str = "",
        *,
        log_time_ns: int | None = None,
    ) -> None:
        """sensor_msgs/msg/JointState; velocity and effort may be empty (ROS convention)."""
        counts = {"position": len(position), "velocity": len(velocity), "effort": len(effort)}
        _check_joint_counts(topic, names, counts)
        layout = self._layout(topics.JOINT_STATE_TYPE, {"frame_id": frame_id}, tuple(names), counts)
        values = (*position, *velocity, *effort)
        self._write_one(topic, layout, t_ns, values, log_time_ns)

    def write_imu(
        self,
        topic: str,
        t_ns: int,
        frame_id: str,
        angular_velocity: Sequence[float] | np.ndarray,
        linear_acceleration: Sequence[float] | np.ndarray,
        orientation_xyzw: Sequence[float] | np.ndarray | None = None,
        *,
        orientation_covariance: Sequence[float] | np.ndarray | None = None,
        angular_velocity_covariance: Sequence[float] | np.ndarray | None = None,
        linear_acceleration_covariance: Sequence[float] | np.ndarray | None = None,
        log_time_ns: int | None = None,
    ) -> None:
        """sensor_msgs/msg/Imu. Without an orientation, orientation_covariance[0] = -1 (REP 145)."""
        if orientation_xyzw is None:
            orientation_xyzw = (0.0, 0.0, 0.0, 1.0)
            if orientation_covariance is None:
                orientation_covariance = (-1.0,) + (0.0,) * 8
        zeros9 = (0.0,) * 9
        values = (
            *orientation_xyzw,
            *(zeros9 if orientation_covariance is None else orientation_covariance),
            *angular_velocity,
            *(zeros9 if angular_velocity_covariance is None else angular_velocity_covariance),
            *linear_acceleration,
            *(zeros9 if linear_acceleration_covariance is None else linear_acceleration_covariance),
        )
        layout = self._layout(topics.IMU_TYPE, {"frame_id": frame_id})
        self._write_one(topic, layout, t_ns, values, log_time_ns)

    def write_wrench(
        self,
        topic: str,
        t_ns: int,
        frame_id: str,
        force: Sequence[float] | np.ndarray,
        torque: Sequence[float] | np.ndarray,
        *,
        log_time_ns: int | None = None,
    ) -> None:
        """geometry_msgs/msg/WrenchStamped."""
        layout = self._layout(topics.WRENCH_TYPE, {"frame_id": frame_id})
        self._write_one(topic, layout, t_ns, (*force, *torque), log_time_ns)

    def write_odometry(
        self,
        topic: str,
        t_ns: int,
        frame_id: str,
        child_frame_id: str,
        position: Sequence[float] | np.ndarray,
        quat_xyzw: Sequence[float] | np.ndarray,
        linear: Sequence[float] | np.ndarray,
        angular: Sequence[float] | np.ndarray,
        *,
        pose_covariance: Sequence[float] | np.ndarray | None = None,
        twist_covariance: Sequence[float] | np.ndarray | None = None,
        log_time_ns: int | None = None,
    ) -> None:
        """nav_msgs/msg/Odometry: pose in frame_id, twist in child_frame_id."""
        zeros36 = (0.0,) * 36
        values = (
            *position,
            *quat_xyzw,
            *(zeros36 if pose_covariance is None else pose_covariance),
            *linear,
            *angular,
            *(zeros36 if twist_covariance is None else twist_covariance),
        )
        layout = self._layout(
            topics.ODOM_TYPE, {"frame_id": frame_id, "child_frame_id": child_frame_id}
        )
        self._write_one(topic, layout, t_ns, values, log_time_ns)

    def write_point(
        self,
        topic: str,
        t_ns: int,
        frame_id: str,
        point: Sequence[float] | np.ndarray,
        *,
        log_time_ns: int | None = None,
    ) -> None:
        """geometry_msgs/msg/PointStamped."""
        layout = self._layout(topics.POINT_TYPE, {"frame_id": frame_id})
        self._write_one(topic, layout, t_ns, tuple(point), log_time_ns)

    # --- bulk API (generators) ---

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
        if msgtype not in _SPECS:
            raise ValueError(f"{topic}: no packer for {msgtype}; known: {sorted(_SPECS)}")
        counts = {}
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
        sec, nsec = np.divmod(stamps, _NS)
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

        self._finish_chunk()  # bulk chunks hold one topic each; never mix with an open chunk
        window = (log_times - log_times[0]) // self._interval_ns
        per_chunk = max(1, _MAX_CHUNK_BYTES // rec_size)
        window = window * (n // per_chunk + 1) + np.arange(n) // per_chunk
        starts = np.flatnonzero(np.r_[True, window[1:] != window[:-1]])
        ends = np.r_[starts[1:], n]
        for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
            offsets = np.arange(b - a, dtype=np.uint64) * np.uint64(rec_size)
            index = np.stack([log_times[a:b].astype(np.uint64), offsets], axis=1)
            self._write_chunk(
                rec[a:b].tobytes(),
                int(log_times[a:b].min()),
                int(log_times[a:b].max()),
                {cid: index.astype("<u8").tobytes()},
            )
        self._note_times(int(log_times.min()), int(log_times.max()))

    # --- internals ---

    def _layout(
        self,
        msgtype: str,
        strings: Mapping[str, str],
        names: tuple[str, ...] = (),
        counts: Mapping[str, int] | None = None,
    ) -> _Layout:
        key = (msgtype, tuple(strings.items()), names, tuple((counts or {}).items()))
        layout = self._layouts.get(key)
        if layout is None:
            raw = {k: v.encode("utf-8") + b"\0" for k, v in strings.items()}
            encoded = [nm.encode("utf-8") + b"\0" for nm in names]
            layout = _build_layout(msgtype, raw, encoded, counts or {})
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

    def _write_one(
        self,
        topic: str,
        layout: _Layout,
        t_ns: int,
        values: Sequence[float],
        log_time_ns: int | None,
    ) -> None:
        payload = bytearray(layout.template)
        t_ns = int(t_ns)
        sec, nsec = divmod(t_ns, _NS)
        _STAMP.pack_into(payload, 4, sec, nsec)
        i = 0
        for offset, count in layout.runs:
            struct.pack_into(f"<{count}d", payload, offset, *values[i : i + count])
            i += count
        if i != len(values):
            raise ValueError(f"{topic}: {len(values)} numbers given, the layout takes {i}")
        cid = self._channel(topic, layout.msgtype).id
        t_log = t_ns if log_time_ns is None else int(log_time_ns)
        if self._index and (
            t_log - self._chunk_first_ns >= self._interval_ns or len(self._buf) > _MAX_CHUNK_BYTES
        ):
            self._finish_chunk()
        if not self._index:
            self._chunk_first_ns = self._chunk_min_ns = self._chunk_max_ns = t_log
        else:
            self._chunk_min_ns = min(self._chunk_min_ns, t_log)
            self._chunk_max_ns = max(self._chunk_max_ns, t_log)
        entries = self._index.get(cid)
        if entries is None:
            entries = self._index[cid] = array("Q")
        entries.append(t_log)
        entries.append(len(self._buf))
        seq = self._sequence[cid]
        self._sequence[cid] = seq + 1
        self._message_counts[cid] += 1
        self._buf += _MSG_HDR.pack(
            Opcode.MESSAGE, 22 + len(payload), cid, seq & 0xFFFFFFFF, t_log, t_log
        )
        self._buf += payload
        self._note_times(t_log, t_log)

    def _note_times(self, lo: int, hi: int) -> None:
        self._first_ns = lo if self._first_ns is None else min(self._first_ns, lo)
        self._last_ns = max(self._last_ns, hi)

    def _finish_chunk(self) -> None:
        if not self._index:
            return
        indexes = {cid: entries.tobytes() for cid, entries in self._index.items()}
        self._write_chunk(bytes(self._buf), self._chunk_min_ns, self._chunk_max_ns, indexes)
        self._buf = bytearray()
        self._index = {}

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
            + _U32.pack(len(name))
            + name.encode()
            + _U64.pack(len(packed))
        )
        chunk_start = self._f.tell()
        self._f.write(_REC.pack(Opcode.CHUNK, len(head) + len(packed)))
        self._f.write(head)
        self._f.write(packed)
        chunk_length = self._f.tell() - chunk_start
        index_start = self._f.tell()
        offsets: dict[int, int] = {}
        for cid, pairs in indexes.items():
            offsets[cid] = self._f.tell()
            self._f.write(_REC.pack(Opcode.MESSAGE_INDEX, 2 + 4 + len(pairs)))
            self._f.write(_U16.pack(cid) + _U32.pack(len(pairs)))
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


def _column_block(topic: str, c: _Column, value: Any, n: int) -> np.ndarray:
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


def run_metadata(*, seed: int | None, created_by: str) -> dict[str, str]:
    """The `topics.META_RUN` record every amr-tool log carries."""
    return {
        "tool_version": __version__,
        "log_format_version": str(topics.LOG_FORMAT_VERSION),
        "seed": "" if seed is None else str(seed),
        "created_by": created_by,
    }


# --- reading: the record walk ----------------------------------------------------------------


@dataclass(slots=True)
class _ChannelInfo:
    id: int
    topic: str
    msgtype: str
    schema_text: str
    usable: bool


@dataclass(slots=True)
class _FileState:
    """What a walk over a file found, besides the messages."""

    path: str
    profile: str = ""
    library: str = ""
    schemas: dict[int, tuple[str, str, bytes]] = field(default_factory=dict)
    channels: dict[int, _ChannelInfo] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    damaged: bool = False
    complete: bool = False
    chunks: int = 0
    bad_chunks: int = 0
    bad_messages: dict[int, int] = field(default_factory=lambda: defaultdict(int))
    unknown_channel_messages: int = 0
    message_counts: dict[int, int] | None = None  # per channel, from the summary (a hint)

    def damage(self, text: str) -> None:
        self.damaged = True
        self.warnings.append(text)


class _Cursor:
    """Bounded little-endian reads from a record body; overruns raise `_Malformed`."""

    __slots__ = ("data", "end", "pos")

    def __init__(self, data: bytes | memoryview | mmap.mmap, start: int, end: int) -> None:
        self.data, self.pos, self.end = data, start, end

    def take(self, n: int) -> int:
        start = self.pos
        if n < 0 or start + n > self.end:
            raise _Malformed
        self.pos += n
        return start

    def u16(self) -> int:
        return int(_U16.unpack_from(self.data, self.take(2))[0])

    def u32(self) -> int:
        return int(_U32.unpack_from(self.data, self.take(4))[0])

    def u64(self) -> int:
        return int(_U64.unpack_from(self.data, self.take(8))[0])

    def raw(self, n: int) -> bytes:
        start = self.take(n)
        return bytes(self.data[start : start + n])

    def string(self) -> str:
        return self.raw(self.u32()).decode("utf-8", errors="replace")

    def string_map(self) -> dict[str, str]:
        start = self.take(self.u32())  # the map's bytes; pos is now past them
        stop, outer_end = self.pos, self.end
        self.pos, self.end = start, stop
        out: dict[str, str] = {}
        while self.pos < stop:
            key = self.string()
            out[key] = self.string()
        self.end = outer_end
        return out


# One batch of message records: buffer, channel ids, payload offsets/lengths, log times.
_Batch = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
_OnBatch = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], None]


def _open_map(path: Path) -> tuple[Any, mmap.mmap]:
    where = str(path)
    if not path.exists():
        raise LogReadError(where, "the file does not exist", "Check the path.")
    if path.is_dir():
        hint = ""
        if any(path.glob("*.mcap")):
            hint = f" It holds {', '.join(p.name for p in sorted(path.glob('*.mcap'))[:3])}."
        raise LogReadError(
            where, "it is a directory, not an MCAP file", "Pass the .mcap file." + hint
        )
    try:
        # O_NONBLOCK: opening a FIFO for reading would otherwise wait for a writer forever.
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        raise LogReadError(
            where, f"it cannot be opened ({exc.strerror})", "Check its permissions."
        ) from None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise LogReadError(
            where,
            "it is not a regular file (a pipe, socket or device)",
            "Save the log to a file first and pass that file.",
        )
    f = os.fdopen(fd, "rb")
    size = os.fstat(f.fileno()).st_size
    if size == 0:
        f.close()
        raise LogReadError(
            where, "the file is empty", "The recording produced no data; record again."
        )
    try:
        mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    except (OSError, ValueError) as exc:
        f.close()
        raise LogReadError(where, f"it cannot be mapped ({exc})", "Check the file.") from None
    if mm[: len(MAGIC)] != MAGIC:
        mm.close()
        f.close()
        raise LogReadError(
            where,
            "it does not start with the MCAP magic bytes (not an MCAP file, or cut off in its "
            "first 8 bytes)",
            "amr-tool reads ROS 2 logs in MCAP format; convert ROS 1 bags or db3 bags with "
            "`rosbags-convert --dst-storage mcap`.",
        )
    return f, mm


@contextmanager
def _gc_paused() -> Iterator[None]:
    enabled = gc.isenabled()
    gc.disable()  # PITFALLS.md: the collector costs 35-40 % of read speed on big logs
    try:
        yield
    finally:
        if enabled:
            gc.enable()


class _RecordCollector:
    """Message record positions collected one at a time (out-of-chunk messages)."""

    def __init__(self) -> None:
        self.ch = array("H")
        self.off = array("Q")
        self.ln = array("Q")
        self.t = array("Q")

    def add_record(self, data: Any, body: int, length: int) -> None:
        if length < 22:
            return
        cid, _, t, _ = _MSG_FIELDS.unpack_from(data, body)
        self.ch.append(cid)
        self.off.append(body + 22)
        self.ln.append(length - 22)
        self.t.append(t)

    def batch(self, buf: np.ndarray) -> _Batch | None:
        if not self.ch:
            return None
        return (
            buf,
            np.frombuffer(self.ch, dtype=np.uint16).astype(np.int64),
            np.frombuffer(self.off, dtype=np.uint64).astype(np.int64),
            np.frombuffer(self.ln, dtype=np.uint64).astype(np.int64),
            np.frombuffer(self.t, dtype=np.uint64).astype(np.int64),
        )


def _control_record(op: int, data: Any, body: int, end: int, pos: int, state: _FileState) -> None:
    """Header, schema, channel, metadata and attachment records; others are skipped."""
    cur = _Cursor(data, body, end)
    try:
        if op == Opcode.HEADER:
            state.profile = cur.string()
            state.library = cur.string()
        elif op == Opcode.SCHEMA:
            sid = cur.u16()
            name = cur.string()
            encoding = cur.string()
            state.schemas[sid] = (name, encoding, cur.raw(cur.u32()))
        elif op == Opcode.CHANNEL:
            _add_channel(cur, state)
        elif op == Opcode.METADATA:
            name = cur.string()
            state.metadata[name] = cur.string_map()
        elif op == Opcode.ATTACHMENT:
            cur.u64()
            cur.u64()
            name = cur.string()
            cur.string()
            state.attachments[name] = cur.raw(cur.u64())
    except _Malformed:
        state.damage(f"the record at byte {pos} (opcode 0x{op:02x}) is malformed; skipped")


def _add_channel(cur: _Cursor, state: _FileState) -> None:
    cid = cur.u16()
    sid = cur.u16()
    topic = cur.string()
    encoding = cur.string()
    cur.string_map()
    if cid in state.channels:
        return
    schema = state.schemas.get(sid)
    name, schema_encoding, data = schema if schema is not None else ("", "", b"")
    usable = encoding == MESSAGE_ENCODING and schema_encoding == SCHEMA_ENCODING
    if not usable:
        state.warnings.append(
            f"topic {topic} uses message encoding '{encoding}' and schema encoding "
            f"'{schema_encoding or 'none'}', not ROS 2 CDR/ros2msg; it was skipped"
        )
    state.channels[cid] = _ChannelInfo(
        id=cid,
        topic=topic,
        msgtype=name,
        schema_text=data.decode("utf-8", errors="replace"),
        usable=usable,
    )


def _walk(path: Path, state: _FileState, on_batch: _OnBatch) -> None:
    """Walk every record of the file at `path`, handing message records to `on_batch`."""
    f, mm = _open_map(path)
    try:
        with _gc_paused():
            _walk_file(mm, state, on_batch)
    finally:
        mm.close()
        f.close()


# Records the walk acts on; the others (indexes, statistics, summary offsets) are skipped.
_WALKED_OPS = np.array(
    [
        Opcode.HEADER,
        Opcode.SCHEMA,
        Opcode.CHANNEL,
        Opcode.MESSAGE,
        Opcode.CHUNK,
        Opcode.METADATA,
        Opcode.ATTACHMENT,
    ],
    dtype=np.uint8,
)
_COMPRESSION_NONE, _COMPRESSION_ZSTD, _COMPRESSION_LZ4, _COMPRESSION_OTHER = 0, 1, 2, 3
_AHEAD = 2  # chunk groups decompressed ahead of the gatherer (bounds memory: ~9 MiB each)
_WORKERS = 2


@dataclass(frozen=True, slots=True)
class _ChunkHeads:
    """Header fields of every chunk record of a file (`_chunk_heads`), one entry per chunk."""

    ok: np.ndarray  # bool: the header parses within the record
    uncompressed_size: np.ndarray  # uint64
    crc: np.ndarray  # uint32
    compression: np.ndarray  # int8 `_COMPRESSION_*`
    data_start: np.ndarray  # int64 file offset of the compressed records
    data_length: np.ndarray  # int64
    name_start: np.ndarray  # int64 file offset of the compression name
    name_length: np.ndarray  # int64


@dataclass(frozen=True, slots=True)
class _Inflated:
    """One group of chunks decompressed, checked and scanned by a worker: records joined."""

    data: np.ndarray  # uint8
    pieces: dict[int, tuple[int, int] | str]  # chunk number -> (offset, length) in data, or damage
    scan: tuple[np.ndarray, ...]  # `_scan_chunks` of data over its pieces


def _walk_file(mm: mmap.mmap, state: _FileState, on_batch: _OnBatch) -> None:
    """The file's records in order; chunks are decompressed on worker threads, ahead.

    The top-level records and every chunk header are found by compiled scans; the walk
    then consumes them in file order, so that warnings, batches and definitions come in the
    same order as a record-by-record walk.
    """
    size = len(mm)
    kern = _kernels()
    view = np.frombuffer(mm, dtype=np.uint8)
    try:
        starts, ops, lengths, stop = kern.scan_file(view, len(MAGIC))
        state.message_counts = _summary_counts(mm, view, kern)
        ends = np.flatnonzero((ops == Opcode.DATA_END) | (ops == Opcode.FOOTER))
        n_walked = int(ends[0]) if len(ends) else len(ops)
        sel = np.flatnonzero(np.isin(ops[:n_walked], _WALKED_OPS))
        ev_start, ev_op, ev_len = starts[sel], ops[sel], lengths[sel]
        is_chunk = ev_op == Opcode.CHUNK
        heads = _ChunkHeads(*kern.chunk_heads(view, ev_start[is_chunk], ev_len[is_chunk]))
    finally:
        del view  # the map cannot close while a view exists
    _drop_pages(mm, 0, size)  # the scan touched every page; the workers fault in what they read

    groups, group_of = _chunk_groups(ev_op, heads)
    ok_list, group_list = heads.ok.tolist(), group_of.tolist()
    chunk_jobs = _chunk_jobs(heads, ev_start[is_chunk].tolist())
    # One pool per read (no shared state); a log of one batch is decompressed inline.
    pool = (
        ThreadPoolExecutor(max_workers=_WORKERS, thread_name_prefix="amr-mcap-read")
        if len(groups) > 1
        else None
    )
    futures: dict[int, Future[_Inflated]] = {}

    def submit(g: int) -> None:
        if g < len(groups) and g not in futures:
            jobs = [chunk_jobs[j] for j in groups[g]]
            if pool is None:
                futures[g] = Future()
                futures[g].set_result(_inflate_group(mm, jobs))
            else:
                futures[g] = pool.submit(_inflate_group, mm, jobs)

    loose = _RecordCollector()
    # (a worker's group or a chunk's records, offset, length, chunk position)
    pending: list[tuple[_Inflated | bytes, int, int, int]] = []
    pending_bytes = 0

    def flush() -> None:
        nonlocal pending_bytes
        if pending:
            batch = _gather_batch(pending, state, kern)
            pending.clear()
            pending_bytes = 0
            if batch is not None:
                on_batch(*batch)

    try:
        for g in range(min(_AHEAD, len(groups))):
            submit(g)
        current: tuple[int, _Inflated] | None = None
        j = -1
        for pos, op, length in zip(ev_start.tolist(), ev_op.tolist(), ev_len.tolist(), strict=True):
            body, end = pos + 9, pos + 9 + length
            if op == Opcode.CHUNK:
                j += 1
                if not ok_list[j]:
                    state.bad_chunks += 1
                    state.damage(f"the chunk at byte {pos} has a malformed header; skipped")
                    continue
                state.chunks += 1
                g = group_list[j]
                if g >= 0:
                    if current is None or current[0] != g:
                        current = (g, futures.pop(g).result())
                        submit(g + _AHEAD)
                    piece = current[1].pieces[j]
                    if isinstance(piece, str):
                        state.bad_chunks += 1
                        state.damage(piece)
                        continue
                    source: _Inflated | bytes = current[1]
                    offset, n = piece
                else:
                    out = _inflate(mm, *chunk_jobs[j][1:], None)
                    if isinstance(out, str):
                        state.bad_chunks += 1
                        state.damage(out)
                        continue
                    source, offset, n = out, 0, len(out)
                pending.append((source, offset, n, pos))
                pending_bytes += n
                # Chunks are gathered in batches: numpy's per-call cost is paid once per batch.
                if pending_bytes >= _BATCH_BYTES:
                    flush()
            elif op == Opcode.MESSAGE:
                loose.add_record(mm, body, length)
            else:
                if op in (Opcode.SCHEMA, Opcode.CHANNEL):
                    flush()  # pending chunks came before this definition
                _control_record(op, mm, body, end, pos, state)
        current = None
        if len(ends):
            last = int(ends[0])
            end = int(starts[last]) + 9 + int(lengths[last])
            state.complete = True
            if mm[size - len(MAGIC) :] != MAGIC or size - len(MAGIC) < end:
                # All data is here; only the index after it is cut off.
                state.warnings.append(
                    f"the summary after byte {end} is cut off (no closing magic); all messages "
                    "were read, but indexed readers may refuse the file"
                )
        else:
            _note_cut_off(mm, int(stop), state)
        flush()
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    if loose.ch:
        view = np.frombuffer(mm, dtype=np.uint8)
        batch = loose.batch(view)
        assert batch is not None
        on_batch(*batch)
        del batch, view  # the map cannot close while a view exists


def _note_cut_off(mm: mmap.mmap, pos: int, state: _FileState) -> None:
    """The damage warning for a walk that stopped at byte `pos` without a data end record."""
    size = len(mm)
    if pos + 9 > size:
        if pos < size:
            state.damage(
                f"the file ends inside a record header at byte {pos} ({size - pos} bytes "
                "after the last complete record were lost): the writer did not finish"
            )
        else:
            state.damage(
                f"the file ends at byte {size} without a footer: the writer did not "
                "finish; everything up to the last complete record was read"
            )
        return
    op, length = _REC.unpack_from(mm, pos)
    state.damage(
        f"the record at byte {pos} (opcode 0x{op:02x}) claims {length} bytes but "
        f"only {size - pos - 9} remain: the file was cut off; the last "
        f"{size - pos} bytes were lost"
    )


def _drop_pages(mm: mmap.mmap, start: int, stop: int) -> None:
    """Release the mapped file pages of [start, stop) from this process's resident set.

    The pages stay in the page cache; a later read faults them back in. Without this the
    whole mapped file counts towards the reader's peak memory.
    """
    advice = getattr(mmap, "MADV_DONTNEED", None)
    if advice is None:
        return
    page = mmap.PAGESIZE
    lo = start - start % page
    hi = min(len(mm), stop + -stop % page)
    if hi > lo:
        mm.madvise(advice, lo, hi - lo)


def _chunk_groups(ev_op: np.ndarray, heads: _ChunkHeads) -> tuple[list[list[int]], np.ndarray]:
    """Chunks handed to the workers, grouped as the walk will batch them if none is damaged.

    Returns the groups (chunk numbers) and each chunk's group (-1: read on the main thread,
    a header that is malformed, oversized or names an unknown compression).
    """
    usable = (
        heads.ok
        & (heads.uncompressed_size <= np.uint64(_MAX_UNCOMPRESSED))
        & (heads.compression != _COMPRESSION_OTHER)
    )
    group_of = np.full(len(usable), -1, dtype=np.int64)
    groups: list[list[int]] = []
    current: list[int] = []
    filled = 0
    sizes = heads.uncompressed_size.tolist()
    usable_list = usable.tolist()
    j = -1
    for op in ev_op.tolist():
        if op == Opcode.CHUNK:
            j += 1
            if usable_list[j]:
                current.append(j)
                filled += sizes[j]
                if filled >= _BATCH_BYTES:
                    groups.append(current)
                    current, filled = [], 0
        elif op in (Opcode.SCHEMA, Opcode.CHANNEL) and current:
            groups.append(current)
            current, filled = [], 0
    if current:
        groups.append(current)
    for g, members in enumerate(groups):
        group_of[members] = g
    return groups, group_of


# (number, data start, data length, compression, uncompressed size, crc, name start,
# name length, record position) of one chunk
_Job = tuple[int, int, int, int, int, int, int, int, int]


def _chunk_jobs(heads: _ChunkHeads, chunk_pos: list[int]) -> list[_Job]:
    """Per chunk: (number, data start, data length, compression, uncompressed size, crc,
    name start, name length, record position), as Python ints."""
    return list(
        zip(
            range(len(chunk_pos)),
            heads.data_start.tolist(),
            heads.data_length.tolist(),
            heads.compression.tolist(),
            heads.uncompressed_size.tolist(),
            heads.crc.tolist(),
            heads.name_start.tolist(),
            heads.name_length.tolist(),
            chunk_pos,
            strict=True,
        )
    )


def _inflate_group(mm: mmap.mmap, jobs: Sequence[_Job]) -> _Inflated:
    """Decompress, check and scan a group of chunks (runs on a worker thread: zstd, crc32 and
    the scan release the GIL). Damaged chunks get their warning text instead of a piece.

    A zstd frame that declares the chunk's size is decompressed straight into its slice of
    the group's buffer; anything else (and any failure, for its exact warning) goes through
    `_inflate`, as a chunk read on its own would.
    """
    dctx = zstandard.ZstdDecompressor()  # one per task: a decompressor is not thread-safe
    packed = memoryview(mm)
    try:
        direct: dict[int, bool] = {}
        inflated: dict[int, bytes | str] = {}
        total = 0
        for j, start, n, compression, usize, crc, name_start, name_length, pos in jobs:
            if compression == _COMPRESSION_ZSTD and (
                zstandard.frame_content_size(packed[start : start + n]) == usize
            ):
                direct[j] = True
                total += usize
            else:
                out = _inflate(
                    mm, start, n, compression, usize, crc, name_start, name_length, pos, dctx
                )
                inflated[j] = out
                total += 0 if isinstance(out, str) else len(out)
        data = np.empty(total, dtype=np.uint8)
        target = data.data  # a memoryview of the buffer
        pieces: dict[int, tuple[int, int] | str] = {}
        at = 0
        for j, start, n, compression, usize, crc, name_start, name_length, pos in jobs:
            if direct.get(j):
                piece = target[at : at + usize]
                try:
                    filled = _unzstd_into(packed[start : start + n], piece, dctx)
                except zstandard.ZstdError:
                    filled = -1
                if filled == usize and (crc == 0 or zlib.crc32(piece) == crc):
                    pieces[j] = (at, usize)
                    at += usize
                    continue
                out = _inflate(
                    mm, start, n, compression, usize, crc, name_start, name_length, pos, dctx
                )
            else:
                out = inflated[j]
            if isinstance(out, str):
                pieces[j] = out
            else:
                target[at : at + len(out)] = out
                pieces[j] = (at, len(out))
                at += len(out)
    finally:  # the map cannot close while a view of it exists
        packed.release()
    if jobs:
        _drop_pages(mm, jobs[0][1], jobs[-1][1] + jobs[-1][2])
    data = data[:at]
    bounds = np.array([p for p in pieces.values() if not isinstance(p, str)], dtype=np.int64)
    scan = _kernels().scan_chunks(data, bounds.reshape(-1, 2))
    return _Inflated(data=data, pieces=pieces, scan=scan)


def _unzstd_into(packed: memoryview, out: memoryview, dctx: zstandard.ZstdDecompressor) -> int:
    """Decompress one zstd frame into `out` (its declared size); returns the bytes written,
    or -1 if the frame holds more."""
    reader = dctx.stream_reader(packed, read_size=len(packed) + 1)
    filled = 0
    while filled < len(out):
        got = reader.readinto(out[filled:])
        if not got:
            break
        filled += got
    if filled == len(out) and reader.read(1):
        return -1
    return filled


def _inflate(
    mm: mmap.mmap,
    start: int,
    n: int,
    compression: int,
    uncompressed_size: int,
    crc: int,
    name_start: int,
    name_length: int,
    pos: int,
    dctx: zstandard.ZstdDecompressor | None,
) -> bytes | str:
    """The verified, decompressed records of the chunk at `pos`, or the damage warning."""
    if uncompressed_size > _MAX_UNCOMPRESSED:
        return f"the chunk at byte {pos} claims {uncompressed_size} uncompressed bytes; skipped"
    if compression == _COMPRESSION_OTHER:
        name = bytes(mm[name_start : name_start + name_length]).decode("utf-8", errors="replace")
        return (
            f"the chunk at byte {pos} uses compression '{name}', which amr-tool "
            "cannot decompress (it reads zstd, lz4 and none); skipped"
        )
    packed = memoryview(mm)[start : start + n]
    try:
        if compression == _COMPRESSION_NONE:
            data = bytes(packed)
        elif compression == _COMPRESSION_ZSTD:
            data = _unzstd(packed, uncompressed_size, dctx or zstandard.ZstdDecompressor())
        else:
            data = lz4.frame.decompress(packed)
    except (zstandard.ZstdError, RuntimeError, ValueError) as exc:
        return f"the chunk at byte {pos} does not decompress ({exc}); skipped"
    finally:
        packed.release()
    if len(data) != uncompressed_size:
        return (
            f"the chunk at byte {pos} decompresses to {len(data)} bytes, not the "
            f"{uncompressed_size} it declares; skipped"
        )
    if crc != 0 and zlib.crc32(data) != crc:
        return f"the chunk at byte {pos} fails its CRC check (corrupted); skipped"
    return data


def _unzstd(packed: memoryview, declared: int, dctx: zstandard.ZstdDecompressor) -> bytes:
    """Decompress a zstd chunk, allocating no more than the data really holds (+16 MiB)."""
    size = zstandard.frame_content_size(packed)
    if size >= 0:
        if size != declared:
            raise ValueError(f"its zstd frame holds {size} bytes, the chunk declares {declared}")
        return dctx.decompress(packed)
    # No size in the frame: read in pieces, so a corrupt declared size cannot allocate.
    reader = dctx.stream_reader(io.BytesIO(packed))
    pieces, total = [], 0
    while total <= declared:
        piece = reader.read(16 * 1024 * 1024)
        if not piece:
            break
        pieces.append(piece)
        total += len(piece)
    return b"".join(pieces)


def _summary_counts(mm: mmap.mmap, view: np.ndarray, kern: _Kernels) -> dict[int, int] | None:
    """Message counts per channel id from the summary's statistics record, if trustworthy.

    Only a hint for preallocating columns: None when the file has no footer, the summary
    fails its CRC, or the counts are implausible for the file's size.
    """
    size = len(mm)
    footer = size - len(MAGIC) - 29
    if footer <= len(MAGIC) or mm[size - len(MAGIC) :] != MAGIC:
        return None
    op, length, summary_start, _, crc = struct.unpack_from("<BQQQI", mm, footer)
    if op != Opcode.FOOTER or length != 20 or not len(MAGIC) <= summary_start < footer:
        return None
    if crc != 0 and zlib.crc32(mm[summary_start : footer + 25]) != crc:
        return None
    starts, ops, lengths, _ = kern.scan_file(view[:footer], summary_start)
    found = np.flatnonzero(ops == Opcode.STATISTICS)
    if not len(found):
        return None
    body, end = int(starts[found[0]]) + 9, int(starts[found[0]]) + 9 + int(lengths[found[0]])
    cur = _Cursor(mm, body, end)
    counts: dict[int, int] = {}
    try:
        cur.take(42)  # message, schema, channel, attachment, metadata, chunk counts; times
        map_start = cur.take(cur.u32())
        stop = cur.pos
        cur.pos, cur.end = map_start, stop
        while cur.pos < stop:
            cid = cur.u16()
            counts[cid] = cur.u64()
    except _Malformed:
        return None
    if sum(counts.values()) > size:  # a message record takes more than one byte of the file
        return None
    return counts


@dataclass(frozen=True, slots=True)
class _Kernels:
    """The reader's compiled loops (`_kernels()`), all `nogil` so worker threads overlap."""

    scan_file: Callable[..., tuple[np.ndarray, np.ndarray, np.ndarray, int]]
    chunk_heads: Callable[..., tuple[np.ndarray, ...]]
    scan_chunks: Callable[..., tuple[np.ndarray, ...]]
    rows_match: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@cache
def _kernels() -> _Kernels:
    import numba  # imported on first read: the writer's users need not pay ~0.3 s for it

    jit = numba.njit(cache=True, nogil=True)
    return _Kernels(
        scan_file=jit(_scan_file),
        chunk_heads=jit(_chunk_heads),
        scan_chunks=jit(_scan_chunks),
        rows_match=jit(_rows_match),
    )


def _rows_match(rows: np.ndarray, at: np.ndarray, expected: np.ndarray) -> np.ndarray:
    """Which (N, L) uint8 rows hold `expected` at byte positions `at` (a layout's strings and
    counts): bool (N,)."""
    n = rows.shape[0]
    out = np.ones(n, np.bool_)
    for i in range(n):
        for j in range(at.shape[0]):
            if rows[i, at[j]] != expected[j]:
                out[i] = False
                break
    return out


def _scan_file(buf: np.ndarray, start: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Record starts, opcodes and lengths of the record sequence buf[start:] (uint8).

    Stops at the first record whose header or length runs past the buffer; returns where it
    stopped. Two passes (count, then fill), so nothing is allocated for records not there.
    """
    n = buf.shape[0]
    count = 0
    p = start
    while p + 9 <= n:
        length = np.uint64(0)
        for k in range(8):
            length |= np.uint64(buf[p + 1 + k]) << np.uint64(8 * k)
        if length > np.uint64(n - p - 9):
            break
        count += 1
        p += 9 + int(length)
    starts = np.empty(count, np.int64)
    ops = np.empty(count, np.uint8)
    lengths = np.empty(count, np.int64)
    p = start
    for i in range(count):
        length = np.uint64(0)
        for k in range(8):
            length |= np.uint64(buf[p + 1 + k]) << np.uint64(8 * k)
        starts[i] = p
        ops[i] = buf[p]
        lengths[i] = np.int64(length)
        p += 9 + int(length)
    return starts, ops, lengths, p


def _chunk_heads(
    buf: np.ndarray, starts: np.ndarray, lengths: np.ndarray
) -> tuple[np.ndarray, ...]:
    """`_ChunkHeads` fields of the chunk records at `starts` (whole records within buf).

    Each read is bounded by its record, as `_Cursor` does: a field that would run past the
    record leaves `ok` False.
    """
    k = starts.shape[0]
    ok = np.zeros(k, np.bool_)
    usize = np.zeros(k, np.uint64)
    crc = np.zeros(k, np.uint32)
    compression = np.zeros(k, np.int8)
    data_start = np.zeros(k, np.int64)
    data_length = np.zeros(k, np.int64)
    name_start = np.zeros(k, np.int64)
    name_length = np.zeros(k, np.int64)
    for i in range(k):
        p = starts[i] + 9
        end = p + lengths[i]
        if p + 28 > end:  # message start/end times, uncompressed size, crc
            continue
        size = np.uint64(0)
        for b in range(8):
            size |= np.uint64(buf[p + 16 + b]) << np.uint64(8 * b)
        usize[i] = size
        c = np.uint32(0)
        for b in range(4):
            c |= np.uint32(buf[p + 24 + b]) << np.uint32(8 * b)
        crc[i] = c
        p += 28
        if p + 4 > end:
            continue
        name_len = 0
        for b in range(4):
            name_len |= int(buf[p + b]) << (8 * b)
        p += 4
        if name_len > end - p:
            continue
        name_start[i] = p
        name_length[i] = name_len
        if name_len == 0:
            compression[i] = 0
        elif (
            name_len == 4
            and buf[p] == 122  # "zstd"
            and buf[p + 1] == 115
            and buf[p + 2] == 116
            and buf[p + 3] == 100
        ):
            compression[i] = 1
        elif name_len == 3 and buf[p] == 108 and buf[p + 1] == 122 and buf[p + 2] == 52:  # "lz4"
            compression[i] = 2
        else:
            compression[i] = 3
        p += name_len
        if p + 8 > end:
            continue
        n = np.uint64(0)
        for b in range(8):
            n |= np.uint64(buf[p + b]) << np.uint64(8 * b)
        p += 8
        if n > np.uint64(end - p):
            continue
        data_start[i] = p
        data_length[i] = np.int64(n)
        ok[i] = True
    return ok, usize, crc, compression, data_start, data_length, name_start, name_length


def _scan_chunks(buf: np.ndarray, bounds: np.ndarray) -> tuple[np.ndarray, ...]:
    """Message and definition records of decompressed chunks laid end to end in buf.

    bounds : (k, 2) int64 (start, length) of each chunk in buf. Each chunk is scanned on its
        own, so a bad record length cannot run into the next chunk.
    Returns the messages' payload offsets, payload lengths, channel ids and log times (int64;
    records shorter than a message header are left out), the schema and channel records'
    starts, opcodes and lengths, and per chunk the inner offset where its scan stopped.
    One pass: the outputs are sized for the most records the bytes can hold (a message
    record takes at least 31 bytes, any record 9); pages never written are never touched.
    """
    k = bounds.shape[0]
    total = 0
    for j in range(k):
        total += bounds[j, 1]
    off = np.empty(total // 31 + 1, np.int64)
    ln = np.empty(total // 31 + 1, np.int64)
    cid = np.empty(total // 31 + 1, np.int64)
    t = np.empty(total // 31 + 1, np.int64)
    c_start = np.empty(total // 9 + 1, np.int64)
    c_op = np.empty(total // 9 + 1, np.uint8)
    c_len = np.empty(total // 9 + 1, np.int64)
    stops = np.empty(k, np.int64)
    m = 0
    c = 0
    for j in range(k):
        a = bounds[j, 0]
        end = a + bounds[j, 1]
        p = a
        while p + 9 <= end:
            length = np.uint64(0)
            for b in range(8):
                length |= np.uint64(buf[p + 1 + b]) << np.uint64(8 * b)
            if length > np.uint64(end - p - 9):
                break
            op = buf[p]
            if op == 0x05 and length >= np.uint64(22):  # MESSAGE
                off[m] = p + 31
                ln[m] = np.int64(length) - 22
                cid[m] = int(buf[p + 9]) | (int(buf[p + 10]) << 8)
                tv = np.uint64(0)
                for b in range(8):
                    tv |= np.uint64(buf[p + 15 + b]) << np.uint64(8 * b)
                t[m] = np.int64(tv)
                m += 1
            elif op == 0x03 or op == 0x04:  # SCHEMA, CHANNEL
                c_start[c] = p
                c_op[c] = op
                c_len[c] = np.int64(length)
                c += 1
            p += 9 + int(length)
        stops[j] = p - a
    return (  # copies: the worst-case allocations are not kept alive by views
        off[:m].copy(),
        ln[:m].copy(),
        cid[:m].copy(),
        t[:m].copy(),
        c_start[:c].copy(),
        c_op[:c].copy(),
        c_len[:c].copy(),
        stops,
    )


def _gather_batch(
    pending: Sequence[tuple[_Inflated | bytes, int, int, int]], state: _FileState, kern: _Kernels
) -> _Batch | None:
    """Message records of decompressed chunks (source, offset, length, file position) as one
    batch. Schema and channel records inside the chunks are registered first.
    """
    src0, off0 = pending[0][0], pending[0][1]
    contiguous, at = True, off0
    for src, o, n, _ in pending:
        contiguous = contiguous and src is src0 and o == at
        at += n
    lens = np.array([p[2] for p in pending], dtype=np.int64)
    total = int(lens.sum())
    if contiguous:  # one worker group: its buffer, no copy
        data0 = src0.data if isinstance(src0, _Inflated) else np.frombuffer(src0, np.uint8)
        buf = data0[off0 : off0 + total]
    else:
        buf = np.concatenate(
            [
                (src.data if isinstance(src, _Inflated) else np.frombuffer(src, np.uint8))[
                    o : o + n
                ]
                for src, o, n, _ in pending
            ]
        )
    if (
        contiguous
        and isinstance(src0, _Inflated)
        and off0 == 0
        and total == len(src0.data)
        and len(src0.scan[-1]) == len(pending)
    ):
        scan = src0.scan  # the batch is the worker's group: scanned there
    else:
        bounds = np.empty((len(pending), 2), dtype=np.int64)
        bounds[:, 1] = lens
        bounds[:, 0] = np.cumsum(lens) - lens
        scan = kern.scan_chunks(buf, bounds)
    off, ln, cid, t, c_start, c_op, c_len, stops = scan
    for i in np.flatnonzero(stops < lens).tolist():
        state.damage(
            f"the chunk at byte {pending[i][3]} holds a record at inner offset {int(stops[i])} "
            "that overruns it; the rest of that chunk was skipped"
        )
    for p, op, length in zip(c_start.tolist(), c_op.tolist(), c_len.tolist(), strict=True):
        _control_record(op, buf, p + 9, p + 9 + length, pending[0][3], state)
    if not len(off):
        return None
    return buf, cid, off, ln, t


# --- reading: decoding -----------------------------------------------------------------------


@dataclass(slots=True)
class _Pending:
    """Payloads left for the generic decoder: (N, length) uint8 blocks and their times."""

    rows: list[np.ndarray] = field(default_factory=list)
    times: list[np.ndarray] = field(default_factory=list)


class _Gatherer:
    """Decodes the selected messages batch by batch, grouped by (channel, payload length).

    amr-tool's types are decoded vectorised straight from the batch buffer; other types and
    payloads the fast path cannot read are kept for `_decode_generic` at the end.
    """

    def __init__(
        self,
        state: _FileState,
        wanted: set[str] | None,
        start_ns: int | None,
        end_ns: int | None,
        skip: frozenset[str] = frozenset(),
    ) -> None:
        self.state = state
        self.wanted = wanted
        self.skip = skip
        self.start_ns = start_ns
        self.end_ns = end_ns
        self.parts: dict[str, list[_Decoded | _Filled]] = defaultdict(list)
        self.pending: dict[int, _Pending] = defaultdict(_Pending)
        self._selected: dict[int, bool] = {}
        self._filling: dict[str, _Filled] = {}

    def capacity(self, topic: str) -> int:
        """Messages of `topic` the summary counts over the channels defined so far (0: unknown)."""
        counts = self.state.message_counts
        if not counts:
            return 0
        return sum(counts.get(c.id, 0) for c in self.state.channels.values() if c.topic == topic)

    def add(self, topic: str, layout: _Layout, rows: np.ndarray, times: np.ndarray) -> None:
        """Decode rows of one layout into the topic's preallocated columns, or as a part."""
        parts = self.parts[topic]
        key = _layout_key(layout, self.skip)
        filling = self._filling.get(topic)
        if filling is None and not parts:
            capacity = self.capacity(topic)
            if len(rows) <= capacity:
                filling = _Filled.empty(layout, self.skip, capacity)
                self._filling[topic] = filling
                parts.append(filling)
        if filling is not None:
            if filling.fits(key, len(rows)):
                filling.add(layout, rows, times)
                return
            filling.open = False
        stamp, columns = _decode_rows(layout, rows, self.skip)
        parts.append(_decoded(layout, times, stamp, columns))

    def decoded_parts(self) -> dict[str, list[_Decoded]]:
        """Every topic's parts, in the order they came."""
        return defaultdict(
            list,
            {
                t: [p.decoded() if isinstance(p, _Filled) else p for p in parts]
                for t, parts in self.parts.items()
            },
        )

    def selected(self, cid: int, channels: dict[int, _ChannelInfo]) -> bool:
        known = self._selected.get(cid)
        if known is None:
            info = channels.get(cid)
            if info is None:
                return False  # channel not (yet) defined: counted by the caller
            known = info.usable and (self.wanted is None or info.topic in self.wanted)
            self._selected[cid] = known
        return known

    def __call__(
        self, buf: np.ndarray, ch: np.ndarray, off: np.ndarray, ln: np.ndarray, t: np.ndarray
    ) -> None:
        state = self.state
        keep = np.ones(len(ch), dtype=bool)
        filtered = False  # keep is all True: its checks and the selection are skipped
        if self.start_ns is not None:
            keep &= t >= self.start_ns
            filtered = True
        if self.end_ns is not None:
            keep &= t < self.end_ns
            filtered = True
        if len(ch) and ch[0] == ch[-1] and bool((ch == ch[0]).all()):
            unique_ch = ch[:1]  # a batch of one channel's chunks: no sort needed
        else:
            unique_ch = np.unique(ch)
        for cid in unique_ch.tolist():
            if cid not in state.channels:
                state.unknown_channel_messages += int(np.count_nonzero(ch == cid))
                keep &= ch != cid
                filtered = True
            elif not self.selected(cid, state.channels):
                keep &= ch != cid
                filtered = True
        if filtered:
            if not keep.any():
                return
            if not keep.all():
                ch, off, ln, t = ch[keep], off[keep], ln[keep], t[keep]
        key = ch * (1 << 32) + ln
        if len(unique_ch) == 1 and ln[0] == ln[-1] and (ln == ln[0]).all():
            splits = [np.arange(len(key))]
            keys = [int(key[0])]
        else:
            order = np.argsort(key, kind="stable")
            sorted_key = key[order]
            cuts = np.flatnonzero(np.diff(sorted_key)) + 1
            splits = np.split(order, cuts)
            keys = [int(key[s[0]]) for s in splits]
        for k, idx in zip(keys, splits, strict=True):
            length = k & 0xFFFFFFFF
            starts = off[idx]
            if len(idx) > 1 and np.all(np.diff(starts) == starts[1] - starts[0]):
                stride = int(starts[1] - starts[0])
                rows = (  # a view: decoding copies out what it needs
                    np.lib.stride_tricks.as_strided(
                        buf[int(starts[0]) :],
                        shape=(len(idx), length),
                        strides=(stride, 1),
                        writeable=False,
                    )
                    if stride >= length
                    else buf[starts[:, None] + np.arange(length)]
                )
            else:
                rows = buf[starts[:, None] + np.arange(length)]
            cid, times = k >> 32, t[idx]
            info = state.channels[cid]
            todo = None
            if info.msgtype in _SPECS:
                groups, todo = _layout_groups(info.msgtype, rows)
                for layout, idx, sub in groups:
                    self.add(info.topic, layout, sub, times[idx])
                if len(todo) == 0:
                    continue
            left = self.pending[cid]
            left.rows.append(rows[todo] if todo is not None else np.array(rows))
            left.times.append(times[todo] if todo is not None else times)


@dataclass(slots=True)
class _Decoded:
    log_time_ns: np.ndarray
    stamp_ns: np.ndarray
    columns: dict[str, np.ndarray]
    frame_id: str = ""
    child_frame_id: str = ""
    names: tuple[str, ...] = ()

    def shape_key(self) -> tuple[tuple[str, tuple[int, ...]], ...]:
        return tuple(sorted((k, v.shape[1:]) for k, v in self.columns.items()))


_MAX_LAYOUTS = 32  # distinct layouts tried per group before falling back to per-message decoding


def _layout_groups(
    msgtype: str, rows: np.ndarray
) -> tuple[list[tuple[_Layout, np.ndarray, np.ndarray]], np.ndarray]:
    """Rows of `msgtype` split by fixed layout: (layout, row indices, those rows) per layout
    found, and the indices of rows left for per-message decoding."""
    groups: list[tuple[_Layout, np.ndarray, np.ndarray]] = []
    todo = np.arange(len(rows))
    for _ in range(_MAX_LAYOUTS):
        if len(todo) == 0:
            break
        layout = _probe(msgtype, rows[todo[0]].tobytes())
        if layout is None:
            return groups, todo
        everything = len(todo) == len(rows)
        sub = rows if everything else rows[todo]
        expected = np.frombuffer(layout.template, np.uint8)[layout.const_idx]
        match = _kernels().rows_match(sub, layout.const_idx, expected)
        all_match = bool(match.all())
        idx = todo if all_match else todo[match]
        groups.append((layout, idx, sub if all_match else sub[match]))
        todo = todo[~match]
    return groups, todo


def _decoded(
    layout: _Layout, log_time_ns: np.ndarray, stamp_ns: np.ndarray, columns: dict[str, np.ndarray]
) -> _Decoded:
    return _Decoded(
        log_time_ns=log_time_ns,
        stamp_ns=stamp_ns,
        columns=columns,
        frame_id=layout.string("frame_id"),
        child_frame_id=layout.string("child_frame_id"),
        names=tuple(n.rstrip(b"\0").decode("utf-8", errors="replace") for n in layout.names),
    )


@dataclass(slots=True)
class _Filled:
    """A topic's messages of one layout decoded straight into columns preallocated for the
    summary's message count (no per-batch parts to concatenate at the end).

    Holds a run of consecutive parts of the topic: it is closed when a part of another
    layout comes or the capacity runs out, and later parts are kept as before, so the
    parts' order (and so the assembled arrays) is what it would be without it.
    """

    key: tuple[Any, ...]
    layout: _Layout
    log_time_ns: np.ndarray
    stamp_ns: np.ndarray
    columns: dict[str, np.ndarray]
    n: int = 0
    open: bool = True

    @classmethod
    def empty(cls, layout: _Layout, skip: frozenset[str], capacity: int) -> _Filled:
        columns = {
            c.name: np.empty((capacity, c.width) if c.is_array else capacity, dtype=np.float64)
            for c in layout.columns
            if c.name not in skip
        }
        return cls(
            key=_layout_key(layout, skip),
            layout=layout,
            log_time_ns=np.empty(capacity, dtype=np.int64),
            stamp_ns=np.empty(capacity, dtype=np.int64),
            columns=columns,
        )

    def fits(self, key: tuple[Any, ...], n: int) -> bool:
        return self.open and key == self.key and self.n + n <= len(self.log_time_ns)

    def add(self, layout: _Layout, rows: np.ndarray, log_time_ns: np.ndarray) -> None:
        """Decode (N, >= size) payload rows of `layout` into the next N slots, as `_decode_rows`."""
        a, b = self.n, self.n + len(rows)
        self.log_time_ns[a:b] = log_time_ns
        stamp = np.ascontiguousarray(rows[:, 4:12])
        out = self.stamp_ns[a:b]
        np.multiply(stamp.view("<i4")[:, 0], _NS, out=out, dtype=np.int64)
        out += stamp.view("<u4")[:, 1]
        for c in layout.columns:
            column = self.columns.get(c.name)
            if column is None or c.width == 0:
                continue
            values = rows[:, c.offset : c.offset + 8 * c.width].view("<f8")
            column[a:b] = values if c.is_array else values[:, 0]
        self.n = b

    def decoded(self) -> _Decoded:
        n = self.n
        columns = {k: v[:n] for k, v in self.columns.items()}
        return _decoded(self.layout, self.log_time_ns[:n], self.stamp_ns[:n], columns)


def _layout_key(layout: _Layout, skip: frozenset[str]) -> tuple[Any, ...]:
    """What a decoded part of `layout` carries besides its values: equal keys concatenate."""
    return (
        layout.msgtype,
        layout.strings,
        layout.names,
        tuple((c.name, c.width, c.is_array) for c in layout.columns if c.name not in skip),
    )


_DECODE_ERRORS = (
    struct.error,
    IndexError,
    ValueError,
    UnicodeDecodeError,
    RuntimeError,
    McapError,
    KeyError,
    TypeError,
)


def _flatten(obj: Any, prefix: str, out: dict[str, Any]) -> None:
    for name in getattr(obj, "__slots__", ()):
        value = getattr(obj, name)
        path = prefix + name
        if isinstance(value, bool | int | float):
            out[path] = float(value)
        elif isinstance(value, list | tuple | np.ndarray | bytes | bytearray):
            if isinstance(value, bytes | bytearray):
                out[path] = np.frombuffer(value, dtype=np.uint8).astype(np.float64)
            elif all(isinstance(v, bool | int | float) for v in value):
                out[path] = np.asarray(value, dtype=np.float64)
        elif hasattr(value, "__slots__"):
            _flatten(value, path + ".", out)


def _decode_generic(
    info: _ChannelInfo, payloads: list[bytes], times: np.ndarray, state: _FileState
) -> list[_Decoded]:
    """Per-message decoding through mcap_ros2; numeric fields become columns by path."""
    try:
        with contextlib.redirect_stderr(io.StringIO()):  # its parser prints each bad line
            decoder = generate_dynamic(info.msgtype, info.schema_text)[info.msgtype]
    except Exception as exc:  # the vendored parser raises many kinds on a damaged schema
        state.warnings.append(
            f"topic {info.topic}: schema {info.msgtype} cannot be parsed ({exc}); skipped"
        )
        state.bad_messages[info.id] += len(payloads)
        return []
    rows: list[dict[str, Any]] = []
    stamps: list[int] = []
    kept: list[int] = []
    frame_id = child = ""
    for i, payload in enumerate(payloads):
        try:
            msg = decoder(payload)
        except _DECODE_ERRORS:
            state.bad_messages[info.id] += 1
            continue
        flat: dict[str, Any] = {}
        _flatten(msg, "", flat)
        header = getattr(msg, "header", None)
        stamp = getattr(header, "stamp", None)
        if stamp is not None and hasattr(stamp, "sec"):
            stamps.append(int(stamp.sec) * _NS + int(stamp.nanosec))
            flat.pop("header.stamp.sec", None)
            flat.pop("header.stamp.nanosec", None)
            if not kept:
                frame_id = str(getattr(header, "frame_id", ""))
        else:
            stamps.append(int(times[i]))
        if not kept:
            child = str(getattr(msg, "child_frame_id", ""))
        rows.append(flat)
        kept.append(i)
    if not rows:
        return []
    columns: dict[str, np.ndarray] = {}
    for key, first in rows[0].items():
        shape = np.shape(first)
        if all(key in r and np.shape(r[key]) == shape for r in rows):
            columns[key] = np.asarray([r[key] for r in rows], dtype=np.float64)
        else:
            state.warnings.append(f"topic {info.topic}: field {key} changes length; not read")
    return [
        _Decoded(
            log_time_ns=times[np.asarray(kept)],
            stamp_ns=np.asarray(stamps, dtype=np.int64),
            columns=columns,
            frame_id=frame_id,
            child_frame_id=child,
        )
    ]


def _assemble(
    topic: str,
    msgtype: str,
    parts: list[_Decoded],
    state: _FileState,
    skip: frozenset[str] = frozenset(),
) -> TopicData:
    """Concatenate decoded parts of one topic in log-time order; mismatched shapes are dropped.

    Columns named in `skip` are left out (the generic decoder's parts still carry them).
    """
    parts = [p for p in parts if len(p.log_time_ns)]
    if skip:
        for p in parts:
            p.columns = {k: v for k, v in p.columns.items() if k not in skip}
    if not parts:
        empty = np.zeros(0, dtype=np.int64)
        return TopicData(topic=topic, msgtype=msgtype, log_time_ns=empty, stamp_ns=empty)
    first = min(parts, key=lambda p: int(p.log_time_ns.min()))
    ref = first.shape_key()
    same = [p for p in parts if p.shape_key() == ref]
    dropped = sum(len(p.log_time_ns) for p in parts if p.shape_key() != ref)
    if dropped:
        state.warnings.append(
            f"topic {topic}: {dropped} messages have other fields or array lengths than the "
            "first (e.g. a changed joint list); skipped"
        )
    if len(same) == 1:
        log_t, stamp = first.log_time_ns, first.stamp_ns
        columns = {k: np.ascontiguousarray(v) for k, v in first.columns.items()}
    else:
        log_t = np.concatenate([p.log_time_ns for p in same])
        stamp = np.concatenate([p.stamp_ns for p in same])
        columns = {k: np.concatenate([p.columns[k] for p in same]) for k in first.columns}
    if len(log_t) > 1 and np.any(np.diff(log_t) < 0):
        order = np.argsort(log_t, kind="stable")
        log_t, stamp = log_t[order], stamp[order]
        columns = {k: v[order] for k, v in columns.items()}
    if msgtype in _SPECS:  # stamped types: the same header stamp, log time and values
        log_t, stamp, columns = _drop_duplicates(topic, log_t, stamp, columns, state)
    return TopicData(
        topic=topic,
        msgtype=msgtype,
        log_time_ns=log_t,
        stamp_ns=stamp,
        frame_id=first.frame_id,
        child_frame_id=first.child_frame_id,
        columns=columns,
        names=first.names,
    )


def _drop_duplicates(
    topic: str,
    log_t: np.ndarray,
    stamp: np.ndarray,
    columns: dict[str, np.ndarray],
    state: _FileState,
) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Drop messages equal to the one before (log time, stamp and every value), counted.

    A re-sent or twice-merged message would otherwise count twice in a filter's update. Only
    for header-stamped types: a headerless message (a /cmd_vel Twist) repeated at the same
    receive time is data as recorded, and rosbags counts it.
    """
    if len(log_t) < 2:
        return log_t, stamp, columns
    same = (log_t[1:] == log_t[:-1]) & (stamp[1:] == stamp[:-1])
    if not same.any():
        return log_t, stamp, columns
    for v in columns.values():
        equal = v[1:] == v[:-1]
        same &= equal.reshape(len(equal), -1).all(axis=1)
    count = int(np.count_nonzero(same))
    if not count:
        return log_t, stamp, columns
    keep = np.r_[True, ~same]
    state.warnings.append(
        f"topic {topic}: {count} duplicated messages (the same time and values as the one "
        "before) dropped"
    )
    return log_t[keep], stamp[keep], {k: v[keep] for k, v in columns.items()}


def _check_usable(state: _FileState) -> None:
    if not state.channels:
        return
    if not any(c.usable for c in state.channels.values()):
        raise LogReadError(
            state.path,
            f"none of its {len(state.channels)} topics is ROS 2 (CDR messages with ros2msg "
            f"schemas; profile '{state.profile}')",
            "amr-tool reads ROS 2 MCAP logs, as written by rosbag2 or amr-tool.",
        )


def _finish_warnings(state: _FileState) -> None:
    version = state.metadata.get(topics.META_RUN, {}).get("log_format_version")
    if version is not None:
        if not version.strip().isdigit():
            state.warnings.append(
                f"its run metadata gives log_format_version {version!r}, not a whole number; "
                f"read as version {topics.LOG_FORMAT_VERSION}"
            )
        elif int(version) > topics.LOG_FORMAT_VERSION:
            state.warnings.append(
                f"it was written in log format version {int(version)}, newer than this "
                f"amr-tool reads ({topics.LOG_FORMAT_VERSION}): what it does not know is "
                "skipped; upgrade amr-tool to read all of it"
            )
    if state.unknown_channel_messages:
        state.damage(
            f"{state.unknown_channel_messages} messages refer to undefined channels; skipped"
        )
    for cid, count in sorted(state.bad_messages.items()):
        topic = state.channels[cid].topic if cid in state.channels else f"channel {cid}"
        state.damage(f"topic {topic}: {count} messages do not match their schema; skipped")


def read_log(
    path: str | os.PathLike[str],
    topics: Iterable[str] | None = None,
    *,
    start_ns: int | None = None,
    end_ns: int | None = None,
    skip_fields: Iterable[str] = (),
) -> Log:
    """Read a ROS 2 MCAP log into columns.

    topics : the topics to decode (None: all); topics the file lacks are simply absent.
    start_ns, end_ns : keep messages with start_ns <= log time < end_ns.
    skip_fields : field paths to leave out of every topic's columns (e.g. covariance arrays
        the caller never reads: they are most of an Odometry's memory).
    Damage (no footer, bad chunks, undecodable messages) is in `Log.warnings`, with
    `Log.damaged` set; a file that is not a usable MCAP raises `LogReadError`.
    """
    path = Path(path)
    state = _FileState(path=str(path))
    wanted = None if topics is None else set(topics)
    skip = frozenset(skip_fields)
    gather = _Gatherer(state, wanted, start_ns, end_ns, skip)
    _walk(path, state, gather)
    _check_usable(state)

    by_topic = gather.decoded_parts()
    with _gc_paused():
        for cid in sorted(gather.pending):
            left = gather.pending.pop(cid)
            info = state.channels[cid]
            payloads = [row.tobytes() for rows in left.rows for row in rows]
            times = np.concatenate(left.times)
            by_topic[info.topic].extend(_decode_generic(info, payloads, times, state))
    _finish_warnings(state)
    msgtypes = {c.topic: c.msgtype for c in state.channels.values()}
    selected = {
        c.topic
        for c in state.channels.values()
        if c.usable and (wanted is None or c.topic in wanted)
    }
    data = {
        t: _assemble(t, msgtypes[t], by_topic.pop(t, []), state, skip) for t in sorted(selected)
    }
    return Log(
        path=str(path),
        topics=data,
        topic_types=msgtypes,
        metadata=state.metadata,
        attachments=state.attachments,
        warnings=tuple(state.warnings),
        damaged=state.damaged,
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class LogScan:
    """What `scan_log` finds without decoding payloads."""

    path: str
    profile: str
    library: str
    topics: tuple[TopicSummary, ...]
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, int]  # name -> size in bytes
    chunk_count: int
    message_count: int
    warnings: tuple[str, ...] = ()
    damaged: bool = False


def summarize_times(topic: str, msgtype: str, log_time_ns: np.ndarray) -> TopicSummary:
    """Rate and gaps of one topic from its log times (any order)."""
    t = np.sort(np.asarray(log_time_ns, dtype=np.int64))
    n = len(t)
    if n == 0:
        return TopicSummary(
            topic=topic,
            msgtype=msgtype,
            message_count=0,
            first_ns=0,
            last_ns=0,
            rate_hz=0.0,
            max_gap_s=0.0,
            gaps_over_5x_period=0,
        )
    span = (int(t[-1]) - int(t[0])) * 1e-9  # Python ints: a damaged time cannot overflow
    rate = (n - 1) / span if span > 0 else 0.0
    if n > 1:
        # Differences of sorted times taken modulo 2**64 are exact and never overflow.
        dt = np.diff(t.view(np.uint64)).astype(np.float64) * 1e-9
        period = float(np.median(dt))
        max_gap = float(dt.max())
        gaps = int(np.count_nonzero(dt > 5 * period)) if period > 0 else 0
    else:
        max_gap, gaps = 0.0, 0
    return TopicSummary(
        topic=topic,
        msgtype=msgtype,
        message_count=n,
        first_ns=int(t[0]),
        last_ns=int(t[-1]),
        rate_hz=rate,
        max_gap_s=max_gap,
        gaps_over_5x_period=gaps,
    )


def scan_log(path: str | os.PathLike[str]) -> LogScan:
    """Topics, counts, rates, gaps and metadata of a log, decoding no payload."""
    path = Path(path)
    times: dict[int, list[np.ndarray]] = defaultdict(list)

    def on_batch(
        buf: np.ndarray, ch: np.ndarray, off: np.ndarray, ln: np.ndarray, t: np.ndarray
    ) -> None:
        if len(ch) and (ch == ch[0]).all():
            times[int(ch[0])].append(t)
            return
        order = np.argsort(ch, kind="stable")
        cuts = np.flatnonzero(np.diff(ch[order])) + 1
        for idx in np.split(order, cuts):
            times[int(ch[idx[0]])].append(t[idx])

    state = _FileState(path=str(path))
    _walk(path, state, on_batch)
    _check_usable(state)
    by_topic: dict[str, list[np.ndarray]] = defaultdict(list)
    msgtypes: dict[str, str] = {}
    for cid, info in state.channels.items():
        msgtypes[info.topic] = info.msgtype
        by_topic[info.topic].extend(times.get(cid, []))
    for cid in times:
        if cid not in state.channels:
            state.unknown_channel_messages += sum(len(a) for a in times[cid])
    _finish_warnings(state)
    summaries = tuple(
        summarize_times(
            topic, msgtypes[topic], np.concatenate(arrs) if arrs else np.zeros(0, np.int64)
        )
        for topic, arrs in sorted(by_topic.items())
    )
    return LogScan(
        path=str(path),
        profile=state.profile,
        library=state.library,
        topics=summaries,
        metadata=state.metadata,
        attachments={k: len(v) for k, v in state.attachments.items()},
        chunk_count=state.chunks,
        message_count=sum(s.message_count for s in summaries),
        warnings=tuple(state.warnings),
        damaged=state.damaged,
    )

"""CDR byte layouts of amr-tool's five message types.

For given strings and array lengths a CDR message of these types has a fixed layout: a
template payload with every number zero, and the byte offset of every float64 field. The
writer fills templates; the reader checks a payload's constant bytes (strings, counts)
against its layout and slices the numbers out.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from amr_tool.datasets import topics
from amr_tool.datasets.mcap.format import U32, Malformed

_ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR little endian, no options

# A message spec is a list of ops: ("stamp",), ("string", name), ("f8", (column, ...)),
# ("f8arr", column, k), ("strseq", name), ("f8seq", column).


def _vec(prefix: str, axes: str = "xyz") -> tuple[str, ...]:
    return tuple(f"{prefix}.{a}" for a in axes)


_HEADER_OPS: list[tuple[Any, ...]] = [("stamp",), ("string", "frame_id")]
SPECS: dict[str, list[tuple[Any, ...]]] = {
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


@dataclass(frozen=True, slots=True)
class Column:
    name: str
    offset: int  # byte offset in the payload (encapsulation header included)
    width: int  # number of float64
    is_array: bool  # (N, width) rather than (N,)


@dataclass(frozen=True, slots=True)
class Layout:
    """The fixed byte layout of one message type for given strings and array lengths."""

    msgtype: str
    size: int
    template: bytes  # a whole payload with every number zero
    columns: tuple[Column, ...]
    runs: tuple[tuple[int, int], ...]  # (offset, count) of contiguous float64 runs
    const_idx: np.ndarray  # byte positions that must equal the template (strings, counts)
    strings: tuple[tuple[str, bytes], ...]  # raw string bytes incl. terminator
    names: tuple[bytes, ...]

    def string(self, name: str) -> str:
        raw = dict(self.strings).get(name, b"")
        return raw.rstrip(b"\0").decode("utf-8", errors="replace")


def build_layout(
    msgtype: str,
    strings: Mapping[str, bytes],
    names: Sequence[bytes],
    counts: Mapping[str, int],
) -> Layout:
    """Layout of `msgtype`; strings are raw (with their NUL), counts are float64[] lengths."""
    body = bytearray()
    const: list[int] = [0, 1]
    columns: list[Column] = []

    def align(n: int) -> None:
        body.extend(b"\0" * (-len(body) % n))

    def put_const(data: bytes) -> None:
        start = 4 + len(body)
        body.extend(data)
        const.extend(range(start, start + len(data)))

    for op in SPECS[msgtype]:
        kind = op[0]
        if kind == "stamp":
            body.extend(b"\0" * 8)
        elif kind == "string":
            align(4)
            raw = strings[op[1]]
            put_const(U32.pack(len(raw)) + raw)
        elif kind == "f8":
            align(8)
            for name in op[1]:
                columns.append(Column(name, 4 + len(body), 1, False))
                body.extend(b"\0" * 8)
        elif kind == "f8arr":
            align(8)
            columns.append(Column(op[1], 4 + len(body), op[2], True))
            body.extend(b"\0" * (8 * op[2]))
        elif kind == "strseq":
            align(4)
            put_const(U32.pack(len(names)))
            for raw in names:
                align(4)
                put_const(U32.pack(len(raw)) + raw)
        elif kind == "f8seq":
            align(4)
            n = counts.get(op[1], 0)
            put_const(U32.pack(n))
            if n:  # an empty sequence has no alignment padding (mcap_ros2, Fast-CDR)
                align(8)
            columns.append(Column(op[1], 4 + len(body), n, True))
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
    return Layout(
        msgtype=msgtype,
        size=len(template),
        template=template,
        columns=tuple(columns),
        runs=tuple((a, b) for a, b in runs),
        const_idx=np.array(const, dtype=np.intp),
        strings=tuple((k, bytes(v)) for k, v in strings.items()),
        names=tuple(bytes(n) for n in names),
    )


def probe(msgtype: str, payload: bytes) -> Layout | None:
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
            raise Malformed
        value = int(U32.unpack_from(payload, 4 + pos)[0])
        pos += 4
        return value

    def raw_string() -> bytes:
        nonlocal pos
        length = u32()
        if 4 + pos + length > n:
            raise Malformed
        raw = payload[4 + pos : 4 + pos + length]
        pos += length
        return raw

    try:
        for op in SPECS[msgtype]:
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
                    raise Malformed
                names.extend(raw_string() for _ in range(count))
            elif kind == "f8seq":
                count = u32()
                if count > n:
                    raise Malformed
                counts[op[1]] = count
                if count:
                    pos += -pos % 8 + 8 * count
    except Malformed:
        return None
    layout = build_layout(msgtype, strings, names, counts)
    # Some serialisers pad the end to a multiple of 4 or 8; anything longer is not this type.
    return layout if layout.size <= n < layout.size + 8 else None

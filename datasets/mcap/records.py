"""What a walk over an MCAP file collects besides the messages: the definitions, metadata,
attachments and damage (`FileState`), read from the control records with bounded reads."""

from __future__ import annotations

import mmap
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

from mcap.opcode import Opcode

from amr_tool.datasets.mcap.format import (
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    U16,
    U32,
    U64,
    Malformed,
)


@dataclass(slots=True)
class ChannelInfo:
    id: int
    topic: str
    msgtype: str
    schema_text: str
    usable: bool


@dataclass(slots=True)
class FileState:
    """What a walk over a file found, besides the messages."""

    path: str
    profile: str = ""
    library: str = ""
    schemas: dict[int, tuple[str, str, bytes]] = field(default_factory=dict)
    channels: dict[int, ChannelInfo] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    damaged: bool = False
    chunks: int = 0
    bad_messages: dict[int, int] = field(default_factory=lambda: defaultdict(int))
    unknown_channel_messages: int = 0
    message_counts: dict[int, int] | None = None  # per channel, from the summary (a hint)

    def damage(self, text: str) -> None:
        self.damaged = True
        self.warnings.append(text)


class Cursor:
    """Bounded little-endian reads from a record body; overruns raise `Malformed`."""

    __slots__ = ("data", "end", "pos")

    def __init__(self, data: bytes | memoryview | mmap.mmap, start: int, end: int) -> None:
        self.data, self.pos, self.end = data, start, end

    def take(self, n: int) -> int:
        start = self.pos
        if n < 0 or start + n > self.end:
            raise Malformed
        self.pos += n
        return start

    def u16(self) -> int:
        return int(U16.unpack_from(self.data, self.take(2))[0])

    def u32(self) -> int:
        return int(U32.unpack_from(self.data, self.take(4))[0])

    def u64(self) -> int:
        return int(U64.unpack_from(self.data, self.take(8))[0])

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


def control_record(op: int, data: Any, body: int, end: int, pos: int, state: FileState) -> None:
    """Header, schema, channel, metadata and attachment records; others are skipped."""
    cur = Cursor(data, body, end)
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
    except Malformed:
        state.damage(f"the record at byte {pos} (opcode 0x{op:02x}) is malformed; skipped")


def _add_channel(cur: Cursor, state: FileState) -> None:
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
    state.channels[cid] = ChannelInfo(
        id=cid,
        topic=topic,
        msgtype=name,
        schema_text=data.decode("utf-8", errors="replace"),
        usable=usable,
    )

"""Decoding through mcap_ros2, for the types without a fixed layout (e.g. LaserScan, Twist)
and payloads no layout fits: message by message, numeric fields flattened into columns by
path."""

from __future__ import annotations

import contextlib
import io
import struct
from collections.abc import Callable
from typing import Any

import numpy as np
from mcap.exceptions import McapError
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory

from amr_tool.datasets.mcap.decode import Decoded
from amr_tool.datasets.mcap.format import MESSAGE_ENCODING, NS, SCHEMA_ENCODING
from amr_tool.datasets.mcap.records import ChannelInfo, FileState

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


def decode_generic(
    info: ChannelInfo, payloads: list[bytes], times: np.ndarray, state: FileState
) -> list[Decoded]:
    """Per-message decoding through mcap_ros2; numeric fields become columns by path."""
    try:
        with contextlib.redirect_stderr(io.StringIO()):  # its parser prints each bad line
            decoder = _decoder(info)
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
            stamps.append(int(stamp.sec) * NS + int(stamp.nanosec))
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
        Decoded(
            log_time_ns=times[np.asarray(kept)],
            stamp_ns=np.asarray(stamps, dtype=np.int64),
            columns=columns,
            frame_id=frame_id,
            child_frame_id=child,
        )
    ]


def _decoder(info: ChannelInfo) -> Callable[[bytes], Any]:
    """mcap_ros2's decoder for the channel's schema (a usable channel is CDR with ros2msg)."""
    schema = Schema(
        id=info.id, name=info.msgtype, encoding=SCHEMA_ENCODING, data=info.schema_text.encode()
    )
    decoder = DecoderFactory().decoder_for(MESSAGE_ENCODING, schema)
    if decoder is None:
        raise ValueError(f"no mcap_ros2 decoder for {MESSAGE_ENCODING} with {SCHEMA_ENCODING}")
    return decoder

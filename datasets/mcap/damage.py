"""The reader's verdicts on a whole file: the warning for a file cut off, the warnings a read
ends with (format version, undefined channels, undecodable messages), and the check that a
file has anything ROS 2 in it. Damage within a chunk is reported where it is found."""

from __future__ import annotations

import mmap

from amr_tool.datasets import topics
from amr_tool.datasets.mcap.format import REC
from amr_tool.datasets.mcap.records import FileState
from amr_tool.errors import LogReadError


def note_cut_off(mm: mmap.mmap, pos: int, state: FileState) -> None:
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
    op, length = REC.unpack_from(mm, pos)
    state.damage(
        f"the record at byte {pos} (opcode 0x{op:02x}) claims {length} bytes but "
        f"only {size - pos - 9} remain: the file was cut off; the last "
        f"{size - pos} bytes were lost"
    )


def check_usable(state: FileState) -> None:
    """Raise `LogReadError` when the file defines channels but none is ROS 2 CDR."""
    if not state.channels:
        return
    if not any(c.usable for c in state.channels.values()):
        raise LogReadError(
            state.path,
            f"none of its {len(state.channels)} topics is ROS 2 (CDR messages with ros2msg "
            f"schemas; profile '{state.profile}')",
            "amr-tool reads ROS 2 MCAP logs, as written by rosbag2 or amr-tool.",
        )


def finish_warnings(state: FileState) -> None:
    """The warnings of a finished walk: format version, undefined channels, bad messages."""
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

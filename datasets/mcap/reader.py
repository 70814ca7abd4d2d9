"""Reading a ROS 2 MCAP log: `read_log` into columns, `scan_log` for counts, rates and gaps.

Both walk the records themselves (`datasets/mcap/walk.py`: no footer or index needed,
chunk CRCs checked). Damage is reported in `Log.warnings` and `Log.damaged`; files that are
not usable raise `LogReadError`. A log is a .mcap file or a bag directory of split files
(`datasets/mcap/bag.py`).
"""

from __future__ import annotations

import os
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from amr_tool.datasets.logdata import Log, TopicSummary
from amr_tool.datasets.mcap.bag import (
    bag_files,
    check_types,
    file_warnings,
    first_time_ns,
    merge_logs,
)
from amr_tool.datasets.mcap.damage import check_usable, finish_warnings
from amr_tool.datasets.mcap.decode import Gatherer, assemble
from amr_tool.datasets.mcap.generic import decode_generic
from amr_tool.datasets.mcap.records import FileState
from amr_tool.datasets.mcap.tf import decode_tf
from amr_tool.datasets.mcap.walk import gc_paused, walk
from amr_tool.datasets.topics import TF_TYPE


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
    `path` may be a bag directory: its files are read as one log (`datasets/mcap/bag.py`).
    """
    path = Path(path)
    if path.is_dir():
        files, ordered = bag_files(path)
        parts = [(f, _read_file(f, topics, start_ns, end_ns, skip_fields)) for f in files]
        if not ordered:
            parts.sort(key=lambda p: first_time_ns(d.log_time_ns for d in p[1].topics.values()))
        return merge_logs(path, parts)
    return _read_file(path, topics, start_ns, end_ns, skip_fields)


def _read_file(
    path: Path,
    topics: Iterable[str] | None,
    start_ns: int | None,
    end_ns: int | None,
    skip_fields: Iterable[str],
) -> Log:
    """`read_log` of one .mcap file."""
    state = FileState(path=str(path))
    wanted = None if topics is None else set(topics)
    skip = frozenset(skip_fields)
    gather = Gatherer(state, wanted, start_ns, end_ns, skip)
    walk(path, state, gather)
    check_usable(state)

    by_topic = gather.decoded_parts()
    with gc_paused():
        for cid in sorted(gather.pending):
            left = gather.pending.pop(cid)
            info = state.channels[cid]
            times = np.concatenate(left.times)
            if info.msgtype == TF_TYPE:
                by_topic[info.topic].extend(decode_tf(info, left.rows, times, state))
                continue
            payloads = [row.tobytes() for rows in left.rows for row in rows]
            by_topic[info.topic].extend(decode_generic(info, payloads, times, state))
    finish_warnings(state)
    msgtypes = {c.topic: c.msgtype for c in state.channels.values()}
    selected = {
        c.topic
        for c in state.channels.values()
        if c.usable and (wanted is None or c.topic in wanted)
    }
    data = {t: assemble(t, msgtypes[t], by_topic.pop(t, []), state, skip) for t in sorted(selected)}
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
    """Topics, counts, rates, gaps and metadata of a log (a file or a bag directory),
    decoding no payload."""
    path = Path(path)
    if not path.is_dir():
        state, file_times, msgtypes = _scan_file(path)
        return _log_scan(path, state, [state], file_times, msgtypes, list(state.warnings))
    files, ordered = bag_files(path)
    scans = [(f, *_scan_file(f)) for f in files]
    if not ordered:
        scans.sort(key=lambda s: first_time_ns(a for arrs in s[2].values() for a in arrs))
    msgtypes = check_types(path, [(f, types) for f, _, _, types in scans])
    by_topic: dict[str, list[np.ndarray]] = defaultdict(list)
    warnings: list[str] = []
    for f, state, times, _ in scans:
        for topic, arrs in times.items():
            by_topic[topic].extend(arrs)
        warnings.extend(file_warnings(f, state.warnings))
    return _log_scan(path, scans[0][1], [s[1] for s in scans], by_topic, msgtypes, warnings)


def _scan_file(
    path: Path,
) -> tuple[FileState, dict[str, list[np.ndarray]], dict[str, str]]:
    """One file's walk: its state, log times by topic and message types."""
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

    state = FileState(path=str(path))
    walk(path, state, on_batch)
    check_usable(state)
    by_topic: dict[str, list[np.ndarray]] = defaultdict(list)
    msgtypes: dict[str, str] = {}
    for cid, info in state.channels.items():
        msgtypes[info.topic] = info.msgtype
        by_topic[info.topic].extend(times.get(cid, []))
    for cid in times:
        if cid not in state.channels:
            state.unknown_channel_messages += sum(len(a) for a in times[cid])
    finish_warnings(state)
    return state, by_topic, msgtypes


def _log_scan(
    path: Path,
    first: FileState,
    states: list[FileState],
    by_topic: dict[str, list[np.ndarray]],
    msgtypes: dict[str, str],
    warnings: list[str],
) -> LogScan:
    """The scan of a log from its files' walks (`first` gives profile and library)."""
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, int] = {}
    for state in states:
        for name, record in state.metadata.items():
            metadata.setdefault(name, record)
        for name, blob in state.attachments.items():
            attachments.setdefault(name, len(blob))
    summaries = tuple(
        summarize_times(
            topic, msgtypes[topic], np.concatenate(arrs) if arrs else np.zeros(0, np.int64)
        )
        for topic, arrs in sorted(by_topic.items())
    )
    return LogScan(
        path=str(path),
        profile=first.profile,
        library=first.library,
        topics=summaries,
        metadata=metadata,
        attachments=attachments,
        chunk_count=sum(s.chunks for s in states),
        message_count=sum(s.message_count for s in summaries),
        warnings=tuple(warnings),
        damaged=any(s.damaged for s in states),
    )

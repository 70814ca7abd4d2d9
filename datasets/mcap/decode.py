"""Decoding message payloads into columns, and the columns of a topic assembled.

For given strings and array lengths a CDR message of amr-tool's types has a fixed layout
(`datasets/mcap/cdr.py`), so the payloads of one channel and length are stacked as rows,
checked against the layout's constant bytes and sliced with numpy. When the summary's
statistics give message counts, each topic is decoded straight into columns preallocated
for them. Other types, and payloads no layout fits, are left for the generic decoder
(`datasets/mcap/generic.py`).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.mcap.cdr import SPECS, Layout, probe
from amr_tool.datasets.mcap.format import NS
from amr_tool.datasets.mcap.kernels import kernels
from amr_tool.datasets.mcap.records import ChannelInfo, FileState


@lru_cache(maxsize=64)
def element_subsets(skip: frozenset[str]) -> dict[str, tuple[int, ...]]:
    """The `name[i,j,...]` entries of a skip set: of array field `name` only elements i, j, ...
    are read, in that order (e.g. "twist.covariance[0,35]": the diagonal's linear x and
    angular z variances of a 6x6 row-major covariance, 2 of its 36 floats)."""
    out = {}
    for entry in skip:
        if entry.endswith("]") and "[" in entry:
            name, _, idx = entry[:-1].partition("[")
            out[name] = tuple(int(i) for i in idx.split(",") if i.strip())
    return out


def _kept(c: Any, subsets: dict[str, tuple[int, ...]]) -> tuple[int, ...] | None:
    """The elements of array column c read under `element_subsets`, None: all of them."""
    idx = subsets.get(c.name) if c.is_array else None
    return None if idx is None else tuple(i for i in idx if i < c.width)


def _decode_rows(
    layout: Layout, rows: np.ndarray, skip: frozenset[str] = frozenset()
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Stamps (int64 ns) and float64 columns of (N, >= size) payload rows of one layout.

    skip : column names left out (not copied: an Odometry's two covariances are 72 of its 85
        floats), and `element_subsets` entries (only some elements of an array read).
    """
    n = len(rows)
    stamp = np.ascontiguousarray(rows[:, 4:12])
    sec = stamp[:, :4].copy().view("<i4")[:, 0].astype(np.int64)
    nsec = stamp[:, 4:].copy().view("<u4")[:, 0].astype(np.int64)
    columns: dict[str, np.ndarray] = {}
    if skip:
        subsets = element_subsets(skip)
        for c in layout.columns:
            if c.name in skip:
                continue
            kept = _kept(c, subsets)
            if kept is not None:
                part = np.empty((n, len(kept)))
                for j, i in enumerate(kept):
                    o = c.offset + 8 * i
                    part[:, j] = np.ascontiguousarray(rows[:, o : o + 8]).view("<f8")[:, 0]
                columns[c.name] = part
                continue
            block = np.ascontiguousarray(rows[:, c.offset : c.offset + 8 * c.width])
            values = block.view("<f8").reshape(n, c.width)
            columns[c.name] = values if c.is_array else values[:, 0]
        return sec * NS + nsec, columns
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
        # Views into the run's block: `assemble` makes them contiguous in its one copy.
        columns[c.name] = block[:, j : j + c.width] if c.is_array else block[:, j]
    return sec * NS + nsec, columns


@dataclass(slots=True)
class Decoded:
    """Messages of one topic and layout decoded: times (int64 ns), columns by field path."""

    log_time_ns: np.ndarray
    stamp_ns: np.ndarray
    columns: dict[str, np.ndarray]
    frame_id: str = ""
    child_frame_id: str = ""
    names: tuple[str, ...] = ()

    def shape_key(self) -> tuple[tuple[str, tuple[int, ...]], ...]:
        return tuple(sorted((k, v.shape[1:]) for k, v in self.columns.items()))


def _decoded(
    layout: Layout, log_time_ns: np.ndarray, stamp_ns: np.ndarray, columns: dict[str, np.ndarray]
) -> Decoded:
    return Decoded(
        log_time_ns=log_time_ns,
        stamp_ns=stamp_ns,
        columns=columns,
        frame_id=layout.string("frame_id"),
        child_frame_id=layout.string("child_frame_id"),
        names=tuple(n.rstrip(b"\0").decode("utf-8", errors="replace") for n in layout.names),
    )


def _layout_key(layout: Layout, skip: frozenset[str]) -> tuple[Any, ...]:
    """What a decoded part of `layout` carries besides its values: equal keys concatenate."""
    subsets = element_subsets(skip)
    return (
        layout.msgtype,
        layout.strings,
        layout.names,
        tuple(
            (c.name, c.width, c.is_array, _kept(c, subsets))
            for c in layout.columns
            if c.name not in skip
        ),
    )


@dataclass(slots=True)
class _Filled:
    """A topic's messages of one layout decoded straight into columns preallocated for the
    summary's message count (no per-batch parts to concatenate at the end).

    Holds a run of consecutive parts of the topic: it is closed when a part of another
    layout comes or the capacity runs out, and the parts after it are kept one by one, so
    the parts stay in the order their rows came in and `assemble` gives the arrays it would
    give for parts decoded one by one.
    """

    key: tuple[Any, ...]
    layout: Layout
    log_time_ns: np.ndarray
    stamp_ns: np.ndarray
    columns: dict[str, np.ndarray]
    subsets: dict[str, tuple[int, ...]] = field(default_factory=dict)
    n: int = 0
    open: bool = True

    @classmethod
    def empty(cls, layout: Layout, skip: frozenset[str], capacity: int) -> _Filled:
        subsets = element_subsets(skip)
        columns = {}
        for c in layout.columns:
            if c.name in skip:
                continue
            kept = _kept(c, subsets)
            width = c.width if kept is None else len(kept)
            shape = (capacity, width) if c.is_array else (capacity,)
            columns[c.name] = np.empty(shape, dtype=np.float64)
        return cls(
            key=_layout_key(layout, skip),
            layout=layout,
            log_time_ns=np.empty(capacity, dtype=np.int64),
            stamp_ns=np.empty(capacity, dtype=np.int64),
            columns=columns,
            subsets=subsets,
        )

    def fits(self, key: tuple[Any, ...], n: int) -> bool:
        return self.open and key == self.key and self.n + n <= len(self.log_time_ns)

    def add(self, layout: Layout, rows: np.ndarray, log_time_ns: np.ndarray) -> None:
        """Decode (N, >= size) payload rows of `layout` into the next N slots, as `_decode_rows`."""
        a, b = self.n, self.n + len(rows)
        self.log_time_ns[a:b] = log_time_ns
        stamp = np.ascontiguousarray(rows[:, 4:12])
        out = self.stamp_ns[a:b]
        np.multiply(stamp.view("<i4")[:, 0], NS, out=out, dtype=np.int64)
        out += stamp.view("<u4")[:, 1]
        for c in layout.columns:
            column = self.columns.get(c.name)
            if column is None or c.width == 0:
                continue
            kept = _kept(c, self.subsets)
            if kept is not None:
                for j, i in enumerate(kept):
                    o = c.offset + 8 * i
                    column[a:b, j] = rows[:, o : o + 8].view("<f8")[:, 0]
                continue
            values = rows[:, c.offset : c.offset + 8 * c.width].view("<f8")
            column[a:b] = values if c.is_array else values[:, 0]
        self.n = b

    def decoded(self) -> Decoded:
        n = self.n
        columns = {k: v[:n] for k, v in self.columns.items()}
        return _decoded(self.layout, self.log_time_ns[:n], self.stamp_ns[:n], columns)


_MAX_LAYOUTS = 32  # distinct layouts tried per group before falling back to per-message decoding


def _layout_groups(
    msgtype: str, rows: np.ndarray
) -> tuple[list[tuple[Layout, np.ndarray, np.ndarray]], np.ndarray]:
    """Rows of `msgtype` split by fixed layout: (layout, row indices, those rows) per layout
    found, and the indices of rows left for per-message decoding."""
    groups: list[tuple[Layout, np.ndarray, np.ndarray]] = []
    todo = np.arange(len(rows))
    for _ in range(_MAX_LAYOUTS):
        if len(todo) == 0:
            break
        layout = probe(msgtype, rows[todo[0]].tobytes())
        if layout is None:
            return groups, todo
        everything = len(todo) == len(rows)
        sub = rows if everything else rows[todo]
        expected = np.frombuffer(layout.template, np.uint8)[layout.const_idx]
        match = kernels().rows_match(sub, layout.const_idx, expected)
        all_match = bool(match.all())
        idx = todo if all_match else todo[match]
        groups.append((layout, idx, sub if all_match else sub[match]))
        todo = todo[~match]
    return groups, todo


@dataclass(slots=True)
class _Pending:
    """Payloads left for the generic decoder: (N, length) uint8 blocks and their times."""

    rows: list[np.ndarray] = field(default_factory=list)
    times: list[np.ndarray] = field(default_factory=list)


class Gatherer:
    """Decodes the selected messages batch by batch, grouped by (channel, payload length).

    amr-tool's types are decoded vectorised straight from the batch buffer; other types and
    payloads the fast path cannot read are kept for `decode_generic` at the end.
    """

    def __init__(
        self,
        state: FileState,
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
        self.parts: dict[str, list[Decoded | _Filled]] = defaultdict(list)
        self.pending: dict[int, _Pending] = defaultdict(_Pending)
        self._selected: dict[int, bool] = {}
        self._filling: dict[str, _Filled] = {}

    def capacity(self, topic: str) -> int:
        """Messages of `topic` the summary counts over the channels defined so far (0: unknown)."""
        counts = self.state.message_counts
        if not counts:
            return 0
        return sum(counts.get(c.id, 0) for c in self.state.channels.values() if c.topic == topic)

    def add(self, topic: str, layout: Layout, rows: np.ndarray, times: np.ndarray) -> None:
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

    def decoded_parts(self) -> dict[str, list[Decoded]]:
        """Every topic's parts, in the order they came."""
        return defaultdict(
            list,
            {
                t: [p.decoded() if isinstance(p, _Filled) else p for p in parts]
                for t, parts in self.parts.items()
            },
        )

    def selected(self, cid: int, channels: dict[int, ChannelInfo]) -> bool:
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
            if info.msgtype in SPECS:
                groups, todo = _layout_groups(info.msgtype, rows)
                for layout, idx, sub in groups:
                    self.add(info.topic, layout, sub, times[idx])
                if len(todo) == 0:
                    continue
            left = self.pending[cid]
            left.rows.append(rows[todo] if todo is not None else np.array(rows))
            left.times.append(times[todo] if todo is not None else times)


def assemble(
    topic: str,
    msgtype: str,
    parts: list[Decoded],
    state: FileState,
    skip: frozenset[str] = frozenset(),
) -> TopicData:
    """Concatenate decoded parts of one topic in log-time order; mismatched shapes are dropped.

    Columns named in `skip` are left out and its `element_subsets` applied (the generic
    decoder's parts still carry them).
    """
    parts = [p for p in parts if len(p.log_time_ns)]
    if skip:
        subsets = element_subsets(skip)
        for p in parts:
            columns = {k: v for k, v in p.columns.items() if k not in skip}
            for k, idx in subsets.items():
                v = columns.get(k)
                if v is not None and v.ndim == 2 and v.shape[1] > max(idx, default=-1):
                    columns[k] = v[:, list(idx)]
            p.columns = columns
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
    if msgtype in SPECS:  # stamped types: the same header stamp, log time and values
        log_t, stamp, columns = _drop_duplicates(topic, log_t, stamp, columns, state)
    if skip:
        columns = _constant_subsets(columns, element_subsets(skip))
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


def _constant_subsets(
    columns: dict[str, np.ndarray], subsets: dict[str, tuple[int, ...]]
) -> dict[str, np.ndarray]:
    """Element-subset columns (N, k) whose rows all equal the first as a read-only broadcast of
    that row (no memory per message): a covariance is most often one constant matrix."""
    for k in subsets:
        v = columns.get(k)
        if v is not None and v.ndim == 2 and len(v) > 1 and bool((v == v[0]).all()):
            columns[k] = np.broadcast_to(v[0].copy(), v.shape)
    return columns


def _drop_duplicates(
    topic: str,
    log_t: np.ndarray,
    stamp: np.ndarray,
    columns: dict[str, np.ndarray],
    state: FileState,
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

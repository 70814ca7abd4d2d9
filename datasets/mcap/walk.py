"""The reader's walk over a file's records, in file order, on the main thread.

The file is memory-mapped; the top-level records and every chunk header are found by
compiled scans (`datasets/mcap/kernels.py`). Chunks are decompressed, CRC-checked and
scanned in groups of about one batch on two worker threads a little ahead of the walk
(`datasets/mcap/chunks.py`), which consumes them in file order: warnings, batches and
definitions come in the order of a record-by-record walk, whatever the threads do. Message
records are handed on in batches (`OnBatch`); definitions, metadata and damage go to the
`FileState`. Nothing is kept between calls: walks may run concurrently.
"""

from __future__ import annotations

import gc
import mmap
import os
import stat
import struct
import zlib
from array import array
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from mcap.opcode import Opcode

from amr_tool.datasets.mcap.chunks import (
    BATCH_BYTES,
    ChunkHeads,
    Inflated,
    chunk_groups,
    chunk_jobs,
    drop_pages,
    inflate,
    inflate_group,
)
from amr_tool.datasets.mcap.damage import note_cut_off
from amr_tool.datasets.mcap.format import MAGIC, Malformed
from amr_tool.datasets.mcap.kernels import Kernels, kernels
from amr_tool.datasets.mcap.records import Cursor, FileState, control_record
from amr_tool.errors import LogReadError

_MSG_FIELDS = struct.Struct("<HIQQ")  # a message record's channel, sequence, log and publish time

# One batch of message records: buffer, channel ids, payload offsets/lengths, log times.
_Batch = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
OnBatch = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], None]


def _open_map(path: Path) -> tuple[Any, mmap.mmap]:
    """The file at `path` (open) and its read-only map; `LogReadError` if it is no MCAP file."""
    where = str(path)
    if not path.exists():
        raise LogReadError(where, "the file does not exist", "Check the path.")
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
def gc_paused() -> Iterator[None]:
    """Python's garbage collector switched off inside the block and restored after it.

    The collector costs 35-40 % of read speed on big logs (docs/LOG_FORMAT.md "Reader notes").
    """
    enabled = gc.isenabled()
    gc.disable()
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


def walk(path: Path, state: FileState, on_batch: OnBatch) -> None:
    """Walk every record of the file at `path`, handing message records to `on_batch`."""
    f, mm = _open_map(path)
    try:
        with gc_paused():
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
_AHEAD = 2  # chunk groups decompressed ahead of the gatherer (bounds memory: ~9 MiB each)
_WORKERS = 2


def _walk_file(mm: mmap.mmap, state: FileState, on_batch: OnBatch) -> None:
    """The file's records in order; chunks are decompressed on worker threads, ahead.

    The top-level records and every chunk header are found by compiled scans; the walk
    then consumes them in file order, so that warnings, batches and definitions come in the
    same order as a record-by-record walk.
    """
    size = len(mm)
    kern = kernels()
    view = np.frombuffer(mm, dtype=np.uint8)
    try:
        starts, ops, lengths, stop = kern.scan_file(view, len(MAGIC))
        state.message_counts = _summary_counts(mm, view, kern)
        ends = np.flatnonzero((ops == Opcode.DATA_END) | (ops == Opcode.FOOTER))
        n_walked = int(ends[0]) if len(ends) else len(ops)
        sel = np.flatnonzero(np.isin(ops[:n_walked], _WALKED_OPS))
        ev_start, ev_op, ev_len = starts[sel], ops[sel], lengths[sel]
        is_chunk = ev_op == Opcode.CHUNK
        heads = ChunkHeads(*kern.chunk_heads(view, ev_start[is_chunk], ev_len[is_chunk]))
    finally:
        del view  # the map cannot close while a view exists
    drop_pages(mm, 0, size)  # the scan touched every page; the workers fault in what they read

    groups, group_of = chunk_groups(ev_op, heads)
    ok_list, group_list = heads.ok.tolist(), group_of.tolist()
    jobs_by_chunk = chunk_jobs(heads, ev_start[is_chunk].tolist())
    # One pool per read (no shared state); a log of one batch is decompressed inline.
    pool = (
        ThreadPoolExecutor(max_workers=_WORKERS, thread_name_prefix="amr-mcap-read")
        if len(groups) > 1
        else None
    )
    futures: dict[int, Future[Inflated]] = {}

    def submit(g: int) -> None:
        if g < len(groups) and g not in futures:
            jobs = [jobs_by_chunk[j] for j in groups[g]]
            if pool is None:
                futures[g] = Future()
                futures[g].set_result(inflate_group(mm, jobs))
            else:
                futures[g] = pool.submit(inflate_group, mm, jobs)

    loose = _RecordCollector()
    # (a worker's group or a chunk's records, offset, length, chunk position)
    pending: list[tuple[Inflated | bytes, int, int, int]] = []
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
        current: tuple[int, Inflated] | None = None
        j = -1
        for pos, op, length in zip(ev_start.tolist(), ev_op.tolist(), ev_len.tolist(), strict=True):
            body, end = pos + 9, pos + 9 + length
            if op == Opcode.CHUNK:
                j += 1
                if not ok_list[j]:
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
                        state.damage(piece)
                        continue
                    source: Inflated | bytes = current[1]
                    offset, n = piece
                else:
                    out = inflate(mm, *jobs_by_chunk[j][1:], None)
                    if isinstance(out, str):
                        state.damage(out)
                        continue
                    source, offset, n = out, 0, len(out)
                pending.append((source, offset, n, pos))
                pending_bytes += n
                # Chunks are gathered in batches: numpy's per-call cost is paid once per batch.
                if pending_bytes >= BATCH_BYTES:
                    flush()
            elif op == Opcode.MESSAGE:
                loose.add_record(mm, body, length)
            else:
                if op in (Opcode.SCHEMA, Opcode.CHANNEL):
                    flush()  # pending chunks came before this definition
                control_record(op, mm, body, end, pos, state)
        current = None
        if len(ends):
            last = int(ends[0])
            end = int(starts[last]) + 9 + int(lengths[last])
            if mm[size - len(MAGIC) :] != MAGIC or size - len(MAGIC) < end:
                # All data is here; only the index after it is cut off.
                state.warnings.append(
                    f"the summary after byte {end} is cut off (no closing magic); all messages "
                    "were read, but indexed readers may refuse the file"
                )
        else:
            note_cut_off(mm, int(stop), state)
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


def _summary_counts(mm: mmap.mmap, view: np.ndarray, kern: Kernels) -> dict[int, int] | None:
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
    cur = Cursor(mm, body, end)
    counts: dict[int, int] = {}
    try:
        cur.take(42)  # message, schema, channel, attachment, metadata, chunk counts; times
        map_start = cur.take(cur.u32())
        stop = cur.pos
        cur.pos, cur.end = map_start, stop
        while cur.pos < stop:
            cid = cur.u16()
            counts[cid] = cur.u64()
    except Malformed:
        return None
    if sum(counts.values()) > size:  # a message record takes more than one byte of the file
        return None
    return counts


def _gather_batch(
    pending: Sequence[tuple[Inflated | bytes, int, int, int]], state: FileState, kern: Kernels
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
        data0 = src0.data if isinstance(src0, Inflated) else np.frombuffer(src0, np.uint8)
        buf = data0[off0 : off0 + total]
    else:
        buf = np.concatenate(
            [
                (src.data if isinstance(src, Inflated) else np.frombuffer(src, np.uint8))[o : o + n]
                for src, o, n, _ in pending
            ]
        )
    if (
        contiguous
        and isinstance(src0, Inflated)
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
        control_record(op, buf, p + 9, p + 9 + length, pending[0][3], state)
    if not len(off):
        return None
    return buf, cid, off, ln, t

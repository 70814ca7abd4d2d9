"""The reader's compiled loops (numba, `nogil`, so that worker threads overlap): the record
scan of a file, chunk headers, the record scan of decompressed chunks, and the check of a
payload's constant bytes against a layout."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cache

import numpy as np

# A chunk's compression as `Kernels.chunk_heads` reports it.
COMPRESSION_NONE, COMPRESSION_ZSTD, COMPRESSION_LZ4, COMPRESSION_OTHER = 0, 1, 2, 3


@dataclass(frozen=True, slots=True)
class Kernels:
    """The compiled loops (`kernels()`)."""

    scan_file: Callable[..., tuple[np.ndarray, np.ndarray, np.ndarray, int]]
    chunk_heads: Callable[..., tuple[np.ndarray, ...]]
    scan_chunks: Callable[..., tuple[np.ndarray, ...]]
    rows_match: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@cache
def kernels() -> Kernels:
    import numba  # imported on first read: the writer's users need not pay ~0.3 s for it

    jit = numba.njit(cache=True, nogil=True)
    return Kernels(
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
    """`ChunkHeads` fields of the chunk records at `starts` (whole records within buf).

    Each read is bounded by its record, as `Cursor` does: a field that would run past the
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
            compression[i] = COMPRESSION_NONE
        elif (
            name_len == 4
            and buf[p] == 122  # "zstd"
            and buf[p + 1] == 115
            and buf[p + 2] == 116
            and buf[p + 3] == 100
        ):
            compression[i] = COMPRESSION_ZSTD
        elif name_len == 3 and buf[p] == 108 and buf[p + 1] == 122 and buf[p + 2] == 52:  # "lz4"
            compression[i] = COMPRESSION_LZ4
        else:
            compression[i] = COMPRESSION_OTHER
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

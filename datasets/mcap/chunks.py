"""Chunks decompressed, CRC-checked and scanned, in groups, on the reader's worker threads.

A group holds consecutive chunks of about one batch (`BATCH_BYTES` decompressed) up to the
next schema or channel record, so that the walk (`datasets/mcap/walk.py`) gathers one group
as one batch when no chunk is damaged. zstd, crc32 and the compiled scan release the GIL.
A damaged chunk yields its warning text in place of its records.
"""

from __future__ import annotations

import io
import mmap
import zlib
from collections.abc import Sequence
from dataclasses import dataclass

import lz4.frame
import numpy as np
import zstandard
from mcap.opcode import Opcode

from amr_tool.datasets.mcap.kernels import (
    COMPRESSION_NONE,
    COMPRESSION_OTHER,
    COMPRESSION_ZSTD,
    kernels,
)

BATCH_BYTES = 8 * 1024 * 1024  # decompressed chunk data walked and gathered at once
_MAX_UNCOMPRESSED = 1 << 31  # a chunk claiming more than this is treated as damaged


@dataclass(frozen=True, slots=True)
class ChunkHeads:
    """Header fields of every chunk record of a file (`Kernels.chunk_heads`), one per chunk."""

    ok: np.ndarray  # bool: the header parses within the record
    uncompressed_size: np.ndarray  # uint64
    crc: np.ndarray  # uint32
    compression: np.ndarray  # int8 `COMPRESSION_*`
    data_start: np.ndarray  # int64 file offset of the compressed records
    data_length: np.ndarray  # int64
    name_start: np.ndarray  # int64 file offset of the compression name
    name_length: np.ndarray  # int64


@dataclass(frozen=True, slots=True)
class Inflated:
    """One group of chunks decompressed, checked and scanned by a worker: records joined."""

    data: np.ndarray  # uint8
    pieces: dict[int, tuple[int, int] | str]  # chunk number -> (offset, length) in data, or damage
    scan: tuple[np.ndarray, ...]  # `Kernels.scan_chunks` of data over its pieces


def drop_pages(mm: mmap.mmap, start: int, stop: int) -> None:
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


def chunk_groups(ev_op: np.ndarray, heads: ChunkHeads) -> tuple[list[list[int]], np.ndarray]:
    """Chunks handed to the workers, grouped as the walk will batch them if none is damaged.

    Returns the groups (chunk numbers) and each chunk's group (-1: read on the main thread,
    a header that is malformed, oversized or names an unknown compression).
    """
    usable = (
        heads.ok
        & (heads.uncompressed_size <= np.uint64(_MAX_UNCOMPRESSED))
        & (heads.compression != COMPRESSION_OTHER)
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
                if filled >= BATCH_BYTES:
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


def chunk_jobs(heads: ChunkHeads, chunk_pos: list[int]) -> list[_Job]:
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


def inflate_group(mm: mmap.mmap, jobs: Sequence[_Job]) -> Inflated:
    """Decompress, check and scan a group of chunks (runs on a worker thread: zstd, crc32 and
    the scan release the GIL). Damaged chunks get their warning text instead of a piece.

    A zstd frame that declares the chunk's size is decompressed straight into its slice of
    the group's buffer; anything else (and any failure, for its exact warning) goes through
    `inflate`, as a chunk read on its own would.
    """
    dctx = zstandard.ZstdDecompressor()  # one per task: a decompressor is not thread-safe
    packed = memoryview(mm)
    try:
        direct: dict[int, bool] = {}
        inflated: dict[int, bytes | str] = {}
        total = 0
        for j, start, n, compression, usize, crc, name_start, name_length, pos in jobs:
            if compression == COMPRESSION_ZSTD and (
                zstandard.frame_content_size(packed[start : start + n]) == usize
            ):
                direct[j] = True
                total += usize
            else:
                out = inflate(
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
                out = inflate(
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
        drop_pages(mm, jobs[0][1], jobs[-1][1] + jobs[-1][2])
    data = data[:at]
    bounds = np.array([p for p in pieces.values() if not isinstance(p, str)], dtype=np.int64)
    scan = kernels().scan_chunks(data, bounds.reshape(-1, 2))
    return Inflated(data=data, pieces=pieces, scan=scan)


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


def inflate(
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
    if compression == COMPRESSION_OTHER:
        name = bytes(mm[name_start : name_start + name_length]).decode("utf-8", errors="replace")
        return (
            f"the chunk at byte {pos} uses compression '{name}', which amr-tool "
            "cannot decompress (it reads zstd, lz4 and none); skipped"
        )
    packed = memoryview(mm)[start : start + n]
    try:
        if compression == COMPRESSION_NONE:
            data = bytes(packed)
        elif compression == COMPRESSION_ZSTD:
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

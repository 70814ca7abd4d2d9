"""Byte mutations of real logs and the property every mutant must satisfy.

Used by tests/robustness/test_fuzz.py (hypothesis, bounded) and tests/fuzz/campaign.py (100 k
cases). The property: reading a mutant (`read_log`, `scan_log`, and the `info` report) either
returns or raises `AmrToolError`; any other exception is a bug. Seed logs are a few kB each and
cover the reader's paths: zstd chunks, uncompressed chunks without CRC (so byte flips reach
the record scan and the CDR decoders), messages outside chunks, a type only the generic
decoder reads, and another profile.
"""

from __future__ import annotations

import io
import struct
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

MAGIC = b"\x89MCAP0\r\n"
_REC = struct.Struct("<BQ")
START_NS = 1_767_225_600_000_000_000

SAMPLE_MSGDEF = "float64 x\nint32 n\nstring label\nfloat64[] values\nbool ok\n"


def _imu_cdr(i: int) -> bytes:
    """A sensor_msgs/msg/Imu payload (CDR little endian), packed by hand."""
    out = io.BytesIO()
    out.write(b"\x00\x01\x00\x00")
    out.write(struct.pack("<iI", 1_767_225_600, i * 5_000_000))
    frame = b"imu_link\x00"
    out.write(struct.pack("<I", len(frame)) + frame)
    while (out.tell() - 4) % 8:
        out.write(b"\x00")
    values = [0.0, 0.0, 0.0, 1.0] + [0.0] * 9 + [0.0, 0.0, 0.01 * i] + [0.0] * 9
    values += [0.1, 0.0, 9.81] + [0.0] * 9
    out.write(struct.pack(f"<{len(values)}d", *values))
    return out.getvalue()


def seed_logs(directory: Path) -> dict[str, bytes]:
    """The seed logs, written into `directory`; returns name -> bytes."""
    from amr_tool.datasets import topics
    from amr_tool.datasets.messages import MSGDEFS

    directory.mkdir(parents=True, exist_ok=True)
    kit = _kit()
    seeds: dict[str, bytes] = {}
    seeds["zstd"] = kit.write_tiny_log(directory / "zstd.mcap").read_bytes()
    # Every topic analyze reads, with the robot record (38 kB): the campaign's widest seed.
    seeds["full"] = kit.write_log(directory / "full.mcap").read_bytes()
    plain = kit.write_tiny_log(directory / "plain.mcap", compression="none").read_bytes()
    seeds["plain_nocrc"] = _zero_chunk_crcs(plain)

    from mcap.writer import CompressionType, Writer

    buf = io.BytesIO()
    w = Writer(buf, use_chunking=False)
    w.start(profile="ros2", library="tests/fuzz")
    sid = w.register_schema(
        name=topics.IMU_TYPE, encoding="ros2msg", data=MSGDEFS[topics.IMU_TYPE].encode()
    )
    cid = w.register_channel(topic=topics.IMU, message_encoding="cdr", schema_id=sid)
    for i in range(12):
        t = START_NS + i * 5_000_000
        w.add_message(cid, log_time=t, publish_time=t, data=_imu_cdr(i))
    w.finish()
    seeds["unchunked"] = buf.getvalue()

    from mcap_ros2.writer import Writer as Ros2Writer

    buf = io.BytesIO()
    rw = Ros2Writer(buf, compression=CompressionType.NONE, chunk_size=512)
    schema = rw.register_msgdef("amr_test/msg/Sample", SAMPLE_MSGDEF)
    for i in range(15):
        message = {"x": 0.5 * i, "n": i, "label": "s" * (i % 4), "values": [1.0, float(i)]}
        message["ok"] = bool(i % 2)
        t = START_NS + i * 10_000_000
        rw.write_message("/sample", schema, message, log_time=t, publish_time=t)
    rw.finish()
    seeds["generic"] = buf.getvalue()

    foreign = directory / "foreign.mcap"
    seeds["foreign"] = kit.write_foreign_mcap(foreign).read_bytes()
    return seeds


def _kit():  # type: ignore[no-untyped-def]
    import importlib.util
    import sys

    name = "amr_robustness_kit"
    if name not in sys.modules:
        path = Path(__file__).resolve().parents[1] / "robustness" / "kit.py"
        spec = importlib.util.spec_from_file_location(name, path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


def _zero_chunk_crcs(data: bytes) -> bytes:
    out = bytearray(data)
    pos = len(MAGIC)
    while pos + 9 <= len(out):
        op, length = _REC.unpack_from(out, pos)
        if op == 0x06:
            struct.pack_into("<I", out, pos + 9 + 24, 0)
        if op == 0x02 or pos + 9 + length > len(out):
            break
        pos += 9 + length
    return bytes(out)


def record_headers(data: bytes) -> list[int]:
    """Positions of top-level record headers (targets for length-field mutations)."""
    out, pos = [], len(MAGIC)
    while pos + 9 <= len(data):
        out.append(pos)
        _, length = _REC.unpack_from(data, pos)
        if pos + 9 + length > len(data):
            break
        pos += 9 + length
    return out


# --- mutations: (kind, a, b, c) tuples, so hypothesis can shrink them ------------------------

KINDS = ("flip", "set", "truncate", "delete", "duplicate", "splice", "length", "zero")
LENGTHS = (0, 1, 7, 8, 9, 21, 22, 1 << 31, 1 << 32, (1 << 63) - 1, (1 << 64) - 1)


def apply(data: bytes, ops: Sequence[tuple[int, int, int, int]], other: bytes) -> bytes:
    """Apply mutations; a, b, c are free integers reduced modulo the sizes involved."""
    buf = bytearray(data)
    for kind, a, b, c in ops:
        n = len(buf)
        if n == 0:
            break
        name = KINDS[kind % len(KINDS)]
        at = a % n
        if name == "flip":
            buf[at] ^= (b % 255) + 1
        elif name == "set":
            span = min(1 + b % 8, n - at)
            buf[at : at + span] = (c % (1 << (8 * span))).to_bytes(span, "little")
        elif name == "truncate":
            del buf[at:]
        elif name == "delete":
            del buf[at : at + 1 + b % 64]
        elif name == "duplicate":
            piece = bytes(buf[at : at + 1 + b % 256])
            dest = c % (n + 1)
            buf[dest:dest] = piece
        elif name == "splice":
            if other:
                start = b % len(other)
                piece = other[start : start + 1 + c % 512]
                buf[at:at] = piece
        elif name == "length":
            heads = record_headers(bytes(buf))
            if heads:
                pos = heads[b % len(heads)]
                if pos + 9 <= len(buf):
                    struct.pack_into("<Q", buf, pos + 1, LENGTHS[c % len(LENGTHS)])
        elif name == "zero":
            span = 1 + b % 32
            buf[at : at + span] = bytes(min(span, n - at))
    return bytes(buf)


def random_ops(rng: np.random.Generator, max_ops: int = 4) -> list[tuple[int, int, int, int]]:
    count = int(rng.integers(1, max_ops + 1))
    return [
        (
            int(rng.integers(0, len(KINDS))),
            int(rng.integers(0, 1 << 31)),
            int(rng.integers(0, 1 << 31)),
            int(rng.integers(0, 1 << 62)),
        )
        for _ in range(count)
    ]


def check_mutant(path: Path, data: bytes) -> Callable[[], None]:
    """Write `data` to `path`; returns the property check (raises on a bug)."""
    path.write_bytes(data)

    def run() -> None:
        from amr_tool.datasets.log_info import info_report
        from amr_tool.datasets.mcap import read_log, scan_log
        from amr_tool.errors import AmrToolError

        try:
            log = read_log(path)
            for topic in log.topics.values():
                assert len(topic.log_time_ns) == len(topic.stamp_ns)
                for column in topic.columns.values():
                    assert len(column) == len(topic.log_time_ns)
        except AmrToolError:
            pass
        try:
            info_report(scan_log(path))
        except AmrToolError:
            pass

    return run

"""Damaged and odd inputs for the robustness tests and the fuzz campaign, and a CLI runner.

Loaded by path (tests/robustness/conftest.py, tests/fuzz/campaign.py): the tests are not a
package. Every input is built here from a small log written by the tool's own writer
(`datasets/synthetic.py`, `LogWriter`) or, for foreign files, by the plain `mcap` writer.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import re
import struct
import sys
import zlib
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import LogWriter, run_metadata
from amr_tool.datasets.messages import MSGDEFS
from amr_tool.datasets.robot import thesis_robot
from amr_tool.datasets.synthetic import SyntheticConfig, TopicColumns, synthetic_topics
from amr_tool.errors import AmrToolError, ExitCode

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_DATA_END = (
    0x01,
    0x02,
    0x03,
    0x04,
    0x05,
    0x06,
    0x0F,
)
_REC = struct.Struct("<BQ")

# --- the CLI runner ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, slots=True, kw_only=True)
class Outcome:
    """What one command line produced through `amr_tool.cli.main.main`."""

    code: int
    stdout: str
    stderr: str

    @property
    def error(self) -> str:
        """The `amr-tool: error:` paragraph (or click's `Error:` line), '' if none."""
        for line in self.stderr.splitlines():
            if line.startswith(("amr-tool: error: ", "Error: ")):
                return line
        return ""

    def first_line(self) -> str:
        """The first line that explains the outcome: the error, else the first warning."""
        if self.error:
            return self.error
        for line in self.stderr.splitlines():
            if line.startswith("warning"):
                return line
        return "ok"


def run_cli(argv: list[str]) -> Outcome:
    """Run `amr-tool ARGV` in this process; any exception that escapes `main` propagates.

    `main` turns `AmrToolError` and click's errors into a message and `SystemExit`; anything
    else reaching here is a traceback the user would see, which the tests treat as a bug.
    """
    from amr_tool.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            main(argv)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    return Outcome(code=code, stdout=out.getvalue(), stderr=err.getvalue())


DOCUMENTED_CODES = frozenset(int(c) for c in ExitCode)


def assert_clean(outcome: Outcome) -> None:
    """A documented exit code; on failure one error paragraph and no traceback."""
    assert "Traceback" not in outcome.stderr, outcome.stderr
    assert outcome.code in DOCUMENTED_CODES, (outcome.code, outcome.stderr)
    if outcome.code not in (ExitCode.OK, ExitCode.CHECK_FAILED, ExitCode.DAMAGED_INPUT):
        assert outcome.error, f"exit {outcome.code} without an error message:\n{outcome.stderr}"
        message = outcome.error.split(": ", 2)[-1]
        assert len(message) > 20, message
        assert "\n\n" not in outcome.stderr.split(outcome.error, 1)[1][:1], outcome.stderr


def normalise(text: str, roots: Iterable[Path]) -> str:
    """Replace the test's temporary directories by <tmp> so outcomes compare across runs."""
    for root in sorted({str(r) for r in roots}, key=len, reverse=True):
        text = text.replace(root, "<tmp>")
    text = re.sub(r"/tmp/[^\s'\"]*?amr-check-[^/\s]+", "<tmp>", text)
    text = re.sub(r"pid \d+", "pid <n>", text)
    # File offsets move whenever the writer's header or the robot record changes length.
    text = re.sub(r"\b(byte|only|the last) \d+\b", r"\1 <n>", text)
    # Lists of what is known change whenever an option, key or scenario is added.
    return re.sub(r"\b(known(?: here)?:|Known:|choose from)\s.*$", r"\1 …", text)


# --- logs ---------------------------------------------------------------------------------------

Edit = Callable[[TopicColumns], TopicColumns | list[TopicColumns] | None]


def write_log(
    path: Path,
    *,
    duration_s: float = 0.3,
    edit: Edit | None = None,
    metadata: dict[str, dict[str, str]] | None = None,
    compression: str = "zstd",
    chunk_interval_s: float = 1.0,
    profile: str = "figure_eight",
) -> Path:
    """A synthetic log (all topics analyze reads), optionally edited per topic.

    metadata : None writes the synthetic log's own records; a dict writes exactly those.
    """
    robot = thesis_robot()
    config = SyntheticConfig(duration_s=duration_s, seed=0, profile=profile, ramp_s=0.1)
    if metadata is None:
        metadata = {
            topics.META_RUN: run_metadata(seed=0, created_by="tests/robustness"),
            topics.META_ROBOT: {"toml": robot.source},
            topics.META_SCENARIO: {"json": json.dumps({"kind": "synthetic"})},
        }
    with LogWriter(path, compression=compression, chunk_interval_s=chunk_interval_s) as writer:
        for name, record in metadata.items():
            writer.add_metadata(name, record)
        for tc in synthetic_topics(robot, config):
            edited = edit(tc) if edit is not None else tc
            for part in [] if edited is None else edited if isinstance(edited, list) else [edited]:
                writer.write_columns(
                    part.topic,
                    part.msgtype,
                    part.t_ns,
                    part.columns,
                    frame_id=part.frame_id,
                    child_frame_id=part.child_frame_id,
                    names=part.names,
                    log_time_ns=getattr(part, "_log_time_ns", None),
                )
    return path


def write_tiny_log(path: Path, *, compression: str = "zstd") -> Path:
    """A log of a few kB: IMU and joint states for 0.1 s in 0.05 s chunks, no robot record."""
    keep = {topics.IMU, topics.JOINT_STATES}

    def edit(tc: TopicColumns) -> TopicColumns | None:
        return tc if tc.topic in keep else None

    meta = {topics.META_RUN: run_metadata(seed=0, created_by="tests/robustness")}
    return write_log(
        path,
        duration_s=0.1,
        edit=edit,
        metadata=meta,
        compression=compression,
        chunk_interval_s=0.05,
    )


def top_records(data: bytes) -> list[tuple[int, int, int]]:
    """(position, opcode, body length) of the top-level records, up to the first bad one."""
    out, pos = [], len(MAGIC)
    while pos + 9 <= len(data):
        op, length = _REC.unpack_from(data, pos)
        if pos + 9 + length > len(data):
            break
        out.append((pos, op, length))
        pos += 9 + length
        if op == OP_FOOTER:
            break
    return out


def chunk_positions(data: bytes) -> list[int]:
    return [pos for pos, op, _ in top_records(data) if op == OP_CHUNK]


# Chunk body: start u64, end u64, uncompressed size u64, crc u32, compression (u32 + bytes),
# records length u64, records.
_CHUNK_UNCOMPRESSED_AT, _CHUNK_CRC_AT, _CHUNK_COMPRESSION_AT = 9 + 16, 9 + 24, 9 + 28


def chunk_records_at(data: bytes, pos: int) -> tuple[int, int]:
    """(start, length) of the (compressed) records of the chunk record at `pos`."""
    (clen,) = struct.unpack_from("<I", data, pos + _CHUNK_COMPRESSION_AT)
    at = pos + _CHUNK_COMPRESSION_AT + 4 + clen
    (n,) = struct.unpack_from("<Q", data, at)
    return at + 8, n


def flip_crc(data: bytes) -> bytes:
    """The first chunk's stored CRC changed: a CRC mismatch with intact data."""
    pos = chunk_positions(data)[0]
    out = bytearray(data)
    (crc,) = struct.unpack_from("<I", out, pos + _CHUNK_CRC_AT)
    struct.pack_into("<I", out, pos + _CHUNK_CRC_AT, crc ^ 0xDEADBEEF)
    return bytes(out)


def corrupt_chunk_payload(data: bytes) -> bytes:
    """One byte inside the first chunk's records flipped (uncompressed log: CRC catches it)."""
    pos = chunk_positions(data)[0]
    start, n = chunk_records_at(data, pos)
    out = bytearray(data)
    out[start + n - 3] ^= 0xFF
    assert zlib.crc32(bytes(out[start : start + n])) != zlib.crc32(data[start : start + n])
    return bytes(out)


def huge_record_length(data: bytes, which: int = 1) -> bytes:
    """The length field of the `which`-th chunk record claims 2**62 bytes."""
    pos = chunk_positions(data)[which]
    out = bytearray(data)
    struct.pack_into("<Q", out, pos + 1, 1 << 62)
    return bytes(out)


def huge_uncompressed_size(data: bytes, size: int = 1 << 40) -> bytes:
    """Every chunk claims `size` uncompressed bytes."""
    out = bytearray(data)
    for pos in chunk_positions(data):
        struct.pack_into("<Q", out, pos + _CHUNK_UNCOMPRESSED_AT, size)
    return bytes(out)


def huge_inner_length(data: bytes) -> bytes:
    """The first message record inside the first (uncompressed) chunk claims 2**62 bytes.

    The chunk's CRC is set to 0 (MCAP: not computed), so the record scan itself must notice.
    """
    pos = chunk_positions(data)[0]
    start, _ = chunk_records_at(data, pos)
    out = bytearray(data)
    struct.pack_into("<Q", out, start + 1, 1 << 62)
    struct.pack_into("<I", out, pos + _CHUNK_CRC_AT, 0)
    return bytes(out)


def unknown_compression(data: bytes) -> bytes:
    """Every zstd chunk relabelled 'lzma' (same length, so nothing else moves)."""
    out = bytearray(data)
    for pos in chunk_positions(data):
        at = pos + _CHUNK_COMPRESSION_AT
        (clen,) = struct.unpack_from("<I", out, at)
        assert bytes(out[at + 4 : at + 4 + clen]) == b"zstd"
        out[at + 4 : at + 8] = b"lzma"
    return bytes(out)


def truncated(data: bytes, fraction: float = 0.6) -> bytes:
    return data[: int(len(data) * fraction)]


def write_foreign_mcap(path: Path, *, profile: str = "", encoding: str = "json") -> Path:
    """An MCAP file of another profile: one JSON channel, plain mcap writer."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile=profile, library="tests/robustness")
        sid = w.register_schema(name="Pose", encoding="jsonschema", data=b'{"type": "object"}')
        cid = w.register_channel(topic="/pose", message_encoding=encoding, schema_id=sid)
        for i in range(20):
            t = 1_000_000_000 + i * 10_000_000
            w.add_message(cid, log_time=t, publish_time=t, data=json.dumps({"x": i}).encode())
        w.finish()
    return path


def write_empty_mcap(path: Path) -> Path:
    """A valid MCAP file (ROS 2 profile) without schemas, channels or messages."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="tests/robustness")
        w.finish()
    return path


def write_schema_mismatch(path: Path, *, count: int = 40) -> Path:
    """A ROS 2 log whose /imu/data schema is sensor_msgs/msg/Imu but payloads are not Imu.

    Payloads: CDR encapsulation followed by 12 to 51 bytes of noise (an Imu is ~330 bytes).
    """
    from mcap.writer import Writer

    rng = np.random.default_rng(7)
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="tests/robustness")
        sid = w.register_schema(
            name=topics.IMU_TYPE, encoding="ros2msg", data=MSGDEFS[topics.IMU_TYPE].encode()
        )
        cid = w.register_channel(topic=topics.IMU, message_encoding="cdr", schema_id=sid)
        for i in range(count):
            t = 1_767_225_600_000_000_000 + i * 5_000_000
            noise = rng.integers(0, 256, int(rng.integers(12, 52)), dtype=np.uint8).tobytes()
            w.add_message(cid, log_time=t, publish_time=t, data=b"\x00\x01\x00\x00" + noise)
        w.finish()
    return path


# --- edits of synthetic topics --------------------------------------------------------------


def select(tc: TopicColumns, mask: np.ndarray) -> TopicColumns:
    return dataclasses.replace(
        tc, t_ns=tc.t_ns[mask], columns={k: v[mask] for k, v in tc.columns.items()}
    )


def nan_inf_edit(n_nan: int, n_inf: int) -> Edit:
    """IMU yaw rate: `n_nan` samples NaN; joint velocities: `n_inf` samples +inf."""

    def edit(tc: TopicColumns) -> TopicColumns:
        cols = {k: np.array(v, dtype=float) for k, v in tc.columns.items()}
        if tc.topic == topics.IMU:
            cols["angular_velocity.z"][5 : 5 + n_nan] = np.nan
        elif tc.topic == topics.JOINT_STATES:
            cols["velocity"][3 : 3 + n_inf, 0] = np.inf
        else:
            return tc
        return dataclasses.replace(tc, columns=cols)

    return edit


def position_nonfinite_edit(n_inf: int, n_nan: int) -> Edit:
    """Right wheel angle +inf in `n_inf` samples, left wheel angle NaN in `n_nan` later ones."""

    def edit(tc: TopicColumns) -> TopicColumns:
        if tc.topic != topics.JOINT_STATES:
            return tc
        cols = {k: np.array(v, dtype=float) for k, v in tc.columns.items()}
        cols["position"][3 : 3 + n_inf, 0] = np.inf
        cols["position"][3 + n_inf : 3 + n_inf + n_nan, 1] = np.nan
        return dataclasses.replace(tc, columns=cols)

    return edit


def stamps_backwards(tc: TopicColumns) -> TopicColumns:
    """IMU header stamps of the middle third reversed (log times stay in order)."""
    if tc.topic != topics.IMU:
        return tc
    t = tc.t_ns.copy()
    a, b = len(t) // 3, 2 * len(t) // 3
    t[a:b] = t[a:b][::-1]
    return _stamped(tc, t, log_time_ns=tc.t_ns)


def log_time_backwards(tc: TopicColumns) -> list[TopicColumns] | TopicColumns:
    """IMU written in two calls, the second half first: log times jump back mid-file."""
    if tc.topic != topics.IMU:
        return tc
    half = len(tc.t_ns) // 2
    mask = np.arange(len(tc.t_ns)) >= half
    return [select(tc, mask), select(tc, ~mask)]


def duplicated(tc: TopicColumns) -> TopicColumns:
    """Every IMU and joint-state message written twice (same stamps)."""
    if tc.topic not in (topics.IMU, topics.JOINT_STATES):
        return tc
    idx = np.repeat(np.arange(len(tc.t_ns)), 2)
    return dataclasses.replace(
        tc, t_ns=tc.t_ns[idx], columns={k: v[idx] for k, v in tc.columns.items()}
    )


CLOCK_JUMP_NS = 3600 * 1_000_000_000


def clock_jump(tc: TopicColumns) -> TopicColumns:
    """Every topic's clock jumps forward one hour half-way through."""
    t = tc.t_ns.copy()
    mid = t[0] + (t[-1] - t[0]) // 2
    t[t > mid] += CLOCK_JUMP_NS
    return _stamped(tc, t)


def ten_times_rate(tc: TopicColumns) -> TopicColumns:
    """Joint states at ten times their rate (linearly interpolated samples)."""
    if tc.topic != topics.JOINT_STATES:
        return tc
    t = tc.t_ns.astype(np.float64)
    dense = np.linspace(t[0], t[-1], 10 * (len(t) - 1) + 1)
    cols = {}
    for k, v in tc.columns.items():
        v2 = v.reshape(len(t), -1)
        cols[k] = np.stack([np.interp(dense, t, v2[:, j]) for j in range(v2.shape[1])], axis=1)
    return dataclasses.replace(tc, t_ns=dense.round().astype(np.int64), columns=cols)


def sensor_stops(start_s: float, stop_s: float) -> Edit:
    """The IMU sends nothing between start_s and stop_s after the first message."""

    def edit(tc: TopicColumns) -> TopicColumns:
        if tc.topic != topics.IMU:
            return tc
        rel = (tc.t_ns - tc.t_ns[0]) * 1e-9
        return select(tc, (rel < start_s) | (rel >= stop_s))

    return edit


def _stamped(
    tc: TopicColumns, t_ns: np.ndarray, log_time_ns: np.ndarray | None = None
) -> TopicColumns:
    out = dataclasses.replace(tc, t_ns=t_ns)
    if log_time_ns is not None:
        fields = {f.name: getattr(out, f.name) for f in dataclasses.fields(out)}
        return _LoggedColumns(**fields, _log_time_ns=log_time_ns)
    return out


@dataclasses.dataclass(frozen=True, kw_only=True)
class _LoggedColumns(TopicColumns):
    """TopicColumns with explicit log times (header stamps differ from log times)."""

    _log_time_ns: np.ndarray | None = None


def is_tool_error(exc: BaseException) -> bool:
    return isinstance(exc, AmrToolError)


if __name__ == "__main__":  # pragma: no cover - a quick look at the tiny log
    p = write_tiny_log(Path(sys.argv[1]))
    print(p, p.stat().st_size, len(chunk_positions(p.read_bytes())))

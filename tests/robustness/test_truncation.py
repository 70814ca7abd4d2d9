"""A log cut off at every byte offset: the reader never crashes and never recovers fewer
messages from a longer prefix; the scan (info) and the decoder (analyze) agree on the count."""

from __future__ import annotations

import itertools
from pathlib import Path
from types import ModuleType

import pytest

from amr_tool.datasets.mcap import read_log, scan_log
from amr_tool.errors import AmrToolError, LogReadError


def _recovered(path: Path) -> tuple[int, int, bool]:
    """(decoded messages, scanned messages, damaged) of a prefix; (0, 0, True) if unusable."""
    try:
        log = read_log(path)
    except LogReadError:
        with pytest.raises(AmrToolError):  # the scan refuses the same file
            scan_log(path)
        return 0, 0, True
    scan = scan_log(path)
    return sum(len(t) for t in log.topics.values()), scan.message_count, log.damaged


@pytest.mark.slow
def test_every_prefix_reads_and_the_count_never_decreases(
    tmp_path: Path, tiny_log: bytes, kit: ModuleType
) -> None:
    path = tmp_path / "cut.mcap"
    records = kit.top_records(tiny_log)
    # Once the Data End record is in, every message is: a cut summary is only a warning.
    data_end = next(pos + 9 + length for pos, op, length in records if op == kit.OP_DATA_END)
    counts = []
    for n in range(len(tiny_log) + 1):
        path.write_bytes(tiny_log[:n])
        decoded, scanned, damaged = _recovered(path)
        assert decoded == scanned, n
        assert damaged == (n < data_end), n
        counts.append(decoded)
    assert all(b >= a for a, b in itertools.pairwise(counts))
    total = counts[-1]
    assert total == 32  # 21 IMU + 11 joint states (0.1 s at 200 / 100 Hz)
    # Every chunk is recovered as soon as its last byte is in the file, not later: the
    # count is complete once the last chunk record ends (the summary after it is optional).
    chunk_ends = [
        pos + 9 + length for pos, op, length in kit.top_records(tiny_log) if op == kit.OP_CHUNK
    ]
    assert counts[chunk_ends[-1]] == total
    assert counts[chunk_ends[-1] - 1] < total
    assert counts[chunk_ends[0] - 1] == 0 and counts[chunk_ends[0]] > 0


def test_cut_logs_through_the_cli_are_exit_3_or_4(
    tmp_path: Path, tiny_log: bytes, kit: ModuleType
) -> None:
    """A sample of offsets through `info`: unusable (4), damaged (3), or a cut summary (0)."""
    path = tmp_path / "cut.mcap"
    records = kit.top_records(tiny_log)
    data_end = next(pos + 9 + length for pos, op, length in records if op == kit.OP_DATA_END)
    for n in [*list(range(0, len(tiny_log), 331)), 7, 8, 9, len(tiny_log) - 9]:
        path.write_bytes(tiny_log[:n])
        outcome = kit.run_cli(["info", str(path)])
        kit.assert_clean(outcome)
        expected = 4 if n < 8 else 3 if n < data_end else 0
        assert outcome.code == expected, (n, outcome.stderr)

"""Length fields that claim more than the file holds: the reader allocates next to nothing.

tracemalloc sees numpy's and Python's allocations (the file itself is memory-mapped, not
copied), so a reader that trusted a 2**62-byte length or a 1 TiB chunk size would show here.
"""

from __future__ import annotations

import tracemalloc
from pathlib import Path
from types import ModuleType

import pytest

from amr_tool.datasets.mcap import read_log, scan_log

LIMIT_BYTES = 8 * 1024 * 1024  # the test log is 38 kB; decoding it peaks well below this


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory, kit: ModuleType) -> dict[str, bytes]:
    d = tmp_path_factory.mktemp("limits")
    return {
        "zstd": kit.write_log(d / "z.mcap").read_bytes(),
        "none": kit.write_log(d / "n.mcap", compression="none").read_bytes(),
        "lz4": kit.write_log(d / "l.mcap", compression="lz4").read_bytes(),
    }


@pytest.mark.parametrize(
    ("base", "damage"),
    [
        ("zstd", "huge_record_length"),
        ("zstd", "huge_uncompressed_size"),
        ("lz4", "huge_uncompressed_size"),
        ("none", "huge_uncompressed_size"),
        ("none", "huge_inner_length"),
        ("none", "huge_record_length"),
    ],
)
def test_lying_lengths_allocate_little(
    tmp_path: Path, kit: ModuleType, demo: dict[str, bytes], base: str, damage: str
) -> None:
    path = tmp_path / "lying.mcap"
    path.write_bytes(getattr(kit, damage)(demo[base]))
    read_log(path)  # warm up: imports and compiled scanners allocate once
    tracemalloc.start()
    try:
        log = read_log(path)
        scan = scan_log(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert log.damaged and scan.damaged
    assert peak < LIMIT_BYTES, f"{damage} on {base}: peak {peak / 1e6:.1f} MB"


def test_a_chunk_claiming_just_under_the_cap_is_not_allocated(
    tmp_path: Path, kit: ModuleType, demo: dict[str, bytes]
) -> None:
    """2 GiB - 1 declared (below the reader's 2 GiB cap): uncompressed and lz4 chunks must
    not allocate the declared size before finding it false."""
    for base in ("none", "lz4", "zstd"):
        path = tmp_path / f"{base}.mcap"
        path.write_bytes(kit.huge_uncompressed_size(demo[base], size=(1 << 31) - 1))
        read_log(path)
        tracemalloc.start()
        try:
            log = read_log(path)
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        assert log.damaged
        assert peak < LIMIT_BYTES, f"{base}: peak {peak / 1e6:.1f} MB"

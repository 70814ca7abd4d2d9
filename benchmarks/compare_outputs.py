"""Are two analyze output directories bitwise the same? The proof a refactor changed no result.

    .venv/bin/python benchmarks/compare_outputs.py OLD_DIR NEW_DIR [OLD_DIR NEW_DIR ...]

Compares every file the two directories hold: metrics.json as parsed JSON with `timing_s`
removed (wall times differ from run to run), every Parquet table column by column on its raw
bytes (so NaN payloads and the sign of zeros count), and every other file (CSV, TUM) byte for
byte. Prints one line per difference and exits 1 when there is any.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq


def _metrics(path: Path) -> dict:
    report = json.loads(path.read_text(encoding="utf-8"))
    report.pop("timing_s", None)
    return report


def _parquet_differences(a: Path, b: Path) -> list[str]:
    ta, tb = pq.read_table(a), pq.read_table(b)
    if ta.schema != tb.schema:
        return [f"{a.name}: schema differs"]
    lines = []
    for name in ta.column_names:
        x = ta.column(name).to_numpy(zero_copy_only=False)
        y = tb.column(name).to_numpy(zero_copy_only=False)
        if x.dtype.kind in "fiub":
            same = x.shape == y.shape and x.tobytes() == y.tobytes()
        else:
            same = x.shape == y.shape and bool(np.all(x == y))
        if not same:
            lines.append(f"{a.name}: column {name} differs")
    return lines


def differences(old: Path, new: Path) -> list[str]:
    """One line per file or column of OLD and NEW that is not bitwise the same."""
    names = {p.name for p in old.iterdir() if p.is_file()} | {
        p.name for p in new.iterdir() if p.is_file()
    }
    lines = []
    for name in sorted(names):
        a, b = old / name, new / name
        if not a.exists() or not b.exists():
            lines.append(f"{name}: only in {'new' if b.exists() else 'old'}")
        elif name == "metrics.json":
            if _metrics(a) != _metrics(b):
                lines.append("metrics.json differs (timing_s left out)")
        elif name.endswith(".parquet"):
            lines.extend(_parquet_differences(a, b))
        elif a.read_bytes() != b.read_bytes():
            lines.append(f"{name}: bytes differ")
    return lines


def main(argv: list[str]) -> int:
    if len(argv) < 2 or len(argv) % 2:
        print(__doc__, file=sys.stderr)
        return 2
    failed = 0
    for old, new in zip(argv[0::2], argv[1::2], strict=True):
        lines = differences(Path(old), Path(new))
        n_files = sum(1 for p in Path(new).iterdir() if p.is_file())
        print(f"{new}: {'identical' if not lines else 'DIFFERENT'} ({n_files} files)")
        for line in lines:
            print(f"  {line}")
        failed += bool(lines)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""Do two .rrd files show the same data, whatever their chunking? The proof that sending the
recording in parts changed nothing a viewer shows.

    .venv/bin/python benchmarks/compare_recordings.py OLD.rrd NEW.rrd

Reads both with rerun's own reader (`rerun.chunk.RrdReader`) and compares, entity by entity:
whether it is static, its stamps on the `time` timeline (sorted), and every component's
values in stamp order (static components as they are). The recording's properties (its
start time, `__properties`) and the blueprint stream are left out. Prints one line per
difference and exits 1 when there is any.
"""

from __future__ import annotations

import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader

TIMELINE = "time"


def _read(path: Path) -> dict[str, dict[str, Any]]:
    """entity -> {"static": {component: values}, "time": stamps, component: values}."""
    out: dict[str, dict[str, Any]] = defaultdict(lambda: {"static": {}, "parts": []})
    for chunk in RrdReader(path).stream():
        entity = chunk.entity_path.lstrip("/")
        if entity.startswith("__"):
            continue
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if ":" in n]
        if chunk.is_static:
            for n in names:
                out[entity]["static"][n] = batch.column(n).to_pylist()
            continue
        if TIMELINE not in batch.schema.names:
            continue
        times = batch.column(TIMELINE).cast(pa.int64()).to_numpy()
        out[entity]["parts"].append((times, {n: batch.column(n).to_pylist() for n in names}))
    return dict(out)


def _temporal(entry: dict[str, Any]) -> tuple[np.ndarray, dict[str, list[Any]]]:
    if not entry["parts"]:
        return np.zeros(0, dtype=np.int64), {}
    times = np.concatenate([t for t, _ in entry["parts"]])
    order = np.argsort(times, kind="stable")
    components: dict[str, list[Any]] = defaultdict(list)
    for _, cols in entry["parts"]:
        for n, v in cols.items():
            components[n].extend(v)
    return times[order], {n: [v[i] for i in order] for n, v in components.items()}


def _same(x: list[Any], y: list[Any]) -> bool:
    """Two components' rows equal, NaN equal to NaN (a float NaN never equals itself, so a
    plain list comparison reports every NaN-holding series as changed)."""
    if len(x) != len(y):
        return False
    for u, v in zip(x, y, strict=True):
        a, b = np.asarray(u), np.asarray(v)
        if a.dtype.kind in "fc" and b.dtype.kind in "fc":
            if not np.array_equal(a, b, equal_nan=True):
                return False
        elif u != v:
            return False
    return True


def differences(old: Path, new: Path) -> tuple[list[str], int, int]:
    """Lines on what differs; the number of entities and of temporal rows compared."""
    a, b = _read(old), _read(new)
    lines = [f"entity only in {old.name}: {e}" for e in sorted(set(a) - set(b))]
    lines += [f"entity only in {new.name}: {e}" for e in sorted(set(b) - set(a))]
    rows = 0
    for entity in sorted(set(a) & set(b)):
        if a[entity]["static"] != b[entity]["static"]:
            lines.append(f"{entity}: static components differ")
        ta, ca = _temporal(a[entity])
        tb, cb = _temporal(b[entity])
        rows += len(ta)
        if not np.array_equal(ta, tb):
            lines.append(f"{entity}: stamps differ ({len(ta)} against {len(tb)} rows)")
            continue
        changed = sorted(n for n in set(ca) | set(cb) if not _same(ca.get(n, []), cb.get(n, [])))
        if changed:
            lines.append(f"{entity}: values differ in {', '.join(changed)}")
    return lines, len(set(a) & set(b)), rows


def main() -> None:
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    old, new = Path(sys.argv[1]), Path(sys.argv[2])
    lines, entities, rows = differences(old, new)
    for line in lines:
        print(line)
    verdict = "same data" if not lines else f"{len(lines)} difference(s)"
    print(f"{new}: {verdict} ({entities} entities, {rows} temporal rows compared)")
    sys.exit(1 if lines else 0)


if __name__ == "__main__":
    main()

"""Pieces the benchmark scripts share: comparing results, and mcap_ros2's per-message decode.

Imported by the scripts beside it (each puts this folder on sys.path; benchmarks/ is not a
package and is not installed).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np


def max_rel(a: Any, b: Any) -> float:
    """Largest relative difference of two arrays (NaN equal to NaN; 0 when bitwise equal)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    if same.all():
        return 0.0
    d = np.abs(a - b)[~same]
    scale = np.maximum(np.abs(a), np.abs(b))[~same]
    return float(np.max(d / np.where(scale > 0, scale, 1.0)))


def flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    """Nested dicts and lists as one dict of dotted keys (metrics compared key by key)."""
    if isinstance(d, dict):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(flatten(v, f"{prefix}{k}."))
        return out
    if isinstance(d, list | tuple):
        out = {}
        for i, v in enumerate(d):
            out.update(flatten(v, f"{prefix}{i}."))
        return out
    return {prefix.rstrip("."): d}


def table_differences(new: Mapping[str, Any], old: Mapping[str, Any]) -> list[str]:
    """One line per table column that differs between two name -> DataFrame maps: shape,
    dtype, the largest relative difference of numeric columns, the sign of zeros of float
    columns, any difference of other columns."""
    lines = []
    for name in sorted(set(new) | set(old)):
        a, b = new.get(name), old.get(name)
        if a is None or b is None or list(a.columns) != list(b.columns) or len(a) != len(b):
            lines.append(f"table {name}: shape or columns differ")
            continue
        for c in a.columns:
            x, y = a[c].to_numpy(), b[c].to_numpy()
            if a[c].dtype != b[c].dtype:
                lines.append(f"table {name}.{c}: dtype {a[c].dtype} != {b[c].dtype}")
            if x.dtype.kind in "fiu" and y.dtype.kind in "fiu":
                r = max_rel(x, y)
                if r:
                    lines.append(f"table {name}.{c}: max relative difference {r:.3g}")
                elif x.dtype.kind == "f" and (np.signbit(x) != np.signbit(y)).any():
                    lines.append(f"table {name}.{c}: equal, but zeros differ in sign")
            elif not (x == y).all():
                lines.append(f"table {name}.{c}: values differ")
    return lines


def result_tables(result: Any) -> Mapping[str, Any]:
    """An estimator result's tables: `tables()` of a typed result, or the `tables` dict of a
    baseline commit from before the typed results."""
    tables = result.tables
    return tables() if callable(tables) else tables


def result_metrics(result: Any) -> dict[str, Any]:
    """An estimator result's metrics: `to_metrics()`, or a baseline commit's `metrics` dict."""
    return result.to_metrics() if hasattr(result, "to_metrics") else result.metrics


def result_differences(
    new: Any,
    old: Any,
    *,
    tables: Mapping[str, Any] | None = None,
    tables_old: Mapping[str, Any] | None = None,
) -> list[str]:
    """Every difference between two estimator results (empty: equal bitwise): their tables
    (or `tables` / `tables_old` in their place), metrics and warnings."""
    lines = table_differences(
        result_tables(new) if tables is None else tables,
        result_tables(old) if tables_old is None else tables_old,
    )
    lines += metric_differences(result_metrics(new), result_metrics(old))
    if new.warnings != old.warnings:
        lines.append(f"warnings differ: {new.warnings} vs {old.warnings}")
    return lines


def rss_mb() -> float:
    """This process's resident set size now, MB (Linux /proc)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20


def rss_during(fn: Callable[[], Any], period_s: float = 0.005) -> tuple[float, float, float]:
    """Run `fn`, sampling the RSS every `period_s`: (before, peak, after) in MB; the peak
    counts the RSS after the call too, and `fn`'s result is dropped only after `after`."""
    peak = [0.0]
    done = threading.Event()

    def sample() -> None:
        while not done.is_set():
            peak[0] = max(peak[0], rss_mb())
            time.sleep(period_s)

    before = rss_mb()
    sampler = threading.Thread(target=sample)
    sampler.start()
    kept = fn()
    done.set()
    sampler.join()
    after = rss_mb()
    del kept
    return before, max(peak[0], after), after


def metric_differences(new: dict[str, Any], old: dict[str, Any]) -> list[str]:
    """One line per metric that differs (NaN equal to NaN, floats compared exactly)."""
    lines = []
    fa, fb = flatten(new), flatten(old)
    for k in sorted(set(fa) | set(fb)):
        va, vb = fa.get(k), fb.get(k)
        if isinstance(va, float) and isinstance(vb, float):
            if not (va == vb or (math.isnan(va) and math.isnan(vb))):
                lines.append(f"metric {k}: {va!r} vs {vb!r} (rel {max_rel(va, vb):.3g})")
        elif va != vb:
            lines.append(f"metric {k}: {va!r} vs {vb!r}")
    return lines


def mcap_ros2_decode(log: Path, limit: int) -> tuple[int, float, float]:
    """Decode up to `limit` messages of `log` with mcap_ros2's per-message decoder (the
    issue's yardstick): (messages decoded, wall s, CPU s)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    n = 0
    t0, c0 = time.perf_counter(), time.process_time()
    with open(log, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _ in reader.iter_decoded_messages():
            n += 1
            if n >= limit:
                break
    return n, time.perf_counter() - t0, time.process_time() - c0

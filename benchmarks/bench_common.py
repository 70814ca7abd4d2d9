"""Pieces the benchmark scripts share: comparing results, and mcap_ros2's per-message decode.

Imported by the scripts beside it (each puts this folder on sys.path; benchmarks/ is not a
package and is not installed).
"""

from __future__ import annotations

import math
import time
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

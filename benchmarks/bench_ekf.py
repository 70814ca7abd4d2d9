"""The EKF stage as analyze runs it (`ekf.run` + `ekf.motion_frame`), alone and beside com.

    .venv/bin/python benchmarks/bench_ekf.py --log /tmp/perf/long20.mcap [--against COMMIT]
    .venv/bin/python benchmarks/bench_ekf.py --log LOG --overlap      # ekf in a thread || com
    .venv/bin/python benchmarks/bench_ekf.py --log LOG --memory       # transient peak, retained
    .venv/bin/python benchmarks/bench_ekf.py --log LOG --threads 1    # ekf.run on one thread

Reads the log once as analyze does, then times the stage `--repeat` times (best of, wall and
CPU: `time.process_time`, all threads). With `--against COMMIT` the same process also loads
that commit's EKF modules (those of `OWN` it has: `estimators/ekf*.py`, `metrics.py`,
`base.py`) as private modules (`git show`, their imports of each other rewritten), times the
two alternately (old, new, then new, old, ...: a change in the machine's load hits both),
prints the best of each and the median of the per-round ratios new / old, and checks that
every table column and every metric equal the current code's: bitwise, or the largest
relative difference when not. `--overlap` times `ekf.run` on a worker thread while the main
thread runs `com.run` on the same inputs, against the two run one after the other. `--memory`
samples the process RSS on a thread while the stage runs (peak over the stage's start, and
what is still held after it returns).
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import pandas as pd
from bench_common import (  # this folder is sys.path[0] for a script
    result_differences,
    result_tables,
    rss_during,
)

ROOT = Path(__file__).resolve().parent.parent
# In import order; a commit that lacks one of them (an older layout) loads the others.
OWN = ("base", "metrics", "ekf_compiled", "ekf_options", "ekf_prepare", "ekf_reference", "ekf")


def _inputs(log: Path) -> Any:
    from amr_tool.datasets.mcap import read_log
    from amr_tool.datasets.topics import TopicMap
    from amr_tool.estimators.inputs import UNREAD_FIELDS, canonical_topics, inputs_from_log

    data = read_log(log, list(canonical_topics()), skip_fields=UNREAD_FIELDS)
    return inputs_from_log(data, None, TopicMap())


def _load_commit(commit: str, where: Path) -> ModuleType:
    """That commit's ekf (with its own modules of `OWN`) as private modules."""
    mods: dict[str, ModuleType] = {}
    for name in OWN:
        shown = subprocess.run(
            ["git", "show", f"{commit}:estimators/{name}.py"],
            cwd=ROOT,
            capture_output=True,
            text=True,
        )
        if shown.returncode != 0:
            continue
        text = shown.stdout
        for other in OWN:
            text = text.replace(
                f"from amr_tool.estimators import {other}\n", f"import _old_{other} as {other}\n"
            ).replace(f"from amr_tool.estimators.{other} import", f"from _old_{other} import")
        path = where / f"_old_{name}.py"
        path.write_text(text, encoding="utf-8")
        spec = importlib.util.spec_from_file_location(f"_old_{name}", path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[f"_old_{name}"] = module
        spec.loader.exec_module(module)
        mods[name] = module
    return mods["ekf"]


def _stage(ekf: ModuleType, inputs: Any) -> tuple[Any, pd.DataFrame]:
    result = ekf.run(inputs)  # the default EkfOptions
    return result, ekf.motion_frame(result_tables(result)["smoother"])


def _best(fn: Callable[[], Any], repeat: int) -> tuple[float, float, Any]:
    walls, cpus, out = [], [], None
    for _ in range(repeat):
        out = None
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return min(walls), min(cpus), out


def _alternating(
    old: Callable[[], Any], new: Callable[[], Any], repeat: int
) -> tuple[list[tuple[float, float]], list[tuple[float, float]], Any, Any]:
    """(wall, CPU) of each of `repeat` rounds of old and new, alternating which goes first."""
    times: dict[str, list[tuple[float, float]]] = {"old": [], "new": []}
    outs: dict[str, Any] = {}
    for i in range(repeat):
        order = (("old", old), ("new", new)) if i % 2 == 0 else (("new", new), ("old", old))
        for name, fn in order:
            outs[name] = None
            t0, c0 = time.perf_counter(), time.process_time()
            outs[name] = fn()
            times[name].append((time.perf_counter() - t0, time.process_time() - c0))
    return times["old"], times["new"], outs["old"], outs["new"]


def compare(new: tuple[Any, pd.DataFrame], old: tuple[Any, pd.DataFrame]) -> list[str]:
    """Lines describing every difference (empty: all equal bitwise)."""
    (rn, mn), (ro, mo) = new, old
    return result_differences(
        rn,
        ro,
        tables={**result_tables(rn), "motion": mn},
        tables_old={**result_tables(ro), "motion": mo},
    )


def memory(ekf: ModuleType, inputs: Any) -> dict[str, float]:
    """RSS before the stage, its peak while it runs (10 ms samples), and after it returns."""
    before, peak, after = rss_during(lambda: _stage(ekf, inputs), period_s=0.01)
    return {"before_mb": before, "peak_mb": peak, "after_mb": after}


def overlap(ekf: ModuleType, inputs: Any, repeat: int) -> dict[str, float]:
    """ekf.run on a worker thread while the main thread runs com.run, against serial."""
    from amr_tool.estimators import com

    def serial() -> None:
        _stage(ekf, inputs)
        com.run(inputs)

    def concurrent() -> None:
        box: list[Any] = []
        worker = threading.Thread(target=lambda: box.append(_stage(ekf, inputs)))
        worker.start()
        com.run(inputs)
        worker.join()
        assert box

    w_e, c_e, _ = _best(lambda: _stage(ekf, inputs), repeat)
    w_c, c_c, _ = _best(lambda: com.run(inputs), repeat)
    w_s, c_s, _ = _best(serial, repeat)
    w_p, c_p, _ = _best(concurrent, repeat)
    return {
        "ekf_wall_s": w_e,
        "ekf_cpu_s": c_e,
        "com_wall_s": w_c,
        "com_cpu_s": c_c,
        "serial_wall_s": w_s,
        "serial_cpu_s": c_s,
        "threaded_wall_s": w_p,
        "threaded_cpu_s": c_p,
        "speedup": w_s / w_p,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--log", type=Path, required=True)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--against", help="a git commit whose EKF to time and compare with")
    ap.add_argument("--overlap", action="store_true")
    ap.add_argument("--memory", action="store_true")
    ap.add_argument("--threads", type=int, help="ekf.run's threads (default: its own)")
    args = ap.parse_args()

    from amr_tool.estimators import ekf

    if args.threads is not None:
        ekf.run.__kwdefaults__["threads"] = args.threads

    t0 = time.perf_counter()
    inputs = _inputs(args.log)
    print(f"read {args.log} in {time.perf_counter() - t0:.1f} s")
    _stage(ekf, inputs)  # warm-up: numba cache loads, first calls
    if args.memory:
        print("memory (MB):", {k: round(v) for k, v in memory(ekf, inputs).items()})
    if args.overlap:
        res = overlap(ekf, inputs, args.repeat)
        print("overlap:", {k: round(v, 3) for k, v in res.items()})
    if args.against:
        with tempfile.TemporaryDirectory() as tmp:
            sys.path.insert(0, tmp)
            old = _load_commit(args.against, Path(tmp))
            if args.threads is not None:
                old.run.__kwdefaults__["threads"] = args.threads
            _stage(old, inputs)
            t_old, t_new, out_old, out_new = _alternating(
                lambda: _stage(old, inputs), lambda: _stage(ekf, inputs), args.repeat
            )
            for label, t in ((args.against, t_old), ("current", t_new)):
                w, c = min(w for w, _ in t), min(c for _, c in t)
                print(f"{label}: {w:.3f} s wall, {c:.3f} s CPU (best of {args.repeat})")
            ratio_w = statistics.median(n[0] / o[0] for o, n in zip(t_old, t_new, strict=True))
            ratio_c = statistics.median(n[1] / o[1] for o, n in zip(t_old, t_new, strict=True))
            print(
                f"current / {args.against}, median of rounds: {ratio_w:.3f} wall, {ratio_c:.3f} CPU"
            )
            diffs = compare(out_new, out_old)
            print("\n".join(diffs) if diffs else "tables and metrics: bitwise equal")
            if args.memory:
                print("memory, old (MB):", {k: round(v) for k, v in memory(old, inputs).items()})
    elif not args.overlap:
        w, c, _ = _best(lambda: _stage(ekf, inputs), args.repeat)
        print(f"current: {w:.3f} s wall, {c:.3f} s CPU (best of {args.repeat})")


if __name__ == "__main__":
    main()

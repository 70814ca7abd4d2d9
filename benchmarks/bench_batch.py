"""Batch analysis on dask.distributed: speed-up with 1 and 2 workers, scheduling overhead.

Run: .venv/bin/python benchmarks/bench_batch.py [--logs 8] [--duration 30]

Writes N synthetic logs (datasets/synthetic.py), then in one run measures
- serial: the batch's own per-log task (`analyze_task`: analysis, run summary, metadata,
  input fingerprint) on each log in this process, after one warm-up analysis,
- batch with 1 and with 2 local worker processes: cluster start-up, the warm-up of every
  worker (one analysis each: imports, numba cache loads, first calls; a real batch pays it
  once per worker), and the time from the first submit to the last result, warm,
- the scheduling overhead per task: 400 near-empty tasks on the 2-worker cluster, and the
  resume path (every log already complete) per log.
Ratios are reported against the serial time of the same logs, measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from amr_tool.cli.memory import return_freed_memory_promptly
from amr_tool.datasets.robot import thesis_robot
from amr_tool.datasets.synthetic import SyntheticConfig, write_synthetic_log
from amr_tool.estimators.analysis import AnalysisConfig, analyze_to_directory
from amr_tool.estimators.batch import Cluster, ClusterSpec, analyze_task, output_names

CONFIG = AnalysisConfig.from_options(only="ekf,com,dissipative,caster")


def _noop(i: int) -> dict[str, int]:
    return {"i": i}


def _warm(log: str, out: str) -> float:
    """One analysis in a worker: its imports, numba cache loads and first calls."""
    t0 = time.perf_counter()
    return_freed_memory_promptly()
    analyze_to_directory(Path(log), Path(f"{out}/{os.getpid()}"), CONFIG)
    return time.perf_counter() - t0


def _batch(logs: list[Path], out: Path, workers: int, resume: bool) -> dict[str, float]:
    t0 = time.perf_counter()
    spec = ClusterSpec(workers=workers, process_setup=return_freed_memory_promptly)
    with Cluster(spec) as cluster:
        t_warm = time.perf_counter()
        warm = cluster.client.run(_warm, str(logs[0]), str(out.parent / f"warm{workers}"))
        warm_s = time.perf_counter() - t_warm
        started = time.perf_counter()
        calls = [
            (str(log), str(out / name), CONFIG, None, resume)
            for log, name in zip(logs, output_names(logs), strict=True)
        ]
        rows = list(cluster.map_unordered(analyze_task, calls))
        run_s = time.perf_counter() - started
        cpu_s = sum(r["cpu_s"] for r in rows)
        assert all(r["status"] in ("ok", "skipped_complete") for r in rows), rows
        noop_s = None
        if workers == 2 and not resume:
            t1 = time.perf_counter()
            list(cluster.map_unordered(_noop, [(i,) for i in range(400)]))
            noop_s = (time.perf_counter() - t1) / 400
    return {
        "startup_s": t_warm - t0,
        "worker_warmup_s": warm_s,
        "worker_first_analysis_s": max(warm.values()),
        "run_s": run_s,
        "task_cpu_s": cpu_s,
        "cores_used": cpu_s / run_s,
        "total_s": time.perf_counter() - t0,
        **({"noop_per_task_s": noop_s} if noop_s is not None else {}),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=int, default=8)
    parser.add_argument("--duration", type=float, default=30.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-batch-") as tmp:
        root = Path(tmp)
        logs = []
        for i in range(args.logs):
            path = root / "logs" / f"log{i:02d}.mcap"
            path.parent.mkdir(exist_ok=True)
            cfg = SyntheticConfig(duration_s=args.duration, seed=i, profile="figure_eight")
            write_synthetic_log(path, thesis_robot(), cfg)
            logs.append(path)
        return_freed_memory_promptly()  # as the batch command's workers
        analyze_to_directory(logs[0], root / "warmup", CONFIG)
        # Serial: the very task a worker runs (analysis, run summary, metadata, fingerprint).
        load_before = os.getloadavg()
        t0, c0 = time.perf_counter(), time.process_time()
        for log in logs:
            row = analyze_task(str(log), str(root / "serial" / log.stem), CONFIG, None, False)
            assert row["status"] == "ok", row
        serial_s = time.perf_counter() - t0
        serial_cpu_s = time.process_time() - c0
        one = _batch(logs, root / "w1", 1, resume=False)
        two = _batch(logs, root / "w2", 2, resume=False)
        resumed = _batch(logs, root / "w2", 2, resume=True)
        report = {
            "logs": args.logs,
            "log_duration_s": args.duration,
            "serial_s": serial_s,
            "serial_per_log_s": serial_s / args.logs,
            "serial_cpu_s": serial_cpu_s,
            "load_average_1min_before_after": [load_before[0], os.getloadavg()[0]],
            "cpu_count": os.cpu_count(),
            "workers_1": one,
            "workers_2": two,
            "speedup_1_worker_vs_serial": serial_s / one["run_s"],
            "speedup_2_workers_vs_serial": serial_s / two["run_s"],
            "speedup_2_vs_1_workers": one["run_s"] / two["run_s"],
            "speedup_2_workers_incl_startup_and_warmup": serial_s / two["total_s"],
            "scheduling_overhead_per_task_s": two["noop_per_task_s"],
            "scheduling_overhead_vs_analysis": two["noop_per_task_s"] / (serial_s / args.logs),
            "resume_per_complete_log_s": resumed["run_s"] / args.logs,
        }
        print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()

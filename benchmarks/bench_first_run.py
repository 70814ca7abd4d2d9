"""The first `amr-tool analyze` of the demo log with an empty numba cache against a warm one.

    .venv/bin/python benchmarks/bench_first_run.py [--log LOG] [--repeat 3] [--kernels]

Each run is a fresh `python -m amr_tool.cli.main analyze LOG -o DIR --rrd FILE` process,
timed whole (what a user waits for). A cold run gets a new, empty `NUMBA_CACHE_DIR`; the warm
runs reuse the directory the cold run filled. The script prints the medians of `--repeat`
cold and warm runs and their ratio (issue 18's target: cold <= 2x warm).

A third kind of run is the first analyze after `amr-tool precompile` (what `make demo` and
`make test` run after installing) into another empty cache: what a user meets after an install.

`--kernels` also times, in one more cold child, every kernel's first compile (numba's
`Dispatcher.compile`, nested compiles counted in their caller) and prints the list, largest
first: where a first run's compile time goes.

The log is the demo's (`make demo`: the circle, 20 s, 20 kg at (0.4, 0.2) m, seed 1), made
once into --logs when missing.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DEMO = ["--scenario", "circle", "--duration", "20", "--payload-kg", "20"]
DEMO += ["--payload-at", "0.4,0.2", "--seed", "1"]

# Run in a child with --kernels: analyze in process with every compile timed.
_KERNEL_TIMER = """
import collections, sys, time
import numba.core.dispatcher as d
import threading
spent, cpu, depth = collections.Counter(), collections.Counter(), threading.local()
orig = d.Dispatcher.compile
def compile(self, sig):
    t0, c0 = time.perf_counter(), time.thread_time()
    depth.n = getattr(depth, "n", 0) + 1
    try:
        return orig(self, sig)
    finally:
        depth.n -= 1
        if depth.n == 0:
            f = self.py_func
            spent[f"{f.__module__}.{f.__qualname__}"] += time.perf_counter() - t0
            cpu[f"{f.__module__}.{f.__qualname__}"] += time.thread_time() - c0
d.Dispatcher.compile = compile
from amr_tool.cli.main import cli
try:
    cli.main(sys.argv[1:], standalone_mode=False)
finally:
    for name, s in spent.most_common():
        print(f"KERNEL {s:8.2f} {cpu[name]:8.2f} {name}", file=sys.stderr)
"""


def _analyze(
    log: Path,
    cache: Path,
    *,
    kernels: bool = False,
    precompile: bool = False,
    package: Path | None = None,
) -> tuple[float, float, str]:
    """One analyze (or, with precompile, `amr-tool precompile`) process with
    NUMBA_CACHE_DIR=cache, importing amr_tool from `package` when given: (wall s, CPU s,
    its stderr)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    if package is not None:
        env["PYTHONPATH"] = str(package)
    with tempfile.TemporaryDirectory() as out:
        args = ["analyze", str(log), "-o", f"{out}/analysis", "--rrd", f"{out}/demo.rrd"]
        if precompile:
            args = ["precompile"]
        cmd = (
            [sys.executable, "-c", _KERNEL_TIMER, *args]
            if kernels
            else [sys.executable, "-m", "amr_tool.cli.main", *args]
        )
        t0, r0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
        wall, r1 = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime
    if proc.returncode != 0:
        sys.exit(f"analyze failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return wall, cpu, proc.stderr


def _demo_log(logs: Path) -> Path:
    path = logs / "demo_circle_payload.mcap"
    if not path.exists():
        logs.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-m", "amr_tool.cli.main", "simulate", *DEMO, "-o", str(path)]
        subprocess.run(cmd, check=True, capture_output=True)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--log", type=Path, help="the log to analyze (default: the demo log)")
    parser.add_argument("--logs", type=Path, default=Path(tempfile.gettempdir()) / "amr_bench")
    parser.add_argument("--repeat", type=int, default=3, help="cold and warm runs each")
    parser.add_argument("--kernels", action="store_true", help="time each kernel's compile")
    parser.add_argument("--no-precompile", action="store_true", help="skip the precompile runs")
    parser.add_argument(
        "--baseline",
        type=Path,
        metavar="DIR",
        help="a directory holding another revision's amr_tool package (e.g. `git archive REV` "
        "extracted into DIR/amr_tool): its cold and warm runs alternate with this tree's",
    )
    args = parser.parse_args()
    log = args.log or _demo_log(args.logs)
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; log {log}")
    runs: dict[str, list[tuple[float, float, str]]] = {
        "cold": [],
        "warm": [],
        "precompile": [],
        "installed": [],
        "baseline cold": [],
        "baseline warm": [],
    }
    for _ in range(args.repeat):  # the kinds alternate: all see the same machine
        with tempfile.TemporaryDirectory() as cache:
            runs["cold"].append(_analyze(log, Path(cache)))
            runs["warm"].append(_analyze(log, Path(cache)))
        if not args.no_precompile:
            with tempfile.TemporaryDirectory() as cache:
                runs["precompile"].append(_analyze(log, Path(cache), precompile=True))
                runs["installed"].append(_analyze(log, Path(cache)))
        if args.baseline is not None:
            with tempfile.TemporaryDirectory() as cache:
                base = args.baseline.resolve()
                runs["baseline cold"].append(_analyze(log, Path(cache), package=base))
                runs["baseline warm"].append(_analyze(log, Path(cache), package=base))
    what = {
        "cold": "empty NUMBA_CACHE_DIR",
        "warm": "the cache the cold run filled",
        "precompile": "`amr-tool precompile` into an empty cache",
        "installed": "the first analyze after that precompile",
        "baseline cold": "--baseline, empty cache",
        "baseline warm": "--baseline, its filled cache",
    }
    runs = {name: rs for name, rs in runs.items() if rs}
    med = {}
    for name, rs in runs.items():
        med[name] = [statistics.median(r[i] for r in rs) for i in (0, 1)]
        walls = ", ".join(f"{r[0]:.2f}" for r in rs)
        cpus = ", ".join(f"{r[1]:.2f}" for r in rs)
        print(f"{name} ({what[name]}): wall {walls} s; CPU {cpus} s")
    (cw, cc), (ww, wc) = med["cold"], med["warm"]
    print(
        f"medians: cold {cw:.2f} s wall / {cc:.2f} s CPU, warm {ww:.2f} s / {wc:.2f} s: "
        f"cold / warm = {cw / ww:.2f} wall, {cc / wc:.2f} CPU (target <= 2)"
    )
    if "installed" in med:
        iw, ic = med["installed"]
        print(f"first analyze after precompile / warm = {iw / ww:.2f} wall, {ic / wc:.2f} CPU")
    if "baseline cold" in med:
        (bw, bc), (bww, bwc) = med["baseline cold"], med["baseline warm"]
        print(
            f"baseline: cold / warm = {bw / bww:.2f} wall, {bc / bwc:.2f} CPU; this tree's "
            f"cold / baseline's cold = {cw / bw:.2f} wall, {cc / bc:.2f} CPU"
        )
    if args.kernels:
        with tempfile.TemporaryDirectory() as cache:
            wall, _, err = _analyze(log, Path(cache), kernels=True)
        lines = err.splitlines()
        rows = [line.split(maxsplit=3)[1:] for line in lines if line.startswith("KERNEL")]
        print(f"first compile of each kernel (one more cold run, {wall:.2f} s wall):")
        print("  wall_s  cpu_s  kernel (cpu: the compiling thread's CPU time)")
        for seconds, cpu_s, name in rows:
            print(f"  {float(seconds):6.2f} {float(cpu_s):6.2f}  {name}")
        total, total_cpu = sum(float(r[0]) for r in rows), sum(float(r[1]) for r in rows)
        print(f"  {total:6.2f} {total_cpu:6.2f}  in all")


if __name__ == "__main__":
    main()

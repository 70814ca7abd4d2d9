"""`analyze LOG -o DIR --rrd FILE` on 5, 20 and 60 minute logs: wall time, real-time factor,
peak memory, linearity, and the ratio to mcap_ros2's per-message decode of the same file.

    .venv/bin/python benchmarks/bench_analyze.py [--minutes 5 20 60] [--logs DIR]
    .venv/bin/python benchmarks/bench_analyze.py --minutes 60 --profile 30   # top 30 functions
    .venv/bin/python benchmarks/bench_analyze.py --minutes 60 --against REV  # ratio to REV

Each run is a fresh child process (this script with --child) that runs the analyze command
itself, in process, exactly as the CLI does (`cli.analyze.analyze.main`, all estimators and the
rerun export), then reports its wall and CPU time and its peak RSS (ru_maxrss, taken before
the decode below). The same child then decodes the same file with mcap_ros2's per-message
decoder (`DecoderFactory` + `make_reader(...).iter_decoded_messages()`), up to
--decode-limit messages; for longer logs the decode time is extrapolated by message count
(the decoder's cost per message is constant; the printout says so).

The logs come from benchmarks/make_long_log.py (made once into --logs, then reused). A first
run with an empty numba cache (NUMBA_CACHE_DIR in a temporary directory) reports the compile
time separately; the timed runs then use the project's warm cache. Targets (issue 9): 60-min
analyze <= 18 s, >= 10x the mcap_ros2 decode, peak RSS <= 1.5 GB, per-minute cost at 60 min
close to that at 5 min.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _child(log: Path, out: Path, decode_limit: int, profile: int) -> None:
    """Analyze LOG into OUT (+ OUT/recording.rrd), then the mcap_ros2 decode; JSON on stdout."""
    import contextlib
    import io

    t_import = time.perf_counter()
    from amr_tool.cli.analyze import analyze

    import_s = time.perf_counter() - t_import
    argv = [str(log), "-o", str(out / "analysis"), "--rrd", str(out / "recording.rrd")]
    buffer = io.StringIO()
    profiler = None
    if profile:
        import cProfile

        profiler = cProfile.Profile()
    t0, cpu0 = time.perf_counter(), time.process_time()
    with contextlib.redirect_stdout(buffer), contextlib.redirect_stderr(buffer):
        if profiler is not None:
            profiler.enable()
        analyze.main(argv, prog_name="amr-tool analyze", standalone_mode=False)
        if profiler is not None:
            profiler.disable()
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    report = json.loads((out / "analysis" / "metrics.json").read_text())
    result = {
        "import_s": import_s,
        "analyze_wall_s": wall,
        "analyze_cpu_s": cpu,
        "peak_rss_mb": peak_mb,
        "timing_s": report["timing_s"],
        "skipped": report["skipped"],
        "console": buffer.getvalue(),
    }
    if profiler is not None:
        import pstats

        stream = io.StringIO()
        stats = pstats.Stats(profiler, stream=stream)
        stats.sort_stats("tottime").print_stats(profile)
        stats.sort_stats("cumulative").print_stats(profile)
        result["profile"] = stream.getvalue()
    if decode_limit:
        from bench_common import mcap_ros2_decode  # this folder is sys.path[0] for a script

        n, result["decode_s"], result["decode_cpu_s"] = mcap_ros2_decode(log, decode_limit)
        result["decoded"] = n
    print(json.dumps(result))


def _run_child(
    log: Path, decode_limit: int, profile: int = 0, env: dict[str, str] | None = None
) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--child", str(log), tmp]
        cmd += ["--decode-limit", str(decode_limit), "--profile", str(profile)]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            sys.exit(f"child failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
        result = json.loads(proc.stdout.strip().splitlines()[-1])
        result["process_wall_s"] = wall
        rrd = Path(tmp) / "recording.rrd"
        result["rrd_mb"] = rrd.stat().st_size / 1e6 if rrd.exists() else 0.0
        return result


def _ensure_log(logs: Path, minutes: float) -> tuple[Path, int]:
    sys.path.insert(0, str(HERE))
    from make_long_log import write_long_log

    from amr_tool.datasets.mcap import scan_log
    from amr_tool.datasets.robot import thesis_robot
    from amr_tool.datasets.synthetic import SyntheticConfig

    path = logs / f"long_{minutes:g}min.mcap"
    if not path.exists():
        t0 = time.perf_counter()
        config = SyntheticConfig(duration_s=minutes * 60.0, seed=0, speed_mps=0.8)
        write_long_log(path, thesis_robot(), config)
        print(f"made {path.name} in {time.perf_counter() - t0:.1f} s")
    return path, sum(t.message_count for t in scan_log(path).topics)


def _against(rev: str, log: Path, repeat: int) -> None:
    """This tree's analyze against revision REV's on one log, the runs alternating, so both
    see the same machine; prints the best wall and CPU time of each and their ratio."""
    root = HERE.parent
    with tempfile.TemporaryDirectory() as tmp:
        tree, pkg = Path(tmp) / "tree", Path(tmp) / "pkg"
        subprocess.run(
            ["git", "-C", str(root), "worktree", "add", "--detach", str(tree), rev],
            check=True,
            capture_output=True,
        )
        try:
            pkg.mkdir()
            (pkg / "amr_tool").symlink_to(tree)  # REV imported as amr_tool ahead of this tree
            envs = {"this tree": None, rev: {**os.environ, "PYTHONPATH": str(pkg)}}
            for env in envs.values():  # warm-up: numba caches of both trees filled
                _run_child(log, 0, env=env)
            runs: dict[str, list[dict]] = {name: [] for name in envs}
            for _ in range(repeat):
                for name, env in envs.items():
                    runs[name].append(_run_child(log, 0, env=env))
        finally:
            subprocess.run(
                ["git", "-C", str(root), "worktree", "remove", "--force", str(tree)], check=False
            )
    best = {name: min(r, key=lambda x: x["analyze_wall_s"]) for name, r in runs.items()}
    for name, r in best.items():
        walls = ", ".join(f"{x['analyze_wall_s']:.2f}" for x in runs[name])
        print(
            f"{name:>12}: best wall {r['analyze_wall_s']:.2f} s (runs {walls}), CPU "
            f"{r['analyze_cpu_s']:.2f} s, peak {r['peak_rss_mb']:.0f} MB"
        )
    new, old = best["this tree"], best[rev]
    print(
        f"ratio this tree / {rev}: wall {new['analyze_wall_s'] / old['analyze_wall_s']:.3f}, "
        f"CPU {new['analyze_cpu_s'] / old['analyze_cpu_s']:.3f} (below 1: this tree is faster)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, nargs="+", default=[5.0, 20.0, 60.0])
    parser.add_argument("--logs", type=Path, default=Path(tempfile.gettempdir()) / "amr_bench")
    parser.add_argument("--decode-limit", type=int, default=600_000)
    parser.add_argument("--repeat", type=int, default=1, help="runs per log; the best is kept")
    parser.add_argument("--profile", type=int, default=0, help="print the top N functions")
    parser.add_argument("--no-cold", action="store_true", help="skip the empty-cache run")
    parser.add_argument(
        "--against",
        metavar="REV",
        help="time this tree against git revision REV instead: runs alternate between the two "
        "(best of --repeat each, after a warm-up of each), on the longest of --minutes",
    )
    parser.add_argument("--child", nargs=2, type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        _child(args.child[0], args.child[1], args.decode_limit, args.profile)
        return
    if args.against:
        args.logs.mkdir(parents=True, exist_ok=True)
        _against(args.against, _ensure_log(args.logs, max(args.minutes))[0], max(args.repeat, 3))
        return

    args.logs.mkdir(parents=True, exist_ok=True)
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
    logs = {m: _ensure_log(args.logs, m) for m in args.minutes}
    if not args.no_cold:
        shortest = min(args.minutes)
        with tempfile.TemporaryDirectory() as cache:
            env = {**os.environ, "NUMBA_CACHE_DIR": cache}
            cold = _run_child(logs[shortest][0], 0, env=env)
            warm = _run_child(logs[shortest][0], 0, env=env)
        print(
            f"first run, empty numba cache ({shortest:g} min): {cold['analyze_wall_s']:.1f} s; "
            f"second run, cache filled: {warm['analyze_wall_s']:.1f} s; compile "
            f"~{cold['analyze_wall_s'] - warm['analyze_wall_s']:.1f} s"
        )
    rows = []
    for minutes in args.minutes:
        path, n_msgs = logs[minutes]
        runs = [_run_child(path, args.decode_limit, args.profile) for _ in range(args.repeat)]
        best = min(runs, key=lambda r: r["analyze_wall_s"])
        scale = n_msgs / best["decoded"]
        best["decode_full_cpu_s"] = best["decode_cpu_s"] * scale
        rows.append((minutes, n_msgs, best, best["decode_s"] * scale))
        if args.profile:
            print(best["profile"])
        if best["skipped"]:
            print(f"{minutes:g} min: skipped {best['skipped']}")
        stages = ", ".join(
            f"{k} {v:.2f}" for k, v in best["timing_s"].items() if k != "total" and v >= 0.05
        )
        print(f"{minutes:g} min stages (s): {stages}")

    print()
    print(
        "Wall time is what the targets name; CPU time (process_time of the child) is the same "
        "work without the\nwaiting a busy machine adds. RTF = log duration / analyze time."
    )
    print(
        f"{'log':>7} {'messages':>10} {'wall_s':>7} {'cpu_s':>7} {'RTF':>5} {'RTF_cpu':>7} "
        f"{'peak_MB':>8} {'decode_s':>9} {'dec_cpu_s':>9} {'x_wall':>6} {'x_cpu':>6} rrd_MB"
    )
    base_wall = rows[0][2]["analyze_wall_s"] / rows[0][0]
    base_cpu = rows[0][2]["analyze_cpu_s"] / rows[0][0]
    for minutes, n_msgs, r, decode_s in rows:
        wall, cpu = r["analyze_wall_s"], r["analyze_cpu_s"]
        extrapolated = "*" if r["decoded"] < n_msgs else " "
        print(
            f"{minutes:5g}min {n_msgs:>10,} {wall:7.2f} {cpu:7.2f} {minutes * 60 / wall:5.0f} "
            f"{minutes * 60 / cpu:7.0f} {r['peak_rss_mb']:8.0f} {decode_s:8.1f}{extrapolated} "
            f"{r['decode_full_cpu_s']:8.1f}{extrapolated} {decode_s / wall:6.1f} "
            f"{r['decode_full_cpu_s'] / cpu:6.1f} {r['rrd_mb']:.0f}"
        )
    for minutes, _, r, _ in rows[1:]:
        print(
            f"linearity: per-minute cost at {minutes:g} min / at {rows[0][0]:g} min = "
            f"{r['analyze_wall_s'] / minutes / base_wall:.2f} (wall), "
            f"{r['analyze_cpu_s'] / minutes / base_cpu:.2f} (CPU)"
        )
    print(
        "* decode extrapolated from the first "
        f"{min(r['decoded'] for *_, r, _ in rows):,} messages by message count"
    )
    longest = rows[-1]
    lr = longest[2]
    print(
        f"targets at {longest[0]:g} min: wall {lr['analyze_wall_s']:.1f} s, CPU "
        f"{lr['analyze_cpu_s']:.1f} s (<= 18), {longest[3] / lr['analyze_wall_s']:.1f}x the "
        f"decode in wall time, {lr['decode_full_cpu_s'] / lr['analyze_cpu_s']:.1f}x in CPU time "
        f"(>= 10), peak {lr['peak_rss_mb']:.0f} MB (<= 1536)"
    )


if __name__ == "__main__":
    main()

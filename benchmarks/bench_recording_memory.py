"""The recording's memory: `analyze LOG --rrd FILE` on a 20- and a 60-minute log, each in a
fresh child process, with and without --rrd.

    .venv/bin/python benchmarks/bench_recording_memory.py [--minutes 20 60] [--logs DIR]

Each child runs the analyze command in process (`cli.analyze.analyze.main`, as the CLI does)
while a thread samples its resident set (/proc/self/status VmRSS) every 20 ms. It reports:

- the whole run's peak RSS (`ru_maxrss`), with and without --rrd;
- the recording's own share: from the moment the export starts (`RecordingBuilder.build`,
  after the last estimator) to its end, the highest RSS minus the RSS at its start. That is
  what building and writing the .rrd adds on top of what the analysis holds anyway; the
  target (issue 18) is that it does not grow with the log's length (within 10 % from 20 to
  60 minutes).

The whole run's peak grows with the log in any case (the log's topics and the EKF's tables
are held whole), so the with/without difference and the export's own rise are what say
whether the recording's memory grows. The logs come from benchmarks/make_long_log.py, made
once into --logs. CPU times are reported beside the wall times: the host is shared.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _rss_mb() -> float:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS"):
                return int(line.split()[1]) / 1024
    return 0.0


def _child(log: Path, out: Path, rrd: bool) -> None:
    """Analyze LOG into OUT (with OUT/recording.rrd when `rrd`); JSON on stdout."""
    import contextlib
    import io

    from amr_tool.cli.analyze import analyze
    from amr_tool.datasets import rerun_recording
    from amr_tool.estimators.analysis import recording

    state = {"peak": 0.0, "stage": None, "start": 0.0, "stage_peak": 0.0, "stop": False}

    def sample() -> None:
        while not state["stop"]:
            rss = _rss_mb()
            state["peak"] = max(state["peak"], rss)
            if state["stage"] == "export":
                state["stage_peak"] = max(state["stage_peak"], rss)
            time.sleep(0.02)

    def mark(fn):  # type: ignore[no-untyped-def]
        def wrapped(*args, **kwargs):  # type: ignore[no-untyped-def]
            if state["stage"] is None:
                state["start"] = state["stage_peak"] = _rss_mb()
                state["stage"] = "export"
            return fn(*args, **kwargs)

        return wrapped

    recording.RecordingBuilder.build = mark(recording.RecordingBuilder.build)  # type: ignore[method-assign]
    rerun_recording.write_recording = mark(rerun_recording.write_recording)
    threading.Thread(target=sample, daemon=True).start()
    argv = [str(log), "-o", str(out / "analysis")]
    if rrd:
        argv += ["--rrd", str(out / "recording.rrd")]
    buffer = io.StringIO()
    t0, cpu0 = time.perf_counter(), time.process_time()
    with contextlib.redirect_stdout(buffer), contextlib.redirect_stderr(buffer):
        analyze.main(argv, prog_name="amr-tool analyze", standalone_mode=False)
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    state["stop"] = True
    report = json.loads((out / "analysis" / "metrics.json").read_text())
    print(
        json.dumps(
            {
                "wall_s": wall,
                "cpu_s": cpu,
                "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                "export_start_mb": state["start"],
                "export_rise_mb": state["stage_peak"] - state["start"] if rrd else 0.0,
                "export_s": report["timing_s"].get("rerun_export", 0.0),
            }
        )
    )


def _run_child(log: Path, rrd: bool, pkg: Path | None = None) -> dict:
    """One child; `pkg`: a directory whose `amr_tool` is imported instead (another tree)."""
    env = None if pkg is None else {**os.environ, "PYTHONPATH": str(pkg)}
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--child", str(log), tmp]
        cmd += ["--rrd"] if rrd else []
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False, env=env)
        if proc.returncode != 0:
            sys.exit(f"child failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
        result = json.loads(proc.stdout.strip().splitlines()[-1])
        rrd_file = Path(tmp) / "recording.rrd"
        result["rrd_mb"] = rrd_file.stat().st_size / 1e6 if rrd_file.exists() else 0.0
        return result


def _ensure_log(logs: Path, minutes: float) -> Path:
    sys.path.insert(0, str(HERE))
    from make_long_log import write_long_log

    from amr_tool.datasets.robot import thesis_robot
    from amr_tool.datasets.synthetic import SyntheticConfig

    path = logs / f"long_{minutes:g}min.mcap"
    if not path.exists():
        logs.mkdir(parents=True, exist_ok=True)
        config = SyntheticConfig(duration_s=minutes * 60.0, seed=0, speed_mps=0.8)
        write_long_log(path, thesis_robot(), config)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, nargs="+", default=[20.0, 60.0])
    parser.add_argument("--logs", type=Path, default=Path(tempfile.gettempdir()) / "amr_bench")
    parser.add_argument("--no-plain", action="store_true", help="skip the runs without --rrd")
    parser.add_argument(
        "--against",
        type=Path,
        help="a directory holding another tree as amr_tool/ (e.g. `git archive REV` extracted "
        "and symlinked): its runs follow this tree's in the same run, on the same logs",
    )
    parser.add_argument("--child", nargs=2, type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--rrd", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        _child(*args.child, rrd=args.rrd)
        return
    trees: dict[str, Path | None] = {"this tree": None}
    if args.against is not None:
        trees[f"against {args.against}"] = args.against
    for name, pkg in trees.items():
        print(f"== {name}", flush=True)
        _report(args, pkg)


def _report(args: argparse.Namespace, pkg: Path | None) -> None:
    rows = []
    for minutes in args.minutes:
        log = _ensure_log(args.logs, minutes)
        with_rrd = _run_child(log, rrd=True, pkg=pkg)
        plain = None if args.no_plain else _run_child(log, rrd=False, pkg=pkg)
        rows.append((minutes, with_rrd, plain))
        extra = ""
        if plain is not None:
            extra = (
                f", without --rrd peak {plain['peak_rss_mb']:.0f} MB "
                f"(--rrd adds {with_rrd['peak_rss_mb'] - plain['peak_rss_mb']:+.0f} MB)"
            )
        print(
            f"{minutes:g} min: peak {with_rrd['peak_rss_mb']:.0f} MB, export rise "
            f"{with_rrd['export_rise_mb']:.0f} MB (from {with_rrd['export_start_mb']:.0f} MB) in "
            f"{with_rrd['export_s']:.2f} s, .rrd {with_rrd['rrd_mb']:.0f} MB, "
            f"analyze {with_rrd['wall_s']:.1f} s wall / {with_rrd['cpu_s']:.1f} s CPU{extra}",
            flush=True,
        )
    if len(rows) >= 2:
        (m0, a, _), (m1, b, _) = rows[0], rows[-1]
        rise0, rise1 = a["export_rise_mb"], b["export_rise_mb"]
        ratio = rise1 / rise0 if rise0 > 0 else float("nan")
        print(
            f"export rise {m1:g} min / {m0:g} min: {ratio:.2f} (flat within 10 %: "
            f"{'yes' if abs(ratio - 1) <= 0.10 else 'no'})"
        )


if __name__ == "__main__":
    main()

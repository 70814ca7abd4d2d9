"""`read_log` as analyze calls it (its topics and skip_fields): wall and CPU time, peak
memory, and the ratio to mcap_ros2's per-message decode of the same file.

    .venv/bin/python benchmarks/bench_read.py [LOG ...] [--repeat 3] [--against REV]

For each log (default /tmp/perf/long20.mcap):
- time: one child process reads the log --repeat times (best kept) with this tree's reader
  and, with --against REV, alternately with the reader of git revision REV (its
  datasets/mcap_log.py loaded as a separate module), so both are measured under the same
  machine load. Wall (perf_counter) and CPU (process_time: all threads) are reported.
- memory: a fresh child per reader reads the log once after a warm-up read of a small
  reference log (compiled kernels loaded): RSS before, peak (ru_maxrss) and after the read,
  and the decoded arrays' size. "over" = peak - before - decoded.
- decode: mcap_ros2's DecoderFactory over `make_reader(...).iter_decoded_messages()` for
  the first --decode-limit messages, extrapolated by message count (its cost per message
  is constant), against the best read time of this tree's reader.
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
from typing import Any

from bench_common import mcap_ros2_decode, rss_mb  # this folder is sys.path[0] for a script

ROOT = Path(__file__).resolve().parent.parent
WARM_LOG = ROOT / "datasets" / "reference" / "reverse.mcap"


def _reader(rev: str | None) -> Any:
    """read_log of this tree, or of git revision `rev` loaded as its own module."""
    if rev is None:
        from amr_tool.datasets.mcap_log import read_log

        return read_log
    import importlib.util

    source = subprocess.run(
        ["git", "-C", str(ROOT), "show", f"{rev}:datasets/mcap_log.py"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    path = Path(tempfile.mkdtemp()) / f"mcap_log_{rev.replace('/', '_')}.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location(path.stem, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[path.stem] = module
    spec.loader.exec_module(module)
    return module.read_log


def _analyze_read(read_log: Any, log: Path) -> Any:
    from amr_tool.estimators.inputs import UNREAD_FIELDS, canonical_topics

    return read_log(log, list(canonical_topics()), skip_fields=UNREAD_FIELDS)


def _child_time(log: Path, rev: str | None, repeat: int, decode_limit: int) -> dict[str, Any]:
    readers = {"tree": _reader(None)}
    if rev is not None:
        readers[rev] = _reader(rev)
    for read_log in readers.values():  # compile / load kernels outside the timing
        _analyze_read(read_log, WARM_LOG)
    runs: dict[str, list[tuple[float, float]]] = {name: [] for name in readers}
    n_messages = 0
    for _ in range(repeat):
        for name, read_log in readers.items():
            t0, c0 = time.perf_counter(), time.process_time()
            data = _analyze_read(read_log, log)
            runs[name].append((time.perf_counter() - t0, time.process_time() - c0))
            n_messages = sum(len(t) for t in data.topics.values())
            del data
    result: dict[str, Any] = {
        "runs": runs,
        "best": {k: [min(w for w, _ in v), min(c for _, c in v)] for k, v in runs.items()},
        "read_messages": n_messages,
    }
    if decode_limit:
        from amr_tool.datasets.mcap_log import scan_log

        n, wall, cpu = mcap_ros2_decode(log, decode_limit)
        total = sum(t.message_count for t in scan_log(log).topics)
        result["decode"] = {"decoded": n, "total": total, "wall_s": wall * total / n}
        result["decode"]["cpu_s"] = cpu * total / n
    return result


def _child_memory(log: Path, rev: str | None) -> dict[str, Any]:
    read_log = _reader(rev)
    _analyze_read(read_log, WARM_LOG)
    before = rss_mb()
    t0, c0 = time.perf_counter(), time.process_time()
    data = _analyze_read(read_log, log)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    after = rss_mb()
    decoded = (
        sum(
            t.log_time_ns.nbytes + t.stamp_ns.nbytes + sum(v.nbytes for v in t.columns.values())
            for t in data.topics.values()
        )
        / 2**20
    )
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "before_mb": before,
        "peak_mb": peak,
        "after_mb": after,
        "decoded_mb": decoded,
    }


def _run(args: list[str]) -> dict[str, Any]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", *args]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False, cwd=ROOT)
    if proc.returncode != 0:
        sys.exit(f"child failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("logs", type=Path, nargs="*", default=[Path("/tmp/perf/long20.mcap")])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--against", help="git revision whose reader to compare with")
    parser.add_argument("--decode-limit", type=int, default=300_000)
    parser.add_argument("--no-memory", action="store_true")
    parser.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        mode, log, rev = args.child[0], Path(args.child[1]), args.child[2] or None
        if mode == "time":
            out = _child_time(log, rev, args.repeat, args.decode_limit)
        else:
            out = _child_memory(log, rev)
        print(json.dumps(out))
        return

    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
    for log in args.logs:
        timing = _run(
            [
                "time",
                str(log),
                args.against or "",
                "--repeat",
                str(args.repeat),
                "--decode-limit",
                str(args.decode_limit),
            ]
        )
        print(f"\n{log} ({timing['read_messages']:,} messages read by analyze's call)")
        for name, (wall, cpu) in timing["best"].items():
            print(f"  {name:>12}: best of {args.repeat}: wall {wall:6.2f} s, CPU {cpu:6.2f} s")
        if args.against:
            (w1, c1), (w0, c0) = timing["best"]["tree"], timing["best"][args.against]
            print(f"  {'speed-up':>12}: wall {w0 / w1:5.2f}x, CPU {c0 / c1:5.2f}x")
        if "decode" in timing:
            d = timing["decode"]
            w1, c1 = timing["best"]["tree"]
            print(
                f"  mcap_ros2 per-message decode: {d['wall_s']:.1f} s wall, {d['cpu_s']:.1f} s "
                f"CPU (first {d['decoded']:,} of {d['total']:,} messages, extrapolated): "
                f"{d['wall_s'] / w1:.0f}x wall, {d['cpu_s'] / c1:.0f}x CPU"
            )
        if args.no_memory:
            continue
        for rev in [None, args.against] if args.against else [None]:
            m = _run(["memory", str(log), rev or ""])
            over = m["peak_mb"] - m["before_mb"] - m["decoded_mb"]
            print(
                f"  {rev or 'tree':>12}: RSS before {m['before_mb']:.0f} MB, peak "
                f"{m['peak_mb']:.0f}, after {m['after_mb']:.0f}; decoded {m['decoded_mb']:.0f} "
                f"MB; peak over before + decoded {over:.0f} MB "
                f"(wall {m['wall_s']:.2f} s, CPU {m['cpu_s']:.2f} s)"
            )


if __name__ == "__main__":
    main()

"""Long fuzz campaign: byte mutations of the seed logs through the reader, in parallel.

    .venv/bin/python tests/fuzz/campaign.py --cases 100000 --workers 2 --out out/fuzz

Each case applies 1-4 random mutations (tests/fuzz/mutate.py) to a seed log and checks that
`read_log`, `scan_log` and the `info` report return or raise `AmrToolError`. Any other
exception, a case running longer than --case-timeout-s, or a worker exceeding --memory-mb
(RLIMIT_AS) is a finding: the mutant is saved to OUT/findings/ with its traceback, and the
campaign goes on. Prints a summary (cases, rate, findings by kind) and writes OUT/summary.json.
Not collected by pytest (tests/fuzz/conftest.py).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing as mp
import os
import resource
import signal
import sys
import tempfile
import time
import traceback
import warnings
from collections import Counter
from pathlib import Path
from types import FrameType, ModuleType
from typing import Any

HERE = Path(__file__).resolve().parent


def _mutate() -> ModuleType:
    import importlib.util

    name = "amr_fuzz_mutate"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, HERE / "mutate.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


class _CaseTimeout(Exception):
    pass


def _alarm(signum: int, frame: FrameType | None) -> None:
    raise _CaseTimeout


def _worker(args: tuple[int, int, int, str, float, int]) -> dict[str, Any]:
    """Run `count` cases with generator seed `seed`; returns counts and findings."""
    import numpy as np

    worker_id, seed, count, out_dir, case_timeout_s, memory_mb = args
    if memory_mb > 0:
        limit = memory_mb * 1024 * 1024
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    warnings.simplefilter("error")  # a RuntimeWarning (overflow, invalid value) is a finding
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    signal.signal(signal.SIGALRM, _alarm)
    mutate = _mutate()
    from amr_tool.errors import AmrToolError

    work = Path(tempfile.mkdtemp(prefix=f"amr-fuzz-{worker_id}-"))
    seeds = mutate.seed_logs(work / "seeds")
    names = sorted(seeds)
    rng = np.random.default_rng(seed)
    findings: list[dict[str, Any]] = []
    kinds: Counter[str] = Counter()
    tool_errors = 0
    path = work / "mutant.mcap"
    for _ in range(count):
        name = names[int(rng.integers(len(names)))]
        other = names[int(rng.integers(len(names)))]
        ops = mutate.random_ops(rng)
        data = mutate.apply(seeds[name], ops, seeds[other])
        signal.setitimer(signal.ITIMER_REAL, case_timeout_s)
        try:
            try:
                mutate.check_mutant(path, data)()
            finally:
                signal.setitimer(signal.ITIMER_REAL, 0)
        except AmrToolError:  # check_mutant catches these; counted for completeness
            tool_errors += 1
        except BaseException as exc:  # every other escape is the finding
            if isinstance(exc, KeyboardInterrupt):
                raise
            kind = "hang" if isinstance(exc, _CaseTimeout) else type(exc).__name__
            where = traceback.extract_tb(exc.__traceback__)
            site = next(
                (
                    f"{Path(f.filename).name}:{f.lineno}"
                    for f in reversed(where)
                    if "amr" in f.filename
                ),
                "?",
            )
            key = f"{kind} at {site}"
            kinds[key] += 1
            if kinds[key] <= 3:
                digest = hashlib.sha256(data).hexdigest()[:16]
                target = Path(out_dir) / "findings" / f"{digest}.mcap"
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(data)
                target.with_suffix(".txt").write_text(
                    f"seed {name}, other {other}, ops {ops}\n" + traceback.format_exc()
                )
                findings.append({"key": key, "file": str(target), "seed": name, "ops": ops})
    return {"cases": count, "tool_errors": tool_errors, "kinds": dict(kinds), "findings": findings}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=100_000)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--batch", type=int, default=2_000, help="cases per task")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("out/fuzz"))
    parser.add_argument("--case-timeout-s", type=float, default=10.0)
    parser.add_argument("--memory-mb", type=int, default=2048)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    tasks = []
    left, i = args.cases, 0
    while left > 0:
        n = min(args.batch, left)
        tasks.append(
            (i, args.seed * 1_000_003 + i, n, str(args.out), args.case_timeout_s, args.memory_mb)
        )
        left -= n
        i += 1
    started = time.perf_counter()
    total, kinds, findings = 0, Counter(), []
    with mp.get_context("spawn").Pool(args.workers) as pool:
        for result in pool.imap_unordered(_worker, tasks):
            total += result["cases"]
            kinds.update(result["kinds"])
            findings += result["findings"]
            rate = total / (time.perf_counter() - started)
            print(
                f"{total:>7} cases, {sum(kinds.values())} findings, {rate:.0f} cases/s", flush=True
            )
    elapsed = time.perf_counter() - started
    summary = {
        "cases": total,
        "elapsed_s": elapsed,
        "cases_per_s": total / elapsed,
        "findings_by_kind": dict(kinds),
        "examples": findings,
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps({k: v for k, v in summary.items() if k != "examples"}, indent=2))
    return 1 if kinds else 0


if __name__ == "__main__":
    sys.exit(main())

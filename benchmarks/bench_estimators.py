"""The com, dissipative and caster estimators as analyze runs them, against an earlier commit.

    .venv/bin/python benchmarks/bench_estimators.py /tmp/perf/long20.mcap [--baseline COMMIT]
    .venv/bin/python benchmarks/bench_estimators.py LOG --motion-cache /tmp/me/long20.pkl

The log is read and the EKF run once (as analyze does, estimators/analysis: `read_log` with
`UNREAD_FIELDS`, `inputs_from_log`, `ekf.motion_frame(ekf.run(inputs)...)`);
`--motion-cache` keeps (inputs, motion) in a pickle for the next run. Then, for the working
tree's modules and for the baseline commit's (`git show COMMIT:estimators/<name>.py` loaded as
private modules, so both run in this one process on the same inputs), each estimator is called
as analyze calls it (`com.run(inputs)`, `dissipative.run(..., com_result=...)`,
`caster.run(...)`): best of --repeat wall and CPU (process) time, interleaved old/new, then
one more call with the RSS sampled every 5 ms (peak above the RSS before the call, and what
the call's result keeps). Finally every table column and metric of the two versions is
compared: bitwise, else the largest relative difference is printed.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import pickle
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

from bench_common import result_differences, rss_during  # this folder is sys.path[0] for a script

ROOT = Path(__file__).resolve().parents[1]
# in import order: each may import the ones before it (a commit lacks the later splits' modules)
OWN = ("base", "caster_models", "caster_thesis", "caster", "com_windows", "com", "dissipative")
_PACKAGE_IMPORT = re.compile(r"^from amr_tool\.estimators import (.+)$", re.MULTILINE)


def _inputs_and_motion(log: Path, cache: Path | None) -> tuple[Any, Any]:
    if cache is not None and cache.exists():
        with cache.open("rb") as f:
            return pickle.load(f)  # our own cache file
    from amr_tool.datasets.mcap import read_log
    from amr_tool.datasets.topics import TopicMap
    from amr_tool.estimators import ekf
    from amr_tool.estimators.inputs import UNREAD_FIELDS, canonical_topics, inputs_from_log

    data = read_log(log, list(canonical_topics()), skip_fields=UNREAD_FIELDS)
    inputs = inputs_from_log(data, None, TopicMap())
    motion = ekf.motion_frame(ekf.run(inputs).tables()["smoother"])
    if cache is not None:
        with cache.open("wb") as f:
            pickle.dump((inputs, motion), f, protocol=5)
    return inputs, motion


def _privately(text: str, loaded: set[str]) -> str:
    """A module's text importing the `loaded` estimator modules as their `_old_` copies."""
    for name in loaded:
        text = text.replace(f"from amr_tool.estimators.{name} import", f"from _old_{name} import")

    def split(match: re.Match[str]) -> str:
        names = [n.strip() for n in match.group(1).split(",")]
        return "\n".join(
            f"import _old_{n} as {n}" if n in loaded else f"from amr_tool.estimators import {n}"
            for n in names
        )

    return _PACKAGE_IMPORT.sub(split, text)


def _load_commit(commit: str, where: Path) -> dict[str, ModuleType]:
    """That commit's caster, com and dissipative modules (and the results they return, base)
    as private modules importing each other."""
    mods: dict[str, ModuleType] = {}
    for name in OWN:
        shown = subprocess.run(
            ["git", "show", f"{commit}:estimators/{name}.py"],
            cwd=ROOT,
            check=False,
            capture_output=True,
            text=True,
        )
        if shown.returncode != 0:
            continue  # not a module at that commit
        text = _privately(shown.stdout, set(mods))
        path = where / f"_old_{name}.py"
        path.write_text(text, encoding="utf-8")
        spec = importlib.util.spec_from_file_location(f"_old_{name}", path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[f"_old_{name}"] = module
        spec.loader.exec_module(module)
        mods[name] = module
    return mods


def _calls(mods: dict[str, ModuleType], inputs: Any, motion: Any) -> dict[str, Callable[[], Any]]:
    from amr_tool.estimators.base import Motion

    # the motion as a `Motion` since the typed results; a baseline before them takes the frame
    given = Motion.from_frame(motion) if hasattr(mods["caster"], "CasterResult") else motion
    com_result = mods["com"].run(inputs)
    return {
        "com": lambda: mods["com"].run(inputs),
        "dissipative": lambda: mods["dissipative"].run(inputs, motion=given, com_result=com_result),
        "caster": lambda: mods["caster"].run(inputs, motion=given),
    }


def _timed(fn: Callable[[], Any]) -> tuple[float, float]:
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    del out
    return wall, cpu


def _memory(fn: Callable[[], Any]) -> tuple[float, float]:
    """(peak RSS above the RSS before the call, RSS the returned result keeps), MB."""
    before, peak, after = rss_during(fn)
    return peak - before, after - before


def compare(new: Any, old: Any) -> list[str]:
    """Lines describing every difference between two results (empty: all equal bitwise)."""
    return result_differences(new, old)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("log", type=Path)
    parser.add_argument("--baseline", default="c8a52d2", help="commit to compare with")
    parser.add_argument("--motion-cache", type=Path, default=None)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--only", default=",".join(("com", "dissipative", "caster")))
    args = parser.parse_args()

    from amr_tool.estimators import caster, com, dissipative

    inputs, motion = _inputs_and_motion(args.log, args.motion_cache)
    with tempfile.TemporaryDirectory() as tmp:
        old_mods = _load_commit(args.baseline, Path(tmp))
        new_mods = {"caster": caster, "com": com, "dissipative": dissipative}
        versions = {
            "old": _calls(old_mods, inputs, motion),
            "new": _calls(new_mods, inputs, motion),
        }
        if "caster" in args.only:
            for calls in versions.values():
                calls["caster"]()  # numba compile or cache load, outside the timings
        print(f"{args.log.name}: {len(motion)} motion samples; baseline {args.baseline}")
        for name in args.only.split(","):
            best: dict[str, list[float]] = {"old": [math.inf] * 2, "new": [math.inf] * 2}
            for _ in range(args.repeat):
                for version, calls in versions.items():
                    wall, cpu = _timed(calls[name])
                    best[version] = [min(best[version][0], wall), min(best[version][1], cpu)]
            mem = {v: _memory(calls[name]) for v, calls in versions.items()}
            for version in ("old", "new"):
                wall, cpu = best[version]
                peak, kept = mem[version]
                print(
                    f"  {name:12s} {version}: wall {wall:6.3f} s  cpu {cpu:6.3f} s  "
                    f"rss peak +{peak:6.0f} MB, kept +{kept:5.0f} MB"
                )
            print(f"  {name:12s} cpu old/new {best['old'][1] / best['new'][1]:.2f}x")
            diffs = compare(versions["new"][name](), versions["old"][name]())
            print("    results: " + ("bitwise equal" if not diffs else "; ".join(diffs)))


if __name__ == "__main__":
    main()

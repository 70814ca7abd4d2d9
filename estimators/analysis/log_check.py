"""Logs checked against their expectation files: `amr-tool check`'s use case.

Each log is scanned for its topic rates and, when a check needs a metric, analyzed as
`amr-tool analyze` does (`analyze_to_directory`, into a temporary directory) with its run
summary; then every check of its expectation file is evaluated (`estimators.checks`). A log
that cannot be read, or is damaged, becomes an error outcome: a gate must not pass on the
readable part of a log.
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from amr_tool.errors import AmrToolError, UsageError
from amr_tool.estimators.checks import (
    Expectations,
    LogOutcome,
    check_context,
    evaluate,
    junit_xml,
    needs_analysis,
    parse_expectations,
)

EXPECT_SUFFIX = ".expect.toml"


class LogDamaged(AmrToolError):
    """A damaged log, which its checks would judge by the readable part only."""

    def __init__(self, log: Path, damage: str) -> None:
        super().__init__(
            f"Log {log} is damaged ({damage}); its checks would judge only the readable part. "
            "Re-record or repair the log."
        )


def expectation_pairs(target: Path, expect: Path | None) -> list[tuple[Path, Path]]:
    """(log, expectation file) for the log `target` or every *.mcap in the directory `target`;
    the file is `expect`, else each log's X.expect.toml beside X.mcap."""
    if target.is_dir():
        logs = sorted(target.glob("*.mcap"))
        if not logs:
            raise UsageError(f"Directory {target} holds no *.mcap logs; give a log or a directory.")
    else:
        logs = [target]
    pairs = []
    for log in logs:
        beside = log.with_name(log.stem + EXPECT_SUFFIX)
        chosen = expect if expect is not None else beside
        if not chosen.is_file():
            raise UsageError(
                f"No expectations for {log}: {beside} does not exist. Write one (docs/CHECKS.md) "
                "or give --expect FILE.toml for every log."
            )
        pairs.append((log, chosen))
    return pairs


def check_log(log: Path, expectations: Expectations, work_dir: Path) -> LogOutcome:
    """Check one log, analyzing it into `work_dir` if a check needs a metric; a log that
    cannot be read or analyzed becomes an error outcome."""
    from amr_tool.datasets.mcap import scan_log
    from amr_tool.estimators.analysis import AnalysisConfig, analyze_to_directory, log_run_summary

    started = time.perf_counter()
    try:
        scan = scan_log(log)
        if scan.damaged:
            raise LogDamaged(log, "; ".join(scan.warnings))
        rates = {t.topic: t.rate_hz for t in scan.topics}
        context: dict[str, object] = {}
        if needs_analysis(expectations):
            analysis = analyze_to_directory(log, work_dir, AnalysisConfig())
            if analysis.damage is not None:
                raise LogDamaged(log, analysis.damage)
            context = check_context(analysis.report(), log_run_summary(log))
    except AmrToolError as exc:
        return LogOutcome(log=str(log), error=exc.message, time_s=time.perf_counter() - started)
    return LogOutcome(
        log=str(log),
        outcomes=tuple(evaluate(expectations, context, rates)),
        time_s=time.perf_counter() - started,
    )


def check_logs(
    pairs: Sequence[tuple[Path, Path]], *, on_log: Callable[[Path], None] | None = None
) -> list[LogOutcome]:
    """Every (log, expectation file) pair checked in turn, each expectation file parsed once
    (before any log is checked); `on_log` is called before each log."""
    parsed: dict[Path, Expectations] = {}
    for _, path in pairs:
        if path not in parsed:
            parsed[path] = parse_expectations(path.read_text(encoding="utf-8"), str(path))
    results = []
    with tempfile.TemporaryDirectory(prefix="amr-check-") as tmp:
        for i, (log, path) in enumerate(pairs):
            if on_log is not None:
                on_log(log)
            results.append(check_log(log, parsed[path], Path(tmp) / f"{i}_{log.stem}"))
    return results


def write_junit(path: Path, results: Sequence[LogOutcome]) -> None:
    """The outcomes as JUnit XML in `path`, written atomically (a CI reader never sees half)."""
    text = junit_xml(results)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)

"""`amr-tool check LOG|DIR --expect FILE.toml`: regression checks on logs, for CI.

Each log is analyzed as `amr-tool analyze` does (`analyze_to_directory`, into a temporary
directory), its run summary and topic rates are computed, and every check of its expectation
file is evaluated (`estimators.checks`). Output: a table, optionally JUnit XML and GitHub
Actions annotations.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import click

from amr_tool.errors import AmrToolError, ExitCode, UsageError
from amr_tool.estimators.checks import (
    Expectations,
    LogOutcome,
    check_context,
    evaluate,
    github_annotations,
    junit_xml,
    needs_analysis,
    parse_expectations,
    table_text,
)

EXPECT_SUFFIX = ".expect.toml"


def _pairs(target: Path, expect: Path | None) -> list[tuple[Path, Path]]:
    """(log, expectation file) for LOG or every *.mcap in DIR."""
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


def _write_atomic(path: Path, text: str) -> None:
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


def check_log(log: Path, expectations: Expectations, work_dir: Path) -> LogOutcome:
    """Check one log; a log that cannot be read or analyzed becomes an error outcome."""
    from amr_tool.datasets.mcap_log import scan_log
    from amr_tool.estimators.analysis import AnalysisConfig, analyze_to_directory, log_run_summary

    started = time.perf_counter()
    try:
        scan = scan_log(log)
        # A gate must not pass on the readable part of a damaged log: it cannot be checked.
        if scan.damaged:
            raise _Damaged(log, "; ".join(scan.warnings))
        rates = {t.topic: t.rate_hz for t in scan.topics}
        context: dict[str, object] = {}
        if needs_analysis(expectations):
            analysis = analyze_to_directory(log, work_dir, AnalysisConfig())
            if analysis.damage is not None:
                raise _Damaged(log, analysis.damage)
            context = check_context(analysis.report(), log_run_summary(log))
    except AmrToolError as exc:
        return LogOutcome(log=str(log), error=exc.message, time_s=time.perf_counter() - started)
    return LogOutcome(
        log=str(log),
        outcomes=tuple(evaluate(expectations, context, rates)),
        time_s=time.perf_counter() - started,
    )


@click.command("check")
@click.argument("target", type=click.Path(exists=True, path_type=Path))
@click.option(
    "--expect",
    "expect",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="Expectation file for every log [default: each LOG's X.expect.toml beside X.mcap].",
)
@click.option(
    "--junit",
    "junit",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Also write the results as JUnit XML to this file (written atomically).",
)
@click.option(
    "--github",
    is_flag=True,
    help="Print GitHub Actions ::error annotations (on by default when GITHUB_ACTIONS=true).",
)
def check(target: Path, expect: Path | None, junit: Path | None, github: bool) -> None:
    """Check LOG (or every *.mcap in DIR) against an expectation file.

    The expectation file is TOML, a list of [[check]] tables (docs/CHECKS.md), e.g.

    \b
        [[check]]
        metric = "run.tracking.rmse_m"     # a path in metrics.json / the run summary
        max = 0.05
        [[check]]
        metric = "com.com_m[0]"
        value = 0.09
        tolerance = 0.01
        [[check]]
        kind = "rate"
        topic = "/imu/data"
        expected_hz = 200
        tolerance_rel = 0.02

    Exit 0 when every check passes, 1 when one fails, 4 when a log cannot be checked
    (unreadable, or damaged: a gate does not pass on part of a log).
    """
    from amr_tool.cli.memory import return_freed_memory_promptly

    return_freed_memory_promptly()
    pairs = _pairs(target, expect)
    parsed: dict[Path, Expectations] = {}
    for _, path in pairs:
        if path not in parsed:
            parsed[path] = parse_expectations(path.read_text(encoding="utf-8"), str(path))
    results = []
    with tempfile.TemporaryDirectory(prefix="amr-check-") as tmp:
        for i, (log, path) in enumerate(pairs):
            click.echo(f"check: {log} ...", err=True)
            results.append(check_log(log, parsed[path], Path(tmp) / f"{i}_{log.stem}"))
    click.echo(table_text(results))
    if junit is not None:
        _write_atomic(junit, junit_xml(results))
        click.echo(f"wrote {junit}", err=True)
    if github or os.environ.get("GITHUB_ACTIONS") == "true":
        for line in github_annotations(results):
            click.echo(line)
    errors = [r for r in results if r.error]
    if errors:
        raise _LogsNotChecked(len(errors), len(results))
    if any(not r.passed for r in results):
        sys.exit(int(ExitCode.CHECK_FAILED))


class _Damaged(AmrToolError):
    def __init__(self, log: Path, damage: str) -> None:
        super().__init__(
            f"Log {log} is damaged ({damage}); its checks would judge only the readable part. "
            "Re-record or repair the log."
        )


class _LogsNotChecked(AmrToolError):
    exit_code = ExitCode.BAD_INPUT

    def __init__(self, errors: int, total: int) -> None:
        super().__init__(
            f"{errors} of {total} log(s) could not be read or analyzed (see the table above); "
            "fix or replace them, then run check again."
        )

"""`amr-tool check LOG|DIR --expect FILE.toml`: regression checks on logs, for CI.

DIR is a directory of logs, or a bag directory (with metadata.yaml) checked as one log.

The checking is `estimators.analysis.log_check`'s; this prints its table and, optionally,
writes JUnit XML and prints GitHub Actions annotations.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import click

from amr_tool.cli.options import expect_option
from amr_tool.errors import AmrToolError, ExitCode, UsageError


@click.command("check")
@click.argument("target", type=click.Path(exists=True, path_type=Path))
@expect_option("Expectation file for every log [default: each LOG's X.expect.toml beside X.mcap].")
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
    from amr_tool.datasets.mcap import is_bag_directory
    from amr_tool.estimators.analysis.log_check import check_logs, expectation_pairs, write_junit
    from amr_tool.estimators.checks import github_annotations, table_text

    return_freed_memory_promptly()
    if is_bag_directory(target):
        pairs = _bag_pair(target, expect)
    else:
        pairs = expectation_pairs(target, expect)
    results = check_logs(pairs, on_log=lambda log: click.echo(f"check: {log} ...", err=True))
    click.echo(table_text(results))
    if junit is not None:
        write_junit(junit, results)
        click.echo(f"wrote {junit}", err=True)
    if github or os.environ.get("GITHUB_ACTIONS") == "true":
        for line in github_annotations(results):
            click.echo(line)
    errors = [r for r in results if r.error]
    if errors:
        raise _LogsNotChecked(len(errors), len(results))
    if any(not r.passed for r in results):
        sys.exit(int(ExitCode.CHECK_FAILED))


class _LogsNotChecked(AmrToolError):
    exit_code = ExitCode.BAD_INPUT

    def __init__(self, errors: int, total: int) -> None:
        super().__init__(
            f"{errors} of {total} log(s) could not be read or analyzed (see the table above); "
            "fix or replace them, then run check again."
        )


def _bag_pair(bag: Path, expect: Path | None) -> list[tuple[Path, Path]]:
    """A bag directory (metadata.yaml beside split .mcap files) is one log; its expectation
    file is `expect`, else BAG.expect.toml beside the directory."""
    from amr_tool.estimators.analysis.log_check import EXPECT_SUFFIX

    chosen = expect if expect is not None else bag.with_name(bag.name + EXPECT_SUFFIX)
    if not chosen.is_file():
        raise UsageError(
            f"No expectations for the bag {bag}: {chosen} does not exist. Write one "
            "(docs/CHECKS.md) or give --expect FILE.toml."
        )
    return [(bag, chosen)]

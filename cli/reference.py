"""The reference logs in datasets/reference/: regenerate them from the manifest, show changes.

Run as ``python -m amr_tool.cli.reference regenerate [--check] [NAME ...]`` (`make reference`).
It is not an `amr-tool` subcommand: it is a maintainer's tool, and it needs the simulator.

For each manifest entry it simulates the run (`sim.reference_logs`), decodes the new and the
stored log and prints the differences in decoded content (never bytes: the MCAP header names
the writer library's version), analyzes the new log and prints the differences against the
stored ``NAME.expected.json`` (`estimators.reference_results`), then (without --check) replaces
the log, NAME.expected.json and NAME.expect.toml.
"""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

from amr_tool.errors import UsageError


def regenerate(names: list[str], *, check_only: bool, echo: Callable[[str], Any] = print) -> int:
    """Regenerate the named runs (all when empty); returns how many differ from the stored."""
    from amr_tool.estimators.reference_results import (
        decoded_differences,
        expect_toml,
        expected_results,
        results_differences,
    )
    from amr_tool.sim.reference_logs import (
        MANIFEST,
        MAX_LOG_BYTES,
        MAX_TOTAL_BYTES,
        REFERENCE_DIR,
        load_manifest,
        log_path,
        simulate_run,
    )

    runs = load_manifest()
    unknown = [n for n in names if n not in runs]
    if unknown:
        raise UsageError(f"Not in {MANIFEST}: {', '.join(unknown)}; known: {', '.join(runs)}.")
    changed = 0
    with tempfile.TemporaryDirectory(prefix="amr-reference-") as tmp:
        for name in names or list(runs):
            run = runs[name]
            new_log = Path(tmp) / f"{name}.mcap"
            summary = simulate_run(run, new_log)
            size = new_log.stat().st_size
            echo(
                f"{name}: {run.scenario} {run.duration_s} s, {size / 1e6:.2f} MB, "
                f"simulated in {summary.wall_s:.1f} s"
            )
            if size > MAX_LOG_BYTES:
                echo(f"  ! {size} bytes is over the {MAX_LOG_BYTES} limit: shorten the run")
            stored = log_path(name)
            log_diff = decoded_differences(stored, new_log) if stored.exists() else ["  (new)"]
            echo("  decoded content: " + ("identical" if not log_diff else "differs"))
            for line in log_diff:
                echo(line)
            expected = expected_results(new_log, Path(tmp) / f"{name}_analysis")
            expected_path = REFERENCE_DIR / f"{name}.expected.json"
            if expected_path.exists():
                old = json.loads(expected_path.read_text(encoding="utf-8"))
                res_diff = results_differences(old, expected)
            else:
                res_diff = ["  (new)"]
            echo("  analysis results: " + ("identical" if not res_diff else "differ"))
            for line in res_diff:
                echo(line)
            changed += bool(log_diff or res_diff)
            if not check_only:
                shutil.copyfile(new_log, stored)
                expected_path.write_text(
                    json.dumps(expected, indent=2, sort_keys=True) + "\n", encoding="utf-8"
                )
                (REFERENCE_DIR / f"{name}.expect.toml").write_text(
                    expect_toml(name, expected, run.description), encoding="utf-8"
                )
    total = sum(log_path(n).stat().st_size for n in runs if log_path(n).exists())
    echo(f"reference logs: {total / 1e6:.2f} MB in all (limit {MAX_TOTAL_BYTES / 1e6:.0f} MB)")
    return changed


@click.group()
def reference() -> None:
    """Maintain the reference logs in datasets/reference/."""


@reference.command("regenerate")
@click.argument("names", nargs=-1)
@click.option(
    "--check",
    "check_only",
    is_flag=True,
    help="Only show the differences; keep the stored files; exit 1 if any differ.",
)
def regenerate_command(names: tuple[str, ...], check_only: bool) -> None:
    """Re-simulate NAMES (default: every manifest entry) and show what changed."""
    changed = regenerate(list(names), check_only=check_only, echo=click.echo)
    if check_only and changed:
        sys.exit(1)


if __name__ == "__main__":
    reference()

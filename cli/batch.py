"""`amr-tool batch analyze|simulate`: fleets of logs and parameter sweeps on dask.distributed.

The click layer only: parsing, progress and the closing summary. The work is in
`estimators.batch` and, for sweeps, `sim.sweep` (see docs/SCALING.md).
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from amr_tool.cli.options import (
    cluster_options,
    ekf_option_option,
    expect_option,
    only_option,
    output_dir_option,
    reference_options,
    robot_option,
    topics_option,
    urdf_option,
)
from amr_tool.errors import AmrToolError, ExitCode

if TYPE_CHECKING:
    from amr_tool.estimators.batch import ClusterSpec


def _cluster(scheduler: str | None, workers: int | None) -> ClusterSpec:
    """The cluster; its workers return freed memory promptly, as `analyze` does."""
    from amr_tool.cli.memory import return_freed_memory_promptly
    from amr_tool.estimators.batch import ClusterSpec

    return ClusterSpec(
        scheduler=scheduler, workers=workers, process_setup=return_freed_memory_promptly
    )


def _echo_row(row: dict[str, Any]) -> None:
    name = row.get("run_id") or row.get("log")
    status = row.get("status")
    text = f"batch: {name}: {status} ({row.get('wall_s', 0.0):.1f} s)"
    if row.get("error"):
        text += f": {row['error']}"
    click.echo(text, err=True)


def _closing(table: Any, path: Path) -> None:
    """Summarise the table; exit as `analyze`/`check` would for the worst row (README.md):
    4 if a log could not be analyzed, else 3 if one was damaged, else 1 if a check failed."""
    counts = table["status"].value_counts().to_dict()
    parts = ", ".join(f"{n} {status}" for status, n in sorted(counts.items()))
    click.echo(f"{len(table)} rows ({parts}); wrote {path}")
    if counts.get("error"):
        raise _RowsFailed(ExitCode.BAD_INPUT, counts["error"], len(table), "could not be done")
    if counts.get("damaged"):
        raise _RowsFailed(ExitCode.DAMAGED_INPUT, counts["damaged"], len(table), "were damaged")
    failed = table["checks_failed"].fillna(0).sum() if "checks_failed" in table else 0
    if failed:
        click.echo(f"{int(failed)} check(s) failed (column checks_failed)", err=True)
        sys.exit(int(ExitCode.CHECK_FAILED))


class _RowsFailed(AmrToolError):
    def __init__(self, code: ExitCode, n: int, total: int, what: str) -> None:
        self.exit_code = code
        super().__init__(
            f"{n} of {total} row(s) {what} (status and error columns of the table, and the lines "
            "above); the other rows' results are written. Fix or replace those inputs and run "
            "again: rows already complete are skipped."
        )


@click.group("batch")
def batch() -> None:
    """Analyze many logs, or run parameter sweeps, in parallel on dask.distributed.

    Needs the batch extra (pip install amr-tool[batch]). The scheduler and the workers must
    see the logs and the output directory at the same paths (shared storage).
    """


@batch.command("analyze")
@click.argument("logs", metavar="DIR_OR_GLOB")
@output_dir_option(
    "out",
    "Output directory: one analysis directory per log and fleet.parquet.",
    default=Path("batch_out"),
)
@expect_option("Expectation file for every log [default: X.expect.toml beside X.mcap, if any].")
@robot_option("Robot description TOML for every log (as `analyze --robot`).")
@urdf_option("URDF for every log (as `analyze --urdf`).")
@topics_option("Topic map TOML for every log (as `analyze --topics`).")
@only_option("Estimators to run (as `analyze --only`).")
@ekf_option_option("As `analyze`.")
@reference_options
@cluster_options
def batch_analyze(
    logs: str,
    out: Path,
    expect: Path | None,
    robot_file: Path | None,
    urdf_file: Path | None,
    topics_file: Path | None,
    only: str | None,
    ekf_option: tuple[str, ...],
    reference_topic: str | None,
    reference_time_offset_s: float | None,
    align: str | None,
    scheduler: str | None,
    workers: int | None,
    no_resume: bool,
) -> None:
    """Analyze every log of DIR_OR_GLOB (a directory, searched recursively, or a quoted glob).

    Each log gets OUT/<name>/ with exactly what `amr-tool analyze` writes, plus batch.json
    (the input's size, mtime and SHA-256 and its fleet row). OUT/fleet.parquet has one row per
    log: duration, distance, tracking and estimation errors, centre of mass, payload,
    rolling-resistance coefficients, check results, status and error. A log that fails is
    reported and the batch goes on. Logs whose outputs are complete are skipped. Exit 4 if a
    log could not be analyzed, else 3 if one was damaged, else 1 if a check failed, else 0.
    """
    from amr_tool.estimators.analysis import AnalysisConfig
    from amr_tool.estimators.batch import FLEET_NAME, discover_logs, run_analyze_batch

    found = discover_logs(logs)
    click.echo(f"batch: {len(found)} logs", err=True)
    config = AnalysisConfig.from_options(
        robot_file=robot_file,
        topics_file=topics_file,
        only=only,
        ekf_options=ekf_option,
        reference_topic=reference_topic,
        reference_time_offset_s=reference_time_offset_s,
        align=align,
        urdf_file=urdf_file,
    )
    table = run_analyze_batch(
        found,
        out,
        config,
        _cluster(scheduler, workers),
        expect=expect,
        resume=not no_resume,
        on_row=_echo_row,
    )
    _closing(table, out / FLEET_NAME)


@batch.command("simulate")
@click.option(
    "--sweep",
    "sweep_file",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    required=True,
    help="Sweep TOML: [sweep] scenario/duration/mode and [axes] (docs/SCALING.md).",
)
@output_dir_option(
    "out",
    "Output directory: runs/ (logs and analyses), sweep.parquet, sweep_tracking.png.",
    default=Path("sweep_out"),
)
@cluster_options
def batch_simulate(
    sweep_file: Path, out: Path, scheduler: str | None, workers: int | None, no_resume: bool
) -> None:
    """Simulate every run of a sweep (grid or random sample) and analyze each log.

    Axes: seed, controller (ff/noff), payload.mass_kg, payload.x_m, payload.y_m,
    controller.<gain> (e.g. controller.k4), robot.<table>.<key> (e.g.
    robot.caster_contact.rolling_resistance). OUT/sweep.parquet holds one row per run (its axis
    values as sweep.<axis> columns, then the fleet columns); OUT/sweep_tracking.png plots the
    tracking RMSE against the payload offset for FF and no-FF.
    """
    from amr_tool.estimators.analysis import AnalysisConfig
    from amr_tool.estimators.batch import SWEEP_TABLE, run_sweep
    from amr_tool.sim.sweep import SWEEP_PLOT, parse_sweep, plot_sweep, simulate_run

    sweep = parse_sweep(sweep_file.read_text(encoding="utf-8"), str(sweep_file))
    click.echo(f"batch: {len(sweep.runs)} runs of {sweep.scenario}", err=True)
    table = run_sweep(
        sweep.runs,
        out,
        AnalysisConfig(),
        _cluster(scheduler, workers),
        make_log=functools.partial(simulate_run, sweep),
        resume=not no_resume,
        on_row=_echo_row,
    )
    plot_sweep(table, out / SWEEP_PLOT)
    _closing(table, out / SWEEP_TABLE)

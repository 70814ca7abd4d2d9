"""`amr-tool experiment thesis|casters`: the thesis's experiments, each writing report.md,
PNG figures, tables and rerun recordings into its output directory."""

from __future__ import annotations

import time
from pathlib import Path

import click

from amr_tool.cli.options import gains_option, output_dir_option, parse_gains, seed_option
from amr_tool.errors import UsageError


def _progress(message: str) -> None:
    click.echo(f"experiment: {message}", err=True)


@click.group("experiment")
def experiment() -> None:
    """Reproduce the thesis's experiments (section 5.2 tracking, section 3.3.3 casters)."""


@experiment.command("thesis")
@output_dir_option("output_dir", "Output directory.", default=Path("experiment_thesis"))
@click.option(
    "--duration",
    "duration_s",
    type=float,
    default=None,
    help="Seconds per run [default: the whole thesis_circle scenario, 19.7 s].",
)
@seed_option()
@click.option(
    "--pose",
    "poses",
    type=click.Choice(["truth", "ekf"]),
    multiple=True,
    default=("truth", "ekf"),
    show_default=True,
    help="Pose in the loop (repeatable): the simulator's true pose (as the thesis) and/or an "
    "online encoder + gyro EKF (the real-world case).",
)
@click.option(
    "--tuning",
    "tunings",
    type=click.Choice(["thesis", "ours"]),
    multiple=True,
    default=("thesis",),
    show_default=True,
    help="Controller gains (repeatable, each reported separately): Table 5.2's (the thesis's) "
    "and/or 'ours' (NOT the thesis's: k1 = 1, k2 = 4, k3 = 4, a pose loop that corrects in "
    "seconds; docs/EXPERIMENTS.md).",
)
@gains_option("Controller settings on top of the tuning's for all runs, e.g. k5=0 (no switching).")
def thesis(
    output_dir: Path,
    duration_s: float | None,
    seed: int,
    poses: tuple[str, ...],
    tunings: tuple[str, ...],
    gains: str | None,
) -> None:
    """Section 5.2: 20 kg centred on o' (the baseline) and 20 kg at 400 mm ahead, 200 mm left,
    plus unloaded, each with and without force feedback (FF).

    Prints, as markdown, the tracking errors (RMSE and max of x, y, yaw in the world frame),
    the growth from the central to the off-centre load beside the thesis's (+60 % / +48 %
    without FF, +12.8 % / +7 % with FF) and the measurements that explain them, and writes
    report.md, thesis_errors/thesis_growth/thesis_measurements tables, PNG figures,
    thesis.rrd and metrics.json.
    """
    from amr_tool.datasets.outputs import OutputDirectory
    from amr_tool.estimators import experiment_report as report
    from amr_tool.sim import experiments as ex
    from amr_tool.sim.scenarios import thesis_circle

    overrides = parse_gains(gains)
    if "force_feedback" in overrides:
        raise UsageError("--gains force_feedback: the experiment runs both FF and no-FF.")

    if duration_s is not None and not duration_s > 0:
        raise UsageError(f"--duration must be positive seconds (got {duration_s}).")
    sources: dict[str, ex.PoseSourceFactory | None] = {}
    for pose in dict.fromkeys(poses):
        if pose == "truth":
            sources["truth"] = None
        else:
            from amr_tool.estimators.online_ekf import OnlineEkf

            sources["ekf"] = OnlineEkf
    scen = thesis_circle()
    duration = duration_s if duration_s is not None else scen.duration_s
    command = _thesis_command(output_dir, duration_s, seed, poses, tunings, gains)
    started = time.perf_counter()
    with OutputDirectory(output_dir) as directory:
        runs = []
        for tuning in dict.fromkeys(tunings):
            runs += ex.thesis_runs(
                duration_s=duration,
                seed=seed,
                pose_sources=sources,
                progress=_progress,
                overrides=overrides,
                tuning=tuning,
            )
        text = scen.description + (f"; controller overrides {overrides}" if overrides else "")
        metrics = report.write_thesis_report(
            directory, runs, duration_s=duration, seed=seed, scenario_text=text, command=command
        )
        metrics["overrides"] = overrides
        metrics["tunings"] = {t: ex.TUNINGS[t] for t in dict.fromkeys(tunings)}
        metrics["wall_s"] = time.perf_counter() - started
        directory.write_json("metrics.json", metrics)
    click.echo(f"`{command}`")
    click.echo("")
    click.echo(report.thesis_markdown(runs))
    click.echo(f"wrote {output_dir}")


def _thesis_command(
    output_dir: Path,
    duration_s: float | None,
    seed: int,
    poses: tuple[str, ...],
    tunings: tuple[str, ...],
    gains: str | None,
) -> str:
    """The command line that regenerates a thesis experiment (for its report and the docs)."""
    import shlex

    words = ["amr-tool", "experiment", "thesis", "-o", str(output_dir)]
    if duration_s is not None:
        words += ["--duration", f"{duration_s:g}"]
    words += ["--seed", str(seed)]
    for pose in dict.fromkeys(poses):
        words += ["--pose", pose]
    for tuning in dict.fromkeys(tunings):
        words += ["--tuning", tuning]
    if gains:
        words += ["--gains", gains]
    return shlex.join(words)


@experiment.command("casters")
@output_dir_option("output_dir", "Output directory.", default=Path("experiment_casters"))
@seed_option()
def casters(output_dir: Path, seed: int) -> None:
    """Section 3.3.3: the four caster scenarios, thesis model and exact model vs simulation.

    Writes report.md, the caster_scenarios table, casters.png, one .rrd per scenario and
    metrics.json.
    """
    from amr_tool.datasets.outputs import OutputDirectory
    from amr_tool.estimators import experiment_report as report
    from amr_tool.sim import experiments as ex

    started = time.perf_counter()
    with OutputDirectory(output_dir) as directory:
        runs = ex.caster_runs(seed=seed, progress=_progress)
        metrics = report.write_caster_report(directory, runs)
        metrics["wall_s"] = time.perf_counter() - started
        directory.write_json("metrics.json", metrics)
    import pandas as pd

    click.echo(
        pd.DataFrame(metrics["summary"]).to_string(index=False, float_format=lambda v: f"{v:.2f}")
    )
    click.echo(f"wrote {output_dir}")

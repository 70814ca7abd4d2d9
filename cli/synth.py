"""`amr-tool demo-log`: write a short synthetic log through the log writer."""

from __future__ import annotations

from pathlib import Path

import click

from amr_tool.cli.options import output_file_option, robot_option, seed_option
from amr_tool.datasets.robot import load_robot, thesis_robot
from amr_tool.datasets.synthetic import PROFILES, SyntheticConfig, write_synthetic_log


@click.command("demo-log")
@output_file_option("output", "The .mcap file to write.")
@click.option(
    "--duration", "duration_s", type=float, default=10.0, show_default=True, help="Seconds."
)
@seed_option("Seed of the sensor noise.")
@click.option(
    "--profile",
    type=click.Choice(PROFILES),
    default="figure_eight",
    show_default=True,
    help="Body twist profile, from rest back to rest.",
)
@click.option("--speed", "speed_mps", type=float, default=0.5, show_default=True, help="m/s.")
@robot_option(
    "Robot description TOML (default: the thesis robot).", dest="robot_path", exists=False
)
@click.option("--overwrite", is_flag=True, help="Replace OUTPUT if it exists.")
def demo_log(
    output: Path,
    duration_s: float,
    seed: int,
    profile: str,
    speed_mps: float,
    robot_path: Path | None,
    overwrite: bool,
) -> None:
    """Write a kinematically consistent synthetic log (no physics engine) to OUTPUT.

    Encoders, IMU, mount wrenches, ground truth and reference at the robot description's
    rates; see docs/LOG_FORMAT.md.
    """
    robot = thesis_robot() if robot_path is None else load_robot(robot_path)
    config = SyntheticConfig(duration_s=duration_s, seed=seed, profile=profile, speed_mps=speed_mps)
    counts = write_synthetic_log(
        output, robot, config, overwrite=overwrite, created_by="amr-tool demo-log"
    )
    size = output.stat().st_size
    click.echo(
        f"wrote {output}: {sum(counts.values()):,} messages on {len(counts)} topics, "
        f"{duration_s:g} s, {size / 1e6:.2f} MB"
    )

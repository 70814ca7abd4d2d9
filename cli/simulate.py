"""`amr-tool simulate`: parse options, call `sim.run.simulate`, show progress and a summary."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import click

from amr_tool.cli.options import (
    output_file_option,
    payload_options,
    robot_option,
    seed_option,
    with_payload,
)
from amr_tool.datasets.robot import load_robot, thesis_robot
from amr_tool.errors import UsageError

if TYPE_CHECKING:
    from amr_tool.sim.truth import SensorTruth


@click.command("simulate")
@click.option(
    "--scenario",
    "scenario_name",
    required=True,
    help="Scenario name, ramp:DEG, twist:FILE.csv or waypoints:FILE.csv.",
)
@click.option(
    "--duration",
    "duration_s",
    type=float,
    default=None,
    help="Seconds to simulate [default: the scenario's length].",
)
@payload_options
@click.option(
    "--controller",
    "controller_kind",
    type=click.Choice(["ff", "noff"]),
    default="ff",
    show_default=True,
    help="With (ff) or without (noff) force feedback.",
)
@robot_option(
    "Robot description TOML [default: the thesis robot].", dest="robot_path", exists=False
)
@seed_option()
@output_file_option("out_path", "Output MCAP log.")
@click.option("--overwrite", is_flag=True, help="Replace an existing output file.")
@click.option(
    "--imu-mount-rpy-deg",
    "imu_mount_rpy",
    default=None,
    metavar="ROLL,PITCH,YAW",
    help="Mount the IMU rotated (fixed-axis roll, pitch, yaw in degrees, e.g. 90,0,-90): "
    "/imu/data is then in the rotated imu_link axes and /tf_static states the mount "
    "[default: aligned with base_link, no /tf_static].",
)
@click.option(
    "--imu-orientation",
    is_flag=True,
    help="/imu/data also carries an AHRS-like orientation (true roll and pitch plus noise, yaw "
    "with a slow random-walk drift) and all its covariances.",
)
@click.option(
    "--wheel-odom",
    is_flag=True,
    help="Also write /odom from the encoders, as ros2_control's diff_drive_controller "
    "publishes it (pose, twist, covariances).",
)
@click.option(
    "--true-wheel-radii-m",
    "true_radii",
    default=None,
    metavar="L,R",
    help="The true left and right drive-wheel radii (m), when they differ from the "
    "description's; the log keeps the description and records the truth (for calibrate).",
)
@click.option(
    "--true-track-m",
    type=float,
    default=None,
    help="The true effective track (m), when it differs from the description's.",
)
@click.option(
    "--imu-delay-ms",
    type=float,
    default=0.0,
    show_default=True,
    help="The IMU's stamps are this late (its clock against the encoders').",
)
@click.option(
    "--true-gyro-scale",
    type=float,
    default=1.0,
    show_default=True,
    help="The gyro reports this times the true yaw rate.",
)
def simulate(
    scenario_name: str,
    duration_s: float | None,
    payload_kg: float | None,
    payload_at: str | None,
    controller_kind: str,
    robot_path: Path | None,
    seed: int,
    out_path: Path,
    overwrite: bool,
    imu_mount_rpy: str | None,
    imu_orientation: bool,
    wheel_odom: bool,
    true_radii: str | None,
    true_track_m: float | None,
    imu_delay_ms: float,
    true_gyro_scale: float,
) -> None:
    """Simulate the robot in pybullet and write an MCAP log.

    Built-in scenarios: circle, thesis_circle, figure_eight, straight, stop_and_go, reverse,
    slip_patches, ramp,
    caster_turn_s0, caster_turn_s344, caster_straight_after_s0, caster_straight_after_s344.

    The --true-* and --imu-delay-ms options simulate sensors that differ from the robot
    description (a mis-calibrated robot); without them the log is as before.
    """
    from amr_tool.sim.control import ControllerConfig
    from amr_tool.sim.extra_outputs import ExtraOutputs
    from amr_tool.sim.run import simulate as run_simulation
    from amr_tool.sim.scenarios import scenario as make_scenario

    scenario = make_scenario(scenario_name)
    robot = load_robot(robot_path) if robot_path is not None else thesis_robot()
    robot = with_payload(robot, payload_kg, payload_at)
    if duration_s is None:
        duration_s = scenario.duration_s
    if not (duration_s > 0 and math.isfinite(duration_s)):
        raise UsageError(f"--duration must be positive, finite seconds (got {duration_s}).")
    extras = ExtraOutputs(
        imu_mount_rpy_rad=_rpy_rad(imu_mount_rpy),
        imu_orientation=imu_orientation,
        wheel_odom=wheel_odom,
    )
    controller_config = None
    if not scenario.open_loop:
        controller_config = ControllerConfig(force_feedback=(controller_kind == "ff"))

    truth = _truth(true_radii, true_track_m, imu_delay_ms, true_gyro_scale)
    started = time.perf_counter()
    total_ms = round(duration_s * 1000)
    with click.progressbar(
        length=total_ms,
        label="simulating",
        file=sys.stderr,
        show_eta=True,
        item_show_func=_shown,
    ) as bar:
        done = [0]
        # Off a terminal the bar draws nothing until the end: print a line per simulated
        # second instead, so a log of the run shows how far it got (the log on disk holds
        # every completed second).
        plain = not sys.stderr.isatty()
        next_line_s = [0.0]

        def progress(t_s: float, total_s: float) -> None:
            ms = min(round(t_s * 1000), total_ms)
            wall = time.perf_counter() - started
            rtf = t_s / wall if wall > 0 else 0.0
            text = f"{t_s:6.1f}/{total_s:.1f} s sim, {rtf:4.1f}x real time"
            if plain:
                if t_s >= next_line_s[0]:
                    click.echo(f"simulating: {text}", err=True)
                    next_line_s[0] = t_s + 1.0
            else:
                bar.update(ms - done[0], text)
            done[0] = ms

        summary = run_simulation(
            scenario,
            robot,
            controller_config,
            duration_s=duration_s,
            seed=seed,
            out_path=out_path,
            progress=progress,
            overwrite=overwrite,
            extras=extras if extras != ExtraOutputs() else None,
            truth=truth,
        )
    click.echo(
        f"{summary.out_path}: {scenario.name}, {summary.duration_s:.1f} s simulated in "
        f"{summary.wall_s:.1f} s ({summary.real_time_factor:.1f}x real time), "
        f"{summary.messages} messages, {summary.distance_m:.2f} m driven, "
        f"tracking RMSE {summary.tracking_rmse_m * 1000:.1f} mm"
    )


def _rpy_rad(text: str | None) -> tuple[float, float, float] | None:
    """--imu-mount-rpy-deg's "roll,pitch,yaw" degrees as radians; None when not given."""
    if text is None:
        return None
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise UsageError(
            f"--imu-mount-rpy-deg {text!r}: give three finite angles in degrees, roll,pitch,yaw "
            "(e.g. 90,0,-90)."
        )
    return (math.radians(values[0]), math.radians(values[1]), math.radians(values[2]))


def _truth(
    radii: str | None, track_m: float | None, imu_delay_ms: float, gyro_scale: float
) -> SensorTruth | None:
    """The true sensors the options give, or None when they are the description's."""
    from amr_tool.sim.truth import SensorTruth, parse_radii

    if radii is None and track_m is None and imu_delay_ms == 0.0 and gyro_scale == 1.0:
        return None
    left, right = parse_radii(radii) if radii is not None else (None, None)
    return SensorTruth(
        left_radius_m=left,
        right_radius_m=right,
        track_m=track_m,
        imu_delay_s=imu_delay_ms * 1e-3,
        gyro_scale=gyro_scale,
    )


def _shown(text: str | None) -> str | None:
    """The progress bar's item text: the line `progress` hands it."""
    return text

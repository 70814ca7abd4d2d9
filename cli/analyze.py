"""`amr-tool analyze`: run the estimators over a log and write their results to a directory."""

from __future__ import annotations

from pathlib import Path

import click

from amr_tool.cli.options import (
    ekf_option_option,
    only_option,
    output_dir_option,
    reference_options,
    robot_option,
    topics_option,
    urdf_option,
)

# `EstimatorName`'s values (the help text must not import the estimators).
ESTIMATOR_NAMES = "ekf,com,dissipative,caster,replay"


def _progress(message: str) -> None:
    click.echo(f"analyze: {message}", err=True)


@click.command(name="analyze")
@click.argument("log", type=click.Path(exists=True, path_type=Path))
@output_dir_option(
    "output_dir", "Output directory (default: LOG's name with '_analysis', beside the log)."
)
@click.option(
    "--config",
    "config_file",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="Analysis configuration TOML (robot, urdf, only, reference_ekf, reference, align, "
    "strict_frames, [topics], [ekf]); the options below win over it.",
)
@robot_option("Robot description TOML; overrides the one stored in the log's metadata.")
@urdf_option(
    "URDF of a robot without a robot description TOML: the drive wheels' radius and separation "
    "and the IMU mount (default: the log's /robot_description topic, if any)."
)
@topics_option(
    "Topic map TOML: a [topics] table of canonical name = this log's name, "
    'e.g. "/imu/data" = "/imu".'
)
@only_option(f"Comma-separated estimators to run (default all: {ESTIMATOR_NAMES}).")
@click.option(
    "--wheel-radius-m",
    type=float,
    default=None,
    help="EKF drive-wheel radius, for logs without a robot description.",
)
@click.option(
    "--half-track-m",
    type=float,
    default=None,
    help="EKF half the drive-wheel track, for logs without a robot description.",
)
@ekf_option_option(
    "Set an EKF tuning option (repeatable), e.g. encoder_slip_std_radps=0.3; "
    "see amr_tool.estimators.ekf_options.EkfOptions for the keys."
)
@click.option(
    "--rrd",
    "rrd_file",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Also write a rerun recording of the log and the results (open: amr-tool view FILE).",
)
@reference_options
@click.option(
    "--reference-ekf",
    is_flag=True,
    help="Run the filterpy reference EKF instead of the compiled one (slow; for checking).",
)
@click.option(
    "--strict-frames",
    is_flag=True,
    help="A sensor frame (the IMU's header.frame_id) with no transform to base_link in "
    "/tf_static, /tf or the robot description is an error (default: a warning, identity "
    "assumed).",
)
def analyze(
    log: Path,
    output_dir: Path | None,
    config_file: Path | None,
    robot_file: Path | None,
    urdf_file: Path | None,
    topics_file: Path | None,
    only: str | None,
    wheel_radius_m: float | None,
    half_track_m: float | None,
    ekf_option: tuple[str, ...],
    reference_ekf: bool,
    reference_topic: str | None,
    reference_time_offset_s: float | None,
    align: str | None,
    strict_frames: bool,
    rrd_file: Path | None,
) -> None:
    """Run the estimators over LOG and write metrics.json, tables and trajectories to a directory.

    Estimators run in this order: ekf (pose fusion; its smoothed motion feeds the others, so it
    runs even when --only leaves it out), com, dissipative, caster, replay (the controller
    over the logged inputs against the logged torques, when the log holds its configuration).
    One whose topics the log lacks is skipped with a line naming the topic. Written:
    metrics.json (metrics, resolved configuration, tool version, warnings), one Parquet per
    table (<estimator>_<table>) plus a CSV of each summary table (per-sample tables such as
    ekf_filter, ekf_smoother, dissipative_samples and caster_angles are Parquet only: an hour's
    CSV is gigabytes), and trajectories in TUM format (timestamp x y z qx qy qz qw) for evo.

    The topic map (--topics) is a TOML file with one table:

    \b
        [topics]
        "/imu/data" = "/imu"              # canonical name = the name in this log
        "/joint_states" = "/wheel_states"

    Canonical names: /joint_states, /imu/data, /odom, /wheel_mounts/<wheel>/wrench,
    /controller/reference, /ground_truth/odom, /ground_truth/caster_joint_states,
    /ground_truth/com, /ground_truth/contacts/<wheel>/wrench.

    Without a map entry for it, a topic the log lacks under its canonical name is found by
    message type: its one sensor_msgs/msg/Imu is /imu/data, its JointState with the drive
    wheels' joints is /joint_states, and its one Odometry that is not ground truth (no
    ground_truth, gt or truth in the name) is /odom. The assignment is printed and recorded in
    metrics.json (configuration.topic_assignment); two candidates are an error naming them.

    The trajectory metrics (metrics.json estimators.ekf.trajectory: ATE per alignment, RPE over
    1 m of path, per axis) compare with /ground_truth/odom when the log has it, or with the
    pose topic --reference names; then the estimate is interpolated at the reference's stamps
    (docs/ESTIMATORS.md, "Trajectory metrics").

    The configuration file (--config) holds the same settings (docs/ARCHITECTURE.md):

    \b
        robot = "robots/my_robot.toml"    # relative to the file
        only = ["ekf", "com"]
        [topics]
        "/imu/data" = "/imu"
        [ekf]
        encoder_slip_std_radps = 0.3
    """
    from amr_tool.cli.memory import return_freed_memory_promptly
    from amr_tool.estimators.analysis import AnalysisConfig, analyze_to_directory

    return_freed_memory_promptly()
    base = AnalysisConfig.from_toml(config_file) if config_file is not None else None
    config = AnalysisConfig.from_options(
        robot_file=robot_file,
        topics_file=topics_file,
        only=only,
        wheel_radius_m=wheel_radius_m,
        half_track_m=half_track_m,
        ekf_options=ekf_option,
        reference_ekf=reference_ekf,
        reference_topic=reference_topic,
        reference_time_offset_s=reference_time_offset_s,
        align=align,
        urdf_file=urdf_file,
        strict_frames=strict_frames,
        base=base,
    )
    out = output_dir if output_dir is not None else log.with_name(log.stem + "_analysis")
    analysis = analyze_to_directory(log, out, config, rrd=rrd_file, progress=_progress)

    if analysis.recording is not None and rrd_file is not None:
        for entity, n in analysis.recording.dropped.items():
            click.echo(f"warning (rrd): {entity}: {n} non-finite samples left out", err=True)
        click.echo(
            f"wrote {rrd_file}; open it with: amr-tool view {rrd_file}  (--web for a browser)"
        )
    for name, result in analysis.results.items():
        if result.skipped is not None:
            click.echo(f"{name}: skipped, {result.skipped}", err=True)
    if not analysis.facts.topics.found_by_name_only:
        click.echo(analysis.facts.topics.describe())
    click.echo(analysis.summary_table())
    for source, lines in analysis.warnings().items():
        for line in lines:
            click.echo(f"warning ({source}): {line}", err=True)
    click.echo(f"wrote {out}")
    if analysis.damaged:
        raise analysis.damaged_log_error(out)

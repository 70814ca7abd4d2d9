"""`amr-tool calibrate`: wheel radii, track, gyro scale and bias and sensor time offsets from a
log, with 95 % intervals; writes calibration.json, a plot and a calibrated robot description."""

from __future__ import annotations

from pathlib import Path

import click

from amr_tool.cli.options import output_dir_option, robot_option, topics_option


@click.command(name="calibrate")
@click.argument("log", type=click.Path(exists=True, path_type=Path))
@output_dir_option("output_dir", "Output directory (default: LOG's name with '_calibration').")
@click.option(
    "--reference",
    "reference_topic",
    default=None,
    metavar="TOPIC",
    help="A pose reference (Odometry, PoseStamped or PoseWithCovarianceStamped, e.g. "
    "/ground_truth/odom): with it every parameter can be identified; without it only ratios "
    "(see docs/CALIBRATION.md).",
)
@robot_option("Robot description TOML: the nominal values (default: the log's own).")
@topics_option("Topic map TOML, as analyze's --topics.")
@click.option(
    "--wheel-radius-m",
    type=float,
    default=None,
    help="Nominal wheel radius, for logs without a robot description.",
)
@click.option(
    "--half-track-m",
    type=float,
    default=None,
    help="Nominal half track, for logs without a robot description.",
)
@click.option(
    "--write-robot",
    "robot_out",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Write the robot description with a [calibration] table of the calibrated values "
    "(analyze --robot FILE then uses them); FILE ending in .urdf: a URDF snippet of the drive "
    "wheel joints and links with the calibrated radii and effective track instead.",
)
@click.option("--window-s", type=float, default=0.5, show_default=True, help="Window length (s).")
def calibrate(
    log: Path,
    output_dir: Path | None,
    reference_topic: str | None,
    robot_file: Path | None,
    topics_file: Path | None,
    wheel_radius_m: float | None,
    half_track_m: float | None,
    robot_out: Path | None,
    window_s: float,
) -> None:
    """Calibrate LOG's odometry: the left and right wheel radii, the effective track, the gyro
    z scale and bias, and the IMU's and the reference's time offsets against the encoders, by
    robust least squares over the whole log.

    Written to DIR: calibration.json (estimates, 95 % intervals, correlation matrix, which
    parameters this log's motion identifies and why not, encoder-only ATE before and after),
    calibration.png, and calibrated_analysis.toml (an analyze --config file with the
    calibrated EKF geometry, for logs without a robot description). A log that hardly turns
    gets a warning and no track estimate.
    """
    import dataclasses
    import math

    from amr_tool.datasets import topics
    from amr_tool.datasets.mcap import read_log
    from amr_tool.datasets.outputs import OutputDirectory
    from amr_tool.errors import DamagedLogError, MissingTopicError, UsageError
    from amr_tool.estimators import calibration_report as rep
    from amr_tool.estimators.analysis import AnalysisConfig
    from amr_tool.estimators.analysis.pipeline import read_assigned
    from amr_tool.estimators.calibration import CalibrationOptions
    from amr_tool.estimators.calibration import calibrate as fit
    from amr_tool.estimators.inputs import robot_from_log

    if not (window_s > 0.05):
        raise UsageError(f"--window-s must be more than 0.05 s (got {window_s}).")
    for flag, value in (("--wheel-radius-m", wheel_radius_m), ("--half-track-m", half_track_m)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise UsageError(f"{flag} must be a positive number of metres (got {value}).")
    config = AnalysisConfig.from_options(robot_file=robot_file, topics_file=topics_file)
    canonical = (topics.JOINT_STATES, topics.IMU, topics.WHEEL_ODOM)
    data, assignment = read_assigned(log, config, canonical=canonical)
    extra = [t for t in (reference_topic, topics.TRUE_ODOM) if t is not None]
    more = read_log(log, extra)
    data = dataclasses.replace(data, topics={**more.topics, **data.topics})
    actual = dict((c, a) for c, a, _ in assignment.entries)
    joint_states = data.get(actual.get(topics.JOINT_STATES, topics.JOINT_STATES))
    if joint_states is None:
        raise MissingTopicError(str(log), topics.JOINT_STATES, "calibration (the encoders)")
    imu = data.get(actual[topics.IMU]) if topics.IMU in actual else None
    wheel_odom = data.get(actual[topics.WHEEL_ODOM]) if topics.WHEEL_ODOM in actual else None
    robot = config.robot if config.robot is not None else robot_from_log(data)
    radius = wheel_radius_m or (robot.geometry.drive_wheel_radius_m if robot else None)
    half_track = half_track_m or (robot.geometry.half_track_m if robot else None)
    if radius is None or half_track is None:
        raise UsageError(
            f"{log} has no robot description: give the nominal geometry with --robot FILE, or "
            "--wheel-radius-m and --half-track-m (e.g. 0.033 and 0.1435 for a TurtleBot3)."
        )
    as_urdf = robot_out is not None and robot_out.suffix.lower() == ".urdf"
    if robot_out is not None and robot is None and not as_urdf:
        raise UsageError(
            "--write-robot needs a robot description to add the calibration to, and this log "
            "has none: give --robot FILE, or use the calibrated_analysis.toml written to the "
            "output directory (analyze --config FILE), or name a .urdf FILE for a URDF snippet."
        )
    inputs = rep.calibration_inputs(
        data,
        joint_states=joint_states,
        imu=imu,
        wheel_odom=wheel_odom,
        reference_topic=reference_topic,
        radius_m=radius,
        track_m=2 * half_track,
        right_joint=config.ekf_options.right_joint,
        left_joint=config.ekf_options.left_joint,
    )
    result = fit(inputs, CalibrationOptions(window_s=window_s))
    score_topic = reference_topic
    if score_topic is None and data.get(topics.TRUE_ODOM) is not None:
        score_topic = topics.TRUE_ODOM  # scored against, not fitted to
    truth_pose = rep.reference_xy_yaw(data, score_topic) if score_topic is not None else None
    ate = rep.ate_before_after(inputs, result, truth_pose) if truth_pose is not None else None
    sources = rep.Sources(
        joint_states=joint_states.topic,
        imu=imu.topic if imu is not None else None,
        reference=reference_topic,
        odometry=wheel_odom.topic if inputs.odom_omega is not None and wheel_odom else None,
        score=score_topic,
    )
    report = rep.report(result, inputs, sources, ate, rep.truth_record(data))
    out = output_dir if output_dir is not None else log.with_name(log.stem + "_calibration")
    png = rep.figure_png(result, inputs, truth_pose)
    with OutputDirectory(out, protect=[log]) as od:
        od.write_json("calibration.json", report)
        od.write_bytes(
            "calibrated_analysis.toml",
            rep.analysis_config_toml(result, inputs, reference_topic=sources.reference).encode(),
        )
        if png is not None:
            od.write_bytes("calibration.png", png)
    if robot_out is not None:
        if as_urdf:
            text = rep.calibrated_urdf(
                result,
                inputs,
                robot=robot,
                right_joint=config.ekf_options.right_joint,
                left_joint=config.ekf_options.left_joint,
            )
        else:
            assert robot is not None
            text = rep.calibrated_robot(robot, result, inputs).source
        with OutputDirectory(robot_out.parent, protect=[log]) as od:
            od.write_bytes(robot_out.name, text.encode())
        click.echo(f"wrote {robot_out}")
    _print(result, ate)
    for line in result.warnings:
        click.echo(f"warning (calibrate): {line}", err=True)
    click.echo(f"wrote {out}")
    damage = [*data.warnings, *(w for w in more.warnings if w not in data.warnings)]
    if data.damaged or more.damaged:
        for line in damage:
            click.echo(f"warning: {line}", err=True)
        raise DamagedLogError(
            f"Log {log} is damaged ({len(damage)} problems, listed above); the calibration in "
            f"{out} covers the readable part only. Re-record or repair the log for a complete "
            "calibration."
        )


def _print(result: object, ate: dict[str, object] | None) -> None:
    from amr_tool.estimators.calibration import CalibrationResult

    assert isinstance(result, CalibrationResult)
    click.echo(f"calibration ({result.mode.replace('_', ' ')}), {result.windows} windows")
    for name, e in result.estimates.items():
        if e.value is None or e.ci95 is None:
            click.echo(f"  {name:40s} not identifiable: {e.reason}")
        else:
            lo, hi = e.ci95
            click.echo(f"  {name:40s} {e.value:.6g}  [{lo:.6g}, {hi:.6g}] (95 %)")
    if ate is not None:
        before = ate["nominal"]
        after = ate["calibrated"]
        if isinstance(before, dict) and isinstance(after, dict) and "origin" in before:
            click.echo(
                f"  encoder-only ATE (origin): nominal {before['origin']['rmse_m']:.4f} m, "
                f"calibrated {after['origin']['rmse_m']:.4f} m"
            )
        gyro = ate.get("encoder_distance_gyro_heading")
        if isinstance(gyro, dict) and "origin" in gyro["nominal"]:
            click.echo(
                "  encoder distance + gyro heading ATE (origin): nominal "
                f"{gyro['nominal']['origin']['rmse_m']:.4f} m, calibrated "
                f"{gyro['calibrated']['origin']['rmse_m']:.4f} m"
            )

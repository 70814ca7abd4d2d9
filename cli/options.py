"""The click options and option parsers that several commands share (not a command).

Each factory fixes an option's flags, type and metavar; the command gives the help text,
which says what the option means for that command.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from amr_tool.errors import RobotDescriptionError, UsageError

if TYPE_CHECKING:
    from amr_tool.datasets.robot import Robot

Decorator = Callable[[Any], Any]
DEFAULT_PAYLOAD_SIZE_M = (0.30, 0.30, 0.20)


def robot_option(help: str, *, dest: str = "robot_file", exists: bool = True) -> Decorator:
    """--robot FILE: a robot description TOML."""
    return click.option(
        "--robot",
        dest,
        type=click.Path(exists=exists, dir_okay=False, path_type=Path),
        default=None,
        help=help,
    )


def urdf_option(help: str) -> Decorator:
    """--urdf FILE: a URDF for a robot without a six-mount description, as `urdf_file`."""
    return click.option(
        "--urdf",
        "urdf_file",
        type=click.Path(exists=True, dir_okay=False, path_type=Path),
        default=None,
        help=help,
    )


def topics_option(help: str) -> Decorator:
    """--topics FILE: a topic map TOML, as `topics_file`."""
    return click.option(
        "--topics",
        "topics_file",
        type=click.Path(exists=True, dir_okay=False, path_type=Path),
        default=None,
        help=help,
    )


def only_option(help: str) -> Decorator:
    """--only TEXT: comma-separated estimator names."""
    return click.option("--only", default=None, help=help)


def ekf_option_option(help: str) -> Decorator:
    """--ekf-option KEY=VALUE (repeatable), as `ekf_option`."""
    return click.option("--ekf-option", "ekf_option", multiple=True, metavar="KEY=VALUE", help=help)


def reference_options(fn: Any) -> Any:
    """--reference TOPIC, --reference-time-offset-s and --align LIST: the trajectory
    metrics' reference, its clock offset and the alignments."""
    fn = click.option(
        "--reference-time-offset-s",
        "reference_time_offset_s",
        type=float,
        default=None,
        metavar="SECONDS",
        help="The --reference topic's stamps are this much later than the encoders' clock "
        "(reference stamp = encoder time + offset; `amr-tool calibrate` estimates it); its "
        "samples are compared at stamp - offset, as evo's --t_offset [default: 0].",
    )(fn)
    fn = click.option(
        "--align",
        default=None,
        metavar="LIST",
        help="ATE alignments, comma separated, as evo: none, origin (first poses made equal), "
        "se2 (Umeyama, no scale) [default: origin,se2].",
    )(fn)
    return click.option(
        "--reference",
        "reference_topic",
        default=None,
        metavar="TOPIC",
        help="Pose topic the trajectory metrics (ATE, RPE) compare against: nav_msgs/Odometry, "
        "geometry_msgs/PoseStamped or PoseWithCovarianceStamped (e.g. /amcl_pose), or "
        "sensor_msgs/NavSatFix (local ENU about the first fix) [default: /ground_truth/odom "
        "when present].",
    )(fn)


def output_dir_option(dest: str, help: str, *, default: Path | None = None) -> Decorator:
    """-o/--output DIRECTORY; a default is shown in the help."""
    return click.option(
        "-o",
        "--output",
        dest,
        type=click.Path(file_okay=False, path_type=Path),
        default=default,
        show_default=default is not None,
        help=help,
    )


def output_file_option(dest: str, help: str, *, required: bool = True) -> Decorator:
    """-o/--output FILE (None when not required and not given)."""
    return click.option(
        "-o",
        "--output",
        dest,
        type=click.Path(dir_okay=False, path_type=Path),
        required=required,
        default=None,
        help=help,
    )


def expect_option(help: str) -> Decorator:
    """--expect FILE: an expectation file (docs/CHECKS.md) for every log."""
    return click.option(
        "--expect",
        type=click.Path(exists=True, dir_okay=False, path_type=Path),
        default=None,
        help=help,
    )


def seed_option(help: str = "Seed of every noise source.") -> Decorator:
    return click.option("--seed", type=int, default=0, show_default=True, help=help)


def gains_option(help: str) -> Decorator:
    """--gains K=V,...: controller settings, parsed by `parse_gains`."""
    return click.option("--gains", default=None, metavar="K=V,...", help=help)


def parse_gains(text: str | None) -> dict[str, Any]:
    """'k1=0.5,k4=10,k5=fuzzy' -> {"k1": 0.5, "k4": 10.0, "k5": "fuzzy"}."""
    out: dict[str, Any] = {}
    for item in (text or "").split(","):
        if not item.strip():
            continue
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"--gains {text!r}: write KEY=VALUE pairs, e.g. k1=0.5,k4=10.")
        value = value.strip()
        try:
            out[key.strip()] = float(value)
        except ValueError:
            out[key.strip()] = value
    return out


def payload_options(fn: Any) -> Any:
    """--payload-kg and --payload-at, applied to a robot by `with_payload`."""
    fn = click.option(
        "--payload-at",
        default=None,
        help="Payload centre X,Y in base_link, metres (needs --payload-kg).",
    )(fn)
    return click.option(
        "--payload-kg",
        type=float,
        default=None,
        help="Payload mass in kg (replaces the robot file's payload).",
    )(fn)


def _payload_at(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise UsageError(
            f"--payload-at {text!r} is not X,Y in metres (for example --payload-at 0.4,0.2)."
        ) from None
    return x, y


def with_payload(robot: Robot, payload_kg: float | None, payload_at: str | None) -> Robot:
    """The robot with the payload of --payload-kg/--payload-at (0 kg: none; neither: as is)."""
    from amr_tool.datasets.robot import Payload, parse_robot

    if payload_at is not None and payload_kg is None:
        raise UsageError(
            "--payload-at was given without --payload-kg; give the payload's mass too "
            "(for example --payload-kg 20 --payload-at 0.4,0.2)."
        )
    if payload_kg is None:
        return robot
    if payload_kg == 0:
        return robot.with_payload(None)
    if not payload_kg > 0:
        raise UsageError(f"--payload-kg must be positive (got {payload_kg}); 0 means unloaded.")
    at = _payload_at(payload_at) if payload_at is not None else (0.0, 0.0)
    size = robot.payload.size_m if robot.payload is not None else DEFAULT_PAYLOAD_SIZE_M
    loaded = robot.with_payload(Payload(mass_kg=payload_kg, position_m=at, size_m=size))
    try:
        # Re-parse the rendered description so every consistency check applies.
        return parse_robot(loaded.source, "--payload-kg/--payload-at")
    except RobotDescriptionError as exc:
        raise UsageError(
            f"--payload-at {at[0]},{at[1]}: {exc.problem}. Choose a point over the tray."
        ) from None


def cluster_options(fn: Any) -> Any:
    """--scheduler, --workers and --no-resume of the batch commands."""
    options = (
        click.option(
            "--scheduler",
            default=None,
            metavar="tcp://HOST:PORT",
            help="Use this dask scheduler [default: a local cluster sized to the machine].",
        ),
        click.option(
            "--workers",
            type=click.IntRange(min=1),
            default=None,
            help="Worker processes of the local cluster [default: one per CPU].",
        ),
        click.option(
            "--no-resume",
            is_flag=True,
            help="Redo every log, even those whose outputs are complete.",
        ),
    )
    for option in reversed(options):
        fn = option(fn)
    return fn

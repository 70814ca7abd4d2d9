"""What one analysis runs with: `AnalysisConfig`, from the analyze options or a TOML file.

The file (docs/ARCHITECTURE.md, "The analysis configuration file"):

    robot = "robots/my_robot.toml"     # relative to this file; default: the log's own
    urdf = "robots/my_robot.urdf"      # drive wheels and IMU mount from a URDF (--urdf)
    only = ["ekf", "com"]              # default: every estimator
    reference_ekf = false              # the filterpy reference EKF instead of the compiled one
    reference = "/amcl_pose"           # the trajectory metrics' reference pose topic (--reference)
    reference_time_offset_s = 0.057    # its stamps minus the encoders' clock, s
    align = ["origin", "se2"]          # the ATE's alignments: none, origin, se2 (--align)
    strict_frames = false              # a sensor frame without transform is an error

    [topics]                           # canonical name = the name in the log (as --topics)
    "/imu/data" = "/imu"

    [ekf]                              # any EkfOptions field (as --ekf-option)
    wheel_radius_m = 0.0825
    encoder_slip_std_radps = 0.3

Every key is optional; unknown keys are errors. Options given on the command line win over
the file, the file over the defaults.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

from amr_tool.datasets.robot import Robot, load_robot
from amr_tool.datasets.topics import TopicMap
from amr_tool.datasets.urdf_robot import UrdfRobot, load_urdf
from amr_tool.errors import UsageError
from amr_tool.estimators.ekf import EkfImplementation
from amr_tool.estimators.ekf_options import EkfOptions, options_from_strings

FILE_KEYS = (
    "robot",
    "urdf",
    "only",
    "reference_ekf",
    "reference",
    "reference_time_offset_s",
    "align",
    "strict_frames",
    "topics",
    "ekf",
)
ALIGNMENTS = ("none", "origin", "se2")
DEFAULT_ALIGNMENTS = ("origin", "se2")


class EstimatorName(StrEnum):
    """The estimators, in the order metrics.json and the console list them."""

    EKF = "ekf"
    COM = "com"
    DISSIPATIVE = "dissipative"
    CASTER = "caster"
    REPLAY = "replay"


def parse_only(
    value: str | Sequence[str] | None, origin: str = "--only"
) -> tuple[EstimatorName, ...]:
    """Estimator names (comma separated, or a sequence) in `EstimatorName` order; None or
    empty text: all of them."""
    if value is None or (isinstance(value, str) and not value.strip()):
        return tuple(EstimatorName)
    items = value.split(",") if isinstance(value, str) else list(value)
    names = [str(n).strip() for n in items if str(n).strip()]
    known = {n.value for n in EstimatorName}
    unknown = [n for n in names if n not in known]
    if unknown or not names:
        raise UsageError(
            f"{origin} {value!r}: unknown estimator {unknown[0] if unknown else '(none)'}; "
            f"choose from {', '.join(EstimatorName)}, comma separated."
        )
    return tuple(n for n in EstimatorName if n.value in names)


def parse_align(value: str | Sequence[str] | None, origin: str = "--align") -> tuple[str, ...]:
    """Alignments (comma separated, or a sequence) in `ALIGNMENTS` order; None: the default
    (origin, se2)."""
    if value is None:
        return DEFAULT_ALIGNMENTS
    items = value.split(",") if isinstance(value, str) else list(value)
    names = [str(n).strip() for n in items if str(n).strip()]
    unknown = [n for n in names if n not in ALIGNMENTS]
    if unknown or not names:
        raise UsageError(
            f"{origin} {value!r}: unknown alignment {unknown[0] if unknown else '(none)'}; "
            f"choose from {', '.join(ALIGNMENTS)}, comma separated (as evo: none, origin = "
            "the first poses made equal, se2 = Umeyama without scale)."
        )
    return tuple(a for a in ALIGNMENTS if a in names)


@dataclass(frozen=True, slots=True, kw_only=True)
class AnalysisConfig:
    """One analysis's settings.

    robot : the robot description; None: the one in the log's metadata.
    robot_from : where `robot` came from (a file name), as metrics.json records it.
    topic_map : canonical topic name -> this log's name.
    only : the estimators whose results are reported and written, `EstimatorName` order (the
        EKF runs in any case: the others take its motion).
    ekf_options : the EKF's tuning. reference_ekf : the filterpy reference EKF instead of the
        compiled one (slow; for checking).
    reference_topic : the pose topic the trajectory metrics compare against (any of
        `estimators.reference_pose.REFERENCE_TYPES`); None: /ground_truth/odom when present.
    reference_time_offset_s : the reference topic's stamps minus the encoders' clock (s);
        its samples are compared at stamp - offset (only with reference_topic).
    alignments : the ATE's alignments, `ALIGNMENTS` order.
    urdf : a URDF's drive wheels and IMU mount (--urdf), for a robot without a six-mount
        description; None: the log's /robot_description when it has one.
    strict_frames : a sensor frame without a known transform to base_link is an error
        (default: a warning, identity assumed; `estimators/sensor_frames.py`).
    """

    robot: Robot | None = None
    robot_from: str | None = None
    topic_map: TopicMap = field(default_factory=TopicMap)
    only: tuple[EstimatorName, ...] = tuple(EstimatorName)
    ekf_options: EkfOptions = field(default_factory=EkfOptions)
    reference_ekf: bool = False
    reference_topic: str | None = None
    reference_time_offset_s: float = 0.0
    alignments: tuple[str, ...] = DEFAULT_ALIGNMENTS
    urdf: UrdfRobot | None = None
    strict_frames: bool = False

    def __post_init__(self) -> None:
        # canonical order and type: metrics.json lists `only` in `EstimatorName` order
        object.__setattr__(self, "only", parse_only(tuple(self.only), "only"))
        object.__setattr__(self, "alignments", parse_align(tuple(self.alignments), "align"))
        if not math.isfinite(self.reference_time_offset_s):
            raise UsageError("reference_time_offset_s must be a finite number of seconds.")
        if self.reference_time_offset_s != 0.0 and self.reference_topic is None:
            raise UsageError(
                "--reference-time-offset-s applies to a --reference topic: name the topic whose "
                "stamps are offset with --reference TOPIC (the default ground truth is on the "
                "simulator's own clock)."
            )

    @property
    def ekf_implementation(self) -> EkfImplementation:
        """The EKF `reference_ekf` selects."""
        return EkfImplementation.FILTERPY if self.reference_ekf else EkfImplementation.COMPILED

    @classmethod
    def from_options(
        cls,
        *,
        robot_file: Path | None = None,
        topics_file: Path | None = None,
        only: str | Sequence[str] | None = None,
        wheel_radius_m: float | None = None,
        half_track_m: float | None = None,
        ekf_options: Sequence[str] = (),
        reference_ekf: bool = False,
        reference_topic: str | None = None,
        reference_time_offset_s: float | None = None,
        align: str | Sequence[str] | None = None,
        urdf_file: Path | None = None,
        strict_frames: bool = False,
        base: AnalysisConfig | None = None,
    ) -> AnalysisConfig:
        """The configuration `amr-tool analyze`'s options describe, over `base` (a file's,
        or the defaults): each option given replaces base's value.

        ekf_options : "KEY=VALUE" items (--ekf-option); they win over wheel_radius_m and
            half_track_m, which win over base's EKF options.
        """
        from amr_tool.estimators.inputs import parse_topic_map

        base = base if base is not None else cls()
        pairs: dict[str, str] = {}
        for item in ekf_options:
            key, sep, value = item.partition("=")
            if not sep:
                raise UsageError(f"--ekf-option {item!r}: write KEY=VALUE.")
            pairs[key.strip()] = value
        geometry = {
            name: value
            for name, value in (("wheel_radius_m", wheel_radius_m), ("half_track_m", half_track_m))
            if value is not None
        }
        robot, robot_from = base.robot, base.robot_from
        if robot_file is not None:
            robot, robot_from = load_robot(robot_file), str(robot_file)
        topic_map = base.topic_map
        if topics_file is not None:
            topic_map = parse_topic_map(topics_file.read_text(encoding="utf-8"), str(topics_file))
        return cls(
            robot=robot,
            robot_from=robot_from,
            topic_map=topic_map,
            only=base.only if only is None else parse_only(only),
            ekf_options=options_from_strings(
                pairs, dataclasses.replace(base.ekf_options, **geometry)
            ),
            reference_ekf=reference_ekf or base.reference_ekf,
            reference_topic=reference_topic if reference_topic else base.reference_topic,
            reference_time_offset_s=(
                base.reference_time_offset_s
                if reference_time_offset_s is None
                else reference_time_offset_s
            ),
            alignments=base.alignments if align is None else parse_align(align),
            urdf=load_urdf(str(urdf_file)) if urdf_file is not None else base.urdf,
            strict_frames=strict_frames or base.strict_frames,
        )

    @classmethod
    def from_toml(cls, path: Path) -> AnalysisConfig:
        """The configuration a TOML file holds (this module's docstring shows the format)."""
        import tomllib

        try:
            table = tomllib.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise UsageError(
                f"Analysis configuration {path} cannot be read ({exc.strerror})."
            ) from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise UsageError(f"Analysis configuration {path} is not valid TOML: {exc}.") from None
        try:
            return cls._from_table(table, path)
        except UsageError as exc:
            raise UsageError(f"Analysis configuration {path}: {exc.message}") from None

    @classmethod
    def _from_table(cls, table: Mapping[str, Any], path: Path) -> AnalysisConfig:
        from amr_tool.estimators.inputs import topic_map_from_table

        unknown = sorted(set(table) - set(FILE_KEYS))
        if unknown:
            raise UsageError(
                f"unknown key '{unknown[0]}'; the file holds {', '.join(FILE_KEYS)} "
                "(docs/ARCHITECTURE.md, 'The analysis configuration file')."
            )
        robot, robot_from = None, None
        if "robot" in table:
            if not isinstance(table["robot"], str) or not table["robot"]:
                raise UsageError("robot must be the path of a robot description TOML.")
            robot_path = path.parent / table["robot"]
            robot, robot_from = load_robot(robot_path), str(robot_path)
        only = table.get("only")
        if only is not None and not isinstance(only, str | list):
            raise UsageError("only must be a list of estimator names.")
        reference_ekf = table.get("reference_ekf", False)
        if not isinstance(reference_ekf, bool):
            raise UsageError(f"reference_ekf must be true or false (got {reference_ekf!r}).")
        strict_frames = table.get("strict_frames", False)
        if not isinstance(strict_frames, bool):
            raise UsageError(f"strict_frames must be true or false (got {strict_frames!r}).")
        topics = table.get("topics", {})
        if not isinstance(topics, dict):
            raise UsageError("[topics] must be a table of canonical name = actual name.")
        ekf = table.get("ekf", {})
        if not isinstance(ekf, dict):
            raise UsageError("[ekf] must be a table of EKF option = value.")
        urdf = None
        if "urdf" in table:
            if not isinstance(table["urdf"], str) or not table["urdf"]:
                raise UsageError("urdf must be the path of a URDF file.")
            urdf = load_urdf(str(path.parent / table["urdf"]))
        reference = table.get("reference")
        if reference is not None and (not isinstance(reference, str) or not reference):
            raise UsageError('reference must be a topic name string, e.g. "/amcl_pose".')
        offset = table.get("reference_time_offset_s", 0.0)
        if isinstance(offset, bool) or not isinstance(offset, int | float):
            raise UsageError(
                f"reference_time_offset_s must be a number of seconds (got {offset!r})."
            )
        align = table.get("align")
        if align is not None and not isinstance(align, str | list):
            raise UsageError('align must be a list of alignments, e.g. ["origin", "se2"].')
        return cls(
            robot=robot,
            robot_from=robot_from,
            topic_map=topic_map_from_table(topics, "[topics]"),
            only=parse_only(only, "only ="),
            ekf_options=options_from_strings({k: _option_text(k, v) for k, v in ekf.items()}),
            reference_ekf=reference_ekf,
            reference_topic=reference,
            reference_time_offset_s=float(offset),
            alignments=parse_align(align, "align ="),
            urdf=urdf,
            strict_frames=strict_frames,
        )

    def key(self) -> dict[str, Any]:
        """The configuration as JSON values: two analyses of one log with equal keys (and one
        tool version) give the same outputs."""
        key = {
            "robot": None if self.robot is None else self.robot.name,
            "robot_from": self.robot_from,
            "topic_map": dict(self.topic_map.renames),
            "only": [str(n) for n in self.only],
            "ekf_options": _plain(dataclasses.asdict(self.ekf_options)),
            "reference_ekf": self.reference_ekf,
            # only when set: the keys of earlier analyses (batch's resume records) stay valid
            **({"strict_frames": True} if self.strict_frames else {}),
        }
        # only when set: the keys of analyses made before these settings existed still match
        if self.reference_topic is not None:
            key["reference_topic"] = self.reference_topic
        if self.reference_time_offset_s != 0.0:
            key["reference_time_offset_s"] = self.reference_time_offset_s
        if self.alignments != DEFAULT_ALIGNMENTS:
            key["alignments"] = list(self.alignments)
        if self.urdf is not None:
            key["urdf"] = self.urdf.to_metrics()
        return key


def _option_text(key: str, value: Any) -> str:
    """A TOML value as --ekf-option text, parsed by `options_from_strings` like the CLI's."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(float(value))
    if isinstance(value, str):
        return value
    if isinstance(value, list) and all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in value
    ):
        return ",".join(repr(float(v)) for v in value)
    raise UsageError(f"[ekf] {key} = {value!r}: expected a number, true/false, a string or a list.")


def _plain(value: Any) -> Any:
    """Tuples as lists, recursively (what JSON makes of them)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value

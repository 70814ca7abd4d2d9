"""One log through `amr-tool analyze`, as a function that `check` and `batch` call.

`analyze_log` runs the analyze command itself (its click parser and body, in this process), so
the per-log outputs of `check` and `batch` are byte for byte those of `amr-tool analyze` with
the same options; its console output is captured instead of printed.
"""

from __future__ import annotations

import contextlib
import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from amr_tool.errors import DamagedLogError

METRICS_NAME = "metrics.json"


@dataclass(frozen=True, slots=True, kw_only=True)
class AnalyzeOptions:
    """The options of `amr-tool analyze`, by their CLI names (None: the command's default)."""

    robot_file: Path | None = None
    topics_file: Path | None = None
    only: str | None = None
    ekf_options: tuple[str, ...] = ()
    reference_ekf: bool = False

    def argv(self) -> list[str]:
        args: list[str] = []
        if self.robot_file is not None:
            args += ["--robot", str(self.robot_file)]
        if self.topics_file is not None:
            args += ["--topics", str(self.topics_file)]
        if self.only:
            args += ["--only", self.only]
        for item in self.ekf_options:
            args += ["--ekf-option", item]
        if self.reference_ekf:
            args.append("--reference-ekf")
        return args


@dataclass(frozen=True, slots=True, kw_only=True)
class AnalysisOutcome:
    """What one analysis produced: metrics.json as a dict, and the command's console text."""

    out_dir: Path
    report: dict[str, Any]
    damaged: bool
    console: str = ""
    damage: str | None = None


def analyze_log(
    log: str | Path, out_dir: str | Path, options: AnalyzeOptions | None = None
) -> AnalysisOutcome:
    """Run `amr-tool analyze LOG -o OUT_DIR [options]` in this process; return metrics.json.

    A damaged log still yields results for its readable part (`damaged` is then True and
    `damage` holds the message); every other `AmrToolError` propagates.
    """
    from amr_tool.cli.analyze import analyze

    options = options or AnalyzeOptions()
    out_dir = Path(out_dir)
    argv = [str(log), "-o", str(out_dir), *options.argv()]
    buffer = io.StringIO()
    damage = None
    with contextlib.redirect_stdout(buffer), contextlib.redirect_stderr(buffer):
        try:
            analyze.main(argv, prog_name="amr-tool analyze", standalone_mode=False)
        except DamagedLogError as exc:
            damage = exc.message
    report = json.loads((out_dir / METRICS_NAME).read_text(encoding="utf-8"))
    return AnalysisOutcome(
        out_dir=out_dir,
        report=report,
        damaged=damage is not None,
        console=buffer.getvalue(),
        damage=damage,
    )


SUMMARY_TOPICS = ("JOINT_STATES", "IMU", "WHEEL_ODOM", "REFERENCE", "TRUE_ODOM", "TRUE_CASTERS")


def log_run_summary(log: str | Path, options: AnalyzeOptions | None = None) -> dict[str, Any]:
    """`estimators.run_summary.run_summary` of a log (reads only the topics it needs)."""
    from amr_tool.datasets import topics
    from amr_tool.datasets.mcap import read_log
    from amr_tool.datasets.robot import load_robot
    from amr_tool.estimators.inputs import inputs_from_log, parse_topic_map
    from amr_tool.estimators.run_summary import run_summary

    options = options or AnalyzeOptions()
    topic_map = topics.TopicMap()
    if options.topics_file is not None:
        topic_map = parse_topic_map(
            Path(options.topics_file).read_text(encoding="utf-8"), str(options.topics_file)
        )
    robot = load_robot(options.robot_file) if options.robot_file is not None else None
    wanted = [topic_map.actual(getattr(topics, name)) for name in SUMMARY_TOPICS]
    data = read_log(log, wanted)
    return run_summary(inputs_from_log(data, robot, topic_map))


def topic_rates_hz(log: str | Path) -> dict[str, float]:
    """Message rate of every topic (from a scan that decodes nothing), by topic name."""
    from amr_tool.datasets.mcap import scan_log

    return {t.topic: t.rate_hz for t in scan_log(log).topics}

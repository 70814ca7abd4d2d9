"""One log through the estimator graph: `run(log, config) -> Analysis`, `Analysis.report`
(metrics.json) and `Analysis.summary_table` (the console's summary, `result_summary` a line)."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from amr_tool.datasets import topics
from amr_tool.datasets.robot import Wheel
from amr_tool.errors import DamagedLogError
from amr_tool.estimators.analysis.config import AnalysisConfig, EstimatorName
from amr_tool.estimators.analysis.graph import OnResult, Progress, estimator_graph, run_graph
from amr_tool.estimators.base import AnalysisInputs, EstimatorResult, Motion
from amr_tool.estimators.metrics import Planar

if TYPE_CHECKING:
    from amr_tool.datasets.logdata import Log
    from amr_tool.datasets.recording_inputs import RecordingSummary
    from amr_tool.estimators.com import ComResult
    from amr_tool.estimators.ekf import EkfResult
    from amr_tool.estimators.inputs import TopicAssignment
    from amr_tool.estimators.replay import ReplayResult
    from amr_tool.estimators.sensor_frames import SensorFrame

METRICS_NAME = "metrics.json"
# The topics the run summary reads (`estimators.run_summary`), by their `datasets.topics` names.
SUMMARY_TOPICS = ("JOINT_STATES", "IMU", "WHEEL_ODOM", "REFERENCE", "TRUE_ODOM", "TRUE_CASTERS")


@dataclass(frozen=True, slots=True, kw_only=True)
class LogFacts:
    """What an analysis keeps from the log itself once the estimators let go of it.

    read_s : seconds the read took. warnings : the reader's, then one per topic with gaps.
    damage : why the log is damaged (the reader's warnings), None when it is whole.
    robot_name, robot_from_log : the robot the estimators got, and whether the log carried
    one. truth : the ground-truth trajectory (written as TUM), None without one.
    topics : which of the log's topics each canonical topic was read from, and how found.
    urdf : what was taken from a URDF (--urdf or the log's /robot_description), else None.
    sensor_frames : the transform each sensor topic was rotated into base_link by.
    """

    read_s: float
    warnings: tuple[str, ...]
    damage: str | None
    robot_name: str | None
    robot_from_log: bool
    truth: Planar | None
    topics: TopicAssignment
    urdf: dict[str, Any] | None = None
    sensor_frames: tuple[SensorFrame, ...] = ()


@dataclass(frozen=True, slots=True, kw_only=True)
class Analysis:
    """One log's analysis.

    results : the reported estimators' results (`config.only`), `EstimatorName` order; from
        `analyze_to_directory` without their tables (`tables_released`), which it wrote.
    motion : the EKF's motion the others took (None when the EKF was skipped).
    timing_s : seconds per step, and "total".
    recording : what `analyze_to_directory` wrote to the .rrd, when it was asked for one.
    """

    log: Path
    config: AnalysisConfig
    results: Mapping[EstimatorName, EstimatorResult]
    facts: LogFacts
    motion: Motion | None
    timing_s: Mapping[str, float]
    tables_released: bool = False
    recording: RecordingSummary | None = None

    @property
    def damaged(self) -> bool:
        return self.facts.damage is not None

    @property
    def damage(self) -> str | None:
        """Why the log is damaged (None when it is whole): the results cover its readable part."""
        return self.facts.damage

    def damaged_log_error(self, out_dir: Path) -> DamagedLogError:
        """The error analyze raises after writing a damaged log's results to `out_dir`."""
        return DamagedLogError(
            f"Log {self.log} is damaged ({self.facts.damage}); the results in {out_dir} cover "
            "the readable part only. Re-record or repair the log for complete results."
        )

    def warnings(self) -> dict[str, list[str]]:
        """Warnings by source: the log's own first (what the data lacks explains what the
        estimators say), then each estimator's."""
        out = {"log": list(self.facts.warnings)} if self.facts.warnings else {}
        out.update({str(n): list(r.warnings) for n, r in self.results.items() if r.warnings})
        return out

    def report(self) -> dict[str, Any]:
        """metrics.json's content, as the JSON values the file holds."""
        from amr_tool import __version__

        config = self.config
        warnings = self.warnings()
        if config.robot is not None:
            robot_from = config.robot_from
        else:
            robot_from = "log metadata" if self.facts.robot_from_log else None
        report = {
            "tool_version": __version__,
            "log": {"path": str(self.log), "damaged": self.damaged},
            "configuration": {
                "robot": self.facts.robot_name,
                "robot_from": robot_from,
                "topic_map": dict(config.topic_map.renames),
                **self._topic_assignment(),
                **({"urdf": self.facts.urdf} if self.facts.urdf is not None else {}),
                "sensor_frames": {f.topic: f.to_metrics() for f in self.facts.sensor_frames},
                "only": [str(n) for n in config.only],
                "ekf_options": dataclasses.asdict(config.ekf_options),
                "ekf_implementation": str(config.ekf_implementation),
            },
            "estimators": {
                str(n): r.to_metrics() for n, r in self.results.items() if r.skipped is None
            },
            "skipped": {
                str(n): r.skipped for n, r in self.results.items() if r.skipped is not None
            },
            "warnings": warnings,
            "warning_count": sum(len(w) for w in warnings.values()),
            "timing_s": dict(self.timing_s),
        }
        return _plain(report)

    def _topic_assignment(self) -> dict[str, Any]:
        """configuration.topic_assignment, left out when every topic has its canonical name."""
        if self.facts.topics.found_by_name_only:
            return {}
        return {"topic_assignment": self.facts.topics.to_metrics()}

    def summary_table(self) -> str:
        """The console table: per estimator its status, seconds and `result_summary`."""
        lines = [f"{'estimator':<12} {'status':<8} {'time_s':>7}  summary"]
        for name, result in self.results.items():
            status = "skipped" if result.skipped else "ok"
            seconds = self.timing_s.get(name, 0.0)
            lines.append(f"{name:<12} {status:<8} {seconds:>7.2f}  {result_summary(result)}")
        return "\n".join(lines)


def _plain(value: Any) -> Any:
    """`value` as JSON values, as `json` writes it: numpy scalars and arrays as numbers and
    lists, tuples as lists, enums and paths by their value."""
    if isinstance(value, dict):
        return {(str(k) if isinstance(k, str) else k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return float(value)
    if isinstance(value, str | Path):
        return str(value)
    return value


def gap_warnings(log: Log) -> list[str]:
    """One line per read topic with gaps longer than five median periods (a sensor that
    stopped, a clock jump): the estimators have no data from it there."""
    from amr_tool.datasets.mcap import summarize_times

    lines = []
    for name, topic in sorted(log.topics.items()):
        s = summarize_times(name, topic.msgtype, topic.log_time_ns)
        if s.gaps_over_5x_period:
            lines.append(
                f"topic {name}: {s.gaps_over_5x_period} gap(s) longer than five periods, the "
                f"longest {s.max_gap_s:.3f} s: no data from it there"
            )
    return lines


def read_inputs(
    log: Path, config: AnalysisConfig, progress: Progress | None = None
) -> tuple[AnalysisInputs, LogFacts]:
    """The log's topics as `AnalysisInputs`, and what the report needs from the log (the log
    itself is let go)."""
    from amr_tool.datasets.urdf_robot import ROBOT_DESCRIPTION_TOPIC
    from amr_tool.estimators.inputs import (
        has_robot_description_topic,
        inputs_from_log,
        robot_from_log,
        urdf_from_text,
    )

    say = progress if progress is not None else (lambda _: None)
    say(f"reading {log} ...")
    t0 = time.perf_counter()
    data, assignment = read_assigned(log, config)
    read_s = time.perf_counter() - t0
    urdf = config.urdf
    if (
        urdf is None
        and config.robot is None
        and has_robot_description_topic(data.topic_types)
        and robot_from_log(data) is None
    ):
        # before the inputs: the URDF's IMU link is one of the IMU mount's sources
        from amr_tool.datasets.mcap import first_string

        urdf = urdf_from_text(first_string(log, ROBOT_DESCRIPTION_TOPIC), str(log))
    inputs = inputs_from_log(
        data,
        config.robot,
        assignment.topic_map(config.topic_map),
        reference_topic=config.reference_topic,
        reference_time_offset_s=config.reference_time_offset_s,
        urdf=urdf,
        strict_frames=config.strict_frames,
    )
    say(f"read {sum(len(t) for t in data.topics.values())} messages in {read_s:.2f} s")
    facts = LogFacts(
        read_s=read_s,
        warnings=(
            *data.warnings,
            *gap_warnings(data),
            *(f.warning for f in inputs.sensor_frames if f.warning is not None),
        ),
        damage="; ".join(data.warnings) if data.damaged else None,
        robot_name=inputs.robot.name if inputs.robot is not None else None,
        robot_from_log=inputs.robot is not None,
        truth=Planar.from_odometry(inputs.true_odom) if inputs.true_odom is not None else None,
        topics=assignment,
        urdf=inputs.urdf.to_metrics() if inputs.urdf is not None else None,
        sensor_frames=inputs.sensor_frames,
    )
    return inputs, facts


def read_assigned(
    log: str | Path,
    config: AnalysisConfig,
    canonical: Sequence[str] | None = None,
    skip_fields: Iterable[str] | None = None,
) -> tuple[Log, TopicAssignment]:
    """The log's `canonical` topics (default all, under `config.topic_map`'s names), then, when
    some are absent, the topics found for them by message type (`inputs.discover_topics`; a
    second read, of those candidates only, which also gives the JointStates' joint names).

    skip_fields : as `read_log`'s; default `inputs.UNREAD_FIELDS`.
    """
    from amr_tool.datasets.mcap import read_log
    from amr_tool.estimators.inputs import (
        UNREAD_FIELDS,
        canonical_topics,
        discover_topics,
        discovery_candidates,
    )

    wanted = tuple(canonical) if canonical is not None else canonical_topics()
    skip = tuple(skip_fields) if skip_fields is not None else UNREAD_FIELDS
    topic_map = config.topic_map
    read = [topic_map.actual(t) for t in wanted]
    if canonical is None and config.reference_topic is not None:
        read.append(config.reference_topic)  # --reference: read under its own name
    data = read_log(log, read, skip_fields=skip)
    candidates = sorted(
        {
            t
            for c, ts in discovery_candidates(data.topic_types, topic_map).items()
            if c in wanted
            for t in ts
        }
    )
    options = config.ekf_options
    urdf = config.urdf
    wheel_joints = (
        options.right_joint
        or (urdf.right.joint if urdf is not None else topics.drive_joint(Wheel.RIGHT_DRIVE)),
        options.left_joint
        or (urdf.left.joint if urdf is not None else topics.drive_joint(Wheel.LEFT_DRIVE)),
    )
    if not candidates:
        return data, discover_topics(data.topic_types, topic_map, wheel_joints=wheel_joints)
    more = read_log(log, candidates, skip_fields=skip)
    joint_names = {
        t: d.names for t, d in more.topics.items() if d.msgtype == topics.JOINT_STATE_TYPE
    }
    assignment = discover_topics(
        data.topic_types, topic_map, wheel_joints=wheel_joints, joint_names=joint_names
    )
    found = {
        a: more.topics[a] for _, a, how in assignment.entries if how == "type" and a in more.topics
    }
    return dataclasses.replace(data, topics={**data.topics, **found}), assignment


def run_with_hooks(
    log: Path,
    config: AnalysisConfig,
    *,
    on_start: Callable[[AnalysisInputs, LogFacts], None] | None = None,
    on_result: OnResult | None = None,
    progress: Progress | None = None,
) -> Analysis:
    """`run` with `run_graph`'s hooks (`analyze_to_directory` writes and records through them);
    `on_start` also gets the log's facts. The timing has no "total" yet."""
    box: list[LogFacts] = []

    def load() -> AnalysisInputs:
        inputs, facts = read_inputs(log, config, progress)
        box.append(facts)
        return inputs

    def start(inputs: AnalysisInputs) -> None:
        if on_start is not None:
            on_start(inputs, box[0])

    ran = run_graph(
        load, estimator_graph(config), on_start=start, on_result=on_result, progress=progress
    )
    return Analysis(
        log=log,
        config=config,
        results=ran.results,
        facts=box[0],
        motion=ran.motion,
        timing_s={**ran.timing_s, "read_log": box[0].read_s},
    )


def run(log: Path, config: AnalysisConfig, *, progress: Progress | None = None) -> Analysis:
    """Every estimator of `config` over `log`, the results with their tables (in memory: an
    hour's are about 1 GB; `analyze_to_directory` streams them to files instead). A damaged
    log's readable part is analyzed (`Analysis.damaged`)."""
    started = time.perf_counter()
    analysis = run_with_hooks(log, config, progress=progress)
    timing = {**analysis.timing_s, "total": time.perf_counter() - started}
    return dataclasses.replace(analysis, timing_s=timing)


def log_run_summary(log: str | Path, config: AnalysisConfig | None = None) -> dict[str, Any]:
    """`estimators.run_summary.run_summary` of a log (reads only the topics it needs)."""
    from amr_tool.estimators.inputs import inputs_from_log
    from amr_tool.estimators.run_summary import run_summary

    config = config if config is not None else AnalysisConfig()
    wanted = [getattr(topics, name) for name in SUMMARY_TOPICS]
    data, assignment = read_assigned(log, config, wanted, skip_fields=())
    return run_summary(inputs_from_log(data, config.robot, assignment.topic_map(config.topic_map)))


def topic_rates_hz(log: str | Path) -> dict[str, float]:
    """Message rate of every topic (from a scan that decodes nothing), by topic name."""
    from amr_tool.datasets.mcap import scan_log

    return {t.topic: t.rate_hz for t in scan_log(log).topics}


def result_summary(result: EstimatorResult) -> str:
    """One line on a result for the console: the skip reason, the EKF's gating, ATE and NEES,
    com's CoM and payload, replay's verdict, else the first few scalar metrics."""
    from amr_tool.estimators.com import ComResult
    from amr_tool.estimators.ekf import EkfResult
    from amr_tool.estimators.replay import ReplayResult

    if result.skipped is not None:
        return result.skipped
    if isinstance(result, EkfResult):
        return _ekf_summary(result)
    if isinstance(result, ReplayResult):
        return _replay_summary(result)
    if isinstance(result, ComResult):
        return _com_summary(result)
    return _scalars(result.to_metrics())


def _scalars(metrics: dict[str, Any], limit: int = 4) -> str:
    parts = []
    for key, value in metrics.items():
        if isinstance(value, bool) or not isinstance(value, int | float):
            continue
        parts.append(f"{key}={value:.4g}")
        if len(parts) == limit:
            break
    return ", ".join(parts)


def _replay_summary(result: ReplayResult) -> str:
    cmp = result.comparison
    assert cmp is not None
    if cmp.reproduced:
        return f"reproduced the logged torques exactly over {cmp.n_steps} steps"
    return (
        f"diverged first at t={cmp.first_divergence_t_s:.3f} s "
        f"(max |diff| {cmp.max_abs_diff_nm:.3g} N m over {cmp.n_steps} steps)"
    )


def _com_summary(result: ComResult) -> str:
    est = result.estimate
    assert est is not None
    com, std = est.com_m, est.com_std_m
    text = (
        f"CoM x {com[0] * 1e3:.1f} ± {std[0] * 1e3:.1f} mm, y {com[1] * 1e3:.1f} ± "
        f"{std[1] * 1e3:.1f} mm ({result.source} windows), "
        f"payload {est.payload_mass_kg:.1f} kg"
    )
    error = result.fits.get(result.source, {}).get("com_error_xy_m")
    if error is not None:
        text += f", error vs truth {error * 1e3:.1f} mm"
    return text


def _ekf_summary(result: EkfResult) -> str:
    rejected = sum(result.rejected_by_gate.values())
    text = f"mode={result.config['mode']}, gated={rejected}"
    if result.trajectory:
        # origin-aligned when computed, else the first alignment that ran (--align)
        ran = [
            a
            for name in ("ekf", "smoother", "dead_reckoning")
            for a, ate in result.trajectory.get(name, {}).get("ate", {}).items()
            if "rmse_m" in ate
        ]
        alignment = "origin" if "origin" in ran else (ran[0] if ran else "origin")
        parts = []
        for name in ("ekf", "smoother", "dead_reckoning"):
            ate = result.trajectory.get(name, {}).get("ate", {}).get(alignment)
            if ate and "rmse_m" in ate:
                parts.append(f"{name} {ate['rmse_m']:.3f} m")
        against = ""
        if result.trajectory_reference is not None:
            against = f" vs {result.trajectory_reference['topic']}"
        text += f", ATE ({alignment}-aligned{against}) " + " / ".join(parts)
    if result.nees is not None:
        smoother = result.nees[1]
        text += f", NEES {smoother.mean:.2f} (dof {smoother.dof})"
    return text

"""An analysis's files: tables (Parquet, CSV), trajectories (TUM), metrics.json, the .rrd.

`analyze_to_directory` is the whole `amr-tool analyze` use case: it streams every table and
trajectory to the directory on one background thread as soon as its result exists, so the
files overlap the later estimators and the rerun export, and writes metrics.json last (its
presence marks the outputs complete). `write_outputs` writes an `Analysis` that `run` kept in
memory; `write_log_recording` the .rrd of a log alone, without estimators (`amr-tool view`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Any

from amr_tool.errors import UsageError
from amr_tool.estimators.analysis.config import AnalysisConfig, EstimatorName
from amr_tool.estimators.analysis.graph import Progress
from amr_tool.estimators.analysis.pipeline import METRICS_NAME, Analysis, LogFacts, run_with_hooks
from amr_tool.estimators.base import AnalysisInputs, EstimatorResult, Motion
from amr_tool.estimators.ekf import EkfResult, motion_frame
from amr_tool.estimators.metrics import Planar

if TYPE_CHECKING:
    from amr_tool.datasets.outputs import OutputDirectory
    from amr_tool.datasets.recording_inputs import RecordingSummary
    from amr_tool.estimators.analysis.recording import RecordingBuilder

# Tables with one row per log sample are Parquet only: as CSV a long log's are gigabytes and
# take longer to write than the analysis (docs/PERFORMANCE.md). Summary tables (windows,
# segments, coefficients) are written as CSV too.
SAMPLE_TABLES = frozenset(
    {
        "ekf_filter",
        "ekf_smoother",
        "ekf_dead_reckoning",
        "dissipative_samples",
        "caster_angles",
        "replay_torques",
    }
)
# Tables queued for writing but not yet written are held in memory: beyond this much the main
# thread waits for the writer before its next estimator (an hour's EKF tables alone are 0.4 GB,
# and the caster's transients come on top; docs/PERFORMANCE.md "Memory").
MAX_PENDING_WRITE_BYTES = 192 * 2**20


class BackgroundWriter:
    """Output files written on one background thread while the main thread goes on.

    Writing is mostly pyarrow encoding and compression, float formatting and fsync, which
    release the GIL, so on two cores the writing of an hour's tables (~5 s) overlaps the later
    estimators and the rerun export instead of adding to them (docs/PERFORMANCE.md). One
    thread: files are written in the order they were submitted. `throttle` bounds the memory
    held by the queue; `drain` waits for all and re-raises the first failure.
    """

    def __init__(self) -> None:
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="amr-tool-writer")
        self._queued: list[tuple[Future[Any], int]] = []  # (future, bytes it holds)

    def submit(self, fn: Callable[..., Any], /, *args: Any, nbytes: int = 0, **kwargs: Any) -> None:
        self._queued.append((self._pool.submit(fn, *args, **kwargs), nbytes))

    def throttle(self, max_pending_bytes: int = MAX_PENDING_WRITE_BYTES) -> None:
        """Wait, oldest first, until the unwritten tables hold at most `max_pending_bytes`."""
        for future, _ in self._queued:
            pending = sum(n for f, n in self._queued if not f.done())
            if pending <= max_pending_bytes:
                return
            future.exception()  # waits; a failure is re-raised by drain

    def drain(self) -> None:
        try:
            for future, _ in self._queued:
                future.result()
        finally:
            self._queued.clear()

    def close(self) -> None:
        """Wait for what is queued (also after a failure elsewhere: no half-written state)."""
        self._pool.shutdown(wait=True, cancel_futures=False)


def submit_tables(
    writer: BackgroundWriter, directory: OutputDirectory, result: EstimatorResult
) -> None:
    """Every table of `result` as `<estimator>_<table>` (Parquet; CSV too unless per sample)."""
    for table_name, df in result.tables().items():
        stem = f"{result.name}_{table_name}"
        nbytes = int(df.memory_usage(index=False, deep=False).sum())
        writer.submit(directory.write_table, stem, df, csv=stem not in SAMPLE_TABLES, nbytes=nbytes)


def submit_trajectories(
    writer: BackgroundWriter,
    directory: OutputDirectory,
    ekf_result: EkfResult,
    motion: Motion,
    truth: Planar | None,
) -> None:
    """TUM files of the filter, smoother (= motion), dead reckoning and the ground truth."""
    assert ekf_result.filter is not None and ekf_result.dead_reckoning is not None
    filtered = motion_frame(ekf_result.filter)  # one pose per stamp
    dr = ekf_result.dead_reckoning
    poses = {
        "ekf_filter.tum": Planar.from_frame(filtered),
        "ekf_smoother.tum": Planar(
            t_ns=motion.t_ns, x_m=motion.x_m, y_m=motion.y_m, yaw_rad=motion.yaw_rad
        ),
        "dead_reckoning.tum": Planar.from_frame(dr),
    }
    for name, p in poses.items():
        writer.submit(
            directory.write_tum, name, p.t_ns, p.x_m, p.y_m, p.yaw_rad, nbytes=32 * len(p)
        )
    if truth is not None:
        writer.submit(
            directory.write_tum, "ground_truth.tum", truth.t_ns, truth.x_m, truth.y_m, truth.yaw_rad
        )


def _submit_result(
    writer: BackgroundWriter,
    directory: OutputDirectory,
    result: EstimatorResult,
    motion: Motion | None,
    truth: Planar | None,
) -> None:
    submit_tables(writer, directory, result)
    if isinstance(result, EkfResult) and result.skipped is None and motion is not None:
        submit_trajectories(writer, directory, result, motion, truth)


def write_outputs(analysis: Analysis, out_dir: Path, *, protect: Sequence[Path] = ()) -> None:
    """Write `analysis` (from `run`, with its tables) to `out_dir`: every table and
    trajectory, then metrics.json. `protect`: files the outputs must not replace (the log)."""
    from amr_tool.datasets.outputs import OutputDirectory

    if analysis.tables_released:
        raise ValueError("this Analysis let go of its tables (analyze_to_directory wrote them)")
    with OutputDirectory(out_dir, protect=[analysis.log, *protect]) as directory:
        directory.discard(METRICS_NAME)
        writer = BackgroundWriter()
        try:
            for result in analysis.results.values():
                _submit_result(writer, directory, result, analysis.motion, analysis.facts.truth)
            writer.drain()
        finally:
            writer.close()
        directory.write_json(METRICS_NAME, analysis.report())


def analyze_to_directory(
    log: Path,
    out_dir: Path,
    config: AnalysisConfig,
    *,
    rrd: Path | None = None,
    progress: Progress | None = None,
) -> Analysis:
    """Analyze `log` into `out_dir` (and the recording into `rrd`): the `amr-tool analyze` use
    case. The result keeps no tables (they are in the files).

    A damaged log does not raise: its readable part is analyzed and `Analysis.damaged` is
    set. Any other `AmrToolError` propagates; metrics.json is then not written.
    """
    from amr_tool.datasets.outputs import OutputDirectory

    say = progress if progress is not None else (lambda _: None)
    started = time.perf_counter()
    if rrd is not None and rrd.resolve() == log.resolve():
        raise UsageError(f"--rrd {rrd} is the input log; choose another file name.")
    selected = set(config.only)
    with OutputDirectory(out_dir, protect=[log]) as directory:
        # metrics.json is written last and marks the outputs complete: drop an earlier run's,
        # so a run killed midway leaves no complete-looking mix of old and new files.
        directory.discard(METRICS_NAME)
        builder: RecordingBuilder | None = None
        truth: Planar | None = None
        writer = BackgroundWriter()
        try:

            def on_start(inputs: AnalysisInputs, facts: LogFacts) -> None:
                """The recording's part from the log, while the EKF runs on its thread."""
                nonlocal builder, truth
                truth = facts.truth
                if rrd is not None:
                    from amr_tool.estimators.analysis.recording import (
                        RecordingBuilder,
                        plain_body_for,
                    )

                    # Without a six-mount description: its URDF, or a box on two wheels.
                    options = config.ekf_options
                    body = plain_body_for(inputs, options.wheel_radius_m, options.half_track_m)
                    builder = RecordingBuilder(inputs, body=body)

            def on_result(result: EstimatorResult, motion: Motion | None) -> EstimatorResult:
                """Queue the result's files, hand it to the recording, keep it without tables."""
                if EstimatorName(result.name) in selected:
                    _submit_result(writer, directory, result, motion, truth)
                if builder is not None:
                    builder.add(result)
                writer.throttle()
                return result.without_tables()

            analysis = run_with_hooks(
                log, config, on_start=on_start, on_result=on_result, progress=progress
            )
            timing = dict(analysis.timing_s)
            summary = None
            if builder is not None and rrd is not None:
                from amr_tool.datasets.rerun_recording import write_recording

                t0 = time.perf_counter()
                recording, builder = builder.build(analysis.motion), None
                analysis = dataclasses.replace(analysis, motion=None)
                say(f"writing {rrd} ...")
                summary = write_recording(rrd, recording)
                del recording
                timing["rerun_export"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            say(f"writing {out_dir} ...")
            writer.drain()
            # what the output writing added after the last estimator and the export
            timing["write_outputs_wait"] = time.perf_counter() - t0
        finally:
            writer.close()
        timing["total"] = time.perf_counter() - started
        analysis = dataclasses.replace(
            analysis, motion=None, timing_s=timing, tables_released=True, recording=summary
        )
        directory.write_json(METRICS_NAME, analysis.report())
    return analysis


def write_log_recording(
    log_path: Path, rrd: Path, robot_path: Path | None, *, progress: Progress
) -> tuple[RecordingSummary, bool]:
    """The recording of what the log alone shows, written to `rrd`, and whether the log was
    damaged. robot_path : a robot description for a log without one (else its
    /robot_description URDF, or a plain body, is drawn). `progress` gets a line per reader
    warning and one on the fallback."""
    from amr_tool.datasets import topics
    from amr_tool.datasets.mcap import first_string, read_log
    from amr_tool.datasets.rerun_recording import write_recording
    from amr_tool.datasets.robot import load_robot
    from amr_tool.datasets.urdf_robot import ROBOT_DESCRIPTION_TOPIC
    from amr_tool.estimators.analysis.recording import recording_inputs_from_log
    from amr_tool.estimators.inputs import (
        canonical_topics,
        has_robot_description_topic,
        inputs_from_log,
        urdf_from_text,
    )

    log = read_log(log_path, topics=canonical_topics())
    for warning in log.warnings:
        progress(f"warning: {warning}")
    robot = load_robot(robot_path) if robot_path is not None else None
    inputs = inputs_from_log(log, robot, topics.TopicMap())
    if inputs.robot is None:
        if has_robot_description_topic(log.topic_types):
            text = first_string(log_path, ROBOT_DESCRIPTION_TOPIC)
            inputs = dataclasses.replace(inputs, urdf=urdf_from_text(text, str(log_path)))
        what = "its URDF" if inputs.urdf is not None else "a plain body on two wheels"
        progress(f"{log_path} carries no robot description: showing {what}")
    return write_recording(rrd, recording_inputs_from_log(inputs)), log.damaged

"""`amr-tool analyze`: run the estimators over a log and write their results to a directory."""

from __future__ import annotations

import dataclasses
import importlib
import time
from pathlib import Path
from typing import Any

import click

from amr_tool.errors import UsageError

ESTIMATORS = ("ekf", "com", "dissipative", "caster", "replay")
# Tables with one row per log sample are Parquet only: as CSV they were 1.1 GB and 15 s of an
# hour-long analyze (docs/PERFORMANCE.md). Summary tables (windows, segments, coefficients)
# are written as CSV too.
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

# Fields no estimator and no recording panel reads: left out by the reader (an hour's
# Odometry and Imu covariances are 0.7 GB of memory; the IMU's orientation, the out-of-plane
# rates and accelerations and the odometry's out-of-plane components another ~75 MB). The
# robot is planar: yaw comes from the odometry's quaternion, rates about z, accelerations in x-y.
UNREAD_FIELDS = (
    "pose.covariance",
    "twist.covariance",
    "orientation_covariance",
    "angular_velocity_covariance",
    "linear_acceleration_covariance",
    "orientation.x",
    "orientation.y",
    "orientation.z",
    "orientation.w",
    "angular_velocity.x",
    "angular_velocity.y",
    "linear_acceleration.z",
    "pose.pose.position.z",
    "twist.twist.linear.y",
    "twist.twist.linear.z",
    "twist.twist.angular.x",
    "twist.twist.angular.y",
)


def _gap_warnings(data: Any) -> list[str]:
    """One line per read topic with gaps longer than five median periods (a sensor that
    stopped, a clock jump): the estimators have no data from it there."""
    from amr_tool.datasets.mcap_log import summarize_times

    lines = []
    for name, topic in sorted(data.topics.items()):
        s = summarize_times(name, topic.msgtype, topic.log_time_ns)
        if s.gaps_over_5x_period:
            lines.append(
                f"topic {name}: {s.gaps_over_5x_period} gap(s) longer than five periods, the "
                f"longest {s.max_gap_s:.3f} s: no data from it there"
            )
    return lines


def _progress(message: str) -> None:
    click.echo(f"analyze: {message}", err=True)


def _parse_only(value: str | None) -> tuple[str, ...]:
    if not value:
        return ESTIMATORS
    names = tuple(n.strip() for n in value.split(",") if n.strip())
    unknown = [n for n in names if n not in ESTIMATORS]
    if unknown or not names:
        raise UsageError(
            f"--only {value!r}: unknown estimator {unknown[0] if unknown else '(none)'}; "
            f"choose from {', '.join(ESTIMATORS)}, comma separated."
        )
    return tuple(n for n in ESTIMATORS if n in names)


def _scalars(metrics: dict[str, Any], limit: int = 4) -> str:
    parts = []
    for key, value in metrics.items():
        if isinstance(value, bool) or not isinstance(value, int | float):
            continue
        parts.append(f"{key}={value:.4g}")
        if len(parts) == limit:
            break
    return ", ".join(parts)


def _replay_summary(metrics: dict[str, Any]) -> str:
    if metrics["reproduced"]:
        return f"reproduced the logged torques exactly over {metrics['n_steps']} steps"
    return (
        f"diverged first at t={metrics['first_divergence_t_s']:.3f} s "
        f"(max |diff| {metrics['max_abs_diff_nm']:.3g} N m over {metrics['n_steps']} steps)"
    )


def _com_summary(metrics: dict[str, Any]) -> str:
    com, std = metrics.get("com_m"), metrics.get("com_std_m")
    if not com or not std:
        return _scalars(metrics)
    text = (
        f"CoM x {com[0] * 1e3:.1f} ± {std[0] * 1e3:.1f} mm, y {com[1] * 1e3:.1f} ± "
        f"{std[1] * 1e3:.1f} mm ({metrics.get('from', '?')} windows), "
        f"payload {metrics.get('payload_mass_kg', float('nan')):.1f} kg"
    )
    error = metrics.get(str(metrics.get("from")), {}).get("com_error_xy_m")
    if error is not None:
        text += f", error vs truth {error * 1e3:.1f} mm"
    return text


def _ekf_summary(metrics: dict[str, Any]) -> str:
    traj = metrics.get("trajectory")
    rejected = sum(metrics.get("rejected_by_gate", {}).values())
    text = f"mode={metrics['config']['mode']}, gated={rejected}"
    if traj:
        parts = []
        for name in ("ekf", "smoother", "dead_reckoning"):
            ate = traj.get(name, {}).get("ate", {}).get("origin")
            if ate:
                parts.append(f"{name} {ate['rmse_m']:.3f} m")
        text += ", ATE (origin-aligned) " + " / ".join(parts)
    nees = metrics.get("nees", {}).get("smoother")
    if nees:
        text += f", NEES {nees['mean']:.2f} (dof {nees['dof']})"
    return text


# Tables queued for writing but not yet written are held in memory: beyond this much the main
# thread waits for the writer before its next estimator (an hour's EKF tables alone are 0.4 GB,
# and the caster's transients come on top; docs/PERFORMANCE.md "Memory").
MAX_PENDING_WRITE_BYTES = 192 * 2**20


class _BackgroundWriter:
    """Output files written on one background thread while the main thread goes on.

    Writing is mostly pyarrow encoding and compression, float formatting and fsync, which
    release the GIL, so on two cores the writing of an hour's tables (~5 s) overlaps the later
    estimators and the rerun export instead of adding to them (docs/PERFORMANCE.md). One
    thread: files are written in the order they were submitted. `throttle` bounds the memory
    held by the queue; `drain` waits for all and re-raises the first failure.
    """

    def __init__(self) -> None:
        from concurrent.futures import ThreadPoolExecutor

        self._pool = ThreadPoolExecutor(1, thread_name_prefix="amr-tool-writer")
        self._queued: list[tuple[Any, int]] = []  # (future, bytes it holds)

    def submit(self, fn: Any, /, *args: Any, nbytes: int = 0, **kwargs: Any) -> None:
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


def _submit_tables(writer: _BackgroundWriter, directory: Any, result: Any) -> None:
    for table_name, df in result.tables.items():
        stem = f"{result.name}_{table_name}"
        nbytes = int(df.memory_usage(index=False, deep=False).sum())
        writer.submit(directory.write_table, stem, df, csv=stem not in SAMPLE_TABLES, nbytes=nbytes)


def _submit_trajectories(
    writer: _BackgroundWriter, directory: Any, ekf_result: Any, motion: Any, truth: Any
) -> None:
    """TUM files of the filter, smoother (= motion), dead reckoning and the ground truth
    (`truth`: a `metrics.Planar`, or None)."""
    from amr_tool.estimators.ekf import motion_frame

    frames = {
        "ekf_filter.tum": motion_frame(ekf_result.tables["filter"]),  # one pose per stamp
        "ekf_smoother.tum": motion,
        "dead_reckoning.tum": ekf_result.tables["dead_reckoning"],
    }
    for name, df in frames.items():
        writer.submit(
            directory.write_tum,
            name,
            df["t_ns"],
            df["x_m"],
            df["y_m"],
            df["yaw_rad"],
            nbytes=32 * len(df),
        )
    if truth is not None:
        writer.submit(
            directory.write_tum, "ground_truth.tum", truth.t_ns, truth.x_m, truth.y_m, truth.yaw_rad
        )


def _only_fields(inputs: Any, keep: Any) -> Any:
    """`inputs` with every topic field not in `keep` emptied (robot and metadata stay)."""
    empty = {
        f.name: (f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        for f in dataclasses.fields(inputs)
        if f.name not in keep and f.name not in ("robot", "scenario", "controller", "run")
    }
    return dataclasses.replace(inputs, **empty)


def _timed(fn: Any, /, *args: Any, **kwargs: Any) -> tuple[Any, float]:
    t0 = time.perf_counter()
    return fn(*args, **kwargs), time.perf_counter() - t0


def _run_estimators(
    load_inputs: Any,
    only: tuple[str, ...],
    ekf_options: Any,
    compiled: bool,
    on_start: Any = None,
    on_result: Any = None,
) -> tuple[dict[str, Any], dict[str, float], Any]:
    """Every selected estimator; (results by name in ESTIMATORS order, seconds each, the
    motion the others got).

    `load_inputs()` gives the `AnalysisInputs`; this function holds the only reference to
    them, so it can let go of the topics the last estimator does not read (the caster reads
    three of fourteen: an hour's mount and contact wrenches alone are 0.26 GB).
    The EKF (motion for dissipative and caster; it runs even when --only leaves it out) runs
    on a worker thread (its compiled loops release the GIL and use a second thread of their
    own); `on_start(inputs)` runs beside it on the main thread. com and replay take no motion
    but run after it: beside it they bought no time (the EKF keeps both cores busy) and
    raised the peak memory (docs/PERFORMANCE.md "Memory").
    `on_result(result, motion)` is called on the main thread as each result is ready, the
    EKF's too; it returns the result to keep (analyze keeps them without their tables once
    those are queued for writing).
    """
    from concurrent.futures import ThreadPoolExecutor

    from amr_tool.estimators import caster, dissipative, ekf

    inputs = load_inputs()
    results: dict[str, Any] = {}
    timing: dict[str, float] = {}
    motion = None

    def keep(result: Any) -> Any:
        return on_result(result, motion) if on_result is not None else result

    def run_one(name: str) -> None:
        module = importlib.import_module(f"amr_tool.estimators.{name}")
        _progress(f"{name} ...")
        if name == "dissipative" and "com" in results:
            # com ignores the motion: its result is the one dissipative would compute
            result, timing[name] = _timed(
                module.run, inputs, motion=motion, com_result=results["com"]
            )
        else:
            result, timing[name] = _timed(module.run, inputs, motion=motion)
        results[name] = keep(result)

    _progress("ekf: filter, smoother, dead reckoning (on a worker thread) ...")
    with ThreadPoolExecutor(1, thread_name_prefix="amr-tool-ekf") as pool:
        implementation = (
            ekf.EkfImplementation.COMPILED if compiled else ekf.EkfImplementation.FILTERPY
        )
        ekf_future = pool.submit(
            _timed, ekf.run, inputs, options=ekf_options, implementation=implementation
        )
        if on_start is not None:
            on_start(inputs)
        ekf_result, timing["ekf"] = ekf_future.result()
        del ekf_future  # it holds the full result (an hour's EKF tables: 0.4 GB) otherwise
    if ekf_result.skipped is None:
        motion = ekf.motion_frame(ekf_result.tables["smoother"])
        _progress(f"ekf: {ekf_result.metrics['events']} measurements in {timing['ekf']:.2f} s")
    ekf_result = keep(ekf_result)
    if "ekf" in only:
        results["ekf"] = ekf_result
    if "com" in only:
        run_one("com")
    if "replay" in only:
        run_one("replay")
    if "com" in results:  # dissipative takes com's result and reads four topics
        inputs = _only_fields(inputs, dissipative.READS_GIVEN_COM | caster.READS)
    if "dissipative" in only:
        run_one("dissipative")
    if "caster" in only:
        inputs = _only_fields(inputs, caster.READS)
        run_one("caster")
    ordered = {name: results[name] for name in ESTIMATORS if name in results}
    return ordered, timing, motion


def _write_recording(rrd_file: Path, recording: Any) -> None:
    """The log and the estimators' results as a rerun recording (written atomically)."""
    from amr_tool.datasets.rerun_recording import write_recording

    _progress(f"writing {rrd_file} ...")
    summary = write_recording(rrd_file, recording)
    for entity, n in summary.dropped.items():
        click.echo(f"warning (rrd): {entity}: {n} non-finite samples left out", err=True)
    click.echo(f"wrote {rrd_file}; open it with: amr-tool view {rrd_file}  (--web for a browser)")


@click.command(name="analyze")
@click.argument("log", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option(
    "-o",
    "--output",
    "output_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Output directory (default: LOG's name with '_analysis', beside the log).",
)
@click.option(
    "--robot",
    "robot_file",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="Robot description TOML; overrides the one stored in the log's metadata.",
)
@click.option(
    "--topics",
    "topics_file",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="Topic map TOML: a [topics] table of canonical name = this log's name, "
    'e.g. "/imu/data" = "/imu".',
)
@click.option(
    "--only",
    default=None,
    help=f"Comma-separated estimators to run (default all: {','.join(ESTIMATORS)}).",
)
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
@click.option(
    "--ekf-option",
    "ekf_option",
    multiple=True,
    metavar="KEY=VALUE",
    help="Set an EKF tuning option (repeatable), e.g. encoder_slip_std_radps=0.3; "
    "see amr_tool.estimators.ekf.EkfOptions for the keys.",
)
@click.option(
    "--rrd",
    "rrd_file",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Also write a rerun recording of the log and the results (open: amr-tool view FILE).",
)
@click.option(
    "--reference-ekf",
    is_flag=True,
    help="Run the filterpy reference EKF instead of the compiled one (slow; for checking).",
)
def analyze(
    log: Path,
    output_dir: Path | None,
    robot_file: Path | None,
    topics_file: Path | None,
    only: str | None,
    wheel_radius_m: float | None,
    half_track_m: float | None,
    ekf_option: tuple[str, ...],
    reference_ekf: bool,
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
    """
    from amr_tool import __version__
    from amr_tool.cli.memory import return_freed_memory_promptly
    from amr_tool.datasets.mcap_log import read_log
    from amr_tool.datasets.outputs import OutputDirectory
    from amr_tool.datasets.robot import load_robot
    from amr_tool.datasets.topics import TopicMap
    from amr_tool.errors import DamagedLogError
    from amr_tool.estimators.ekf import EkfOptions, options_from_strings
    from amr_tool.estimators.inputs import canonical_topics, inputs_from_log, parse_topic_map

    started = time.perf_counter()
    return_freed_memory_promptly()
    selected = _parse_only(only)
    robot = load_robot(robot_file) if robot_file is not None else None
    topic_map = TopicMap()
    if topics_file is not None:
        topic_map = parse_topic_map(topics_file.read_text(encoding="utf-8"), str(topics_file))
    pairs: dict[str, str] = {}
    for item in ekf_option:
        key, sep, value = item.partition("=")
        if not sep:
            raise UsageError(f"--ekf-option {item!r}: write KEY=VALUE.")
        pairs[key.strip()] = value
    # Precedence: --ekf-option over --wheel-radius-m/--half-track-m over defaults.
    ekf_options = options_from_strings(
        pairs, EkfOptions(wheel_radius_m=wheel_radius_m, half_track_m=half_track_m)
    )
    out = output_dir if output_dir is not None else log.with_name(log.stem + "_analysis")

    if rrd_file is not None and rrd_file.resolve() == log.resolve():
        raise UsageError(f"--rrd {rrd_file} is the input log; choose another file name.")
    with OutputDirectory(out, protect=[log]) as directory:
        # metrics.json is written last and marks the outputs complete: drop an earlier run's,
        # so a run killed midway leaves no complete-looking mix of old and new files.
        directory.discard("metrics.json")
        facts: dict[str, Any] = {}

        def load_inputs() -> Any:
            """Read the log; keep what the report needs from it (the log itself is let go)."""
            _progress(f"reading {log} ...")
            t0 = time.perf_counter()
            wanted = [topic_map.actual(t) for t in canonical_topics()]
            data = read_log(log, wanted, skip_fields=UNREAD_FIELDS)
            facts["read_s"] = time.perf_counter() - t0
            inputs = inputs_from_log(data, robot, topic_map)
            n_messages = sum(len(t) for t in data.topics.values())
            _progress(f"read {n_messages} messages in {facts['read_s']:.2f} s")
            # The log's own warnings first: what the data lacks explains what the estimators say.
            facts["log_warnings"] = [*data.warnings, *_gap_warnings(data)]
            facts["damaged"], facts["log_message"] = data.damaged, "; ".join(data.warnings)
            facts["robot_name"] = inputs.robot.name if inputs.robot is not None else None
            facts["robot_from_log"] = inputs.robot is not None
            if inputs.true_odom is not None:
                from amr_tool.estimators.metrics import Planar

                facts["truth"] = Planar.from_odometry(inputs.true_odom)
            return inputs

        builder = None
        writer = _BackgroundWriter()
        try:

            def on_start(inputs: Any) -> None:
                """The recording's part from the log and replay's controller table, while the
                EKF runs on its thread."""
                nonlocal builder
                if rrd_file is not None:
                    from amr_tool.cli.rerun_export import RecordingBuilder
                    from amr_tool.datasets.robot import thesis_robot

                    # Without a robot description: the thesis robot's geometry.
                    fallback = None if inputs.robot is not None else thesis_robot()
                    builder = RecordingBuilder(inputs, robot=fallback)
                if "replay" in selected:
                    from amr_tool.estimators import replay

                    replay.prepare(inputs)

            def on_result(result: Any, motion: Any) -> Any:
                """Queue the result's files, hand it to the recording, keep it without tables."""
                if result.name in selected:
                    _submit_tables(writer, directory, result)
                    if result.name == "ekf" and result.skipped is None:
                        truth = facts.get("truth")
                        _submit_trajectories(writer, directory, result, motion, truth)
                if builder is not None:
                    builder.add(result)
                writer.throttle()
                return dataclasses.replace(result, tables={})

            results, timing, motion = _run_estimators(
                load_inputs,
                selected,
                ekf_options,
                compiled=not reference_ekf,
                on_start=on_start,
                on_result=on_result,
            )
            timing["read_log"] = facts["read_s"]
            log_warnings, damaged = facts["log_warnings"], facts["damaged"]
            if builder is not None and rrd_file is not None:
                t0 = time.perf_counter()
                recording, builder = builder.build(motion), None
                motion = None
                _write_recording(rrd_file, recording)
                del recording
                timing["rerun_export"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            _progress(f"writing {out} ...")
            writer.drain()
            # what the output writing added after the last estimator and the export
            timing["write_outputs_wait"] = time.perf_counter() - t0
        finally:
            writer.close()
        # The log's own warnings first: what the data lacks explains what the estimators say.
        warnings = {"log": log_warnings} if log_warnings else {}
        warnings.update({n: list(r.warnings) for n, r in results.items() if r.warnings})
        report = {
            "tool_version": __version__,
            "log": {"path": str(log), "damaged": damaged},
            "configuration": {
                "robot": facts["robot_name"],
                "robot_from": (
                    str(robot_file)
                    if robot_file is not None
                    else ("log metadata" if facts["robot_from_log"] else None)
                ),
                "topic_map": dict(topic_map.renames),
                "only": list(selected),
                "ekf_options": dataclasses.asdict(ekf_options),
                "ekf_implementation": "filterpy" if reference_ekf else "compiled",
            },
            "estimators": {n: r.metrics for n, r in results.items() if r.skipped is None},
            "skipped": {n: r.skipped for n, r in results.items() if r.skipped is not None},
            "warnings": warnings,
            "warning_count": sum(len(w) for w in warnings.values()),
            "timing_s": {**timing, "total": time.perf_counter() - started},
        }
        directory.write_json("metrics.json", report)

    for name, result in results.items():
        if result.skipped is not None:
            click.echo(f"{name}: skipped, {result.skipped}", err=True)
    click.echo(f"{'estimator':<12} {'status':<8} {'time_s':>7}  summary")
    for name, result in results.items():
        status = "skipped" if result.skipped else "ok"
        summary = result.skipped or (
            _ekf_summary(result.metrics)
            if name == "ekf"
            else _replay_summary(result.metrics)
            if name == "replay"
            else _com_summary(result.metrics)
            if name == "com"
            else _scalars(result.metrics)
        )
        click.echo(f"{name:<12} {status:<8} {timing.get(name, 0.0):>7.2f}  {summary}")
    for name, lines in warnings.items():
        for line in lines:
            click.echo(f"warning ({name}): {line}", err=True)
    click.echo(f"wrote {out}")
    if damaged:
        raise DamagedLogError(
            f"Log {log} is damaged ({facts['log_message']}); the results in {out} cover the "
            "readable part only. Re-record or repair the log for complete results."
        )

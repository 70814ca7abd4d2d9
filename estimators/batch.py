"""`amr-tool batch`: many logs (or runs that make their logs first) on a dask.distributed
cluster (docs/SCALING.md).

Each task runs in a worker process and calls the same `analyze_to_directory` as
`amr-tool analyze`, so per-log outputs are identical; it returns one fleet-table row. A task
never raises for a bad log: the row says what went wrong and the batch goes on. Runs that make
their log first (a sweep's simulations) get the function that makes it from the caller
(`make_log`), so this module needs no simulator.

Resume: a per-log output directory is *complete* when its metrics.json exists and its
``batch.json`` (written after metrics.json) records the input's size, mtime and SHA-256, all
equal to the input's now, and the same tool version and analysis configuration. Complete logs
are skipped; their row is read back from batch.json.
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
import time
import tomllib
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

from amr_tool.datasets.robot import WHEELS
from amr_tool.errors import AmrToolError, UsageError
from amr_tool.estimators.analysis import METRICS_NAME, AnalysisConfig

if TYPE_CHECKING:
    import pandas as pd

BATCH_NAME = "batch.json"
FLEET_NAME = "fleet.parquet"
SWEEP_TABLE = "sweep.parquet"
INSTALL_HINT = "pip install amr-tool[batch]"
# metrics.json fields that differ between two analyses of the same log with the same options.
RUN_SPECIFIC_FIELDS = ("timing_s",)


class DaskMissingError(AmrToolError):
    def __init__(self) -> None:
        super().__init__(
            "amr-tool batch needs dask.distributed, which is not installed. Install the batch "
            f"extra: {INSTALL_HINT}"
        )


def import_distributed() -> Any:
    try:
        import distributed
    except ModuleNotFoundError as exc:
        if exc.name in ("distributed", "dask"):
            raise DaskMissingError() from None
        raise
    return distributed


# --- finding logs and naming their outputs ------------------------------------------------


def discover_logs(spec: str) -> list[Path]:
    """Logs named by a directory (every *.mcap below it; a bag directory below it, one with
    metadata.yaml, is one log) or a glob pattern, sorted."""
    from amr_tool.datasets.mcap import is_bag_directory

    path = Path(spec)
    if is_bag_directory(path):
        logs = [path]
    elif path.is_dir():
        files = (p for p in path.rglob("*.mcap") if p.is_file())
        logs = sorted({p.parent if is_bag_directory(p.parent) else p for p in files})
    elif path.is_file():
        logs = [path]
    else:
        logs = sorted(Path(p) for p in glob.glob(spec, recursive=True) if Path(p).is_file())
    if not logs:
        raise UsageError(
            f"{spec!r} names no logs: give a directory holding *.mcap files or a glob such as "
            "'logs/**/*.mcap' (quoted, so the shell does not expand it)."
        )
    return logs


def output_names(logs: list[Path]) -> list[str]:
    """A unique directory name per log: its path below the logs' common parent, with '/' ->
    '__' and without '.mcap'."""
    resolved = [p.resolve() for p in logs]
    root = Path(os.path.commonpath([p.parent for p in resolved]))
    names = [str(p.relative_to(root).with_suffix("")).replace(os.sep, "__") for p in resolved]
    return names


# --- resume -------------------------------------------------------------------------------


def _size_mtime(path: Path) -> tuple[int, int]:
    """Size and latest mtime (ns) of a log's files (a bag directory's summed)."""
    from amr_tool.datasets.mcap import log_files

    stats = [f.stat() for f in log_files(path)]
    return sum(st.st_size for st in stats), max(st.st_mtime_ns for st in stats)


def fingerprint(path: Path) -> dict[str, Any]:
    """Size, mtime (ns) and SHA-256 of a log (a bag directory's files in bag order)."""
    from amr_tool.datasets.mcap import log_files

    size, mtime = _size_mtime(path)
    digest = hashlib.sha256()
    for file in log_files(path):
        with open(file, "rb") as f:
            for block in iter(lambda: f.read(1 << 22), b""):
                digest.update(block)
    return {"size_bytes": size, "mtime_ns": mtime, "sha256": digest.hexdigest()}


def _run_key(config: AnalysisConfig) -> dict[str, Any]:
    """What else must match for stored outputs to count: the tool version and the
    configuration."""
    from amr_tool import __version__

    return {"tool_version": __version__, "analysis_config": config.key()}


def completed_row(
    log: Path, out_dir: Path, config: AnalysisConfig | None = None
) -> dict[str, Any] | None:
    """The stored row if out_dir holds a complete analysis of this very log (same size, mtime
    and SHA-256), made by this tool version with the same configuration; else None."""
    record = out_dir / BATCH_NAME
    if not (out_dir / METRICS_NAME).is_file() or not record.is_file():
        return None
    try:
        stored = json.loads(record.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
    if stored.get("run") != _run_key(config or AnalysisConfig()):
        return None
    size, mtime = _size_mtime(log)
    inp = stored.get("input", {})
    if inp.get("size_bytes") != size or inp.get("mtime_ns") != mtime:
        return None
    if inp.get("sha256") != fingerprint(log)["sha256"]:
        return None
    row = stored.get("row")
    return dict(row) if isinstance(row, dict) else None


def _write_json_atomic(path: Path, obj: Any) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps(obj, indent=2, sort_keys=True) + "\n", encoding="utf-8")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


# --- one fleet row ------------------------------------------------------------------------


def _get(tree: Any, *keys: str | int) -> Any:
    for key in keys:
        if isinstance(key, int):
            if not isinstance(tree, list) or key >= len(tree):
                return None
        elif not isinstance(tree, dict) or key not in tree:
            return None
        tree = tree[key]
    return tree


def _log_facts(log: Path) -> dict[str, Any]:
    """Payload, controller and scenario as the log's metadata records them (no decoding)."""
    from amr_tool.datasets import topics
    from amr_tool.datasets.mcap import scan_log

    meta = scan_log(log).metadata
    facts: dict[str, Any] = {
        "scenario": None,
        "controller": None,
        "payload_kg": None,
        "payload_x_m": None,
        "payload_y_m": None,
    }
    robot_text = meta.get(topics.META_ROBOT, {}).get("toml")
    if robot_text:
        payload = tomllib.loads(robot_text).get("payload")
        facts["payload_kg"] = float(payload["mass_kg"]) if payload else 0.0
        if payload:
            facts["payload_x_m"], facts["payload_y_m"] = (float(v) for v in payload["position_m"])
    scen = meta.get(topics.META_SCENARIO, {}).get("json")
    if scen:
        facts["scenario"] = json.loads(scen).get("name")
    ctrl = meta.get(topics.META_CONTROLLER, {}).get("json")
    if ctrl:
        c = json.loads(ctrl)
        if c.get("kind") == "open_loop":
            facts["controller"] = "open_loop"
        elif "force_feedback" in c:
            facts["controller"] = "ff" if c["force_feedback"] else "noff"
    return facts


def fleet_row(report: dict[str, Any], run: dict[str, Any], facts: dict[str, Any]) -> dict[str, Any]:
    """The fleet table's columns from metrics.json, the run summary and the log's metadata."""
    est = report.get("estimators", {})
    row: dict[str, Any] = {
        "duration_s": run.get("duration_s"),
        "distance_m": run.get("distance_m"),
        "tracking_rmse_m": _get(run, "tracking", "rmse_m"),
        "tracking_rmse_x_m": _get(run, "tracking", "rmse_x_m"),
        "tracking_rmse_y_m": _get(run, "tracking", "rmse_y_m"),
        "tracking_rmse_yaw_rad": _get(run, "tracking", "rmse_yaw_rad"),
        "caster_flips": run.get("caster_flips"),
        "ekf_ate_se2_rmse_m": _get(est, "ekf", "trajectory", "ekf", "ate", "se2", "rmse_m"),
        "smoother_ate_se2_rmse_m": _get(
            est, "ekf", "trajectory", "smoother", "ate", "se2", "rmse_m"
        ),
        "dead_reckoning_ate_se2_rmse_m": _get(
            est, "ekf", "trajectory", "dead_reckoning", "ate", "se2", "rmse_m"
        ),
        "smoother_nees_mean": _get(est, "ekf", "nees", "smoother", "mean"),
        "com_x_m": _get(est, "com", "com_m", 0),
        "com_y_m": _get(est, "com", "com_m", 1),
        "com_z_m": _get(est, "com", "com_m", 2),
        "total_mass_kg": _get(est, "com", "total_mass_kg"),
        "payload_mass_estimate_kg": _get(est, "com", "payload_mass_kg"),
        **facts,
        "warning_count": report.get("warning_count"),
        "damaged": _get(report, "log", "damaged"),
    }
    for wheel in WHEELS:
        row[f"rolling_resistance_{wheel.label}"] = _get(
            est, "dissipative", "coefficients", wheel.label, "mean"
        )
    return row


def analyze_task(
    log: str, out_dir: str, config: AnalysisConfig, expect: str | None, resume: bool
) -> dict[str, Any]:
    """Analyze one log into out_dir (unless complete), check it if an expectation file is
    given, and return its fleet row. Runs on a worker; never raises for a bad log."""
    from amr_tool.estimators.analysis import analyze_to_directory, log_run_summary, topic_rates_hz
    from amr_tool.estimators.checks import (
        Status,
        check_context,
        evaluate,
        parse_expectations,
    )

    started, cpu0 = time.perf_counter(), time.process_time()
    log_p, out_p = Path(log), Path(out_dir)
    base: dict[str, Any] = {"log": log, "output_dir": out_dir, "worker_pid": os.getpid()}
    try:
        if resume:
            row = completed_row(log_p, out_p, config)
            if row is not None:
                return {**row, **base, "status": "skipped_complete", "wall_s": 0.0, "cpu_s": 0.0}
        fp = fingerprint(log_p)
        analysis = analyze_to_directory(log_p, out_p, config)
        report = analysis.report()
        run = log_run_summary(log_p, config)
        row = {**fleet_row(report, run, _log_facts(log_p))}
        row.update({"checks_total": None, "checks_failed": None, "error": None})
        if expect is not None:
            exp = parse_expectations(Path(expect).read_text(encoding="utf-8"), expect)
            results = evaluate(exp, check_context(report, run), topic_rates_hz(log_p))
            row["checks_total"] = len(results)
            row["checks_failed"] = sum(r.status is Status.FAIL for r in results)
        row["status"] = "damaged" if analysis.damaged else "ok"
        if analysis.damaged:
            row["error"] = analysis.damaged_log_error(out_p).message
        _write_json_atomic(out_p / BATCH_NAME, {"input": fp, "run": _run_key(config), "row": row})
    except AmrToolError as exc:
        row = {"status": "error", "error": exc.message}
    except Exception as exc:  # a bug in one log's analysis must not stop the fleet
        last = traceback.format_exception_only(type(exc), exc)[-1].strip()
        row = {"status": "error", "error": f"internal error (a bug; please report): {last}"}
    timing = {"wall_s": time.perf_counter() - started, "cpu_s": time.process_time() - cpu0}
    return {**row, **base, **timing}


# --- the cluster --------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class ClusterSpec:
    """scheduler: a tcp://HOST:PORT address, or None for a LocalCluster of `workers` worker
    processes (default: one per CPU), one thread each (the estimators hold the GIL).
    process_setup: called in the worker process before every task (process-wide settings
    such as the allocator's, which the caller owns); a module-level function."""

    scheduler: str | None = None
    workers: int | None = None
    process_setup: Callable[[], object] | None = None


def _task(
    setup: Callable[[], object] | None, fn: Callable[..., dict[str, Any]], *args: Any
) -> dict[str, Any]:
    if setup is not None:
        setup()
    return fn(*args)


class Cluster:
    """A dask.distributed Client on a LocalCluster or an existing scheduler (context manager)."""

    def __init__(self, spec: ClusterSpec) -> None:
        self.spec = spec
        self._cluster: Any = None
        self.client: Any = None

    def __enter__(self) -> Cluster:
        distributed = import_distributed()
        if self.spec.scheduler is not None:
            try:
                self.client = distributed.Client(self.spec.scheduler, timeout="20s")
            except OSError as exc:
                raise UsageError(
                    f"--scheduler {self.spec.scheduler}: cannot connect ({exc}). Start one with "
                    "`dask scheduler` and workers with `dask worker ADDRESS` (docs/SCALING.md)."
                ) from None
        else:
            import dask

            n = self.spec.workers or os.cpu_count() or 1
            # dask's nanny sets MALLOC_TRIM_THRESHOLD_=65536, which also fixes glibc's mmap
            # threshold: every large array is then mmap'ed and unmapped again. Measured on a
            # 5-minute log: 10-20x the page faults and 10-15 % more CPU per analysis.
            with dask.config.set(
                {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}
            ):
                self._cluster = distributed.LocalCluster(
                    n_workers=n,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=":0",  # a free port: never clash with a running cluster
                    silence_logs=40,  # logging.ERROR
                )
            self.client = distributed.Client(self._cluster)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.client is not None:
            self.client.close()
        if self._cluster is not None:
            self._cluster.close()

    @property
    def worker_count(self) -> int:
        return len(self.client.scheduler_info()["workers"])

    def map_unordered(
        self, fn: Callable[..., dict[str, Any]], calls: list[tuple[Any, ...]]
    ) -> Iterable[dict[str, Any]]:
        """Submit fn(*args) for each args and yield results as they finish."""
        distributed = import_distributed()
        setup = self.spec.process_setup
        futures = [self.client.submit(_task, setup, fn, *args, pure=False) for args in calls]
        for future in distributed.as_completed(futures):
            yield future.result()


def run_analyze_batch(
    logs: list[Path],
    out: Path,
    config: AnalysisConfig,
    cluster: ClusterSpec,
    *,
    expect: Path | None = None,
    resume: bool = True,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> pd.DataFrame:
    """Analyze `logs` on the cluster into out/<name>/; write out/fleet.parquet; return the
    fleet table (a DataFrame, one row per log, in the order of `logs`)."""
    import pandas as pd

    out.mkdir(parents=True, exist_ok=True)
    calls = []
    for log, name in zip(logs, output_names(logs), strict=True):
        beside = log.with_name(log.stem + ".expect.toml")
        exp = expect if expect is not None else (beside if beside.is_file() else None)
        calls.append((str(log), str(out / name), config, None if exp is None else str(exp), resume))
    rows = []
    with Cluster(cluster) as c:
        for row in c.map_unordered(analyze_task, calls):
            rows.append(row)
            if on_row is not None:
                on_row(row)
    order = {str(log): i for i, log in enumerate(logs)}
    rows.sort(key=lambda r: order[r["log"]])
    table = pd.DataFrame(rows)
    table.to_parquet(out / FLEET_NAME, index=False)
    return table


# --- sweeps: runs whose logs the batch makes --------------------------------------------


class BatchRun(Protocol):
    """A run whose log the batch makes before analyzing it (e.g. `sim.sweep.SweepRun`):
    its id and the values that define it (the table's sweep.<name> columns)."""

    @property
    def run_id(self) -> str: ...

    @property
    def values(self) -> Mapping[str, Any]: ...


RunT = TypeVar("RunT", bound=BatchRun)


def make_and_analyze_task(
    make_log: Callable[[RunT, Path], None],
    run: RunT,
    out_dir: str,
    config: AnalysisConfig,
    resume: bool,
) -> dict[str, Any]:
    """make_log(run, out_dir/<run_id>.mcap) unless its analysis is complete, then analyze it
    like `analyze_task`. Runs on a worker; never raises for a bad run."""
    started = time.perf_counter()
    log = Path(out_dir) / f"{run.run_id}.mcap"
    values = {f"sweep.{k}": v for k, v in run.values.items()}
    base = {"run_id": run.run_id, **values}
    try:
        analysis = Path(out_dir) / f"{run.run_id}_analysis"
        if not (resume and log.is_file() and completed_row(log, analysis, config) is not None):
            make_log(run, log)
    except AmrToolError as exc:
        return {
            **base,
            "log": str(log),
            "status": "error",
            "error": exc.message,
            "wall_s": time.perf_counter() - started,
        }
    except Exception as exc:  # one bad run must not stop the sweep
        last = traceback.format_exception_only(type(exc), exc)[-1].strip()
        return {
            **base,
            "log": str(log),
            "status": "error",
            "error": f"internal error (a bug; please report): {last}",
            "wall_s": time.perf_counter() - started,
        }
    row = analyze_task(str(log), str(analysis), config, None, resume)
    return {**base, **row, "wall_s": time.perf_counter() - started}


def run_sweep(
    runs: Sequence[RunT],
    out: Path,
    config: AnalysisConfig,
    cluster: ClusterSpec,
    *,
    make_log: Callable[[RunT, Path], None],
    resume: bool = True,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> pd.DataFrame:
    """Make and analyze every run on the cluster into out/runs/; write out/sweep.parquet;
    return the table (one row per run, by run id).

    make_log : writes one run's log; a module-level function (or a partial of one), so the
        workers can unpickle it.
    """
    import pandas as pd

    runs_dir = out / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    calls = [(make_log, run, str(runs_dir), config, resume) for run in runs]
    rows = []
    with Cluster(cluster) as c:
        for row in c.map_unordered(make_and_analyze_task, calls):
            rows.append(row)
            if on_row is not None:
                on_row(row)
    rows.sort(key=lambda r: r["run_id"])
    table = pd.DataFrame(rows)
    table.to_parquet(out / SWEEP_TABLE, index=False)
    return table

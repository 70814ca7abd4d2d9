"""`amr-tool batch` as library code: many logs (or simulations) on a dask.distributed cluster.

Each task runs in a worker process and calls the same `cli.pipeline.analyze_log` as
`amr-tool analyze`, so per-log outputs are identical; it returns one fleet-table row. A task
never raises for a bad log: the row says what went wrong and the batch goes on.

Resume: a per-log output directory is *complete* when its metrics.json exists and its
``batch.json`` (written after metrics.json) records the input's size, mtime and SHA-256, all
equal to the input's now, and the same tool version and analyze options. Complete logs are
skipped; their row is read back from batch.json.
"""

from __future__ import annotations

import dataclasses
import glob
import hashlib
import itertools
import json
import os
import time
import tomllib
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from amr_tool.cli.pipeline import METRICS_NAME, AnalyzeOptions
from amr_tool.errors import AmrToolError, UsageError

BATCH_NAME = "batch.json"
FLEET_NAME = "fleet.parquet"
SWEEP_TABLE = "sweep.parquet"
SWEEP_PLOT = "sweep_tracking.png"
INSTALL_HINT = "pip install amr-tool[batch]"
# metrics.json fields that differ between two analyses of the same log with the same options.
RUN_SPECIFIC_FIELDS = ("timing_s",)
_WHEELS = (
    "right_drive",
    "left_drive",
    "front_right_caster",
    "front_left_caster",
    "rear_right_caster",
    "rear_left_caster",
)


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
    """Logs named by a directory (every *.mcap below it) or a glob pattern, sorted."""
    path = Path(spec)
    if path.is_dir():
        logs = sorted(p for p in path.rglob("*.mcap") if p.is_file())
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


def fingerprint(path: Path) -> dict[str, Any]:
    """Size, mtime (ns) and SHA-256 of a file."""
    st = path.stat()
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            digest.update(block)
    return {"size_bytes": st.st_size, "mtime_ns": st.st_mtime_ns, "sha256": digest.hexdigest()}


def _run_key(options: AnalyzeOptions) -> dict[str, Any]:
    """What else must match for stored outputs to count: the tool version and the options."""
    from amr_tool import __version__

    return {"tool_version": __version__, "analyze_options": options.argv()}


def completed_row(
    log: Path, out_dir: Path, options: AnalyzeOptions | None = None
) -> dict[str, Any] | None:
    """The stored row if out_dir holds a complete analysis of this very log (same size, mtime
    and SHA-256), made by this tool version with the same options; else None."""
    record = out_dir / BATCH_NAME
    if not (out_dir / METRICS_NAME).is_file() or not record.is_file():
        return None
    try:
        stored = json.loads(record.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
    if stored.get("run") != _run_key(options or AnalyzeOptions()):
        return None
    st = log.stat()
    inp = stored.get("input", {})
    if inp.get("size_bytes") != st.st_size or inp.get("mtime_ns") != st.st_mtime_ns:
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
    for wheel in _WHEELS:
        row[f"rolling_resistance_{wheel}"] = _get(est, "dissipative", "coefficients", wheel, "mean")
    return row


def analyze_task(
    log: str, out_dir: str, options: AnalyzeOptions, expect: str | None, resume: bool
) -> dict[str, Any]:
    """Analyze one log into out_dir (unless complete), check it if an expectation file is
    given, and return its fleet row. Runs on a worker; never raises for a bad log."""
    from amr_tool.cli.pipeline import analyze_log, log_run_summary, topic_rates_hz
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
            row = completed_row(log_p, out_p, options)
            if row is not None:
                return {**row, **base, "status": "skipped_complete", "wall_s": 0.0, "cpu_s": 0.0}
        fp = fingerprint(log_p)
        outcome = analyze_log(log_p, out_p, options)
        run = log_run_summary(log_p, options)
        row = {**fleet_row(outcome.report, run, _log_facts(log_p))}
        row.update({"checks_total": None, "checks_failed": None, "error": None})
        if expect is not None:
            exp = parse_expectations(Path(expect).read_text(encoding="utf-8"), expect)
            results = evaluate(exp, check_context(outcome.report, run), topic_rates_hz(log_p))
            row["checks_total"] = len(results)
            row["checks_failed"] = sum(r.status is Status.FAIL for r in results)
        row["status"] = "damaged" if outcome.damaged else "ok"
        if outcome.damaged:
            row["error"] = outcome.damage
        _write_json_atomic(out_p / BATCH_NAME, {"input": fp, "run": _run_key(options), "row": row})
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
    processes (default: one per CPU), one thread each (the estimators hold the GIL)."""

    scheduler: str | None = None
    workers: int | None = None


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
        futures = [self.client.submit(fn, *args, pure=False) for args in calls]
        for future in distributed.as_completed(futures):
            yield future.result()


def run_analyze_batch(
    logs: list[Path],
    out: Path,
    options: AnalyzeOptions,
    cluster: ClusterSpec,
    *,
    expect: Path | None = None,
    resume: bool = True,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> Any:
    """Analyze `logs` on the cluster into out/<name>/; write out/fleet.parquet; return the
    fleet table (a DataFrame, one row per log, in the order of `logs`)."""
    import pandas as pd

    out.mkdir(parents=True, exist_ok=True)
    calls = []
    for log, name in zip(logs, output_names(logs), strict=True):
        beside = log.with_name(log.stem + ".expect.toml")
        exp = expect if expect is not None else (beside if beside.is_file() else None)
        calls.append(
            (str(log), str(out / name), options, None if exp is None else str(exp), resume)
        )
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


# --- sweeps -------------------------------------------------------------------------------

_SWEEP_KEYS = {"scenario", "duration_s", "mode", "samples", "seed", "payload_size_m"}
_AXIS_PREFIXES = ("payload.", "controller.", "robot.")
_PAYLOAD_AXES = {"payload.mass_kg", "payload.x_m", "payload.y_m"}


@dataclass(frozen=True, slots=True, kw_only=True)
class SweepRun:
    """One simulation of a sweep: the axis values (axis name -> value) and its run id."""

    run_id: str
    values: dict[str, Any]


@dataclass(frozen=True, slots=True, kw_only=True)
class Sweep:
    scenario: str
    duration_s: float | None
    runs: tuple[SweepRun, ...]
    payload_size_m: tuple[float, float, float] = (0.30, 0.30, 0.20)


def _axis_ok(name: str) -> bool:
    return name == "seed" or name == "controller" or name.startswith(_AXIS_PREFIXES)


def parse_sweep(text: str, source: str) -> Sweep:
    """Parse a sweep file (docs/SCALING.md): [sweep] settings and an [axes] table."""
    import numpy as np

    def bad(problem: str) -> UsageError:
        return UsageError(f"Sweep file {source}: {problem}. See docs/SCALING.md for the format.")

    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise bad(f"not valid TOML ({exc})") from None
    unknown = sorted(set(data) - {"sweep", "axes"})
    if unknown:
        raise bad(f"unknown tables {unknown}; it has [sweep] and [axes]")
    settings = data.get("sweep", {})
    unknown = sorted(set(settings) - _SWEEP_KEYS)
    if unknown:
        raise bad(f"[sweep] has unknown keys {unknown}; it knows {sorted(_SWEEP_KEYS)}")
    if "scenario" not in settings:
        raise bad("[sweep] needs scenario = NAME")
    mode = settings.get("mode", "grid")
    if mode not in ("grid", "random"):
        raise bad(f"[sweep] mode is {mode!r}; use 'grid' or 'random'")
    axes = data.get("axes", {})
    if not axes:
        raise bad("[axes] is empty; give at least one axis, e.g. payload.mass_kg = [0, 20]")
    for name, spec in axes.items():
        if not _axis_ok(name):
            raise bad(
                f"axis {name!r} is unknown; axes are seed, controller, payload.mass_kg, "
                "payload.x_m, payload.y_m, controller.<gain>, robot.<table>.<key>"
            )
        if mode == "grid" and (not isinstance(spec, list) or not spec):
            raise bad(f"axis {name!r} must be a non-empty list of values in a grid sweep")
        if mode == "random" and not (
            (isinstance(spec, list) and spec)
            or (isinstance(spec, dict) and set(spec) == {"min", "max"})
        ):
            raise bad(f"axis {name!r} must be a list (choice) or {{min, max}} (uniform)")
    names = list(axes)
    combos: list[dict[str, Any]]
    if mode == "grid":
        combos = [dict(zip(names, vals, strict=True)) for vals in itertools.product(*axes.values())]
    else:
        samples = settings.get("samples")
        if not isinstance(samples, int) or samples < 1:
            raise bad("a random sweep needs samples = N (a positive integer)")
        rng = np.random.default_rng(int(settings.get("seed", 0)))
        combos = []
        for _ in range(samples):
            combo: dict[str, Any] = {}
            for name in names:
                spec = axes[name]
                if isinstance(spec, dict):
                    combo[name] = float(rng.uniform(float(spec["min"]), float(spec["max"])))
                else:
                    combo[name] = spec[int(rng.integers(len(spec)))]
            combos.append(combo)
    width = len(str(len(combos) - 1))
    runs = tuple(SweepRun(run_id=f"run{i:0{width}d}", values=c) for i, c in enumerate(combos))
    duration = settings.get("duration_s")
    size = tuple(float(v) for v in settings.get("payload_size_m", (0.30, 0.30, 0.20)))
    return Sweep(
        scenario=str(settings["scenario"]),
        duration_s=None if duration is None else float(duration),
        runs=runs,
        payload_size_m=size,  # type: ignore[arg-type]
    )


def _replace_path(obj: Any, path: list[str], value: Any, full: str) -> Any:
    if not dataclasses.is_dataclass(obj) or path[0] not in {
        f.name for f in dataclasses.fields(obj)
    }:
        raise UsageError(f"Sweep axis {full!r}: the robot description has no key {path[0]!r}.")
    if len(path) == 1:
        return dataclasses.replace(obj, **{path[0]: value})  # type: ignore[misc]
    return dataclasses.replace(  # type: ignore[misc]
        obj, **{path[0]: _replace_path(getattr(obj, path[0]), path[1:], value, full)}
    )


def sweep_robot_and_controller(sweep: Sweep, values: dict[str, Any]) -> tuple[Any, Any, int]:
    """The robot, controller config (None: open loop) and seed of one sweep run."""
    from amr_tool.datasets.robot import Payload, parse_robot, thesis_robot, to_toml
    from amr_tool.sim.control import ControllerConfig
    from amr_tool.sim.scenarios import scenario

    robot = thesis_robot()
    for name, value in values.items():
        if name.startswith("robot."):
            robot = _replace_path(robot, name.split(".")[1:], value, name)
    mass = float(values.get("payload.mass_kg", 0.0))
    if mass > 0:
        at = (float(values.get("payload.x_m", 0.0)), float(values.get("payload.y_m", 0.0)))
        robot = robot.with_payload(
            Payload(mass_kg=mass, position_m=at, size_m=sweep.payload_size_m)
        )
    robot = parse_robot(to_toml(robot), "sweep run")  # every consistency check applies
    gains = {
        k.removeprefix("controller."): v for k, v in values.items() if k.startswith("controller.")
    }
    kind = values.get("controller", "ff")
    if kind not in ("ff", "noff"):
        raise UsageError(f"Sweep axis controller: {kind!r} is not 'ff' or 'noff'.")
    config = None
    if not scenario(sweep.scenario).open_loop:
        try:
            config = ControllerConfig(force_feedback=kind == "ff", **gains)
        except TypeError as exc:
            raise UsageError(f"Sweep controller gains {sorted(gains)}: {exc}.") from None
    return robot, config, int(values.get("seed", 0))


def simulate_task(
    sweep: Sweep, run: SweepRun, out_dir: str, options: AnalyzeOptions, resume: bool
) -> dict[str, Any]:
    """Simulate one sweep run to out_dir/<run_id>.mcap, then analyze it like `analyze_task`."""
    from amr_tool.sim.run import simulate
    from amr_tool.sim.scenarios import scenario

    started = time.perf_counter()
    log = Path(out_dir) / f"{run.run_id}.mcap"
    values = {f"sweep.{k}": v for k, v in run.values.items()}
    base = {"run_id": run.run_id, **values}
    try:
        analysis = Path(out_dir) / f"{run.run_id}_analysis"
        if not (resume and log.is_file() and completed_row(log, analysis, options) is not None):
            robot, config, seed = sweep_robot_and_controller(sweep, run.values)
            scen = scenario(sweep.scenario)
            duration = sweep.duration_s if sweep.duration_s is not None else scen.duration_s
            simulate(
                scen, robot, config, duration_s=duration, seed=seed, out_path=log, overwrite=True
            )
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
    row = analyze_task(str(log), str(analysis), options, None, resume)
    return {**base, **row, "wall_s": time.perf_counter() - started}


def run_sweep(
    sweep: Sweep,
    out: Path,
    options: AnalyzeOptions,
    cluster: ClusterSpec,
    *,
    resume: bool = True,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> Any:
    """Every run of the sweep on the cluster; writes out/sweep.parquet and the summary plot."""
    import pandas as pd

    runs_dir = out / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    calls = [(sweep, run, str(runs_dir), options, resume) for run in sweep.runs]
    rows = []
    with Cluster(cluster) as c:
        for row in c.map_unordered(simulate_task, calls):
            rows.append(row)
            if on_row is not None:
                on_row(row)
    rows.sort(key=lambda r: r["run_id"])
    table = pd.DataFrame(rows)
    table.to_parquet(out / SWEEP_TABLE, index=False)
    plot_sweep(table, out / SWEEP_PLOT)
    return table


def plot_sweep(table: Any, path: Path) -> Path | None:
    """Tracking RMSE against payload offset from o' (|x, y|), FF and no-FF, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    if "tracking_rmse_m" not in table or table["tracking_rmse_m"].isna().all():
        return None
    x = np.hypot(_column(table, "payload_x_m"), _column(table, "payload_y_m"))
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=100)
    for kind, marker in (("ff", "o"), ("noff", "s"), ("open_loop", "^")):
        sel = (table.get("controller") == kind).to_numpy() if "controller" in table else None
        if sel is None or not sel.any():
            continue
        mass = _column(table, "payload_kg")[sel]
        ax.scatter(
            x[sel],
            table["tracking_rmse_m"].to_numpy()[sel] * 1000,
            s=20 + 2 * mass,
            marker=marker,
            label={"ff": "FF", "noff": "no FF", "open_loop": "open loop"}[kind],
            alpha=0.8,
        )
    ax.set_xlabel("payload offset from o' |(x, y)| [m]  (marker size: payload mass)")
    ax.set_ylabel("tracking RMSE [mm]")
    ax.set_title("Tracking error against payload placement")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _column(table: Any, name: str) -> Any:
    """A numeric column with missing values (and a missing column) as 0.0."""
    import numpy as np

    if name not in table:
        return np.zeros(len(table))
    return table[name].astype(float).fillna(0.0).to_numpy()

"""The reference logs in datasets/reference/: regenerate them from the manifest, show changes.

Run as ``python -m amr_tool.cli.reference regenerate [--check] [NAME ...]`` (`make reference`).
It is not an `amr-tool` subcommand: it is a maintainer's tool, and it needs the simulator.

For each manifest entry it simulates the run, decodes the new and the stored log and prints
the differences in decoded content (never bytes: the MCAP header names the writer library's
version), analyzes the new log and prints the differences against the stored
``NAME.expected.json``, then (without --check) replaces the log, NAME.expected.json and
NAME.expect.toml.
"""

from __future__ import annotations

import math
import shutil
import sys
import tempfile
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import click

import amr_tool.datasets
from amr_tool.errors import UsageError

REFERENCE_DIR = Path(amr_tool.datasets.__file__).parent / "reference"
MANIFEST = REFERENCE_DIR / "manifest.toml"
MAX_LOG_BYTES = 3_000_000
MAX_TOTAL_BYTES = 15_000_000
_RUN_KEYS = {"scenario", "duration_s", "controller", "seed", "payload"}
# Fields of metrics.json that differ between runs of the same analysis on the same log.
RUN_SPECIFIC = ("timing_s", "log.path")


@dataclass(frozen=True, slots=True, kw_only=True)
class ReferenceRun:
    """One manifest entry. payload: (mass_kg, (x_m, y_m)) in base_link, or None."""

    name: str
    scenario: str
    duration_s: float
    controller: str  # "ff", "noff" or "open_loop"
    seed: int
    payload: tuple[float, tuple[float, float]] | None = None


def load_manifest(path: Path = MANIFEST) -> dict[str, ReferenceRun]:
    """The manifest's runs by name, validated (unknown keys are errors)."""
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    runs: dict[str, ReferenceRun] = {}
    for name, entry in data.get("log", {}).items():
        unknown = sorted(set(entry) - _RUN_KEYS)
        if unknown:
            raise UsageError(f"Manifest {path}: [log.{name}] has unknown keys {unknown}.")
        payload = None
        if "payload" in entry:
            p = entry["payload"]
            payload = (float(p["mass_kg"]), (float(p["position_m"][0]), float(p["position_m"][1])))
        if entry["controller"] not in ("ff", "noff", "open_loop"):
            raise UsageError(
                f"Manifest {path}: [log.{name}] controller must be ff, noff, open_loop."
            )
        runs[name] = ReferenceRun(
            name=name,
            scenario=str(entry["scenario"]),
            duration_s=float(entry["duration_s"]),
            controller=str(entry["controller"]),
            seed=int(entry["seed"]),
            payload=payload,
        )
    return runs


def simulate_run(run: ReferenceRun, out_path: Path) -> Any:
    """Simulate one manifest entry to out_path (overwriting); returns the `SimSummary`."""
    from amr_tool.datasets.robot import Payload, parse_robot, thesis_robot
    from amr_tool.sim.control import ControllerConfig
    from amr_tool.sim.run import simulate
    from amr_tool.sim.scenarios import scenario

    scen = scenario(run.scenario)
    robot = thesis_robot()
    if run.payload is not None:
        mass, at = run.payload
        loaded = robot.with_payload(Payload(mass_kg=mass, position_m=at, size_m=(0.30, 0.30, 0.20)))
        robot = parse_robot(loaded.source, f"manifest [log.{run.name}] payload")
    if (run.controller == "open_loop") != scen.open_loop:
        raise UsageError(
            f"Manifest [log.{run.name}]: controller {run.controller!r} does not fit scenario "
            f"{run.scenario!r} ({'open' if scen.open_loop else 'closed'} loop)."
        )
    config = None if scen.open_loop else ControllerConfig(force_feedback=run.controller == "ff")
    return simulate(
        scen,
        robot,
        config,
        duration_s=run.duration_s,
        seed=run.seed,
        out_path=out_path,
        overwrite=True,
    )


def expected_results(log: Path, work_dir: Path) -> dict[str, Any]:
    """What NAME.expected.json stores: metrics.json without its run-specific fields, the run
    summary and the topic rates."""
    from amr_tool.cli.pipeline import analyze_log, log_run_summary, topic_rates_hz

    outcome = analyze_log(log, work_dir)
    report = dict(outcome.report)
    report.pop("timing_s", None)
    report["log"] = {k: v for k, v in report.get("log", {}).items() if k != "path"}
    report["run"] = log_run_summary(log)
    report["rates_hz"] = topic_rates_hz(log)
    return report


def _flatten(obj: Any, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    if isinstance(obj, dict):
        for key, value in obj.items():
            out.update(_flatten(value, f"{prefix}.{key}" if prefix else str(key)))
    elif isinstance(obj, list) and obj and all(isinstance(v, int | float) for v in obj):
        for i, value in enumerate(obj):
            out[f"{prefix}[{i}]"] = value
    else:
        out[prefix] = obj
    return out


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(a == b)


def results_differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """One line per changed, added or removed value of two expected-results dictionaries."""
    a, b = _flatten(old), _flatten(new)
    lines = []
    for key in sorted(set(a) | set(b)):
        if key not in b:
            lines.append(f"  - {key} = {a[key]!r}")
        elif key not in a:
            lines.append(f"  + {key} = {b[key]!r}")
        elif not _same(a[key], b[key]):
            change = ""
            if isinstance(a[key], int | float) and isinstance(b[key], int | float):
                change = f"  (change {b[key] - a[key]:+.3g})"
            lines.append(f"  ~ {key}: {a[key]!r} -> {b[key]!r}{change}")
    return lines


def decoded_differences(old_path: Path, new_path: Path) -> list[str]:
    """Differences in decoded content (topics, stamps, fields, metadata, attachments)."""
    import numpy as np

    from amr_tool.datasets import topics
    from amr_tool.datasets.mcap import read_log

    old, new = read_log(old_path), read_log(new_path)
    lines = []
    for name in sorted(set(old.metadata) | set(new.metadata)):
        a, b = dict(old.metadata.get(name, {})), dict(new.metadata.get(name, {}))
        if name == topics.META_RUN:  # the tool version is allowed to change
            a.pop("tool_version", None)
            b.pop("tool_version", None)
        if a != b:
            keys = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
            lines.append(f"  metadata {name}: {', '.join(keys)} differ")
    for name in sorted(set(old.attachments) | set(new.attachments)):
        if old.attachments.get(name) != new.attachments.get(name):
            lines.append(f"  attachment {name} differs")
    for topic in sorted(set(old.topics) | set(new.topics)):
        if topic not in new.topics or topic not in old.topics:
            lines.append(f"  topic {topic}: only in the {'old' if topic in old.topics else 'new'}")
            continue
        a, b = old.topics[topic], new.topics[topic]
        if len(a) != len(b):
            lines.append(f"  topic {topic}: {len(a)} -> {len(b)} messages")
            continue
        if not np.array_equal(a.stamp_ns, b.stamp_ns) or not np.array_equal(
            a.log_time_ns, b.log_time_ns
        ):
            lines.append(f"  topic {topic}: stamps differ")
        if (a.frame_id, a.child_frame_id, a.names) != (b.frame_id, b.child_frame_id, b.names):
            lines.append(f"  topic {topic}: frame ids or joint names differ")
        changed = []
        for col in sorted(set(a.columns) | set(b.columns)):
            if col not in a.columns or col not in b.columns:
                lines.append(f"  topic {topic}: field {col} only in one log")
                continue
            x, y = np.asarray(a.columns[col]), np.asarray(b.columns[col])
            if x.shape != y.shape:
                lines.append(f"  topic {topic}: field {col} shape {x.shape} -> {y.shape}")
            elif not np.array_equal(x, y, equal_nan=True):
                diff = np.abs(x - y)
                changed.append(f"{col} ({np.count_nonzero(diff > 0)}, max {np.nanmax(diff):.3g})")
        if changed:
            lines.append(
                f"  topic {topic}: {len(changed)} fields differ (values, max |diff|): "
                + ", ".join(changed)
            )
    return lines


def expect_toml(name: str, expected: dict[str, Any], run: ReferenceRun) -> str:
    """The reference log's expectation file: its expected values with their tolerances.

    Tolerances are physical (what a change in behaviour would move), not numerical noise: the
    analysis of a stored log is deterministic, so any failure means the code changed it.
    """
    from amr_tool.datasets import topics
    from amr_tool.datasets.robot import WHEELS, thesis_robot
    from amr_tool.estimators.checks import MISSING, lookup

    lines = [
        f"# Expectations for {name}.mcap (scenario {run.scenario}, {run.duration_s} s, "
        f"controller {run.controller}, seed {run.seed}"
        + (f", payload {run.payload[0]} kg at {list(run.payload[1])}" if run.payload else "")
        + ").",
        "# Written by `make reference` from the analysis of the log; values are in",
        f"# {name}.expected.json. Format: docs/CHECKS.md.",
        "format_version = 1",
        "",
    ]

    def metric(
        path: str,
        *,
        tol: float | None = None,
        rel: float | None = None,
        max_factor: float | None = None,
        floor: float = 0.0,
        equals: bool = False,
        note: str = "",
    ) -> None:
        context = {**expected, **expected.get("estimators", {})}
        value = lookup(context, path)
        if value is None or value is MISSING or isinstance(value, str):
            return
        if isinstance(value, float) and not math.isfinite(value):
            return
        lines.append("[[check]]")
        if note:
            lines.append(f"description = {_toml_str(note)}")
        lines.append(f"metric = {_toml_str(path)}")
        if equals:
            lines.append(f"equals = {_toml_value(value)}")
        elif max_factor is not None:
            lines.append(f"max = {max(value * max_factor, floor):.6g}")
        else:
            lines.append(f"value = {value!r}")
            if tol is not None:
                lines.append(f"tolerance = {tol!r}")
            else:
                lines.append(f"tolerance_rel = {rel!r}")
        lines.append("")

    metric(
        "run.tracking.rmse_m",
        max_factor=1.5,
        floor=0.005,
        note="controller tracking error (true pose vs reference) at most 1.5x today's",
    )
    metric("run.distance_m", rel=0.02, note="distance driven within 2 %")
    metric("run.caster_flips", equals=True, note="caster flips (150 deg swings)")
    for est in ("ekf", "smoother", "dead_reckoning"):
        metric(
            f"ekf.trajectory.{est}.ate.se2.rmse_m",
            max_factor=1.5,
            floor=0.005,
            note=f"{est} ATE (SE(2)-aligned) at most 1.5x today's",
        )
    metric(
        "ekf.nees.smoother.mean",
        max_factor=1.5,
        floor=10.0,
        note="smoother NEES mean at most 1.5x today's (not more overconfident)",
    )
    for i, axis in enumerate("xy"):
        metric(f"com.com_m[{i}]", tol=0.01, note=f"centre of mass {axis} within 1 cm")
    metric("com.total_mass_kg", tol=2.0, note="total mass within 2 kg")
    for wheel in ("right_drive", "left_drive", "front_right_caster", "rear_left_caster"):
        metric(
            f"dissipative.coefficients.{wheel}.mean",
            tol=0.005,
            note=f"{wheel} rolling-resistance coefficient within 0.005",
        )
    metric(
        "caster.rmse_exact_all_rad",
        max_factor=1.5,
        floor=0.01,
        note="exact caster model error at most 1.5x today's",
    )
    metric(
        "caster.rmse_thesis_all_rad",
        max_factor=1.5,
        floor=0.01,
        note="thesis caster model error at most 1.5x today's",
    )
    replay = expected.get("estimators", {}).get("replay")
    if isinstance(replay, dict):
        metric("replay.reproduced", equals=True, note="the replay reproduces the logged commands")
        metric(
            "replay.max_abs_diff_nm",
            max_factor=10.0,
            floor=1e-9,
            note="replayed torques within 10x today's largest difference (N m)",
        )
    metric("warning_count", max_factor=1.0, note="no more warnings than today")
    s = thesis_robot().sensors
    for topic, hz in (
        (topics.JOINT_STATES, s.encoders.rate_hz),
        (topics.IMU, s.imu.rate_hz),
        (topics.mount_wrench_topic(WHEELS[0]), s.force.rate_hz),
        (topics.TRUE_ODOM, s.ground_truth.rate_hz),
    ):
        lines += [
            "[[check]]",
            'kind = "rate"',
            f"topic = {_toml_str(topic)}",
            f"expected_hz = {hz!r}",
            "tolerance_rel = 0.02",
            "",
        ]
    return "\n".join(lines)


def _toml_str(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return _toml_str(value)
    return repr(value)


def log_path(name: str) -> Path:
    return REFERENCE_DIR / f"{name}.mcap"


def regenerate(names: list[str], *, check_only: bool, echo: Any = print) -> int:
    """Regenerate the named runs (all when empty); returns how many differ from the stored."""
    import json

    runs = load_manifest()
    unknown = [n for n in names if n not in runs]
    if unknown:
        raise UsageError(f"Not in {MANIFEST}: {', '.join(unknown)}; known: {', '.join(runs)}.")
    changed = 0
    with tempfile.TemporaryDirectory(prefix="amr-reference-") as tmp:
        for name in names or list(runs):
            run = runs[name]
            new_log = Path(tmp) / f"{name}.mcap"
            summary = simulate_run(run, new_log)
            size = new_log.stat().st_size
            echo(
                f"{name}: {run.scenario} {run.duration_s} s, {size / 1e6:.2f} MB, "
                f"simulated in {summary.wall_s:.1f} s"
            )
            if size > MAX_LOG_BYTES:
                echo(f"  ! {size} bytes is over the {MAX_LOG_BYTES} limit: shorten the run")
            stored = log_path(name)
            log_diff = decoded_differences(stored, new_log) if stored.exists() else ["  (new)"]
            echo("  decoded content: " + ("identical" if not log_diff else "differs"))
            for line in log_diff:
                echo(line)
            expected = expected_results(new_log, Path(tmp) / f"{name}_analysis")
            expected_path = REFERENCE_DIR / f"{name}.expected.json"
            if expected_path.exists():
                old = json.loads(expected_path.read_text(encoding="utf-8"))
                res_diff = results_differences(old, expected)
            else:
                res_diff = ["  (new)"]
            echo("  analysis results: " + ("identical" if not res_diff else "differ"))
            for line in res_diff:
                echo(line)
            changed += bool(log_diff or res_diff)
            if not check_only:
                shutil.copyfile(new_log, stored)
                expected_path.write_text(
                    json.dumps(expected, indent=2, sort_keys=True) + "\n", encoding="utf-8"
                )
                (REFERENCE_DIR / f"{name}.expect.toml").write_text(
                    expect_toml(name, expected, run), encoding="utf-8"
                )
    total = sum(log_path(n).stat().st_size for n in runs if log_path(n).exists())
    echo(f"reference logs: {total / 1e6:.2f} MB in all (limit {MAX_TOTAL_BYTES / 1e6:.0f} MB)")
    return changed


@click.group()
def reference() -> None:
    """Maintain the reference logs in datasets/reference/."""


@reference.command("regenerate")
@click.argument("names", nargs=-1)
@click.option(
    "--check",
    "check_only",
    is_flag=True,
    help="Only show the differences; keep the stored files; exit 1 if any differ.",
)
def regenerate_command(names: tuple[str, ...], check_only: bool) -> None:
    """Re-simulate NAMES (default: every manifest entry) and show what changed."""
    changed = regenerate(list(names), check_only=check_only, echo=click.echo)
    if check_only and changed:
        sys.exit(1)


if __name__ == "__main__":
    reference()

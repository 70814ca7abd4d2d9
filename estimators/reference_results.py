"""The expected results of the reference logs (datasets/reference/NAME.expected.json), the
differences between two of them or between two logs' decoded content, and the expectation file
(NAME.expect.toml) written from them. Used by `make reference` (cli/reference.py)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any


def expected_results(log: Path, work_dir: Path) -> dict[str, Any]:
    """What NAME.expected.json stores: metrics.json without its run-specific fields (timing_s,
    log.path), the run summary and the topic rates. Writes the analysis to work_dir."""
    from amr_tool.estimators.analysis import (
        AnalysisConfig,
        analyze_to_directory,
        log_run_summary,
        topic_rates_hz,
    )

    report = analyze_to_directory(log, work_dir, AnalysisConfig()).report()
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


# Physics bounds of the reference expectations (docs/CHECKS.md, "Physics gates").
COM_BOUND_M = 0.005  # CoM from the mount loads against the true CoM, per axis
COEFFICIENT_REL = 0.10  # rolling-resistance coefficients against the robot file's
CASTER_EXACT_DEG = 1.0  # exact no-slip model against the true swivel angles, RMS
CASTER_THESIS_DEG = 5.0  # the thesis's approximate model (eqs. 3.23, 3.26, 3.31), RMS


def expect_toml(name: str, expected: dict[str, Any], description: str) -> str:
    """The reference log's expectation file: its expected values with their tolerances.

    description : what the log is (scenario, duration, controller, seed, payload), for the
        file's first comment line.

    Tolerances are physical (what a change in behaviour would move), not numerical noise: the
    analysis of a stored log is deterministic, so any failure means the code changed it.
    """
    from amr_tool.datasets import topics
    from amr_tool.datasets.robot import WHEELS, thesis_robot
    from amr_tool.estimators.checks import MISSING, lookup

    lines = [
        f"# Expectations for {name}.mcap ({description}).",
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

    # Physics gates: bounds from the robot file and the truth, not from today's output. A bound
    # the analysis misses falls back to a 1.5x-today regression gate that names the miss
    # (the reason is in docs/CHECKS.md, "Physics gates"); nothing is widened to pass.
    def physics(path: str, low: float, high: float, note: str, fallback: str = "") -> None:
        context = {**expected, **expected.get("estimators", {})}
        value = lookup(context, path)
        if value is None or value is MISSING or isinstance(value, str):
            return
        if low <= value <= high or not fallback:
            lines.append("[[check]]")
            lines.append(f"description = {_toml_str(note)}")
            lines.append(f"metric = {_toml_str(path)}")
            lines.append(f"min = {low:.6g}")
            lines.append(f"max = {high:.6g}")
            lines.append("")
        else:
            metric(
                path,
                max_factor=1.5,
                note=f"{fallback}: physics bound {note!r} not met, at most 1.5x today's",
            )

    com_fit = lookup(expected.get("estimators", {}), "com.from")
    if isinstance(com_fit, str):
        for i, axis in enumerate("xy"):
            physics(
                f"com.{com_fit}.com_error_m[{i}]",
                -COM_BOUND_M,
                COM_BOUND_M,
                f"centre of mass {axis} within {COM_BOUND_M * 1e3:g} mm of the truth",
            )
        physics(
            "com.rest_forces_only.com_error_m[0]",
            -COM_BOUND_M,
            COM_BOUND_M,
            f"forces-only CoM at rest (loads at the caster contacts) x within "
            f"{COM_BOUND_M * 1e3:g} mm of the truth",
        )
        physics(
            "com.rest_forces_only.com_error_m[1]",
            -COM_BOUND_M,
            COM_BOUND_M,
            f"forces-only CoM at rest (loads at the caster contacts) y within "
            f"{COM_BOUND_M * 1e3:g} mm of the truth",
        )
        physics(
            f"com.{com_fit}.payload_mass_error_kg",
            -2.0,
            2.0,
            "payload mass within 2 kg of the robot file's",
        )
    coefficients = lookup(expected.get("estimators", {}), "dissipative.coefficients")
    for wheel in WHEELS:
        entry = coefficients.get(wheel.label) if isinstance(coefficients, dict) else None
        if not isinstance(entry, dict):
            continue
        # the robot file's rolling resistance; casters add their axle friction over r_c N
        key = "configured_with_axle" if wheel.is_caster else "configured"
        target = entry.get(key)
        if not isinstance(target, float) or not math.isfinite(target):
            continue
        what = "c + axle friction / (r N)" if wheel.is_caster else "c"
        physics(
            f"dissipative.coefficients.{wheel.label}.mean",
            target * (1 - COEFFICIENT_REL),
            target * (1 + COEFFICIENT_REL),
            f"{wheel.label} rolling-resistance coefficient within "
            f"{COEFFICIENT_REL:.0%} of the robot file's {what} = {target:.5g}",
            fallback="known miss",
        )
    physics(
        "caster.rmse_exact_all_rad",
        0.0,
        math.radians(CASTER_EXACT_DEG),
        f"exact caster model (no ground truth) within {CASTER_EXACT_DEG:g} deg RMS of the truth",
        fallback="known miss",
    )
    physics(
        "caster.rmse_thesis_all_rad",
        0.0,
        math.radians(CASTER_THESIS_DEG),
        f"thesis caster model (no ground truth) within {CASTER_THESIS_DEG:g} deg RMS",
        fallback="known miss",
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

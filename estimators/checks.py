"""Expectation files for `amr-tool check`: parse them, evaluate them, report the outcome.

An expectation file (TOML, documented in docs/CHECKS.md) is a list of ``[[check]]`` tables.
A *metric* check addresses a value by its dotted path in the check context (metrics.json's
estimators by name, the run summary under ``run``, the rest of metrics.json at the top) and
bounds it (``max``, ``min``, ``value`` with ``tolerance`` or ``tolerance_rel``, ``equals``, or
``bounds``); a *rate* check compares a topic's message rate with ``expected_hz``. No I/O here:
the caller reads files and hands in text, dictionaries and rates.
"""

from __future__ import annotations

import math
import re
import tomllib
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from amr_tool.errors import AmrToolError, ExitCode

FORMAT_VERSION = 1
_INDEX = re.compile(r"^(?P<key>[^\[\]]*)((\[\d+\])+)$")
_COMMON_KEYS = {"kind", "name", "required", "description"}
_METRIC_KEYS = {"metric", "max", "min", "value", "tolerance", "tolerance_rel", "equals", "bounds"}
_RATE_KEYS = {"topic", "expected_hz", "tolerance_rel"}


class ExpectationFileError(AmrToolError):
    """An expectation file that cannot be used."""

    exit_code = ExitCode.BAD_INPUT

    def __init__(self, source: str, where: str, problem: str) -> None:
        self.source = source
        super().__init__(
            f"Expectation file {source}: {where} {problem}. Fix it (the format is in "
            "docs/CHECKS.md; datasets/reference/*.expect.toml are complete examples)."
        )


class Status(StrEnum):
    PASS = "pass"
    FAIL = "fail"
    SKIP = "skip"  # an optional check whose metric is absent


@dataclass(frozen=True, slots=True, kw_only=True)
class Check:
    """One ``[[check]]`` table.

    kind : "metric" or "rate". required : when False, a missing metric or topic skips the
    check instead of failing it. bounds : [lo, hi] or the path of a two-element metric.
    """

    kind: str
    name: str
    required: bool = True
    description: str = ""
    metric: str | None = None
    max: float | None = None
    min: float | None = None
    value: float | None = None
    tolerance: float | None = None
    tolerance_rel: float | None = None
    equals: bool | int | str | None = None
    bounds: tuple[float, float] | str | None = None
    topic: str | None = None
    expected_hz: float | None = None


@dataclass(frozen=True, slots=True, kw_only=True)
class Expectations:
    source: str
    checks: tuple[Check, ...]


@dataclass(frozen=True, slots=True, kw_only=True)
class CheckOutcome:
    """The result of one check on one log. measured: the value found (None if absent)."""

    check: Check
    status: Status
    measured: Any
    expected: str
    message: str


def _number(source: str, where: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ExpectationFileError(source, where, f"key '{key}' must be a finite number")
    return float(value)


def _parse_check(source: str, index: int, table: Any) -> Check:
    where = f"[[check]] number {index + 1}"
    if not isinstance(table, dict):
        raise ExpectationFileError(source, where, "is not a table")
    kind = table.get("kind", "metric")
    if kind not in ("metric", "rate"):
        raise ExpectationFileError(source, where, f"has kind {kind!r}; use 'metric' or 'rate'")
    allowed = _COMMON_KEYS | (_METRIC_KEYS if kind == "metric" else _RATE_KEYS)
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ExpectationFileError(
            source, where, f"has unknown keys {unknown}; a {kind} check knows {sorted(allowed)}"
        )
    required = table.get("required", True)
    if not isinstance(required, bool):
        raise ExpectationFileError(source, where, "key 'required' must be true or false")
    description = str(table.get("description", ""))
    if kind == "rate":
        topic = table.get("topic")
        if not isinstance(topic, str) or not topic.startswith("/"):
            raise ExpectationFileError(source, where, "needs 'topic', a topic name like '/imu'")
        if "expected_hz" not in table or "tolerance_rel" not in table:
            raise ExpectationFileError(source, where, "needs 'expected_hz' and 'tolerance_rel'")
        tol = _number(source, where, "tolerance_rel", table["tolerance_rel"])
        hz = _number(source, where, "expected_hz", table["expected_hz"])
        if hz <= 0 or tol < 0:
            raise ExpectationFileError(
                source, where, "needs expected_hz > 0 and tolerance_rel >= 0"
            )
        return Check(
            kind=kind,
            name=str(table.get("name", f"rate {topic}")),
            required=required,
            description=description,
            topic=topic,
            expected_hz=hz,
            tolerance_rel=tol,
        )
    metric = table.get("metric")
    if not isinstance(metric, str) or not metric:
        raise ExpectationFileError(source, where, "needs 'metric', a dotted path")
    numbers = {
        k: _number(source, where, k, table[k])
        for k in ("max", "min", "value", "tolerance", "tolerance_rel")
        if k in table
    }
    modes = [
        m
        for m, present in (
            ("max/min", "max" in numbers or "min" in numbers),
            ("value", "value" in numbers),
            ("equals", "equals" in table),
            ("bounds", "bounds" in table),
        )
        if present
    ]
    if len(modes) != 1:
        raise ExpectationFileError(
            source,
            where,
            f"(metric {metric}) must give exactly one of max/min, value (with tolerance or "
            f"tolerance_rel), equals, bounds; it gives {modes or 'none'}",
        )
    if "value" in numbers and ("tolerance" in numbers) == ("tolerance_rel" in numbers):
        raise ExpectationFileError(
            source, where, f"(metric {metric}) with 'value' needs one of tolerance, tolerance_rel"
        )
    if ("tolerance" in numbers or "tolerance_rel" in numbers) and "value" not in numbers:
        raise ExpectationFileError(source, where, f"(metric {metric}) has a tolerance but no value")
    if any(numbers.get(k, 0.0) < 0 for k in ("tolerance", "tolerance_rel")):
        raise ExpectationFileError(source, where, f"(metric {metric}) has a negative tolerance")
    if "max" in numbers and "min" in numbers and numbers["min"] > numbers["max"]:
        raise ExpectationFileError(source, where, f"(metric {metric}) has min > max")
    equals = table.get("equals")
    if "equals" in table and not isinstance(equals, bool | int | str):
        raise ExpectationFileError(source, where, "key 'equals' must be a boolean, integer or text")
    bounds: tuple[float, float] | str | None = None
    if "bounds" in table:
        raw = table["bounds"]
        if isinstance(raw, str):
            bounds = raw
        elif isinstance(raw, list) and len(raw) == 2:
            lo, hi = (_number(source, where, "bounds", v) for v in raw)
            if lo > hi:
                raise ExpectationFileError(source, where, "has bounds [lo, hi] with lo > hi")
            bounds = (lo, hi)
        else:
            raise ExpectationFileError(
                source, where, "key 'bounds' must be [lo, hi] or the path of such a metric"
            )
    return Check(
        kind=kind,
        name=str(table.get("name", metric)),
        required=required,
        description=description,
        metric=metric,
        max=numbers.get("max"),
        min=numbers.get("min"),
        value=numbers.get("value"),
        tolerance=numbers.get("tolerance"),
        tolerance_rel=numbers.get("tolerance_rel"),
        equals=equals,
        bounds=bounds,
    )


def parse_expectations(text: str, source: str) -> Expectations:
    """Parse an expectation file's text; `source` names it in error messages."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ExpectationFileError(source, "the file", f"is not valid TOML ({exc})") from None
    unknown = sorted(set(data) - {"format_version", "check"})
    if unknown:
        raise ExpectationFileError(
            source, "the top level", f"has unknown keys {unknown}; it knows format_version, check"
        )
    version = data.get("format_version", FORMAT_VERSION)
    if version != FORMAT_VERSION:
        raise ExpectationFileError(
            source,
            "format_version",
            f"is {version!r}; this amr-tool reads version {FORMAT_VERSION}",
        )
    tables = data.get("check", [])
    if not isinstance(tables, list) or not tables:
        raise ExpectationFileError(source, "the file", "has no [[check]] tables")
    return Expectations(
        source=source, checks=tuple(_parse_check(source, i, t) for i, t in enumerate(tables))
    )


def check_context(report: Mapping[str, Any], run: Mapping[str, Any] | None) -> dict[str, Any]:
    """The namespace metric paths resolve in: metrics.json's top level, each estimator's
    metrics under its own name (``ekf.…`` for ``estimators.ekf.…``), the run summary as
    ``run``."""
    context = dict(report)
    context.update(report.get("estimators", {}))
    if run is not None:
        context["run"] = dict(run)
    return context


MISSING = object()  # what `lookup` returns for an absent path


def lookup(context: Mapping[str, Any], path: str) -> Any:
    """The value at a dotted path (``a.b[0].c`` or ``a.b.0.c``), or `MISSING`."""
    node: Any = context
    for part in path.split("."):
        key, indices = part, []
        match = _INDEX.match(part)
        if match:
            key = match.group("key")
            indices = [int(i) for i in re.findall(r"\[(\d+)\]", part)]
        if key:
            if isinstance(node, Mapping) and key in node:
                node = node[key]
            elif isinstance(node, list) and key.isdigit() and int(key) < len(node):
                node = node[int(key)]
            else:
                return MISSING
        for i in indices:
            if not isinstance(node, list) or i >= len(node):
                return MISSING
            node = node[i]
    return node


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return repr(value) if isinstance(value, str) else str(value)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _evaluate_metric(check: Check, context: Mapping[str, Any]) -> CheckOutcome:
    assert check.metric is not None
    measured = lookup(context, check.metric)
    expected = _expected_text(check)
    if measured is MISSING:
        status = Status.FAIL if check.required else Status.SKIP
        return CheckOutcome(
            check=check,
            status=status,
            measured=None,
            expected=expected,
            message=f"metric {check.metric} is not in the results"
            + ("" if check.required else " (optional check: skipped)"),
        )
    if check.equals is not None:
        ok = type(measured) is type(check.equals) and measured == check.equals
        return _outcome(check, ok, measured, expected)
    if not _is_number(measured):
        return CheckOutcome(
            check=check,
            status=Status.FAIL,
            measured=measured,
            expected=expected,
            message=f"metric {check.metric} is {_fmt(measured)}, not a number",
        )
    x = float(measured)
    if not math.isfinite(x):
        return _outcome(check, False, measured, expected, "not finite")
    if check.value is not None:
        tol = check.tolerance
        if tol is None:
            assert check.tolerance_rel is not None
            tol = check.tolerance_rel * abs(check.value)
        return _outcome(check, abs(x - check.value) <= tol, measured, expected)
    if check.bounds is not None:
        if isinstance(check.bounds, str):
            raw = lookup(context, check.bounds)
            if not isinstance(raw, list) or len(raw) != 2 or not all(_is_number(v) for v in raw):
                return CheckOutcome(
                    check=check,
                    status=Status.FAIL,
                    measured=measured,
                    expected=expected,
                    message=f"bounds {check.bounds} is not a [lo, hi] metric in the results",
                )
            lo, hi = float(raw[0]), float(raw[1])
            expected = f"within {check.bounds} = [{lo:.6g}, {hi:.6g}]"
        else:
            lo, hi = check.bounds
        return _outcome(check, lo <= x <= hi, measured, expected)
    ok = (check.max is None or x <= check.max) and (check.min is None or x >= check.min)
    return _outcome(check, ok, measured, expected)


def _outcome(check: Check, ok: bool, measured: Any, expected: str, why: str = "") -> CheckOutcome:
    what = check.metric if check.kind == "metric" else f"rate of {check.topic} (Hz)"
    message = f"{what} = {_fmt(measured)}{' (' + why + ')' if why else ''}, expected {expected}"
    return CheckOutcome(
        check=check,
        status=Status.PASS if ok else Status.FAIL,
        measured=measured,
        expected=expected,
        message=message,
    )


def _expected_text(check: Check) -> str:
    if check.kind == "rate":
        return f"{check.expected_hz:.6g} Hz ± {100 * (check.tolerance_rel or 0):.3g} %"
    if check.equals is not None:
        return f"== {_fmt(check.equals)}"
    if check.value is not None:
        if check.tolerance is not None:
            return f"{check.value:.6g} ± {check.tolerance:.6g}"
        return f"{check.value:.6g} ± {100 * (check.tolerance_rel or 0):.3g} %"
    if check.bounds is not None:
        if isinstance(check.bounds, str):
            return f"within {check.bounds}"
        return f"within [{check.bounds[0]:.6g}, {check.bounds[1]:.6g}]"
    parts = []
    if check.min is not None:
        parts.append(f">= {check.min:.6g}")
    if check.max is not None:
        parts.append(f"<= {check.max:.6g}")
    return " and ".join(parts)


def _evaluate_rate(check: Check, rates_hz: Mapping[str, float]) -> CheckOutcome:
    assert check.topic is not None and check.expected_hz is not None
    expected = _expected_text(check)
    if check.topic not in rates_hz:
        return CheckOutcome(
            check=check,
            status=Status.FAIL if check.required else Status.SKIP,
            measured=None,
            expected=expected,
            message=f"topic {check.topic} is not in the log",
        )
    rate = float(rates_hz[check.topic])
    ok = abs(rate - check.expected_hz) <= (check.tolerance_rel or 0.0) * check.expected_hz
    return _outcome(check, ok, rate, expected)


def needs_analysis(expectations: Expectations) -> bool:
    """Whether any check reads a metric (rate checks need only a scan of the log)."""
    return any(c.kind == "metric" for c in expectations.checks)


def evaluate(
    expectations: Expectations, context: Mapping[str, Any], rates_hz: Mapping[str, float]
) -> list[CheckOutcome]:
    """Every check of `expectations` against one log's context and topic rates (Hz)."""
    return [
        _evaluate_rate(c, rates_hz) if c.kind == "rate" else _evaluate_metric(c, context)
        for c in expectations.checks
    ]


@dataclass(frozen=True, slots=True, kw_only=True)
class LogOutcome:
    """All checks of one log; error is set (and outcomes empty) when the log could not be
    checked at all."""

    log: str
    outcomes: tuple[CheckOutcome, ...] = ()
    error: str | None = None
    time_s: float = 0.0

    @property
    def failures(self) -> int:
        return sum(o.status is Status.FAIL for o in self.outcomes)

    @property
    def passed(self) -> bool:
        return self.error is None and self.failures == 0


def junit_xml(results: Sequence[LogOutcome], suite_name: str = "amr-tool check") -> str:
    """JUnit XML: one testsuite per log, one testcase per check (failure / skipped / error)."""
    root = ET.Element("testsuites", name=suite_name)
    totals = {"tests": 0, "failures": 0, "errors": 0, "skipped": 0}
    for result in results:
        counts = {
            "tests": max(len(result.outcomes), 1 if result.error else 0),
            "failures": result.failures,
            "errors": 1 if result.error else 0,
            "skipped": sum(o.status is Status.SKIP for o in result.outcomes),
        }
        attrib = {"name": result.log, "time": f"{result.time_s:.3f}"}
        attrib.update({k: str(v) for k, v in counts.items()})
        suite = ET.SubElement(root, "testsuite", attrib)
        for key, value in counts.items():
            totals[key] += value
        if result.error:
            case = ET.SubElement(suite, "testcase", name="read and analyze", classname=result.log)
            ET.SubElement(case, "error", message=result.error).text = result.error
        for o in result.outcomes:
            case = ET.SubElement(suite, "testcase", name=o.check.name, classname=result.log)
            if o.status is Status.FAIL:
                ET.SubElement(case, "failure", message=o.message).text = o.message
            elif o.status is Status.SKIP:
                ET.SubElement(case, "skipped", message=o.message)
    for key, value in totals.items():
        root.set(key, str(value))
    ET.indent(root)
    return ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n"


def _escape_data(text: str) -> str:
    return text.replace("%", "%25").replace("\r", "%0D").replace("\n", "%0A")


def _escape_property(text: str) -> str:
    return _escape_data(text).replace(":", "%3A").replace(",", "%2C")


def github_annotations(results: Sequence[LogOutcome]) -> list[str]:
    """GitHub Actions workflow commands: one ``::error`` line per failed check or log."""
    lines = []
    for result in results:
        if result.error:
            lines.append(
                f"::error file={_escape_property(result.log)},"
                f"title={_escape_property('amr-tool check: log not checked')}::"
                f"{_escape_data(result.error)}"
            )
        for o in result.outcomes:
            if o.status is Status.FAIL:
                title = _escape_property(f"amr-tool check: {o.check.name}")
                lines.append(
                    f"::error file={_escape_property(result.log)},title={title}::"
                    f"{_escape_data(o.message)}"
                )
    return lines


def table_text(results: Sequence[LogOutcome]) -> str:
    """A readable table: one row per check, grouped by log, and a closing count."""
    rows = [("log", "check", "status", "measured", "expected")]
    for result in results:
        if result.error:
            rows.append((result.log, "(read and analyze)", "ERROR", "", result.error[:60]))
        for o in result.outcomes:
            measured = "" if o.measured is None else _fmt(o.measured)
            rows.append((result.log, o.check.name, o.status.value.upper(), measured, o.expected))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = [
        "  ".join(cell.ljust(widths[i]) if i < 4 else cell for i, cell in enumerate(row))
        for row in rows
    ]
    n = sum(len(r.outcomes) for r in results)
    failed = sum(r.failures for r in results)
    skipped = sum(o.status is Status.SKIP for r in results for o in r.outcomes)
    errors = sum(1 for r in results if r.error)
    lines.append(
        f"{len(results)} log(s), {n} check(s): {n - failed - skipped} passed, {failed} failed, "
        f"{skipped} skipped, {errors} log error(s)"
    )
    return "\n".join(lines)

"""What `amr-tool info` shows about a log, from its scan (nothing decoded): format, time span,
the robot, scenario, controller and run metadata, and per topic its count, rate and gaps; as
JSON values (`info_report`) and as text (`info_text`)."""

from __future__ import annotations

import json
import tomllib
from datetime import UTC, datetime
from typing import Any

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import LogScan


def _json_record(scan: LogScan, name: str) -> Any:
    text = scan.metadata.get(name, {}).get("json")
    if text is None:
        return None
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return {"unparsed": text}


def _robot(scan: LogScan) -> dict[str, str] | None:
    text = scan.metadata.get(topics.META_ROBOT, {}).get("toml")
    if text is None:
        return None
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return {"name": "(unreadable robot description)", "description": ""}
    return {"name": str(table.get("name", "")), "description": str(table.get("description", ""))}


def info_report(scan: LogScan) -> dict[str, Any]:
    """Everything `info` shows, as JSON-serialisable values (times in ns and s)."""
    spans = [(t.first_ns, t.last_ns) for t in scan.topics if t.message_count]
    start = min((a for a, _ in spans), default=0)
    end = max((b for _, b in spans), default=0)
    return {
        "path": scan.path,
        "profile": scan.profile,
        "library": scan.library,
        "message_count": scan.message_count,
        "chunk_count": scan.chunk_count,
        "start_ns": start,
        "end_ns": end,
        "duration_s": (end - start) * 1e-9,
        "robot": _robot(scan),
        "scenario": _json_record(scan, topics.META_SCENARIO),
        "controller": _json_record(scan, topics.META_CONTROLLER),
        "run": scan.metadata.get(topics.META_RUN),
        "metadata_records": sorted(scan.metadata),
        "attachments": dict(scan.attachments),
        "topics": [
            {
                "topic": t.topic,
                "msgtype": t.msgtype,
                "message_count": t.message_count,
                "first_ns": t.first_ns,
                "last_ns": t.last_ns,
                "span_s": (t.last_ns - t.first_ns) * 1e-9,
                "rate_hz": t.rate_hz,
                "max_gap_s": t.max_gap_s,
                "gaps_over_5x_period": t.gaps_over_5x_period,
            }
            for t in scan.topics
        ],
        "warnings": list(scan.warnings),
        "damaged": scan.damaged,
    }


def _utc(t_ns: int) -> str:
    return datetime.fromtimestamp(t_ns / 1e9, tz=UTC).isoformat(timespec="milliseconds")


def info_text(report: dict[str, Any]) -> str:
    """`info_report` as the lines `amr-tool info` prints (UTC times, a table of topics)."""
    lines = [
        f"log:       {report['path']}",
        f"format:    MCAP, profile '{report['profile']}', written by {report['library'] or '?'}; "
        f"{report['chunk_count']} chunks, {report['message_count']:,} messages",
    ]
    if report["message_count"]:
        lines.append(
            f"time:      {_utc(report['start_ns'])} .. {_utc(report['end_ns'])} "
            f"({report['duration_s']:.3f} s)"
        )
    robot = report["robot"]
    if robot is not None:
        lines.append(f"robot:     {robot['name']}: {robot['description']}")
    for key in ("scenario", "controller"):
        if report[key] is not None:
            lines.append(f"{key + ':':<10} {json.dumps(report[key], sort_keys=True)}")
    run = report["run"]
    if run:
        lines.append("run:       " + ", ".join(f"{k}={v}" for k, v in sorted(run.items())))
    if report["attachments"]:
        lines.append(
            "attached:  " + ", ".join(f"{k} ({v:,} B)" for k, v in report["attachments"].items())
        )
    rows = report["topics"]
    if rows:
        wt = max(len("topic"), *(len(r["topic"]) for r in rows))
        wm = max(len("type"), *(len(r["msgtype"]) for r in rows))
        lines.append("")
        lines.append(
            f"{'topic':<{wt}}  {'type':<{wm}}  {'count':>9}  {'span_s':>9}  {'rate_hz':>9}  "
            f"{'max_gap_s':>9}  {'gaps>5T':>7}"
        )
        for r in rows:
            lines.append(
                f"{r['topic']:<{wt}}  {r['msgtype']:<{wm}}  {r['message_count']:>9,}  "
                f"{r['span_s']:>9.3f}  {r['rate_hz']:>9.2f}  {r['max_gap_s']:>9.3f}  "
                f"{r['gaps_over_5x_period']:>7}"
            )
    return "\n".join(lines)

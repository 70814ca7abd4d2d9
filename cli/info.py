"""`amr-tool info LOG`: topics, rates, gaps and metadata of a ROS 2 MCAP log, decoding nothing."""

from __future__ import annotations

import json
from datetime import UTC, datetime
from typing import Any

import click

from amr_tool.datasets.log_info import info_report
from amr_tool.datasets.mcap_log import scan_log
from amr_tool.errors import DamagedLogError


def _utc(t_ns: int) -> str:
    return datetime.fromtimestamp(t_ns / 1e9, tz=UTC).isoformat(timespec="milliseconds")


def _text(report: dict[str, Any]) -> str:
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


@click.command("info")
@click.argument("log", type=click.Path(dir_okay=True, path_type=str))
@click.option("--json", "as_json", is_flag=True, help="Print the same information as JSON.")
def info(log: str, as_json: bool) -> None:
    """Show LOG's topics (types, counts, rates, time span, gaps) and its metadata.

    Works on any ROS 2 MCAP log. Gaps: the largest interval between two messages of a topic
    and the number of intervals longer than five median periods. A damaged log prints what
    could be read, then its warnings, and exits with status 3.
    """
    scan = scan_log(log)
    report = info_report(scan)
    if as_json:
        click.echo(json.dumps(report, indent=2, sort_keys=True))
    else:
        click.echo(_text(report))
        for warning in scan.warnings:
            click.echo(f"warning: {warning}", err=True)
    if scan.damaged:
        raise DamagedLogError(
            f"Log {log} is damaged ({len(scan.warnings)} problems, listed above); the figures "
            "cover only what could be read. Re-record it, or use the readable part as it is."
        )

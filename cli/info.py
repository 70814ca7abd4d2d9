"""`amr-tool info LOG`: topics, rates, gaps and metadata of a ROS 2 MCAP log, decoding nothing."""

from __future__ import annotations

import json

import click

from amr_tool.datasets.log_info import info_report, info_text
from amr_tool.datasets.mcap import scan_log
from amr_tool.errors import DamagedLogError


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
        click.echo(info_text(report))
        for warning in scan.warnings:
            click.echo(f"warning: {warning}", err=True)
    if scan.damaged:
        raise DamagedLogError(
            f"Log {log} is damaged ({len(scan.warnings)} problems, listed above); the figures "
            "cover only what could be read. Re-record it, or use the readable part as it is."
        )

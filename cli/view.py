"""`amr-tool view LOG|RRD`: open a recording in the rerun viewer, making one from a log first."""

from __future__ import annotations

import os
import shlex
import stat
import subprocess
import sys
from pathlib import Path

import click

from amr_tool.cli.options import output_file_option, robot_option
from amr_tool.errors import AmrToolError, DamagedLogError, LogReadError, UsageError

RRD_MAGIC = b"RRF"  # every .rrd starts with RRF0 / RRF2 (0.41 writes RRF2)
MCAP_MAGIC = b"\x89MCAP"


@click.command("view")
@click.argument("path", type=click.Path(exists=True, path_type=Path))
@click.option(
    "--web", is_flag=True, help="Serve the web viewer on 127.0.0.1 instead of the native one."
)
@click.option(
    "--port",
    type=click.IntRange(1, 65535),
    default=None,
    help="Port the viewer serves the recording on (gRPC; rerun's default 9876).",
)
@click.option(
    "--web-port",
    type=click.IntRange(1, 65535),
    default=None,
    help="With --web: HTTP port of the viewer page (rerun's default 9090).",
)
@output_file_option(
    "output",
    "For a log: where to write its recording (default: beside the log, suffix .rrd).",
    required=False,
)
@robot_option(
    "Robot description TOML for a log without one (default: the log's; else its "
    "/robot_description URDF, else a plain body on two wheels).",
    dest="robot_path",
)
@click.option(
    "--no-open", is_flag=True, help="Write the recording and print the viewer command only."
)
def view(
    path: Path,
    web: bool,
    port: int | None,
    web_port: int | None,
    output: Path | None,
    robot_path: Path | None,
    no_open: bool,
) -> None:
    """Open PATH (.rrd, or an MCAP log turned into a recording first) in the rerun viewer.

    A log shows its own topics (truth, reference, caster angles, loads, torques); run
    `amr-tool analyze LOG --rrd FILE` for a recording with the estimators' results.
    """
    from amr_tool.datasets import rerun_viewer

    kind = _kind(path)
    if web_port is not None and not web:
        raise UsageError("--web-port only applies with --web.")
    if kind == "mcap":
        from amr_tool.estimators.analysis.outputs import write_log_recording

        default = path.with_name(path.name + ".rrd") if path.is_dir() else path.with_suffix(".rrd")
        rrd = output if output is not None else default
        if rrd.resolve() == path.resolve():
            raise UsageError(f"--output {rrd} would overwrite the log; choose another path.")
        summary, damaged = write_log_recording(path, rrd, robot_path, progress=_stderr)
        click.echo(
            f"wrote {rrd}: {len(summary.entities)} entities, {summary.values_logged} values "
            f"in {summary.export_s:.2f} s"
        )
        for entity, rows in summary.dropped.items():
            click.echo(f"warning: {entity}: {rows} non-finite samples left out", err=True)
        if damaged:
            raise DamagedLogError(
                f"Log {path} is damaged (warnings above); {rrd} shows only its readable part. "
                "Re-record it, or use the recording as it is."
            )
    else:
        if output is not None or robot_path is not None:
            raise UsageError("--output and --robot apply to a log, not to an .rrd recording.")
        rrd = path
    try:
        command = rerun_viewer.viewer_command(rrd, web=web, port=port, web_port=web_port)
    except FileNotFoundError:
        raise AmrToolError(
            "The rerun viewer binary is not installed (it comes with rerun-sdk). Install it "
            "with `pip install 'rerun-sdk>=0.41,<0.42'`, or open the file elsewhere."
        ) from None
    if web:
        click.echo(f"web viewer: {rerun_viewer.web_viewer_url(port=port, web_port=web_port)}")
    if no_open:
        click.echo(shlex.join(command))
        return
    if not web and sys.platform.startswith("linux") and not _has_display():
        raise UsageError(
            "No display for the native viewer (DISPLAY and WAYLAND_DISPLAY are unset). Use "
            "--web to serve the web viewer on localhost, or --no-open to only write the file."
        )
    click.echo("starting the viewer (Ctrl-C to stop)", err=True)
    completed = subprocess.run(command, check=False)
    if completed.returncode not in (0, 130, -2):
        raise AmrToolError(f"The rerun viewer exited with status {completed.returncode}.")


def _kind(path: Path) -> str:
    if path.is_dir():
        return "mcap"  # a bag directory (datasets/mcap/bag.py)
    # O_NONBLOCK and a regular-file check: reading a FIFO would wait for a writer forever.
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        raise LogReadError(
            str(path), f"it cannot be opened ({exc.strerror})", "Check it."
        ) from None
    with os.fdopen(fd, "rb") as f:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise LogReadError(
                str(path),
                "it is not a regular file (a pipe, socket or device)",
                "Save it to a file first and pass that file.",
            )
        head = f.read(8)
    if head.startswith(RRD_MAGIC):
        return "rrd"
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    raise LogReadError(
        str(path),
        f"it is neither a rerun recording (.rrd) nor an MCAP log (its first bytes are {head!r})",
        "Pass an .rrd written by `amr-tool analyze --rrd` or an .mcap log.",
    )


def _has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _stderr(line: str) -> None:
    click.echo(line, err=True)

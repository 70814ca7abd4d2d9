"""The rerun viewer as a program: where its binary is, the command line that opens a recording
(native or web) and the address of the web viewer's page. No rerun import: the binary is found
through its package's location (docs/VIEWER.md).
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import sys
from pathlib import Path

DEFAULT_PORT = 9876  # the viewer's gRPC port (rerun's default)
DEFAULT_WEB_PORT = 9090  # the web viewer's HTTP port (rerun's default)


def rerun_executable() -> str | None:
    """The rerun viewer binary shipped with rerun-sdk (in the `rerun_cli` package), or None.

    The binary itself, not the `rerun` console script: that wrapper runs the binary as a child,
    so stopping the wrapper would leave the viewer (and its ports) running.
    """
    override = os.environ.get("RERUN_CLI_PATH")  # the wrapper's own override
    if override:
        return override
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.submodule_search_locations:
        folder = Path(next(iter(spec.submodule_search_locations)))
        for candidate in (
            folder / "Rerun.app" / "Contents" / "MacOS" / "Rerun",
            folder / "rerun",
            folder / "rerun.exe",
        ):
            if candidate.is_file():
                return str(candidate)
    beside = shutil.which("rerun", path=str(Path(sys.executable).parent))
    return beside or shutil.which("rerun")


def viewer_command(
    path: str | Path, *, web: bool = False, port: int | None = None, web_port: int | None = None
) -> list[str]:
    """Command line that opens `path` (.rrd) in the native viewer, or serves the web viewer.

    web serves on 127.0.0.1 only: `port` is the gRPC port (default 9876), `web_port` the HTTP
    port of the page (default 9090).
    """
    exe = rerun_executable()
    if exe is None:
        raise FileNotFoundError("the rerun viewer binary (installed with rerun-sdk) is not on PATH")
    cmd = [exe, str(path)]
    if web:
        cmd += ["--web-viewer", "--bind", "127.0.0.1"]
        if web_port is not None:
            cmd += ["--web-viewer-port", str(web_port)]
    if port is not None:
        cmd += ["--port", str(port)]
    return cmd


def web_viewer_url(*, port: int | None = None, web_port: int | None = None) -> str:
    """Address of the page `viewer_command(..., web=True)` serves, with its data source."""
    grpc = f"rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{port or DEFAULT_PORT}%2Fproxy"
    return f"http://127.0.0.1:{web_port or DEFAULT_WEB_PORT}/?url={grpc}"

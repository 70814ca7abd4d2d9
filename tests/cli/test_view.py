"""`amr-tool view`: argument handling, the log -> recording conversion, and the web viewer.

The conversion test writes a log from closed forms with the MCAP writer, runs the command
(`--no-open`, so no viewer starts) and reads the .rrd back with rerun's own reader: the values
there must be the closed forms, which passed through the log reader and the export.
"""

from __future__ import annotations

import base64
import fcntl
import json
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest
from click.testing import CliRunner
from rerun.chunk import RrdReader

from amr_tool.cli.main import cli, main
from amr_tool.datasets import topics
from amr_tool.datasets.mcap import LogWriter
from amr_tool.datasets.recording_inputs import RecordingInputs
from amr_tool.datasets.rerun_recording import write_recording
from amr_tool.datasets.robot import CASTERS, WHEELS, Payload, thesis_robot
from amr_tool.errors import ExitCode

T0_NS = 1_000_000_000
N = 400  # 4 s at 100 Hz
RADIUS_M, OMEGA_RADPS = 1.5, 0.4
LATERAL_OFFSET_M = 0.07  # the reference runs this far left of the robot
LOADS_N = (210.0, 200.0, 60.0, 55.0, 50.0, 45.0)


def _t_ns() -> np.ndarray:
    return T0_NS + np.arange(N, dtype=np.int64) * 10_000_000


def _s() -> np.ndarray:
    return (_t_ns() - T0_NS) * 1e-9


def _odom(x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> dict[str, np.ndarray]:
    zeros = np.zeros_like(x)
    return {
        "pose.pose.position.x": x,
        "pose.pose.position.y": y,
        "pose.pose.position.z": zeros,
        "pose.pose.orientation.x": zeros,
        "pose.pose.orientation.y": zeros,
        "pose.pose.orientation.z": np.sin(yaw / 2),
        "pose.pose.orientation.w": np.cos(yaw / 2),
        "pose.covariance": np.zeros((x.size, 36)),
        "twist.covariance": np.zeros((x.size, 36)),
    }


def _write_log(path: Path) -> None:
    """A circle (truth), the same circle shifted left (reference), swivels, encoders, loads."""
    t, s = _t_ns(), _s()
    yaw = OMEGA_RADPS * s
    x, y = RADIUS_M * np.sin(yaw), RADIUS_M * (1 - np.cos(yaw))
    robot = thesis_robot().with_payload(
        Payload(mass_kg=20.0, position_m=(0.4, 0.2), size_m=(0.3, 0.3, 0.2))
    )
    with LogWriter(path) as log:
        log.add_metadata(topics.META_ROBOT, {"toml": robot.source})
        log.add_metadata(topics.META_SCENARIO, {"json": json.dumps({"kind": "test"})})
        log.write_columns(topics.TRUE_ODOM, topics.ODOM_TYPE, t, _odom(x, y, yaw), frame_id="map")
        ref_x = x - LATERAL_OFFSET_M * np.sin(yaw)
        ref_y = y + LATERAL_OFFSET_M * np.cos(yaw)
        log.write_columns(
            topics.REFERENCE, topics.ODOM_TYPE, t, _odom(ref_x, ref_y, yaw), frame_id="odom"
        )
        swivel = np.stack([0.1 * (k + 1) * np.sin(s) for k in range(len(CASTERS))], axis=1)
        log.write_columns(
            topics.TRUE_CASTERS,
            topics.JOINT_STATE_TYPE,
            t,
            {"position": swivel},
            names=topics.SWIVEL_JOINTS,
        )
        wheels = np.stack([3.0 * s, 2.0 * s], axis=1)
        log.write_columns(
            topics.JOINT_STATES,
            topics.JOINT_STATE_TYPE,
            t,
            {
                "position": wheels,
                "velocity": np.ones_like(wheels),
                "effort": np.stack([1.5 + 0 * s, -0.5 + 0 * s], 1),
            },
            names=topics.DRIVE_JOINTS,
        )
        for wheel, load in zip(WHEELS, LOADS_N, strict=True):
            log.write_columns(
                topics.mount_wrench_topic(wheel),
                topics.WRENCH_TYPE,
                t,
                {"wrench.force.z": load + np.sin(s)},
                frame_id=topics.mount_frame(wheel),
            )


def _scalars(path: Path) -> dict[str, np.ndarray]:
    """Entity:component -> its temporal values, (N,) or (N, instances), with rerun's reader."""
    out: dict[str, list[np.ndarray]] = {}
    for chunk in RrdReader(path).stream():
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name in ("Scalars:scalars", "Arrows3D:origins", "Transform3D:quaternion"):
                rows = batch.column(name).to_pylist()
                out.setdefault(f"{chunk.entity_path.lstrip('/')}:{name}", []).append(
                    np.array([r[0] if len(r) == 1 else r for r in rows])
                )
            elif name == "time":
                t = batch.column(name).cast(pa.int64()).to_numpy()
                out.setdefault(f"{chunk.entity_path.lstrip('/')}:time", []).append(t)
    return {k: np.concatenate(v) for k, v in out.items()}


@pytest.fixture(scope="module")
def log_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("log") / "circle.mcap"
    _write_log(path)
    return path


def test_a_log_becomes_a_recording_of_its_own_topics(log_path: Path, tmp_path: Path) -> None:
    rrd = tmp_path / "circle.rrd"
    result = CliRunner().invoke(cli, ["view", str(log_path), "--no-open", "-o", str(rrd)])
    assert result.exit_code == 0, result.output
    assert f"wrote {rrd}" in result.output and str(rrd) in result.output.splitlines()[-1]
    values = _scalars(rrd)
    s = _s()
    # The 3D views at 30 Hz (VIEWER.md): at 10 ms the first sample of the k-th 1/30 s interval
    # is ceil(10 k / 3); the plots keep every sample.
    scene = np.unique(-(-np.arange(N) * 10 // 3))
    scene = scene[scene < N]
    yaw = OMEGA_RADPS * s[scene]
    np.testing.assert_allclose(
        values["world/poses/truth:Arrows3D:origins"][:, :2],
        np.c_[RADIUS_M * np.sin(yaw), RADIUS_M * (1 - np.cos(yaw))],
        rtol=2e-7,
        atol=2e-7,  # float32 in the recording
    )
    np.testing.assert_array_equal(values["world/poses/truth:time"], (_t_ns() - T0_NS)[scene])
    for k, wheel in enumerate(CASTERS):
        got = values[f"plots/casters/{wheel.label}/measured_deg:Scalars:scalars"]
        np.testing.assert_allclose(
            got, np.rad2deg(0.1 * (k + 1) * np.sin(s)), rtol=1e-12, atol=1e-12
        )
    loads = values["plots/forces/vertical_loads:Scalars:scalars"]  # instances in Wheel order
    np.testing.assert_allclose(loads, np.array(LOADS_N) + np.sin(s)[:, None], rtol=1e-12)
    # The reference is the truth shifted left by the offset at the same yaw: Kanayama's error in
    # the robot frame is (0, offset, 0) exactly. Columns: e_x_m, e_y_m, e_yaw_rad.
    error = values["plots/controller/tracking_error:Scalars:scalars"]
    np.testing.assert_allclose(error[:, 1], LATERAL_OFFSET_M, rtol=1e-9)
    np.testing.assert_allclose(error[:, [0, 2]], 0.0, atol=1e-12)
    torque = values["plots/controller/torques:Scalars:scalars"]
    np.testing.assert_array_equal(torque, np.tile([1.5, -0.5], (N, 1)))


def test_an_rrd_opens_with_the_viewer_binary(tmp_path: Path) -> None:
    rrd = tmp_path / "r.rrd"
    write_recording(rrd, RecordingInputs(robot=thesis_robot()))
    result = CliRunner().invoke(cli, ["view", str(rrd), "--no-open"])
    assert result.exit_code == 0, result.output
    command = result.output.split()
    assert (
        Path(command[0]).name == "rerun"
        and command[1] == str(rrd)
        and "--web-viewer" not in command
    )
    result = CliRunner().invoke(
        cli, ["view", str(rrd), "--no-open", "--web", "--port", "9400", "--web-port", "9401"]
    )
    assert result.exit_code == 0, result.output
    assert (
        "http://127.0.0.1:9401/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9400%2Fproxy" in result.output
    )
    assert "--web-viewer --bind 127.0.0.1 --web-viewer-port 9401 --port 9400" in result.output


def _exit_code(argv: list[str]) -> int:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    return int(exc.value.code or 0)


def test_bad_arguments_are_usage_errors(
    tmp_path: Path, log_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    # Unusable input is exit 4 for every command (README.md), options are 2.
    assert _exit_code(["view", str(text), "--no-open"]) == ExitCode.BAD_INPUT
    assert "neither a rerun recording" in capsys.readouterr().err
    assert _exit_code(["view", str(tmp_path / "missing.rrd")]) == ExitCode.BAD_INPUT
    assert _exit_code(["view", str(log_path), "--no-open", "--web-port", "9000"]) == ExitCode.USAGE
    assert _exit_code(["view", str(log_path), "--no-open", "-o", str(log_path)]) == ExitCode.USAGE
    assert "overwrite the log" in capsys.readouterr().err


def test_no_display_refuses_instead_of_hanging(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    rrd = tmp_path / "r.rrd"
    write_recording(rrd, RecordingInputs(robot=thesis_robot()))
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)

    def never(*args: object, **kwargs: object) -> None:
        raise AssertionError("the viewer must not start")

    monkeypatch.setattr(subprocess, "run", never)
    result = CliRunner().invoke(cli, ["view", str(rrd)], standalone_mode=False)
    assert result.exception is not None and "No display" in str(result.exception)


# --- the web viewer in headless Chromium ----------------------------------------------------

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
PLOT_RGB = (230, 70, 50)  # the first series colour of a panel (recording_inputs.PALETTE[0])


class _DevTools:
    """The Chrome DevTools protocol over --remote-debugging-pipe (fds 3 and 4, NUL-framed JSON)."""

    def __init__(self, args: list[str]) -> None:
        to_child, self._to = os.pipe()
        self._from, from_child = os.pipe()
        # Move the child's ends above 3 and 4 first, so wiring them there clobbers nothing.
        high = [fcntl.fcntl(fd, fcntl.F_DUPFD, 10) for fd in (to_child, from_child)]
        os.close(to_child)
        os.close(from_child)

        def wire() -> None:
            os.dup2(high[0], 3)
            os.dup2(high[1], 4)

        self.proc = subprocess.Popen(
            [*args, "--remote-debugging-pipe"],
            pass_fds=(3, 4),
            preexec_fn=wire,
            start_new_session=True,  # its own process group: close() ends every child
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        for fd in high:
            os.close(fd)
        self._buf = b""
        self._id = 0

    def call(
        self, method: str, params: dict[str, Any] | None = None, session: str | None = None
    ) -> dict[str, Any]:
        self._id += 1
        msg: dict[str, object] = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._to, json.dumps(msg).encode() + b"\0")
        while True:
            while b"\0" not in self._buf:
                chunk = os.read(self._from, 1 << 16)
                if not chunk:
                    raise EOFError("chromium closed the DevTools pipe")
                self._buf += chunk
            raw, self._buf = self._buf.split(b"\0", 1)
            reply = json.loads(raw)
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(reply["error"])
                return reply["result"]  # type: ignore[no-any-return]

    def close(self) -> None:
        _kill_group(self.proc)
        os.close(self._to)
        os.close(self._from)


def _kill_group(proc: subprocess.Popen[bytes]) -> None:
    """End a process started with start_new_session=True and everything it started."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(timeout=10)


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _plot_pixels(png: bytes) -> int:
    from io import BytesIO

    from PIL import Image

    rgb = np.asarray(Image.open(BytesIO(png)).convert("RGB")).astype(int)
    return int((np.abs(rgb - np.array(PLOT_RGB)).max(axis=2) <= 12).sum())


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install chromium)")
def test_web_viewer_loads_the_recording_in_headless_chromium(tmp_path: Path) -> None:
    """The page served by `view --web` draws the recording's plot (software WebGL, ~10-60 s)."""
    import pandas as pd

    from amr_tool.datasets.rerun_viewer import viewer_command, web_viewer_url

    t = np.arange(300, dtype=np.int64) * 10_000_000
    series = {"check/sine": pd.DataFrame({"t_ns": t, "value": np.sin(t * 2e-9)})}
    rrd = tmp_path / "web.rrd"
    write_recording(rrd, RecordingInputs(robot=thesis_robot(), series=series))
    port, web_port = _free_port(), _free_port()
    viewer = subprocess.Popen(
        viewer_command(rrd, web=True, port=port, web_port=web_port),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "BROWSER": "true"},  # no browser of its own
        start_new_session=True,
    )
    assert CHROMIUM is not None
    browser = _DevTools(
        [
            CHROMIUM,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--enable-unsafe-swiftshader",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-crash-reporter",
            "--disable-breakpad",
            "--no-first-run",
            f"--user-data-dir={tempfile.mkdtemp(dir=tmp_path)}",
            "about:blank",
        ]
    )
    try:
        target = browser.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = browser.call("Target.attachToTarget", {"targetId": target, "flatten": True})[
            "sessionId"
        ]
        browser.call(
            "Emulation.setDeviceMetricsOverride",
            {"width": 1600, "height": 1000, "deviceScaleFactor": 1, "mobile": False},
            session,
        )
        time.sleep(1.0)  # let the viewer bind its ports
        browser.call(
            "Page.navigate", {"url": web_viewer_url(port=port, web_port=web_port)}, session
        )
        pixels = 0
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            time.sleep(3)
            shot = browser.call("Page.captureScreenshot", {"format": "png"}, session)
            pixels = _plot_pixels(base64.b64decode(shot["data"]))
            if pixels > 400:
                break
        (tmp_path / "last.png").write_bytes(base64.b64decode(shot["data"]))
        assert pixels > 400, f"no plot drawn after 120 s ({pixels} plot-coloured pixels)"
    finally:
        browser.close()
        _kill_group(viewer)

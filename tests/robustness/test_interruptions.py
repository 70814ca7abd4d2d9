"""Interruptions, through real subprocesses of the installed `amr-tool`: a simulation killed
with SIGKILL, an analysis killed midway, two analyses racing for one output directory, and a
few bad inputs proving that no traceback reaches stderr."""

from __future__ import annotations

import json
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from amr_tool.datasets import topics
from amr_tool.datasets.mcap import PARTIAL_SUFFIX, read_log

AMR_TOOL = str(Path(sys.executable).with_name("amr-tool"))
TIMEOUT_S = 120
CHUNK_INTERVAL_S = 1.0  # the writer's default, which simulate uses


class _Lines:
    """A process's stderr lines, read by a thread, so waiting for one can time out."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.queue: queue.Queue[str | None] = queue.Queue()
        self.seen: list[str] = []
        assert proc.stderr is not None
        stream = proc.stderr

        self.arrived: dict[str, float] = {}  # line -> monotonic time it was read

        def pump() -> None:
            for line in stream:
                self.arrived[line] = time.monotonic()
                self.queue.put(line)
            self.queue.put(None)

        self.stream = stream
        self.thread = threading.Thread(target=pump, daemon=True)
        self.thread.start()

    def close(self) -> None:
        """After the process is gone: the pump sees end of file, then the pipe is closed."""
        self.thread.join(timeout=TIMEOUT_S)
        self.stream.close()

    def wait_for(self, pattern: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self.queue.get(timeout=left)
            except queue.Empty:
                break
            if line is None:
                break
            self.seen.append(line)
            if re.search(pattern, line):
                return
        raise AssertionError(f"no line matching {pattern!r} in time:\n{''.join(self.seen)}")

    def drain(self, timeout_s: float = 1.0) -> str:
        """Whatever arrives within `timeout_s` (the process is stopped or gone)."""
        out = []
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self.queue.get(timeout=left)
            except queue.Empty:
                break
            if line is None:
                break
            out.append(line)
        self.seen += out
        return "".join(out)


def _popen(argv: list[str]) -> tuple[subprocess.Popen[str], _Lines]:
    proc = subprocess.Popen(
        [AMR_TOOL, *argv], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True
    )
    return proc, _Lines(proc)


def _run(argv: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [AMR_TOOL, *argv], capture_output=True, text=True, timeout=TIMEOUT_S, check=False
    )


@pytest.mark.slow
@pytest.mark.sim
def test_simulate_killed_keeps_all_but_the_last_chunk_interval(tmp_path: Path) -> None:
    """SIGKILL at a random moment: info and analyze read the .partial log, which holds every
    message up to at most one chunk interval (1 s of log time) before the moment of the kill."""
    rng = np.random.default_rng(int.from_bytes(os.urandom(4), "little"))
    out = tmp_path / "killed.mcap"
    proc, lines = _popen(["simulate", "--scenario", "straight", "--duration", "60", "-o", str(out)])
    try:
        lines.wait_for(r"simulating:\s+2\.0/", TIMEOUT_S)
        time.sleep(float(rng.uniform(0.0, 2.0)))
        # Stop first, so the last progress line read is the last one written before the kill.
        proc.send_signal(signal.SIGSTOP)
        stopped_at = time.monotonic()
        tail = "".join(lines.seen) + lines.drain()
        proc.kill()
        proc.wait(timeout=TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=TIMEOUT_S)
        lines.close()
    reported = [float(m) for m in re.findall(r"simulating:\s+([0-9.]+)/", tail)] or [2.0]
    reached_s = max(reported)  # the simulation had reached at least this log time

    partial = Path(str(out) + PARTIAL_SUFFIX)
    assert partial.exists() and not out.exists()
    log = read_log(partial)
    assert log.damaged
    imu = log.topics[topics.IMU]
    t0 = min(int(t.log_time_ns[0]) for t in log.topics.values() if len(t))
    recovered_s = (int(imu.log_time_ns[-1]) - t0) * 1e-9
    lost_s = reached_s - recovered_s
    # An estimate of where the simulation really stood: the last line's time plus its real-time
    # factor times the wall time from that line to the stop (printed for the record only).
    last = [x for x in lines.seen if re.search(r"simulating:\s+([0-9.]+)/", x)][-1]
    rtf = float(re.search(r"([0-9.]+)x real time", last).group(1))  # type: ignore[union-attr]
    estimate_s = reached_s + rtf * (stopped_at - lines.arrived[last])
    print(
        f"SIGKILL: reported {reached_s:.2f} s, estimated {estimate_s:.2f} s, recovered "
        f"{recovered_s:.3f} s: lost {lost_s:.3f} s after the last report, "
        f"~{estimate_s - recovered_s:.2f} s estimated"
    )
    assert lost_s <= CHUNK_INTERVAL_S + 0.01, (reached_s, recovered_s)
    # The progress line comes every simulated second and the callback every 0.5 s, so the
    # simulation stood at most 1.5 s past `reached_s`: the loss is below 2.5 s in any case.
    assert recovered_s > 0.0

    info = _run(["info", str(partial)])
    assert info.returncode == 3 and "Traceback" not in info.stderr, info.stderr
    assert f"{len(imu):>9,}" in info.stdout  # info counts what the reader decodes
    analysis = _run(["analyze", str(partial), "-o", str(tmp_path / "a"), "--only", "ekf"])
    assert analysis.returncode == 3 and "Traceback" not in analysis.stderr, analysis.stderr
    report = json.loads((tmp_path / "a" / "metrics.json").read_text())
    assert report["log"]["damaged"] is True and report["estimators"]["ekf"]


@pytest.fixture(scope="module")
def long_log(tmp_path_factory: pytest.TempPathFactory, kit: ModuleType) -> Path:
    """A synthetic log long enough that analyze takes a while (60 s)."""
    return kit.write_log(tmp_path_factory.mktemp("long") / "long.mcap", duration_s=60.0)  # type: ignore[no-any-return]


def _complete(out: Path) -> bool:
    """metrics.json exists and every table and trajectory it implies is there and whole."""
    metrics = out / "metrics.json"
    if not metrics.exists():
        return False
    report = json.loads(metrics.read_text())
    import pyarrow.parquet as pq

    for name in report["estimators"]:
        for parquet in out.glob(f"{name}_*.parquet"):
            pq.read_table(parquet)  # raises on a half-written file
    return True


@pytest.mark.slow
def test_analyze_killed_midway_leaves_nothing_that_looks_complete(
    tmp_path: Path, long_log: Path
) -> None:
    """Killed while writing (after an earlier complete run into the same directory): no
    metrics.json is left to vouch for a mix of old and new files; the next run succeeds."""
    out = tmp_path / "out"
    first = _run(["analyze", str(long_log), "-o", str(out)])
    assert first.returncode == 0, first.stderr
    rng = np.random.default_rng(int.from_bytes(os.urandom(4), "little"))
    killed = False
    # The kill lands at a random instant after the EKF; a run that finished first (alive
    # but past writing metrics.json) proves nothing, so try again with a shorter delay. A
    # metrics.json older than the attempt is the earlier run's: the failure looked for.
    for attempt in range(6):
        started = time.time()
        proc, lines = _popen(["analyze", str(long_log), "-o", str(out)])
        try:
            lines.wait_for(r"analyze: (ekf: \d+ measurements|writing)", TIMEOUT_S)
            time.sleep(float(rng.uniform(0.0, 0.3)) / 4**attempt)
            killed = proc.poll() is None
            proc.kill()
            proc.wait(timeout=TIMEOUT_S)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=TIMEOUT_S)
            lines.close()
        metrics = out / "metrics.json"
        if killed and metrics.exists() and metrics.stat().st_mtime >= started:
            killed = False  # this run wrote it: it had finished and was exiting
        if killed:
            break
    assert killed, "every run finished before the kill"
    assert not (out / "metrics.json").exists(), sorted(p.name for p in out.iterdir())
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp") and not p.name.startswith(".")]
    again = _run(["analyze", str(long_log), "-o", str(out)])  # the dead run's lock is stale
    assert again.returncode == 0, again.stderr
    assert _complete(out)


@pytest.mark.slow
def test_two_analyses_into_one_directory(tmp_path: Path, long_log: Path) -> None:
    """The second gets exit 5 and a clear message while the first holds the directory; the
    first's outputs are its own."""
    out = tmp_path / "shared"
    first, lines = _popen(["analyze", str(long_log), "-o", str(out)])
    try:
        lines.wait_for(r"analyze: reading", TIMEOUT_S)
        first.send_signal(signal.SIGSTOP)  # holds the lock for as long as the second runs
        second = _run(["analyze", str(long_log), "-o", str(out)])
        first.send_signal(signal.SIGCONT)
        assert first.wait(timeout=TIMEOUT_S) == 0, "".join(lines.seen) + lines.drain()
    finally:
        if first.poll() is None:
            first.kill()
            first.wait(timeout=TIMEOUT_S)
        lines.close()
    assert second.returncode == 5, second.stderr
    assert "in use by another amr-tool run" in second.stderr and "Traceback" not in second.stderr
    assert _complete(out)
    assert not (out / ".amr-tool.lock").exists()


@pytest.mark.parametrize(
    ("argv", "code"),
    [
        (["info", "{tmp}/notes.mcap"], 4),
        (["analyze", "{tmp}/cut.mcap", "-o", "{tmp}/o"], 3),
        (["view", "{tmp}/missing.mcap", "--no-open"], 4),
        (["analyze", "{tmp}/cut.mcap", "--only", "nope"], 2),
    ],
    ids=["info-not-mcap", "analyze-cut", "view-missing", "analyze-bad-option"],
)
def test_no_traceback_reaches_stderr(
    tmp_path: Path, tiny_log: bytes, argv: list[str], code: int
) -> None:
    (tmp_path / "notes.mcap").write_text("not a log\n")
    (tmp_path / "cut.mcap").write_bytes(tiny_log[: len(tiny_log) * 2 // 3])
    result = _run([a.format(tmp=tmp_path) for a in argv])
    assert result.returncode == code, result.stderr
    assert "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines()[-1].startswith(("amr-tool: error: ", "Error: "))

"""`simulate` streams its log: blocks equal one pass, and a killed run leaves a readable log."""

from __future__ import annotations

import dataclasses
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from amr_tool.datasets.mcap import read_log
from amr_tool.datasets.robot import thesis_robot
from amr_tool.errors import ExitCode
from amr_tool.sim.control import ControllerConfig
from amr_tool.sim.log_writer import write_log
from amr_tool.sim.record import EPOCH_NS, SimRecord
from amr_tool.sim.run import ClosedLoop, run_world, simulate
from amr_tool.sim.scenarios import scenario

pytestmark = pytest.mark.sim

AMR_TOOL = Path(sys.executable).with_name("amr-tool")


def _same_log(a: Path, b: Path) -> None:
    """Decoded content equal, bit for bit: every topic's stamps and every column."""
    la, lb = read_log(a), read_log(b)
    assert not la.damaged and not lb.damaged
    assert set(la.topics) == set(lb.topics)
    assert la.metadata == lb.metadata
    for topic, data in la.topics.items():
        other = lb.topics[topic]
        np.testing.assert_array_equal(data.stamp_ns, other.stamp_ns, err_msg=topic)
        for name in data.columns:
            np.testing.assert_array_equal(data.column(name), other.column(name), err_msg=topic)


def test_streamed_log_equals_one_bulk_write_of_the_whole_run(tmp_path):
    """Independent path: one block for the whole run (the sensor models over whole arrays,
    then one bulk write) against the streamed log cut into 1 s blocks (encoder velocity, IMU
    acceleration and noise carried across the cuts). The closed loop makes every topic move."""
    robot = thesis_robot()
    scen = scenario("circle")
    config = ControllerConfig()
    streamed = tmp_path / "streamed.mcap"
    blocks: list[SimRecord] = []
    summary = simulate(scen, robot, config, duration_s=2.5, seed=5, out_path=streamed)
    whole = run_world(
        scen,
        robot,
        ClosedLoop(config, robot),
        duration_s=2.5,
        seed=5,
        block_s=1000.0,
        block_sink=blocks.append,
    )
    assert len(blocks) == 1
    bulk = tmp_path / "bulk.mcap"
    assert write_log(whole, bulk) == summary.messages
    _same_log(streamed, bulk)


def test_blocks_concatenate_to_the_returned_record():
    blocks: list[SimRecord] = []
    rec = run_world(
        scenario("caster_turn_s0"),
        thesis_robot(),
        None,
        duration_s=2.2,
        seed=1,
        block_sink=blocks.append,
    )
    # [0, 1), [1, 2), then the rest [2, 2.2]
    assert [b.gt_t_s[0] for b in blocks] == pytest.approx([0.0, 1.0, 2.0])
    assert all(b.gt_t_s[-1] < b.gt_t_s[0] + 1.0 for b in blocks)
    for f in dataclasses.fields(SimRecord):
        value = getattr(rec, f.name)
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(
                value, np.concatenate([getattr(b, f.name) for b in blocks]), err_msg=f.name
            )


@pytest.mark.slow
def test_sigkill_leaves_a_log_readable_to_the_last_second(tmp_path):
    """Kill `amr-tool simulate` outright at a random moment past the first seconds; the
    `.partial` file must read (read_log and `amr-tool info`) up to within 1 s plus one chunk
    of the simulated time the progress output last reported."""
    out = tmp_path / "killed.mcap"
    kill_after_s = float(np.random.default_rng(20261213).uniform(2.5, 4.5))
    proc = subprocess.Popen(
        [str(AMR_TOOL), "simulate", "--scenario", "straight", "--duration", "20", "-o", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    reported = -1.0
    try:
        assert proc.stderr is not None
        for line in proc.stderr:
            m = re.match(r"simulating:\s+([0-9.]+)/", line)
            if m:
                reported = float(m.group(1))
                if reported >= kill_after_s:
                    os.kill(proc.pid, signal.SIGKILL)
                    break
    finally:
        proc.kill()
        proc.wait(timeout=30)
        if proc.stderr is not None:
            proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    assert reported >= kill_after_s
    partial = Path(str(out) + ".partial")
    assert partial.exists() and not out.exists()

    log = read_log(partial)
    assert log.topics, "no topic recovered"
    end_s = min((d.stamp_ns[-1] - EPOCH_NS) * 1e-9 for d in log.topics.values() if len(d))
    assert reported - 2.0 <= end_s < 20.0
    # every topic holds every sample up to there: nothing lost inside the recovered span
    odom = log.topics["/ground_truth/odom"]
    np.testing.assert_array_equal(np.diff(odom.stamp_ns), 10_000_000)
    info = subprocess.run(
        [str(AMR_TOOL), "info", str(partial)], capture_output=True, text=True, timeout=60
    )
    # info reads it and says it is damaged (no summary or footer): exit 3, partial results
    assert info.returncode == ExitCode.DAMAGED_INPUT, info.stderr
    assert "/ground_truth/odom" in info.stdout


def test_importing_the_world_prints_no_pybullet_banner():
    """pybullet prints "pybullet build time" on stderr at import and "argv[0]=" on stdout
    when a client connects; neither belongs to a command's output."""
    code = (
        "from amr_tool.sim.world import World; from amr_tool.datasets.robot import thesis_robot;"
        " World(thesis_robot()).close()"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0
    assert done.stdout == "" and done.stderr == ""

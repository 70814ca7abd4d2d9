"""OutputDirectory: atomic files, the lock, stale locks, inputs never overwritten, TUM text."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from amr_tool.datasets.outputs import LOCK_NAME, OutputDirectory
from amr_tool.errors import OutputBusyError, UsageError


def test_files_appear_whole_and_the_lock_goes(tmp_path) -> None:
    with OutputDirectory(tmp_path / "o") as out:
        assert (tmp_path / "o" / LOCK_NAME).exists()
        out.write_json("m.json", {"a": np.float64(1.5), "b": np.arange(2)})
        out.write_table("t", pd.DataFrame({"t_ns": np.arange(3, dtype=np.int64)}))
    names = sorted(p.name for p in (tmp_path / "o").iterdir())
    assert names == ["m.json", "t.csv", "t.parquet"]
    assert pd.read_parquet(tmp_path / "o" / "t.parquet")["t_ns"].tolist() == [0, 1, 2]


def test_second_writer_is_refused(tmp_path) -> None:
    with OutputDirectory(tmp_path), pytest.raises(OutputBusyError) as exc:
        with OutputDirectory(tmp_path):
            pass
    assert exc.value.exit_code == 5
    assert LOCK_NAME in str(exc.value)


def test_stale_lock_of_a_dead_process_is_taken_over(tmp_path) -> None:
    proc = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        check=True,
        capture_output=True,
        text=True,
    )
    (tmp_path / LOCK_NAME).write_text(proc.stdout)  # that process has exited
    with OutputDirectory(tmp_path) as out:
        out.write_bytes("x.txt", b"ok")
    assert (tmp_path / "x.txt").read_bytes() == b"ok"
    assert not (tmp_path / LOCK_NAME).exists()


def test_input_files_are_never_written(tmp_path) -> None:
    src = tmp_path / "log.mcap"
    src.write_bytes(b"input")
    link = tmp_path / "alias"
    os.symlink(src, link)
    with OutputDirectory(tmp_path, protect=[src]) as out:
        for name in ("log.mcap", "alias"):
            with pytest.raises(UsageError):
                out.write_bytes(name, b"output")
    assert src.read_bytes() == b"input"


def test_tum_text_round_trips_the_pose(tmp_path) -> None:
    yaw = np.array([0.0, 1.0, -3.0])
    with OutputDirectory(tmp_path) as out:
        out.write_tum("a.tum", np.array([0, 1_500_000_000, 10**18 + 7]), yaw, 2 * yaw, yaw)
    rows = [r.split() for r in (tmp_path / "a.tum").read_text().splitlines()[1:]]
    assert [r[0] for r in rows] == ["0.000000000", "1.500000000", "1000000000.000000007"]
    q = np.array([[float(v) for v in r[4:]] for r in rows])
    np.testing.assert_allclose(2 * np.arctan2(q[:, 2], q[:, 3]), yaw, atol=1e-8)


def test_long_tum_text_is_written_in_row_order_and_parses_back(tmp_path) -> None:
    """Above the size that formats row slices on several threads: every line in order,
    values as numpy's own parser reads them."""
    n = 120_001
    rng = np.random.default_rng(3)
    t_ns = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 5_000_000
    x, y = rng.normal(size=(2, n)) * 50
    yaw = rng.uniform(-np.pi, np.pi, n)
    with OutputDirectory(tmp_path) as out:
        out.write_tum("long.tum", t_ns, x, y, yaw)
    lines = (tmp_path / "long.tum").read_text().splitlines()
    assert lines[0] == "# timestamp x y z qx qy qz qw" and len(lines) == n + 1
    stamps = [line.split(" ", 1)[0] for line in lines[1:]]
    assert stamps[0] == "1700000000.000000000" and stamps[-1] == "1700000600.000000000"
    sec, nsec = np.array([s.split(".") for s in stamps], dtype=np.int64).T
    np.testing.assert_array_equal(sec * 1_000_000_000 + nsec, t_ns)
    data = np.loadtxt(tmp_path / "long.tum", comments="#")
    np.testing.assert_array_equal(data[:, 1], x)  # shortest round-trip text: exact
    np.testing.assert_array_equal(data[:, 2], y)
    np.testing.assert_array_equal(data[:, 3:6], 0.0)
    np.testing.assert_array_equal(data[:, 6], np.sin(0.5 * yaw))
    np.testing.assert_array_equal(data[:, 7], np.cos(0.5 * yaw))

"""`amr-tool analyze --rrd`: the recording holds the EKF trajectory that analyze wrote as TUM."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from amr_tool.cli.main import main
from amr_tool.datasets.robot import thesis_robot
from amr_tool.datasets.synthetic import SyntheticConfig, write_synthetic_log


def _entities(path: Path) -> dict[str, list[pa.RecordBatch]]:
    found: dict[str, list[pa.RecordBatch]] = {}
    for chunk in RrdReader(path).stream():
        found.setdefault(chunk.entity_path.lstrip("/"), []).append(chunk.to_record_batch())
    return found


def test_analyze_writes_a_recording_beside_its_tables(tmp_path: Path) -> None:
    log = tmp_path / "synthetic.mcap"
    write_synthetic_log(log, thesis_robot(), SyntheticConfig(duration_s=10.0, seed=2))
    out, rrd = tmp_path / "analysis", tmp_path / "run.rrd"
    main(["analyze", str(log), "-o", str(out), "--rrd", str(rrd)])
    assert rrd.stat().st_size > 0
    entities = _entities(rrd)
    poses = entities.get("world/poses/smoother")
    assert poses is not None, sorted(entities)
    stamps = np.unique(
        np.concatenate(
            [
                b.column("time").cast(pa.int64()).to_numpy()
                for b in poses
                if "time" in b.schema.names
            ]
        )
    )
    # one smoothed pose per stamp, the same poses analyze wrote for evo, drawn at the
    # documented 30 Hz scene rate (VIEWER.md): the first stamp in each 1/30 s interval
    tum = np.loadtxt(out / "ekf_smoother.tum")
    assert tum.shape[1] == 8
    lines = (out / "ekf_smoother.tum").read_text().splitlines()[1:]
    sec, nsec = np.array([r.split(" ", 1)[0].split(".") for r in lines], dtype=np.int64).T
    rel_ns = (sec - sec[0]) * 1_000_000_000 + (nsec - nsec[0])
    first = np.r_[True, np.diff(rel_ns // round(1e9 / 30)) != 0]
    assert rel_ns[-1] == 10_000_000_000 and first.sum() == 301  # 10 s at 30 Hz, both ends
    np.testing.assert_array_equal(stamps, rel_ns[first])


def test_rrd_over_the_input_log_is_refused(tmp_path: Path) -> None:
    log = tmp_path / "synthetic.mcap"
    write_synthetic_log(log, thesis_robot(), SyntheticConfig(duration_s=3.0, seed=2))
    before = log.read_bytes()
    with pytest.raises(SystemExit) as exc:
        main(["analyze", str(log), "-o", str(tmp_path / "a"), "--rrd", str(log)])
    assert exc.value.code == 2
    assert log.read_bytes() == before

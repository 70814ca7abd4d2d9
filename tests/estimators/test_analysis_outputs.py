"""The analysis's outputs: streamed (`analyze_to_directory`) and from memory (`run` +
`write_outputs`) give the same files; `Analysis.report` is metrics.json; damaged logs."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from amr_tool.datasets.robot import thesis_robot
from amr_tool.datasets.synthetic import SyntheticConfig, write_synthetic_log
from amr_tool.estimators.analysis import (
    METRICS_NAME,
    AnalysisConfig,
    EstimatorName,
    analyze_to_directory,
    run,
    write_outputs,
)
from amr_tool.estimators.analysis.outputs import BackgroundWriter


@pytest.fixture(scope="module")
def log_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("log") / "synthetic.mcap"
    write_synthetic_log(path, thesis_robot(), SyntheticConfig(duration_s=12.0, seed=3))
    return path


def _metrics(directory: Path) -> dict[str, object]:
    report = json.loads((directory / METRICS_NAME).read_text(encoding="utf-8"))
    report.pop("timing_s")
    return report


def test_streamed_and_in_memory_outputs_are_the_same_files(log_path: Path, tmp_path: Path) -> None:
    config = AnalysisConfig.from_options(only="ekf,com,caster")
    streamed = analyze_to_directory(log_path, tmp_path / "streamed", config)
    in_memory = run(log_path, config)
    write_outputs(in_memory, tmp_path / "memory")
    names = sorted(p.name for p in (tmp_path / "streamed").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "memory").iterdir())
    assert {"ekf_smoother.tum", "ground_truth.tum", "caster_segments.csv"} <= set(names)
    assert not any(n.startswith(("dissipative", "replay")) for n in names)
    for name in names:
        a, b = tmp_path / "streamed" / name, tmp_path / "memory" / name
        if name == METRICS_NAME:
            assert _metrics(a.parent) == _metrics(b.parent)
        elif name.endswith(".parquet"):
            assert pq.read_table(a).equals(pq.read_table(b)), name
        else:
            assert a.read_bytes() == b.read_bytes(), name
    # the streamed analysis let go of its tables; writing it again is refused
    assert all(r.tables() == {} for r in streamed.results.values())
    with pytest.raises(ValueError, match="tables"):
        write_outputs(streamed, tmp_path / "again")


def test_the_report_is_metrics_json(log_path: Path, tmp_path: Path) -> None:
    analysis = analyze_to_directory(log_path, tmp_path / "out", AnalysisConfig())
    text = (tmp_path / "out" / METRICS_NAME).read_text(encoding="utf-8")
    report = analysis.report()
    # plain JSON values (no numpy scalars, no tuples): they print as the file holds them
    assert json.dumps(report, indent=2, sort_keys=True) + "\n" == text
    assert list(report) == [
        "tool_version",
        "log",
        "configuration",
        "estimators",
        "skipped",
        "warnings",
        "warning_count",
        "timing_s",
    ]
    assert list(report["estimators"]) == ["ekf", "com", "dissipative", "caster"]
    assert list(report["skipped"]) == ["replay"]  # no controller in a synthetic log
    assert report["configuration"]["only"] == [n.value for n in EstimatorName]
    assert not analysis.damaged and analysis.damage is None


def test_a_damaged_log_is_analyzed_and_says_why(log_path: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    data = log_path.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])
    analysis = analyze_to_directory(
        cut, tmp_path / "out", AnalysisConfig(only=(EstimatorName.EKF,))
    )
    assert analysis.damaged and analysis.damage
    report = json.loads((tmp_path / "out" / METRICS_NAME).read_text(encoding="utf-8"))
    assert report["log"]["damaged"] is True
    assert analysis.damage in report["warnings"]["log"][0]
    error = analysis.damaged_log_error(tmp_path / "out")
    assert str(cut) in error.message and analysis.damage in error.message


def test_the_recording_of_an_analysis_in_memory(log_path: Path) -> None:
    from amr_tool.estimators.analysis.recording import recording_inputs_from_analysis

    recording = recording_inputs_from_analysis(run(log_path, AnalysisConfig()))
    assert {"truth", "ekf", "smoother", "dead_reckoning"} <= set(recording.trajectories)
    assert recording.com_final_m is not None
    without_ekf = recording_inputs_from_analysis(run(log_path, AnalysisConfig(only=("com",))))  # type: ignore[arg-type]
    # the EKF still ran (the others take its motion): shown as the motion they were given
    assert "motion" in without_ekf.trajectories and "smoother" not in without_ekf.trajectories


def test_the_writer_throttle_waits_for_the_oldest_until_under_the_limit() -> None:
    writer = BackgroundWriter()
    gates = [threading.Event() for _ in range(3)]
    done: list[int] = []

    def task(i: int) -> None:
        gates[i].wait(10)
        done.append(i)

    try:
        for i in range(3):
            writer.submit(task, i, nbytes=100)
        releaser = threading.Timer(0.2, gates[0].set)
        releaser.start()
        writer.throttle(max_pending_bytes=200)  # 300 queued: returns once the first is done
        assert done == [0]
        gates[1].set()
        gates[2].set()
        writer.throttle(max_pending_bytes=0)
        assert done == [0, 1, 2]
        writer.drain()
    finally:
        for g in gates:
            g.set()
        writer.close()

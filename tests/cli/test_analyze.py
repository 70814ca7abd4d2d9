"""`amr-tool analyze` end to end on a synthetic log from datasets/synthetic.py."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from amr_tool.cli.main import main
from amr_tool.datasets import topics
from amr_tool.datasets.outputs import OutputDirectory
from amr_tool.datasets.robot import Wheel, thesis_robot
from amr_tool.datasets.synthetic import SyntheticConfig, write_synthetic_log
from amr_tool.errors import ExitCode


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def log_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("log") / "synthetic.mcap"
    write_synthetic_log(path, thesis_robot(), SyntheticConfig(duration_s=20.0, seed=4))
    return path


@pytest.fixture(scope="module")
def analysis(log_path: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    before = _sha256(log_path)
    out = tmp_path_factory.mktemp("out") / "analysis"
    main(["analyze", str(log_path), "-o", str(out)])
    assert _sha256(log_path) == before, "analyze changed its input file"
    return out, before


def test_writes_metrics_tables_and_trajectories(analysis: tuple[Path, str]) -> None:
    out, _ = analysis
    for name in ("metrics.json", "ekf_filter.parquet", "ekf_smoother.parquet"):
        assert (out / name).is_file(), name
    # Per-sample tables are Parquet only; summary tables have a CSV beside.
    assert not (out / "ekf_filter.csv").exists()
    assert (out / "caster_segments.csv").is_file()
    for name in ("ekf_filter.tum", "ekf_smoother.tum", "dead_reckoning.tum", "ground_truth.tum"):
        assert (out / name).is_file(), name
    assert not list(out.glob(".*"))  # no lock or temporary files left behind
    report = json.loads((out / "metrics.json").read_text())
    assert report["tool_version"]
    assert report["configuration"]["robot"] == "thesis_amr"
    assert report["configuration"]["robot_from"] == "log metadata"
    ekf = report["estimators"]["ekf"]
    assert set(ekf["trajectory"]) == {"ekf", "smoother", "dead_reckoning"}
    assert ekf["trajectory"]["smoother"]["ate"]["se2"]["alignment"] == "se2"
    assert ekf["nees"]["filter"]["dof"] == 5
    assert set(ekf["nis"]) == {"encoders", "gyro"}
    assert "warnings" in report and "skipped" in report
    # The CSV and the Parquet hold the same table.
    pq = pd.read_parquet(out / "caster_segments.parquet")
    csv = pd.read_csv(out / "caster_segments.csv")
    np.testing.assert_allclose(csv["icr_m"], pq["icr_m"], rtol=1e-12)
    assert pq["t_start_ns"].dtype == np.int64
    assert pd.read_parquet(out / "ekf_smoother.parquet")["t_ns"].dtype == np.int64


def test_the_console_table_sums_up_metrics_json(
    log_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "o"
    main(["analyze", str(log_path), "-o", str(out), "--only", "ekf,com"])
    lines = capsys.readouterr().out.splitlines()
    report = json.loads((out / "metrics.json").read_text())
    header = lines.index("estimator    status    time_s  summary")
    rows = {line.split()[0]: line for line in lines[header + 1 : header + 3]}
    assert set(rows) == {"ekf", "com"}
    ekf, com = report["estimators"]["ekf"], report["estimators"]["com"]
    smoother = ekf["trajectory"]["smoother"]["ate"]["origin"]["rmse_m"]
    assert rows["ekf"].split()[1] == "ok"
    assert f"smoother {smoother:.3f} m" in rows["ekf"]
    assert f"NEES {ekf['nees']['smoother']['mean']:.2f} (dof 5)" in rows["ekf"]
    assert f"payload {com['payload_mass_kg']:.1f} kg" in rows["com"]
    assert f"CoM x {com['com_m'][0] * 1e3:.1f} ± " in rows["com"]


def test_tum_files_read_by_evo(analysis: tuple[Path, str]) -> None:
    from evo.core import metrics as evo_metrics
    from evo.core import sync
    from evo.tools import file_interface

    out, _ = analysis
    est = file_interface.read_tum_trajectory_file(str(out / "ekf_smoother.tum"))
    ref = file_interface.read_tum_trajectory_file(str(out / "ground_truth.tum"))
    table = pd.read_parquet(out / "ekf_smoother.parquet").drop_duplicates("t_ns", keep="last")
    assert est.num_poses == len(table)
    np.testing.assert_allclose(est.positions_xyz[:, 0], table["x_m"], atol=1e-8)
    np.testing.assert_allclose(est.timestamps, table["t_ns"] * 1e-9, atol=1e-9)
    # evo's own pipeline (stamp sync, origin alignment) on the truth's 100 Hz stamps, where ours
    # interpolates onto every estimate stamp: the same figure to well under 0.1 %.
    ref_s, est_s = sync.associate_trajectories(ref, est, max_diff=1e-4)
    est_s.align_origin(ref_s)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref_s, est_s))
    report = json.loads((out / "metrics.json").read_text())
    ours = report["estimators"]["ekf"]["trajectory"]["smoother"]["ate"]["origin"]["rmse_m"]
    assert ape.get_statistic(evo_metrics.StatisticsType.rmse) == pytest.approx(ours, rel=1e-3)


def test_missing_topic_skips_with_one_line(
    log_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    topic_map = tmp_path / "map.toml"
    right = topics.mount_wrench_topic(Wheel.RIGHT_DRIVE)
    topic_map.write_text(f'[topics]\n"{topics.JOINT_STATES}" = "/nope"\n"{right}" = "/nope2"\n')
    out = tmp_path / "out"
    main(
        ["analyze", str(log_path), "-o", str(out), "--topics", str(topic_map), "--only", "ekf,com"]
    )
    err = capsys.readouterr().err
    skipped = [line for line in err.splitlines() if "skipped" in line]
    assert any(line.startswith("ekf: skipped") and topics.JOINT_STATES in line for line in skipped)
    assert any(line.startswith("com: skipped") and right in line for line in skipped)
    report = json.loads((out / "metrics.json").read_text())
    assert set(report["skipped"]) == {"ekf", "com"}
    assert report["configuration"]["topic_map"][topics.JOINT_STATES] == "/nope"


def test_busy_output_directory_exits_5(log_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "busy"
    with OutputDirectory(out):  # another run holds the directory
        with pytest.raises(SystemExit) as exc:
            main(["analyze", str(log_path), "-o", str(out), "--only", "ekf"])
    assert exc.value.code == ExitCode.OUTPUT_BUSY
    assert not (out / "metrics.json").exists()


def test_unknown_estimator_is_a_usage_error(log_path: Path, tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["analyze", str(log_path), "-o", str(tmp_path / "o"), "--only", "ekf,nope"])
    assert exc.value.code == ExitCode.USAGE


def test_output_over_the_input_is_refused(log_path: Path, tmp_path: Path) -> None:
    copy = tmp_path / "metrics.json"
    copy.write_bytes(log_path.read_bytes())
    before = _sha256(copy)
    with pytest.raises(SystemExit) as exc:
        main(["analyze", str(copy), "-o", str(tmp_path), "--only", "ekf"])
    assert exc.value.code == ExitCode.USAGE
    assert _sha256(copy) == before


def test_a_failed_write_on_the_writer_thread_is_a_clear_error_and_no_metrics(
    log_path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    """The background writer's failure (here: the disk fills while caster_angles is written)
    reaches the user as exit 5 (output unavailable) with one paragraph, no traceback; no
    metrics.json, no temp files."""
    import errno
    import os

    out = tmp_path / "out"
    real_fsync = os.fsync

    def fsync(fd: int) -> None:
        if "caster_angles" in os.readlink(f"/proc/self/fd/{fd}"):
            raise OSError(errno.ENOSPC, "No space left on device")
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    with pytest.raises(SystemExit) as exit_info:
        main(["analyze", str(log_path), "-o", str(out)])
    assert exit_info.value.code == ExitCode.OUTPUT_BUSY
    err = capsys.readouterr().err
    assert "No space left on device" in err and "caster_angles.parquet" in err
    assert "Traceback" not in err
    assert not (out / "metrics.json").exists()
    assert not [p.name for p in out.iterdir() if p.name.endswith(".tmp")]
    assert (out / "ekf_filter.parquet").exists()  # written before the failure, whole
    pd.read_parquet(out / "ekf_filter.parquet")


def test_a_configuration_file_holds_the_options_and_options_win_over_it(
    log_path: Path, tmp_path: Path
) -> None:
    config = tmp_path / "analysis.toml"
    config.write_text(
        'only = ["ekf", "com"]\n[ekf]\nencoder_slip_std_radps = 0.2\ngate_probability = 0.999\n'
    )
    main(["analyze", str(log_path), "-o", str(tmp_path / "file"), "--config", str(config)])
    from_file = json.loads((tmp_path / "file" / "metrics.json").read_text())["configuration"]
    assert from_file["only"] == ["ekf", "com"]
    assert from_file["ekf_options"]["encoder_slip_std_radps"] == 0.2
    main(
        [
            "analyze",
            str(log_path),
            "-o",
            str(tmp_path / "both"),
            "--config",
            str(config),
            "--only",
            "ekf",
            "--ekf-option",
            "encoder_slip_std_radps=0.3",
        ]
    )
    both = json.loads((tmp_path / "both" / "metrics.json").read_text())["configuration"]
    assert both["only"] == ["ekf"]
    assert both["ekf_options"]["encoder_slip_std_radps"] == 0.3
    assert both["ekf_options"]["gate_probability"] == 0.999  # the file's, not overridden


def test_a_configuration_file_with_an_unknown_key_is_a_usage_error(
    log_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "analysis.toml"
    config.write_text("onyl = ['ekf']\n")
    with pytest.raises(SystemExit) as exc:
        main(["analyze", str(log_path), "-o", str(tmp_path / "o"), "--config", str(config)])
    assert exc.value.code == ExitCode.USAGE
    err = capsys.readouterr().err
    assert "unknown key 'onyl'" in err and str(config) in err
    assert not (tmp_path / "o").exists()


def test_the_help_names_every_estimator() -> None:
    from amr_tool.cli.analyze import ESTIMATOR_NAMES
    from amr_tool.estimators.analysis import EstimatorName

    assert ESTIMATOR_NAMES == ",".join(EstimatorName)

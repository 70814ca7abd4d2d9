"""`amr-tool batch`: a Dask batch gives the serial results bit for bit, resumes, survives bad
logs; sweeps expand as documented; a missing dask names the extra to install."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pandas as pd
import pytest

from amr_tool.cli.main import main
from amr_tool.datasets.robot import thesis_robot
from amr_tool.datasets.synthetic import SyntheticConfig, write_synthetic_log
from amr_tool.errors import UsageError
from amr_tool.estimators.analysis import AnalysisConfig, analyze_to_directory
from amr_tool.estimators.batch import (
    BATCH_NAME,
    FLEET_NAME,
    RUN_SPECIFIC_FIELDS,
    Cluster,
    ClusterSpec,
    DaskMissingError,
    completed_row,
    import_distributed,
    output_names,
    run_analyze_batch,
)
from amr_tool.sim.sweep import parse_sweep, sweep_robot_and_controller

# The four estimators of the first wave; the replay estimator needs a simulated controller.
CONFIG = AnalysisConfig.from_options(only="ekf,com,dissipative,caster")


def _metrics_text(path: Path) -> str:
    """metrics.json without its run-specific fields, re-serialised canonically."""
    report = json.loads(path.read_text())
    for key in RUN_SPECIFIC_FIELDS:
        report.pop(key)
    return json.dumps(report, sort_keys=True)


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("fleet")
    for i, profile in enumerate(("figure_eight", "circle", "straight")):
        cfg = SyntheticConfig(duration_s=8.0, profile=profile, seed=10 + i)
        write_synthetic_log(root / f"log{i}.mcap", thesis_robot(), cfg)
    return root


@pytest.mark.slow
def test_batch_equals_serial_resumes_and_survives_a_bad_log(fleet: Path, tmp_path: Path) -> None:
    logs = sorted(fleet.glob("*.mcap"))
    serial = tmp_path / "serial"
    for log in logs:
        analyze_to_directory(log, serial / log.stem, CONFIG)
    out = tmp_path / "batch"
    table = run_analyze_batch(logs, out, CONFIG, ClusterSpec(workers=2))
    assert list(table["status"]) == ["ok"] * 3
    assert table["worker_pid"].nunique() == 2  # really spread over two processes
    assert all(pid != os.getpid() for pid in table["worker_pid"])
    for log in logs:
        assert _metrics_text(out / log.stem / "metrics.json") == _metrics_text(
            serial / log.stem / "metrics.json"
        )
        # every other output file is byte-identical too
        names = sorted(p.name for p in (serial / log.stem).iterdir())
        assert sorted(p.name for p in (out / log.stem).iterdir()) == sorted([*names, BATCH_NAME])
        for name in names:
            if name != "metrics.json":
                assert (out / log.stem / name).read_bytes() == (
                    serial / log.stem / name
                ).read_bytes(), name
    fleet_table = pd.read_parquet(out / FLEET_NAME)
    assert len(fleet_table) == 3 and fleet_table["duration_s"].tolist() == pytest.approx([8.0] * 3)
    # The fleet row is the serial metrics.json's numbers.
    serial0 = json.loads((serial / "log0" / "metrics.json").read_text())
    ate = serial0["estimators"]["ekf"]["trajectory"]["smoother"]["ate"]["se2"]["rmse_m"]
    assert fleet_table.loc[0, "smoother_ate_se2_rmse_m"] == ate

    # Resume: complete logs are skipped; a log changed since is redone; a bad one is reported.
    os.utime(logs[1], ns=(logs[1].stat().st_atime_ns, logs[1].stat().st_mtime_ns + 10**9))
    bad = fleet / "zz_bad.mcap"
    bad.write_bytes(b"this is not an MCAP file")
    try:
        again = run_analyze_batch([*logs, bad], out, CONFIG, ClusterSpec(workers=2), resume=True)
    finally:
        bad.unlink()
    assert list(again["status"]) == ["skipped_complete", "ok", "skipped_complete", "error"]
    assert "zz_bad.mcap" in again.loc[3, "error"]
    assert again.loc[0, "smoother_ate_se2_rmse_m"] == ate
    assert completed_row(logs[1], out / "log1", CONFIG) is not None
    # Another configuration (or another tool version) make the stored outputs incomplete.
    assert completed_row(logs[1], out / "log1", AnalysisConfig.from_options(only="ekf")) is None


def test_completeness_needs_matching_input(fleet: Path, tmp_path: Path) -> None:
    log = sorted(fleet.glob("*.mcap"))[0]
    out = tmp_path / "o"
    out.mkdir()
    assert completed_row(log, out) is None  # nothing there
    (out / "metrics.json").write_text("{}")
    (out / BATCH_NAME).write_text(json.dumps({"input": {"size_bytes": 1}, "row": {}}))
    assert completed_row(log, out) is None  # another input's record


def test_output_names_are_unique(tmp_path: Path) -> None:
    logs = [tmp_path / "a" / "run.mcap", tmp_path / "b" / "run.mcap", tmp_path / "b" / "x.mcap"]
    assert output_names(logs) == ["a__run", "b__run", "b__x"]


def _mark_process() -> None:
    os.environ["AMR_TOOL_TEST_PROCESS_SETUP"] = str(os.getpid())


def _read_mark() -> dict[str, str | int | None]:
    return {"mark": os.environ.get("AMR_TOOL_TEST_PROCESS_SETUP"), "pid": os.getpid()}


@pytest.mark.slow
def test_process_setup_runs_in_the_worker_before_its_tasks() -> None:
    """`ClusterSpec.process_setup` (the batch command passes the allocator settings of
    `analyze`) runs in the worker process itself, before each task."""
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # a test module, not installed
    with Cluster(ClusterSpec(workers=1, process_setup=_mark_process)) as cluster:
        (row,) = cluster.map_unordered(_read_mark, [()])
    assert row["pid"] != os.getpid()
    assert row["mark"] == str(row["pid"])


def test_missing_dask_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(DaskMissingError, match=r"pip install amr-tool\[batch\]"):
        import_distributed()


def test_no_logs_is_a_usage_error(tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as info:
        main(["batch", "analyze", str(tmp_path / "*.mcap"), "-o", str(tmp_path / "o")])
    assert info.value.code == 2


GRID = """
[sweep]
scenario = "circle"
duration_s = 1.0
[axes]
controller = ["ff", "noff"]
"payload.mass_kg" = [0.0, 20.0]
"payload.x_m" = [0.0, 0.4]
"controller.k4" = [19.8]
"robot.caster_contact.rolling_resistance" = [0.02]
seed = [1]
"""


def test_sweep_grid_and_random() -> None:
    sweep = parse_sweep(GRID, "grid.toml")
    assert len(sweep.runs) == 2 * 2 * 2
    assert {tuple(r.values.values()) for r in sweep.runs} == {
        (c, m, x, 19.8, 0.02, 1) for c in ("ff", "noff") for m in (0.0, 20.0) for x in (0.0, 0.4)
    }
    robot, config, seed = sweep_robot_and_controller(sweep, sweep.runs[-1].values)
    assert robot.payload is not None and robot.payload.position_m == (0.4, 0.0)
    assert config.force_feedback is False and config.k4 == 19.8 and seed == 1
    assert robot.caster_contact.rolling_resistance == 0.02
    text = (
        '[sweep]\nscenario = "circle"\nmode = "random"\nsamples = 5\nseed = 3\n'
        '[axes]\n"payload.mass_kg" = {min = 0.0, max = 30.0}\ncontroller = ["ff", "noff"]\n'
    )
    a, b = parse_sweep(text, "r.toml"), parse_sweep(text, "r.toml")
    assert a == b and len(a.runs) == 5
    assert all(0.0 <= r.values["payload.mass_kg"] <= 30.0 for r in a.runs)
    for bad, words in (
        ('[sweep]\nscenario = "circle"\n[axes]\nspeed = [1]\n', "axis 'speed' is unknown"),
        ('[sweep]\nscenario = "circle"\n[axes]\nseed = 1\n', "non-empty list"),
        ('[sweep]\nscenario = "circle"\nmode = "random"\n[axes]\nseed = [1]\n', "samples"),
        ('[sweep]\nscenerio = "circle"\n', "unknown keys"),
    ):
        with pytest.raises(UsageError, match=words):
            parse_sweep(bad, "bad.toml")
    bad_key = parse_sweep(GRID.replace("rolling_resistance", "grip"), "g.toml")
    with pytest.raises(UsageError, match="no key 'grip'"):
        sweep_robot_and_controller(bad_key, bad_key.runs[0].values)


@pytest.mark.slow
@pytest.mark.sim
def test_sweep_end_to_end(tmp_path: Path) -> None:
    sweep_file = tmp_path / "sweep.toml"
    sweep_file.write_text(
        '[sweep]\nscenario = "circle"\nduration_s = 1.0\n'
        '[axes]\ncontroller = ["ff", "noff"]\n"payload.mass_kg" = [20.0]\n"payload.x_m" = [0.4]\n'
    )
    out = tmp_path / "sweep"
    main(["batch", "simulate", "--sweep", str(sweep_file), "-o", str(out), "--workers", "2"])
    table = pd.read_parquet(out / "sweep.parquet")
    assert list(table["run_id"]) == ["run0", "run1"]
    assert list(table["status"]) == ["ok", "ok"]
    assert list(table["controller"]) == ["ff", "noff"]  # read back from each log's metadata
    assert table["payload_kg"].tolist() == [20.0, 20.0]
    assert table["duration_s"].tolist() == pytest.approx([1.0, 1.0])
    png = (out / "sweep_tracking.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_scheduler_address_uses_that_cluster(fleet: Path, tmp_path: Path) -> None:
    """--scheduler runs the same tasks on an existing cluster (here a LocalCluster of one
    process, reached by its address only), through the click command."""
    distributed = import_distributed()
    out = tmp_path / "remote"
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0"
    ) as cluster:
        with distributed.Client(cluster) as client:
            worker_pids = set(client.run(os.getpid).values())
        main(
            [
                "batch",
                "analyze",
                str(fleet / "*.mcap"),
                "-o",
                str(out),
                "--scheduler",
                cluster.scheduler_address,
                "--only",
                "ekf,com,dissipative,caster",
            ]
        )
    table = pd.read_parquet(out / FLEET_NAME)
    assert list(table["status"]) == ["ok"] * 3
    assert set(table["worker_pid"]) == worker_pids
    report = json.loads((out / "log0" / "metrics.json").read_text())
    assert report["configuration"]["only"] == ["ekf", "com", "dissipative", "caster"]

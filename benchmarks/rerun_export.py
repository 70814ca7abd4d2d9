"""Throughput of the rerun export on an hour-sized input (docs/VIEWER.md quotes its output).

    .venv/bin/python benchmarks/rerun_export.py [--hours 1.0] [--out /tmp/bench.rrd]

Everything at 100 Hz: five trajectories, three caster-angle sources, six loads, six
dissipative forces, drive-wheel angles, a CoM estimate with covariance, two series panels.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from amr_tool.datasets.recording_inputs import (
    RecordingInputs,
    caster_column,
    dissipative_columns,
    load_column,
)
from amr_tool.datasets.rerun_recording import write_recording
from amr_tool.datasets.robot import CASTERS, WHEELS, Payload, thesis_robot


def hour_inputs(hours: float) -> RecordingInputs:
    n = int(hours * 3600 * 100)
    t = np.arange(n, dtype=np.int64) * 10_000_000
    s = t * 1e-9
    names = ("reference", "truth", "ekf", "smoother", "dead_reckoning")
    trajectories = {
        k: pd.DataFrame(
            {
                "t_ns": t,
                "x_m": 2 * np.sin(0.1 * s + i),
                "y_m": 2 * np.cos(0.1 * s),
                "yaw_rad": 0.1 * s,
            }
        )
        for i, k in enumerate(names)
    }
    casters = {
        k: pd.DataFrame(
            {"t_ns": t} | {caster_column(w): 0.1 * np.sin(s + j) for j, w in enumerate(CASTERS)}
        )
        for k in ("measured", "thesis", "exact")
    }
    loads = pd.DataFrame({"t_ns": t} | {load_column(w): 100 + np.sin(s) for w in WHEELS})
    diss = pd.DataFrame(
        {"t_ns": t} | {c: np.cos(s) for w in WHEELS for c in dissipative_columns(w)}
    )
    com = pd.DataFrame(
        {
            "t_ns": t,
            "x_m": 0.1 + 0 * s,
            "y_m": 0.05 + 0 * s,
            "cov_xx_m2": 1e-3 + 0 * s,
            "cov_xy_m2": 0 * s,
            "cov_yy_m2": 4e-4 + 0 * s,
        }
    )
    series = {
        "ekf/error_x": pd.DataFrame({"t_ns": t, "ekf_m": s, "ekf_m_upper": s, "ekf_m_lower": -s}),
        "ekf/nis_encoders": pd.DataFrame({"t_ns": t, "nis": s, "nis_lower": s, "nis_upper": s}),
    }
    robot = thesis_robot().with_payload(
        Payload(mass_kg=20.0, position_m=(0.4, 0.2), size_m=(0.3, 0.3, 0.2))
    )
    return RecordingInputs(
        robot=robot,
        trajectories=trajectories,
        wheel_angles=pd.DataFrame({"t_ns": t, "right_drive_rad": s, "left_drive_rad": s}),
        caster_angles=casters,
        com_estimate=com,
        wheel_loads_n=loads,
        dissipative_n=diss,
        series=series,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=1.0)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    inputs = hour_inputs(args.hours)
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp) / "bench.rrd"
        start, cpu = time.perf_counter(), time.process_time()
        summary = write_recording(out, inputs)
        elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
        size_mb = out.stat().st_size / 1e6
    print(
        f"{summary.values_logged / 1e6:.1f} M values, {len(summary.entities)} entities in "
        f"{elapsed:.2f} s wall ({cpu:.2f} s CPU): {summary.values_logged / elapsed / 1e6:.2f} M "
        f"values/s, {size_mb:.0f} MB"
    )


if __name__ == "__main__":
    main()

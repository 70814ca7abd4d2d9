"""`replay --resimulate`: a logged run simulated again with another controller, its files.

The log's setup (`experiments.setup_from_log`) runs again in the simulator with the given
controller configuration and pose source, and the logged and the new run's tracking errors
are set side by side. The caller builds the configuration and the pose source (cli/replay.py,
from the estimators: sim imports only datasets). Simulating imports `sim.run`, when called.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from amr_tool.datasets.logdata import Log
from amr_tool.sim.control import ControllerConfig
from amr_tool.sim.experiments import (
    RunSetup,
    TrackingErrors,
    logged_errors,
    record_errors,
    resimulate,
)
from amr_tool.sim.record import PoseSource, SimRecord

COUNTERFACTUAL_JSON = "counterfactual.json"
COUNTERFACTUAL_LOG = "counterfactual.mcap"


@dataclass(frozen=True, slots=True, kw_only=True)
class Counterfactual:
    """A logged run and its re-simulation with `config`.

    overrides : the controller settings changed from the logged ones. pose : the pose the
    controller saw in the re-simulation ("truth" or "ekf").
    """

    log_path: str
    overrides: Mapping[str, Any]
    pose: str
    config: ControllerConfig
    record: SimRecord
    logged: TrackingErrors
    new: TrackingErrors

    def rows(self) -> list[tuple[str, float, float]]:
        """(error, logged, counterfactual) in mm and mrad."""
        logged, new = self.logged, self.new
        return [
            ("rmse_x_mm", logged.rmse_x_m * 1e3, new.rmse_x_m * 1e3),
            ("rmse_y_mm", logged.rmse_y_m * 1e3, new.rmse_y_m * 1e3),
            ("rmse_yaw_mrad", logged.rmse_yaw_rad * 1e3, new.rmse_yaw_rad * 1e3),
            ("max_x_mm", logged.max_x_m * 1e3, new.max_x_m * 1e3),
            ("max_y_mm", logged.max_y_m * 1e3, new.max_y_m * 1e3),
            ("max_yaw_mrad", logged.max_yaw_rad * 1e3, new.max_yaw_rad * 1e3),
        ]

    def write(self, out_dir: Path) -> None:
        """counterfactual.json (the request, the configuration, both runs' errors) and the
        re-simulated log, counterfactual.mcap, in `out_dir` (never over the input log)."""
        from amr_tool.datasets.outputs import OutputDirectory
        from amr_tool.sim.log_writer import write_log

        with OutputDirectory(out_dir, protect=[Path(self.log_path)]) as out:
            out.write_json(
                COUNTERFACTUAL_JSON,
                {
                    "log": self.log_path,
                    "overrides": dict(self.overrides),
                    "pose": self.pose,
                    "config": self.config.to_dict(),
                    "logged": self.logged.to_dict(),
                    "counterfactual": self.new.to_dict(),
                },
            )
            write_log(self.record, out.path / COUNTERFACTUAL_LOG, overwrite=True)


def counterfactual(
    log: Log,
    setup: RunSetup,
    config: ControllerConfig,
    *,
    overrides: Mapping[str, Any],
    pose: str,
    pose_source: PoseSource | None = None,
) -> Counterfactual:
    """`log`'s run (its `setup`) simulated again with `config` and `pose_source` (None: the
    true pose), and both runs' tracking errors."""
    record = resimulate(setup, config, pose_source=pose_source)
    return Counterfactual(
        log_path=log.path,
        overrides=overrides,
        pose=pose,
        config=config,
        record=record,
        logged=logged_errors(log),
        new=record_errors(record),
    )

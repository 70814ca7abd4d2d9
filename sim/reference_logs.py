"""The reference logs in datasets/reference/: their manifest and simulating one entry.

`datasets/reference/manifest.toml` names each log's scenario, duration, controller, seed and
payload; `simulate_run` writes that run's log. Sizes are bounded (`MAX_LOG_BYTES` per log,
`MAX_TOTAL_BYTES` in all) to keep the repository small.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import amr_tool.datasets
from amr_tool.errors import UsageError

if TYPE_CHECKING:
    from amr_tool.sim.run import SimSummary

REFERENCE_DIR = Path(amr_tool.datasets.__file__).parent / "reference"
MANIFEST = REFERENCE_DIR / "manifest.toml"
MAX_LOG_BYTES = 3_000_000
MAX_TOTAL_BYTES = 15_000_000
_RUN_KEYS = {"scenario", "duration_s", "controller", "seed", "payload"}


@dataclass(frozen=True, slots=True, kw_only=True)
class ReferenceRun:
    """One manifest entry. payload: (mass_kg, (x_m, y_m)) in base_link, or None."""

    name: str
    scenario: str
    duration_s: float
    controller: str  # "ff", "noff" or "open_loop"
    seed: int
    payload: tuple[float, tuple[float, float]] | None = None

    @property
    def description(self) -> str:
        """'scenario circle, 20.0 s, controller ff, seed 0[, payload 20.0 kg at [0.4, 0.2]]'."""
        text = (
            f"scenario {self.scenario}, {self.duration_s} s, controller {self.controller}, "
            f"seed {self.seed}"
        )
        if self.payload:
            text += f", payload {self.payload[0]} kg at {list(self.payload[1])}"
        return text


def load_manifest(path: Path = MANIFEST) -> dict[str, ReferenceRun]:
    """The manifest's runs by name, validated (unknown keys are errors)."""
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    runs: dict[str, ReferenceRun] = {}
    for name, entry in data.get("log", {}).items():
        unknown = sorted(set(entry) - _RUN_KEYS)
        if unknown:
            raise UsageError(f"Manifest {path}: [log.{name}] has unknown keys {unknown}.")
        payload = None
        if "payload" in entry:
            p = entry["payload"]
            payload = (float(p["mass_kg"]), (float(p["position_m"][0]), float(p["position_m"][1])))
        if entry["controller"] not in ("ff", "noff", "open_loop"):
            raise UsageError(
                f"Manifest {path}: [log.{name}] controller must be ff, noff, open_loop."
            )
        runs[name] = ReferenceRun(
            name=name,
            scenario=str(entry["scenario"]),
            duration_s=float(entry["duration_s"]),
            controller=str(entry["controller"]),
            seed=int(entry["seed"]),
            payload=payload,
        )
    return runs


def simulate_run(run: ReferenceRun, out_path: Path) -> SimSummary:
    """Simulate one manifest entry to out_path (overwriting); returns the `SimSummary`."""
    from amr_tool.datasets.robot import Payload, parse_robot, thesis_robot
    from amr_tool.sim.control import ControllerConfig
    from amr_tool.sim.run import simulate
    from amr_tool.sim.scenarios import scenario

    scen = scenario(run.scenario)
    robot = thesis_robot()
    if run.payload is not None:
        mass, at = run.payload
        loaded = robot.with_payload(Payload(mass_kg=mass, position_m=at, size_m=(0.30, 0.30, 0.20)))
        robot = parse_robot(loaded.source, f"manifest [log.{run.name}] payload")
    if (run.controller == "open_loop") != scen.open_loop:
        raise UsageError(
            f"Manifest [log.{run.name}]: controller {run.controller!r} does not fit scenario "
            f"{run.scenario!r} ({'open' if scen.open_loop else 'closed'} loop)."
        )
    config = None if scen.open_loop else ControllerConfig(force_feedback=run.controller == "ff")
    return simulate(
        scen,
        robot,
        config,
        duration_s=run.duration_s,
        seed=run.seed,
        out_path=out_path,
        overwrite=True,
    )


def log_path(name: str) -> Path:
    """The stored log of a manifest entry."""
    return REFERENCE_DIR / f"{name}.mcap"

"""Parameter sweeps for `amr-tool batch simulate`: the sweep file, each run's robot and
controller, simulating one run, and the summary plot (docs/SCALING.md).

A sweep file has [sweep] settings (scenario, duration_s, mode = grid | random, samples, seed,
payload_size_m) and an [axes] table: seed, controller (ff/noff), payload.mass_kg, payload.x_m,
payload.y_m, controller.<gain> and robot.<table>.<key>. `simulate_run` is what the batch runner
(`estimators.batch`) calls on a worker to make each run's log.
"""

from __future__ import annotations

import dataclasses
import itertools
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from amr_tool.errors import UsageError

if TYPE_CHECKING:
    import numpy as np
    import pandas as pd

    from amr_tool.datasets.robot import Robot
    from amr_tool.sim.control import ControllerConfig

SWEEP_PLOT = "sweep_tracking.png"
_SWEEP_KEYS = {"scenario", "duration_s", "mode", "samples", "seed", "payload_size_m"}
_AXIS_PREFIXES = ("payload.", "controller.", "robot.")


@dataclass(frozen=True, slots=True, kw_only=True)
class SweepRun:
    """One simulation of a sweep: the axis values (axis name -> value) and its run id."""

    run_id: str
    values: dict[str, Any]


@dataclass(frozen=True, slots=True, kw_only=True)
class Sweep:
    """A parsed sweep file: the scenario, duration (None: the scenario's), runs, payload box."""

    scenario: str
    duration_s: float | None
    runs: tuple[SweepRun, ...]
    payload_size_m: tuple[float, float, float] = (0.30, 0.30, 0.20)


def _axis_ok(name: str) -> bool:
    return name == "seed" or name == "controller" or name.startswith(_AXIS_PREFIXES)


def parse_sweep(text: str, source: str) -> Sweep:
    """Parse a sweep file (docs/SCALING.md): [sweep] settings and an [axes] table."""
    import numpy as np

    def bad(problem: str) -> UsageError:
        return UsageError(f"Sweep file {source}: {problem}. See docs/SCALING.md for the format.")

    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise bad(f"not valid TOML ({exc})") from None
    unknown = sorted(set(data) - {"sweep", "axes"})
    if unknown:
        raise bad(f"unknown tables {unknown}; it has [sweep] and [axes]")
    settings = data.get("sweep", {})
    unknown = sorted(set(settings) - _SWEEP_KEYS)
    if unknown:
        raise bad(f"[sweep] has unknown keys {unknown}; it knows {sorted(_SWEEP_KEYS)}")
    if "scenario" not in settings:
        raise bad("[sweep] needs scenario = NAME")
    mode = settings.get("mode", "grid")
    if mode not in ("grid", "random"):
        raise bad(f"[sweep] mode is {mode!r}; use 'grid' or 'random'")
    axes = data.get("axes", {})
    if not axes:
        raise bad("[axes] is empty; give at least one axis, e.g. payload.mass_kg = [0, 20]")
    for name, spec in axes.items():
        if not _axis_ok(name):
            raise bad(
                f"axis {name!r} is unknown; axes are seed, controller, payload.mass_kg, "
                "payload.x_m, payload.y_m, controller.<gain>, robot.<table>.<key>"
            )
        if mode == "grid" and (not isinstance(spec, list) or not spec):
            raise bad(f"axis {name!r} must be a non-empty list of values in a grid sweep")
        if mode == "random" and not (
            (isinstance(spec, list) and spec)
            or (isinstance(spec, dict) and set(spec) == {"min", "max"})
        ):
            raise bad(f"axis {name!r} must be a list (choice) or {{min, max}} (uniform)")
    names = list(axes)
    combos: list[dict[str, Any]]
    if mode == "grid":
        combos = [dict(zip(names, vals, strict=True)) for vals in itertools.product(*axes.values())]
    else:
        samples = settings.get("samples")
        if not isinstance(samples, int) or samples < 1:
            raise bad("a random sweep needs samples = N (a positive integer)")
        rng = np.random.default_rng(int(settings.get("seed", 0)))
        combos = []
        for _ in range(samples):
            combo: dict[str, Any] = {}
            for name in names:
                spec = axes[name]
                if isinstance(spec, dict):
                    combo[name] = float(rng.uniform(float(spec["min"]), float(spec["max"])))
                else:
                    combo[name] = spec[int(rng.integers(len(spec)))]
            combos.append(combo)
    width = len(str(len(combos) - 1))
    runs = tuple(SweepRun(run_id=f"run{i:0{width}d}", values=c) for i, c in enumerate(combos))
    duration = settings.get("duration_s")
    size = tuple(float(v) for v in settings.get("payload_size_m", (0.30, 0.30, 0.20)))
    return Sweep(
        scenario=str(settings["scenario"]),
        duration_s=None if duration is None else float(duration),
        runs=runs,
        payload_size_m=size,  # type: ignore[arg-type]
    )


def _replace_path(obj: Any, path: list[str], value: Any, full: str) -> Any:
    """`obj` (a robot description's dataclass) with the field at `path` set to `value`."""
    if (
        not dataclasses.is_dataclass(obj)
        or isinstance(obj, type)
        or path[0] not in {f.name for f in dataclasses.fields(obj)}
    ):
        raise UsageError(f"Sweep axis {full!r}: the robot description has no key {path[0]!r}.")
    if len(path) == 1:
        return dataclasses.replace(obj, **{path[0]: value})
    return dataclasses.replace(
        obj, **{path[0]: _replace_path(getattr(obj, path[0]), path[1:], value, full)}
    )


def sweep_robot_and_controller(
    sweep: Sweep, values: dict[str, Any]
) -> tuple[Robot, ControllerConfig | None, int]:
    """The robot, controller config (None: open loop) and seed of one sweep run."""
    from amr_tool.datasets.robot import Payload, parse_robot, thesis_robot, to_toml
    from amr_tool.sim.control import ControllerConfig
    from amr_tool.sim.scenarios import scenario

    robot = thesis_robot()
    for name, value in values.items():
        if name.startswith("robot."):
            robot = _replace_path(robot, name.split(".")[1:], value, name)
    mass = float(values.get("payload.mass_kg", 0.0))
    if mass > 0:
        at = (float(values.get("payload.x_m", 0.0)), float(values.get("payload.y_m", 0.0)))
        robot = robot.with_payload(
            Payload(mass_kg=mass, position_m=at, size_m=sweep.payload_size_m)
        )
    robot = parse_robot(to_toml(robot), "sweep run")  # every consistency check applies
    gains = {
        k.removeprefix("controller."): v for k, v in values.items() if k.startswith("controller.")
    }
    kind = values.get("controller", "ff")
    if kind not in ("ff", "noff"):
        raise UsageError(f"Sweep axis controller: {kind!r} is not 'ff' or 'noff'.")
    config = None
    if not scenario(sweep.scenario).open_loop:
        try:
            config = ControllerConfig(force_feedback=kind == "ff", **gains)
        except TypeError as exc:
            raise UsageError(f"Sweep controller gains {sorted(gains)}: {exc}.") from None
    return robot, config, int(values.get("seed", 0))


def simulate_run(sweep: Sweep, run: SweepRun, log: Path) -> None:
    """Simulate one run of the sweep to `log` (overwriting)."""
    from amr_tool.sim.run import simulate
    from amr_tool.sim.scenarios import scenario

    robot, config, seed = sweep_robot_and_controller(sweep, run.values)
    scen = scenario(sweep.scenario)
    duration = sweep.duration_s if sweep.duration_s is not None else scen.duration_s
    simulate(scen, robot, config, duration_s=duration, seed=seed, out_path=log, overwrite=True)


def plot_sweep(table: pd.DataFrame, path: Path) -> Path | None:
    """Tracking RMSE against payload offset from o' (|x, y|), FF and no-FF, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    if "tracking_rmse_m" not in table or table["tracking_rmse_m"].isna().all():
        return None
    x = np.hypot(_column(table, "payload_x_m"), _column(table, "payload_y_m"))
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=100)
    for kind, marker in (("ff", "o"), ("noff", "s"), ("open_loop", "^")):
        sel = (table.get("controller") == kind).to_numpy() if "controller" in table else None
        if sel is None or not sel.any():
            continue
        mass = _column(table, "payload_kg")[sel]
        ax.scatter(
            x[sel],
            table["tracking_rmse_m"].to_numpy()[sel] * 1000,
            s=20 + 2 * mass,
            marker=marker,
            label={"ff": "FF", "noff": "no FF", "open_loop": "open loop"}[kind],
            alpha=0.8,
        )
    ax.set_xlabel("payload offset from o' |(x, y)| [m]  (marker size: payload mass)")
    ax.set_ylabel("tracking RMSE [mm]")
    ax.set_title("Tracking error against payload placement")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _column(table: pd.DataFrame, name: str) -> np.ndarray:
    """A numeric column with missing values (and a missing column) as 0.0."""
    import numpy as np

    if name not in table:
        return np.zeros(len(table))
    return table[name].astype(float).fillna(0.0).to_numpy()

"""The thesis's experiments as library functions (no click, no files): section 5.2's four
closed-loop runs, the counterfactual re-simulation of a log, and the four open-loop caster
scenarios of section 3.3.3.

Tracking error (used throughout): at every control instant, the reference pose minus the pose
of o' in the world frame, e_x = x_r - x, e_y = y_r - y, e_yaw = wrap(yaw_r - yaw); reported as
the RMSE and the maximum absolute value over the whole run (t >= 0). The thesis does not state
its definition; world-frame x and y match its figures' axes. A run counts as `stable` while its
position error stays below `STABLE_MAX_POSITION_M` (a diverged run's RMSE says nothing about
the controller's accuracy, so growth figures are flagged when either run diverged).

The runs, their errors and tables need no world: only the functions that simulate import
`sim.run` (and so pybullet), when called. The reports (`estimators/experiment_report.py`) read
runs without loading the simulator.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from amr_tool.datasets import topics
from amr_tool.datasets.frames import wrap_rad
from amr_tool.datasets.logdata import Log
from amr_tool.datasets.robot import Payload, Robot, parse_robot, thesis_robot
from amr_tool.errors import UsageError
from amr_tool.sim.control import ControllerConfig
from amr_tool.sim.record import PoseSource, Progress, SimRecord
from amr_tool.sim.replay_inputs import yaw_from_quat_xyzw
from amr_tool.sim.scenarios import CASTER_CASES, Scenario, caster_turn, thesis_circle

# Section 5.2: 20 kg, 400 mm ahead of and 200 mm beside o' (left: +y; the text gives no side).
THESIS_PAYLOAD = Payload(mass_kg=20.0, position_m=(0.4, 0.2), size_m=(0.3, 0.3, 0.2))
# Growth of the tracking error from unloaded to loaded, percent (section 5.2).
THESIS_GROWTH_PCT = {"noff": {"x": 60.0, "y": 48.0}, "ff": {"x": 12.8, "y": 7.0}}
CONTROLLERS = ("ff", "noff")
STABLE_MAX_POSITION_M = 0.25

PoseSourceFactory = Callable[[Robot], PoseSource | None]


@dataclass(frozen=True, slots=True, kw_only=True)
class TrackingErrors:
    """World-frame tracking errors over a run (module docstring): RMSE and max |e|."""

    rmse_x_m: float
    rmse_y_m: float
    rmse_yaw_rad: float
    max_x_m: float
    max_y_m: float
    max_yaw_rad: float
    rmse_position_m: float
    max_position_m: float
    n: int

    @property
    def stable(self) -> bool:
        return self.max_position_m < STABLE_MAX_POSITION_M

    def to_dict(self) -> dict[str, float | int]:
        return {f: getattr(self, f) for f in self.__dataclass_fields__}


def tracking_errors(pose_xy_yaw: np.ndarray, ref_xy_yaw: np.ndarray) -> TrackingErrors:
    """Errors of poses (n, 3) against the reference (n, >= 3: x, y, yaw)."""
    e = np.asarray(ref_xy_yaw)[:, :3] - np.asarray(pose_xy_yaw)[:, :3]
    e[:, 2] = wrap_rad(e[:, 2])
    rms = np.sqrt(np.mean(e**2, axis=0))
    mx = np.max(np.abs(e), axis=0)
    return TrackingErrors(
        rmse_x_m=float(rms[0]),
        rmse_y_m=float(rms[1]),
        rmse_yaw_rad=float(rms[2]),
        max_x_m=float(mx[0]),
        max_y_m=float(mx[1]),
        max_yaw_rad=float(mx[2]),
        rmse_position_m=float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2))),
        max_position_m=float(np.max(np.hypot(e[:, 0], e[:, 1]))),
        n=int(e.shape[0]),
    )


def record_pose_xy_yaw(record: SimRecord) -> np.ndarray:
    """True pose of o' at the control instants, (n, 3)."""
    return np.column_stack([record.base_position_m[:, :2], record.yaw_rad])


def record_errors(record: SimRecord) -> TrackingErrors:
    return tracking_errors(record_pose_xy_yaw(record), record.ref)


def logged_errors(log: Log) -> TrackingErrors:
    """Tracking errors of a logged run from its ground-truth and reference topics."""
    odom, ref = log.topics[topics.TRUE_ODOM], log.topics[topics.REFERENCE]
    pose = np.column_stack(
        [
            odom.column("pose.pose.position.x"),
            odom.column("pose.pose.position.y"),
            [
                yaw_from_quat_xyzw(q)
                for q in np.column_stack(
                    [odom.column(f"pose.pose.orientation.{a}") for a in "xyzw"]
                )
            ],
        ]
    )
    qz, qw = ref.column("pose.pose.orientation.z"), ref.column("pose.pose.orientation.w")
    ref_pose = np.column_stack(
        [
            ref.column("pose.pose.position.x"),
            ref.column("pose.pose.position.y"),
            2.0 * np.arctan2(qz, qw),
        ]
    )
    return tracking_errors(pose, ref_pose)


# --- the log's run, and re-simulating it ----------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class RunSetup:
    """Everything needed to re-simulate a logged run (all from the log's metadata)."""

    scenario: Scenario
    robot: Robot
    controller: dict[str, Any]
    seed: int
    duration_s: float
    pose_source: str


def setup_from_log(log: Log) -> RunSetup:
    """The scenario, robot (with its payload), controller, seed and duration of a sim log."""
    meta = log.metadata
    missing = [
        k for k in (topics.META_SCENARIO, topics.META_ROBOT, topics.META_RUN) if k not in meta
    ]
    odom = log.get(topics.TRUE_ODOM)
    if missing or odom is None:
        what = ", ".join(missing) if missing else topics.TRUE_ODOM
        raise UsageError(
            f"Log {log.path} lacks {what}; only amr-tool simulate logs can be re-simulated."
        )
    scenario = Scenario.from_dict(json.loads(meta[topics.META_SCENARIO]["json"]))
    robot = parse_robot(meta[topics.META_ROBOT]["toml"], f"{log.path} (robot metadata)")
    controller: dict[str, Any] = {}
    if topics.META_CONTROLLER in meta:
        controller = json.loads(meta[topics.META_CONTROLLER]["json"])
    run = meta[topics.META_RUN]
    t = odom.stamp_ns.astype(np.int64)
    return RunSetup(
        scenario=scenario,
        robot=robot,
        controller=controller,
        seed=int(run.get("seed", "0")),
        duration_s=round(float(t[-1] - t[0]) * 1e-9, 9),
        pose_source=run.get("pose_source", "truth"),
    )


def resimulate(
    setup: RunSetup,
    config: ControllerConfig,
    *,
    pose_source: PoseSource | None = None,
    progress: Progress | None = None,
) -> SimRecord:
    """The logged scenario, robot and seed again, with `config` as the controller."""
    from amr_tool.sim.run import ClosedLoop, run_world

    if setup.scenario.open_loop:
        raise UsageError(
            f"Scenario {setup.scenario.name!r} is open loop: there is no controller to vary."
        )
    return run_world(
        setup.scenario,
        setup.robot,
        ClosedLoop(config, setup.robot),
        duration_s=setup.duration_s,
        seed=setup.seed,
        progress=progress,
        pose_source=pose_source,
    )


# --- section 5.2 -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class ThesisRun:
    """One of the section 5.2 runs."""

    load: str  # "unloaded" | "loaded"
    controller: str  # "ff" | "noff"
    pose: str  # "truth" | the pose source's name
    record: SimRecord
    errors: TrackingErrors

    @property
    def label(self) -> str:
        return f"{self.load}_{self.controller}_{self.pose}"


def thesis_robots() -> dict[str, Robot]:
    base = thesis_robot().with_payload(None)
    loaded = thesis_robot().with_payload(THESIS_PAYLOAD)
    # re-parse the rendered description so every consistency check applies
    return {"unloaded": base, "loaded": parse_robot(loaded.source, "section 5.2 payload")}


def thesis_runs(
    *,
    duration_s: float | None = None,
    seed: int = 0,
    pose_sources: Mapping[str, PoseSourceFactory | None] | None = None,
    scenario: Scenario | None = None,
    progress: Callable[[str], None] | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> list[ThesisRun]:
    """The four runs (unloaded/loaded x FF/no-FF) for each pose source.

    pose_sources : name -> factory of an online estimator for a robot (None: the true pose).
        Default {"truth": None}.
    scenario : default `scenarios.thesis_circle()` (5 m at 2 m/s; see its notes).
    overrides : `ControllerConfig` settings other than Table 5.2's (e.g. {"k5": 0.0}).
    """
    from amr_tool.sim.run import ClosedLoop, run_world

    scen = scenario or thesis_circle()
    duration = duration_s if duration_s is not None else scen.duration_s
    out: list[ThesisRun] = []
    for pose, factory in (pose_sources or {"truth": None}).items():
        for load, robot in thesis_robots().items():
            for ctrl in CONTROLLERS:
                if progress is not None:
                    progress(f"{load} {ctrl} ({pose} pose), {duration:.1f} s")
                config = ControllerConfig(
                    **{**dict(overrides or {}), "force_feedback": ctrl == "ff"}
                )
                record = run_world(
                    scen,
                    robot,
                    ClosedLoop(config, robot),
                    duration_s=duration,
                    seed=seed,
                    pose_source=factory(robot) if factory is not None else None,
                )
                out.append(
                    ThesisRun(
                        load=load,
                        controller=ctrl,
                        pose=pose,
                        record=record,
                        errors=record_errors(record),
                    )
                )
    return out


def errors_table(runs: Sequence[ThesisRun]) -> pd.DataFrame:
    """One row per run: pose, load, controller and the `TrackingErrors` fields."""
    return pd.DataFrame(
        [{"pose": r.pose, "load": r.load, "controller": r.controller, **r.errors.to_dict(),
          "stable": r.errors.stable} for r in runs]
    )  # fmt: skip


def growth_table(runs: Sequence[ThesisRun]) -> pd.DataFrame:
    """Growth (%) of the RMSE from unloaded to loaded per pose source and controller, beside
    the thesis's figures (x, y; it gives none for yaw: "about the same")."""
    by = {(r.pose, r.load, r.controller): r.errors for r in runs}
    rows = []
    for pose in dict.fromkeys(r.pose for r in runs):
        for ctrl in CONTROLLERS:
            u, lo = by.get((pose, "unloaded", ctrl)), by.get((pose, "loaded", ctrl))
            if u is None or lo is None:
                continue
            rows.append(
                {
                    "pose": pose,
                    "controller": ctrl,
                    "growth_x_pct": 100.0 * (lo.rmse_x_m / u.rmse_x_m - 1.0),
                    "growth_y_pct": 100.0 * (lo.rmse_y_m / u.rmse_y_m - 1.0),
                    "growth_yaw_pct": 100.0 * (lo.rmse_yaw_rad / u.rmse_yaw_rad - 1.0),
                    "thesis_growth_x_pct": THESIS_GROWTH_PCT[ctrl]["x"],
                    "thesis_growth_y_pct": THESIS_GROWTH_PCT[ctrl]["y"],
                    "both_stable": u.stable and lo.stable,
                }
            )
    return pd.DataFrame(rows)


# --- section 3.3.3: the caster scenarios ---------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class CasterRun:
    """One open-loop caster scenario (`sim.scenarios.CASTER_CASES`) and its record."""

    name: str
    icr_m: float
    turn_first: bool
    t_change_s: float
    record: SimRecord


def caster_runs(*, seed: int = 0, progress: Callable[[str], None] | None = None) -> list[CasterRun]:
    """Simulate the four scenarios (wheel-speed servo, no pose feedback), full length."""
    from amr_tool.sim.run import run_world

    robot = thesis_robot().with_payload(None)
    out = []
    for name, icr, turn_first in CASTER_CASES:
        scen = caster_turn(icr, straight_after=turn_first)
        if progress is not None:
            progress(f"{name}: {scen.description}, {scen.duration_s:.1f} s")
        # the manoeuvre under study starts after the run-in (scenario 1) or the turn (2)
        n_before = 4 if turn_first else 2
        t_change = float(sum(s.duration_s for s in scen.segments[:n_before]))
        record = run_world(scen, robot, None, duration_s=scen.duration_s, seed=seed)
        out.append(
            CasterRun(
                name=name, icr_m=icr, turn_first=turn_first, t_change_s=t_change, record=record
            )
        )
    return out

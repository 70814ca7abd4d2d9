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

import itertools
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
# Its baseline, "the load placed at the origin of the frame M": the same 20 kg centred on o'
# (the text names no mass for it; the same load moved is the comparison it describes).
THESIS_CENTRAL_PAYLOAD = Payload(mass_kg=20.0, position_m=(0.0, 0.0), size_m=(0.3, 0.3, 0.2))
# Growth of the tracking error from the centrally loaded baseline to the off-centre load,
# percent (section 5.2, the paragraph after Table 5.2; no figure for orientation).
THESIS_GROWTH_PCT = {"noff": {"x": 60.0, "y": 48.0}, "ff": {"x": 12.8, "y": 7.0}}
CONTROLLERS = ("ff", "noff")
# Loads in run order: the baseline, the off-centre load, and unloaded (an extra row).
LOADS = ("central", "offcentre", "unloaded")
BASELINE_LOAD = "central"
STABLE_MAX_POSITION_M = 0.25
# Controller gains of the experiment. "thesis": Table 5.2 (ControllerConfig's defaults).
# "ours": NOT the thesis's: the critically damped Kanayama gains of docs/MODEL.md (k1 = 1 1/s,
# k2 = 4 1/m^2, k3 = 4 1/m), with which the pose loop corrects an error in seconds instead of
# the ~10 minutes of Table 5.2's k1 = k2 = 0.008; the dynamic level keeps Table 5.2.
TUNINGS: dict[str, dict[str, Any]] = {
    "thesis": {},
    "ours": {"k1": 1.0, "k2": 4.0, "k3": 4.0},
}
TUNING_LABELS = {"thesis": "Table 5.2 gains (the thesis's)", "ours": "our gains, not the thesis's"}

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

    load: str  # one of LOADS: "central" | "offcentre" | "unloaded"
    controller: str  # "ff" | "noff"
    pose: str  # "truth" | the pose source's name
    record: SimRecord
    errors: TrackingErrors
    tuning: str = "thesis"  # a TUNINGS key

    @property
    def label(self) -> str:
        base = f"{self.load}_{self.controller}_{self.pose}"
        return base if self.tuning == "thesis" else f"{base}_{self.tuning}"


def thesis_robots() -> dict[str, Robot]:
    """The robots of section 5.2 by load (`LOADS` order): 20 kg centred on o', 20 kg at
    (0.4, 0.2) m, unloaded."""
    base = thesis_robot().with_payload(None)
    out = {}
    for load, payload in (("central", THESIS_CENTRAL_PAYLOAD), ("offcentre", THESIS_PAYLOAD)):
        # re-parse the rendered description so every consistency check applies
        out[load] = parse_robot(base.with_payload(payload).source, f"section 5.2 {load} payload")
    out["unloaded"] = base
    return out


def thesis_runs(
    *,
    duration_s: float | None = None,
    seed: int = 0,
    pose_sources: Mapping[str, PoseSourceFactory | None] | None = None,
    scenario: Scenario | None = None,
    progress: Callable[[str], None] | None = None,
    overrides: Mapping[str, Any] | None = None,
    tuning: str = "thesis",
    loads: Sequence[str] = LOADS,
    robots: Mapping[str, Robot] | None = None,
) -> list[ThesisRun]:
    """The runs (each of `loads` x FF/no-FF) for each pose source.

    pose_sources : name -> factory of an online estimator for a robot (None: the true pose).
        Default {"truth": None}.
    scenario : default `scenarios.thesis_circle()` (5 m at 2 m/s; see its notes).
    overrides : `ControllerConfig` settings on top of the tuning's (e.g. {"k5": 0.0}).
    tuning : a `TUNINGS` key: "thesis" (Table 5.2) or "ours" (not the thesis's).
    loads : a subset of `LOADS`.
    robots : load -> robot, default `thesis_robots()` (benchmarks vary the physics with it).
    """
    if tuning not in TUNINGS:
        raise UsageError(f"Unknown tuning {tuning!r}; choose one of {sorted(TUNINGS)}.")
    unknown = sorted(set(loads) - set(LOADS))
    if unknown:
        raise UsageError(f"Unknown load {unknown[0]!r}; choose from {list(LOADS)}.")
    from amr_tool.sim.run import ClosedLoop, run_world

    scen = scenario or thesis_circle()
    duration = duration_s if duration_s is not None else scen.duration_s
    out: list[ThesisRun] = []
    robots = dict(robots) if robots is not None else thesis_robots()
    settings = {**TUNINGS[tuning], **dict(overrides or {})}
    for pose, factory in (pose_sources or {"truth": None}).items():
        for load in loads:
            robot = robots[load]
            for ctrl in CONTROLLERS:
                if progress is not None:
                    progress(f"{load} {ctrl} ({pose} pose, {tuning} gains), {duration:.1f} s")
                config = ControllerConfig(**{**settings, "force_feedback": ctrl == "ff"})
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
                        tuning=tuning,
                    )
                )
    return out


def errors_table(runs: Sequence[ThesisRun]) -> pd.DataFrame:
    """One row per run: pose, load, controller and the `TrackingErrors` fields."""
    return pd.DataFrame(
        [{"tuning": r.tuning, "pose": r.pose, "load": r.load, "controller": r.controller,
          **r.errors.to_dict(), "stable": r.errors.stable} for r in runs]
    )  # fmt: skip


def growth_table(runs: Sequence[ThesisRun]) -> pd.DataFrame:
    """Growth (%) of the RMSE from a baseline to the off-centre load per pose source and
    controller, beside the thesis's figures (x, y; it gives none for yaw).

    The headline rows have baseline "central" (20 kg on o', the thesis's baseline); rows with
    baseline "unloaded" follow when those runs exist (the thesis's figure 5.2 is captioned
    "unloaded" while its text describes the central load, so both are shown).
    """
    by = {(r.tuning, r.pose, r.load, r.controller): r.errors for r in runs}
    rows = []
    keys = dict.fromkeys((r.tuning, r.pose) for r in runs)
    for (tuning, pose), baseline, ctrl in itertools.product(
        keys, (BASELINE_LOAD, "unloaded"), CONTROLLERS
    ):
        u = by.get((tuning, pose, baseline, ctrl))
        lo = by.get((tuning, pose, "offcentre", ctrl))
        if u is None or lo is None:
            continue
        rows.append(
            {
                "tuning": tuning,
                "pose": pose,
                "baseline": baseline,
                "controller": ctrl,
                "growth_x_pct": 100.0 * (lo.rmse_x_m / u.rmse_x_m - 1.0),
                "growth_y_pct": 100.0 * (lo.rmse_y_m / u.rmse_y_m - 1.0),
                "growth_yaw_pct": 100.0 * (lo.rmse_yaw_rad / u.rmse_yaw_rad - 1.0),
                "thesis_growth_x_pct": THESIS_GROWTH_PCT[ctrl]["x"],
                "thesis_growth_y_pct": THESIS_GROWTH_PCT[ctrl]["y"],
                "both_stable": u.stable and lo.stable,
            }
        )
    columns = [
        "tuning",
        "pose",
        "baseline",
        "controller",
        "growth_x_pct",
        "growth_y_pct",
        "growth_yaw_pct",
        "thesis_growth_x_pct",
        "thesis_growth_y_pct",
        "both_stable",
    ]
    return pd.DataFrame(rows, columns=columns)  # fmt: skip


def steady_start_s(record: SimRecord) -> float:
    """First control instant from which the reference twist (v, w) no longer changes: the end
    of the last ramp (7 s on thesis_circle: 4 s run-in, then a 3 s ramp into the turn)."""
    twist = record.ref[:, 3:5]
    changing = np.flatnonzero(np.any(np.abs(twist - twist[-1]) > 1e-9, axis=1))
    i = int(changing[-1]) + 1 if changing.size else 0
    return float(record.ctrl_t_s[min(i, len(record.ctrl_t_s) - 1)])


def run_measurements(run: ThesisRun) -> dict[str, Any]:
    """What explains a run's errors, measured on its record (no model of ours in between).

    Over the steady lap (t >= `steady_start_s`): the true CoM in base_link (mm), the CoM the
    controller's model used (FF: from the force sensors; no-FF: o'), the mean floor-on-wheel
    vertical loads (N: right/left drive, the four casters summed), the rolling losses the robot
    file configures on those loads (coefficient x load, plus each caster's axle friction over
    its radius; N) against the drive push sum(tau) / r_d (N). Over the whole run: the share of
    control steps with a torque at the motor limit (%), max |tau| (N m), the drive wheels'
    largest friction use max |F_horizontal| / F_z (the floor's static friction is 0.4) and the
    share of ground-truth samples with a drive wheel within 2.5 % of it (%), and the position
    RMSE during the ramps (t < steady) and over the lap (mm). Over the lap too: the mean
    differential torque tau_right - tau_left (N m; it holds the yaw moment of the lateral
    forces about the CoM), the controller's mean heading-velocity error e_v (mm/s, its
    diagnostics) and mean switching gain k5.
    """
    rec, robot = run.record, run.record.robot
    g = robot.geometry
    t_steady = steady_start_s(rec)
    lap_g = rec.gt_t_s >= t_steady
    lap_c = rec.ctrl_t_s >= t_steady
    fz = rec.gt_contact_force_n[:, :, 2]
    fz_lap = fz[lap_g].mean(axis=0)
    budget = (
        robot.drive_contact.rolling_resistance * fz[lap_g, :2].sum(axis=1)
        + robot.caster_contact.rolling_resistance * fz[lap_g, 2:].sum(axis=1)
        + 4.0 * robot.caster_contact.axle_friction_nm / g.caster_wheel_radius_m
        + 2.0 * robot.drive_contact.axle_friction_nm / g.drive_wheel_radius_m
    )
    push = rec.torque_nm[lap_c].sum(axis=1) / g.drive_wheel_radius_m
    limit = robot.motors.max_torque_nm
    at_limit = np.any(np.abs(rec.torque_nm) >= limit * (1.0 - 1e-9), axis=1)
    drive = rec.gt_contact_force_n[:, :2, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        mu = np.hypot(drive[..., 0], drive[..., 1]) / drive[..., 2]
    mu = np.where(drive[..., 2] > 1.0, mu, np.nan)
    at_grip = np.any(mu >= 0.975 * robot.drive_contact.static_friction, axis=1)
    e = rec.ref[:, :2] - rec.base_position_m[:, :2]
    d2 = np.sum(e**2, axis=1)
    com_true = rec.gt_com_m[lap_g].mean(axis=0)
    diag = rec.diagnostics

    def lap_mean(name: str, scale: float = 1.0) -> float:
        if name not in diag or not lap_c.any():
            return float("nan")
        return scale * float(np.mean(diag[name][lap_c]))

    return {
        "pose": run.pose,
        "tuning": run.tuning,
        "load": run.load,
        "controller": run.controller,
        "com_x_mm": 1e3 * float(com_true[0]),
        "com_y_mm": 1e3 * float(com_true[1]),
        "model_com_x_mm": lap_mean("com_x_m", 1e3),
        "model_com_y_mm": lap_mean("com_y_m", 1e3),
        "fz_right_n": float(fz_lap[0]),
        "fz_left_n": float(fz_lap[1]),
        "fz_casters_n": float(fz_lap[2:].sum()),
        "loss_configured_n": float(np.mean(budget)) if lap_g.any() else float("nan"),
        "push_n": float(np.mean(push)) if lap_c.any() else float("nan"),
        "at_limit_pct": 100.0 * float(np.mean(at_limit)),
        "max_abs_tau_nm": float(np.max(np.abs(rec.torque_nm))),
        "max_drive_mu": float(np.nanmax(mu)) if np.isfinite(mu).any() else float("nan"),
        "at_grip_pct": 100.0 * float(np.mean(at_grip)),
        "tau_diff_nm": float(np.mean(rec.torque_nm[lap_c, 0] - rec.torque_nm[lap_c, 1]))
        if lap_c.any() else float("nan"),
        "e_v_mm_s": lap_mean("e_v_mps", 1e3),
        "k5": lap_mean("k5"),
        "rmse_pos_ramps_mm": 1e3 * float(np.sqrt(np.mean(d2[~lap_c]))) if (~lap_c).any()
        else float("nan"),
        "rmse_pos_lap_mm": 1e3 * float(np.sqrt(np.mean(d2[lap_c]))) if lap_c.any()
        else float("nan"),
    }  # fmt: skip


def measurements_table(runs: Sequence[ThesisRun]) -> pd.DataFrame:
    """`run_measurements` of every run, one row each."""
    return pd.DataFrame([run_measurements(r) for r in runs])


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

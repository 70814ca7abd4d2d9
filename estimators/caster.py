"""The caster estimator (thesis section 3.3): both swivel-angle models over a log, compared with
the measured angles; the thesis's Fig. 3.5 scenarios in numbers.

The platform motion (the EKF's, or dead reckoning from the drive-wheel speeds) drives the exact
no-slip ODE (`estimators.caster_models`) and the thesis model over the motion's manoeuvre
segments (`estimators.caster_thesis`); `run` reports each model's RMSE against the logged swivel
angles over the log and per segment, `caster_scenario_table` the four scenarios of section
3.3.3. Angles are compared by wrapped differences, `wrap_rad(a - b)` in [-pi, pi).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd

from amr_tool.datasets import topics
from amr_tool.datasets.frames import wrap_rad
from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.robot import CASTERS, Robot, Wheel
from amr_tool.estimators.base import AnalysisInputs, Motion, no_robot_reason
from amr_tool.estimators.caster_models import (
    CasterGeometry,
    final_angle_exact_rad,
    final_angle_thesis_rad,
    initial_angles_rad,
    integrate_exact,
)
from amr_tool.estimators.caster_thesis import (
    Segments,
    cumulative_trapezoid,
    predict_thesis,
    segment_motion,
)
from amr_tool.estimators.signals import CleanSeries, clean_series, interp_angles
from amr_tool.sim.scenarios import CASTER_CASES

NAME = "caster"
# The `AnalysisInputs` fields `run` reads: analyze lets go of the others before running it
# (tests/estimators/test_analysis_graph.py checks the list against the code).
# Ground truth (`true_casters`) only scores the predictions; they start from an estimated angle.
READS = frozenset({"robot", "urdf", "joint_states", "true_casters", "caster_joint_states"})


# --- comparison --------------------------------------------------------------------------------


def rmse_rad(predicted_rad: np.ndarray, measured_rad: np.ndarray, axis: int = 0) -> np.ndarray:
    """Root-mean-square of wrapped differences, NaNs ignored."""
    d = wrap_rad(np.asarray(predicted_rad) - np.asarray(measured_rad))
    with np.errstate(invalid="ignore"):
        return np.asarray(np.sqrt(np.nanmean(d**2, axis=axis)))


def _rms(squares: np.ndarray) -> float:
    """sqrt of the mean of squared differences (N,), NaNs ignored: `rmse_rad`'s last step."""
    with np.errstate(invalid="ignore"):
        return float(np.sqrt(np.nanmean(squares, axis=0)))


def _segment_rms(d2: np.ndarray, seg: Segments) -> np.ndarray:
    """RMS over each segment's rows [start, stop) of squared wrapped differences d2 (N, k),
    shape (n_segments, k), NaNs ignored."""
    finite = np.isfinite(d2)
    sums = np.add.reduceat(np.where(finite, d2, 0.0), seg.start, axis=0)
    counts = np.add.reduceat(finite.astype(np.int64), seg.start, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.asarray(np.sqrt(sums / counts))


def time_to_fraction_s(
    t_s: np.ndarray, psi_rad: np.ndarray, fraction: float = 0.9, final_rad: float | None = None
) -> float:
    """Time from t_s[0] until psi first covers `fraction` of the way to its final value.

    The way is measured with wrapped differences from psi[0] to `final_rad` (default: psi[-1]).
    NaN when the angle does not move or never gets there.
    """
    if psi_rad.size == 0:
        return float("nan")
    final = psi_rad[-1] if final_rad is None else final_rad
    span = float(wrap_rad(final - psi_rad[0]))
    if abs(span) < 1e-9:
        return float("nan")
    progress = wrap_rad(psi_rad - psi_rad[0]) / span
    hit = np.flatnonzero(progress >= fraction)
    return float(t_s[hit[0]] - t_s[0]) if hit.size else float("nan")


# --- the four scenarios of section 3.3.3 -------------------------------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class CasterScenario:
    """One of the thesis's Fig. 3.5 cases: turn about an ICR `icr_m` left of o'.

    turn_first False: straight, then turn (scenario 1, from neutral); True: turn to steady
    state, then straight (scenario 2).
    """

    name: str
    icr_m: float
    turn_first: bool


SCENARIOS: tuple[CasterScenario, ...] = tuple(
    CasterScenario(name=name, icr_m=icr_m, turn_first=turn_first)
    for name, icr_m, turn_first in CASTER_CASES
)


@dataclass(frozen=True, slots=True, kw_only=True)
class ScenarioRun:
    """A scenario's motion and, when simulated, the measured angles (N, 4) on the motion's t_ns.

    t_change_ns: when the manoeuvre under study starts (end of the lead-in).
    """

    scenario: CasterScenario
    motion: pd.DataFrame
    t_change_ns: int
    measured_rad: np.ndarray | None = None


def caster_scenario_table(
    robot: Robot, runs: Sequence[ScenarioRun], *, fraction: float = 0.9
) -> pd.DataFrame:
    """The thesis's Fig. 3.5 in numbers: one row per scenario and caster.

    Both models are integrated over the whole run from `initial_angles_rad` (never from the
    measured angle, which only scores them); figures are over the phase after `t_change_ns`.
    Columns: the angle at the change and at the end of the run (measured, thesis model, exact
    ODE), the closed-form steady angles (eq. 3.23, exact) for the final motion, the RMSE of
    each model against the measured angle, and the time to `fraction` of the way from the
    angle at the change to the final angle.
    """
    geometry = CasterGeometry.from_robot(robot)
    rows: list[dict[str, object]] = []
    for run in runs:
        m = run.motion
        t_ns = m["t_ns"].to_numpy(np.int64)
        t_s = (t_ns - t_ns[0]) * 1e-9
        v = m["v_mps"].to_numpy(float)
        w = m["omega_radps"].to_numpy(float)
        psi0, _ = initial_angles_rad(v, w, geometry)
        exact = wrap_rad(integrate_exact(t_s, v, w, geometry, psi0))
        thesis = predict_thesis(t_s, v, w, geometry, psi0)
        after = t_ns >= run.t_change_ns
        t_after = t_s[after]
        v_end, w_end = float(v[-1]), float(w[-1])
        for j, wheel in enumerate(CASTERS):
            pivot = geometry.pivots_m[j]
            row: dict[str, object] = {
                "scenario": run.scenario.name,
                "icr_m": run.scenario.icr_m,
                "caster": wheel.label,
                "final_closed_thesis_rad": float(final_angle_thesis_rad(v_end, w_end, pivot)),
                "final_closed_exact_rad": float(
                    final_angle_exact_rad(v_end, w_end, pivot, geometry.trail_m)
                ),
                "at_change_thesis_rad": float(thesis[after, j][0]),
                "at_change_exact_rad": float(exact[after, j][0]),
                "final_thesis_rad": float(thesis[-1, j]),
                "final_exact_rad": float(exact[-1, j]),
                "t90_thesis_s": time_to_fraction_s(t_after, thesis[after, j], fraction),
                "t90_exact_s": time_to_fraction_s(t_after, exact[after, j], fraction),
            }
            if run.measured_rad is not None:
                meas = run.measured_rad[:, j]
                row |= {
                    "at_change_measured_rad": float(wrap_rad(meas[after][0])),
                    "final_measured_rad": float(wrap_rad(meas[-1])),
                    "t90_measured_s": time_to_fraction_s(t_after, meas[after], fraction),
                    "rmse_thesis_rad": float(rmse_rad(thesis[after, j], meas[after])),
                    "rmse_exact_rad": float(rmse_rad(exact[after, j], meas[after])),
                }
            rows.append(row)
    return pd.DataFrame(rows)


# --- inputs ------------------------------------------------------------------------------------


def motion_from_joint_states(joint_states: TopicData, robot: Robot) -> Motion:
    """Platform motion from the drive-wheel speeds (dead reckoning); its warnings say what the
    cleaning dropped."""
    right = joint_states.joint("velocity", topics.drive_joint(Wheel.RIGHT_DRIVE))
    left = joint_states.joint("velocity", topics.drive_joint(Wheel.LEFT_DRIVE))
    clean = clean_series(topics.JOINT_STATES, joint_states.stamp_ns, np.stack([right, left], 1))
    r, track = robot.geometry.drive_wheel_radius_m, robot.geometry.track_m
    v = r * (clean.values[:, 0] + clean.values[:, 1]) / 2.0
    w = r * (clean.values[:, 0] - clean.values[:, 1]) / track
    t_s = (clean.t_ns - clean.t_ns[0]) * 1e-9 if clean.t_ns.size else np.zeros(0)
    yaw = cumulative_trapezoid(t_s, w) if t_s.size else t_s
    x = cumulative_trapezoid(t_s, v * np.cos(yaw)) if t_s.size else t_s
    y = cumulative_trapezoid(t_s, v * np.sin(yaw)) if t_s.size else t_s
    return Motion(
        t_ns=clean.t_ns,
        x_m=x,
        y_m=y,
        yaw_rad=yaw,
        v_mps=v,
        omega_radps=w,
        warnings=clean.warnings,
    )


def swivel_encoders(robot: Robot | None, readings: TopicData | None) -> TopicData | None:
    """A log's swivel-angle readings (`topics.CASTER_JOINT_STATES`, `readings`) only when the
    robot's description says it has swivel encoders (`sensors.swivel_encoders`), else None."""
    if robot is None or not robot.sensors.swivel_encoders:
        return None
    return readings


def measured_angles(true_casters: TopicData) -> CleanSeries:
    """Swivel angles (N, 4) in `CASTERS` order from a JointState topic, cleaned."""
    cols = np.stack([true_casters.joint("position", name) for name in topics.SWIVEL_JOINTS], 1)
    return clean_series(true_casters.topic, true_casters.stamp_ns, cols)


def predict_angles(
    motion: pd.DataFrame,
    robot: Robot,
    psi0_rad: np.ndarray | None = None,
    *,
    segments: Segments | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(thesis, exact) swivel angles on the motion's stamps, each (N, 4) in [-pi, pi).

    segments : the motion's `segment_motion`, if the caller has it (None: cut here).
    """
    geometry = CasterGeometry.from_robot(robot)
    t_ns = motion["t_ns"].to_numpy(np.int64)
    t_s = (t_ns - t_ns[0]) * 1e-9
    v = motion["v_mps"].to_numpy(float)
    w = motion["omega_radps"].to_numpy(float)
    exact = wrap_rad(integrate_exact(t_s, v, w, geometry, psi0_rad))
    thesis = predict_thesis(t_s, v, w, geometry, psi0_rad, segments=segments)
    return thesis, np.asarray(exact)


def run(inputs: AnalysisInputs, *, motion: Motion | None = None) -> CasterResult:
    """Predict swivel angles with both models; RMSE per segment against the measured angles.

    motion : the platform's motion (None: dead reckoning from the drive-wheel speeds).
    """
    robot = inputs.robot
    if robot is None:
        return CasterResult(skipped=no_robot_reason(inputs.urdf))
    warnings: list[str] = []
    if motion is None:
        if inputs.joint_states is None:
            return CasterResult(
                skipped=(
                    f"needs {topics.JOINT_STATES} ({topics.JOINT_STATE_TYPE}) or a motion estimate"
                ),
            )
        dead_reckoned = motion_from_joint_states(inputs.joint_states, robot)
        warnings.extend(dead_reckoned.warnings)
        frame = dead_reckoned.frame()
        source = "joint_states"
    else:
        clean = clean_series(
            "motion", motion.t_ns, np.column_stack([motion.v_mps, motion.omega_radps])
        )
        warnings.extend(clean.warnings)
        frame = pd.DataFrame(
            {"t_ns": clean.t_ns, "v_mps": clean.values[:, 0], "omega_radps": clean.values[:, 1]}
        )
        source = "motion"
    if len(frame) < 2:
        return CasterResult(skipped="needs at least two motion samples")
    t_ns = frame["t_ns"].to_numpy(np.int64)

    # What scores the predictions: the simulator's truth, else a robot's own swivel encoders.
    measured: np.ndarray | None = None
    scored_on = inputs.true_casters
    if scored_on is None:
        scored_on = swivel_encoders(robot, inputs.caster_joint_states)
    if scored_on is not None:
        meas = measured_angles(scored_on)
        warnings.extend(meas.warnings)
        if meas.t_ns.size >= 2:
            measured = interp_angles(t_ns, meas.t_ns, meas.values)
    v_f, w_f = frame["v_mps"].to_numpy(float), frame["omega_radps"].to_numpy(float)
    psi0, psi0_source = initial_angles_rad(v_f, w_f, CasterGeometry.from_robot(robot))
    seg = segment_motion(v_f, w_f)
    thesis, exact = predict_angles(frame, robot, psi0, segments=seg)

    columns: dict[str, np.ndarray] = {"t_ns": t_ns}
    for j, wheel in enumerate(CASTERS):
        columns[f"{wheel.label}_thesis_rad"] = thesis[:, j]
        columns[f"{wheel.label}_exact_rad"] = exact[:, j]
        if measured is not None:
            columns[f"{wheel.label}_measured_rad"] = measured[:, j]
    angles = pd.DataFrame(columns)

    # One row per segment and caster (segment-major), built from columns: a long log has
    # thousands of segments.
    n_seg, n_c = len(seg), len(CASTERS)
    seg_table: dict[str, object] = {
        "segment": np.repeat(np.arange(n_seg), n_c),
        "kind": [str(k) for k in seg.kind for _ in range(n_c)],
        "t_start_ns": np.repeat(t_ns[seg.start], n_c),
        "t_end_ns": np.repeat(t_ns[seg.stop - 1], n_c),
        "icr_m": np.repeat(seg.icr_m, n_c),
        "caster": [w.label for w in CASTERS] * n_seg,
    }
    rmse_rad = None
    rmse_all_rad = None
    if measured is not None:
        # squared wrapped differences once per model, shared by every RMSE below (the same
        # values `rmse_rad` computes from the angles)
        d2 = {
            "thesis": wrap_rad(thesis - measured) ** 2,
            "exact": wrap_rad(exact - measured) ** 2,
        }
        for model, sq in d2.items():
            seg_table[f"rmse_{model}_rad"] = _segment_rms(sq, seg).ravel()
        rmse_rad = {
            model: {w.label: _rms(sq[:, j]) for j, w in enumerate(CASTERS)}
            for model, sq in d2.items()
        }
        rmse_all_rad = {model: _rms(sq.ravel()) for model, sq in d2.items()}
    else:
        warnings.append(
            f"no {topics.TRUE_CASTERS} (nor swivel encoders): predictions only, no RMSE"
        )
    return CasterResult(
        angles=angles,
        segments=pd.DataFrame(seg_table),
        motion_source=source,
        psi0=psi0_source,
        n_segments=len(seg),
        rmse_rad=rmse_rad,
        rmse_all_rad=rmse_all_rad,
        warnings=tuple(warnings),
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class CasterResult:
    """The caster estimator's outcome (`run`).

    angles : per motion sample the thesis and exact predictions of each swivel angle (and the
        measured one, when the log has it). segments : one row per manoeuvre segment and
        caster, with the RMSE of each model there.
    motion_source : "motion" or "joint_states"; psi0 : how the initial angles were estimated
        (`initial_angles_rad`: "rest_prior" or "settled"); n_segments : the manoeuvre segments.
    rmse_rad : model -> caster -> RMSE over the log; rmse_all_rad : model -> RMSE over every
        caster (both None without measured angles).
    """

    skipped: str | None = None
    warnings: tuple[str, ...] = ()
    angles: pd.DataFrame | None = None
    segments: pd.DataFrame | None = None
    motion_source: str = ""
    psi0: str = ""
    n_segments: int = 0
    rmse_rad: dict[str, dict[str, float]] | None = None
    rmse_all_rad: dict[str, float] | None = None

    @property
    def name(self) -> str:
        return NAME

    def to_metrics(self) -> dict[str, object]:
        if self.skipped is not None:
            return {}
        metrics: dict[str, object] = {
            "motion_source": self.motion_source,
            "psi0": self.psi0,
            "segments": self.n_segments,
        }
        if self.rmse_rad is not None and self.rmse_all_rad is not None:
            for model, per_caster in self.rmse_rad.items():
                metrics[f"rmse_{model}_rad"] = per_caster
            for model, value in self.rmse_all_rad.items():
                metrics[f"rmse_{model}_all_rad"] = value
        return metrics

    def tables(self) -> dict[str, pd.DataFrame]:
        named = {"angles": self.angles, "segments": self.segments}
        return {name: df for name, df in named.items() if df is not None}

    def without_tables(self) -> CasterResult:
        return replace(self, angles=None, segments=None)

"""From a log's topics and the estimators' results to `RecordingInputs` (the rerun recording).

Everything here is plain numpy and pandas; rerun itself is only in datasets/rerun_recording.py.
What comes from where (each estimator's typed result, `estimators.<name>.<Name>Result`):

- log topics: truth (`/ground_truth/odom`), reference, a robot's own odometry, drive-wheel and
  true caster angles, mount-wrench vertical loads, true contact loads, the true CoM, drive
  torques (JointState effort), and the tracking error of truth against the reference;
- ekf: filter, smoother and dead-reckoning trajectories (moved onto the truth's first pose for
  display, the metrics' "origin" alignment), their errors against the truth with the filter's
  3-sigma band, and the NIS per sensor with its two-sided 95 % chi-square bounds (and a
  per-sample `nees` column, if the filter table ever carries one);
- caster: the thesis and exact predictions beside the measured angles;
- com: the per-window apparent CoM corrected for load transfer (`corrected_*_m`, stamped at the
  window's end) over time, and the final estimate with its std as a static ellipse (the
  estimator gives no x-y correlation, so the ellipse is axis-aligned); mass and acceleration
  panels;
- dissipative: per wheel the dissipative force as a vector in base_link, -F_D sign(v) u with u
  the rolling direction (x for drive wheels, (cos psi, sin psi) for casters), and the normal
  loads N = F_z + m_below g in place of the raw mount F_z; rolling-resistance and yaw-moment
  panels;
- any other estimator: every numeric column of every table with a `t_ns`, one panel per table.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from amr_tool.datasets import topics
from amr_tool.datasets.frames import apply_se2, rotate_into_heading, se2_onto, wrap_rad
from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.recording_geometry import PlainBody, body_from_urdf, plain_body
from amr_tool.datasets.recording_inputs import (
    RecordingInputs,
    caster_column,
    dissipative_columns,
    drive_column,
    load_column,
)
from amr_tool.datasets.robot import CASTERS, DRIVE_WHEELS, WHEELS, Robot, Wheel
from amr_tool.estimators import metrics
from amr_tool.estimators.base import AnalysisInputs, EstimatorResult, Motion
from amr_tool.estimators.caster import CasterResult
from amr_tool.estimators.com import ComResult
from amr_tool.estimators.dissipative import DissipativeResult
from amr_tool.estimators.ekf import EkfResult

if TYPE_CHECKING:
    from amr_tool.estimators.analysis.pipeline import Analysis

NIS_PROBABILITY = 0.95  # two-sided band of the NIS / NEES panels
SIGMA_BAND = 3.0  # the filter's +-k sigma band around its error


def recording_inputs_from_log(
    inputs: AnalysisInputs, *, robot: Robot | None = None
) -> RecordingInputs:
    """What the log alone shows. `robot` is used when the log carries none."""
    return recording_inputs_from_results(inputs, {}, None, robot=robot)


def recording_inputs_from_results(
    inputs: AnalysisInputs,
    results: Mapping[str, EstimatorResult],
    motion: Motion | None = None,
    *,
    robot: Robot | None = None,
) -> RecordingInputs:
    """The recording of one analysis: the log's topics plus every estimator's tables.

    results : estimator name -> its result (skipped ones are ignored).
    motion : the motion the estimators were given; shown as trajectory "motion" when no EKF
        trajectory is there.
    robot : used when `inputs.robot` is None; without either a plain body is drawn
        (`plain_body_for`).
    """
    builder = RecordingBuilder(inputs, robot=robot)
    for result in results.values():
        builder.add(result)
    return builder.build(motion)


def recording_inputs_from_analysis(analysis: Analysis) -> RecordingInputs:
    """The recording of an `Analysis` that kept its tables (`run`'s): the log is read again
    for its part; without a robot description a plain body is drawn (`plain_body_for`)."""
    from amr_tool.estimators.analysis.pipeline import read_inputs

    if analysis.tables_released:
        raise ValueError("this Analysis let go of its tables (analyze_to_directory wrote them)")
    inputs, _ = read_inputs(analysis.log, analysis.config)
    options = analysis.config.ekf_options
    builder = RecordingBuilder(
        inputs, body=plain_body_for(inputs, options.wheel_radius_m, options.half_track_m)
    )
    for result in analysis.results.values():
        builder.add(result)
    return builder.build(analysis.motion)


# A robot whose geometry nothing gives is drawn with these (a small indoor robot's).
UNKNOWN_WHEEL_RADIUS_M, UNKNOWN_WHEEL_SEPARATION_M = 0.05, 0.3


def plain_body_for(
    inputs: AnalysisInputs, wheel_radius_m: float | None = None, half_track_m: float | None = None
) -> PlainBody:
    """What a recording draws for a robot without a six-mount description: its URDF's solids
    and wheels (`inputs.urdf`), else a box on two wheels of the given geometry (the EKF's
    options), else of a nominal one (`UNKNOWN_WHEEL_RADIUS_M`, `UNKNOWN_WHEEL_SEPARATION_M`)."""
    if inputs.urdf is not None:
        return body_from_urdf(inputs.urdf)
    if wheel_radius_m is not None and half_track_m is not None:
        return plain_body(wheel_radius_m, 2.0 * half_track_m)
    return plain_body(
        UNKNOWN_WHEEL_RADIUS_M, UNKNOWN_WHEEL_SEPARATION_M, name="robot (geometry unknown)"
    )


def _wheel_joints(inputs: AnalysisInputs) -> dict[str, str]:
    """drive_column -> the JointState name of that wheel: the robot's amr-tool names, the
    URDF's joints, else a name with "wheel" and "right" (or "left") in it."""
    default = {drive_column(w): topics.drive_joint(w) for w in DRIVE_WHEELS}
    js = inputs.joint_states
    if inputs.robot is not None or js is None or all(j in js.names for j in default.values()):
        return default
    if inputs.urdf is not None:
        return {
            drive_column(Wheel.RIGHT_DRIVE): inputs.urdf.right.joint,
            drive_column(Wheel.LEFT_DRIVE): inputs.urdf.left.joint,
        }
    out = dict(default)
    for wheel, side in ((Wheel.RIGHT_DRIVE, "right"), (Wheel.LEFT_DRIVE, "left")):
        named = [n for n in js.names if side in n.lower() and "wheel" in n.lower()]
        if len(named) == 1:
            out[drive_column(wheel)] = named[0]
    return out


class RecordingBuilder:
    """`recording_inputs_from_results` one result at a time, so a caller can let go of each
    result's full tables once it is added (analyze does: an hour's EKF tables are 0.4 GB, and
    the recording keeps only the columns it shows).

    The log's part is taken at construction; the builder keeps no reference to `inputs`.
    Adding the same estimator twice keeps the later result.
    """

    def __init__(
        self,
        inputs: AnalysisInputs,
        *,
        robot: Robot | None = None,
        body: PlainBody | None = None,
    ) -> None:
        self.robot = inputs.robot if inputs.robot is not None else robot
        # without a six-mount robot: a plain body (given, or from the URDF or a nominal one)
        self.body = None
        if self.robot is None:
            self.body = body if body is not None else plain_body_for(inputs)
        self.trajectories: dict[str, pd.DataFrame] = {}
        self.truth = _planar_frame(inputs.true_odom) if inputs.true_odom is not None else None
        if inputs.reference is not None:
            self.trajectories["reference"] = _planar_frame(inputs.reference)
        if self.truth is not None:
            self.trajectories["truth"] = self.truth
        if inputs.wheel_odom is not None:
            self.trajectories["wheel_odom"] = _planar_frame(inputs.wheel_odom)
        self.log_series: dict[str, pd.DataFrame] = {}  # after the tracking error (at build)
        js = inputs.joint_states
        joints = _wheel_joints(inputs)
        effort = js.columns.get("effort") if js is not None else None
        if js is not None and effort is not None and effort.size > 0:
            torques = _joint_frame(
                js,
                "effort",
                {f"{w.label}_torque_nm": joints[drive_column(w)] for w in DRIVE_WHEELS},
            )
            if len(torques.columns) > 1:  # no panel without data
                self.log_series["controller/torques"] = torques
        if inputs.true_contacts:
            self.log_series["truth/contact_loads"] = _wrench_z(inputs.true_contacts)
        self.measured_casters = None
        if inputs.true_casters is not None:
            self.measured_casters = _joint_frame(
                inputs.true_casters,
                "position",
                {caster_column(w): topics.swivel_joint(w) for w in CASTERS},
            )
        self.mount_loads = _wrench_z(inputs.mount_wrenches) if inputs.mount_wrenches else None
        self.com_true = None
        if inputs.true_com is not None and len(inputs.true_com) > 0:
            self.com_true = (
                float(np.nanmedian(inputs.true_com.column("point.x"))),
                float(np.nanmedian(inputs.true_com.column("point.y"))),
            )
        self.wheel_angles = _joint_frame(js, "position", joints) if js is not None else None
        # per estimator: what it adds (filled by `add`)
        self.ekf: _EkfParts | None = None
        self.model_casters: dict[str, pd.DataFrame] = {}
        self.other_series: dict[str, dict[str, pd.DataFrame]] = {}
        self.com_parts: tuple[
            pd.DataFrame | None, tuple[float, float] | None, tuple[float, float, float] | None
        ] = (None, None, None)
        self.com_series: dict[str, pd.DataFrame] = {}
        self.dissipative: pd.DataFrame | None = None
        self.normal_loads: pd.DataFrame | None = None
        self.dissipative_series: dict[str, pd.DataFrame] = {}

    def add(self, result: EstimatorResult) -> None:
        """Take what the recording shows from one estimator's result (skipped: nothing)."""
        if result.skipped is not None:
            return
        name = result.name
        if isinstance(result, EkfResult):
            self.ekf = _ekf_parts(result, self.truth)
        elif isinstance(result, CasterResult):
            self.model_casters = {}
            if result.angles is not None:
                _add_caster(result.angles, self.model_casters)
        elif isinstance(result, ComResult):
            self.com_parts = _com(result)
            self.com_series = {}
            if result.windows is not None:
                _com_series(result.windows, self.com_series)
        elif isinstance(result, DissipativeResult):
            self.dissipative, self.normal_loads, self.dissipative_series = None, None, {}
            if result.samples is not None:
                self.dissipative, self.normal_loads = _dissipative(
                    result.samples, self.dissipative_series
                )
        else:
            series: dict[str, pd.DataFrame] = {}
            for table, df in result.tables().items():
                frame = _numeric_series(df)
                if frame is not None:
                    series[f"{name}/{table}"] = frame
            self.other_series.pop(name, None)
            self.other_series[name] = series

    def build(self, motion: Motion | None = None) -> RecordingInputs:
        """The recording inputs, in the order `recording_inputs_from_results` always used.

        Panels derived from what was added (tracking and EKF errors, chi-square bounds) are
        made here, once the estimators' tables are gone.
        """
        trajectories = dict(self.trajectories)
        if self.ekf is not None and self.ekf.aligned:
            trajectories.update(self.ekf.aligned)
        elif motion is not None:
            trajectories["motion"] = _align_to(motion.frame(), self.truth)
        series: dict[str, pd.DataFrame] = {}
        if self.truth is not None and "reference" in self.trajectories:
            series["controller/tracking_error"] = tracking_error(
                self.trajectories["reference"], self.truth
            )
        series.update(self.log_series)
        if self.ekf is not None:
            series.update(_ekf_series(self.ekf, self.truth))
        for extra in self.other_series.values():
            series.update(extra)
        series.update(self.dissipative_series)
        series.update(self.com_series)
        caster_angles: dict[str, pd.DataFrame] = {}
        if self.measured_casters is not None:
            caster_angles["measured"] = self.measured_casters
        for model, df in self.model_casters.items():
            if model != "measured" or "measured" not in caster_angles:
                caster_angles[model] = df
        loads = self.normal_loads if self.normal_loads is not None else self.mount_loads
        return RecordingInputs(
            robot=self.robot,
            body=self.body,
            trajectories=trajectories,
            wheel_angles=self.wheel_angles,
            caster_angles=caster_angles,
            com_estimate=self.com_parts[0],
            com_final_m=self.com_parts[1],
            com_final_cov_m2=self.com_parts[2],
            com_true_m=self.com_true,
            wheel_loads_n=loads,
            dissipative_n=self.dissipative,
            series=series,
        )


# --- pieces -------------------------------------------------------------------------------


def _planar_frame(odom: TopicData) -> pd.DataFrame:
    p = metrics.Planar.from_odometry(odom)
    return pd.DataFrame(
        {"t_ns": p.t_ns, "x_m": p.x_m, "y_m": p.y_m, "yaw_rad": p.yaw_rad}, copy=False
    )


def _joint_frame(data: TopicData, path: str, columns: Mapping[str, str]) -> pd.DataFrame:
    """t_ns + the named joints' `path` values (missing joints are left out)."""
    out = {"t_ns": data.stamp_ns.astype(np.int64, copy=False)}
    for column, joint in columns.items():
        if joint in data.names:
            out[column] = data.joint(path, joint)
    # the log's own columns, not copies: an hour's log-derived frames are ~0.1 GB, and the
    # estimators still hold the log when this is built
    return pd.DataFrame(out, copy=False)


def _on_stamps(t_ns: np.ndarray, data: TopicData, path: str) -> np.ndarray:
    """`data`'s column on the stamps `t_ns`: as is when they match, else interpolated.

    Not `signals.interp_columns`: the source is sorted first, and outside its span the ends
    hold its first and last value (np.interp's default) where that gives NaN.
    """
    values = data.column(path)
    if data.stamp_ns.shape == t_ns.shape and np.array_equal(data.stamp_ns, t_ns):
        return values
    order = np.argsort(data.stamp_ns, kind="stable")
    base = t_ns[0]
    return np.interp(
        (t_ns - base).astype(float), (data.stamp_ns[order] - base).astype(float), values[order]
    )


def _wrench_z(wrenches: Mapping[object, TopicData]) -> pd.DataFrame:
    """t_ns (the first wheel's) + `load_column` per wheel: wrench.force.z in N."""
    present = [w for w in WHEELS if w in wrenches]
    t_ns = wrenches[present[0]].stamp_ns.astype(np.int64, copy=False)
    out = {"t_ns": t_ns}
    for w in present:
        out[load_column(w)] = _on_stamps(t_ns, wrenches[w], "wrench.force.z")
    return pd.DataFrame(out, copy=False)  # the log's columns where the stamps match


def tracking_error(reference: pd.DataFrame, actual: pd.DataFrame) -> pd.DataFrame:
    """Kanayama's tracking error on the reference's stamps, in the actual robot's frame.

    e_x, e_y = R(-yaw) (p_ref - p); e_yaw = wrap(yaw_ref - yaw). Stamps outside the actual
    trajectory's span are dropped.
    """
    assoc = metrics.associate(
        metrics.Planar.from_frame(reference), metrics.Planar.from_frame(actual)
    )
    ref, act = assoc.est, assoc.ref
    dx, dy = ref[:, 0] - act[:, 0], ref[:, 1] - act[:, 1]
    e_x, e_y = rotate_into_heading(act[:, 2], dx, dy)
    return pd.DataFrame(
        {
            "t_ns": assoc.t_ns,
            "e_x_m": e_x,
            "e_y_m": e_y,
            "e_yaw_rad": wrap_rad(ref[:, 2] - act[:, 2]),
        }
    )


def _origin_transform(est: pd.DataFrame, truth: pd.DataFrame) -> tuple[float, np.ndarray] | None:
    """SE(2) (yaw, t) moving `est`'s first pose inside the truth's span onto the truth's."""
    assoc = metrics.associate(metrics.Planar.from_frame(est), metrics.Planar.from_frame(truth))
    if len(assoc.t_ns) == 0:
        return None
    return se2_onto(assoc.est[0], assoc.ref[0])


def _align_to(est: pd.DataFrame, truth: pd.DataFrame | None) -> pd.DataFrame:
    out = est[["t_ns", "x_m", "y_m", "yaw_rad"]].copy()
    if truth is None:
        return out
    transform = _origin_transform(out, truth)
    if transform is None:
        return out
    moved = apply_se2(out[["x_m", "y_m", "yaw_rad"]].to_numpy(float), *transform)
    out["x_m"], out["y_m"], out["yaw_rad"] = moved[:, 0], moved[:, 1], wrap_rad(moved[:, 2])
    return out


@dataclass(frozen=True, slots=True, kw_only=True)
class _EkfParts:
    """What the recording takes from the EKF's tables, before the panels derived from it.

    aligned : name -> one pose per stamp, moved onto the truth's first pose; band : the
    filter's pose sigmas, one row per stamp; nis : sensor -> (t_ns, nis, dof); nees : (t_ns,
    nees, dof) or None. The error panels and the chi-square bounds are made from these when
    the recording is built (`_ekf_series`), after the tables are gone.
    """

    aligned: dict[str, pd.DataFrame]
    band: pd.DataFrame | None
    nis: dict[str, tuple[np.ndarray, np.ndarray, int]]
    nees: tuple[np.ndarray, np.ndarray, int] | None


def _ekf_parts(result: EkfResult, truth: pd.DataFrame | None) -> _EkfParts:
    from amr_tool.estimators.ekf import Sensor, last_per_stamp
    from amr_tool.estimators.ekf_prepare import MEASUREMENT_DOF

    tables = {
        "ekf": result.filter,
        "smoother": result.smoother,
        "dead_reckoning": result.dead_reckoning,
    }
    aligned: dict[str, pd.DataFrame] = {}
    for name, df in tables.items():
        if df is not None and len(df) and {"x_m", "y_m", "yaw_rad"} <= set(df.columns):
            # only the pose columns through the row selection (the tables have ~20 more)
            pose = last_per_stamp(df, ["t_ns", "x_m", "y_m", "yaw_rad"])
            aligned[name] = _align_to(pose, truth)
    filt = result.filter
    band = None
    if truth is not None and aligned and filt is not None:
        used = [c for c in ("x_m_std", "y_m_std", "yaw_rad_std") if c in filt.columns]
        band = last_per_stamp(filt, ["t_ns", *used])
    nis: dict[str, tuple[np.ndarray, np.ndarray, int]] = {}
    nees = None
    if filt is not None and "nis" in filt.columns:
        if "kind" in filt.columns:
            kind = filt["kind"].to_numpy()
            for sensor in Sensor:
                rows = kind == int(sensor)
                if rows.any():
                    nis[sensor.name.lower()] = (
                        filt["t_ns"].to_numpy(np.int64)[rows],
                        filt["nis"].to_numpy(float)[rows],
                        MEASUREMENT_DOF[sensor],
                    )
        if "nees" in filt.columns:
            dof = len(result.nees_components) or 3  # x, y, yaw when the result does not say
            nees = (
                filt["t_ns"].to_numpy(np.int64).copy(),
                filt["nees"].to_numpy(float).copy(),
                dof,
            )
    return _EkfParts(aligned=aligned, band=band, nis=nis, nees=nees)


def _ekf_series(parts: _EkfParts, truth: pd.DataFrame | None) -> dict[str, pd.DataFrame]:
    """The EKF's panels: errors against the truth with the 3-sigma band, NIS per sensor and
    NEES with their two-sided chi-square bounds."""
    from amr_tool.estimators.consistency import chi2_ppf

    series: dict[str, pd.DataFrame] = {}
    if truth is not None and parts.aligned:
        _add_errors(parts.aligned, parts.band, truth, series)
    lo_p, hi_p = (1 - NIS_PROBABILITY) / 2, (1 + NIS_PROBABILITY) / 2
    for sensor, (t_ns, nis, dof) in parts.nis.items():
        series[f"ekf/nis_{sensor}"] = pd.DataFrame(
            {
                "t_ns": t_ns,
                "nis": nis,
                "nis_lower": np.full(len(t_ns), chi2_ppf(lo_p, dof)),
                "nis_upper": np.full(len(t_ns), chi2_ppf(hi_p, dof)),
            }
        )
    if parts.nees is not None:
        t_ns, nees, dof = parts.nees
        series["ekf/nees"] = pd.DataFrame(
            {
                "t_ns": t_ns,
                "nees": nees,
                "nees_lower": np.full(len(t_ns), chi2_ppf(lo_p, dof)),
                "nees_upper": np.full(len(t_ns), chi2_ppf(hi_p, dof)),
            }
        )
    return series


def _add_errors(
    aligned: Mapping[str, pd.DataFrame],
    filt: pd.DataFrame | None,
    truth: pd.DataFrame,
    series: dict[str, pd.DataFrame],
) -> None:
    """Per axis: each estimate minus the truth (map axes), the filter's +-k sigma band beside it.

    Panel `ekf/error_<axis>` holds the filter; the others are nested below it
    (`ekf/error_<axis>/<name>`), so they share its view with their own stamps.
    """
    ref = metrics.Planar.from_frame(truth)
    for name, df in aligned.items():
        assoc = metrics.associate(metrics.Planar.from_frame(df), ref)
        for i, (axis, unit) in enumerate((("x", "m"), ("y", "m"), ("yaw", "rad"))):
            err = assoc.est[:, i] - assoc.ref[:, i]
            frame = pd.DataFrame(
                {"t_ns": assoc.t_ns, f"{name}_{unit}": wrap_rad(err) if i == 2 else err}
            )
            std = f"{('x_m', 'y_m', 'yaw_rad')[i]}_std"
            if name == "ekf" and filt is not None and std in filt.columns:
                t = filt["t_ns"].to_numpy(np.int64)
                inside = (t >= ref.t_ns[0]) & (t <= ref.t_ns[-1])  # the rows `associate` keeps
                band = SIGMA_BAND * filt[std].to_numpy(float)[inside]
                frame[f"{name}_{unit}_upper"], frame[f"{name}_{unit}_lower"] = band, -band
            key = f"ekf/error_{axis}" if name == "ekf" else f"ekf/error_{axis}/{name}"
            series[key] = frame


def _add_caster(angles: pd.DataFrame, caster_angles: dict[str, pd.DataFrame]) -> None:
    t_ns = angles["t_ns"].to_numpy(np.int64)
    for model in ("thesis", "exact", "measured"):
        if model == "measured" and "measured" in caster_angles:
            continue  # the log's own angles, at their full rate
        cols = {caster_column(w): f"{w.label}_{model}_rad" for w in CASTERS}
        present = {k: v for k, v in cols.items() if v in angles.columns}
        if present:
            caster_angles[model] = pd.DataFrame(
                {"t_ns": t_ns} | {k: angles[v].to_numpy(float) for k, v in present.items()}
            )


def _com(
    result: ComResult,
) -> tuple[pd.DataFrame | None, tuple[float, float] | None, tuple[float, float, float] | None]:
    """(per-window estimate over time, final (x, y), final covariance (xx, xy, yy))."""
    windows = result.windows
    over_time = None
    if (
        windows is not None
        and len(windows)
        and {"t_end_ns", "corrected_x_m"} <= set(windows.columns)
    ):
        over_time = pd.DataFrame(
            {
                "t_ns": windows["t_end_ns"].to_numpy(np.int64),
                "x_m": windows["corrected_x_m"].to_numpy(float),
                "y_m": windows["corrected_y_m"].to_numpy(float),
            }
        )
    estimate = result.estimate
    if estimate is None:
        return over_time, None, None
    com_m, std_m = estimate.com_m, estimate.com_std_m
    final = (float(com_m[0]), float(com_m[1]))
    cov = None
    if np.isfinite(std_m[:2]).all():
        cov = (float(std_m[0]) ** 2, 0.0, float(std_m[1]) ** 2)
    return over_time, final, cov


def _com_series(windows: pd.DataFrame, series: dict[str, pd.DataFrame]) -> None:
    t_ns = {"t_ns": windows["t_end_ns"].to_numpy(np.int64)}
    panels = {
        "com/apparent": ("apparent_x_m", "apparent_y_m", "corrected_x_m", "corrected_y_m"),
        "com/sensed_mass": ("sensed_mass_kg",),
        "com/specific_force": ("ax_over_g", "ay_over_g"),
    }
    for panel, columns in panels.items():
        present = [c for c in columns if c in windows.columns]
        if present:
            series[panel] = pd.DataFrame(t_ns | {c: windows[c].to_numpy(float) for c in present})


def _dissipative(
    samples: pd.DataFrame, series: dict[str, pd.DataFrame]
) -> tuple[pd.DataFrame | None, pd.DataFrame | None]:
    """(dissipative force vectors, normal loads) per wheel, and the estimator's panels."""
    t_ns = samples["t_ns"].to_numpy(np.int64)
    vectors: dict[str, np.ndarray] = {"t_ns": t_ns}
    normal: dict[str, np.ndarray] = {"t_ns": t_ns}
    for w in WHEELS:
        f_d, speed = f"{w.label}_dissipative_n", f"{w.label}_rolling_speed_mps"
        if f"{w.label}_normal_n" in samples.columns:
            normal[load_column(w)] = samples[f"{w.label}_normal_n"].to_numpy(float)
        if f_d not in samples.columns or speed not in samples.columns:
            continue
        # F_D is positive while it resists: the force opposes the rolling direction of travel.
        magnitude = -samples[f_d].to_numpy(float) * np.sign(samples[speed].to_numpy(float))
        if w.is_caster:
            psi = samples[f"{w.label}_psi_rad"].to_numpy(float)
            ux, uy = np.cos(psi), np.sin(psi)
        else:
            ux, uy = np.ones(len(t_ns)), np.zeros(len(t_ns))
        x_col, y_col = dissipative_columns(w)
        vectors[x_col], vectors[y_col] = magnitude * ux, magnitude * uy
    panels = {
        "dissipative/rolling_resistance": [f"{w.label}_dissipative_n" for w in WHEELS],
        "dissipative/yaw_moment": ["yaw_moment_casters_nm", "yaw_moment_drive_nm"],
    }
    for panel, columns in panels.items():
        present = [c for c in columns if c in samples.columns]
        if present:
            series[panel] = pd.DataFrame(
                {"t_ns": t_ns} | {c: samples[c].to_numpy(float) for c in present}
            )
    return (
        pd.DataFrame(vectors) if len(vectors) > 1 else None,
        pd.DataFrame(normal) if len(normal) > 1 else None,
    )


def _numeric_series(df: pd.DataFrame) -> pd.DataFrame | None:
    if "t_ns" not in df.columns or len(df) == 0:
        return None
    numeric = [
        c
        for c in df.columns
        if c != "t_ns"
        and pd.api.types.is_numeric_dtype(df[c])
        and not pd.api.types.is_bool_dtype(df[c])
    ]
    if not numeric:
        return None
    return pd.DataFrame(
        {"t_ns": df["t_ns"].to_numpy(np.int64)} | {c: df[c].to_numpy(float) for c in numeric}
    )

"""The closed-loop controller replayed offline over a log's recorded inputs.

The controller runs over what it saw at each control instant: the reference (rebuilt from the
logged scenario, as the simulator built it: `estimators.replay_reference`), the pose and twist
(the ground-truth odometry samples logged at the control instants, or an EKF's estimate
sampled causally at them), and the measured mount wrenches. Its torques are compared with the
logged commands (`/joint_states` effort at the same stamps). For amr-tool's own logs, with the
logged configuration, they are the same floats (tests/estimators/test_replay.py); any
difference is reported with the first time it appears. With another configuration (force
feedback flipped, other gains) the same replay shows what that controller would have commanded
on the same inputs (open loop: the inputs do not react to the other commands; `amr-tool
replay --resimulate` closes the loop).

The loop is `sim.control_compiled`'s, which keeps `sim.control.controller_step`'s arithmetic
(tests/estimators/test_replay_compiled.py checks it against a loop of `controller_step` on the
reference logs), and the inputs are built over whole arrays, so a long log's replay costs
little more than reading it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pandas as pd

from amr_tool.datasets import topics
from amr_tool.datasets.frames import yaw_from_quat_xyzw
from amr_tool.datasets.robot import WHEELS
from amr_tool.errors import UsageError
from amr_tool.estimators.base import MOTION_COLUMNS, AnalysisInputs, Motion
from amr_tool.estimators.replay_reference import reference_rows
from amr_tool.sim import control
from amr_tool.sim.control_compiled import controller_arrays, replay_torques
from amr_tool.sim.model import ModelParams
from amr_tool.sim.scenarios import Scenario

NAME = "replay"
# The `AnalysisInputs` fields `run` reads.
READS = frozenset(
    {"robot", "controller", "scenario", "run", "true_odom", "joint_states", "mount_wrenches"}
)
POSE_SOURCES = ("truth", "ekf")


@dataclass(frozen=True, slots=True, kw_only=True)
class ReplayInputs:
    """What the controller saw at each of the n control instants.

    t_ns (n,) log stamps; t_s (n,) seconds from the first control instant (as the loop's
    clock); pose_xy_yaw (n, 3) odom; twist_v_w (n, 2) of o' in base_link; mount_force_n
    (n, 6, 3) in `Wheel` order, base_link axes (`replay_inputs` gives a transposed view of a
    (6, 3, n) array); mount_torque_nm (n, 6, 3) likewise (read by
    the controller only with `com_from_mount_torques`); ref (n, 7) in `REFERENCE_COLUMNS`
    order; torque_nm (n, 2) the logged commands [right, left].
    """

    t_ns: np.ndarray
    t_s: np.ndarray
    pose_xy_yaw: np.ndarray
    twist_v_w: np.ndarray
    mount_force_n: np.ndarray
    mount_torque_nm: np.ndarray
    ref: np.ndarray
    torque_nm: np.ndarray


@dataclass(frozen=True, slots=True, kw_only=True)
class Comparison:
    """Logged vs replayed torques. first_index / first_divergence_t_s: None when equal."""

    reproduced: bool
    max_abs_diff_nm: float
    first_index: int | None
    first_divergence_t_s: float | None
    n_steps: int


def is_controller_config(record: Mapping[str, Any]) -> bool:
    """Whether a controller metadata record is a `ControllerConfig` (not open loop or other)."""
    known = {f for f in control.ControllerConfig().to_dict()}
    return bool(record) and set(record) <= known


def prepare(inputs: AnalysisInputs) -> None:
    """Build what `run` needs that does not depend on the motion, ahead of it: the logged
    controller's fuzzy k5 table (0.2-0.6 s of numpy, cached per process by `sim.fuzzy`).
    analyze calls this while the EKF runs on its thread; `run` gives the same result either
    way. Malformed controller records are left for `run` to report."""
    logged = inputs.controller
    if logged is None or not is_controller_config(logged):
        return
    try:
        controller_config(logged)
    except (UsageError, ValueError, TypeError):
        return


def controller_config(
    logged: Mapping[str, Any], overrides: Mapping[str, Any] | None = None
) -> control.ControllerConfig:
    """The logged `ControllerConfig` with `overrides` (same keys, e.g. force_feedback, k1)."""
    config = control.ControllerConfig.from_dict(dict(logged))
    if overrides:
        known = set(config.to_dict())
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise UsageError(
                f"Controller override '{unknown[0]}' is not a controller setting; known: "
                f"{', '.join(sorted(known))}."
            )
        config = replace(config, **dict(overrides))
    return config


def _at_stamps(what: str, t_ns: np.ndarray, wanted_ns: np.ndarray) -> np.ndarray | slice:
    """Indices into t_ns (sorted) of the exact stamps wanted_ns; UsageError if one is missing.

    A slice of everything when t_ns are the wanted stamps, strictly increasing (a simulated
    log's sensors share the control instants): no search and no gathered copy. (With a
    repeated stamp the search picks the first of the two for both.)"""
    if (
        t_ns.shape == wanted_ns.shape
        and np.array_equal(t_ns, wanted_ns)
        and bool(np.all(t_ns[1:] > t_ns[:-1]))
    ):
        return slice(None)
    idx = np.searchsorted(t_ns, wanted_ns)
    idx = np.minimum(idx, t_ns.shape[0] - 1)
    missing = t_ns[idx] != wanted_ns
    if missing.any():
        first = int(wanted_ns[np.argmax(missing)])
        raise UsageError(
            f"{what} has no sample at control stamp {first} ns ({int(missing.sum())} of "
            f"{wanted_ns.shape[0]} missing); the replay needs one at every control instant."
        )
    return idx


def replay_inputs(
    inputs: AnalysisInputs, *, pose: str = "truth", motion: pd.DataFrame | None = None
) -> ReplayInputs:
    """Rebuild the controller's inputs at the control instants (the true-odometry stamps).

    pose : "truth" (the logged ground truth, as the controller saw it) or "ekf": pose and
        twist from `motion` (columns `MOTION_COLUMNS`), the last row at or before each
        control instant (what a causal filter would have given; pass the filter's motion for
        that, the smoother's looks ahead).
    """
    if pose not in POSE_SOURCES:
        raise UsageError(f"pose source {pose!r}: choose one of {', '.join(POSE_SOURCES)}.")
    odom, js = inputs.true_odom, inputs.joint_states
    if odom is None or js is None or inputs.scenario is None:
        raise UsageError(
            f"The replay needs {topics.TRUE_ODOM}, {topics.JOINT_STATES} and the scenario "
            "metadata; this log lacks one of them."
        )
    t_ns = odom.stamp_ns.astype(np.int64)
    t0 = int(t_ns[0])  # the loop's t = 0 is its first control instant
    t_s = (t_ns - t0) * 1e-9
    if pose == "truth":
        # the simulator's yaw of the same quaternion (`sim.replay_inputs.yaw_from_quat_xyzw`)
        q = [odom.column(f"pose.pose.orientation.{a}") for a in "xyzw"]
        pose_xy_yaw = np.column_stack(
            [
                odom.column("pose.pose.position.x"),
                odom.column("pose.pose.position.y"),
                yaw_from_quat_xyzw(*q),
            ]
        )
        twist = np.column_stack(
            [odom.column("twist.twist.linear.x"), odom.column("twist.twist.angular.z")]
        )
    else:
        if motion is None or len(motion) == 0:
            raise UsageError("--pose ekf needs the EKF's motion (the log has no encoders?).")
        m_t = motion["t_ns"].to_numpy(np.int64)
        pick = np.searchsorted(m_t, t_ns, side="right") - 1
        # before the filter's first event: its initial state, zero (odom starts at o')
        cols = {
            c: np.where(pick >= 0, motion[c].to_numpy(np.float64)[np.maximum(pick, 0)], 0.0)
            for c in MOTION_COLUMNS[1:]
        }
        pose_xy_yaw = np.column_stack([cols["x_m"], cols["y_m"], cols["yaw_rad"]])
        twist = np.column_stack([cols["v_mps"], cols["omega_radps"]])
    # filled as (wheel, axis, n), each column one contiguous write, and handed on as its
    # (n, wheel, axis) view: strided writes into an (n, 6, 3) array are slower
    forces_t = np.empty((len(WHEELS), 3, t_ns.shape[0]))
    torques_t = np.empty_like(forces_t)
    for i, wheel in enumerate(WHEELS):
        data = inputs.mount_wrenches.get(wheel)
        if data is None:
            forces_t[i] = np.nan  # FF then sees NaN there and falls back, as the controller would
            torques_t[i] = np.nan
            continue
        idx = _at_stamps(data.topic, data.stamp_ns.astype(np.int64), t_ns)
        has_torque = "wrench.torque.x" in data.columns
        for k, a in enumerate("xyz"):
            forces_t[i, k] = data.column(f"wrench.force.{a}")[idx]
            torques_t[i, k] = data.column(f"wrench.torque.{a}")[idx] if has_torque else np.nan
    forces = forces_t.transpose(2, 0, 1)
    mount_torques = torques_t.transpose(2, 0, 1)
    scenario = Scenario.from_dict(inputs.scenario)
    run = inputs.run or {}
    dt = float(run.get("time_step_s", "0.001"))
    steps = np.round((t_ns - t0) / (dt * 1e9)).astype(np.int64)
    ref = reference_rows(scenario, int(steps[-1]), dt, steps)
    idx = _at_stamps(js.topic, js.stamp_ns.astype(np.int64), t_ns)
    effort = np.column_stack([js.joint("effort", name)[idx] for name in topics.DRIVE_JOINTS])
    return ReplayInputs(
        t_ns=t_ns,
        t_s=t_s,
        pose_xy_yaw=pose_xy_yaw,
        twist_v_w=twist,
        mount_force_n=forces,
        mount_torque_nm=mount_torques,
        ref=ref,
        torque_nm=effort,
    )


def replay(
    ri: ReplayInputs, config: control.ControllerConfig, params: ModelParams
) -> tuple[np.ndarray, pd.DataFrame]:
    """Run the controller over the inputs: torques (n, 2) and its diagnostics per step."""
    # the loop hands the mount torques over only when the configuration reads them
    use_torques = bool(getattr(config, "com_from_mount_torques", False))
    columns = list(control.DIAGNOSTIC_COLUMNS)
    torques, diag = replay_torques(
        ri.t_s,
        ri.pose_xy_yaw,
        ri.twist_v_w,
        ri.mount_force_n,
        ri.mount_torque_nm if use_torques else None,
        ri.ref,
        controller_arrays(config, params),
    )
    # one column per signal row, no copy (diag is the kernel's (k, n) array, transposed)
    return torques, pd.DataFrame(dict(zip(columns, diag.T, strict=True)), copy=False)


def compare(t_s: np.ndarray, logged_nm: np.ndarray, replayed_nm: np.ndarray) -> Comparison:
    """Exact comparison (bitwise equal, NaN equal to NaN); the first differing instant."""
    same = (logged_nm == replayed_nm) | (np.isnan(logged_nm) & np.isnan(replayed_nm))
    row_same = same.all(axis=1)
    diff = np.abs(logged_nm - replayed_nm)
    max_diff = float(np.nanmax(diff)) if diff.size else 0.0
    if row_same.all():
        return Comparison(
            reproduced=True,
            max_abs_diff_nm=max_diff,
            first_index=None,
            first_divergence_t_s=None,
            n_steps=int(t_s.shape[0]),
        )
    first = int(np.argmin(row_same))
    return Comparison(
        reproduced=False,
        max_abs_diff_nm=max_diff,
        first_index=first,
        first_divergence_t_s=float(t_s[first]),
        n_steps=int(t_s.shape[0]),
    )


def run(
    inputs: AnalysisInputs,
    *,
    motion: Motion | None = None,
    pose: str = "truth",
    overrides: Mapping[str, Any] | None = None,
) -> ReplayResult:
    """The replay estimator: metrics reproduced, max_abs_diff_nm, first_divergence_t_s,
    n_steps (and the configuration used); table `torques` (t_ns, logged and replayed
    torques, their difference, and the replay's diagnostics).

    motion is used only with pose="ekf". Skipped when the log holds no controller
    configuration (open-loop runs and other robots' logs).
    """
    logged = inputs.controller
    if logged is None or not is_controller_config(logged):
        return ReplayResult(
            skipped=f"needs the controller configuration (metadata {topics.META_CONTROLLER}); "
            "the log has none (not a closed-loop amr-tool run)",
        )
    if inputs.robot is None:
        return ReplayResult(skipped="needs the robot description")
    if inputs.true_odom is None or inputs.joint_states is None or inputs.scenario is None:
        return ReplayResult(
            skipped=f"needs {topics.TRUE_ODOM}, {topics.JOINT_STATES} and the scenario metadata",
        )
    config = controller_config(logged, overrides)
    ri = replay_inputs(inputs, pose=pose, motion=None if motion is None else motion.frame())
    torques, diags = replay(ri, config, ModelParams.from_robot(inputs.robot))
    cmp = compare(ri.t_s, ri.torque_nm, torques)
    logged_source = (inputs.run or {}).get("pose_source", "truth")
    logged_nm = np.ascontiguousarray(ri.torque_nm.T)  # (2, n): contiguous columns
    replayed_nm = np.ascontiguousarray(torques.T)
    columns = {
        "t_ns": ri.t_ns,
        "t_s": ri.t_s,
        "logged_tau1_nm": logged_nm[0],
        "logged_tau2_nm": logged_nm[1],
        "replayed_tau1_nm": replayed_nm[0],
        "replayed_tau2_nm": replayed_nm[1],
        "diff_tau1_nm": replayed_nm[0] - logged_nm[0],
        "diff_tau2_nm": replayed_nm[1] - logged_nm[1],
    }
    # the diagnostics' columns as they are (no consolidating copy of 16 x n floats)
    columns.update({c: diags[c].to_numpy() for c in diags.columns})
    table = pd.DataFrame(columns, copy=False)
    warnings: list[str] = []
    if logged_source != pose:
        warnings.append(
            f"the log's controller saw the {logged_source} pose; replayed with the {pose} pose"
        )
    n_nan = int(np.isnan(ri.mount_force_n).any(axis=(1, 2)).sum())
    if n_nan:
        warnings.append(f"{n_nan} control instants without every mount wrench (NaN forces)")
    divergence = None
    if cmp.first_index is not None:
        i = cmp.first_index
        divergence = Divergence(
            t_ns=int(ri.t_ns[i]),
            logged_nm=ri.torque_nm[i].tolist(),
            replayed_nm=torques[i].tolist(),
        )
    return ReplayResult(
        torques=table,
        comparison=cmp,
        pose=pose,
        logged_pose_source=logged_source,
        overrides=dict(overrides or {}),
        config=config,
        first_divergence=divergence,
        warnings=tuple(warnings),
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class Divergence:
    """Where the replayed torques first differ from the logged ones: the stamp and both
    [right, left] torques there, N m."""

    t_ns: int
    logged_nm: list[float]
    replayed_nm: list[float]


@dataclass(frozen=True, slots=True, kw_only=True)
class ReplayResult:
    """The replay estimator's outcome (`run`).

    torques : per control instant the logged and replayed torques, their difference and the
        replay's diagnostics. comparison : logged against replayed.
    pose : the pose source replayed with; logged_pose_source : the one the log's controller
        saw. overrides, config : the settings changed and the configuration replayed.
    first_divergence : None when every torque was reproduced.
    """

    skipped: str | None = None
    warnings: tuple[str, ...] = ()
    torques: pd.DataFrame | None = None
    comparison: Comparison | None = None
    pose: str = ""
    logged_pose_source: str = ""
    overrides: dict[str, Any] = field(default_factory=dict)
    config: control.ControllerConfig | None = None
    first_divergence: Divergence | None = None

    @property
    def name(self) -> str:
        return NAME

    def to_metrics(self) -> dict[str, Any]:
        cmp, config = self.comparison, self.config
        if self.skipped is not None or cmp is None or config is None:
            return {}
        metrics: dict[str, Any] = {
            "reproduced": cmp.reproduced,
            "max_abs_diff_nm": cmp.max_abs_diff_nm,
            "first_divergence_t_s": cmp.first_divergence_t_s,
            "n_steps": cmp.n_steps,
            "pose": self.pose,
            "logged_pose_source": self.logged_pose_source,
            "overrides": self.overrides,
            "config": config.to_dict(),
        }
        if self.first_divergence is not None:
            d = self.first_divergence
            metrics["first_divergence"] = {
                "t_ns": d.t_ns,
                "logged_nm": d.logged_nm,
                "replayed_nm": d.replayed_nm,
            }
        return metrics

    def tables(self) -> dict[str, pd.DataFrame]:
        return {} if self.torques is None else {"torques": self.torques}

    def without_tables(self) -> ReplayResult:
        return replace(self, torques=None)

"""The simulate loop as a library function: world, sensors, controller, log.

`run_world` steps the physics and returns every signal as arrays (`SimRecord`, assembled by
`sim/record_blocks.py`); `simulate` streams a run into an MCAP log (`sim/log_writer.py`). The
controller runs at its own rate on the true pose and twist (as the thesis did) and on the
*measured* (noisy) mount forces; the log holds exactly those inputs, as float64, so an offline
replay reproduces its commands.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from math import gcd
from pathlib import Path
from typing import Any

import numpy as np

from amr_tool.datasets.robot import Robot
from amr_tool.sim import sensors
from amr_tool.sim.extra_outputs import ExtraOutputs, ExtraWriter
from amr_tool.sim.log_writer import write_block, write_header
from amr_tool.sim.record import PoseSource, Progress, SimRecord
from amr_tool.sim.record_blocks import RECORD_LISTS, RecordBlocks, trim_groups
from amr_tool.sim.replay_inputs import reference_sample, reference_table, yaw_from_quat_xyzw
from amr_tool.sim.scenarios import Scenario
from amr_tool.sim.truth import SensorTruth
from amr_tool.sim.world import World
from amr_tool.sim.world_types import WorldConfig

SETTLE_S = 0.5  # zero-torque settling into the compliant contacts before t = 0


@dataclass(frozen=True, slots=True, kw_only=True)
class SimSummary:
    out_path: str
    duration_s: float
    steps: int
    messages: int
    wall_s: float
    steps_per_s: float
    real_time_factor: float
    tracking_rmse_m: float
    distance_m: float


def _decimation(rate_hz: float, dt_s: float, what: str) -> int:
    n = round(1.0 / (rate_hz * dt_s))
    if n < 1 or abs(n * rate_hz * dt_s - 1.0) > 1e-9:
        raise ValueError(f"{what} rate {rate_hz} Hz is not a whole number of {dt_s} s steps")
    return n


def run_world(
    scenario: Scenario,
    robot: Robot,
    controller: Any | None,
    *,
    duration_s: float,
    seed: int,
    world_config: WorldConfig | None = None,
    progress: Progress | None = None,
    control_rate_hz: float = 100.0,
    pose_source: PoseSource | None = None,
    block_sink: Callable[[SimRecord], None] | None = None,
    block_s: float = 1.0,
    truth: SensorTruth | None = None,
) -> SimRecord:
    """Step the world for duration_s and sample every sensor; see `SimRecord`.

    controller : an object with ``rate_hz``, ``to_dict()`` and
        ``step(t_s, pose_xy_yaw, twist_v_w, mount_force_n, ref_row) -> torques_nm (2,)``
        (see `ClosedLoop`), or None for open-loop scenarios: wheel speeds from the profile,
        followed by
        pybullet's implicit velocity servo (torque-limited), whose torque is logged.
    pose_source : None (the controller sees the true pose and twist, as in the thesis) or an
        online estimator fed with the encoder and gyro samples (`PoseSource`). Then the IMU
        noise is drawn up front so the estimator sees exactly the values the log holds.
    block_sink : called with a `SimRecord` of each completed `block_s` of samples (times in
        [i block_s, (i + 1) block_s)) as the run goes, and with the rest at the end (also
        when interrupted); `simulate` writes each to the log at once. The returned record is
        the concatenation of the blocks, so it holds exactly what the sink was given.
    truth : the true encoders and IMU when they differ from the description (`sim/truth.py`;
        the logged sensors only: an online pose source sees the nominal ones).
    """
    wall0 = time.perf_counter()
    if world_config is None:
        world_config = WorldConfig(
            start_xy_yaw=scenario.start_pose_xy_yaw,
            floor_patches=scenario.patch_rows(),
            floor_pitch_rad=scenario.floor_pitch_rad,
        )
    rng = np.random.default_rng(seed)
    s = robot.sensors
    dt = world_config.time_step_s
    rate = controller.rate_hz if controller is not None else control_rate_hz
    dec = {
        "ctrl": _decimation(rate, dt, "controller"),
        "enc": _decimation(s.encoders.rate_hz, dt, "encoder"),
        "imu": _decimation(s.imu.rate_hz, dt, "IMU"),
        "force": _decimation(s.force.rate_hz, dt, "force sensor"),
        "gt": _decimation(s.ground_truth.rate_hz, dt, "ground truth"),
    }
    tick = 0
    for n in dec.values():
        tick = gcd(tick, n)
    n_steps = round(duration_s / dt)
    g = robot.geometry
    imu_pos = np.asarray(s.imu.position_m)

    # Force-sensor noise is drawn up front from its own stream, so adding a sensor elsewhere
    # never changes it.
    force_rng, imu_rng = rng.spawn(2)
    n_force = n_steps // dec["force"] + 1
    force_noise = sensors.force_noise_n(force_rng, (n_force, 6, 3), s.force)
    ref_table = reference_table(scenario, n_steps, dt)
    imu_noise = None
    rad_per_count = s.encoders.rad_per_count
    n_imu = n_steps // dec["imu"]
    if pose_source is not None:
        zeros = np.zeros((n_imu, 3))
        imu_noise = sensors.imu(imu_rng, zeros, zeros, s.imu)
        # the readings are the true values plus this noise (the sums the estimator saw)
        block_noise = sensors.ImuNoise(
            imu_noise.angular_velocity_radps, imu_noise.linear_acceleration_mps2, zeros, zeros
        )
    else:
        # Drawn up front in the order one call over the whole run draws it, so the readings
        # of a run cut into blocks are those of the whole run (tests/sim/test_streaming.py).
        block_noise = sensors.imu_noise(imu_rng, n_imu, s.imu)

    out: dict[str, list[Any]] = {k: [] for k in RECORD_LISTS}
    torque = np.zeros(2)
    wheel_target = np.zeros(2)
    measured_force = np.zeros((6, 3))
    measured_torque = np.zeros((6, 3))
    with World(robot, world_config) as world:
        blocks = RecordBlocks(
            robot=robot,
            scenario=scenario,
            controller=controller.to_dict() if controller is not None else {"kind": "open_loop"},
            seed=seed,
            urdf=world.urdf,
            time_step_s=dt,
            pose_source="truth" if pose_source is None else pose_source.name,
            enc_dt_s=dec["enc"] * dt,
            imu_dt_s=dec["imu"] * dt,
            imu_noise=block_noise,
            diagnostics=getattr(controller, "diagnostics", []),
            sink=block_sink,
            wall0=wall0,
            truth=truth,
        )
        next_block_s = block_s
        world.settle(SETTLE_S)
        prev_imu_v = world.point_velocity_world_mps(imu_pos)
        out["imu_v"].append(prev_imu_v)
        k = 0
        next_progress = 0.0
        interrupted = False
        try:
            while k <= n_steps:
                due = {name: k % n == 0 for name, n in dec.items()}
                # Time as the log will hold it (integer ns), so a replay sees the same float.
                t = round(k * dt * 1e9) * 1e-9
                if t >= next_block_s - 1e-12:
                    # every sample so far is earlier than t: hand the finished block over
                    blocks.cut(out, world.steps)
                    next_block_s += block_s
                if any(due.values()):
                    base = world.base_state()
                if due["enc"] or due["gt"]:  # neither the IMU nor the controller reads joints
                    joints = world.joints()
                if due["force"]:
                    mw = world.mount_wrenches()
                    world.start_mount_window()  # the next reading: the mean until then
                    i = k // dec["force"]
                    measured_force = mw.force_n + force_noise[i]
                    # The description specifies force noise only; mount torques are logged true.
                    measured_torque = mw.torque_nm
                    out["mount_true"].append(mw.force_n)
                if pose_source is not None and imu_noise is not None:
                    # The estimator sees this instant's samples before the controller runs.
                    if due["enc"]:
                        q = np.floor(joints.drive_position_rad / rad_per_count) * rad_per_count
                        pose_source.encoders(t, q)
                    if due["imu"] and k > 0:
                        noise_z = imu_noise.angular_velocity_radps[k // dec["imu"] - 1, 2]
                        pose_source.gyro(t, float(base.angular_velocity_radps[2] + noise_z))
                if due["ctrl"]:
                    ref = ref_table[k]
                    if pose_source is not None and not (controller is None or scenario.open_loop):
                        pose, twist = pose_source.estimate(t)
                    else:
                        pose = np.array(
                            [
                                base.position_m[0],
                                base.position_m[1],
                                yaw_from_quat_xyzw(base.quat_xyzw),
                            ]
                        )
                        twist = np.array(
                            [base.linear_velocity_mps[0], base.angular_velocity_radps[2]]
                        )
                    if controller is None or scenario.open_loop:
                        v, w = ref[3], ref[4]
                        target = (
                            np.array([(v + g.half_track_m * w), (v - g.half_track_m * w)])
                            / g.drive_wheel_radius_m
                        )
                        wheel_target = target
                        torque = world.mean_servo_torque_nm()
                    else:
                        torque = np.asarray(
                            controller.step(
                                t,
                                pose,
                                twist,
                                measured_force.copy(),
                                ref,
                                mount_torque_nm=measured_torque.copy(),
                            ),
                            dtype=float,
                        )
                    out["ctrl_t"].append(t)
                    out["pos"].append(base.position_m)
                    out["quat"].append(base.quat_xyzw)
                    out["lin"].append(base.linear_velocity_mps)
                    out["ang"].append(base.angular_velocity_radps)
                    out["mf"].append(measured_force.copy())
                    out["mt"].append(measured_torque.copy())
                    out["tq"].append(torque.copy())
                    out["ref"].append(ref)
                if due["enc"]:
                    out["enc_t"].append(t)
                    out["enc_pos"].append(joints.drive_position_rad)
                    out["enc_eff"].append(torque.copy())
                if due["imu"] and k > 0:
                    v_imu = world.point_velocity_world_mps(imu_pos)
                    out["imu_t"].append(t)
                    out["imu_v"].append(v_imu)
                    out["imu_rot"].append(base.map_from_base.T)
                    out["imu_w"].append(base.angular_velocity_radps)
                if due["gt"]:
                    contacts = world.contacts()
                    out["gt_t"].append(t)
                    out["gt_pos"].append(base.position_m)
                    out["gt_quat"].append(base.quat_xyzw)
                    out["gt_lin"].append(base.linear_velocity_mps)
                    out["gt_ang"].append(base.angular_velocity_radps)
                    out["gt_swivel"].append(joints.swivel_rad)
                    out["gt_swivel_v"].append(joints.swivel_velocity_radps)
                    out["gt_drive"].append(joints.drive_position_rad)
                    out["gt_com"].append(world.com_in_base_m())
                    out["gt_cf"].append(contacts.force_n)
                    out["gt_cp"].append(contacts.point_m)
                if k == n_steps:
                    break
                if controller is None or scenario.open_loop:
                    world.step_velocity(wheel_target, tick)
                else:
                    world.step(torque, tick)
                k += tick
                if progress is not None and t >= next_progress:
                    progress(t, duration_s)
                    next_progress = t + 0.5
        except KeyboardInterrupt:
            # Stop here and keep what was sampled: `simulate` writes it as a .partial log.
            interrupted = True
        steps = world.steps
    if progress is not None and not interrupted:
        progress(duration_s, duration_s)

    trim_groups(out)
    blocks.cut(out, steps, interrupted=interrupted)
    return blocks.record(steps=steps, interrupted=interrupted)


def simulate(
    scenario: Scenario,
    robot: Robot,
    controller_config: Any | None,
    *,
    duration_s: float,
    seed: int,
    out_path: str | Path,
    progress: Progress | None = None,
    overwrite: bool = False,
    pose_source: PoseSource | None = None,
    extras: ExtraOutputs | None = None,
    truth: SensorTruth | None = None,
) -> SimSummary:
    """Simulate `scenario` and stream the MCAP log to out_path as the run goes.

    Each completed second of samples is written (one chunk per topic) and flushed to
    `out_path + ".partial"` at once, so a run killed outright leaves a log readable up to
    its last full second; the clean end renames it to out_path. An interrupted run (Ctrl-C)
    keeps the `.partial` file and re-raises KeyboardInterrupt.

    controller_config : a `sim.control.ControllerConfig`, or None (open-loop scenarios only).
    pose_source : see `run_world` (None: the controller sees the true pose).
    extras : opt-in outputs (`sim.extra_outputs.ExtraOutputs`; None: none, the default log).
    truth : see `run_world`; recorded in the log's metadata (`topics.META_TRUTH`).
    """
    from amr_tool.datasets.mcap import LogWriter
    from amr_tool.sim.urdf import robot_urdf

    controller = None
    if controller_config is not None and not scenario.open_loop:
        controller = ClosedLoop(controller_config, robot)
    world_config = WorldConfig(
        start_xy_yaw=scenario.start_pose_xy_yaw,
        floor_patches=scenario.patch_rows(),
        floor_pitch_rad=scenario.floor_pitch_rad,
    )
    header = SimRecord(
        robot=robot,
        scenario=scenario,
        controller=controller.to_dict() if controller is not None else {"kind": "open_loop"},
        seed=seed,
        urdf=robot_urdf(robot),
        time_step_s=world_config.time_step_s,
        pose_source="truth" if pose_source is None else pose_source.name,
        **_empty_arrays(),
        steps=0,
        wall_s=0.0,
    )
    messages = 0
    with LogWriter(out_path, overwrite=overwrite) as log:
        outputs = extras if extras is not None else ExtraOutputs()
        write_header(log, header, outputs)
        state = ExtraWriter(outputs, robot, seed) if extras is not None else None
        if truth is not None:
            from amr_tool.datasets import topics

            g = robot.geometry
            log.add_metadata(
                topics.META_TRUTH, truth.to_metadata(g.drive_wheel_radius_m, g.half_track_m)
            )

        def sink(block: SimRecord) -> None:
            nonlocal messages
            messages += write_block(log, block, state)

        record = run_world(
            scenario,
            robot,
            controller,
            duration_s=duration_s,
            seed=seed,
            world_config=world_config,
            progress=progress,
            pose_source=pose_source,
            block_sink=sink,
            truth=truth,
        )
        if record.interrupted:
            log.abandon()
    if record.interrupted:
        raise KeyboardInterrupt(f"simulation interrupted; partial log in {out_path}.partial")
    wall = record.wall_s
    xy = record.gt_position_m[:, :2]
    return SimSummary(
        out_path=str(out_path),
        duration_s=duration_s,
        steps=record.steps,
        messages=messages,
        wall_s=wall,
        steps_per_s=record.steps / wall,
        real_time_factor=duration_s / wall,
        tracking_rmse_m=record.tracking_rmse_m,
        distance_m=float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()),
    )


def _empty_arrays() -> dict[str, Any]:
    return {name: np.zeros(0) for name in _ARRAY_FIELDS}


_ARRAY_FIELDS = tuple(
    f.name
    for f in dataclasses.fields(SimRecord)
    if f.type in ("np.ndarray",) or str(f.type) == "np.ndarray"
)


class ClosedLoop:
    """Adapter from `sim.control.controller_step` to the loop's ``step`` call.

    Keeps the controller state and the diagnostics of every step (`diagnostics`). A
    `ControllerConfig` runs through the compiled step (`sim.control_compiled.CompiledStep`,
    the same floats as `controller_step`: tests/sim/test_control_compiled.py); a step the
    kernel refuses (where `controller_step` raises) and any other config run the Python step.
    """

    def __init__(self, config: Any, robot: Robot) -> None:
        from amr_tool.sim import control
        from amr_tool.sim.model import ModelParams

        self._control = control
        self.config = config
        self.rate_hz = float(config.rate_hz)
        self.params = ModelParams.from_robot(robot)
        self.diagnostics: list[Any] = []
        self._compiled: Any = None
        self._state = control.initial_state(config)
        if isinstance(config, control.ControllerConfig):
            from amr_tool.sim.control_compiled import CompiledStep

            try:
                self._compiled = CompiledStep(config, self.params)
            except ValueError:  # no mounts for force feedback: the Python step says why
                self._compiled = None

    @property
    def state(self) -> Any:
        """The `sim.control.ControllerState` after the last step."""
        if self._compiled is not None:
            from amr_tool.sim.control_compiled import state_of

            return state_of(self._compiled.state)
        return self._state

    @state.setter
    def state(self, value: Any) -> None:
        if self._compiled is not None:
            from amr_tool.sim.control_compiled import state_array

            self._compiled.state[:] = state_array(value)
        else:
            self._state = value

    def to_dict(self) -> dict[str, Any]:
        return dict(self.config.to_dict())

    def step(
        self,
        t_s: float,
        pose_xy_yaw: np.ndarray,
        twist_v_w: np.ndarray,
        mount_force_n: np.ndarray,
        ref_row: np.ndarray,
        mount_torque_nm: np.ndarray | None = None,
    ) -> np.ndarray:
        """One step; the mount torques reach the controller only if its config asks for
        them (`ControllerConfig.com_from_mount_torques`)."""
        use_torques = getattr(self.config, "com_from_mount_torques", False)
        compiled = self._compiled
        if (
            compiled is not None
            and mount_force_n is not None
            and (mount_torque_nm is not None or not use_torques)
        ):
            try:
                torques_nm, diag = compiled.step(
                    t_s, pose_xy_yaw, twist_v_w, mount_force_n, ref_row, mount_torque_nm
                )
            except ValueError:
                pass  # the Python step below raises controller_step's own error
            else:
                self.diagnostics.append(self._control.ControllerDiagnostics._make(diag))
                return torques_nm
        torques, state, diag = self._control.controller_step(
            t_s,
            (float(pose_xy_yaw[0]), float(pose_xy_yaw[1]), float(pose_xy_yaw[2])),
            (float(twist_v_w[0]), float(twist_v_w[1])),
            mount_force_n,
            reference_sample(t_s, ref_row),
            self.state,
            self.config,
            self.params,
            mount_torques_nm=mount_torque_nm if use_torques else None,
        )
        self.state = state
        self.diagnostics.append(diag)
        return np.asarray(torques, dtype=np.float64)

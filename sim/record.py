"""What a simulated run yields and what plugs into it, without the world: `SimRecord`, the
log epoch, the `PoseSource` protocol of online estimators and the progress callback.

Pure (numpy only, no pybullet), so the experiments' reports and the estimators can use a run's
record without loading the simulator; `sim/run.py` produces records.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from amr_tool.datasets import frames
from amr_tool.datasets.robot import Robot
from amr_tool.sim.scenarios import Scenario

# Logs start at a fixed epoch (2023-11-14T22:13:20Z), so stamps look like a real ROS bag's.
EPOCH_NS = 1_700_000_000 * 1_000_000_000


@dataclass(frozen=True, slots=True, kw_only=True)
class SimRecord:
    """Everything one run produced, as arrays. Times are seconds from the start (t = 0).

    ctrl_* : at the control instants (n_c,). pose_xy_yaw (n_c, 3) and twist_v_w (n_c, 2) are
        the controller's true inputs; base_* the full 3-D ground truth at those instants;
        mount_force_n / mount_torque_nm (n_c, 6, 3) what the controller saw (noisy);
        torque_nm (n_c, 2) its command [right, left]; ref (n_c, 5) x, y, yaw, v, w.
    enc_* : encoder samples (n_e,), JointState positions/velocities (n_e, 2).
    imu_* : IMU samples (n_i,), (n_i, 3) gyro and accelerometer readings.
    gt_* : ground truth samples (n_g,): swivel angles (n_g, 4), CoM (n_g, 3), contact forces
        and points (n_g, 6, 3) in base_link, base pose.
    diagnostics : the controller's per-step diagnostics by name, (n_c,) each (closed loop).
    """

    robot: Robot
    scenario: Scenario
    controller: dict[str, Any]
    seed: int
    urdf: str
    time_step_s: float
    ctrl_t_s: np.ndarray
    base_position_m: np.ndarray
    base_quat_xyzw: np.ndarray
    base_linear_velocity_mps: np.ndarray
    base_angular_velocity_radps: np.ndarray
    mount_force_n: np.ndarray
    mount_torque_nm: np.ndarray
    torque_nm: np.ndarray
    ref: np.ndarray
    enc_t_s: np.ndarray
    enc_position_rad: np.ndarray
    enc_velocity_radps: np.ndarray
    enc_effort_nm: np.ndarray
    imu_t_s: np.ndarray
    imu_gyro_radps: np.ndarray
    imu_accel_mps2: np.ndarray
    gt_t_s: np.ndarray
    gt_position_m: np.ndarray
    gt_quat_xyzw: np.ndarray
    gt_linear_velocity_mps: np.ndarray
    gt_angular_velocity_radps: np.ndarray
    gt_swivel_rad: np.ndarray
    gt_swivel_velocity_radps: np.ndarray
    gt_drive_position_rad: np.ndarray
    gt_com_m: np.ndarray
    gt_contact_force_n: np.ndarray
    gt_contact_point_m: np.ndarray
    mount_force_true_n: np.ndarray
    steps: int
    wall_s: float
    pose_source: str = "truth"
    diagnostics: dict[str, np.ndarray] = field(default_factory=dict)
    interrupted: bool = False

    @property
    def yaw_rad(self) -> np.ndarray:
        q = self.base_quat_xyzw
        return frames.yaw_from_quat_xyzw(q[:, 0], q[:, 1], q[:, 2], q[:, 3])

    @property
    def tracking_rmse_m(self) -> float:
        """RMS distance between the base_link origin and the reference position."""
        err = self.base_position_m[:, :2] - self.ref[:, :2]
        return float(np.sqrt(np.mean(np.sum(err**2, axis=1))))


Progress = Callable[[float, float], None]  # (simulated seconds so far, total seconds)


class PoseSource(Protocol):
    """An online state estimator the controller can use instead of the true pose and twist.

    The loop feeds it the sensors as they arrive (quantised encoder angles [right, left], the
    gyro's z reading, both exactly as logged) before each control step, then asks it for the
    pose (x_m, y_m, yaw_rad) in odom and the twist (v_mps, omega_radps) of o'.
    """

    name: str

    def encoders(self, t_s: float, position_rad: np.ndarray) -> None: ...

    def gyro(self, t_s: float, rate_z_radps: float) -> None: ...

    def estimate(self, t_s: float) -> tuple[np.ndarray, np.ndarray]: ...

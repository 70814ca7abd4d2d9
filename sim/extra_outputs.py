"""What `simulate` can write besides its default topics, each opt-in (`ExtraOutputs`), and the
models behind them: an IMU mounted rotated, an AHRS-like IMU orientation, and /odom as
ros2_control's diff_drive_controller publishes it. Pure numpy over a record's blocks; the
state a model carries across blocks (the yaw drift, the integrated odometry pose) lives in
`ExtraWriter`, so a run streamed block by block writes what one whole-record write writes.

A default `ExtraOutputs()` changes nothing: a default run's log is what it was before.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from amr_tool.datasets import frames
from amr_tool.datasets.robot import Robot
from amr_tool.sim.record import SimRecord

# diff_drive_controller's example covariance diagonals (x, y, z, roll, pitch, yaw): planar
# motion, the out-of-plane components "not measured" (1e6).
ODOM_POSE_COVARIANCE_DIAGONAL = (0.001, 0.001, 1e6, 1e6, 1e6, 0.01)
ODOM_TWIST_COVARIANCE_DIAGONAL = (0.001, 0.001, 1e6, 1e6, 1e6, 0.01)


@dataclass(frozen=True, slots=True, kw_only=True)
class ExtraOutputs:
    """Opt-in outputs of `simulate` (all off by default).

    imu_mount_rpy_rad : the IMU frame's orientation in base_link, fixed-axis roll, pitch, yaw
        (rad): /imu/data is then in the rotated imu_link axes, and /tf_static states the mount
        (base_link <- imu_link, at the description's IMU position). The noise is drawn in
        base_link axes as in a default run and rotated with the signal, so a rotated run equals
        the default run of the same seed up to the rotation's round-off.
    imu_orientation : /imu/data carries an orientation (AHRS-like: the true roll and pitch
        plus white noise of `ahrs_tilt_std_rad`; the true yaw plus a random-walk drift of
        density `ahrs_yaw_walk_rad_per_sqrts`, from an initial offset of `ahrs_yaw_std_rad`,
        plus white noise of `ahrs_yaw_std_rad`) and every covariance filled (orientation:
        the tilt and yaw variances, the yaw's growing with the walk; rates and accelerations:
        the description's white-noise densities times the rate, diagonal).
    wheel_odom : /odom (nav_msgs/Odometry, odom -> base_link) from the encoders as
        diff_drive_controller computes it (second-order Runge-Kutta pose, twist from the
        last sample interval, the description's nominal wheel radius and half track), with
        its example covariance diagonals.
    """

    imu_mount_rpy_rad: tuple[float, float, float] | None = None
    imu_orientation: bool = False
    ahrs_tilt_std_rad: float = 0.005
    ahrs_yaw_std_rad: float = 0.01
    ahrs_yaw_walk_rad_per_sqrts: float = 0.002
    wheel_odom: bool = False

    def imu_mount_xyzw(self) -> np.ndarray | None:
        """q_base_imu (4,) xyzw, None when the IMU is not rotated."""
        if self.imu_mount_rpy_rad is None:
            return None
        return frames.quat_xyzw_from_rpy(*self.imu_mount_rpy_rad)


NO_EXTRAS = ExtraOutputs()


def rpy_from_quats_xyzw(q: np.ndarray) -> np.ndarray:
    """(N, 3) fixed-axis roll, pitch, yaw of (N, 4) xyzw quaternions (`frames.rpy_from_quat_xyzw`
    vectorised)."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.column_stack([roll, pitch, yaw])


def quats_xyzw_from_rpy(rpy: np.ndarray) -> np.ndarray:
    """(N, 4) xyzw of (N, 3) fixed-axis roll, pitch, yaw (`frames.quat_xyzw_from_rpy`)."""
    cr, sr = np.cos(rpy[:, 0] / 2), np.sin(rpy[:, 0] / 2)
    cp, sp = np.cos(rpy[:, 1] / 2), np.sin(rpy[:, 1] / 2)
    cy, sy = np.cos(rpy[:, 2] / 2), np.sin(rpy[:, 2] / 2)
    return np.column_stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ]
    )


class ExtraWriter:
    """The opt-in outputs' models with their state across blocks; one per log written.

    seed : the run's seed; the AHRS draws come from their own streams of it (the sensors'
    draws are untouched, so the other topics equal a default run's).
    """

    def __init__(self, extras: ExtraOutputs, robot: Robot, seed: int) -> None:
        self.extras = extras
        self.robot = robot
        walk, white = np.random.default_rng([seed, 0x41485253]).spawn(2)
        self._walk_rng, self._white_rng = walk, white
        self._yaw_drift = float(walk.normal(0.0, extras.ahrs_yaw_std_rad))
        self._odom_pose = np.zeros(3)
        self._odom_last: np.ndarray | None = None  # the last encoder angles [right, left]
        self._odom_last_t: float | None = None
        self._last_truth: tuple[float, np.ndarray] | None = None  # (t_s, rpy (3,)) last seen

    def true_rpy_at(self, t_s: np.ndarray, r: SimRecord) -> np.ndarray:
        """The base's true roll, pitch, yaw (N, 3) at times t_s, extrapolated linearly from
        the last two controller ground-truth samples at or before each time (100 Hz; yaw
        unwrapped): causal, so a block reads what the whole record reads (the previous
        block's last sample is kept). The error is the rotation's second-order term over at
        most one control period, below 1e-4 rad in a 1 rad/s^2 turn."""
        rpy = rpy_from_quats_xyzw(r.base_quat_xyzw)
        t_c = r.ctrl_t_s
        if self._last_truth is not None:
            t_c = np.concatenate([[self._last_truth[0]], t_c])
            rpy = np.vstack([self._last_truth[1], rpy])
        rpy[:, 2] = np.unwrap(rpy[:, 2])
        if t_c.shape[0] == 0:
            return np.zeros((t_s.shape[0], 3))
        self._last_truth = (float(t_c[-1]), rpy[-1].copy())
        j = np.clip(np.searchsorted(t_c, t_s, side="right") - 1, 0, t_c.shape[0] - 1)
        i = np.maximum(j - 1, 0)
        span = (t_c[j] - t_c[i])[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            slope = np.where(span > 0, (rpy[j] - rpy[i]) / span, 0.0)
        return np.asarray(rpy[j] + slope * (t_s - t_c[j])[:, None])

    def imu_orientation(self, r: SimRecord) -> dict[str, np.ndarray]:
        """Orientation columns (the sensor frame's in the world, xyzw) and the three
        covariances for the block's IMU samples."""
        e = self.extras
        spec = self.robot.sensors.imu
        n = r.imu_t_s.shape[0]
        dt = 1.0 / spec.rate_hz
        steps = self._walk_rng.normal(0.0, e.ahrs_yaw_walk_rad_per_sqrts * np.sqrt(dt), n)
        # Sums taken in sample order from the carried value: blocks add what one pass adds.
        drift = np.cumsum(np.concatenate([[self._yaw_drift], steps]))[1:]
        if n:
            self._yaw_drift = float(drift[-1])
        white = self._white_rng.normal(0.0, 1.0, (n, 3)) * np.array(
            [e.ahrs_tilt_std_rad, e.ahrs_tilt_std_rad, e.ahrs_yaw_std_rad]
        )
        rpy = self.true_rpy_at(r.imu_t_s, r) + white
        rpy[:, 2] += drift
        q_world_base = quats_xyzw_from_rpy(rpy)
        q_mount = e.imu_mount_xyzw()
        q = q_world_base if q_mount is None else frames.quat_xyzw_multiply(q_world_base, q_mount)
        t_run = r.imu_t_s
        orientation_cov = np.zeros((n, 9))
        orientation_cov[:, 0] = orientation_cov[:, 4] = e.ahrs_tilt_std_rad**2
        orientation_cov[:, 8] = 2 * e.ahrs_yaw_std_rad**2 + e.ahrs_yaw_walk_rad_per_sqrts**2 * t_run
        gyro_var = spec.gyro_noise_density_radps_per_sqrthz**2 * spec.rate_hz
        accel_var = spec.accel_noise_density_mps2_per_sqrthz**2 * spec.rate_hz
        cols = {f"orientation.{a}": q[:, i] for i, a in enumerate("xyzw")}
        cols["orientation_covariance"] = orientation_cov
        cols["angular_velocity_covariance"] = np.tile(np.eye(3).ravel() * gyro_var, (n, 1))
        cols["linear_acceleration_covariance"] = np.tile(np.eye(3).ravel() * accel_var, (n, 1))
        return cols

    def wheel_odom(self, r: SimRecord) -> dict[str, np.ndarray]:
        """/odom columns at the block's encoder samples: pose integrated from the quantised
        wheel angles (RK2, as diff_drive_controller's `integrateRungeKutta2`), the twist from
        the last interval (the first sample's twist is zero)."""
        g = self.robot.geometry
        radius, half_track = g.drive_wheel_radius_m, g.half_track_m
        angles = r.enc_position_rad  # (n, 2) [right, left]
        n = angles.shape[0]
        prev = angles[:1] if self._odom_last is None else self._odom_last[None, :]
        d = np.diff(np.vstack([prev, angles]), axis=0) * radius  # wheel arc lengths
        ds = (d[:, 0] + d[:, 1]) / 2
        dyaw = (d[:, 0] - d[:, 1]) / (2 * half_track)
        x0, y0, yaw0 = self._odom_pose
        # Sums taken in sample order from the carried pose: blocks add what one pass adds.
        yaw_all = np.cumsum(np.concatenate([[yaw0], dyaw]))
        yaw_before, yaw = yaw_all[:-1], yaw_all[1:]
        mid = yaw_before + dyaw / 2
        x = np.cumsum(np.concatenate([[x0], ds * np.cos(mid)]))[1:]
        y = np.cumsum(np.concatenate([[y0], ds * np.sin(mid)]))[1:]
        t_prev = np.concatenate(
            [[r.enc_t_s[0] if self._odom_last_t is None else self._odom_last_t], r.enc_t_s[:-1]]
        )
        dt = r.enc_t_s - t_prev
        with np.errstate(divide="ignore", invalid="ignore"):
            v = np.where(dt > 0, ds / dt, 0.0)
            w = np.where(dt > 0, dyaw / dt, 0.0)
        if n:
            self._odom_pose = np.array([x[-1], y[-1], yaw[-1]])
            self._odom_last = angles[-1].copy()
            self._odom_last_t = float(r.enc_t_s[-1])
        q = frames.quat_xyzw_from_yaw(yaw)
        zeros = np.zeros(n)
        cols = {
            "pose.pose.position.x": x,
            "pose.pose.position.y": y,
            "pose.pose.position.z": zeros,
            "twist.twist.linear.x": v,
            "twist.twist.angular.z": w,
        }
        cols.update({f"pose.pose.orientation.{a}": q[:, i] for i, a in enumerate("xyzw")})
        cols["pose.covariance"] = np.tile(np.diag(ODOM_POSE_COVARIANCE_DIAGONAL).ravel(), (n, 1))
        cols["twist.covariance"] = np.tile(np.diag(ODOM_TWIST_COVARIANCE_DIAGONAL).ravel(), (n, 1))
        return cols

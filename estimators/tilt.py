"""Roll and pitch of base_link from the IMU, and the projection of the wheel motion onto the
horizontal plane (issue 16 item 4). Pure: arrays in, arrays out.

The EKF's state is planar: x, y, yaw in `odom`, v the speed of base_link's horizontal
projection along its heading, omega the yaw rate (d yaw / dt). On a slope the wheels measure
the motion in the floor's plane instead: the speed along body x, v_body, and the rate about
body z, omega_z. With base_link's orientation R = Rz(yaw) Ry(pitch) Rx(roll) (REP 103), body x
in the world is (cos yaw cos pitch, sin yaw cos pitch, -sin pitch), so its horizontal part has
length cos(pitch) along the heading yaw:

    v = v_body cos(pitch)

and, for a robot on a plane (its angular velocity along body z, omega_x = omega_y = 0), the
Euler-rate relation d yaw / dt = (omega_y sin(roll) + omega_z cos(roll)) / cos(pitch) gives

    omega = omega_z cos(roll) / cos(pitch).

`project` applies both factors to the wheel rates' half sum and half difference (and to an
odometry twist and the gyro), so the filter's planar state integrates to the projection of the
3-D path onto the floor plane z = 0. docs/ESTIMATORS.md, "Tilt", has the measurements.

Roll and pitch come from the IMU orientation when the log publishes one, else from the
accelerometer's gravity direction (`from_accelerometer`): at rest or at constant velocity the
specific force is R^T (0, 0, g), so (-sin pitch, sin roll cos pitch, cos roll cos pitch) is its
direction. Samples are used only at low dynamics, low-passed by a first-order filter, and held
in between. Low dynamics is judged by the wheels, not by |f| alone: a horizontal acceleration a
changes |f| by only a^2 / (2 g) (0.06 m/s^2 at 1 m/s^2, which would read as a 6 deg pitch), so
a sample is used when the wheels' own acceleration along the path and their centripetal
acceleration v omega are small (`DISTANCE_WINDOW_S`), all three gyro rates are small, and
|f| is within a tolerance of g.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from scipy.signal import lfilter

from amr_tool.datasets.logdata import TopicData
from amr_tool.datasets.robot import GRAVITY_MPS2


class TiltSource(StrEnum):
    """Where roll and pitch come from (`EkfOptions.tilt`)."""

    AUTO = "auto"  # the orientation when published, else the accelerometer
    ORIENTATION = "orientation"
    ACCELEROMETER = "accelerometer"
    OFF = "off"  # no projection: the floor is taken as level


DISTANCE_WINDOW_S = 0.25  # half window of the wheels' second difference of distance (s)

_ACCEL = tuple(f"linear_acceleration.{a}" for a in "xyz")
_GYRO = tuple(f"angular_velocity.{a}" for a in "xyz")
_QUAT = tuple(f"orientation.{a}" for a in "xyzw")


@dataclass(frozen=True, slots=True, kw_only=True)
class Tilt:
    """Roll and pitch of base_link (rad) at the IMU stamps t_ns (M,) int64.

    source : "orientation" or "accelerometer"; used_fraction : the share of samples that
    entered the estimate (the accelerometer's low-dynamics samples; 1.0 for the orientation).
    """

    t_ns: np.ndarray
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    source: str
    used_fraction: float

    def factors_at(self, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(cos pitch, cos roll / cos pitch) at t_ns (K,): the speed's and the yaw rate's
        projection factors, the angles held before the first and after the last stamp."""
        x = (self.t_ns - self.t_ns[0]).astype(float)
        q = (np.asarray(t_ns) - self.t_ns[0]).astype(float)
        roll = np.interp(q, x, self.roll_rad)
        pitch = np.interp(q, x, self.pitch_rad)
        cp = np.cos(pitch)
        return cp, np.cos(roll) / cp


def published_orientation(imu: TopicData) -> np.ndarray | None:
    """The orientation quaternions (M, 4) xyzw, or None when the topic does not publish one.

    A writer that does not publish an orientation leaves it at the identity or at zero, with
    orientation_covariance[0] = -1 (REP 145); the reader skips the covariances, so a topic
    whose every quaternion is exactly the same counts as not publishing (the placeholder, also
    after `sensor_frames.imu_in_base` has turned it by the IMU's mount; a real orientation
    carries noise), as does one with a non-finite or non-unit quaternion.
    """
    if not all(c in imu.columns for c in _QUAT) or len(imu.stamp_ns) == 0:
        return None
    q = np.column_stack([imu.column(c) for c in _QUAT])
    identity = np.all(q == np.array([0.0, 0.0, 0.0, 1.0]), axis=1)
    zero = np.all(q == 0.0, axis=1)
    if np.all(identity | zero) or np.all(q == q[0]):
        return None
    norm = np.linalg.norm(q, axis=1)
    if not np.all(np.isfinite(norm) & (np.abs(norm - 1.0) < 1e-3)):
        return None
    return q


def roll_pitch_from_quat(q_xyzw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Roll and pitch (rad) of (M, 4) xyzw quaternions, for R = Rz(yaw) Ry(pitch) Rx(roll)."""
    x, y, z, w = q_xyzw.T
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    return roll, pitch


def path_acceleration(
    t_ns: np.ndarray, path_t_ns: np.ndarray, distance_m: np.ndarray, gyro_z_radps: np.ndarray
) -> np.ndarray:
    """|acceleration| (M,) m/s^2 along and across the path at t_ns (M,) from the wheels'
    distance travelled (K,) at path_t_ns (K,): the second central difference over
    +-`DISTANCE_WINDOW_S` (along), and v omega with v the central first difference (across).
    Stamps within the window of the path's ends get inf (not low dynamics)."""
    h = DISTANCE_WINDOW_S
    x = (path_t_ns - path_t_ns[0]).astype(float) * 1e-9
    q = (t_ns - path_t_ns[0]).astype(float) * 1e-9
    s0 = np.interp(q, x, distance_m)
    sp = np.interp(q + h, x, distance_m)
    sm = np.interp(q - h, x, distance_m)
    along = (sp - 2.0 * s0 + sm) / (h * h)
    across = (sp - sm) / (2.0 * h) * gyro_z_radps
    out = np.hypot(along, across)
    out[(q - h < x[0]) | (q + h > x[-1])] = np.inf
    return out


def from_accelerometer(
    t_ns: np.ndarray,
    accel_mps2: np.ndarray,
    gyro_radps: np.ndarray,
    *,
    accel_tolerance_mps2: float,
    gyro_tolerance_radps: float,
    time_constant_s: float,
    path_accel_mps2: np.ndarray | None = None,
    path_tolerance_mps2: float = 0.05,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Roll and pitch (M,) from the specific force (M, 3) m/s^2 and the gyro (M, 3) rad/s in
    base_link, at low dynamics only; returns (roll, pitch, used fraction).

    A sample is used when | |f| - g | <= accel_tolerance_mps2, |gyro| <= gyro_tolerance_radps
    and, when given, the wheels' path acceleration (M,) (`path_acceleration`) is at most
    path_tolerance_mps2.
    The used samples' unit vectors f / |f| are low-passed (first order, time constant
    time_constant_s, causal), the angles taken from the result and held until the next used
    sample; before the first used sample the first estimate holds. With no usable sample the
    floor is taken as level (zeros).
    """
    M = accel_mps2.shape[0]
    norm = np.linalg.norm(accel_mps2, axis=1)
    rate = np.linalg.norm(gyro_radps, axis=1)
    used = (
        np.isfinite(norm)
        & np.isfinite(rate)
        & (np.abs(norm - GRAVITY_MPS2) <= accel_tolerance_mps2)
        & (rate <= gyro_tolerance_radps)
    )
    if path_accel_mps2 is not None:
        used &= path_accel_mps2 <= path_tolerance_mps2
    idx = np.flatnonzero(used)
    if idx.size == 0:
        return np.zeros(M), np.zeros(M), 0.0
    u = accel_mps2[idx] / norm[idx, None]
    dt = float(np.median(np.diff(t_ns))) * 1e-9 if M > 1 else 0.01
    alpha = 1.0 - np.exp(-dt / time_constant_s) if time_constant_s > 0.0 else 1.0
    # y_k = y_{k-1} + alpha (u_k - y_{k-1}), started at the first used sample
    zi = ((1.0 - alpha) * u[0])[None, :]
    lp = lfilter([alpha], [1.0, alpha - 1.0], u, axis=0, zi=zi)[0]
    roll_u = np.arctan2(lp[:, 1], lp[:, 2])
    pitch_u = np.arctan2(-lp[:, 0], np.hypot(lp[:, 1], lp[:, 2]))
    last = np.searchsorted(idx, np.arange(M), side="right") - 1
    last = np.maximum(last, 0)
    return roll_u[last], pitch_u[last], float(idx.size) / M


def tilt_of_imu(
    imu: TopicData | None,
    source: TiltSource,
    *,
    accel_tolerance_mps2: float,
    gyro_tolerance_radps: float,
    time_constant_s: float,
    path_tolerance_mps2: float,
    path: tuple[np.ndarray, np.ndarray] | None = None,
    min_tilt_rad: float = 0.0,
) -> Tilt | None:
    """Roll and pitch of base_link from an IMU topic already in base_link
    (`sensor_frames.imu_in_base`), or None: source off, no IMU, or no orientation and no
    three-axis accelerometer and gyro in the topic.

    path : (stamps (K,) int64 ns, distance travelled (K,) m) of the wheels, for the
    accelerometer's low-dynamics test (`path_acceleration`); None: |f| and the gyro only.
    min_tilt_rad : None as well when roll and pitch stay below this over the whole log (a
    level floor: the projection would change the speed by less than 1 - cos(min_tilt_rad)
    and only add the estimate's noise)."""
    tilt = _tilt_of_imu(
        imu, source, accel_tolerance_mps2, gyro_tolerance_radps, time_constant_s,
        path_tolerance_mps2, path,
    )  # fmt: skip
    if tilt is None or not tilt.roll_rad.size:
        return None
    largest = max(float(np.max(np.abs(tilt.roll_rad))), float(np.max(np.abs(tilt.pitch_rad))))
    return tilt if largest >= min_tilt_rad else None


def _tilt_of_imu(
    imu: TopicData | None,
    source: TiltSource,
    accel_tolerance_mps2: float,
    gyro_tolerance_radps: float,
    time_constant_s: float,
    path_tolerance_mps2: float,
    path: tuple[np.ndarray, np.ndarray] | None,
) -> Tilt | None:
    if imu is None or source == TiltSource.OFF or len(imu.stamp_ns) == 0:
        return None
    t = imu.stamp_ns.astype(np.int64)
    if source in (TiltSource.AUTO, TiltSource.ORIENTATION):
        q = published_orientation(imu)
        if q is not None:
            roll, pitch = roll_pitch_from_quat(q)
            return Tilt(
                t_ns=t, roll_rad=roll, pitch_rad=pitch, source="orientation", used_fraction=1.0
            )
        if source == TiltSource.ORIENTATION:
            return None
    if not all(c in imu.columns for c in (*_ACCEL, *_GYRO)):
        return None
    gyro = np.column_stack([imu.column(c) for c in _GYRO])
    path_accel = None
    if path is not None and len(path[0]) > 1:
        path_accel = path_acceleration(t, path[0], path[1], gyro[:, 2])
    roll, pitch, used = from_accelerometer(
        t,
        np.column_stack([imu.column(c) for c in _ACCEL]),
        gyro,
        accel_tolerance_mps2=accel_tolerance_mps2,
        gyro_tolerance_radps=gyro_tolerance_radps,
        time_constant_s=time_constant_s,
        path_accel_mps2=path_accel,
        path_tolerance_mps2=path_tolerance_mps2,
    )
    return Tilt(t_ns=t, roll_rad=roll, pitch_rad=pitch, source="accelerometer", used_fraction=used)

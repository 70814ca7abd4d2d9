"""The true sensors of a simulated robot, when they differ from its nominal description.

`simulate --true-wheel-radii-m L,R --true-track-m T --imu-delay-ms D --true-gyro-scale K`:
the log keeps the nominal description (what a user's robot file says) and records the truth
in its metadata (`topics.META_TRUTH`), so calibration can be scored.

The physics runs the nominal wheels. The encoders report what wheels of the true radii on the
true track turn for the motion the physics produced: from the nominal wheels' angles thR, thL
(radius r, half track c) the motion is ds = r (thR + thL) / 2 and dpsi = r (thR - thL) / (2 c);
the true wheels turn thR' = (ds + c' dpsi) / rR and thL' = (ds - c' dpsi) / rL (c' = T / 2).
That is exact for the kinematics (what odometry and its calibration see); the dynamics stay
those of the nominal wheels. The IMU's stamps are D late (stamp = sample time + D) and its z
rate is K times the true one. Pure numpy; no pybullet.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

import numpy as np

from amr_tool.errors import UsageError


@dataclass(frozen=True, slots=True, kw_only=True)
class SensorTruth:
    """True left/right radii (m) and track (m) (None: nominal), IMU delay (s), gyro z scale."""

    left_radius_m: float | None = None
    right_radius_m: float | None = None
    track_m: float | None = None
    imu_delay_s: float = 0.0
    gyro_scale: float = 1.0

    def __post_init__(self) -> None:
        for name in ("left_radius_m", "right_radius_m", "track_m"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v > 0):
                raise UsageError(f"The true {name} must be a positive number of metres (got {v}).")
        if not (np.isfinite(self.imu_delay_s) and 0 <= self.imu_delay_s < 1.0):
            raise UsageError(
                f"The IMU delay must be between 0 and 1000 ms (got {self.imu_delay_s * 1e3} ms)."
            )
        if not (np.isfinite(self.gyro_scale) and 0.5 < self.gyro_scale < 2.0):
            raise UsageError(f"The true gyro scale must be within 0.5..2 (got {self.gyro_scale}).")

    @property
    def changes_encoders(self) -> bool:
        return any(v is not None for v in (self.left_radius_m, self.right_radius_m, self.track_m))

    def encoder_angles(
        self, nominal_rad: np.ndarray, radius_m: float, half_track_m: float
    ) -> np.ndarray:
        """The true wheels' angles (n, 2), right then left, from the nominal wheels' (n, 2)."""
        r_r = self.right_radius_m if self.right_radius_m is not None else radius_m
        r_l = self.left_radius_m if self.left_radius_m is not None else radius_m
        c = self.track_m / 2 if self.track_m is not None else half_track_m
        th = np.asarray(nominal_rad, dtype=np.float64)
        ds = radius_m * (th[:, 0] + th[:, 1]) / 2
        dpsi = radius_m * (th[:, 0] - th[:, 1]) / (2 * half_track_m)
        return np.column_stack([(ds + c * dpsi) / r_r, (ds - c * dpsi) / r_l])

    def to_metadata(self, radius_m: float, half_track_m: float) -> dict[str, str]:
        """The metadata record: the truth with the nominal values filled in, as JSON."""
        values = asdict(self)
        values["left_radius_m"] = self.left_radius_m or radius_m
        values["right_radius_m"] = self.right_radius_m or radius_m
        values["track_m"] = self.track_m or 2 * half_track_m
        values["imu_time_offset_s"] = self.imu_delay_s
        return {"json": json.dumps(values, sort_keys=True)}


def parse_radii(text: str) -> tuple[float, float]:
    """'L,R' in metres -> (left, right)."""
    parts = text.split(",")
    try:
        left, right = (float(p) for p in parts)
    except ValueError:
        raise UsageError(
            f"--true-wheel-radii-m takes two radii in metres, left then right, as L,R "
            f"(e.g. 0.08085,0.0825); got '{text}'."
        ) from None
    return left, right

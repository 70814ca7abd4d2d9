"""Reference trajectories for o' as pure functions of time.

Every generator returns a `Trajectory`: `trajectory.evaluate(t_s)` gives a `ReferencePath`
(arrays over the given times) and `trajectory.at(t_s)` one `ReferenceSample`. Poses are of o'
in the world (odom) frame, yaw continuous (unwrapped, rad); twists in base_link (v along x,
omega about z, counter-clockwise positive). Signed radii: positive turns left.

Generators: `circle`, `straight` (smooth cosine speed ramps) and `figure_eight` (lemniscate of
Gerono). Before t = 0 a trajectory is at its start; after `duration_s` it holds its final pose
with zero twist.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields

import numpy as np

from amr_tool.errors import UsageError

Pose = tuple[float, float, float]  # (x_m, y_m, yaw_rad)


@dataclass(frozen=True, slots=True, kw_only=True)
class ReferenceSample:
    """The reference at one time: pose of o' (world) and its body twist and twist rate."""

    t_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    v_mps: float
    omega_radps: float
    v_dot_mps2: float = 0.0
    omega_dot_radps2: float = 0.0


@dataclass(frozen=True, slots=True, kw_only=True)
class ReferencePath:
    """The reference over times `t_s`; every field has shape (N,)."""

    t_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    yaw_rad: np.ndarray
    v_mps: np.ndarray
    omega_radps: np.ndarray
    v_dot_mps2: np.ndarray
    omega_dot_radps2: np.ndarray

    def sample(self, i: int) -> ReferenceSample:
        """Row i as a `ReferenceSample` of plain floats (for the controller's hot path)."""
        return ReferenceSample(**{f.name: float(getattr(self, f.name)[i]) for f in fields(self)})


_Evaluator = Callable[[np.ndarray], tuple[np.ndarray, ...]]


@dataclass(frozen=True, slots=True, kw_only=True)
class Trajectory:
    """A reference trajectory; `fn(t)` returns the seven arrays of `ReferencePath` after t_s."""

    name: str
    duration_s: float
    fn: _Evaluator

    def evaluate(self, t_s: np.ndarray | Sequence[float]) -> ReferencePath:
        t = np.asarray(t_s, dtype=float).reshape(-1)
        inside = np.clip(t, 0.0, self.duration_s)
        x, y, yaw, v, w, v_dot, w_dot = (np.array(a, dtype=float) for a in self.fn(inside))
        after = t > self.duration_s
        for moving in (v, w, v_dot, w_dot):
            moving[after] = 0.0
        before = t < 0.0
        for moving in (v_dot, w_dot):
            moving[before] = 0.0
        v[before] = 0.0
        w[before] = 0.0
        return ReferencePath(
            t_s=t, x_m=x, y_m=y, yaw_rad=yaw, v_mps=v, omega_radps=w, v_dot_mps2=v_dot,
            omega_dot_radps2=w_dot,
        )  # fmt: skip

    def at(self, t_s: float) -> ReferenceSample:
        return self.evaluate([t_s]).sample(0)


# --- speed profiles along a path ----------------------------------------------------------


def _ramp(t: np.ndarray, speed: float, ramp_s: float) -> tuple[np.ndarray, ...]:
    """(s, v, v_dot) for a cosine ramp from rest to `speed` over `ramp_s`, then constant."""
    if ramp_s <= 0:
        return speed * t, np.full_like(t, speed), np.zeros_like(t)
    ph = np.pi * np.minimum(t, ramp_s) / ramp_s
    s_ramp = speed / 2 * (np.minimum(t, ramp_s) - ramp_s / np.pi * np.sin(ph))
    s = s_ramp + speed * np.maximum(t - ramp_s, 0.0)
    v = np.where(t < ramp_s, speed * (1 - np.cos(ph)) / 2, speed)
    v_dot = np.where(t < ramp_s, speed * np.pi / (2 * ramp_s) * np.sin(ph), 0.0)
    return s, v, v_dot


def _check_start(start: Pose) -> tuple[float, float, float]:
    if len(start) != 3:
        raise UsageError(f"a trajectory start is (x_m, y_m, yaw_rad); got {start!r}")
    return float(start[0]), float(start[1]), float(start[2])


def circle(
    *,
    radius_m: float | None = None,
    speed_mps: float | None = None,
    omega_radps: float | None = None,
    start: Pose = (0.0, 0.0, 0.0),
    ramp_s: float = 0.0,
    duration_s: float = float("inf"),
) -> Trajectory:
    """A circle from `start`, given exactly two of radius, speed and yaw rate (v = omega R).

    radius_m is signed (positive: counter-clockwise). The thesis's section 5.2 states
    R = 5 m, v = 2 m/s and omega = 1 rad/s, which cannot all hold; pick two, for example
    `circle(radius_m=5, speed_mps=2)` (omega = 0.4 rad/s) or `circle(speed_mps=2,
    omega_radps=1)` (R = 2 m). `ramp_s` > 0 starts from rest with a cosine speed ramp.
    """
    given = sum(v is not None for v in (radius_m, speed_mps, omega_radps))
    if given != 2:
        raise UsageError(
            "circle() needs exactly two of radius_m, speed_mps and omega_radps "
            f"(got radius_m={radius_m}, speed_mps={speed_mps}, omega_radps={omega_radps})"
        )
    if radius_m is None:
        assert speed_mps is not None and omega_radps is not None
        if omega_radps == 0:
            raise UsageError("circle(): omega_radps = 0 is a straight line; use straight()")
        radius_m = speed_mps / omega_radps
    elif speed_mps is None:
        assert omega_radps is not None
        speed_mps = omega_radps * radius_m
    if radius_m == 0 or not np.isfinite(radius_m):
        raise UsageError(f"circle(): radius_m must be finite and non-zero (got {radius_m})")
    x0, y0, yaw0 = _check_start(start)
    radius, speed, curvature = float(radius_m), float(speed_mps), 1.0 / float(radius_m)
    sign = np.sign(radius)
    r_abs = abs(radius)
    cx = x0 - sign * r_abs * np.sin(yaw0)
    cy = y0 + sign * r_abs * np.cos(yaw0)

    def fn(t: np.ndarray) -> tuple[np.ndarray, ...]:
        s, v, v_dot = _ramp(t, speed, ramp_s)
        yaw = yaw0 + s * curvature
        x = cx + sign * r_abs * np.sin(yaw)
        y = cy - sign * r_abs * np.cos(yaw)
        return x, y, yaw, v, v * curvature, v_dot, v_dot * curvature

    return Trajectory(name="circle", duration_s=duration_s, fn=fn)


def straight(
    *,
    speed_mps: float,
    start: Pose = (0.0, 0.0, 0.0),
    ramp_s: float = 0.0,
    duration_s: float = float("inf"),
) -> Trajectory:
    """A straight line along the start heading at `speed_mps` (cosine ramp over `ramp_s`)."""
    x0, y0, yaw0 = _check_start(start)
    c, s_ = np.cos(yaw0), np.sin(yaw0)

    def fn(t: np.ndarray) -> tuple[np.ndarray, ...]:
        s, v, v_dot = _ramp(t, float(speed_mps), ramp_s)
        zero = np.zeros_like(t)
        return x0 + c * s, y0 + s_ * s, np.full_like(t, yaw0), v, zero, v_dot, zero

    return Trajectory(name="straight", duration_s=duration_s, fn=fn)


def figure_eight(
    *,
    size_m: float,
    period_s: float,
    start: Pose = (0.0, 0.0, 0.0),
    duration_s: float = float("inf"),
) -> Trajectory:
    """A lemniscate of Gerono, p(u) = A (sin u, sin u cos u), u = 2 pi t / period.

    `size_m` = A is half the length of the eight (its width is A); the eight is rotated and
    translated so that it starts at `start`, tangent to the start heading. Peak speed
    A 2 pi / period * sqrt(2) at the crossing; the speed never reaches zero.
    """
    if size_m <= 0 or period_s <= 0:
        raise UsageError(
            f"figure_eight(): size_m and period_s must be positive ({size_m}, {period_s})"
        )
    x0, y0, yaw0 = _check_start(start)
    amp, rate = float(size_m), 2 * np.pi / float(period_s)
    turn = yaw0 - np.pi / 4  # p'(0) points at 45 degrees
    cr, sr = np.cos(turn), np.sin(turn)

    def fn(t: np.ndarray) -> tuple[np.ndarray, ...]:
        u = rate * t
        px, py = amp * np.sin(u), amp * np.sin(2 * u) / 2
        dx, dy = amp * rate * np.cos(u), amp * rate * np.cos(2 * u)
        ddx, ddy = -amp * rate**2 * np.sin(u), -2 * amp * rate**2 * np.sin(2 * u)
        dddx, dddy = -amp * rate**3 * np.cos(u), -4 * amp * rate**3 * np.cos(2 * u)
        sq = dx * dx + dy * dy
        v = np.sqrt(sq)
        cross = dx * ddy - dy * ddx
        w = cross / sq
        v_dot = (dx * ddx + dy * ddy) / v
        w_dot = (dx * dddy - dy * dddx) / sq - 2 * cross * (dx * ddx + dy * ddy) / sq**2
        # heading within [-5 pi / 4, pi / 4] over a period: measure it from -pi/2 so the
        # atan2 branch cut (at -pi/2 +- pi) is never crossed
        heading = -np.pi / 2 + np.arctan2(dx, -dy)
        x = x0 + cr * px - sr * py
        y = y0 + sr * px + cr * py
        return x, y, heading + turn, v, w, v_dot, w_dot

    return Trajectory(name="figure_eight", duration_s=duration_s, fn=fn)

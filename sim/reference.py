"""Reference trajectories for o' as pure functions of time.

Every generator returns a `Trajectory`: `trajectory.evaluate(t_s)` gives a `ReferencePath`
(arrays over the given times) and `trajectory.at(t_s)` one `ReferenceSample`. Poses are of o'
in the world (odom) frame, yaw continuous (unwrapped, rad); twists in base_link (v along x,
omega about z, counter-clockwise positive). Signed radii: positive turns left.

Generators: `circle`, `straight`, `stop_and_go` (smooth cosine speed ramps), `figure_eight`
(lemniscate of Gerono), `from_twist_profile` and `from_waypoints` (piecewise-constant twists,
integrated exactly as circular arcs). Before t = 0 a trajectory is at its start; after
`duration_s` it holds its final pose with zero twist.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields

import numpy as np
import pandas as pd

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

    def __len__(self) -> int:
        return len(self.t_s)

    def sample(self, i: int) -> ReferenceSample:
        """Row i as a `ReferenceSample` of plain floats (for the controller's hot path)."""
        return ReferenceSample(**{f.name: float(getattr(self, f.name)[i]) for f in fields(self)})

    def to_pandas(self) -> pd.DataFrame:
        return pd.DataFrame({f.name: getattr(self, f.name) for f in fields(self)})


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

    def grid(self, rate_hz: float, duration_s: float | None = None) -> ReferencePath:
        """Evaluate at k / rate_hz for k = 0 .. duration * rate (inclusive)."""
        duration = self.duration_s if duration_s is None else duration_s
        if not np.isfinite(duration):
            raise UsageError(f"trajectory '{self.name}' is endless: pass duration_s to grid()")
        n = round(duration * rate_hz)
        return self.evaluate(np.arange(n + 1) / rate_hz)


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


def stop_and_go(
    *,
    speed_mps: float,
    go_s: float,
    stop_s: float,
    cycles: int,
    ramp_s: float = 0.5,
    start: Pose = (0.0, 0.0, 0.0),
) -> Trajectory:
    """Straight-line stop and go: `cycles` times (go_s moving, stop_s standing).

    Each go phase ramps up over `ramp_s`, cruises, and ramps down over `ramp_s` (cosine
    ramps, so the speed is C1); distance per cycle = speed (go_s - ramp_s).
    """
    if not (0 < 2 * ramp_s <= go_s) or stop_s < 0 or cycles < 1:
        raise UsageError(
            f"stop_and_go(): need 0 < 2 ramp_s <= go_s, stop_s >= 0, cycles >= 1 "
            f"(got ramp_s={ramp_s}, go_s={go_s}, stop_s={stop_s}, cycles={cycles})"
        )
    x0, y0, yaw0 = _check_start(start)
    c, s_ = np.cos(yaw0), np.sin(yaw0)
    v0 = float(speed_mps)
    period = go_s + stop_s
    per_cycle = v0 * (go_s - ramp_s)

    def fn(t: np.ndarray) -> tuple[np.ndarray, ...]:
        k = np.minimum(np.floor(t / period), cycles - 1)
        tc = t - k * period
        s_up, v_up, a_up = _ramp(np.minimum(tc, go_s - ramp_s), v0, ramp_s)
        td = np.clip(tc - (go_s - ramp_s), 0.0, ramp_s)  # time into the ramp down
        ph = np.pi * td / ramp_s
        s_down = v0 / 2 * (td + ramp_s / np.pi * np.sin(ph))
        down = tc > go_s - ramp_s
        v = np.where(down, v0 * (1 + np.cos(ph)) / 2, v_up)
        v = np.where(tc >= go_s, 0.0, v)
        v_dot = np.where(down, -v0 * np.pi / (2 * ramp_s) * np.sin(ph), a_up)
        v_dot = np.where(tc >= go_s, 0.0, v_dot)
        s = k * per_cycle + s_up + s_down
        zero = np.zeros_like(t)
        return x0 + c * s, y0 + s_ * s, np.full_like(t, yaw0), v, zero, v_dot, zero

    return Trajectory(name="stop_and_go", duration_s=cycles * period, fn=fn)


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


# --- piecewise-constant twists ------------------------------------------------------------


def _arc(
    x: np.ndarray, y: np.ndarray, yaw: np.ndarray, v: np.ndarray, w: np.ndarray, dt: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact pose after holding (v, w) for dt: a circular arc (a line when w = 0)."""
    half = w * dt / 2
    # chord length v dt sinc(half); np.sinc is sin(pi x) / (pi x)
    chord = v * dt * np.sinc(half / np.pi)
    mid = yaw + half
    return x + chord * np.cos(mid), y + chord * np.sin(mid), yaw + 2 * half


def _piecewise(
    name: str, durations: np.ndarray, v: np.ndarray, w: np.ndarray, start: Pose
) -> Trajectory:
    """Twist (v[k], w[k]) held for durations[k], from `start`, integrated exactly."""
    x0, y0, yaw0 = _check_start(start)
    n = len(durations)
    t0 = np.concatenate([[0.0], np.cumsum(durations)])
    px, py, pyaw = np.empty(n + 1), np.empty(n + 1), np.empty(n + 1)
    px[0], py[0], pyaw[0] = x0, y0, yaw0
    # segment start poses: a sequential scan (one arc per segment, not per query time)
    for k in range(n):
        a, b, c = _arc(
            px[k : k + 1], py[k : k + 1], pyaw[k : k + 1], v[k : k + 1], w[k : k + 1],
            durations[k : k + 1],
        )  # fmt: skip
        px[k + 1], py[k + 1], pyaw[k + 1] = a[0], b[0], c[0]

    def fn(t: np.ndarray) -> tuple[np.ndarray, ...]:
        k = np.clip(np.searchsorted(t0, t, side="right") - 1, 0, n - 1)
        x, y, yaw = _arc(px[k], py[k], pyaw[k], v[k], w[k], t - t0[k])
        zero = np.zeros_like(t)
        return x, y, yaw, v[k], w[k], zero, zero

    return Trajectory(name=name, duration_s=float(t0[-1]), fn=fn)


def from_twist_profile(
    t_s: np.ndarray, v_mps: np.ndarray, omega_radps: np.ndarray, start: Pose = (0.0, 0.0, 0.0)
) -> Trajectory:
    """The trajectory of a sampled twist profile, each sample held until the next (ZOH).

    t_s : (N,) increasing times, the first is the trajectory's t = 0; v_mps, omega_radps :
    (N,). Integrated exactly (circular arcs); twist rates are zero inside the holds. The
    trajectory ends at t_s[-1] - t_s[0] (the last sample only marks the end).
    """
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(v_mps, dtype=float)
    w = np.asarray(omega_radps, dtype=float)
    if t.ndim != 1 or len(t) < 2 or v.shape != t.shape or w.shape != t.shape:
        raise UsageError("from_twist_profile(): t_s, v_mps, omega_radps must be (N,), N >= 2")
    if np.any(np.diff(t) <= 0):
        raise UsageError("from_twist_profile(): t_s must be strictly increasing")
    return _piecewise("twist_profile", np.diff(t), v[:-1], w[:-1], start)


def from_waypoints(
    waypoints_xy_m: np.ndarray | Sequence[Sequence[float]],
    *,
    speed_mps: float,
    turn_rate_radps: float,
    start_yaw_rad: float | None = None,
) -> Trajectory:
    """Drive straight between waypoints at `speed_mps`, turning in place at the corners.

    waypoints_xy_m : (N, 2), N >= 2, the first is the start. The robot starts facing the
    first leg unless `start_yaw_rad` is given, in which case it first turns in place. Turns
    take the shorter way at `turn_rate_radps`.
    """
    pts = np.asarray(waypoints_xy_m, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
        raise UsageError("from_waypoints(): waypoints_xy_m must be (N, 2) with N >= 2")
    if speed_mps <= 0 or turn_rate_radps <= 0:
        raise UsageError("from_waypoints(): speed_mps and turn_rate_radps must be positive")
    legs = np.diff(pts, axis=0)
    lengths = np.hypot(legs[:, 0], legs[:, 1])
    if np.any(lengths == 0):
        raise UsageError("from_waypoints(): consecutive waypoints must differ")
    headings = np.arctan2(legs[:, 1], legs[:, 0])
    yaw = headings[0] if start_yaw_rad is None else float(start_yaw_rad)
    durations, vs, ws = [], [], []
    for heading, length in zip(headings, lengths, strict=True):
        turn = (heading - yaw + np.pi) % (2 * np.pi) - np.pi
        if turn != 0:
            durations.append(abs(turn) / turn_rate_radps)
            vs.append(0.0)
            ws.append(np.sign(turn) * turn_rate_radps)
        yaw += turn
        durations.append(length / speed_mps)
        vs.append(speed_mps)
        ws.append(0.0)
    yaw0 = float(headings[0]) if start_yaw_rad is None else float(start_yaw_rad)
    start = (float(pts[0, 0]), float(pts[0, 1]), yaw0)
    return _piecewise("waypoints", np.array(durations), np.array(vs), np.array(ws), start)

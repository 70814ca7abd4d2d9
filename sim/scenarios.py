"""Named, documented reference scenarios, JSON-able so a log can be re-simulated.

A `Scenario` is a piecewise body-twist profile: segments of (duration_s, speed_mps,
yaw_rate_radps), joined by smooth ramps of `ramp_s`. Closed-loop scenarios hand the profile to
the controller as a reference (pose integrated from the twist); open-loop ones turn it straight
into drive-wheel speeds, ``right = (v + c w) / r``, ``left = (v - c w) / r`` (c: half track),
which a wheel-speed servo follows without pose feedback (thesis section 3.3.3).

Known scenarios (`SCENARIOS`):

circle
    1 m radius at 0.5 m/s, counter-clockwise, after a 2 s straight run-in.
thesis_circle
    Section 5.2 prints "5 m radius, 2 m/s, 1 rad/s", which is inconsistent (2 / 1 = 2 m).
    We keep the radius and the heading speed the text leads with: 5 m at 2 m/s, so 0.4 rad/s.
    (2 m/s at 1 rad/s needs 2 m/s^2 of centripetal grip and a 2 m radius that no figure shows.)
figure_eight
    Two 1 m circles in opposite senses at 0.5 m/s, joined at a crossing point.
straight
    0.5 m/s straight ahead.
stop_and_go
    1 m/s straight for 3 s, stop 3 s, repeated: static windows for centre-of-mass estimation.
reverse
    Forward at 0.4 m/s, stop, backward at 0.4 m/s: the trailing casters flip by about 180 deg.
caster_turn_s0, caster_turn_s344
    Open loop. Straight run-in (casters neutral), then a turn at 0.5 rad/s about an ICR at
    s = 0 (on the spot) or s = 344 mm (about the stopped left drive wheel).
caster_straight_after_s0, caster_straight_after_s344
    Open loop. The same turns held until the casters settle, then straight at 0.2 m/s: the
    casters return to neutral as tan(psi/2) = tan(psi0/2) exp(-s/e).

Custom: `from_twist_csv` (columns t_s, speed_mps, yaw_rate_radps: piecewise-constant twist
from each t_s on) and `from_waypoints_csv` (columns x_m, y_m: straight legs at a given speed,
turning on the spot at each waypoint).
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from amr_tool.errors import UsageError


@dataclass(frozen=True, slots=True, kw_only=True)
class Segment:
    """Hold this body twist for duration_s (after a ramp from the previous one)."""

    duration_s: float
    speed_mps: float
    yaw_rate_radps: float


@dataclass(frozen=True, slots=True, kw_only=True)
class FloorPatch:
    """A low-friction floor rectangle in the map (m): a wheel whose centre is over it has the
    Coulomb coefficient `friction` (the floor's elsewhere is the description's)."""

    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float
    friction: float

    def __post_init__(self) -> None:
        if not (self.x_min_m < self.x_max_m and self.y_min_m < self.y_max_m):
            raise UsageError(f"Floor patch {self}: give x_min < x_max and y_min < y_max.")
        if not self.friction > 0:
            raise UsageError(f"Floor patch {self}: the friction must be positive.")

    def row(self) -> tuple[float, float, float, float, float]:
        return (self.x_min_m, self.x_max_m, self.y_min_m, self.y_max_m, self.friction)

    def contains(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """True where points (any shape) lie over the patch, edges included."""
        x, y = np.asarray(x_m), np.asarray(y_m)
        return np.asarray(
            (x >= self.x_min_m) & (x <= self.x_max_m) & (y >= self.y_min_m) & (y <= self.y_max_m)
        )


@dataclass(frozen=True, slots=True, kw_only=True)
class Scenario:
    """A named twist profile.

    open_loop : True drives the wheels at the profile's speeds with no pose feedback.
    ramp_s : length of the smooth (cosine) transition between consecutive segments.
    segments : the profile; after the last one the last twist is held.
    """

    name: str
    description: str
    segments: tuple[Segment, ...]
    open_loop: bool = False
    ramp_s: float = 0.5
    start_pose_xy_yaw: tuple[float, float, float] = (0.0, 0.0, 0.0)
    params: dict[str, float] = field(default_factory=dict, compare=False)
    floor_patches: tuple[FloorPatch, ...] = ()
    floor_pitch_rad: float = 0.0  # a ramp: the floor rises towards the map's +x

    def __post_init__(self) -> None:
        if not self.segments:
            raise UsageError(f"Scenario {self.name!r} has no segments; give it at least one.")

    def patch_rows(self) -> tuple[tuple[float, float, float, float, float], ...]:
        """The floor patches as `WorldConfig.floor_patches` rows."""
        return tuple(p.row() for p in self.floor_patches)

    @property
    def duration_s(self) -> float:
        """Natural length: the sum of the segment durations."""
        return float(sum(s.duration_s for s in self.segments))

    def twist(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Reference body twist at times t_s (n,): (speed_mps, yaw_rate_radps), each (n,).

        Starts from rest; each segment's start blends from the previous twist over ramp_s with
        a raised cosine, so the acceleration is bounded.
        """
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        v = np.zeros_like(t)
        w = np.zeros_like(t)
        start = 0.0
        prev_v = prev_w = 0.0
        for seg in self.segments:
            ramp = min(self.ramp_s, seg.duration_s) if self.ramp_s > 0 else 0.0
            if ramp > 0:
                blend = np.clip((t - start) / ramp, 0.0, 1.0)
                blend = 0.5 - 0.5 * np.cos(np.pi * blend)
            else:
                blend = (t >= start).astype(np.float64)
            active = t >= start
            v = np.where(active, prev_v + (seg.speed_mps - prev_v) * blend, v)
            w = np.where(active, prev_w + (seg.yaw_rate_radps - prev_w) * blend, w)
            prev_v, prev_w = seg.speed_mps, seg.yaw_rate_radps
            start += seg.duration_s
        return v, w

    def reference(self, t_s: np.ndarray) -> dict[str, np.ndarray]:
        """Reference pose and twist on the time grid t_s (n,), uniformly spaced from 0.

        The pose is the unicycle integral of `twist` (trapezoidal in yaw, midpoint-heading in
        position; with a 1 ms grid the error is far below a millimetre per minute).
        Returns x_m, y_m, yaw_rad, speed_mps, yaw_rate_radps, each (n,), in the odom frame.
        """
        t = np.asarray(t_s, dtype=np.float64)
        v, w = self.twist(t)
        dt = np.diff(t, prepend=t[0])
        x0, y0, yaw0 = self.start_pose_xy_yaw
        yaw = yaw0 + np.cumsum(0.5 * (w + np.roll(w, 1)) * dt * (np.arange(t.size) > 0))
        yaw_mid = 0.5 * (yaw + np.roll(yaw, 1))
        yaw_mid[0] = yaw[0]
        v_mid = 0.5 * (v + np.roll(v, 1))
        v_mid[0] = v[0]
        x = x0 + np.cumsum(v_mid * np.cos(yaw_mid) * dt)
        y = y0 + np.cumsum(v_mid * np.sin(yaw_mid) * dt)
        return {"x_m": x, "y_m": y, "yaw_rad": yaw, "speed_mps": v, "yaw_rate_radps": w}

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "description": self.description,
            "open_loop": self.open_loop,
            "ramp_s": self.ramp_s,
            "start_pose_xy_yaw": list(self.start_pose_xy_yaw),
            "params": dict(self.params),
            "segments": [[s.duration_s, s.speed_mps, s.yaw_rate_radps] for s in self.segments],
            # only when there are some: the scenarios without keep their logged JSON
            **({"floor_patches": [list(p.row()) for p in self.floor_patches]}
               if self.floor_patches else {}),
            **({"floor_pitch_rad": self.floor_pitch_rad} if self.floor_pitch_rad else {}),
        }  # fmt: skip

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Scenario:
        known = {
            "name", "description", "open_loop", "ramp_s", "start_pose_xy_yaw", "params",
            "floor_patches", "floor_pitch_rad",
        }  # fmt: skip
        unknown = sorted(set(data) - known - {"segments"})
        if unknown:
            raise UsageError(
                f"Scenario dictionary has unknown keys {unknown}; known: {sorted(known)} and "
                "'segments'. It was probably written by a newer amr-tool."
            )
        return cls(
            name=str(data["name"]),
            description=str(data.get("description", "")),
            open_loop=bool(data.get("open_loop", False)),
            ramp_s=float(data.get("ramp_s", 0.5)),
            start_pose_xy_yaw=tuple(float(v) for v in data.get("start_pose_xy_yaw", (0, 0, 0))),  # type: ignore[arg-type]
            params={str(k): float(v) for k, v in data.get("params", {}).items()},
            segments=tuple(
                Segment(duration_s=float(d), speed_mps=float(v), yaw_rate_radps=float(w))
                for d, v, w in data["segments"]
            ),
            floor_patches=tuple(
                FloorPatch(
                    x_min_m=float(a), x_max_m=float(b), y_min_m=float(c), y_max_m=float(d),
                    friction=float(mu),
                )
                for a, b, c, d, mu in data.get("floor_patches", ())
            ),
            floor_pitch_rad=float(data.get("floor_pitch_rad", 0.0)),
        )  # fmt: skip

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)


def _seg(duration_s: float, speed_mps: float, yaw_rate_radps: float) -> Segment:
    return Segment(duration_s=duration_s, speed_mps=speed_mps, yaw_rate_radps=yaw_rate_radps)


def circle(radius_m: float = 1.0, speed_mps: float = 0.5, laps: float = 2.0) -> Scenario:
    """Counter-clockwise circle after a 2 s straight run-in."""
    w = speed_mps / radius_m
    lap_s = 2 * np.pi / w
    return Scenario(
        name="circle",
        description=f"circle of {radius_m} m radius at {speed_mps} m/s",
        segments=(_seg(2.0, speed_mps, 0.0), _seg(laps * lap_s, speed_mps, w)),
        params={"radius_m": radius_m, "speed_mps": speed_mps, "laps": laps},
    )


def thesis_circle() -> Scenario:
    """Section 5.2 made consistent: 5 m radius at 2 m/s (0.4 rad/s); see the module notes."""
    s = circle(radius_m=5.0, speed_mps=2.0, laps=1.0)
    return Scenario(
        name="thesis_circle",
        description="thesis section 5.2 circle: 5 m radius at 2 m/s (0.4 rad/s)",
        # A 4 s run-in with 3 s ramps: the peak acceleration pi v / (2 ramp) = 1.05 m/s^2 stays
        # within the drive wheels' grip (mu 0.4 on the about 340 N they carry: 1.7 m/s^2).
        segments=(_seg(4.0, 2.0, 0.0), s.segments[1]),
        ramp_s=4.0,
        params=s.params,
    )


def figure_eight(radius_m: float = 1.0, speed_mps: float = 0.5) -> Scenario:
    w = speed_mps / radius_m
    lap_s = 2 * np.pi / w
    return Scenario(
        name="figure_eight",
        description=f"figure eight of two {radius_m} m circles at {speed_mps} m/s",
        segments=(_seg(2.0, speed_mps, 0.0), _seg(lap_s, speed_mps, w), _seg(lap_s, speed_mps, -w)),
        # 1.5 s ramps: the reversal from +w to -w peaks at 1.05 rad/s^2 of yaw acceleration.
        # The default 0.5 s would ask for 3.1 rad/s^2, more than the loaded robot's wheels can
        # give without spinning up to their speed limit.
        ramp_s=1.5,
        params={"radius_m": radius_m, "speed_mps": speed_mps},
    )


def straight(speed_mps: float = 0.5, duration_s: float = 20.0) -> Scenario:
    return Scenario(
        name="straight",
        description=f"straight ahead at {speed_mps} m/s",
        segments=(_seg(duration_s, speed_mps, 0.0),),
        params={"speed_mps": speed_mps},
    )


def stop_and_go(speed_mps: float = 1.0, go_s: float = 3.0, stop_s: float = 3.0) -> Scenario:
    segs = tuple(
        seg for _ in range(4) for seg in (_seg(go_s, speed_mps, 0.0), _seg(stop_s, 0.0, 0.0))
    )
    return Scenario(
        name="stop_and_go",
        description=f"{go_s} s at {speed_mps} m/s then {stop_s} s standing, four times",
        segments=segs,
        # 1.5 s ramps: a peak acceleration of pi v / (2 ramp) = 1.05 m/s^2 at 1 m/s, within the
        # drive wheels' grip (about 1.6 m/s^2 unloaded). The default 0.5 s would ask for
        # 3.1 m/s^2, and the wheels would spin at the torque limit.
        ramp_s=1.5,
        params={"speed_mps": speed_mps, "go_s": go_s, "stop_s": stop_s},
    )


def slip_patches(friction: float = 0.05) -> Scenario:
    """Straight at 0.3 m/s, then up to 1 m/s over a low-friction patch, then back to 0.3 m/s
    past it: the drive wheels spin on the patch (the thesis's future work, section 7.2)."""
    return Scenario(
        name="slip_patches",
        description=(
            f"0.3 m/s, accelerating to 1 m/s over a floor patch of friction {friction} "
            "(x 0.4 to 1.2 m), then 0.3 m/s"
        ),
        segments=(_seg(2.0, 0.3, 0.0), _seg(3.0, 1.0, 0.0), _seg(3.0, 0.3, 0.0)),
        # a 1 s ramp: a peak acceleration of 1.1 m/s^2, within the drive wheels' grip off the
        # patch (about 1.6 m/s^2) and far past it on the patch (about 0.25 m/s^2 at mu 0.05)
        ramp_s=1.0,
        params={"friction": friction},
        floor_patches=(
            FloorPatch(x_min_m=0.4, x_max_m=1.2, y_min_m=-1.0, y_max_m=1.0, friction=friction),
        ),
    )


def ramp(pitch_deg: float = 10.0, speed_mps: float = 0.2) -> Scenario:
    """Straight up a floor tilted by `pitch_deg` (rising towards +x) at `speed_mps`."""
    return Scenario(
        name="ramp",
        description=f"straight up a {pitch_deg} deg ramp at {speed_mps} m/s",
        segments=(_seg(10.0, speed_mps, 0.0),),
        # 4 s: a peak acceleration of 0.08 m/s^2. On 10 deg the thesis robot's drive wheels
        # push at most 134 N (their torque limit), m g sin(10 deg) = 118 N of it holds it up;
        # at 0.3 m/s with a 3 s ramp the controller saturated, yawed and the robot slid
        # sideways down the slope (half its weight is on the casters, which roll any way).
        ramp_s=4.0,
        params={"pitch_deg": pitch_deg, "speed_mps": speed_mps},
        floor_pitch_rad=float(np.radians(pitch_deg)),
    )


def reverse(speed_mps: float = 0.4) -> Scenario:
    return Scenario(
        name="reverse",
        description=f"forward, stop, then backward at {speed_mps} m/s (caster flip)",
        segments=(_seg(4.0, speed_mps, 0.0), _seg(1.5, 0.0, 0.0), _seg(6.0, -speed_mps, 0.0)),
        params={"speed_mps": speed_mps},
    )


# The thesis's four caster cases of section 3.3.3 (Fig. 3.5): name, ICR distance left of o'
# (m), and whether the turn comes first (scenario 2: turn to steady state, then straight).
CASTER_CASES: tuple[tuple[str, float, bool], ...] = (
    ("1a_turn_s0", 0.0, False),
    ("1b_turn_s344", 0.344, False),
    ("2c_straight_after_s0", 0.0, True),
    ("2d_straight_after_s344", 0.344, True),
)


def caster_turn(icr_m: float, *, straight_after: bool, yaw_rate_radps: float = 0.5) -> Scenario:
    """Thesis section 3.3.3, open loop: run in straight, turn about an ICR at icr_m to the left.

    icr_m : distance of the ICR from o' along +y (0: on the spot; the half track: about the
        left drive wheel). straight_after: after the casters settle, drive straight 0.2 m/s.
    """
    mm = round(icr_m * 1000)
    segs = [
        _seg(1.5, 0.2, 0.0),
        _seg(0.5, 0.0, 0.0),
        _seg(4.0, yaw_rate_radps * icr_m, yaw_rate_radps),
    ]
    if straight_after:
        segs += [_seg(0.5, 0.0, 0.0), _seg(3.0, 0.2, 0.0)]
    kind = "straight_after" if straight_after else "turn"
    return Scenario(
        name=f"caster_{kind}_s{mm}",
        description=(
            f"open loop: turn at {yaw_rate_radps} rad/s about an ICR {mm} mm left of o'"
            + (", then straight at 0.2 m/s" if straight_after else "")
        ),
        segments=tuple(segs),
        open_loop=True,
        ramp_s=0.3,
        params={"icr_m": icr_m, "yaw_rate_radps": yaw_rate_radps},
    )


def from_twist_csv(path: str | Path) -> Scenario:
    """Piecewise-constant twist: rows (t_s, speed_mps, yaw_rate_radps), t_s increasing from 0."""
    rows = _read_csv(path, ("t_s", "speed_mps", "yaw_rate_radps"))
    t = rows[:, 0]
    if t[0] != 0 or np.any(np.diff(t) <= 0):
        raise UsageError(
            f"Twist CSV {path}: column t_s must start at 0 and increase strictly; fix the rows."
        )
    durations = np.append(np.diff(t), 1.0)
    return Scenario(
        name="from_twist_csv",
        description=f"twist profile from {Path(path).name}",
        segments=tuple(
            _seg(float(d), float(v), float(w)) for d, (_, v, w) in zip(durations, rows, strict=True)
        ),
        ramp_s=0.2,
    )


def from_waypoints_csv(
    path: str | Path, speed_mps: float = 0.5, yaw_rate_radps: float = 0.5
) -> Scenario:
    """Straight legs between waypoints (x_m, y_m), turning on the spot at each; starts at the
    first waypoint facing the second."""
    pts = _read_csv(path, ("x_m", "y_m"))
    if len(pts) < 2:
        raise UsageError(f"Waypoint CSV {path} needs at least two rows of x_m, y_m.")
    legs = np.diff(pts, axis=0)
    headings = np.arctan2(legs[:, 1], legs[:, 0])
    segs: list[Segment] = []
    for i, (leg, heading) in enumerate(zip(legs, headings, strict=True)):
        if i > 0:
            turn = float(np.angle(np.exp(1j * (heading - headings[i - 1]))))
            if abs(turn) > 1e-9:
                segs.append(_seg(abs(turn) / yaw_rate_radps, 0.0, np.sign(turn) * yaw_rate_radps))
        segs.append(_seg(float(np.hypot(*leg)) / speed_mps, speed_mps, 0.0))
    return Scenario(
        name="from_waypoints_csv",
        description=f"waypoints from {Path(path).name}",
        segments=tuple(segs),
        ramp_s=0.0,
        start_pose_xy_yaw=(float(pts[0, 0]), float(pts[0, 1]), float(headings[0])),
        params={"speed_mps": speed_mps, "yaw_rate_radps": yaw_rate_radps},
    )


def _read_csv(path: str | Path, columns: tuple[str, ...]) -> np.ndarray:
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            missing = [c for c in columns if c not in (reader.fieldnames or [])]
            if missing:
                raise UsageError(
                    f"CSV {path} lacks columns {missing}; its header must name {list(columns)}."
                )
            rows = [[float(r[c]) for c in columns] for r in reader]
    except FileNotFoundError:
        raise UsageError(f"CSV {path} does not exist; give the path of a reference CSV.") from None
    except ValueError as exc:
        raise UsageError(
            f"CSV {path} has a value that is not a number ({exc}); fix that row."
        ) from None
    if not rows:
        raise UsageError(f"CSV {path} has no rows; add at least one.")
    return np.array(rows)


SCENARIOS = {
    "circle": circle,
    "thesis_circle": thesis_circle,
    "figure_eight": figure_eight,
    "straight": straight,
    "stop_and_go": stop_and_go,
    "reverse": reverse,
    "slip_patches": slip_patches,
    "ramp": ramp,
    "caster_turn_s0": lambda: caster_turn(0.0, straight_after=False),
    "caster_turn_s344": lambda: caster_turn(0.344, straight_after=False),
    "caster_straight_after_s0": lambda: caster_turn(0.0, straight_after=True),
    "caster_straight_after_s344": lambda: caster_turn(0.344, straight_after=True),
}


def scenario(name: str) -> Scenario:
    """A built-in scenario by name, or a CSV path (``twist:FILE.csv`` / ``waypoints:FILE.csv``)."""
    if name.startswith("twist:"):
        return from_twist_csv(name.removeprefix("twist:"))
    if name.startswith("waypoints:"):
        return from_waypoints_csv(name.removeprefix("waypoints:"))
    if name.startswith("ramp:"):
        text = name.removeprefix("ramp:")
        try:
            pitch_deg = float(text)
        except ValueError:
            pitch_deg = float("nan")
        if not 0 < pitch_deg < 45:
            raise UsageError(f"Scenario {name!r}: give ramp:DEG with 0 < DEG < 45 (e.g. ramp:5).")
        return ramp(pitch_deg)
    try:
        return SCENARIOS[name]()  # type: ignore[no-untyped-call]
    except KeyError:
        raise UsageError(
            f"Unknown scenario {name!r}. Known: {', '.join(SCENARIOS)}; or ramp:DEG, "
            "twist:FILE.csv (columns t_s, speed_mps, yaw_rate_radps) or waypoints:FILE.csv "
            "(columns x_m, y_m)."
        ) from None

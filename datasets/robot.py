"""Robot descriptions: a TOML file per robot, loaded into frozen, validated dataclasses.

The six wheel mounts (the thesis's Table 4.1 numbering) and their positions in base_link are
derived here and nowhere else. base_link follows REP 103: origin o' at the midpoint of the
drive-wheel axle, x forward, y left, z up.
"""

from __future__ import annotations

import dataclasses
import tomllib
import types
import typing
from dataclasses import dataclass, field
from enum import IntEnum
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from amr_tool.errors import RobotDescriptionError

FORMAT_VERSION = 1
GRAVITY_MPS2 = 9.80665


class Wheel(IntEnum):
    """The six wheels in the thesis's Table 4.1 order (force sensor numbers 1 to 6)."""

    RIGHT_DRIVE = 1
    LEFT_DRIVE = 2
    FRONT_RIGHT_CASTER = 3
    FRONT_LEFT_CASTER = 4
    REAR_RIGHT_CASTER = 5
    REAR_LEFT_CASTER = 6

    @property
    def label(self) -> str:
        """Snake-case name used in topics, frames, columns and URDF links."""
        return self.name.lower()

    @property
    def is_caster(self) -> bool:
        return self >= Wheel.FRONT_RIGHT_CASTER


WHEELS: tuple[Wheel, ...] = tuple(Wheel)
DRIVE_WHEELS: tuple[Wheel, ...] = (Wheel.RIGHT_DRIVE, Wheel.LEFT_DRIVE)
CASTERS: tuple[Wheel, ...] = tuple(w for w in Wheel if w.is_caster)

Vec3 = tuple[float, float, float]
Vec2 = tuple[float, float]


def _positive(value: float) -> bool:
    return value > 0


def _non_negative(value: float) -> bool:
    return value >= 0


def _spec(check: Any = _positive, what: str = "must be positive") -> Any:
    return field(metadata={"check": check, "what": what})


@dataclass(frozen=True, slots=True, kw_only=True)
class Geometry:
    front_caster_ahead_m: float = _spec()
    rear_caster_behind_m: float = _spec()
    half_track_m: float = _spec()
    caster_lateral_m: float = _spec()
    caster_trail_m: float = _spec()
    caster_wheel_radius_m: float = _spec()
    drive_wheel_radius_m: float = _spec()
    drive_wheel_width_m: float = _spec()
    caster_wheel_width_m: float = _spec()
    caster_pivot_height_m: float = _spec()
    chassis_size_m: Vec3 = _spec()
    chassis_center_m: Vec3 = _spec(check=None)
    tray_top_m: float = _spec(check=None)

    @property
    def track_m(self) -> float:
        return 2.0 * self.half_track_m


@dataclass(frozen=True, slots=True, kw_only=True)
class Mass:
    chassis_kg: float = _spec()
    chassis_com_m: Vec3 = _spec(check=None)
    chassis_inertia_kgm2: Vec3 = _spec()
    drive_wheel_kg: float = _spec()
    drive_wheel_inertia_kgm2: Vec3 = _spec()
    caster_fork_kg: float = _spec()
    caster_fork_inertia_kgm2: Vec3 = _spec()
    caster_wheel_kg: float = _spec()
    caster_wheel_inertia_kgm2: Vec3 = _spec()


@dataclass(frozen=True, slots=True, kw_only=True)
class DriveContact:
    stiffness_n_per_m: float = _spec()
    damping_n_s_per_m: float = _spec()
    static_friction: float = _spec()
    kinetic_friction: float = _spec()
    rolling_resistance: float = _spec(_non_negative, "must be zero or positive")
    axle_friction_nm: float = _spec(_non_negative, "must be zero or positive")


@dataclass(frozen=True, slots=True, kw_only=True)
class CasterContact:
    stiffness_n_per_m: float = _spec()
    damping_n_s_per_m: float = _spec()
    static_friction: float = _spec()
    kinetic_friction: float = _spec()
    rolling_resistance: float = _spec(_non_negative, "must be zero or positive")
    swivel_friction_nm: float = _spec(_non_negative, "must be zero or positive")
    axle_friction_nm: float = _spec(_non_negative, "must be zero or positive")


@dataclass(frozen=True, slots=True, kw_only=True)
class Motors:
    max_torque_nm: float = _spec()
    max_wheel_speed_radps: float = _spec()


@dataclass(frozen=True, slots=True, kw_only=True)
class Encoders:
    rate_hz: float = _spec()
    counts_per_rev: int = _spec()

    @property
    def rad_per_count(self) -> float:
        return 2.0 * np.pi / self.counts_per_rev


@dataclass(frozen=True, slots=True, kw_only=True)
class Imu:
    rate_hz: float = _spec()
    position_m: Vec3 = _spec(check=None)
    gyro_noise_density_radps_per_sqrthz: float = _spec(_non_negative, "must be zero or positive")
    gyro_bias_random_walk_radps2_per_sqrthz: float = _spec(
        _non_negative, "must be zero or positive"
    )
    gyro_bias_initial_std_radps: float = _spec(_non_negative, "must be zero or positive")
    accel_noise_density_mps2_per_sqrthz: float = _spec(_non_negative, "must be zero or positive")
    accel_bias_random_walk_mps3_per_sqrthz: float = _spec(_non_negative, "must be zero or positive")
    accel_bias_initial_std_mps2: float = _spec(_non_negative, "must be zero or positive")
    # The IMU frame's orientation in base_link, fixed-axis roll, pitch, yaw (rad), for logs
    # without /tf_static; None: imu_link's axes are base_link's.
    mount_rpy_rad: Vec3 | None = None


@dataclass(frozen=True, slots=True, kw_only=True)
class ForceSensors:
    rate_hz: float = _spec()
    noise_std_n: float = _spec(_non_negative, "must be zero or positive")


@dataclass(frozen=True, slots=True, kw_only=True)
class GroundTruth:
    rate_hz: float = _spec()


@dataclass(frozen=True, slots=True, kw_only=True)
class Sensors:
    """swivel_encoders : whether the casters' swivel angles are measured (published on
    `/caster_joint_states`); optional, false by default: most AMRs have none, and the
    estimators then predict the angles from the platform motion."""

    encoders: Encoders
    imu: Imu
    force: ForceSensors
    ground_truth: GroundTruth
    swivel_encoders: bool = False


@dataclass(frozen=True, slots=True, kw_only=True)
class Payload:
    mass_kg: float = _spec()
    position_m: Vec2 = _spec(check=None)
    size_m: Vec3 = _spec()


@dataclass(frozen=True, slots=True, kw_only=True)
class Calibration:
    """Calibrated odometry (`amr-tool calibrate --write-robot`): what the encoders and the gyro
    are, as measured, beside the geometry's nominal values (which stay the physical layout the
    mounts and masses use). The EKF and its dead reckoning read these when present.

    right/left_wheel_radius_m : rolling radii; effective_track_m : the track the wheels'
    difference turns about (with casters or skid, not the tape-measured one); gyro z reads
    gyro_scale * yaw rate + gyro_bias_radps; imu_time_offset_s : the IMU's stamps are this
    late against the encoders' (stamp = time + offset).
    """

    right_wheel_radius_m: float = _spec()
    left_wheel_radius_m: float = _spec()
    effective_track_m: float = _spec()
    gyro_scale: float = _spec()
    gyro_bias_radps: float = _spec(check=None)
    imu_time_offset_s: float = _spec(check=None)


@dataclass(frozen=True, slots=True, kw_only=True)
class Robot:
    """A whole robot description. `source` is the TOML text it was loaded from."""

    format_version: int
    name: str
    description: str
    geometry: Geometry
    mass: Mass
    drive_contact: DriveContact
    caster_contact: CasterContact
    motors: Motors
    sensors: Sensors
    payload: Payload | None = None
    calibration: Calibration | None = None
    source: str = field(default="", compare=False, repr=False)

    def with_payload(self, payload: Payload | None) -> Robot:
        """The same robot carrying `payload` (None: unloaded). `source` is re-rendered."""
        robot = dataclasses.replace(self, payload=payload)
        return dataclasses.replace(robot, source=to_toml(robot))


# --- derived quantities: the one place they are computed ---------------------------------


def mount_position_m(robot: Robot, wheel: Wheel) -> np.ndarray:
    """Position of a wheel's force-sensor mount in base_link, shape (3,).

    Drive wheels: the axle centre. Casters: the swivel pivot at the bearing height.
    """
    g = robot.geometry
    if not wheel.is_caster:
        y = -g.half_track_m if wheel is Wheel.RIGHT_DRIVE else g.half_track_m
        return np.array([0.0, y, 0.0])
    front = wheel in (Wheel.FRONT_RIGHT_CASTER, Wheel.FRONT_LEFT_CASTER)
    right = wheel in (Wheel.FRONT_RIGHT_CASTER, Wheel.REAR_RIGHT_CASTER)
    x = g.front_caster_ahead_m if front else -g.rear_caster_behind_m
    y = -g.caster_lateral_m if right else g.caster_lateral_m
    return np.array([x, y, g.caster_pivot_height_m - g.drive_wheel_radius_m])


def mount_positions_m(robot: Robot) -> np.ndarray:
    """All six mount positions in base_link, shape (6, 3), rows in `Wheel` order."""
    return np.stack([mount_position_m(robot, w) for w in WHEELS])


def payload_com_m(robot: Robot) -> np.ndarray | None:
    """Payload centre of mass in base_link, shape (3,), or None when unloaded."""
    p = robot.payload
    if p is None:
        return None
    return np.array([p.position_m[0], p.position_m[1], robot.geometry.tray_top_m + p.size_m[2] / 2])


def rigid_bodies(robot: Robot) -> list[tuple[str, float, np.ndarray]]:
    """(name, mass_kg, com_in_base_m) of every body, casters in their neutral (trailing) pose."""
    g, m = robot.geometry, robot.mass
    bodies: list[tuple[str, float, np.ndarray]] = [
        ("chassis", m.chassis_kg, np.asarray(m.chassis_com_m, dtype=float))
    ]
    for wheel in DRIVE_WHEELS:
        bodies.append((wheel.label, m.drive_wheel_kg, mount_position_m(robot, wheel)))
    axle_z = g.caster_wheel_radius_m - g.drive_wheel_radius_m
    for wheel in CASTERS:
        pivot = mount_position_m(robot, wheel)
        bodies.append((f"{wheel.label}_fork", m.caster_fork_kg, pivot))
        axle = np.array([pivot[0] - g.caster_trail_m, pivot[1], axle_z])
        bodies.append((f"{wheel.label}_wheel", m.caster_wheel_kg, axle))
    com = payload_com_m(robot)
    if com is not None and robot.payload is not None:
        bodies.append(("payload", robot.payload.mass_kg, com))
    return bodies


def total_mass_kg(robot: Robot) -> float:
    return float(sum(mass for _, mass, _ in rigid_bodies(robot)))


def com_in_base_m(robot: Robot) -> np.ndarray:
    """Centre of mass of the whole robot in base_link, casters trailing, shape (3,)."""
    bodies = rigid_bodies(robot)
    masses = np.array([mass for _, mass, _ in bodies])
    positions = np.stack([pos for _, _, pos in bodies])
    return np.asarray(masses @ positions / masses.sum())


# --- loading ------------------------------------------------------------------------------


def load_robot(path: str | Path) -> Robot:
    """Load and validate a robot description file.

    Raises `RobotDescriptionError` naming the file and key for any unknown, missing, mistyped,
    negative or impossible value.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise RobotDescriptionError(str(path), "(file)", "does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RobotDescriptionError(str(path), "(file)", f"cannot be read ({exc})") from None
    return parse_robot(text, str(path))


def parse_robot(text: str, origin: str = "<string>") -> Robot:
    """Parse robot TOML text; `origin` names the file in error messages."""
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RobotDescriptionError(origin, "(syntax)", f"is not valid TOML: {exc}") from None
    robot = _build(Robot, table, origin, "", skip={"source"})
    if robot.format_version > FORMAT_VERSION:
        raise RobotDescriptionError(
            origin,
            "format_version",
            f"is {robot.format_version}, newer than this amr-tool reads ({FORMAT_VERSION}); "
            "upgrade amr-tool",
        )
    _check_consistency(robot, origin)
    return dataclasses.replace(robot, source=text)


@cache
def builtin_robot_path(name: str = "thesis_amr") -> Path:
    """Path of a robot description shipped in `datasets/robots/`."""
    path = Path(str(resources.files("amr_tool.datasets") / "robots" / f"{name}.toml"))
    if not path.exists():
        known = sorted(p.stem for p in path.parent.glob("*.toml"))
        raise RobotDescriptionError(str(path), "(file)", f"is not a built-in robot; known: {known}")
    return path


def thesis_robot() -> Robot:
    """The thesis robot, unloaded."""
    return load_robot(builtin_robot_path("thesis_amr"))


def _build(cls: type, table: Any, origin: str, prefix: str, skip: set[str] | None = None) -> Any:
    if not isinstance(table, dict):
        raise RobotDescriptionError(origin, prefix.rstrip(".") or "(top)", "must be a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name not in (skip or set())}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise RobotDescriptionError(
            origin, prefix + unknown[0], f"is not a known key (known here: {sorted(fields)})"
        )
    values: dict[str, Any] = {}
    for name, f in fields.items():
        key = prefix + name
        hint = hints[name]
        optional = type(None) in typing.get_args(hint)
        if name not in table:
            if optional or f.default is not dataclasses.MISSING:
                continue
            raise RobotDescriptionError(origin, key, "is missing")
        inner = next((a for a in typing.get_args(hint) if a is not type(None)), hint)
        if optional and isinstance(hint, types.UnionType):
            hint = inner
        values[name] = _convert(hint, table[name], origin, key)
        check = f.metadata.get("check")
        if check is not None:
            items = values[name] if isinstance(values[name], tuple) else (values[name],)
            if not all(check(v) for v in items):
                raise RobotDescriptionError(
                    origin, key, f"{f.metadata['what']} (got {table[name]})"
                )
    return cls(**values)


def _convert(hint: Any, value: Any, origin: str, key: str) -> Any:
    if dataclasses.is_dataclass(hint):
        return _build(typing.cast(type, hint), value, origin, key + ".")
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise RobotDescriptionError(origin, key, f"must be a number (got {value!r})")
        if not np.isfinite(value):
            raise RobotDescriptionError(origin, key, f"must be finite (got {value!r})")
        return float(value)
    if hint is bool:
        if not isinstance(value, bool):
            raise RobotDescriptionError(origin, key, f"must be true or false (got {value!r})")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise RobotDescriptionError(origin, key, f"must be a whole number (got {value!r})")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise RobotDescriptionError(origin, key, f"must be a string (got {value!r})")
        return value
    if typing.get_origin(hint) is tuple:
        n = len(typing.get_args(hint))
        if not isinstance(value, list) or len(value) != n:
            raise RobotDescriptionError(
                origin, key, f"must be a list of {n} numbers (got {value!r})"
            )
        return tuple(_convert(float, v, origin, f"{key}[{i}]") for i, v in enumerate(value))
    raise TypeError(f"unsupported field type {hint!r} for {key}")  # a bug in this module


def _check_consistency(robot: Robot, origin: str) -> None:
    g = robot.geometry
    if g.caster_pivot_height_m <= g.caster_wheel_radius_m:
        raise RobotDescriptionError(
            origin,
            "geometry.caster_pivot_height_m",
            f"({g.caster_pivot_height_m}) must be above the caster axle "
            f"(caster_wheel_radius_m = {g.caster_wheel_radius_m})",
        )
    if g.caster_lateral_m >= g.half_track_m + g.drive_wheel_width_m / 2 + 1.0:
        raise RobotDescriptionError(origin, "geometry.caster_lateral_m", "is implausibly large")
    for contact in ("drive_contact", "caster_contact"):
        c = getattr(robot, contact)
        if c.kinetic_friction > c.static_friction:
            raise RobotDescriptionError(
                origin,
                f"{contact}.kinetic_friction",
                f"({c.kinetic_friction}) must not exceed static_friction ({c.static_friction})",
            )
    p = robot.payload
    if p is not None:
        x, y = p.position_m
        half_len, half_wid = g.chassis_size_m[0] / 2, g.chassis_size_m[1] / 2
        cx, cy = g.chassis_center_m[0], g.chassis_center_m[1]
        if abs(x - cx) > half_len or abs(y - cy) > half_wid:
            raise RobotDescriptionError(
                origin,
                "payload.position_m",
                f"({x}, {y}) is off the tray (x within {cx - half_len:.3f}..{cx + half_len:.3f}, "
                f"y within {cy - half_wid:.3f}..{cy + half_wid:.3f})",
            )


def to_toml(robot: Robot) -> str:
    """Render a robot as TOML that `parse_robot` reads back to an equal `Robot`."""
    lines: list[str] = []

    def scalar(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, tuple):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        return repr(v)

    def emit(obj: Any, header: str) -> None:
        plain = [
            f for f in dataclasses.fields(obj) if not dataclasses.is_dataclass(getattr(obj, f.name))
        ]
        nested = [
            f for f in dataclasses.fields(obj) if dataclasses.is_dataclass(getattr(obj, f.name))
        ]
        if header:
            lines.append(f"\n[{header}]")
        for f in plain:
            v = getattr(obj, f.name)
            if v is None or f.name == "source":
                continue
            if v is False and f.default is False:  # optional flags: absent unless set
                continue
            lines.append(f"{f.name} = {scalar(v)}")
        for f in nested:
            emit(getattr(obj, f.name), f"{header}.{f.name}" if header else f.name)

    emit(robot, "")
    return "\n".join(lines) + "\n"

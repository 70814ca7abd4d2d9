"""The world's records, without pybullet: its configuration (`WorldConfig`), what its readouts
return (`BaseState`, `JointReadout`, `MountWrenches`, `Contacts`) and what `sim.world.World`
keeps between physics steps for the mount readouts (`AssemblyMotion`, `MountWindow`).

Arrays are numpy, in SI units, with vectors in base_link axes unless the name says `world`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from amr_tool.datasets.frames import matrix_from_quat_xyzw


@dataclass(frozen=True, slots=True, kw_only=True)
class WorldConfig:
    """Engine settings that are not properties of the robot.

    time_step_s : the fixed physics step.
    solver_iterations : pybullet's constraint-solver iterations per step.
    start_xy_yaw : initial base_link pose in the map (x_m, y_m, yaw_rad).
    start_swivel_rad : initial caster swivel angles, `CASTERS` order; 0 is trailing.
    floor_patches : low-friction floor rectangles (x_min, x_max, y_min, y_max in map m, the
        wheels' Coulomb coefficient there); a wheel whose centre is over one has that friction
        instead of its description's, switched at the start of each `World.step` call.
    floor_pitch_rad : the floor tilted about the map's y axis, rising towards +x (a ramp);
        0: level. The start pose is then on the tilted floor (x, y along it).
    """

    time_step_s: float = 1e-3
    solver_iterations: int = 50
    start_xy_yaw: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_swivel_rad: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    floor_patches: tuple[tuple[float, float, float, float, float], ...] = ()
    floor_pitch_rad: float = 0.0

    def __post_init__(self) -> None:
        if not 0 < self.time_step_s <= 0.01:
            raise ValueError(f"time_step_s must be in (0, 0.01] s, got {self.time_step_s}")


class BaseState(NamedTuple):
    """Ground-truth motion of the base_link origin o' (not of pybullet's CoM frame).

    position_m : (3,) in map.  quat_xyzw : (4,) map_from_base.
    linear_velocity_mps, angular_velocity_radps : (3,) in base_link axes (the ROS twist).
    linear_velocity_world_mps, angular_velocity_world_radps : (3,) the same in map axes.
    """

    position_m: np.ndarray
    quat_xyzw: np.ndarray
    linear_velocity_mps: np.ndarray
    angular_velocity_radps: np.ndarray
    linear_velocity_world_mps: np.ndarray
    angular_velocity_world_radps: np.ndarray

    @property
    def map_from_base(self) -> np.ndarray:
        """Rotation matrix (3, 3)."""
        return matrix_from_quat_xyzw(self.quat_xyzw)


class JointReadout(NamedTuple):
    """Joint angles and rates. drive_* : (2,) [right, left]; swivel_* : (4,) `CASTERS` order."""

    drive_position_rad: np.ndarray
    drive_velocity_radps: np.ndarray
    swivel_rad: np.ndarray
    swivel_velocity_radps: np.ndarray


class MountWrenches(NamedTuple):
    """What each wheel assembly applies to the chassis, at its mount point, base_link axes.

    force_n, torque_nm : (6, 3), rows in `Wheel` order. At rest the z forces sum to +g times
    the mass the wheels carry (chassis and payload).
    """

    force_n: np.ndarray
    torque_nm: np.ndarray


class Contacts(NamedTuple):
    """True ground contact on each wheel, base_link axes, rows in `Wheel` order.

    force_n : (6, 3) force of the floor on the wheel.
    point_m : (6, 3) force-weighted contact point in base_link (NaN without contact).
    n_points : (6,) number of contact points.
    """

    force_n: np.ndarray
    point_m: np.ndarray
    n_points: np.ndarray


class AssemblyMotion(NamedTuple):
    """Wheel-assembly links at one instant, map axes: CoM (L, 3), linear momentum (L, 3),
    angular momentum about the CoM (L, 3); mount points (6, 3)."""

    com_m: np.ndarray
    momentum_nsec: np.ndarray
    spin_nms: np.ndarray
    mount_m: np.ndarray


@dataclass(slots=True)
class MountWindow:
    """What one mount-readout averaging window collected, step by step: the base pose before
    each step (CoM position, quat_xyzw) and the contact points the step reported. Kept raw
    and processed at the reading, vectorised: per step it costs two pybullet calls."""

    start: AssemblyMotion
    base_poses: list[tuple[tuple[float, ...], tuple[float, ...]]]
    points: list[tuple[tuple[Any, ...], ...]]


class ReadBaseState(BaseState):
    """A `BaseState` that computes `map_from_base` once (the world hands one reading to every
    caller of a physics step, which asks for the matrix about ten times a control period)."""

    @property
    def map_from_base(self) -> np.ndarray:
        rot: np.ndarray | None = self.__dict__.get("_rot")
        if rot is None:
            rot = matrix_from_quat_xyzw(self.quat_xyzw)
            rot.setflags(write=False)
            self.__dict__["_rot"] = rot
        return rot

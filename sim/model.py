"""Kinematics and wheel-coordinate dynamics of a differential-drive robot with an offset CoM.

Pure numpy, no simulator. Conventions (docs/MODEL.md): base_link per REP 103, origin o' at the
midpoint of the drive-wheel axle; wheel 1 = right, wheel 2 = left; the independent velocities
are the wheel spin rates theta_dot = (theta1_dot, theta2_dot) in rad/s, positive rolling forward.
The track is `track_m` (the thesis's `d` in chapters 3-5, twice `half_track_m`).

The platform is everything except the two drive wheels (chassis, payload, casters lumped), with
mass `platform_mass_kg`, centre of mass (com_x_m, com_y_m) in base_link (the thesis's b, a) and
yaw inertia `platform_yaw_inertia_kgm2` about that CoM. Each drive wheel has its own mass, spin
inertia and yaw (diametral) inertia.

Body twist of o': (v, omega) = S theta_dot with S = [[r/2, r/2], [r/d, -r/d]]. The wheel-space
equations of motion (derived in docs/MODEL.md, checked against a sympy Lagrangian in
docs/derivations/dynamics_sympy.py):

    I theta_ddot = tau + Q_D - S^T h(v, omega)
    I = S^T [[m, -m_p a], [-m_p a, I_o]] S + I_s 1           (generalized inertia, eq. 4.9)
    h = m_p b omega (-omega, v)                             (convective term, workless)
    Q_D = S^T (F_x, N_o')                                  (dissipative wrench, eq. 4.11)

with m the total mass, I_o the total yaw inertia about o', and (F_x, N_o') the longitudinal
force and yaw moment about o' of the dissipative forces.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from amr_tool.datasets.robot import (
    DRIVE_WHEELS,
    GRAVITY_MPS2,
    Robot,
    com_in_base_m,
    mount_positions_m,
    rigid_bodies,
    total_mass_kg,
)


class State(IntEnum):
    """Layout of the model state x (shape (7,)): pose of o' in the world, wheel angles, rates."""

    X_M = 0
    Y_M = 1
    YAW_RAD = 2
    THETA1_RAD = 3
    THETA2_RAD = 4
    THETA1_DOT_RADPS = 5
    THETA2_DOT_RADPS = 6


N_STATE = len(State)


@dataclass(frozen=True, slots=True, kw_only=True)
class ModelParams:
    """Parameters of the controller's and test plant's dynamic model (SI units).

    `mount_xy_m` holds the six force-sensor mount positions (x, y) in base_link, rows in
    `Wheel` order; the controller uses them for the CoM-from-loads balance and eq. 4.12.
    """

    wheel_radius_m: float
    track_m: float
    platform_mass_kg: float
    com_x_m: float = 0.0
    com_y_m: float = 0.0
    platform_yaw_inertia_kgm2: float
    wheel_mass_kg: float
    wheel_spin_inertia_kgm2: float
    wheel_yaw_inertia_kgm2: float
    max_torque_nm: float = float("inf")
    mount_xy_m: tuple[tuple[float, float], ...] = ()
    gravity_mps2: float = GRAVITY_MPS2
    drive_friction: float = float("inf")  # Coulomb coefficient bounding a drive wheel's F_D

    def __post_init__(self) -> None:
        positive = {
            "wheel_radius_m": self.wheel_radius_m,
            "track_m": self.track_m,
            "platform_mass_kg": self.platform_mass_kg,
            "platform_yaw_inertia_kgm2": self.platform_yaw_inertia_kgm2,
            "max_torque_nm": self.max_torque_nm,
        }
        for name, value in positive.items():
            if not value > 0:
                raise ValueError(f"ModelParams.{name} must be positive (got {value})")
        for name in ("wheel_mass_kg", "wheel_spin_inertia_kgm2", "wheel_yaw_inertia_kgm2"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"ModelParams.{name} must be zero or positive")
        if self.mount_xy_m and len(self.mount_xy_m) != 6:
            raise ValueError("ModelParams.mount_xy_m must hold six (x, y) rows in Wheel order")

    @property
    def half_track_m(self) -> float:
        return self.track_m / 2.0

    @property
    def total_mass_kg(self) -> float:
        return self.platform_mass_kg + 2.0 * self.wheel_mass_kg

    @property
    def yaw_inertia_about_origin_kgm2(self) -> float:
        """Total yaw inertia about o' (platform by parallel axis, wheels at (0, -/+ d/2))."""
        c = self.half_track_m
        return (
            self.platform_yaw_inertia_kgm2
            + self.platform_mass_kg * (self.com_x_m**2 + self.com_y_m**2)
            + 2.0 * (self.wheel_yaw_inertia_kgm2 + self.wheel_mass_kg * c * c)
        )

    @classmethod
    def from_robot(cls, robot: Robot, com_offset_m: np.ndarray | None = None) -> ModelParams:
        """Model parameters of a robot description.

        Platform mass: `total_mass_kg(robot)` minus the two drive wheels. Platform CoM: from
        `com_in_base_m(robot)`, rescaled to exclude the drive wheels (they sit at x = 0,
        y = -/+ half_track, so m com = m_p com_p exactly); `com_offset_m` (x, y[, z]) in
        base_link overrides it. Yaw inertia about the platform CoM: every rigid body except
        the drive wheels (chassis, payload box, caster forks and wheels in their trailing
        pose) with its own z inertia plus its parallel-axis term; it is computed about the
        description's own CoM and kept when `com_offset_m` overrides the CoM.
        """
        g, m = robot.geometry, robot.mass
        drive = {w.label for w in DRIVE_WHEELS}
        bodies = [(name, mass, pos) for name, mass, pos in rigid_bodies(robot) if name not in drive]
        m_p = total_mass_kg(robot) - 2.0 * m.drive_wheel_kg
        com_p = com_in_base_m(robot)[:2] * total_mass_kg(robot) / m_p
        own_izz = {"chassis": m.chassis_inertia_kgm2[2]}
        if robot.payload is not None:
            sx, sy, _ = robot.payload.size_m
            own_izz["payload"] = robot.payload.mass_kg * (sx * sx + sy * sy) / 12.0
        izz = 0.0
        for name, mass, pos in bodies:
            if name.endswith("_fork"):
                own = m.caster_fork_inertia_kgm2[2]
            elif name.endswith("_wheel"):
                own = m.caster_wheel_inertia_kgm2[2]
            else:
                own = own_izz[name]
            izz += own + mass * float(np.sum((pos[:2] - com_p) ** 2))
        if com_offset_m is not None:
            com_p = np.asarray(com_offset_m, dtype=float)[:2]
        mounts = mount_positions_m(robot)
        return cls(
            wheel_radius_m=g.drive_wheel_radius_m,
            track_m=g.track_m,
            platform_mass_kg=float(m_p),
            com_x_m=float(com_p[0]),
            com_y_m=float(com_p[1]),
            platform_yaw_inertia_kgm2=float(izz),
            wheel_mass_kg=m.drive_wheel_kg,
            wheel_spin_inertia_kgm2=m.drive_wheel_inertia_kgm2[1],
            wheel_yaw_inertia_kgm2=m.drive_wheel_inertia_kgm2[2],
            max_torque_nm=robot.motors.max_torque_nm,
            mount_xy_m=tuple((float(p[0]), float(p[1])) for p in mounts),
            drive_friction=robot.drive_contact.static_friction,
        )


# --- kinematics (chapter 3) ---------------------------------------------------------------


def twist_map(params: ModelParams) -> np.ndarray:
    """S, shape (2, 2): (v, omega) of o' = S theta_dot (eqs. 3.7, 3.8 without slip)."""
    r, d = params.wheel_radius_m, params.track_m
    return np.array([[r / 2, r / 2], [r / d, -r / d]])


# --- dynamics (chapter 4) -----------------------------------------------------------------


def twist_space_inertia(params: ModelParams) -> np.ndarray:
    """Mass matrix in (v, omega) of o', shape (2, 2), without the wheel-spin inertia."""
    coupling = -params.platform_mass_kg * params.com_y_m
    return np.array(
        [
            [params.total_mass_kg, coupling],
            [coupling, params.yaw_inertia_about_origin_kgm2],
        ]
    )


def generalized_inertia(params: ModelParams) -> np.ndarray:
    """I = T^T M T, shape (2, 2), kg m^2, in wheel coordinates (eq. 4.9, re-derived)."""
    s = twist_map(params)
    return s.T @ twist_space_inertia(params) @ s + params.wheel_spin_inertia_kgm2 * np.eye(2)


def convective_torque_nm(theta_dot_radps: np.ndarray, params: ModelParams) -> np.ndarray:
    """S^T h, shape (2,): the velocity-product term, I theta_ddot = tau - S^T h + Q_D.

    Only the longitudinal offset b enters: h = m_p b omega (-omega, v). It does no work
    (theta_dot . S^T h = 0). The thesis writes it as -C(theta_dot) theta_dot (eq. 4.8).
    """
    v, w = twist_map(params) @ np.asarray(theta_dot_radps, dtype=float)
    k = params.platform_mass_kg * params.com_x_m * w
    return twist_map(params).T @ np.array([-k * w, k * v])


def generalized_force_nm(
    forces_xy_n: np.ndarray, points_xy_m: np.ndarray, params: ModelParams, moment_nm: float = 0.0
) -> np.ndarray:
    """Wheel-space generalized force of planar forces on the platform, shape (2,).

    forces_xy_n : (n, 2) forces in base_link axes; points_xy_m : (n, 2) their points of
    application in base_link; moment_nm : an extra pure yaw moment. Lateral forces enter only
    through their moment (the lateral resultant is taken by the no-skid constraint).
    Q = S^T (sum F_x, sum (p_x F_y - p_y F_x) + moment).
    """
    f = np.atleast_2d(np.asarray(forces_xy_n, dtype=float))
    p = np.atleast_2d(np.asarray(points_xy_m, dtype=float))
    fx = float(np.sum(f[:, 0]))
    n = float(np.sum(p[:, 0] * f[:, 1] - p[:, 1] * f[:, 0])) + moment_nm
    return twist_map(params).T @ np.array([fx, n])


def wheel_acceleration_radps2(
    theta_dot_radps: np.ndarray, u_nm: np.ndarray, params: ModelParams
) -> np.ndarray:
    """theta_ddot, shape (2,), from I theta_ddot = u - S^T h (eq. 4.13 re-derived).

    u_nm : generalized wheel forces, motor torques plus any mapped dissipative wrench.
    """
    rhs = np.asarray(u_nm, dtype=float) - convective_torque_nm(theta_dot_radps, params)
    return np.linalg.solve(generalized_inertia(params), rhs)


def state_derivative(t_s: float, x: np.ndarray, u: np.ndarray, params: ModelParams) -> np.ndarray:
    """dx/dt, shape (7,), for x laid out as `State` and u the generalized wheel forces (2,).

    Time-invariant; `t_s` is there for the (t, x, u, params) convention and scipy.
    """
    x = np.asarray(x, dtype=float)
    theta_dot = x[State.THETA1_DOT_RADPS :]
    v, w = twist_map(params) @ theta_dot
    yaw = x[State.YAW_RAD]
    out = np.empty(N_STATE)
    out[State.X_M] = v * np.cos(yaw)
    out[State.Y_M] = v * np.sin(yaw)
    out[State.YAW_RAD] = w
    out[State.THETA1_RAD : State.THETA1_DOT_RADPS] = theta_dot
    out[State.THETA1_DOT_RADPS :] = wheel_acceleration_radps2(theta_dot, u, params)
    return out

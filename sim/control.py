"""The thesis controller (chapter 5) as a pure, deterministic function.

Kinematic level: Kanayama back-stepping (eq. 5.4) on the pose error of o' expressed in the
robot frame, as in Kanayama et al. 1990 (the thesis's eq. 5.1 writes the world-frame
difference, but its error dynamics eq. 5.3 are those of the body-frame error):

    e_x =  cos(yaw) (x_r - x) + sin(yaw) (y_r - y)
    e_y = -sin(yaw) (x_r - x) + cos(yaw) (y_r - y),   e_yaw = wrap(yaw_r - yaw)
    v_c = v_r cos(e_yaw) + k1 e_x,   omega_c = omega_r + v_r (k2 e_y + k3 sin(e_yaw))

Dynamic level: sliding surface on the error between that commanded twist and the measured
one, e = (v_c - v, omega_c - omega), s = e + k4 int e dt (eq. 5.5); equivalent control plus
switching term (eqs. 5.9-5.12) through the wheel-space model of `sim.model`:

    theta_ddot* = S^-1 (qdd_c + k4 e + k5 sigma sign(s))
    tau = I theta_ddot* + S^T h(v, omega) - Q_D

where qdd_c is the rate of the commanded twist (backward difference) and k5 is fixed or from
the fuzzy map of `sim.fuzzy`, driven by e_v. The twist map S replaces eq. 5.7's
pseudo-inverse of K_c: the commanded and measured twists are those of o', for which S is
exact and square; the CoM enters through I, h and Q_D (docs/MODEL.md).

Force feedback (FF): the CoM from the six vertical mount loads (static moment balance,
including the motors' reaction torque; with `com_from_mount_torques`, the full balance with
the measured mount torques, which places each caster's load at its contact point) and the
dissipative wrench from the horizontal mount forces (casters: all of it, moments about o'
as eq. 4.12 does about the CoM; drive wheels: F_D = tau / r - F_h, eq. 4.15 corrected, with
the previous step's torque, less the wheel's own inertial force, which the model already
holds), low-pass filtered with time constant
`dissipative_filter_s`: unfiltered, the estimate closes a one-step loop through the last
torque and the compliant contacts (docs/MODEL.md, the FF dissipative wrench). No-FF: CoM at o',
Q_D = 0. Non-finite sensor readings fall back to the params' CoM and Q_D = 0 for that step.
Torques are clipped to the motor limit.

The hot path is plain Python floats (no numpy): numpy's per-call overhead exceeds the
arithmetic at this size. The same function runs online and in replay, so identical inputs
give identical torques (tests/sim/test_control.py::test_replay_reproduces_the_commands_bit_for_bit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, NamedTuple

import numpy as np

from amr_tool.datasets.robot import Wheel
from amr_tool.errors import UsageError
from amr_tool.sim.fuzzy import FuzzySets, FuzzyTable, build_table
from amr_tool.sim.model import ModelParams
from amr_tool.sim.reference import ReferenceSample

_TWO_PI = 2.0 * math.pi
_CASTER_ROWS = tuple(int(w) - 1 for w in Wheel if w.is_caster)
_RIGHT, _LEFT = int(Wheel.RIGHT_DRIVE) - 1, int(Wheel.LEFT_DRIVE) - 1


@dataclass(frozen=True, slots=True, kw_only=True)
class ControllerConfig:
    """Gains and switches of the controller; defaults are the thesis's Table 5.2.

    k1 (1/s), k2 (1/m^2), k3 (1/m): Kanayama gains (eq. 5.4). k4 (1/s): sliding-surface
    integral gain (eq. 5.5). sigma1 (m/s^2), sigma2 (rad/s^2): switching amplitudes
    (eq. 5.11). k5: "fuzzy" (section 5.1.4) or a fixed non-negative factor (eq. 5.12).
    max_torque_nm: None takes the robot's motor limit from ModelParams. anti_windup: hold
    the integral of e while a torque is saturated (not in the thesis; it keeps the k4
    integral from winding up against the limit). com_min_weight_n: below this total vertical
    load the FF CoM estimate is not trusted and the model's CoM is used.
    dissipative_filter_s: time constant (s) of the first-order low-pass on the FF dissipative
    wrench (0: none).
    com_from_mount_torques: the loop hands `controller_step` the measured mount torques too,
    and the FF CoM balance uses them (a caster's load acts `caster_trail_m` behind its pivot,
    which the forces alone cannot see). Logged with the config, so a replay knows to pass
    them; False (and logs from before the key) is the forces-only balance.
    """

    k1: float = 0.008
    k2: float = 0.008
    k3: float = 5.0
    k4: float = 19.8
    sigma1: float = 1.0
    sigma2: float = 1.0
    k5: float | str = "fuzzy"
    force_feedback: bool = True
    rate_hz: float = 100.0
    max_torque_nm: float | None = None
    anti_windup: bool = True
    com_min_weight_n: float = 50.0
    dissipative_filter_s: float = 0.2
    com_from_mount_torques: bool = False
    fuzzy_sets: FuzzySets = field(default_factory=FuzzySets)
    _k5_table: FuzzyTable | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("k1", "k2", "k3", "k4", "sigma1", "sigma2", "rate_hz"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
                raise UsageError(f"controller config: {name} must be a positive number ({value!r})")
        if isinstance(self.k5, str):
            if self.k5 != "fuzzy":
                raise UsageError(f"controller config: k5 must be 'fuzzy' or a number ({self.k5!r})")
            object.__setattr__(self, "_k5_table", build_table(self.fuzzy_sets))
        elif isinstance(self.k5, bool) or not self.k5 >= 0:
            raise UsageError(f"controller config: k5 must be 'fuzzy' or >= 0 ({self.k5!r})")
        if self.max_torque_nm is not None and not self.max_torque_nm > 0:
            raise UsageError("controller config: max_torque_nm must be positive or None")
        if not (self.dissipative_filter_s >= 0 and math.isfinite(self.dissipative_filter_s)):
            raise UsageError("controller config: dissipative_filter_s must be zero or positive")
        if not self.com_min_weight_n >= 0:
            raise UsageError("controller config: com_min_weight_n must be zero or positive")

    def k5_of(self, e_v_mps: float) -> float:
        """The switching gain for a heading-velocity error (fuzzy table or the fixed value)."""
        table = self._k5_table
        return table(e_v_mps) if table is not None else float(self.k5)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (for MCAP metadata); `from_dict` reads it back to an equal config."""
        out: dict[str, Any] = {}
        for f in fields(self):
            if f.name.startswith("_"):
                continue
            value = getattr(self, f.name)
            out[f.name] = value.to_dict() if isinstance(value, FuzzySets) else value
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ControllerConfig:
        known = {f.name for f in fields(cls) if not f.name.startswith("_")}
        unknown = sorted(set(d) - known)
        if unknown:
            raise UsageError(
                f"controller config: unknown key '{unknown[0]}' (known: {sorted(known)})"
            )
        kw = dict(d)
        if "fuzzy_sets" in kw and isinstance(kw["fuzzy_sets"], dict):
            kw["fuzzy_sets"] = FuzzySets.from_dict(kw["fuzzy_sets"])
        return cls(**kw)


class ControllerState(NamedTuple):
    """What the controller carries between steps (all floats; `initial_state` to start).

    t_s: time of the last step (nan before the first). integral_v_m, integral_omega_rad:
    int e dt. v_cmd_mps, omega_cmd_radps: the last commanded twist (for qdd_c). tau1_nm,
    tau2_nm: the last torques sent (for eq. 4.15 and the motor reaction in the CoM balance).
    saturated: whether they were clipped.

    Immutable. A NamedTuple rather than a frozen dataclass: building a frozen dataclass
    costs one object.__setattr__ per field, a large share of the step's time budget.
    """

    t_s: float = math.nan
    integral_v_m: float = 0.0
    integral_omega_rad: float = 0.0
    v_cmd_mps: float = 0.0
    omega_cmd_radps: float = 0.0
    tau1_nm: float = 0.0
    tau2_nm: float = 0.0
    saturated: bool = False
    v_mps: float = math.nan
    omega_radps: float = math.nan
    fx_n: float = 0.0
    nz_nm: float = 0.0


class ControllerDiagnostics(NamedTuple):
    """Intermediate signals of one step, for logging (names are the log's columns).

    Body-frame pose error, commanded twist, twist error, sliding variables, k5, the CoM
    (b, a) and wheel-space dissipative force Q_D the model used, the torques before clipping.
    """

    e_x_m: float
    e_y_m: float
    e_yaw_rad: float
    v_cmd_mps: float
    omega_cmd_radps: float
    e_v_mps: float
    e_omega_radps: float
    s_v_mps: float
    s_omega_radps: float
    k5: float
    com_x_m: float
    com_y_m: float
    q_d1_nm: float
    q_d2_nm: float
    tau1_unclipped_nm: float
    tau2_unclipped_nm: float


DIAGNOSTIC_COLUMNS: tuple[str, ...] = ControllerDiagnostics._fields


def initial_state(config: ControllerConfig) -> ControllerState:
    """The state before the first step: no history, zero integrals and torques."""
    del config  # every configuration starts from the same state
    return ControllerState()


def _sign(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def controller_step(
    t_s: float,
    pose: tuple[float, float, float],
    twist: tuple[float, float],
    mount_forces_n: np.ndarray | None,
    ref: ReferenceSample,
    state: ControllerState,
    config: ControllerConfig,
    params: ModelParams,
    *,
    mount_torques_nm: np.ndarray | None = None,
) -> tuple[np.ndarray, ControllerState, ControllerDiagnostics]:
    """One control step.

    Parameters
    ----------
    t_s : time of this step, s.
    pose : (x_m, y_m, yaw_rad) of o' in the world (odom) frame, as the controller sees it.
    twist : (v_mps, omega_radps) of o' in base_link.
    mount_forces_n : (6, 3) forces each wheel applies to the chassis at its mount, base_link
        axes, rows in `Wheel` order, z the vertical load (up positive). Only read with
        force feedback; may be None without it.
    ref : the reference at t_s.
    state, config, params : controller state, configuration and model parameters.
    mount_torques_nm : None, or (6, 3) the torques each wheel assembly applies to the chassis
        about its mount point (base_link axes, `Wheel` order): with force feedback the CoM
        then comes from the full moment balance (the drive mounts' torque holds the motors'
        reaction, so the previous torques are not added). None: forces only.

    Returns
    -------
    torques_nm : (2,) [tau1, tau2] = [right, left], clipped to the motor limit.
    new_state : the state for the next step.
    diagnostics : intermediate signals.
    """
    x, y, yaw = pose
    v, w = twist
    k4 = config.k4

    # kinematic level, eq. 5.4 with the body-frame error of Kanayama 1990
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = ref.x_m - x, ref.y_m - y
    e_x = c * dx + s * dy
    e_y = c * dy - s * dx
    e_yaw = math.remainder(ref.yaw_rad - yaw, _TWO_PI)
    v_r = ref.v_mps
    v_cmd = v_r * math.cos(e_yaw) + config.k1 * e_x
    w_cmd = ref.omega_radps + v_r * (config.k2 * e_y + config.k3 * math.sin(e_yaw))

    # rate of the commanded twist (backward difference; the reference's own at the start)
    nominal_dt = 1.0 / config.rate_hz
    dt = t_s - state.t_s  # nan on the first step
    if dt > 0.0 and dt < 10.0 * nominal_dt:
        a_v = (v_cmd - state.v_cmd_mps) / dt
        a_w = (w_cmd - state.omega_cmd_radps) / dt
    else:
        dt = nominal_dt
        a_v, a_w = ref.v_dot_mps2, ref.omega_dot_radps2

    dt_meas = t_s - state.t_s if math.isfinite(state.v_mps) else 0.0
    if not dt_meas < 10.0 * nominal_dt:
        dt_meas = 0.0

    # sliding surface, eq. 5.5
    e_v, e_w = v_cmd - v, w_cmd - w
    if config.anti_windup and state.saturated:
        i_v, i_w = state.integral_v_m, state.integral_omega_rad
    else:
        i_v = state.integral_v_m + e_v * dt
        i_w = state.integral_omega_rad + e_w * dt
    s_v, s_w = e_v + k4 * i_v, e_w + k4 * i_w
    k5 = config.k5_of(e_v)

    # desired twist acceleration: equivalent control (5.9) plus switching (5.10-5.12)
    acc_v = a_v + k4 * e_v + k5 * config.sigma1 * _sign(s_v)
    acc_w = a_w + k4 * e_w + k5 * config.sigma2 * _sign(s_w)

    # the model: CoM and dissipative wrench from the force sensors, or the no-FF defaults
    r = params.wheel_radius_m
    d = params.track_m
    m_p = params.platform_mass_kg
    tau1_prev, tau2_prev = state.tau1_nm, state.tau2_nm
    fx = 0.0  # dissipative force along x and yaw moment about o' acting on the platform
    nz = 0.0
    if config.force_feedback and mount_forces_n is not None:
        forces = (
            mount_forces_n.tolist() if isinstance(mount_forces_n, np.ndarray) else mount_forces_n
        )
        mounts = params.mount_xy_m
        weight = 0.0
        moment_y = 0.0
        if mount_torques_nm is None:
            moment_x = tau1_prev + tau2_prev  # motors' reaction on the chassis, -tau about +y
            for j in range(6):
                fz = forces[j][2]
                weight += fz
                moment_x += mounts[j][0] * fz
                moment_y += mounts[j][1] * fz
        else:
            # The carried weight W at (b, a) balances sum(p_j x F_j + T_j) about o' (mounts
            # at z = 0): b W = sum(x F_z - T_y), a W = sum(y F_z + T_x). A trailing caster's
            # T_y = e F_z moves its load to the contact point, e behind the pivot.
            torques = (
                mount_torques_nm.tolist()
                if isinstance(mount_torques_nm, np.ndarray)
                else mount_torques_nm
            )
            moment_x = 0.0
            for j in range(6):
                fz = forces[j][2]
                weight += fz
                moment_x += mounts[j][0] * fz - torques[j][1]
                moment_y += mounts[j][1] * fz + torques[j][0]
        if weight > config.com_min_weight_n:
            b, a = moment_x / weight, moment_y / weight
        else:
            b, a = params.com_x_m, params.com_y_m
        for j in _CASTER_ROWS:
            f_j = forces[j]
            fx += f_j[0]
            nz += mounts[j][0] * f_j[1] - mounts[j][1] * f_j[0]
        # eq. 4.15 corrected: F_D = tau / r - F_h resists along x at the wheel. tau / r - F_h
        # also holds the wheel's own inertial force (m_w + I_s / r^2) a_wheel, which the model
        # already carries: subtract it, with a_wheel from the measured twist's backward
        # difference, or the estimate feeds the commanded acceleration back on itself.
        if dt_meas > 0.0:
            a_lin = (v - state.v_mps) / dt_meas
            a_ang = (w - state.omega_radps) / dt_meas
        else:
            a_lin = a_ang = 0.0
        m_wheel = params.wheel_mass_kg + params.wheel_spin_inertia_kgm2 / (r * r)
        g_wheel = params.wheel_mass_kg * params.gravity_mps2  # contact load = mount load + this
        for j, tau_prev, sgn in ((_RIGHT, tau1_prev, 1.0), (_LEFT, tau2_prev, -1.0)):
            a_wheel = a_lin + sgn * 0.5 * d * a_ang
            f_d = tau_prev / r - forces[j][0] - m_wheel * a_wheel
            # The ground cannot resist a wheel with more than mu N. Past that the wheel slips,
            # and the excess of tau / r is the wheel spinning up, not dissipation: unbounded,
            # the estimate asked for still more torque and the robot ran away from a standing
            # start (stop_and_go: 0.57 m RMSE).
            grip = params.drive_friction * max(forces[j][2] + g_wheel, 0.0)
            f_d = min(max(f_d, -grip), grip)
            fx -= f_d
            nz += mounts[j][1] * f_d
        if not math.isfinite(fx + nz):  # a sensor dropout (NaN): no dissipative estimate
            fx = nz = 0.0
        # dissipation varies slowly; a first-order low-pass keeps sensor noise and contact
        # transients out of the torque loop (0 disables it)
        if config.dissipative_filter_s > 0.0 and math.isfinite(state.t_s):
            alpha = dt / (config.dissipative_filter_s + dt)
            fx = state.fx_n + alpha * (fx - state.fx_n)
            nz = state.nz_nm + alpha * (nz - state.nz_nm)
    else:
        b, a = 0.0, 0.0

    # twist-space inertia about o' and the convective term h = m_p b omega (-omega, v)
    c_half = 0.5 * d
    m_tot = m_p + 2.0 * params.wheel_mass_kg
    i_o = (
        params.platform_yaw_inertia_kgm2
        + m_p * (a * a + b * b)
        + 2.0 * (params.wheel_yaw_inertia_kgm2 + params.wheel_mass_kg * c_half * c_half)
    )
    m_vw = -m_p * a
    k_conv = m_p * b * w
    f_v = m_tot * acc_v + m_vw * acc_w - k_conv * w - fx
    n_w = m_vw * acc_v + i_o * acc_w + k_conv * v - nz
    # theta_ddot* = S^-1 (acc_v, acc_w); tau = S^T (f_v, n_w) + I_s theta_ddot*
    i_s = params.wheel_spin_inertia_kgm2
    spin1 = (acc_v + c_half * acc_w) / r
    spin2 = (acc_v - c_half * acc_w) / r
    tau1 = 0.5 * r * f_v + r / d * n_w + i_s * spin1
    tau2 = 0.5 * r * f_v - r / d * n_w + i_s * spin2

    limit = params.max_torque_nm if config.max_torque_nm is None else config.max_torque_nm
    out1 = min(max(tau1, -limit), limit)
    out2 = min(max(tau2, -limit), limit)
    saturated = out1 != tau1 or out2 != tau2

    new_state = ControllerState(
        t_s, i_v, i_w, v_cmd, w_cmd, out1, out2, saturated, v, w, fx, nz
    )  # fmt: skip
    diagnostics = ControllerDiagnostics(
        e_x, e_y, e_yaw, v_cmd, w_cmd, e_v, e_w, s_v, s_w, k5, b, a,
        0.5 * r * fx + r / d * nz, 0.5 * r * fx - r / d * nz, tau1, tau2,
    )  # fmt: skip
    return np.array((out1, out2)), new_state, diagnostics

"""`sim.control.controller_step` looped over whole arrays, compiled with numba.

The offline replay runs the controller once per control step, which in Python costs more
than the rest of the replay. `replay_torques` runs the same arithmetic in one compiled loop,
with the same floats: every expression keeps `controller_step`'s operation order,
`math.sin/cos/atan2` go to the same libm as CPython's `math`, no fastmath (no reassociation,
no fused multiply-add), Python's `min`/`max` are spelled out as the comparisons CPython makes
(so NaN and signed zeros pass through them the same way), and `math.remainder` is CPython's
own algorithm over `fmod` (both exact). Where the Python step raises (`math.cos` of an
infinite yaw, the fuzzy table's `int(nan)` on a NaN velocity error), the loop stops and
`replay_torques` raises ValueError naming the step.

`controller_arrays` flattens a `ControllerConfig` and `ModelParams` into the kernel's arrays.

tests/sim/test_control_compiled.py checks the loop against `controller_step` for random
configurations and inputs with exact (bitwise) equality.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numba
import numpy as np

from amr_tool.sim.control import DIAGNOSTIC_COLUMNS, ControllerConfig, ControllerState
from amr_tool.sim.fuzzy import build_table
from amr_tool.sim.model import ModelParams


class Scalar(IntEnum):
    """Layout of `ControllerArrays.scalars` (the controller's and the model's numbers)."""

    K1 = 0
    K2 = 1
    K3 = 2
    K4 = 3
    SIGMA1 = 4
    SIGMA2 = 5
    K5_FIXED = 6
    RATE_HZ = 7
    COM_MIN_WEIGHT_N = 8
    FILTER_S = 9
    LIMIT_NM = 10
    WHEEL_RADIUS_M = 11
    TRACK_M = 12
    PLATFORM_MASS_KG = 13
    COM_X_M = 14
    COM_Y_M = 15
    PLATFORM_YAW_INERTIA_KGM2 = 16
    WHEEL_MASS_KG = 17
    WHEEL_SPIN_INERTIA_KGM2 = 18
    WHEEL_YAW_INERTIA_KGM2 = 19
    GRAVITY_MPS2 = 20
    DRIVE_FRICTION = 21
    TABLE_LO = 22
    TABLE_HI = 23
    TABLE_INV_STEP = 24


class State(IntEnum):
    """Layout of the kernel's state array: `sim.control.ControllerState`'s fields in order
    (saturated as 0.0 or 1.0)."""

    T_S = 0
    INTEGRAL_V_M = 1
    INTEGRAL_OMEGA_RAD = 2
    V_CMD_MPS = 3
    OMEGA_CMD_RADPS = 4
    TAU1_NM = 5
    TAU2_NM = 6
    SATURATED = 7
    V_MPS = 8
    OMEGA_RADPS = 9
    FX_N = 10
    NZ_NM = 11


def state_array(state: ControllerState) -> np.ndarray:
    """A `ControllerState` as the kernel's (len(State),) float64 state array."""
    return np.array(
        [float(v) for v in state], dtype=np.float64
    )  # the bool saturated becomes 0.0 / 1.0


def state_of(array: np.ndarray) -> ControllerState:
    """The kernel's state array back as a `ControllerState` (the same floats)."""
    values = array.tolist()
    values[State.SATURATED] = values[State.SATURATED] != 0.0
    return ControllerState._make(values)


class Flag(IntEnum):
    """Layout of `ControllerArrays.flags` (0 or 1)."""

    FORCE_FEEDBACK = 0
    ANTI_WINDUP = 1
    COM_FROM_MOUNT_TORQUES = 2
    FUZZY = 3


N_DIAGNOSTICS = len(DIAGNOSTIC_COLUMNS)
# error codes of the kernel: where controller_step raises ValueError
_OK, _DOMAIN, _NAN_TO_INT = 0, 1, 2
_ERRORS = {
    _DOMAIN: "math domain error (math.cos / math.remainder of an infinite yaw)",
    _NAN_TO_INT: "cannot convert float NaN to integer (the fuzzy k5 table at a NaN e_v)",
}


@dataclass(frozen=True, slots=True, kw_only=True)
class ControllerArrays:
    """A `ControllerConfig` and `ModelParams` as the kernel's arrays.

    scalars (len(Scalar),) float64 in `Scalar` order; flags (len(Flag),) int64 in `Flag`
    order; mount_xy_m (6, 2) in `Wheel` order (zeros when the params have none and force
    feedback is off); k5_table (m,) the fuzzy table's values (empty for a fixed k5).
    """

    scalars: np.ndarray
    flags: np.ndarray
    mount_xy_m: np.ndarray
    k5_table: np.ndarray


def controller_arrays(config: ControllerConfig, params: ModelParams) -> ControllerArrays:
    """Flatten the configuration and the model parameters for `replay_torques`."""
    s = np.zeros(len(Scalar))
    s[Scalar.K1], s[Scalar.K2], s[Scalar.K3] = config.k1, config.k2, config.k3
    s[Scalar.K4], s[Scalar.SIGMA1], s[Scalar.SIGMA2] = config.k4, config.sigma1, config.sigma2
    fuzzy = isinstance(config.k5, str)
    s[Scalar.K5_FIXED] = 0.0 if fuzzy else float(config.k5)
    s[Scalar.RATE_HZ] = config.rate_hz
    s[Scalar.COM_MIN_WEIGHT_N] = config.com_min_weight_n
    s[Scalar.FILTER_S] = config.dissipative_filter_s
    s[Scalar.LIMIT_NM] = (
        params.max_torque_nm if config.max_torque_nm is None else config.max_torque_nm
    )
    s[Scalar.WHEEL_RADIUS_M] = params.wheel_radius_m
    s[Scalar.TRACK_M] = params.track_m
    s[Scalar.PLATFORM_MASS_KG] = params.platform_mass_kg
    s[Scalar.COM_X_M], s[Scalar.COM_Y_M] = params.com_x_m, params.com_y_m
    s[Scalar.PLATFORM_YAW_INERTIA_KGM2] = params.platform_yaw_inertia_kgm2
    s[Scalar.WHEEL_MASS_KG] = params.wheel_mass_kg
    s[Scalar.WHEEL_SPIN_INERTIA_KGM2] = params.wheel_spin_inertia_kgm2
    s[Scalar.WHEEL_YAW_INERTIA_KGM2] = params.wheel_yaw_inertia_kgm2
    s[Scalar.GRAVITY_MPS2] = params.gravity_mps2
    s[Scalar.DRIVE_FRICTION] = params.drive_friction
    table = np.zeros(0)
    if fuzzy:
        # build_table is cached per FuzzySets: the very table the config's k5_of uses
        t = build_table(config.fuzzy_sets)
        s[Scalar.TABLE_LO], s[Scalar.TABLE_HI], s[Scalar.TABLE_INV_STEP] = t.lo, t.hi, t.inv_step
        table = np.array(t.values, dtype=np.float64)
    flags = np.zeros(len(Flag), dtype=np.int64)
    flags[Flag.FORCE_FEEDBACK] = bool(config.force_feedback)
    flags[Flag.ANTI_WINDUP] = bool(config.anti_windup)
    flags[Flag.COM_FROM_MOUNT_TORQUES] = bool(config.com_from_mount_torques)
    flags[Flag.FUZZY] = fuzzy
    if params.mount_xy_m:
        mounts = np.array(params.mount_xy_m, dtype=np.float64).reshape(6, 2)
    elif config.force_feedback:
        raise ValueError("ModelParams.mount_xy_m is empty: force feedback needs the six mounts")
    else:
        mounts = np.zeros((6, 2))
    return ControllerArrays(scalars=s, flags=flags, mount_xy_m=mounts, k5_table=table)


@numba.njit(nogil=True, cache=True)
def _remainder(x: float, y: float) -> float:
    """CPython's m_remainder (Modules/mathmodule.c) for finite x, y != 0: exact, as IEEE's."""
    absx = abs(x)
    absy = abs(y)
    m = np.fmod(absx, absy)
    c = absy - m
    if m < c:
        r = m
    elif m > c:
        r = -c
    else:
        r = m - 2.0 * np.fmod(0.5 * (absx - m), absy)
    return math.copysign(1.0, x) * r


@numba.njit(nogil=True, cache=True)
def _sign(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@numba.njit(nogil=True, cache=True)
def _clip(x: float, lo: float, hi: float) -> float:
    """Python's min(max(x, lo), hi): max keeps x unless lo > x; min keeps it unless hi < it."""
    if lo > x:
        x = lo
    if hi < x:
        x = hi
    return x


@numba.njit(nogil=True, cache=True)
def _kernel(
    t_s: np.ndarray,
    pose: np.ndarray,
    twist: np.ndarray,
    forces: np.ndarray,
    mtorques: np.ndarray,
    ref: np.ndarray,
    sc: np.ndarray,
    flags: np.ndarray,
    mounts: np.ndarray,
    table: np.ndarray,
    have_forces: bool,
    torques: np.ndarray,
    diags: np.ndarray,
    state: np.ndarray,
) -> tuple[int, int]:
    two_pi = 2.0 * math.pi
    k1, k2, k3, k4 = sc[0], sc[1], sc[2], sc[3]
    sigma1, sigma2, k5_fixed, rate_hz = sc[4], sc[5], sc[6], sc[7]
    com_min_weight, filter_s, limit = sc[8], sc[9], sc[10]
    r, d, m_p, com_x, com_y = sc[11], sc[12], sc[13], sc[14], sc[15]
    plat_izz, wheel_mass, wheel_spin, wheel_yaw = sc[16], sc[17], sc[18], sc[19]
    gravity, drive_friction = sc[20], sc[21]
    t_lo, t_hi, t_inv = sc[22], sc[23], sc[24]
    force_feedback = flags[0] != 0 and have_forces
    anti_windup = flags[1] != 0
    use_torques = flags[2] != 0
    fuzzy = flags[3] != 0
    n_table = table.shape[0]

    # ControllerState in `State` order (saturated as 0.0 / 1.0); written back at the end
    st_t, st_iv, st_iw, st_vc, st_wc = state[0], state[1], state[2], state[3], state[4]
    st_tau1, st_tau2, st_sat = state[5], state[6], state[7] != 0.0
    st_v, st_w, st_fx, st_nz = state[8], state[9], state[10], state[11]
    failed, code = -1, 0

    for i in range(t_s.shape[0]):
        t = t_s[i]
        x, y, yaw = pose[i, 0], pose[i, 1], pose[i, 2]
        v, w = twist[i, 0], twist[i, 1]
        ref_x, ref_y, ref_yaw = ref[i, 0], ref[i, 1], ref[i, 2]
        v_r, w_r, ref_vd, ref_wd = ref[i, 3], ref[i, 4], ref[i, 5], ref[i, 6]

        # kinematic level, eq. 5.4 (Kanayama 1990's body-frame error)
        if math.isinf(yaw):
            failed, code = i, 1
            break
        c = math.cos(yaw)
        s = math.sin(yaw)
        dx = ref_x - x
        dy = ref_y - y
        e_x = c * dx + s * dy
        e_y = c * dy - s * dx
        diff = ref_yaw - yaw
        if math.isinf(diff):
            failed, code = i, 1
            break
        e_yaw = diff if math.isnan(diff) else _remainder(diff, two_pi)
        v_cmd = v_r * math.cos(e_yaw) + k1 * e_x
        w_cmd = w_r + v_r * (k2 * e_y + k3 * math.sin(e_yaw))

        nominal_dt = 1.0 / rate_hz
        dt = t - st_t
        if dt > 0.0 and dt < 10.0 * nominal_dt:
            a_v = (v_cmd - st_vc) / dt
            a_w = (w_cmd - st_wc) / dt
        else:
            dt = nominal_dt
            a_v = ref_vd
            a_w = ref_wd

        dt_meas = t - st_t if math.isfinite(st_v) else 0.0
        if not dt_meas < 10.0 * nominal_dt:
            dt_meas = 0.0

        # sliding surface, eq. 5.5
        e_v = v_cmd - v
        e_w = w_cmd - w
        if anti_windup and st_sat:
            i_v = st_iv
            i_w = st_iw
        else:
            i_v = st_iv + e_v * dt
            i_w = st_iw + e_w * dt
        s_v = e_v + k4 * i_v
        s_w = e_w + k4 * i_w
        if fuzzy:  # sim.fuzzy.FuzzyTable.__call__
            if e_v <= t_lo:
                k5 = table[0]
            elif e_v >= t_hi:
                k5 = table[n_table - 1]
            else:
                pos = (e_v - t_lo) * t_inv
                if math.isnan(pos):
                    failed, code = i, 2
                    break
                j = int(pos)
                if j >= n_table - 1:
                    k5 = table[n_table - 1]
                else:
                    frac = pos - j
                    v0 = table[j]
                    k5 = v0 + frac * (table[j + 1] - v0)
        else:
            k5 = k5_fixed

        acc_v = a_v + k4 * e_v + k5 * sigma1 * _sign(s_v)
        acc_w = a_w + k4 * e_w + k5 * sigma2 * _sign(s_w)

        tau1_prev = st_tau1
        tau2_prev = st_tau2
        fx = 0.0
        nz = 0.0
        if force_feedback:
            weight = 0.0
            moment_y = 0.0
            if not use_torques:
                moment_x = tau1_prev + tau2_prev
                for j in range(6):
                    fz = forces[i, j, 2]
                    weight += fz
                    moment_x += mounts[j, 0] * fz
                    moment_y += mounts[j, 1] * fz
            else:
                moment_x = 0.0
                for j in range(6):
                    fz = forces[i, j, 2]
                    weight += fz
                    moment_x += mounts[j, 0] * fz - mtorques[i, j, 1]
                    moment_y += mounts[j, 1] * fz + mtorques[i, j, 0]
            if weight > com_min_weight:
                b = moment_x / weight
                a = moment_y / weight
            else:
                b = com_x
                a = com_y
            for j in range(2, 6):  # the casters, Wheel order
                fx += forces[i, j, 0]
                nz += mounts[j, 0] * forces[i, j, 1] - mounts[j, 1] * forces[i, j, 0]
            if dt_meas > 0.0:
                a_lin = (v - st_v) / dt_meas
                a_ang = (w - st_w) / dt_meas
            else:
                a_lin = 0.0
                a_ang = 0.0
            m_wheel = wheel_mass + wheel_spin / (r * r)
            g_wheel = wheel_mass * gravity
            for j in range(2):  # right (tau1, +1), left (tau2, -1)
                tau_prev = tau1_prev if j == 0 else tau2_prev
                sgn = 1.0 if j == 0 else -1.0
                a_wheel = a_lin + sgn * 0.5 * d * a_ang
                f_d = tau_prev / r - forces[i, j, 0] - m_wheel * a_wheel
                load = forces[i, j, 2] + g_wheel
                if 0.0 > load:  # Python's max(load, 0.0)
                    load = 0.0
                grip = drive_friction * load
                f_d = _clip(f_d, -grip, grip)
                fx -= f_d
                nz += mounts[j, 1] * f_d
            if not math.isfinite(fx + nz):
                fx = 0.0
                nz = 0.0
            if filter_s > 0.0 and math.isfinite(st_t):
                alpha = dt / (filter_s + dt)
                fx = st_fx + alpha * (fx - st_fx)
                nz = st_nz + alpha * (nz - st_nz)
        else:
            b = 0.0
            a = 0.0

        c_half = 0.5 * d
        m_tot = m_p + 2.0 * wheel_mass
        i_o = plat_izz + m_p * (a * a + b * b) + 2.0 * (wheel_yaw + wheel_mass * c_half * c_half)
        m_vw = -m_p * a
        k_conv = m_p * b * w
        f_v = m_tot * acc_v + m_vw * acc_w - k_conv * w - fx
        n_w = m_vw * acc_v + i_o * acc_w + k_conv * v - nz
        spin1 = (acc_v + c_half * acc_w) / r
        spin2 = (acc_v - c_half * acc_w) / r
        tau1 = 0.5 * r * f_v + r / d * n_w + wheel_spin * spin1
        tau2 = 0.5 * r * f_v - r / d * n_w + wheel_spin * spin2

        out1 = _clip(tau1, -limit, limit)
        out2 = _clip(tau2, -limit, limit)
        saturated = out1 != tau1 or out2 != tau2

        st_t, st_iv, st_iw, st_vc, st_wc = t, i_v, i_w, v_cmd, w_cmd
        st_tau1, st_tau2, st_sat, st_v, st_w, st_fx, st_nz = (
            out1, out2, saturated, v, w, fx, nz
        )  # fmt: skip
        torques[i, 0] = out1
        torques[i, 1] = out2
        diags[0, i], diags[1, i], diags[2, i], diags[3, i] = e_x, e_y, e_yaw, v_cmd
        diags[4, i], diags[5, i], diags[6, i], diags[7, i] = w_cmd, e_v, e_w, s_v
        diags[8, i], diags[9, i], diags[10, i], diags[11, i] = s_w, k5, b, a
        diags[12, i] = 0.5 * r * fx + r / d * nz
        diags[13, i] = 0.5 * r * fx - r / d * nz
        diags[14, i], diags[15, i] = tau1, tau2
    state[0], state[1], state[2], state[3], state[4] = st_t, st_iv, st_iw, st_vc, st_wc
    state[5], state[6], state[7] = st_tau1, st_tau2, 1.0 if st_sat else 0.0
    state[8], state[9], state[10], state[11] = st_v, st_w, st_fx, st_nz
    return failed, code


def replay_torques(
    t_s: np.ndarray,
    pose_xy_yaw: np.ndarray,
    twist_v_w: np.ndarray,
    mount_force_n: np.ndarray | None,
    mount_torque_nm: np.ndarray | None,
    ref: np.ndarray,
    arrays: ControllerArrays,
) -> tuple[np.ndarray, np.ndarray]:
    """The controller from `initial_state` over n control steps: the torques and diagnostics
    a loop of `controller_step` gives (the same floats; tests/sim/test_control_compiled.py).

    Parameters
    ----------
    t_s : (n,) loop clock, s. pose_xy_yaw : (n, 3) odom. twist_v_w : (n, 2) of o' in
        base_link. mount_force_n : (n, 6, 3) `Wheel` order, base_link axes (None: the step's
        `mount_forces_n=None`, no force feedback). mount_torque_nm : (n, 6, 3), read only
        when the configuration has `com_from_mount_torques` (None is then an error).
    ref : (n, 7) in `sim.replay_inputs.REFERENCE_COLUMNS` order.
    arrays : `controller_arrays(config, params)`.

    Returns
    -------
    torques_nm : (n, 2) [right, left], clipped to the motor limit.
    diagnostics : (n, len(DIAGNOSTIC_COLUMNS)) in `sim.control.DIAGNOSTIC_COLUMNS` order,
        Fortran-ordered (each signal contiguous, as a DataFrame's block wants it).
    """
    n = t_s.shape[0]
    have_forces = mount_force_n is not None
    use_torques = bool(arrays.flags[Flag.COM_FROM_MOUNT_TORQUES])
    if use_torques and have_forces and bool(arrays.flags[Flag.FORCE_FEEDBACK]):
        if mount_torque_nm is None:
            raise ValueError("com_from_mount_torques needs the mount torques (n, 6, 3)")
        mtorques = np.asarray(mount_torque_nm, dtype=np.float64)
    else:
        mtorques = np.zeros((0, 6, 3))
    # any layout (the replay's are transposed views): numba compiles one loop per layout
    forces = np.asarray(mount_force_n, dtype=np.float64) if have_forces else np.zeros((0, 6, 3))
    torques = np.empty((n, 2))
    diags = np.empty((N_DIAGNOSTICS, n))  # one row per signal: handed on as its (n, k) view
    index, code = _kernel(
        np.ascontiguousarray(t_s, dtype=np.float64),
        np.ascontiguousarray(pose_xy_yaw, dtype=np.float64),
        np.ascontiguousarray(twist_v_w, dtype=np.float64),
        forces,
        mtorques,
        np.ascontiguousarray(ref, dtype=np.float64),
        arrays.scalars,
        arrays.flags,
        arrays.mount_xy_m,
        arrays.k5_table,
        have_forces,
        torques,
        diags,
        state_array(ControllerState()),
    )
    if code != _OK:
        raise ValueError(f"controller step {index} (t = {t_s[index]!r} s): {_ERRORS[code]}")
    return torques, diags.T


class CompiledStep:
    """`sim.control.controller_step` one step at a time through the compiled kernel: the
    simulate loop's controller (about a third of the Python step's time, the same floats).

    Carries the controller state between calls as the kernel's state array (`state`, in
    `State` order; `initial_state` to start). The inputs are copied into one-row buffers of
    fixed types, so every call runs the one compiled specialisation `amr-tool precompile`
    caches.
    """

    def __init__(self, config: ControllerConfig, params: ModelParams) -> None:
        self.arrays = controller_arrays(config, params)
        self._use_torques = bool(config.com_from_mount_torques and config.force_feedback)
        self.state = state_array(ControllerState())
        self._t = np.zeros(1)
        self._pose = np.zeros((1, 3))
        self._twist = np.zeros((1, 2))
        self._forces = np.zeros((1, 6, 3))
        self._mtorques = np.zeros((1 if self._use_torques else 0, 6, 3))
        self._ref = np.zeros((1, 7))
        self._torques = np.zeros((1, 2))
        self._diags = np.zeros((N_DIAGNOSTICS, 1))

    def step(
        self,
        t_s: float,
        pose_xy_yaw: np.ndarray,
        twist_v_w: np.ndarray,
        mount_force_n: np.ndarray,
        ref_row: np.ndarray,
        mount_torque_nm: np.ndarray | None = None,
    ) -> tuple[np.ndarray, list[float]]:
        """One step of `controller_step` with the mount forces given (6, 3) and, when the
        config has `com_from_mount_torques` with force feedback, the mount torques (6, 3).

        Returns the clipped torques (2,) [right, left] in N m and the step's diagnostics as
        floats in `DIAGNOSTIC_COLUMNS` order. Where `controller_step` raises, raises
        ValueError and leaves `state` as it was before the step.
        """
        self._t[0] = t_s
        self._pose[0] = pose_xy_yaw
        self._twist[0] = twist_v_w
        self._forces[0] = mount_force_n
        if self._use_torques:
            if mount_torque_nm is None:
                raise ValueError("com_from_mount_torques needs the mount torques (6, 3)")
            self._mtorques[0] = mount_torque_nm
        self._ref[0] = ref_row
        a = self.arrays
        _, code = _kernel(
            self._t,
            self._pose,
            self._twist,
            self._forces,
            self._mtorques,
            self._ref,
            a.scalars,
            a.flags,
            a.mount_xy_m,
            a.k5_table,
            True,
            self._torques,
            self._diags,
            self.state,
        )
        if code != _OK:
            raise ValueError(f"controller step at t = {t_s!r} s: {_ERRORS[code]}")
        return self._torques[0].copy(), self._diags[:, 0].tolist()

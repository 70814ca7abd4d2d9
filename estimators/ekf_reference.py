"""The EKF's reference implementation: the model functions, filterpy's filter and a numpy smoother.

`predict_state`, `predict_jacobian`, `process_noise` and `measure` are the one definition of the
model both implementations follow (the compiled kernels of `ekf_compiled` write the same
expressions as loops). `run_reference` runs them on filterpy's ExtendedKalmanFilter and
`rts_smooth_reference` smooths in numpy, keeping every posterior: slow, and what the tests and
analyze's `--reference-ekf` compare the compiled path with.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from amr_tool.datasets.frames import wrap_rad
from amr_tool.estimators.ekf_compiled import Param, Sensor, State
from amr_tool.estimators.ekf_prepare import MEASUREMENT_DOF, Events, FilterSetup


@dataclass(frozen=True, slots=True, kw_only=True)
class FilterRun:
    """Filter output at every event.

    t_ns (N,); x (N, n) posterior; P (N, n, n) posterior covariance; dt_s (N,) interval from
    the previous event; nis (N,); accepted (N,) bool (False: rejected by the gate).
    """

    t_ns: np.ndarray
    kind: np.ndarray
    x: np.ndarray
    P: np.ndarray
    dt_s: np.ndarray
    nis: np.ndarray
    accepted: np.ndarray


@dataclass(frozen=True, slots=True, kw_only=True)
class SmootherRun:
    """RTS smoother output: t_ns (N,), x (N, n), P (N, n, n)."""

    t_ns: np.ndarray
    x: np.ndarray
    P: np.ndarray


# --- model: the one definition both implementations follow ------------------------------------


def predict_state(x: np.ndarray, dt_s: float, travel_scale_idx: int = -1) -> np.ndarray:
    """Unicycle, constant v and omega over dt, midpoint heading (second order); shape (n,).

    travel_scale_idx : index of the radius scale k when it is "unobserved" (`FilterSetup.
        travel_scale_idx`): the state v is then the nominal-radius encoder speed and the
        distance travelled is k v dt. -1: v is the speed itself.
    """
    out = x.copy()
    heading = x[State.YAW_RAD] + 0.5 * x[State.OMEGA_RADPS] * dt_s
    v = x[State.V_MPS] * (x[travel_scale_idx] if travel_scale_idx >= 0 else 1.0)
    out[State.X_M] = x[State.X_M] + v * dt_s * np.cos(heading)
    out[State.Y_M] = x[State.Y_M] + v * dt_s * np.sin(heading)
    out[State.YAW_RAD] = x[State.YAW_RAD] + x[State.OMEGA_RADPS] * dt_s
    return out


def predict_jacobian(x: np.ndarray, dt_s: float, travel_scale_idx: int = -1) -> np.ndarray:
    """d predict_state / d x, shape (n, n)."""
    n = x.shape[0]
    F = np.eye(n)
    heading = x[State.YAW_RAD] + 0.5 * x[State.OMEGA_RADPS] * dt_s
    c, s = np.cos(heading), np.sin(heading)
    k = x[travel_scale_idx] if travel_scale_idx >= 0 else 1.0
    v = k * x[State.V_MPS]
    F[State.X_M, State.YAW_RAD] = -v * dt_s * s
    F[State.X_M, State.V_MPS] = k * dt_s * c
    F[State.X_M, State.OMEGA_RADPS] = -v * dt_s * s * 0.5 * dt_s
    F[State.Y_M, State.YAW_RAD] = v * dt_s * c
    F[State.Y_M, State.V_MPS] = k * dt_s * s
    F[State.Y_M, State.OMEGA_RADPS] = v * dt_s * c * 0.5 * dt_s
    F[State.YAW_RAD, State.OMEGA_RADPS] = dt_s
    if travel_scale_idx >= 0:
        F[State.X_M, travel_scale_idx] = x[State.V_MPS] * dt_s * c
        F[State.Y_M, travel_scale_idx] = x[State.V_MPS] * dt_s * s
    return F


def process_noise(setup: FilterSetup, dt_s: float) -> np.ndarray:
    """Q for an interval dt: random walks of v, omega, bias and the scales, shape (n, n)."""
    p = setup.params
    Q = np.zeros((setup.n, setup.n))
    Q[State.V_MPS, State.V_MPS] = p[Param.ACCEL_PSD_M2PS3] * dt_s
    Q[State.OMEGA_RADPS, State.OMEGA_RADPS] = p[Param.YAW_ACCEL_PSD_RAD2PS3] * dt_s
    Q[State.GYRO_BIAS_RADPS, State.GYRO_BIAS_RADPS] = p[Param.GYRO_BIAS_PSD_RAD2PS3] * dt_s
    if setup.idx_radius >= 0:
        Q[setup.idx_radius, setup.idx_radius] = p[Param.RADIUS_SCALE_PSD_1PS] * dt_s
    if setup.idx_track >= 0:
        Q[setup.idx_track, setup.idx_track] = p[Param.TRACK_SCALE_PSD_1PS] * dt_s
    return Q


def measure(setup: FilterSetup, kind: int, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Predicted measurement h(x) (m,) and its Jacobian H (m, n) for a `Sensor` kind."""
    n = setup.n
    if kind == Sensor.GYRO:
        H = np.zeros((1, n))
        H[0, State.OMEGA_RADPS] = 1.0
        H[0, State.GYRO_BIAS_RADPS] = 1.0
        return np.array([x[State.OMEGA_RADPS] + x[State.GYRO_BIAS_RADPS]]), H
    if kind == Sensor.ODOM_TWIST:
        H = np.zeros((2, n))
        H[0, State.V_MPS] = 1.0
        H[1, State.OMEGA_RADPS] = 1.0
        return np.array([x[State.V_MPS], x[State.OMEGA_RADPS]]), H
    if kind in (Sensor.ODOM_SPEED, Sensor.ODOM_YAW_RATE, Sensor.IMU_YAW):
        H = np.zeros((1, n))
        state = {
            Sensor.ODOM_SPEED: State.V_MPS,
            Sensor.ODOM_YAW_RATE: State.OMEGA_RADPS,
            Sensor.IMU_YAW: State.YAW_RAD,
        }[Sensor(kind)]
        H[0, state] = 1.0
        return np.array([x[state]]), H
    r0, c0 = setup.params[Param.WHEEL_RADIUS_M], setup.params[Param.HALF_TRACK_M]
    # Unobserved radius scale: the encoders measure the nominal-radius speed v (the state).
    observed = setup.idx_radius >= 0 and setup.travel_scale_idx < 0
    kr = x[setup.idx_radius] if observed else 1.0
    kt = x[setup.idx_track] if setup.idx_track >= 0 else 1.0
    r, c = r0 * kr, c0 * kt
    v, w = x[State.V_MPS], x[State.OMEGA_RADPS]
    if kind in (Sensor.ENC_SPEED, Sensor.ENC_YAW_RATE):
        # The decorrelated components: half sum v / r and half difference omega c / r.
        H = np.zeros((1, n))
        if kind == Sensor.ENC_SPEED:
            h1 = v / r
            H[0, State.V_MPS] = 1.0 / r
        else:
            h1 = w * c / r
            H[0, State.OMEGA_RADPS] = c / r
            if setup.idx_track >= 0:
                H[0, setup.idx_track] = w * c0 / r
        if observed:
            H[0, setup.idx_radius] = -h1 / kr
        return np.array([h1]), H
    # Right wheel faster -> positive yaw, wheel 1 right (docs/PHYSICS_NOTES.md, "Conventions");
    # the thesis's eq. 3.6 with its yaw terms restored ("Kinematics (chapter 3)").
    h = np.array([(v + w * c) / r, (v - w * c) / r])
    H = np.zeros((2, n))
    H[0, State.V_MPS] = 1.0 / r
    H[1, State.V_MPS] = 1.0 / r
    H[0, State.OMEGA_RADPS] = c / r
    H[1, State.OMEGA_RADPS] = -c / r
    if observed:
        H[0, setup.idx_radius] = -h[0] / kr
        H[1, setup.idx_radius] = -h[1] / kr
    if setup.idx_track >= 0:
        H[0, setup.idx_track] = w * c0 / r
        H[1, setup.idx_track] = -w * c0 / r
    return h, H


def gate_of(setup: FilterSetup, kind: int) -> float:
    """The NIS gate of a measurement kind: its dimension's, the encoder components' own."""
    p = setup.params
    if MEASUREMENT_DOF[Sensor(kind)] == 2:
        return float(p[Param.GATE_2DOF])
    if kind == Sensor.GYRO:
        return float(p[Param.GATE_1DOF])
    return float(p[Param.GATE_ENC_1DOF])  # the other 1-dof kinds: gate_probability at 1 dof


def residual(kind: int, z: np.ndarray, h: np.ndarray) -> np.ndarray:
    """z - h; for the IMU yaw wrapped to [-pi, pi) (`datasets.frames.wrap_rad`)."""
    y = z - h
    if kind == Sensor.IMU_YAW:
        y = wrap_rad(y)
    return np.asarray(y)


def streak_age_s(setup: FilterSetup, events: Events, accepted: np.ndarray, k: int) -> float:
    """Age (s) at event k of the rejected ENCODERS events just before it (back to the last
    accepted one; 0.0 when there are none), inf when older than `Param.FALLBACK_STREAK_S`."""
    limit_s = float(setup.params[Param.FALLBACK_STREAK_S])
    enc = np.flatnonzero(events.kind[:k] == Sensor.ENCODERS)
    ok = enc[accepted[enc]]
    streak = enc[enc > ok[-1]] if ok.size else enc
    if not streak.size:
        return 0.0
    age = (int(events.t_ns[k]) - int(events.t_ns[streak[0]])) * 1e-9
    return np.inf if limit_s > 0.0 and age > limit_s else age


def wheel_fallback(
    setup: FilterSetup, kind: int, y: np.ndarray, S: np.ndarray, young: bool = True
) -> int:
    """For a gated 2-dof ENCODERS event: the wheel (0 right, 1 left) fused alone, the one
    whose 1-dof NIS passes the fallback's gate (the smaller when both do), in a rejection
    streak that is still young
    (`streak_age_s` finite), or -1 (none, or no fallback)."""
    if kind != Sensor.ENCODERS or not setup.params[Param.WHEEL_FALLBACK] > 0.0 or not young:
        return -1
    g1 = setup.params[Param.WHEEL_FALLBACK]
    q0, q1 = y[0] ** 2 / S[0, 0], y[1] ** 2 / S[1, 1]
    if q0 <= g1 and (q0 <= q1 or q1 > g1):
        return 0
    return 1 if q1 <= g1 else -1


# --- the reference implementation: filterpy ----------------------------------------------------


def run_reference(events: Events, setup: FilterSetup) -> FilterRun:
    """The filter on filterpy's ExtendedKalmanFilter (slow: ~50 µs a step). The tested reference."""
    from filterpy.kalman import ExtendedKalmanFilter

    n, N = setup.n, len(events)
    ekf = ExtendedKalmanFilter(dim_x=n, dim_z=2)
    dt_holder = [0.0]

    ik = setup.travel_scale_idx

    def predict_x(u: Any = 0) -> None:
        ekf.x = predict_state(ekf.x[:, 0], dt_holder[0], ik)[:, None]

    ekf.predict_x = predict_x
    ekf.x = setup.x0.copy()[:, None]
    ekf.P = setup.P0.copy()
    xs = np.empty((N, n))
    Ps = np.empty((N, n, n))
    dts = np.zeros(N)
    nis = np.zeros(N)
    accepted = np.ones(N, dtype=bool)
    t_prev = events.t_ns[0] if N else 0
    for k in range(N):
        dt = (int(events.t_ns[k]) - int(t_prev)) * 1e-9
        t_prev = events.t_ns[k]
        dts[k] = dt
        if dt > 0.0:
            ekf.F = predict_jacobian(ekf.x[:, 0], dt, ik)
            ekf.Q = process_noise(setup, dt)
            dt_holder[0] = dt
            ekf.predict()
        kind = int(events.kind[k])
        m = MEASUREMENT_DOF[Sensor(kind)]
        z = events.z[k, :m][:, None]
        R = np.diag(events.r_var[k, :m])
        h, H = measure(setup, kind, ekf.x[:, 0])
        y = residual(kind, z, h[:, None])
        S = H @ ekf.P @ H.T + R
        nis[k] = float(y[:, 0] @ np.linalg.solve(S, y[:, 0]))
        rows = slice(0, m)
        if nis[k] > gate_of(setup, kind):
            accepted[k] = False
            age = streak_age_s(setup, events, accepted, k) if kind == Sensor.ENCODERS else np.inf
            pick = wheel_fallback(setup, kind, y[:, 0], S, age < np.inf)
            rows = slice(pick, pick + 1) if pick >= 0 else slice(0, 0)
        if rows.stop > rows.start:
            ekf.dim_z = rows.stop - rows.start
            ekf.update(
                z[rows],
                lambda x, kind, rows: measure(setup, kind, x[:, 0])[1][rows],
                lambda x, kind, rows: measure(setup, kind, x[:, 0])[0][rows][:, None],
                R=R[rows, rows],
                args=(kind, rows),
                hx_args=(kind, rows),
                residual=lambda a, b, kind=kind: residual(kind, a, b),
            )
        xs[k] = ekf.x[:, 0]
        Ps[k] = ekf.P
    return FilterRun(
        t_ns=events.t_ns, kind=events.kind, x=xs, P=Ps, dt_s=dts, nis=nis, accepted=accepted
    )


def rts_smooth_reference(run: FilterRun, setup: FilterSetup) -> SmootherRun:
    """Backward RTS pass in numpy, over linearisations recomputed from the stored posteriors."""
    N = run.x.shape[0]
    xs = run.x.copy()
    Ps = run.P.copy()
    for k in range(N - 2, -1, -1):
        dt = run.dt_s[k + 1]
        F = predict_jacobian(run.x[k], dt, setup.travel_scale_idx)
        x_prior = predict_state(run.x[k], dt, setup.travel_scale_idx)
        P_prior = F @ run.P[k] @ F.T + process_noise(setup, dt)
        C = run.P[k] @ F.T @ np.linalg.inv(P_prior)
        xs[k] = run.x[k] + C @ (xs[k + 1] - x_prior)
        Ps[k] = run.P[k] + C @ (Ps[k + 1] - P_prior) @ C.T
    return SmootherRun(t_ns=run.t_ns, x=xs, P=Ps)

"""The EKF's layouts and its compiled (numba) kernels: the model of `ekf_reference.py` as loops.

numba's `@` on small matrices goes through BLAS, far slower than loops at n <= 8
(docs/PHYSICS_NOTES.md, "Libraries"), so every product here is written out. Equality with the
filterpy reference (`ekf_reference.run_reference`, `ekf_reference.rts_smooth_reference`) is
tested to 1e-9 for every state layout (tests/estimators/test_ekf.py).

The layouts (`State`, `Sensor`, `Param`) are defined here, next to the kernels, because numba
freezes a kernel's globals into the cached machine code and keys that cache on the kernel's
own source file: a layout defined in another module could change while the cached kernels
kept the old indices.

Copies between arrays are element loops, not slice assignments (`x[:] = xn`): numba 0.68
compiles a formatted shape-mismatch message (str, join) into every array-valued slice
assignment, which was 7 of the 13 s CPU of `filter_range`'s first compile
(docs/PERFORMANCE.md, "First run"); the loops copy the same values.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np
from numba import njit


class State(IntEnum):
    """EKF state layout; names (lower case) are the output columns.

    The first `CORE_STATES` are always present; the scales follow only when enabled, in this
    order (their indices: `ekf_prepare.FilterSetup.idx_radius`, `idx_track`).
    """

    X_M = 0
    Y_M = 1
    YAW_RAD = 2
    V_MPS = 3
    OMEGA_RADPS = 4
    GYRO_BIAS_RADPS = 5
    RADIUS_SCALE = 6
    TRACK_SCALE = 7


CORE_STATES = int(State.GYRO_BIAS_RADPS) + 1


class Sensor(IntEnum):
    """Measurement kinds, in the `ekf_prepare.Events.kind` column."""

    ENCODERS = 0  # both wheel rates, one 2-dof measurement ("joint" encoder fusion)
    GYRO = 1
    ODOM_TWIST = 2
    ENC_SPEED = 3  # the wheel rates' half sum (wR + wL) / 2 = v / r, 1 dof
    ENC_YAW_RATE = 4  # their half difference (wR - wL) / 2 = omega c / r, 1 dof
    ODOM_SPEED = 5  # the odometry twist's linear x (m/s), 1 dof ("components" twist fusion)
    ODOM_YAW_RATE = 6  # the odometry twist's angular z (rad/s), 1 dof
    IMU_YAW = 7  # the IMU orientation's yaw (rad), 1 dof, innovation wrapped to [-pi, pi)


class Param(IntEnum):
    """Layout of `ekf_prepare.FilterSetup.params`, the numbers the filter and smoother read."""

    WHEEL_RADIUS_M = 0
    HALF_TRACK_M = 1
    ACCEL_PSD_M2PS3 = 2  # random walk of v
    YAW_ACCEL_PSD_RAD2PS3 = 3  # random walk of omega
    GYRO_BIAS_PSD_RAD2PS3 = 4
    TRACK_SCALE_PSD_1PS = 5
    GATE_1DOF = 6  # NIS gate of a 1-dof measurement (the gyro's), inf: no gate
    GATE_2DOF = 7  # NIS gate of a 2-dof measurement (encoders, odometry twist)
    RADIUS_UNOBSERVED = 8  # 1.0: the radius scale scales the travel, not the encoder model
    RADIUS_SCALE_PSD_1PS = 9
    GATE_ENC_1DOF = 10  # NIS gate of one encoder component (ENC_SPEED, ENC_YAW_RATE)
    WHEEL_FALLBACK = 11  # > 0: a gated 2-dof ENCODERS event fuses a wheel whose NIS is below it
    FALLBACK_STREAK_S = 12  # the fallback only while the rejection streak is this young (s)


# The layouts as plain ints: compile-time constants in the kernels.
X, Y, YAW = int(State.X_M), int(State.Y_M), int(State.YAW_RAD)
V, W, B = int(State.V_MPS), int(State.OMEGA_RADPS), int(State.GYRO_BIAS_RADPS)
GYRO, ODOM_TWIST = int(Sensor.GYRO), int(Sensor.ODOM_TWIST)
ENC_SPEED, ENC_YAW_RATE = int(Sensor.ENC_SPEED), int(Sensor.ENC_YAW_RATE)
_RADIUS, _HALF_TRACK = int(Param.WHEEL_RADIUS_M), int(Param.HALF_TRACK_M)
_ACCEL_PSD, _YAW_ACCEL_PSD = int(Param.ACCEL_PSD_M2PS3), int(Param.YAW_ACCEL_PSD_RAD2PS3)
_BIAS_PSD, _TRACK_PSD = int(Param.GYRO_BIAS_PSD_RAD2PS3), int(Param.TRACK_SCALE_PSD_1PS)
_GATE_1DOF, _GATE_2DOF = int(Param.GATE_1DOF), int(Param.GATE_2DOF)
_UNOBSERVED, _RADIUS_PSD = int(Param.RADIUS_UNOBSERVED), int(Param.RADIUS_SCALE_PSD_1PS)
_GATE_ENC_1DOF, _WHEEL_FALLBACK = int(Param.GATE_ENC_1DOF), int(Param.WHEEL_FALLBACK)
_STREAK_S = int(Param.FALLBACK_STREAK_S)
ENCODERS = int(Sensor.ENCODERS)
ODOM_SPEED, ODOM_YAW_RATE = int(Sensor.ODOM_SPEED), int(Sensor.ODOM_YAW_RATE)
IMU_YAW = int(Sensor.IMU_YAW)


@njit(cache=True, nogil=True, inline="always")
def _streak_age_s(
    k: int, t_ns: np.ndarray, kind: np.ndarray, acc: np.ndarray, limit_s: float
) -> float:
    """Age (s) at event k of the streak of rejected ENCODERS events just before it (0.0 when
    the last ENCODERS event was accepted), or inf once it is older than limit_s (> 0).

    Walks back through `acc` (indexed by event and filled by the filter's earlier events, so
    the same in every block of `ekf.run_lean`) to the last accepted ENCODERS event, stopping
    at the first rejected one older than limit_s (no limit when limit_s <= 0)."""
    limit_ns = limit_s * 1e9 if limit_s > 0.0 else np.inf
    age_ns = 0.0
    j = k - 1
    while j >= 0:
        if kind[j] == ENCODERS:
            if acc[j]:
                break
            age_ns = float(t_ns[k] - t_ns[j])
            if age_ns > limit_ns:
                return np.inf
        j -= 1
    return age_ns * 1e-9


@njit(cache=True, nogil=True, inline="always")
def _jacobian(x: np.ndarray, dt: float, F: np.ndarray, ik: int) -> None:
    """ik: the radius-scale index when it scales the travel (unobserved mode), else -1."""
    n = x.shape[0]
    for i in range(n):
        for j in range(n):
            F[i, j] = 0.0
        F[i, i] = 1.0
    heading = x[YAW] + 0.5 * x[W] * dt
    c, s = np.cos(heading), np.sin(heading)
    k = x[ik] if ik >= 0 else 1.0
    v = k * x[V]
    F[X, YAW] = -v * dt * s
    F[X, V] = k * dt * c
    F[X, W] = -v * dt * s * 0.5 * dt
    F[Y, YAW] = v * dt * c
    F[Y, V] = k * dt * s
    F[Y, W] = v * dt * c * 0.5 * dt
    F[YAW, W] = dt
    if ik >= 0:
        F[X, ik] = x[V] * dt * c
        F[Y, ik] = x[V] * dt * s


@njit(cache=True, nogil=True, inline="always")
def _predict_state(x: np.ndarray, dt: float, out: np.ndarray, ik: int) -> None:
    for i in range(x.shape[0]):
        out[i] = x[i]
    heading = x[YAW] + 0.5 * x[W] * dt
    v = x[V] * (x[ik] if ik >= 0 else 1.0)
    out[X] = x[X] + v * dt * np.cos(heading)
    out[Y] = x[Y] + v * dt * np.sin(heading)
    out[YAW] = x[YAW] + x[W] * dt


@njit(cache=True, nogil=True, inline="always")
def _fpft_q(
    F: np.ndarray, P: np.ndarray, params: np.ndarray, dt: float, ir: int, it: int, out: np.ndarray
) -> None:
    """out = F P F^T + Q(dt), as (F P) F^T + Q, over F's non-zeros only (`_jacobian`).

    F is the identity except rows X, Y (columns YAW, V, W and the travel scale) and row YAW
    (column W): about 150 multiplications instead of 2 n^3 (the products with F's zeros and
    ones are exact, so only the order of the remaining additions differs from the dense one).
    F P is built in out (its rows other than X, Y, YAW are P's), then its columns X, Y, YAW
    are replaced in place. out must not be P.
    """
    n = P.shape[0]
    ik = -1
    for c in range(CORE_STATES, n):
        if F[X, c] != 0.0 or F[Y, c] != 0.0:
            ik = c
    for i in range(n):
        if i != X and i != Y and i != YAW:
            for j in range(n):
                out[i, j] = P[i, j]
    for j in range(n):
        for r in (X, Y):
            a = P[r, j] + F[r, YAW] * P[YAW, j] + F[r, V] * P[V, j] + F[r, W] * P[W, j]
            if ik >= 0:
                a += F[r, ik] * P[ik, j]
            out[r, j] = a
        out[YAW, j] = P[YAW, j] + F[YAW, W] * P[W, j]
    for i in range(n):
        fy, fv, fw = out[i, YAW], out[i, V], out[i, W]
        for r in (X, Y):
            a = out[i, r] + F[r, YAW] * fy + F[r, V] * fv + F[r, W] * fw
            if ik >= 0:
                a += F[r, ik] * out[i, ik]
            out[i, r] = a
        out[i, YAW] = fy + F[YAW, W] * fw
    out[V, V] += params[_ACCEL_PSD] * dt
    out[W, W] += params[_YAW_ACCEL_PSD] * dt
    out[B, B] += params[_BIAS_PSD] * dt
    if ir >= 0:
        out[ir, ir] += params[_RADIUS_PSD] * dt
    if it >= 0:
        out[it, it] += params[_TRACK_PSD] * dt


@njit(cache=True, nogil=True, inline="always")
def _pft(P: np.ndarray, F: np.ndarray, out: np.ndarray) -> None:
    """out = P F^T over F's non-zeros (see `_fpft_q`): only columns X, Y, YAW differ from P."""
    n = P.shape[0]
    ik = -1
    for c in range(CORE_STATES, n):
        if F[X, c] != 0.0 or F[Y, c] != 0.0:
            ik = c
    for i in range(n):
        for j in range(n):
            out[i, j] = P[i, j]
        for r in (X, Y):
            a = P[i, r] + F[r, YAW] * P[i, YAW] + F[r, V] * P[i, V] + F[r, W] * P[i, W]
            if ik >= 0:
                a += F[r, ik] * P[i, ik]
            out[i, r] = a
        out[i, YAW] = P[i, YAW] + F[YAW, W] * P[i, W]


@njit(cache=True, nogil=True, inline="always")
def _measure(
    kind: int, x: np.ndarray, params: np.ndarray, ir: int, it: int, h: np.ndarray, H: np.ndarray
) -> int:
    """Fill h (2,) and H (2, n); return the measurement dimension."""
    n = x.shape[0]
    for i in range(2):
        h[i] = 0.0
        for j in range(n):
            H[i, j] = 0.0
    if kind == GYRO:
        h[0] = x[W] + x[B]
        H[0, W] = 1.0
        H[0, B] = 1.0
        return 1
    if kind == ODOM_TWIST:
        h[0] = x[V]
        h[1] = x[W]
        H[0, V] = 1.0
        H[1, W] = 1.0
        return 2
    if kind == ODOM_SPEED:
        h[0] = x[V]
        H[0, V] = 1.0
        return 1
    if kind == ODOM_YAW_RATE:
        h[0] = x[W]
        H[0, W] = 1.0
        return 1
    if kind == IMU_YAW:
        h[0] = x[YAW]
        H[0, YAW] = 1.0
        return 1
    unobserved = ir >= 0 and params[_UNOBSERVED] > 0.0
    kr = x[ir] if ir >= 0 and not unobserved else 1.0
    kt = x[it] if it >= 0 else 1.0
    r = params[_RADIUS] * kr
    c = params[_HALF_TRACK] * kt
    v, w = x[V], x[W]
    if kind == ENC_SPEED:
        h[0] = v / r
        H[0, V] = 1.0 / r
        if ir >= 0 and not unobserved:
            H[0, ir] = -h[0] / kr
        return 1
    if kind == ENC_YAW_RATE:
        h[0] = w * c / r
        H[0, W] = c / r
        if ir >= 0 and not unobserved:
            H[0, ir] = -h[0] / kr
        if it >= 0:
            H[0, it] = w * params[_HALF_TRACK] / r
        return 1
    h[0] = (v + w * c) / r
    h[1] = (v - w * c) / r
    H[0, V] = 1.0 / r
    H[1, V] = 1.0 / r
    H[0, W] = c / r
    H[1, W] = -c / r
    if ir >= 0 and not unobserved:
        H[0, ir] = -h[0] / kr
        H[1, ir] = -h[1] / kr
    if it >= 0:
        H[0, it] = w * params[_HALF_TRACK] / r
        H[1, it] = -w * params[_HALF_TRACK] / r
    return 2


@njit(cache=True, nogil=True, inline="always")
def _inv_small(S: np.ndarray, m: int, out: np.ndarray) -> None:
    if m == 1:
        out[0, 0] = 1.0 / S[0, 0]
        return
    det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    out[0, 0] = S[1, 1] / det
    out[1, 1] = S[0, 0] / det
    out[0, 1] = -S[0, 1] / det
    out[1, 0] = -S[1, 0] / det


@njit(cache=True, nogil=True)
def _inv(A: np.ndarray, M: np.ndarray, inv: np.ndarray, g: np.ndarray) -> None:
    """inv = A^-1 by Gauss-Jordan with partial pivoting (n x n, n <= 8); M, g (n,) are scratch.

    The dense elimination's operations, less those that cannot change a value: M's columns up
    to the pivot are never read again, and a row of inv is zero outside the columns of the
    rows pivoted so far (g[:col + 1], the original row indices), so only those columns are
    divided, swapped and eliminated. Every value it computes is the dense elimination's (for
    finite A; an entry that is exactly zero may differ in sign), in about half the operations.
    """
    n = A.shape[0]
    for i in range(n):
        g[i] = i
        for j in range(n):
            M[i, j] = A[i, j]
            inv[i, j] = 1.0 if i == j else 0.0
    for col in range(n):
        piv = col
        best = abs(M[col, col])
        for r in range(col + 1, n):
            if abs(M[r, col]) > best:
                best = abs(M[r, col])
                piv = r
        if piv != col:
            for j in range(col, n):
                M[col, j], M[piv, j] = M[piv, j], M[col, j]
            g[col], g[piv] = g[piv], g[col]
            for t in range(col + 1):
                j = g[t]
                inv[col, j], inv[piv, j] = inv[piv, j], inv[col, j]
            j = g[piv]  # the row moved down keeps its own identity column
            inv[col, j], inv[piv, j] = inv[piv, j], inv[col, j]
        d = M[col, col]
        for j in range(col + 1, n):
            M[col, j] /= d
        for t in range(col + 1):
            inv[col, g[t]] /= d
        for r in range(n):
            if r != col:
                f = M[r, col]
                if f != 0.0:
                    for j in range(col + 1, n):
                        M[r, j] -= f * M[col, j]
                    for t in range(col + 1):
                        j = g[t]
                        inv[r, j] -= f * inv[col, j]


@njit(cache=True, nogil=True)
def filter_loop(
    t_ns: np.ndarray,
    kind: np.ndarray,
    z: np.ndarray,
    r_var: np.ndarray,
    x0: np.ndarray,
    P0: np.ndarray,
    params: np.ndarray,
    ir: int,
    it: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Run the EKF over all events; returns x (N, n), P (N, n, n), dt_s, nis, accepted."""
    N = t_ns.shape[0]
    n = x0.shape[0]
    xs = np.empty((N, n))
    Ps = np.empty((N, n, n))
    dts = np.zeros(N)
    nis = np.zeros(N)
    acc = np.ones(N, dtype=np.bool_)
    filter_range(
        t_ns, kind, z, r_var, 0, N, x0.copy(), P0.copy(), params, ir, it, xs, Ps, dts, nis, acc
    )
    return xs, Ps, dts, nis, acc


@njit(cache=True, nogil=True)
def filter_range(
    t_ns: np.ndarray,
    kind: np.ndarray,
    z: np.ndarray,
    r_var: np.ndarray,
    k0: int,
    k1: int,
    x: np.ndarray,
    P: np.ndarray,
    params: np.ndarray,
    ir: int,
    it: int,
    xs: np.ndarray,
    Ps: np.ndarray,
    dts: np.ndarray,
    nis: np.ndarray,
    acc: np.ndarray,
) -> None:
    """The filter over events k0..k1-1 from the posterior x, P after event k0 - 1 (the prior at
    event 0 when k0 = 0); x, P end as the posterior after k1 - 1. xs, Ps (>= k1 - k0 rows) get the
    posteriors from row 0; dts, nis, acc (N,) are indexed by event."""
    n = x.shape[0]
    xn = np.empty(n)
    Pn = np.empty((n, n))
    F = np.empty((n, n))
    h = np.zeros(2)
    H = np.zeros((2, n))
    PHT = np.zeros((n, 2))
    S = np.zeros((2, 2))
    SI = np.zeros((2, 2))
    K = np.zeros((n, 2))
    y = np.zeros(2)
    rv = np.zeros(2)
    HP = np.zeros((2, n))
    TH = np.zeros((n, 2))
    T = np.empty((n, n))
    hc = np.empty(n, dtype=np.int64)
    ik = ir if ir >= 0 and params[_UNOBSERVED] > 0.0 else -1
    t_prev = t_ns[k0 - 1] if k0 > 0 else t_ns[0]
    for k in range(k0, k1):
        dt = (t_ns[k] - t_prev) * 1e-9
        t_prev = t_ns[k]
        dts[k] = dt
        if dt > 0.0:
            _jacobian(x, dt, F, ik)
            _predict_state(x, dt, xn, ik)
            for i in range(n):  # element loops, not slice copies (module docstring)
                x[i] = xn[i]
            _fpft_q(F, P, params, dt, ir, it, Pn)
            for i in range(n):
                for j in range(n):
                    P[i, j] = Pn[i, j]
        m = _measure(kind[k], x, params, ir, it, h, H)
        # H's non-zero columns (2 to 4 of n): the products below skip its exact zeros, whose
        # terms add nothing (+-0.0 to a sum that starts at +0.0), so the sums equal the dense
        # ones, added in the same order.
        nh = 0
        for c in range(n):
            if H[0, c] != 0.0 or H[1, c] != 0.0:
                hc[nh] = c
                nh += 1
        for i in range(m):
            y[i] = z[k, i] - h[i]
            rv[i] = r_var[k, i]
        if kind[k] == IMU_YAW:  # an angle: the innovation wrapped as datasets/frames.py wrap_rad
            y[0] = (y[0] + np.pi) % (2.0 * np.pi) - np.pi
        for i in range(n):
            for j in range(m):
                a = 0.0
                for t in range(nh):
                    a += P[i, hc[t]] * H[j, hc[t]]
                PHT[i, j] = a
        for i in range(m):
            for j in range(m):
                a = 0.0
                for t in range(nh):
                    a += H[i, hc[t]] * PHT[hc[t], j]
                S[i, j] = a + (rv[i] if i == j else 0.0)
        _inv_small(S, m, SI)
        q = 0.0
        for i in range(m):
            for j in range(m):
                q += y[i] * SI[i, j] * y[j]
        nis[k] = q
        gate = params[_GATE_2DOF]
        if m == 1:
            gate = params[_GATE_ENC_1DOF if kind[k] >= ENC_SPEED else _GATE_1DOF]
        fuse = q <= gate
        if not fuse:
            acc[k] = False
            if (
                kind[k] == ENCODERS
                and params[_WHEEL_FALLBACK] > 0.0
                and _streak_age_s(k, t_ns, kind, acc, params[_STREAK_S]) < np.inf
            ):
                # One wheel spinning or locked: fuse the other alone when it passes the
                # fallback's 1-dof gate (the one with the smaller NIS when both do), and only
                # early in a rejection streak: both wheels spinning for long let a wrong wheel
                # through whenever its error crosses zero (docs/ESTIMATORS.md, "One-wheel
                # fallback").
                g1 = params[_WHEEL_FALLBACK]
                q0 = y[0] * y[0] / S[0, 0]
                q1 = y[1] * y[1] / S[1, 1]
                pick = -1
                if q0 <= g1 and (q0 <= q1 or q1 > g1):
                    pick = 0
                elif q1 <= g1:
                    pick = 1
                if pick >= 0:
                    if pick == 1:
                        for c in range(n):
                            H[0, c] = H[1, c]
                            PHT[c, 0] = PHT[c, 1]
                        y[0] = y[1]
                        rv[0] = rv[1]
                        S[0, 0] = S[1, 1]
                    m = 1
                    _inv_small(S, m, SI)
                    fuse = True
        if fuse:
            for i in range(n):
                for j in range(m):
                    a = 0.0
                    for l in range(m):
                        a += PHT[i, l] * SI[l, j]
                    K[i, j] = a
            for i in range(n):
                a = 0.0
                for j in range(m):
                    a += K[i, j] * y[j]
                x[i] += a
            # Joseph form, as filterpy: (I-KH) P (I-KH)^T + K R K^T, through the rank-m
            # factors: T = P - K (H P), then T - (T H^T) K^T (a third of the dense cost).
            for l in range(m):
                for j in range(n):
                    a = 0.0
                    for t in range(nh):
                        a += H[l, hc[t]] * P[hc[t], j]
                    HP[l, j] = a
            for i in range(n):
                for j in range(n):
                    a = 0.0
                    for l in range(m):
                        a += K[i, l] * HP[l, j]
                    T[i, j] = P[i, j] - a
            for i in range(n):
                for l in range(m):
                    a = 0.0
                    for t in range(nh):
                        a += T[i, hc[t]] * H[l, hc[t]]
                    TH[i, l] = a
            for i in range(n):
                for j in range(n):
                    a = 0.0
                    krk = 0.0
                    for l in range(m):
                        a += TH[i, l] * K[j, l]
                        krk += K[i, l] * rv[l] * K[j, l]
                    P[i, j] = T[i, j] - a + krk
        for i in range(n):
            xs[k - k0, i] = x[i]
            for j in range(n):
                Ps[k - k0, i, j] = P[i, j]


@njit(cache=True, nogil=True)
def _matmul(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """out = A B (n x n). Each element is summed over l in order from 0.0, as a dot product
    written `a = 0.0; a += A[i, l] B[l, j]` is (the same additions in the same order), with
    the j loop innermost."""
    n = A.shape[0]
    for i in range(n):
        for j in range(n):
            out[i, j] = 0.0
        for l in range(n):
            a = A[i, l]
            for j in range(n):
                out[i, j] += a * B[l, j]


@njit(cache=True, nogil=True)
def smoother_inplace(
    x: np.ndarray, P: np.ndarray, dt_s: np.ndarray, params: np.ndarray, ir: int, it: int
) -> None:
    """The backward RTS pass over the filter's posteriors x (N, n), P (N, n, n), overwriting
    them with the smoothed ones; the linearisations are recomputed from the posteriors.

    In place is safe: step k reads the filter's x[k], P[k] and the already smoothed k + 1
    only, and writes x[k], P[k] after its last read of them.
    """
    N, n = x.shape
    F = np.empty((n, n))
    xp = np.empty(n)
    Pp = np.empty((n, n))
    PFt = np.empty((n, n))
    C = np.empty((n, n))
    Ct = np.empty((n, n))
    D = np.empty((n, n))
    CD = np.empty((n, n))
    CDCt = np.empty((n, n))
    Pinv = np.empty((n, n))
    scratch = np.empty((n, n))
    g = np.empty(n, dtype=np.int64)
    ik = ir if ir >= 0 and params[_UNOBSERVED] > 0.0 else -1
    for k in range(N - 2, -1, -1):
        dt = dt_s[k + 1]
        xk, Pk = x[k], P[k]
        _jacobian(xk, dt, F, ik)
        _predict_state(xk, dt, xp, ik)
        _fpft_q(F, Pk, params, dt, ir, it, Pp)
        _inv(Pp, scratch, Pinv, g)
        _pft(Pk, F, PFt)
        _matmul(PFt, Pinv, C)
        xn = x[k + 1]
        for i in range(n):
            a = 0.0
            for l in range(n):
                a += C[i, l] * (xn[l] - xp[l])
            xk[i] = xk[i] + a
        Pn = P[k + 1]
        for i in range(n):
            for j in range(n):
                D[i, j] = Pn[i, j] - Pp[i, j]
                Ct[j, i] = C[i, j]
        _matmul(C, D, CD)
        _matmul(CD, Ct, CDCt)
        for i in range(n):
            for j in range(n):
                Pk[i, j] = Pk[i, j] + CDCt[i, j]


@njit(cache=True, nogil=True)
def _p_metres(P: np.ndarray, k: int, a: int, b: int, kv: float, vv: float, ik: int) -> float:
    """Element (a, b) of J P[k] J^T, J the identity with row V = (k at V, v at ik) (`in_metres`)."""
    if ik < 0 or (a != V and b != V):
        return P[k, a, b]
    if a == V and b == V:
        return kv * kv * P[k, V, V] + kv * vv * (P[k, V, ik] + P[k, ik, V]) + vv * vv * P[k, ik, ik]
    o = b if a == V else a
    return kv * P[k, V, o] + vv * P[k, ik, o]


@njit(cache=True, nogil=True)
def metres_summary_into(x: np.ndarray, P: np.ndarray, ik: int, out: np.ndarray) -> None:
    """What the estimate table keeps of x (N, n), P (N, n, n), with V the speed over ground.

    Writes out (2 n + 3, >= N), e.g. a column slice of a larger block: the states (V = k v
    when ik >= 0, as `ekf.in_metres`), their std, and the pose cross covariances (x, y),
    (x, yaw), (y, yaw). Reads x and P only.
    """
    N, n = x.shape
    for k in range(N):
        kv = x[k, ik] if ik >= 0 else 1.0
        vv = x[k, V]
        for i in range(n):
            out[i, k] = x[k, i]
            d = _p_metres(P, k, i, i, kv, vv, ik)
            out[n + i, k] = 0.0 if d <= 0.0 else np.sqrt(d)  # NaN stays NaN
        if ik >= 0:
            out[V, k] = kv * vv
        out[2 * n, k] = P[k, X, Y]
        out[2 * n + 1, k] = P[k, X, YAW]
        out[2 * n + 2, k] = P[k, Y, YAW]


@njit(cache=True, nogil=True)
def block_summary_into(
    x: np.ndarray,
    P: np.ndarray,
    ik: int,
    out: np.ndarray,
    truth: np.ndarray,
    idx: np.ndarray,
    truth_col: np.ndarray,
    nees_out: np.ndarray,
) -> None:
    """`metres_summary_into` and, when idx is not empty, `nees_metres_into` of one block: one
    call (one release of the GIL) per block."""
    metres_summary_into(x, P, ik, out)
    if idx.shape[0] > 0:
        nees_metres_into(x, P, truth, idx, truth_col, ik, nees_out)


@njit(cache=True, nogil=True)
def nees_metres_into(
    x: np.ndarray,
    P: np.ndarray,
    truth: np.ndarray,
    idx: np.ndarray,
    truth_col: np.ndarray,
    ik: int,
    out: np.ndarray,
) -> None:
    """Per-step NEES over the states idx of x (N, n) in metres (`ekf.in_metres`), from the raw
    x and P without converting them, into out (N,); NaN where an error is not finite.

    The error is est - truth[:, truth_col] per component: the speed as k v when ik >= 0, the
    yaw error wrapped to [-pi, pi) inline with the operations of `wrap_rad`, whose definition
    is datasets/frames.py.
    """
    N, m = x.shape[0], idx.shape[0]
    e = np.empty(m)
    sub = np.empty((m, m))
    M = np.empty((m, m))
    inv = np.empty((m, m))
    g = np.empty(m, dtype=np.int64)
    y = np.empty(m)
    for k in range(N):
        for j in range(m):
            c = idx[j]
            est = x[k, c] * x[k, ik] if (c == V and ik >= 0) else x[k, c]
            d = est - truth[k, truth_col[j]]
            if c == YAW:  # datasets/frames.py wrap_rad, written out for numba
                d = (d + np.pi) % (2.0 * np.pi) - np.pi
            e[j] = d
        out[k] = _nees_metres_row(e, x, P, k, idx, ik, sub, M, inv, g, y)


@njit(cache=True, nogil=True, inline="always")
def _nees_metres_row(
    e: np.ndarray,
    x: np.ndarray,
    P: np.ndarray,
    k: int,
    idx: np.ndarray,
    ik: int,
    sub: np.ndarray,
    M: np.ndarray,
    inv: np.ndarray,
    g: np.ndarray,
    y: np.ndarray,
) -> float:
    m = e.shape[0]
    for i in range(m):
        if not np.isfinite(e[i]):
            return np.nan
    kv = x[k, ik] if ik >= 0 else 1.0
    vv = x[k, V]
    for i in range(m):
        for j in range(m):
            sub[i, j] = _p_metres(P, k, idx[i], idx[j], kv, vv, ik)
    q = _chol_quad(sub, e, M, y)
    if q < 0.0:  # not positive definite in floating point: the general inverse
        _inv(sub, M, inv, g)
        q = 0.0
        for i in range(m):
            for j in range(m):
                q += e[i] * inv[i, j] * e[j]
    return q


@njit(cache=True, nogil=True)
def _chol_quad(A: np.ndarray, e: np.ndarray, L: np.ndarray, y: np.ndarray) -> float:
    """e^T A^-1 e by Cholesky (A = L L^T, q = |L^-1 e|^2); -1.0 if a pivot is not positive."""
    m = A.shape[0]
    for j in range(m):
        d = A[j, j]
        for c in range(j):
            d -= L[j, c] * L[j, c]
        if not d > 0.0:
            return -1.0
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, m):
            a = A[i, j]
            for c in range(j):
                a -= L[i, c] * L[j, c]
            L[i, j] = a / L[j, j]
    q = 0.0
    for i in range(m):
        a = e[i]
        for c in range(i):
            a -= L[i, c] * y[c]
        y[i] = a / L[i, i]
        q += y[i] * y[i]
    return q

"""Independent Lagrangian derivation of the wheel-coordinate dynamics (sympy).

Generalized coordinates q = (x, y, phi, theta1, theta2): world position and yaw of o', wheel
angles. Kinetic energy of the platform (mass m_p, CoM at (b, a) in base_link, yaw inertia I_p
about its CoM) and of two wheels (mass m_w at (0, -/+ c), spin inertia I_s, yaw inertia I_d).
Three nonholonomic constraints A(q) q_dot = 0 (no lateral skid at o', rolling of each wheel)
with Lagrange multipliers; the multipliers are eliminated by projecting onto a null-space basis
G(q) of A, which sympy finds by solving the constraints, not by copying the model's S.

A planar force (F_h, F_l) in base_link axes at a point (p_h, p_l) of the platform enters through
its virtual work, so the generalized force of a dissipative wrench can be checked too.

Used by tests/sim/test_model.py; run as a script to print the equations.
"""

from __future__ import annotations

from collections.abc import Callable

import sympy as sp

PARAM_NAMES = ("r", "c", "m_p", "b", "a", "I_p", "m_w", "I_s", "I_d")


def derive() -> tuple[Callable[..., object], tuple[sp.Matrix, sp.Matrix]]:
    """(f, (mass, rhs)): mass @ theta_ddot = rhs as sympy matrices, and a numeric solver.

    f(phi, theta1_dot, theta2_dot, tau1, tau2, F_h, F_l, p_h, p_l, *PARAM_NAMES values)
    returns [theta1_ddot, theta2_ddot].
    """
    r, c, m_p, b, a, i_p, m_w, i_s, i_d = sp.symbols(PARAM_NAMES, real=True)
    tau1, tau2, f_h, f_l, p_h, p_l = sp.symbols("tau1 tau2 F_h F_l p_h p_l", real=True)
    # coordinates, rates and accelerations as plain symbols; d/dt by the chain rule
    q = sp.Matrix(sp.symbols("x y phi theta1 theta2", real=True))
    qd = sp.Matrix(sp.symbols("xd yd phid theta1d theta2d", real=True))
    qdd = sp.Matrix(sp.symbols("xdd ydd phidd theta1dd theta2dd", real=True))
    phi, phid = q[2], qd[2]

    def ddt(expr: sp.Expr) -> sp.Expr:
        return sum(expr.diff(q[i]) * qd[i] + expr.diff(qd[i]) * qdd[i] for i in range(5))

    rot = sp.Matrix([[sp.cos(phi), -sp.sin(phi)], [sp.sin(phi), sp.cos(phi)]])
    origin = sp.Matrix([q[0], q[1]])

    def world(point_body: sp.Matrix) -> sp.Matrix:
        return origin + rot * point_body

    def velocity(point_body: sp.Matrix) -> sp.Matrix:
        return world(point_body).jacobian(q) * qd

    def sq(vec: sp.Matrix) -> sp.Expr:
        return (vec.T * vec)[0, 0]

    kinetic = (
        m_p * sq(velocity(sp.Matrix([b, a]))) / 2
        + i_p * phid**2 / 2
        + m_w * sq(velocity(sp.Matrix([0, -c]))) / 2
        + m_w * sq(velocity(sp.Matrix([0, c]))) / 2
        + i_s * (qd[3] ** 2 + qd[4] ** 2) / 2
        + 2 * i_d * phid**2 / 2
    )
    lagrange = sp.Matrix([ddt(kinetic.diff(qd[i])) - kinetic.diff(q[i]) for i in range(5)])

    # generalized forces: motor torques on the wheel angles, plus the platform force by
    # virtual work (the motors' reaction torque on the chassis does no work in planar motion)
    f_world = rot * sp.Matrix([f_h, f_l])
    gen_force = world(sp.Matrix([p_h, p_l])).jacobian(q).T * f_world
    gen_force += sp.Matrix([0, 0, 0, tau1, tau2])

    # constraints: no lateral skid of o'; each wheel rolls: forward speed of its centre = r th
    fwd = sp.cos(phi) * qd[0] + sp.sin(phi) * qd[1]
    lat = -sp.sin(phi) * qd[0] + sp.cos(phi) * qd[1]
    constraints = [lat, fwd + c * phid - r * qd[3], fwd - c * phid - r * qd[4]]
    sol = sp.solve(constraints, [qd[0], qd[1], qd[2]], dict=True)[0]
    w1, w2, a1, a2 = sp.symbols("w1 w2 acc1 acc2", real=True)
    g = sp.Matrix([sol[qd[0]], sol[qd[1]], sol[qd[2]], qd[3], qd[4]]).jacobian([qd[3], qd[4]])
    g = g.xreplace({qd[3]: w1, qd[4]: w2})  # null-space basis G(phi), 5 x 2
    w = sp.Matrix([w1, w2])
    qd_sub = g * w
    # q_ddot = d/dt (G(phi) w) = (dG/dphi) phi_dot w + G w_dot
    qdd_sub = g.diff(phi) * qd_sub[2] * w + g * sp.Matrix([a1, a2])
    subs = {qd[i]: qd_sub[i] for i in range(5)} | {qdd[i]: qdd_sub[i] for i in range(5)}
    projected = (g.T * (lagrange - gen_force)).xreplace(subs)
    # linear in the accelerations: projected = mass * acc - rhs
    mass, rhs = sp.linear_eq_to_matrix(list(projected), [a1, a2])
    phi_s = phi
    args = (
        phi_s,
        w1,
        w2,
        tau1,
        tau2,
        f_h,
        f_l,
        p_h,
        p_l,
        r,
        c,
        m_p,
        b,
        a,
        i_p,
        m_w,
        i_s,
        i_d,
    )
    mass_f = sp.lambdify(args, mass, modules="numpy")
    rhs_f = sp.lambdify(args, rhs, modules="numpy")

    def f(*values: float) -> object:
        import numpy as np

        return np.linalg.solve(
            np.asarray(mass_f(*values), float), np.asarray(rhs_f(*values), float)
        )[:, 0]

    return f, (mass, rhs)


if __name__ == "__main__":
    _, (mass_matrix, rhs_vector) = derive()
    print("generalized inertia =", sp.simplify(mass_matrix))
    print("right-hand side =", sp.simplify(rhs_vector))

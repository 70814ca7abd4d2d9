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
    t = sp.symbols("t")
    r, c, m_p, b, a, i_p, m_w, i_s, i_d = sp.symbols(PARAM_NAMES, real=True)
    tau1, tau2, f_h, f_l, p_h, p_l = sp.symbols("tau1 tau2 F_h F_l p_h p_l", real=True)
    x, y, phi, th1, th2 = (sp.Function(n)(t) for n in ("x", "y", "phi", "theta1", "theta2"))
    q = sp.Matrix([x, y, phi, th1, th2])
    qd = q.diff(t)

    rot = sp.Matrix([[sp.cos(phi), -sp.sin(phi)], [sp.sin(phi), sp.cos(phi)]])
    origin = sp.Matrix([x, y])

    def world(point_body: sp.Matrix) -> sp.Matrix:
        return origin + rot * point_body

    p_com = world(sp.Matrix([b, a]))
    p_right = world(sp.Matrix([0, -c]))
    p_left = world(sp.Matrix([0, c]))
    phid = phi.diff(t)

    def sq(vec: sp.Matrix) -> sp.Expr:
        return (vec.T * vec)[0, 0]

    kinetic = (
        m_p * sq(p_com.diff(t)) / 2
        + i_p * phid**2 / 2
        + m_w * sq(p_right.diff(t)) / 2
        + m_w * sq(p_left.diff(t)) / 2
        + i_s * (th1.diff(t) ** 2 + th2.diff(t) ** 2) / 2
        + 2 * i_d * phid**2 / 2
    )
    lagrange = sp.Matrix(
        [kinetic.diff(qi_d).diff(t) - kinetic.diff(qi) for qi, qi_d in zip(q, qd, strict=True)]
    )

    # generalized forces: motor torques on the wheel angles, plus the platform force
    # (its reaction torque on the chassis does no work in planar motion)
    p_force = world(sp.Matrix([p_h, p_l]))
    f_world = rot * sp.Matrix([f_h, f_l])
    gen_force = sp.Matrix([(p_force.diff(qi).T * f_world)[0, 0] for qi in q])
    gen_force += sp.Matrix([0, 0, 0, tau1, tau2])

    # constraints: no lateral skid of o'; each wheel rolls: forward speed of its centre = r th
    xd, yd, phid_s, w1, w2 = sp.symbols("xd yd phid w1 w2")
    fwd = sp.cos(phi) * xd + sp.sin(phi) * yd
    lat = -sp.sin(phi) * xd + sp.cos(phi) * yd
    constraints = [lat, fwd + c * phid_s - r * w1, fwd - c * phid_s - r * w2]
    sol = sp.solve(constraints, [xd, yd, phid_s], dict=True)[0]
    g_cols = sp.Matrix([sol[xd], sol[yd], sol[phid_s], w1, w2])
    g = g_cols.jacobian([w1, w2])  # null-space basis G(q), 5 x 2

    a1, a2 = sp.symbols("acc1 acc2")
    w = sp.Matrix([w1, w2])
    qd_sub = g * w
    # q_ddot = d/dt (G(phi) w) = (dG/dphi) phi_dot w + G w_dot
    qdd_sub = sp.Matrix(
        [sum(g[i, j].diff(phi) * qd_sub[2] * w[j] for j in range(2)) for i in range(5)]
    ) + g * sp.Matrix([a1, a2])

    subs: dict[sp.Basic, sp.Basic] = {}
    for i in range(5):
        subs[q[i].diff(t, 2)] = qdd_sub[i]
    for i in range(5):
        subs[q[i].diff(t)] = qd_sub[i]
    phi_s = sp.symbols("phi")
    projected = (g.T * (lagrange - gen_force)).subs(subs).subs(phi, phi_s)
    # linear in the accelerations: projected = mass * acc - rhs
    mass, rhs = sp.linear_eq_to_matrix(list(projected), [a1, a2])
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

"""The hybrid pouring model, eq. (7): accelerations of q = [q1, q2, q_t, q_l] and the outflow law.

Plain compiled functions with no Gymnasium import. Every simulator (the fast
fixed-step integrator, the reference solver, the env, the linearisation) calls
:func:`accelerations`; the Euler-Lagrange terms come from ``_generated.py``
(derived symbolically in ``_derive.py``). Conventions: docs/MODEL.md.

Symbols: q1, q2 the arm joints [rad]; q_t the tank's absolute angle from the
downward vertical [rad]; q_l the liquid surface's angle from the horizontal,
which is the pendulum's angle from the vertical [rad]; eta = q_l - q_t the
angle between the surface and the tank bottom [rad]; h_s the equivalent liquid
level [m]. P is ``PourParams.as_array()``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from pour_env import _generated
from pour_env._generated import dynamics_terms, dynamics_terms_sc
from pour_env.params import CACHED, INLINED, PourParams, pendulum_length, rim_level_tan, select

# Indices into P = PourParams.as_array().
_IDX = {name: i for i, name in enumerate(PourParams.field_names())}
I_RT, I_HT, I_HS0, I_MP0, I_C, I_MT = _IDX["R"], _IDX["h_t"], _IDX["h_s0"], _IDX["m_p0"], _IDX["c"], _IDX["m_t"]


# sin and cos without a library call ------------------------------------------------------
# fdlibm's argument reduction (Cody-Waite, pi/2 in three parts) and its minimax kernels on
# [-pi/4, pi/4], with the quadrant chosen by selects instead of branches: within an ulp of
# math.sin/math.cos, inlined, and vectorisable across envs (a library call is neither). The
# kernels take sin/cos of the four absolute angles once per RK stage and expand every other angle
# through them (``_generated``'s ``*_sc`` functions).
_INV_PIO2 = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e00  # first 33 bits of pi/2
_PIO2_2 = 6.07710050630396597660e-11  # next 33 bits
_PIO2_3 = 2.02226624879595063154e-21  # pi/2 - _PIO2_1 - _PIO2_2
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11


@njit(**INLINED)
def sincos(x):
    """(sin x, cos x) within an ulp for |x| < 1e6 rad (the reduction is exact there; angles that large
    lie far outside the model's domain). NaN and inf give NaN. The quadrant's choices go through ``select``, so
    :mod:`pour_env.torch` runs the same arithmetic on tensors (the same roundings, hence the same outflow
    decisions at the rim)."""
    n = math.floor(x * _INV_PIO2 + 0.5)
    r = ((x - n * _PIO2_1) - n * _PIO2_2) - n * _PIO2_3
    z = r * r
    s = r + r * z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
    hz = 0.5 * z
    w = 1.0 - hz
    c = w + (((1.0 - w) - hz) + z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6))))))
    quadrant = n - 4.0 * math.floor(0.25 * n)  # n mod 4, as a float (no int conversion of NaN)
    odd = (quadrant == 1.0) | (quadrant == 3.0)
    sin_x = select(odd, c, s)
    cos_x = select(odd, s, c)
    sin_x = select(quadrant >= 2.0, -sin_x, sin_x)
    cos_x = select((quadrant == 1.0) | (quadrant == 2.0), -cos_x, cos_x)
    return sin_x, cos_x


@njit(**INLINED)
def rim_level_sc(sl, cl, st, ct, R, h_t):
    """:func:`rim_level_tan` at eta = q_l - q_t given (sin, cos) of q_l and of q_t."""
    return rim_level_tan((sl * ct - cl * st) / (cl * ct + sl * st), R, h_t)


# The implicit solve (docs/MODEL.md item 8) -------------------------------------------------


@njit(**INLINED)
def _ldl(M11, M12, M13, M14, M22, M23, M24, M33, M34, M44):
    """M = L diag(d) L^T for the SPD 4x4 M (upper triangle given): L's lower entries and 1/d (no square
    roots, four divisions: the solves below only multiply)."""
    i1 = 1.0 / M11
    l21 = M12 * i1
    l31 = M13 * i1
    l41 = M14 * i1
    a32 = M23 - l31 * M12
    a42 = M24 - l41 * M12
    i2 = 1.0 / (M22 - l21 * M12)
    l32 = a32 * i2
    l42 = a42 * i2
    a43 = M34 - l41 * M13 - l42 * a32
    i3 = 1.0 / (M33 - l31 * M13 - l32 * a32)
    l43 = a43 * i3
    i4 = 1.0 / (M44 - l41 * M14 - l42 * a42 - l43 * a43)
    return l21, l31, l41, l32, l42, l43, i1, i2, i3, i4


@njit(**INLINED)
def _ldl_solve(l21, l31, l41, l32, l42, l43, i1, i2, i3, i4, r1, r2, r3, r4):
    """x = M^-1 r from M's LDL^T factors."""
    y2 = r2 - l21 * r1
    y3 = r3 - l31 * r1 - l32 * y2
    y4 = r4 - l41 * r1 - l42 * y2 - l43 * y3
    x4 = y4 * i4
    x3 = y3 * i3 - l43 * x4
    x2 = y2 * i2 - l32 * x3 - l42 * x4
    x1 = r1 * i1 - l21 * x2 - l31 * x3 - l41 * x4
    return x1, x2, x3, x4


@njit(**INLINED)
def _solve_rank1(M11, M12, M13, M14, M22, M23, M24, M33, M34, M44, b1, b2, b3, b4, beta, r1, r2, r3, r4):
    """Solve (M + beta * b e^T) x = r for SPD M (upper triangle given), e = [0, 0, -1, 1] (eta = e^T q).

    LDL^T factorisation of M, then Sherman-Morrison for the rank-one term that the implicit
    outflow acceleration adds while pouring.
    """
    l21, l31, l41, l32, l42, l43, i1, i2, i3, i4 = _ldl(M11, M12, M13, M14, M22, M23, M24, M33, M34, M44)
    x1, x2, x3, x4 = _ldl_solve(l21, l31, l41, l32, l42, l43, i1, i2, i3, i4, r1, r2, r3, r4)
    if beta == 0.0:
        return x1, x2, x3, x4
    z1, z2, z3, z4 = _ldl_solve(l21, l31, l41, l32, l42, l43, i1, i2, i3, i4, b1, b2, b3, b4)
    s = beta * (x4 - x3) / (1.0 + beta * (z4 - z3))
    return x1 - s * z1, x2 - s * z2, x3 - s * z3, x4 - s * z4


@njit(**INLINED)
def _solve_rank1_select(M11, M12, M13, M14, M22, M23, M24, M33, M34, M44, b1, b2, b3, b4, beta, r1, r2, r3, r4):
    """:func:`_solve_rank1` without a branch (both solves, then a select): the same numbers, and a loop
    over envs that calls it vectorises."""
    l21, l31, l41, l32, l42, l43, i1, i2, i3, i4 = _ldl(M11, M12, M13, M14, M22, M23, M24, M33, M34, M44)
    x1, x2, x3, x4 = _ldl_solve(l21, l31, l41, l32, l42, l43, i1, i2, i3, i4, r1, r2, r3, r4)
    z1, z2, z3, z4 = _ldl_solve(l21, l31, l41, l32, l42, l43, i1, i2, i3, i4, b1, b2, b3, b4)
    s = beta * (x4 - x3) / (1.0 + beta * (z4 - z3))
    frozen = beta == 0.0
    return (
        select(frozen, x1, x1 - s * z1),
        select(frozen, x2, x2 - s * z2),
        select(frozen, x3, x3 - s * z3),
        select(frozen, x4, x4 - s * z4),
    )


@njit(**INLINED)
def _system(
    s1,
    c1,
    s12,
    c12,
    st,
    ct,
    sl,
    cl,
    dq1,
    dq2,
    dqt,
    dql,
    h_s,
    lp,
    dlp_dh,
    d2lp_dh2,
    pouring,
    dh_deta,
    d2h_deta2,
    u1,
    u2,
    u3,
    P,
):
    """The implicit system of eq. (7a): D's upper triangle, b, beta, the right-hand side, and dh_s/dt."""
    rho = P[I_MP0] / P[I_HS0]
    mp = rho * h_s
    deta = dql - dqt
    if pouring:
        dh = dh_deta * deta
    else:
        dh_deta = 0.0
        d2h_deta2 = 0.0
        dh = 0.0
    (M11, M12, M13, M14, M22, M23, M24, M33, M34, M44, n1, n2, n3, n4, b1, b2, b3, b4) = dynamics_terms_sc(
        s1, c1, s12, c12, st, ct, sl, cl, dq1, dq2, dqt, dql, mp, lp, rho * dh, dlp_dh * dh, P
    )
    # ddl_p = d2lp_dh2 dh^2 + dlp_dh ddh, ddh = dh_deta (ddq_l - ddq_t) + d2h_deta2 deta^2
    ddlp_known = d2lp_dh2 * dh * dh + dlp_dh * d2h_deta2 * deta * deta
    beta = dlp_dh * dh_deta
    tau = -P[I_C] * lp * lp * cl * cl * deta
    return (
        M11,
        M12,
        M13,
        M14,
        M22,
        M23,
        M24,
        M33,
        M34,
        M44,
        b1,
        b2,
        b3,
        b4,
        beta,
        u1 - n1 - b1 * ddlp_known,
        u2 - n2 - b2 * ddlp_known,
        u3 - tau - n3 - b3 * ddlp_known,
        tau - n4 - b4 * ddlp_known,
        dh,
    )


@njit(**INLINED)
def accelerations_sc(
    s1,
    c1,
    s12,
    c12,
    st,
    ct,
    sl,
    cl,
    dq1,
    dq2,
    dqt,
    dql,
    h_s,
    lp,
    dlp_dh,
    d2lp_dh2,
    pouring,
    dh_deta,
    d2h_deta2,
    u1,
    u2,
    u3,
    P,
):
    """:func:`accelerations` from the sines and cosines of q1, q1 + q2, q_t, q_l (``_generated``'s
    ``*_sc`` convention), l_p(h_s) and its derivatives (``pendulum_length``) and, while ``pouring``,
    dh/deta and d2h/deta2 at the rim (:func:`rim_level_sc`). The simulator's hot path."""
    (M11, M12, M13, M14, M22, M23, M24, M33, M34, M44, b1, b2, b3, b4, beta, r1, r2, r3, r4, dh) = _system(
        s1,
        c1,
        s12,
        c12,
        st,
        ct,
        sl,
        cl,
        dq1,
        dq2,
        dqt,
        dql,
        h_s,
        lp,
        dlp_dh,
        d2lp_dh2,
        pouring,
        dh_deta,
        d2h_deta2,
        u1,
        u2,
        u3,
        P,
    )
    ddq1, ddq2, ddqt, ddql = _solve_rank1(
        M11, M12, M13, M14, M22, M23, M24, M33, M34, M44, b1, b2, b3, b4, beta, r1, r2, r3, r4
    )
    return ddq1, ddq2, ddqt, ddql, dh


@njit(**INLINED)
def accelerations_sc_lanes(
    s1,
    c1,
    s12,
    c12,
    st,
    ct,
    sl,
    cl,
    dq1,
    dq2,
    dqt,
    dql,
    h_s,
    lp,
    dlp_dh,
    d2lp_dh2,
    pouring,
    dh_deta,
    d2h_deta2,
    u1,
    u2,
    u3,
    P,
):
    """:func:`accelerations_sc` (the same numbers) with the branch-free solve, for loops over envs."""
    (M11, M12, M13, M14, M22, M23, M24, M33, M34, M44, b1, b2, b3, b4, beta, r1, r2, r3, r4, dh) = _system(
        s1,
        c1,
        s12,
        c12,
        st,
        ct,
        sl,
        cl,
        dq1,
        dq2,
        dqt,
        dql,
        h_s,
        lp,
        dlp_dh,
        d2lp_dh2,
        pouring,
        dh_deta,
        d2h_deta2,
        u1,
        u2,
        u3,
        P,
    )
    ddq1, ddq2, ddqt, ddql = _solve_rank1_select(
        M11, M12, M13, M14, M22, M23, M24, M33, M34, M44, b1, b2, b3, b4, beta, r1, r2, r3, r4
    )
    return ddq1, ddq2, ddqt, ddql, dh


@njit(**INLINED)
def stage_geometry(q1, q2, qt, ql, h_s, pouring, P):
    """From angles [rad] and level [m]: sin/cos of q1, q1 + q2, q_t, q_l; l_p and its two level
    derivatives (eq. (3)); the rim level's two eta derivatives while pouring (else 0)."""
    s1, c1 = sincos(q1)
    s12, c12 = sincos(q1 + q2)
    st, ct = sincos(qt)
    sl, cl = sincos(ql)
    lp, dlp_dh, d2lp_dh2 = pendulum_length(h_s, P[I_RT])
    dh_deta = d2h_deta2 = 0.0
    if pouring:
        _, dh_deta, d2h_deta2 = rim_level_sc(sl, cl, st, ct, P[I_RT], P[I_HT])
    return s1, c1, s12, c12, st, ct, sl, cl, lp, dlp_dh, d2lp_dh2, dh_deta, d2h_deta2


@njit(**CACHED)
def accelerations(q1, q2, qt, ql, dq1, dq2, dqt, dql, h_s, pouring, u1, u2, u3, P):
    """Eq. (7a) solved for the accelerations [rad/s^2], and the level rate dh_s/dt [m/s].

    u1, u2, u3 [N m] are the generalised forces conjugate to q1, q2, q_t
    (docs/MODEL.md: u3 is the tank motor's torque, the arm motors apply
    u1 + u3 and u2 + u3). ``pouring`` selects eq. (7b) (surface at the rim and
    eta rising: h_s = rim_level(eta), so ddh_s depends on the accelerations and
    the system is solved implicitly) or eq. (7c) (dh_s = ddh_s = 0).
    The viscous torque -c l_p^2 cos^2(q_l) (dq_l - dq_t) acts on the pendulum
    and its reaction on the tank.
    """
    s1, c1, s12, c12, st, ct, sl, cl, lp, dlp_dh, d2lp_dh2, dh_deta, d2h_deta2 = stage_geometry(
        q1, q2, qt, ql, h_s, pouring, P
    )
    return accelerations_sc(
        s1,
        c1,
        s12,
        c12,
        st,
        ct,
        sl,
        cl,
        dq1,
        dq2,
        dqt,
        dql,
        h_s,
        lp,
        dlp_dh,
        d2lp_dh2,
        pouring,
        dh_deta,
        d2h_deta2,
        u1,
        u2,
        u3,
        P,
    )


@njit(**CACHED)
def viscous_power(ql, dqt, dql, h_s, P):
    """Power [W] the liquid's viscosity dissipates, c l_p^2 cos^2(q_l) (dq_l - dq_t)^2 >= 0."""
    lp = pendulum_length(h_s, P[I_RT])[0]
    cq = math.cos(ql)
    deta = dql - dqt
    return P[I_C] * lp * lp * cq * cq * deta * deta


# Python-level views of the same terms, for analysis, tests and plotting -------------


def _unpack(x, h_s, p: PourParams):
    P = p.as_array()
    mp = p.liquid_mass(h_s)
    lp = p.pendulum_length(h_s)
    return P, mp, lp


def mass_matrix(q, h_s: float, p: PourParams) -> np.ndarray:
    """D(q, h_s) of eq. (7a), 4x4 [kg m^2]."""
    P, mp, lp = _unpack(q, h_s, p)
    t = dynamics_terms(*q, 0.0, 0.0, 0.0, 0.0, mp, lp, 0.0, 0.0, P)
    iu = np.triu_indices(4)
    D = np.zeros((4, 4))
    D[iu] = t[:10]
    return D + np.triu(D, 1).T


def coriolis_matrix(q, dq, h_s: float, p: PourParams) -> np.ndarray:
    """C(q, dq, h_s) of eq. (7a) in Christoffel form, 4x4 [kg m^2/s]."""
    P, mp, lp = _unpack(q, h_s, p)
    return np.array(_generated.coriolis_matrix(*q, *dq, mp, lp, P)).reshape(4, 4)


def gravity_vector(q, h_s: float, p: PourParams) -> np.ndarray:
    """Gravity part of G, dV/dq [N m]."""
    P, mp, lp = _unpack(q, h_s, p)
    return np.array(_generated.gravity(*q, mp, lp, P))


def mechanical_energy(q, dq, h_s: float, p: PourParams) -> tuple[float, float]:
    """Kinetic and potential energy [J] of arm, tank and liquid at level h_s."""
    P, mp, lp = _unpack(q, h_s, p)
    return _generated.energy(*q, *dq, mp, lp, P)


def body_points(q, h_s: float, p: PourParams) -> dict[str, np.ndarray]:
    """Positions [m] of joint 2, the tank's rotation centre and centre of mass, the pivot and the liquid mass."""
    lp = p.pendulum_length(h_s)
    xy = np.array(_generated.points(*q[:4], lp, p.as_array())).reshape(5, 2)
    return dict(zip(("joint2", "rotation_centre", "tank_com", "pivot", "liquid"), xy))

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
from pour_env._generated import dynamics_terms
from pour_env.params import PourParams, pendulum_length, rim_level

# Indices into P = PourParams.as_array().
_IDX = {name: i for i, name in enumerate(PourParams.field_names())}
I_RT, I_HT, I_HS0, I_MP0, I_C, I_MT = _IDX["R"], _IDX["h_t"], _IDX["h_s0"], _IDX["m_p0"], _IDX["c"], _IDX["m_t"]


@njit(cache=True)
def _solve_rank1(M11, M12, M13, M14, M22, M23, M24, M33, M34, M44, b1, b2, b3, b4, beta, r1, r2, r3, r4):
    """Solve (M + beta * b k^T) x = r for SPD M (upper triangle given), k = [0, 0, -1, 1].

    Cholesky of M, then Sherman-Morrison for the rank-one term that the implicit
    outflow acceleration adds while pouring.
    """
    L11 = math.sqrt(M11)
    L21 = M12 / L11
    L31 = M13 / L11
    L41 = M14 / L11
    L22 = math.sqrt(M22 - L21 * L21)
    L32 = (M23 - L31 * L21) / L22
    L42 = (M24 - L41 * L21) / L22
    L33 = math.sqrt(M33 - L31 * L31 - L32 * L32)
    L43 = (M34 - L41 * L31 - L42 * L32) / L33
    L44 = math.sqrt(M44 - L41 * L41 - L42 * L42 - L43 * L43)

    # x = M^-1 r
    y1 = r1 / L11
    y2 = (r2 - L21 * y1) / L22
    y3 = (r3 - L31 * y1 - L32 * y2) / L33
    y4 = (r4 - L41 * y1 - L42 * y2 - L43 * y3) / L44
    x4 = y4 / L44
    x3 = (y3 - L43 * x4) / L33
    x2 = (y2 - L32 * x3 - L42 * x4) / L22
    x1 = (y1 - L21 * x2 - L31 * x3 - L41 * x4) / L11
    if beta == 0.0:
        return x1, x2, x3, x4
    # z = M^-1 b
    y1 = b1 / L11
    y2 = (b2 - L21 * y1) / L22
    y3 = (b3 - L31 * y1 - L32 * y2) / L33
    y4 = (b4 - L41 * y1 - L42 * y2 - L43 * y3) / L44
    z4 = y4 / L44
    z3 = (y3 - L43 * z4) / L33
    z2 = (y2 - L32 * z3 - L42 * z4) / L22
    z1 = (y1 - L21 * z2 - L31 * z3 - L41 * z4) / L11
    s = beta * (x4 - x3) / (1.0 + beta * (z4 - z3))
    return x1 - s * z1, x2 - s * z2, x3 - s * z3, x4 - s * z4


@njit(cache=True)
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
    R = P[I_RT]
    rho = P[I_MP0] / P[I_HS0]
    mp = rho * h_s
    lp, dlp_dh, d2lp_dh2 = pendulum_length(h_s, R)
    deta = dql - dqt
    if pouring:
        _, dh_deta, d2h_deta2 = rim_level(ql - qt, R, P[I_HT])
        dh = dh_deta * deta
    else:
        dh_deta = 0.0
        d2h_deta2 = 0.0
        dh = 0.0
    (M11, M12, M13, M14, M22, M23, M24, M33, M34, M44,
     n1, n2, n3, n4, b1, b2, b3, b4) = dynamics_terms(
        q1, q2, qt, ql, dq1, dq2, dqt, dql, mp, lp, rho * dh, dlp_dh * dh, P)
    # ddl_p = d2lp_dh2 dh^2 + dlp_dh ddh, ddh = dh_deta (ddq_l - ddq_t) + d2h_deta2 deta^2
    ddlp_known = d2lp_dh2 * dh * dh + dlp_dh * d2h_deta2 * deta * deta
    beta = dlp_dh * dh_deta
    cq = math.cos(ql)
    tau = -P[I_C] * lp * lp * cq * cq * deta
    ddq1, ddq2, ddqt, ddql = _solve_rank1(
        M11, M12, M13, M14, M22, M23, M24, M33, M34, M44, b1, b2, b3, b4, beta,
        u1 - n1 - b1 * ddlp_known,
        u2 - n2 - b2 * ddlp_known,
        u3 - tau - n3 - b3 * ddlp_known,
        tau - n4 - b4 * ddlp_known,
    )
    return ddq1, ddq2, ddqt, ddql, dh


@njit(cache=True)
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

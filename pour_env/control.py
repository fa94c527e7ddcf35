"""The paper's two-stage controller: partial inverse dynamics (8) and the PID (9).

Pure compiled functions shared by the simulator, the env and the baselines.
The inverse-dynamics law uses the controller's own model ``Pc`` (a
``PourParams.as_array()``, normally the nominal plant) evaluated where the
paper says: q_l = 0, dq_l = 0, h_s = h_s0 (l_p from eq. (3)), dh_s = ddh_s = 0.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from pour_env._generated import controller_terms_sc
from pour_env.model import I_HS0, I_MP0, I_RT, INLINED, sincos
from pour_env.params import CACHED, PourParams, pendulum_length

K1 = 11.0
"""Inverse-dynamics velocity gain k1 [1/s] (poles of s^2 + k1 s + k2 at -5, -6)."""
K2 = 30.0
"""Inverse-dynamics position gain k2 [1/s^2]."""
PAPER_GAINS = (1.8566, 2.4191, 0.5634)
"""The paper's PID gains of eq. (9): f1 (P) [-], f2 (D) [s], f3 (I) [1/s]."""
W3_RANGE = (-1.5, 0.1)
"""Physical range of the auxiliary input w3 [rad]: from slightly back-tilted (nothing pours) to
q_t = -1.5 rad, which empties the tank to 5% of its level. Every controller's w3 is clipped to it."""
GAIN_LOW = np.array([0.0, 0.0, 0.0])
GAIN_HIGH = np.array([4.0, 4.0, 4.0])
"""Gain box of the PID (9): f1 (P) in [0, 4], f2 (D) in [0, 4] s, f3 (I) in [0, 4] 1/s (contains the
paper's 1.8566, 2.4191, 0.5634): pid_gains mode's action range and the tuners' search box."""


@njit(**INLINED)
def inverse_dynamics_sc(s1, c1, s12, c12, st, ct, dq1, dq2, dqt, v1, v2, v3, mp0, lp0, Pc):
    """:func:`inverse_dynamics` from the sines and cosines of q1, q1 + q2, q_t (``_generated``'s ``*_sc``
    convention) and the controller's liquid mass m_p0 [kg] and pendulum length l_p(h_s0) [m]."""
    M11, M12, M13, M22, M23, M33, n1, n2, n3 = controller_terms_sc(
        s1, c1, s12, c12, st, ct, dq1, dq2, dqt, mp0, lp0, Pc
    )
    return (
        n1 + M11 * v1 + M12 * v2 + M13 * v3,
        n2 + M12 * v1 + M22 * v2 + M23 * v3,
        n3 + M13 * v1 + M23 * v2 + M33 * v3,
    )


@njit(**CACHED)
def inverse_dynamics(q1, q2, qt, dq1, dq2, dqt, v1, v2, v3, Pc):
    """Eq. (8): u = C(q, dq) dq + G(q) + D(q) v on the nominal model, v the commanded accelerations.

    Returns (u1, u2, u3) [N m], the generalised forces conjugate to q1, q2, q_t.
    """
    s1, c1 = sincos(q1)
    s12, c12 = sincos(q1 + q2)
    st, ct = sincos(qt)
    return inverse_dynamics_sc(
        s1, c1, s12, c12, st, ct, dq1, dq2, dqt, v1, v2, v3, Pc[I_MP0], pendulum_length(Pc[I_HS0], Pc[I_RT])[0], Pc
    )


@njit(**INLINED)
def commanded_accelerations(q1, q2, qt, dq1, dq2, dqt, qd1, qd2, w3, k1, k2):
    """The bracket of eq. (8) for constant arm commands qd1, qd2 [rad] and auxiliary input w3 [rad]."""
    return (
        -k1 * dq1 + k2 * (qd1 - q1),
        -k1 * dq2 + k2 * (qd2 - q2),
        -k1 * dqt - k2 * qt + k2 * w3,
    )


@njit(**INLINED)
def pid_w3(qt, dqt, z, qdt, w3_op, f1, f2, f3):
    """Eq. (9): w3 = w3_op + f1 e + f2 de/dt + f3 z, e = q_dt - q_t, z = int e dt [rad s].

    The reference q_dt [rad] is constant, so de/dt = -dq_t.
    """
    return w3_op + f1 * (qdt - qt) - f2 * dqt + f3 * z


def operating_point_w3(p: PourParams) -> float:
    """w3's operating point [rad]: q_t = -eta_c0 (the sign the paper's scanned text lost; docs/MODEL.md)."""
    return -p.eta_c0


def tank_angle_for_mass(poured_mass: float, p: PourParams) -> float:
    """Tank angle q_dt [rad] that pours ``poured_mass`` [kg] with the surface level and at rest.

    Inverts eqs. (1) and (5): the level left is h = h_s0 - poured / (m_p0 / h_s0),
    the tilt eta = critical_angle(h), and q_t = -eta (q_l = 0 at rest).
    """
    m_max = p.m_p0
    if not (math.isfinite(poured_mass) and 0.0 <= poured_mass < m_max):
        raise ValueError(f"poured_mass = {poured_mass!r} kg: must be in [0, m_p0 = {m_max}) kg")
    h = p.h_s0 - poured_mass * p.h_s0 / p.m_p0
    return -p.critical_angle(h)

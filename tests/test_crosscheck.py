"""A second, independent derivation of eq. (7a) that checks ``pour_env.model`` numerically.

Nothing here uses ``_derive.py`` or ``_generated.py``. The chain's geometry
(docs/MODEL.md) is written by hand: every body point is a sum of terms
L_k u(theta_k + phi_k), u(a) = (cos a, sin a), theta_k = c_k . q, so its
position, Jacobian J = dp/dq and velocity-product acceleration (dJ/dt) dq follow
in closed form (u' is u turned by +90 deg, u'' = -u). The arm's directions are
u(q1) and u(q1 + q2); the tank's axis (sin q_t, -cos q_t) is u(q_t - 90 deg) and
the pendulum's u(q_l - 90 deg).

* Frozen m_p, l_p (eq. 7c): Kane's / d'Alembert's form of the equations,
  sum_b [m_b J_b^T a_b + I_b w_b (w_b . ddq)] + dV/dq = Q, with a_b = J_b ddq + (dJ_b/dt) dq,
  solved for ddq; no differentiation of D at all.
* Pouring (eq. 7b, the paper's time-varying Lagrangian, MODEL.md item 5): the
  residual d/dt (dL/ddq) - dL/dq - Q is evaluated numerically along
  q(t) = q + dq t + a t^2 / 2, with h_s(t) = rim_level(eta(t)), m_p(t) = m_p0 h_s / h_s0 and
  l_p(t) = l_p(h_s(t)) following, so that L(q, dq, t) carries l_p's rate
  in the pendulum's velocity and t-derivatives are taken by Richardson-extrapolated
  central differences. Q = [u1, u2, u3 - tau, tau], tau = -c l_p^2 cos^2(q_l) (dq_l - dq_t).

Units: angles [rad], rates [rad/s], accelerations [rad/s^2], torques [N m],
lengths [m], masses [kg], energies [J].
"""

import math

import numpy as np
import pytest

from pour_env.model import accelerations, mass_matrix, mechanical_energy
from pour_env.params import PourParams, pendulum_length, rim_level

PP = PourParams()
P = PP.as_array()
RHO = PP.m_p0 / PP.h_s0  # liquid mass per unit level [kg/m], eq. (1)
NINETY = 0.5 * math.pi
A1, A12, AT, AL = (np.eye(4)[0], np.eye(4)[0] + np.eye(4)[1], np.eye(4)[2], np.eye(4)[3])


def _u(a):
    return np.array([math.cos(a), math.sin(a)])


def bodies(mp, lp):
    """[(mass [kg], inertia about the CM [kg m^2], angular-rate coefficients, position terms)] of the 4 bodies.

    A position term (L [m], c, phi [rad]) contributes L u(c . q + phi). The last term of the
    pendulum (index 3) is the one whose length l_p varies while pouring.
    """
    p = PP
    arm = [(p.l1, A1, 0.0), (p.l2, A12, 0.0)]
    return [
        (p.m1, p.I1, A1, [(p.lc1, A1, 0.0)]),  # link 1's CM
        (p.m2, p.I2, A12, [(p.l1, A1, 0.0), (p.lc2, A12, 0.0)]),  # link 2's CM
        (p.m_t, p.I_t, AT, arm + [(p.l_t + p.l_ct, AT, -NINETY)]),  # tank's CM, below the rotation centre
        (mp, 0.0, AL, arm + [(p.l_t, AT, -NINETY), (lp, AL, -NINETY)]),  # point-mass pendulum
    ]


def point(terms, q, dq):
    """Position [m], Jacobian dp/dq [m/rad] (2x4) and (dJ/dt) dq [m/s^2] of a point given by terms."""
    pos, J, acc = np.zeros(2), np.zeros((2, 4)), np.zeros(2)
    for L, c, phi in terms:
        a = c @ q + phi
        pos += L * _u(a)
        J += L * np.outer(_u(a + NINETY), c)
        acc -= L * (c @ dq) ** 2 * _u(a)
    return pos, J, acc


def kane(q, dq, h_s):
    """Frozen-parameter D [kg m^2], bias = (velocity-product forces + dV/dq) [N m], T, V [J] at level h_s."""
    mp, lp = RHO * h_s, pendulum_length(h_s, PP.R)[0]
    D, bias, T, V = np.zeros((4, 4)), np.zeros(4), 0.0, 0.0
    for m, I, w, terms in bodies(mp, lp):
        pos, J, acc = point(terms, q, dq)
        v = J @ dq
        D += m * J.T @ J + I * np.outer(w, w)
        bias += m * J.T @ acc + PP.g * m * J[1]
        T += 0.5 * m * v @ v + 0.5 * I * (w @ dq) ** 2
        V += PP.g * m * pos[1]
    return D, bias, T, V


def viscous_forces(ql, deta, lp):
    """Generalised forces [N m] of the viscous torque on the pendulum and its reaction on the tank."""
    tau = -PP.c * lp**2 * math.cos(ql) ** 2 * deta
    return np.array([0.0, 0.0, -tau, tau])


def lagrangian_parts(q, dq, mp, lp, dlp):
    """L [J] and dL/d(dq) [kg m^2/s] with m_p, l_p and l_p's rate dlp [m/s] given (explicit time dependence)."""
    L, mom = 0.0, np.zeros(4)
    for i, (m, I, w, terms) in enumerate(bodies(mp, lp)):
        pos, J, _ = point(terms, q, dq)
        v = J @ dq
        if i == 3:
            v = v + dlp * _u(q[3] - NINETY)  # the pendulum mass slides along its rod at dl_p/dt
        L += 0.5 * m * v @ v + 0.5 * I * (w @ dq) ** 2 - PP.g * m * pos[1]
        mom += m * J.T @ v + I * w * (w @ dq)
    return L, mom


def liquid_on_rim(q, dq):
    """h_s [m], m_p [kg], l_p [m], dl_p/dt [m/s] when the surface sits on the rim: h_s = rim_level(q_l - q_t)."""
    h, dh_deta, _ = rim_level(q[3] - q[2], PP.R, PP.h_t)
    lp, dlp_dh, _ = pendulum_length(h, PP.R)
    return h, RHO * h, lp, dlp_dh * dh_deta * (dq[3] - dq[2])


def richardson(f, step):
    """df/dx at 0 by central differences at step and step/2, Richardson-extrapolated (error O(step^4))."""

    def central(s):
        return (f(s) - f(-s)) / (2 * s)

    return (4 * central(step / 2) - central(step)) / 3


def pouring_residual(q, dq, a, u, step=1e-4):
    """d/dt dL/d(dq) - dL/dq - Q [N m] of the time-varying Lagrangian at t = 0, and the size of its terms."""

    def momentum(t):
        qt, dqt = q + dq * t + 0.5 * a * t * t, dq + a * t
        return lagrangian_parts(qt, dqt, *liquid_on_rim(qt, dqt)[1:])[1]

    _, mp, lp, dlp = liquid_on_rim(q, dq)
    dp_dt = richardson(momentum, step)
    dL_dq = np.array(
        [richardson(lambda s, i=i: lagrangian_parts(q + s * np.eye(4)[i], dq, mp, lp, dlp)[0], step) for i in range(4)]
    )
    Q = np.array([u[0], u[1], u[2], 0.0]) + viscous_forces(q[3], dq[3] - dq[2], lp)
    return dp_dt - dL_dq - Q, np.linalg.norm(dp_dt) + np.linalg.norm(dL_dq) + np.linalg.norm(Q)


def random_state(rng):
    """Angles [rad] in a working range, rates up to 2 rad/s, torques up to 100 N m."""
    qt = rng.uniform(-1.0, 0.3)
    q = np.array([rng.uniform(-1.0, 1.5), rng.uniform(-2.0, 2.0), qt, qt + rng.uniform(-0.3, 0.8)])
    return q, rng.uniform(-2.0, 2.0, 4), rng.uniform(-100.0, 100.0, 3)


def model_acc(q, dq, h_s, pouring, u):
    *a, dh = accelerations(*q, *dq, h_s, pouring, *u, P)
    return np.array(a), dh


# -- frozen m_p, l_p ----------------------------------------------------------------


def test_mass_matrix_is_JT_M_J():
    """D(q, h_s) [kg m^2] of the model = sum_b m_b J_b^T J_b + I_b w_b w_b^T from the hand-written Jacobians."""
    rng = np.random.default_rng(1)
    for _ in range(20):
        q, dq, _ = random_state(rng)
        h_s = rng.uniform(0.09, 0.14)
        D = kane(q, dq, h_s)[0]
        np.testing.assert_allclose(mass_matrix(q, h_s, PP), D, rtol=1e-12, atol=1e-12 * np.abs(D).max())


def test_energy_matches_hand_written_T_and_V():
    """T = sum 1/2 m v^2 + 1/2 I w^2 and V = g sum m y [J] from the point velocities, against the model's."""
    rng = np.random.default_rng(2)
    for _ in range(20):
        q, dq, _ = random_state(rng)
        h_s = rng.uniform(0.09, 0.14)
        _, _, T, V = kane(q, dq, h_s)
        T_model, V_model = mechanical_energy(q, dq, h_s, PP)
        assert T_model == pytest.approx(T, rel=1e-12, abs=1e-12)
        assert V_model == pytest.approx(V, rel=1e-12, abs=1e-12)


def test_frozen_accelerations_match_kane():
    """Eq. (7c), m_p, l_p fixed at h_s: D ddq + bias = [u1, u2, u3 - tau, tau] solved independently [rad/s^2]."""
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(20):
        q, dq, u = random_state(rng)
        h_s = rng.uniform(0.09, 0.14)
        D, bias, _, _ = kane(q, dq, h_s)
        Q = np.append(u, 0.0) + viscous_forces(q[3], dq[3] - dq[2], pendulum_length(h_s, PP.R)[0])
        expected = np.linalg.solve(D, Q - bias)
        got, dh = model_acc(q, dq, h_s, False, u)
        assert dh == 0.0
        worst = max(worst, np.abs(got - expected).max() / np.abs(expected).max())
    assert worst < 1e-12, worst


# -- pouring: time-varying m_p(t), l_p(t) in the Lagrangian --------------------------


def rim_state(rng, h_lo, h_hi, deta_lo=0.05):
    """A state whose surface sits on the rim at a level in [h_lo, h_hi] [m] with eta rising."""
    h_s = rng.uniform(h_lo, h_hi)
    q, dq, u = random_state(rng)
    eta = PP.critical_angle(h_s)
    q[3] = q[2] + eta
    dq[3] = dq[2] + rng.uniform(deta_lo, 1.5)
    assert rim_level(eta, PP.R, PP.h_t)[0] == pytest.approx(h_s, rel=1e-12)
    return q, dq, u, h_s


@pytest.mark.parametrize(
    "branch, h_lo, h_hi",
    [
        ("wall: tan(eta) <= h_t/R, eq. (5)", 0.09, 0.14),
        ("triangle: tan(eta) > h_t/R, surface meets the bottom", 0.04, 0.08),
    ],
)
def test_pouring_accelerations_satisfy_time_varying_euler_lagrange(branch, h_lo, h_hi):
    """Eq. (7b): d/dt dL/d(dq) - dL/dq = Q [N m] with m_p(t), l_p(t) following h_s(t) = rim_level(eta(t)).

    Along q(t) = q + dq t + a t^2/2 the level follows eta(t) = q_l(t) - q_t(t), so
    dl_p/dt and d2l_p/dt2 = l_p' (h' (a_l - a_t) + h'' deta^2) + l_p'' dh^2 enter the
    momentum's rate: the model's accelerations a must solve this implicit equation.
    Richardson at step 1e-4 s: the truncation error falls as step^4 (checked: x123 per
    step / 3.3 at |a| ~ 1e3 rad/s^2, where 2e-3 s left 5e-6 relative) to ~1e-11 of the
    terms' size; rounding adds ~ eps |p| / step ~ 1e-12. Hence the 1e-9 bound.
    """
    rng = np.random.default_rng(4 if branch.startswith("wall") else 5)
    worst = 0.0
    for _ in range(10):
        q, dq, u, h_s = rim_state(rng, h_lo, h_hi)
        a, dh = model_acc(q, dq, h_s, True, u)
        _, dh_deta, _ = rim_level(q[3] - q[2], PP.R, PP.h_t)
        assert dh == pytest.approx(dh_deta * (dq[3] - dq[2]), rel=1e-12)  # eq. (6) on the rim, dh_s/dt < 0
        assert dh < 0.0
        r, scale = pouring_residual(q, dq, a, u)
        worst = max(worst, np.abs(r).max() / scale)
    assert worst < 1e-9, (branch, worst)


def test_pouring_coupling_survives_as_eta_rate_vanishes():
    """Documents MODEL.md item 8: the pouring and frozen accelerations differ even at deta = 0.

    With deta = 0 the level's and l_p's rates vanish, but d2l_p/dt2 = beta (a_l - a_t),
    beta = l_p'(h_s) h'(eta) [m/rad], does not: the pendulum mass then accelerates along
    its rod by d2l_p/dt2 u(q_l - 90 deg), adding m_p J_p^T u(q_l - 90 deg) d2l_p/dt2 [N m]
    to Kane's equations (zero in the q_l row: that push is along the rod). So pouring=True
    at deta -> 0+ is NOT the frozen model: the mode switch at deta = 0 is a jump in
    acceleration (not in state). Checked: the pouring accelerations solve that implicit
    equation and the time-varying Euler-Lagrange residual, the frozen ones do not.
    """
    rng = np.random.default_rng(6)
    k = np.array([0.0, 0.0, -1.0, 1.0])
    for _ in range(5):
        q, dq, u, h_s = rim_state(rng, 0.09, 0.14)
        dq[3] = dq[2]
        a_pour, dh = model_acc(q, dq, h_s, True, u)
        a_frozen, _ = model_acc(q, dq, h_s, False, u)
        assert dh == 0.0
        D, bias, _, _ = kane(q, dq, h_s)
        lp, dlp_dh, _ = pendulum_length(h_s, PP.R)
        J_p = point(bodies(RHO * h_s, lp)[3][3], q, dq)[1]
        b = RHO * h_s * J_p.T @ _u(q[3] - NINETY)
        assert abs(b[3]) < 1e-14
        beta = dlp_dh * rim_level(q[3] - q[2], PP.R, PP.h_t)[1]
        Q = np.append(u, 0.0) + viscous_forces(q[3], 0.0, lp)
        expected = np.linalg.solve(D + beta * np.outer(b, k), Q - bias)
        np.testing.assert_allclose(a_pour, expected, rtol=0, atol=1e-9 * np.abs(expected).max())
        r_pour, scale = pouring_residual(q, dq, a_pour, u)
        r_frozen, _ = pouring_residual(q, dq, a_frozen, u)
        assert np.abs(r_pour).max() < 1e-9 * scale
        assert np.abs(r_frozen).max() > 1e-5 * scale
        assert np.abs(a_pour - a_frozen).max() > 1e-5 * np.abs(a_frozen).max()

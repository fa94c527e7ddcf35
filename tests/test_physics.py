"""Physics checked against physics: energy, the analytic slosh frequency, mass bookkeeping,
the fast integrator against the reference solver and its convergence order."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from baselines.paper import paper_controller_row
from pour_env import model, sim
from pour_env._generated import dynamics_terms
from pour_env.control import PAPER_GAINS
from pour_env.lanes import advance
from pour_env.params import PAPER
from pour_env.reference import reference_solve


def _energy(X, p):
    return np.array([sum(model.mechanical_energy(x[:4], x[4:8], x[sim.HS], p)) for x in X])


def _swinging_state(p):
    x = sim.initial_state(p, q=(1.2, -0.9, -0.2, 0.15), dq=(0.5, -0.8, 1.0, -0.5))
    return x


def test_energy_is_conserved_without_viscosity_outflow_or_input():
    p = PAPER.replace(c=0.0)
    tr = reference_solve(p, _swinging_state(p), 10.0, control=sim.OPEN_LOOP, outflow=False)
    E = _energy(tr.X, p)
    assert np.ptp(E) / abs(E[0]) < 1e-6
    # and the motion is not trivial: the arm swings through a large angle
    assert np.ptp(tr.X[:, sim.Q1]) > 1.0


def test_viscous_dissipation_balances_the_energy_loss():
    """E(t) - E(0) = -int c l_p^2 cos^2(q_l) deta^2 dt (the reaction on the tank makes it dissipative)."""
    p = PAPER
    t = np.linspace(0, 3.0, 30001)
    tr = reference_solve(p, _swinging_state(p), 3.0, control=sim.OPEN_LOOP, outflow=False, t_eval=t)
    E = _energy(tr.X, p)
    P = p.as_array()
    loss = np.array([model.viscous_power(x[sim.QL], x[sim.DQT], x[sim.DQL], x[sim.HS], P) for x in tr.X])
    dissipated = np.concatenate([[0.0], np.cumsum((loss[1:] + loss[:-1]) / 2 * np.diff(t))])
    assert dissipated[-1] > 1e-3  # the check has something to check
    np.testing.assert_allclose(E - E[0], -dissipated, atol=1e-6 * abs(E[0]))


def test_power_balance_with_constant_torques():
    """dE/dt = u . dq - viscous loss, with u the generalised forces."""
    p = PAPER
    u = (3.0, -2.0, 0.4)
    t = np.linspace(0, 2.0, 20001)
    tr = reference_solve(p, _swinging_state(p), 2.0, torques=lambda t, y: u, outflow=False, t_eval=t)
    E = _energy(tr.X, p)
    P = p.as_array()
    power = np.array(
        [
            u[0] * x[4]
            + u[1] * x[5]
            + u[2] * x[6]
            - model.viscous_power(x[sim.QL], x[sim.DQT], x[sim.DQL], x[sim.HS], P)
            for x in tr.X
        ]
    )
    work = np.concatenate([[0.0], np.cumsum((power[1:] + power[:-1]) / 2 * np.diff(t))])
    np.testing.assert_allclose(E - E[0], work, atol=2e-6 * abs(E[0]))


@pytest.mark.parametrize("h_s", [0.14, 0.10, 0.05])
def test_liquid_in_a_fixed_tank_oscillates_at_the_analytic_slosh_frequency(h_s):
    """Arm and tank locked: the pendulum row of eq. (7a) alone, small amplitude, c = 0 -> f_s of eq. (2)."""
    p = PAPER.replace(c=0.0)
    P = p.as_array()
    mp, lp = p.liquid_mass(h_s), p.pendulum_length(h_s)
    q_fixed = (math.pi / 2, -math.pi / 2, -0.3)

    def rhs(t, y):
        terms = dynamics_terms(*q_fixed, y[0], 0.0, 0.0, 0.0, y[1], mp, lp, 0.0, 0.0, P)
        return [y[1], -terms[13] / terms[9]]  # M44 ddq_l + n4 = 0

    sol = solve_ivp(rhs, (0, 20), [1e-4, 0.0], method="DOP853", rtol=1e-11, atol=1e-14, dense_output=True)
    t = np.linspace(0, 20, 200001)
    y = sol.sol(t)[0]
    up = np.flatnonzero((y[:-1] < 0) & (y[1:] >= 0))
    t_up = t[up] - y[up] * (t[up + 1] - t[up]) / (y[up + 1] - y[up])
    f = (len(t_up) - 1) / (t_up[-1] - t_up[0])
    assert f == pytest.approx(p.slosh_frequency(h_s), rel=5e-3)
    assert f == pytest.approx(p.slosh_frequency(h_s), rel=1e-5)  # small-amplitude limit is exact to 1e-5


@pytest.fixture(scope="module")
def paper_runs():
    p = PAPER
    K = paper_controller_row(p)
    x0 = sim.initial_state(p)
    t = np.round(np.arange(3001) * 0.01, 10)
    ref = reference_solve(p, x0, 30.0, K=K, t_eval=t)
    fast = sim.simulate(p, x0, K, 30.0, dt=0.01, n_sub=1, pid="continuous")  # the env default: 10 ms RK4
    return ref, fast


def test_fast_integrator_agrees_with_reference_on_the_paper_scenario(paper_runs):
    ref, fast = paper_runs
    np.testing.assert_allclose(ref.t, fast.t, atol=1e-12)
    err = np.abs(ref.X[:, :4] - fast.X[:, :4]).max()
    assert err < 1e-4
    assert np.abs(ref.X[:, sim.HS] - fast.X[:, sim.HS]).max() < 1e-6


def test_reference_level_from_eq6_equals_the_ratchet():
    """h_s integrated by eq. (6) with events = min over the past of rim_level(eta): nothing poured twice.

    The solver's own points include every event, hence every maximum of eta."""
    p = PAPER
    ref = reference_solve(p, sim.initial_state(p), 10.0, K=paper_controller_row(p))
    rim = np.array([p.rim_level(x[sim.QL] - x[sim.QT]) for x in ref.X])
    ratchet = np.minimum.accumulate(np.minimum(rim, p.h_s0))
    np.testing.assert_allclose(ref.X[:, sim.HS], ratchet, atol=1e-8)
    assert len(ref.switches) >= 2  # the scenario does exercise the mode switches


def test_paper_scenario_final_level_and_mass(paper_runs):
    ref, fast = paper_runs
    for tr in (ref, fast):
        h = tr.X[-1, sim.HS]
        assert h == pytest.approx(0.1214, rel=5e-3)
        assert PAPER.liquid_mass(h) == pytest.approx(2.3785, rel=5e-3)


def test_rk4_convergence_order_is_four():
    """Without outflow switches (tank kept below the rim) the global error falls as h^4."""
    p = PAPER
    K = sim.controller_row(p, -0.2, PAPER_GAINS)
    x0 = sim.initial_state(p, q=(math.pi / 2, -math.pi / 2, 0.0, 0.05), dq=(0.0, 0.0, 0.3, 0.0))
    ref = reference_solve(p, x0, 2.0, K=K, t_eval=np.array([2.0]))
    assert not ref.switches
    errs = []
    for n_sub in (2, 4, 8):
        fast = sim.simulate(p, x0, K, 2.0, dt=0.02, n_sub=n_sub)
        errs.append(np.abs(fast.X[-1, :8] - ref.X[-1, :8]).max())
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all((orders > 3.6) & (orders < 4.4)), (errs, orders)


def test_fast_energy_drift_at_default_step_is_small():
    """Fast RK4 at the default 10 ms step, no input, c = 0, tank below the rim: energy drift < 1e-7."""
    p = PAPER.replace(c=0.0)
    x0 = sim.initial_state(p, q=(-math.pi / 2 + 0.1, 0.1, 0.05, 0.1), dq=(0.0, 0.0, 0.0, 0.0))  # hanging arm
    fast = sim.simulate(p, x0, np.zeros(sim.N_CTRL), 10.0, dt=0.01, n_sub=1, pid="open_loop")
    assert np.all(fast.X[:, sim.HS] == p.h_s0)  # no outflow happened, so energy must be conserved
    E = _energy(fast.X, p)
    assert np.ptp(E) / abs(E[0]) < 1e-7  # measured 2e-8 (pour bench prints it)


def test_mass_bookkeeping_under_random_tank_commands():
    """h_s never rises, stays positive, and liquid left + poured = m_p0 at every step."""
    p = PAPER
    rng = np.random.default_rng(0)
    K = sim.controller_row(p, 0.0, (0.0, 0.0, 0.0))
    X = sim.initial_state(p)[None, :].copy()
    Pb = p.as_array()[None, :]
    h = [X[0, sim.HS]]
    for w3 in rng.uniform(-1.45, 0.3, 600).repeat(5):
        advance(X, np.array([w3]), False, K[None, :], Pb, Pb, 0.01, 4)
        h.append(X[0, sim.HS])
    h = np.array(h)
    assert np.all(np.diff(h) <= 0) and h[-1] > 0 and h[-1] < 0.7 * p.h_s0
    left, poured = p.m_p0 * h / p.h_s0, p.m_p0 * (1 - h / p.h_s0)
    np.testing.assert_allclose(left + poured, p.m_p0, rtol=1e-15)

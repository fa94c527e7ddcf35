"""The model over a whole pour (issue 15, item 2): the tank starts upright at rest (q_t = q_l = 0, the arm at
(pi/2, -pi/2)), tilts, pours and returns upright. Physics checked against physics: the onset angle (4), the
ratchet of docs/MODEL.md item 7 on the way back, energy and mass over the cycle, the rim's two branches.

The tank is driven by law (8) with w3 held over each 10 ms control period (``sim.HOLD_W3``, as the env's w3
action does) and the state is recorded every DT_FINE = 1 ms (RK4 steps of 1 ms), unless a test says otherwise.
"""

import math

import numpy as np
import pytest

from pour_env import model, sim
from pour_env.control import PAPER_GAINS, W3_RANGE, commanded_accelerations, inverse_dynamics
from pour_env.params import PAPER, critical_angle, rim_level
from pour_env.reference import reference_solve
from pour_env.task import in_domain

UPRIGHT = (math.pi / 2, -math.pi / 2, 0.0, 0.0)
"""The new task's start: arm at (pi/2, -pi/2), tank upright, surface level."""
PERIOD = 0.01
"""Control period [s]: w3 is held over it."""
DT_FINE = 0.001
"""Fine sample [s]: the RK4 step and the recording interval."""
ETA_TRIANGLE = math.atan(PAPER.h_t / PAPER.R)
"""eta [rad] past which the rim level is the triangle branch (tan(eta) > h_t / R, h < h_t / 2)."""


def _upright(p):
    return sim.initial_state(p, q=UPRIGHT, dq=(0.0, 0.0, 0.0, 0.0))


def _run(w3_of_t, t_end, p=PAPER, dt=DT_FINE):
    """Law (8) from upright at rest, w3 = w3_of_t(t) [rad] sampled at each control period's start and held;
    the state recorded every dt [s] (one RK4 step each). Returns (t, X)."""
    K = sim.controller_row(p, 0.0)[None, :]
    P = p.as_array()[None, :]
    X = _upright(p)[None, :].copy()
    n, per = int(round(t_end / dt)), int(round(PERIOD / dt))
    out = np.empty((n + 1, sim.N_STATE))
    out[0] = X[0]
    for k in range(n):
        sim.advance_one(X, 0, w3_of_t((k // per) * PERIOD), sim.HOLD, K, P, P, dt, 1)
        out[k + 1] = X[0]
    return dt * np.arange(n + 1), out


def _reference(w3_of_t, t_end, p=PAPER):
    """:func:`_run` on the reference solver (DOP853, events at every outflow switch, h_s by eq. (6)): one
    solve per control period with its w3 held, recorded every DT_FINE. Returns (t, X)."""
    K = sim.controller_row(p, 0.0)
    y = _upright(p)
    per = int(round(PERIOD / DT_FINE))
    Xs = [y[None, :]]
    for k in range(int(round(t_end / PERIOD))):
        t_eval = DT_FINE * np.arange(1, per + 1)
        tr = reference_solve(p, y, PERIOD, K=K, w3=w3_of_t(k * PERIOD), control=sim.HOLD_W3, t_eval=t_eval)
        Xs.append(tr.X)
        y = tr.X[-1].copy()
    X = np.concatenate(Xs)
    return DT_FINE * np.arange(len(X)), X


def _smooth(a, b, t0, T):
    """w3(t) [rad] going from a to b along a smoothstep over [t0, t0 + T] [s]."""

    def w3(t):
        s = min(max((t - t0) / T, 0.0), 1.0)
        return a + (b - a) * s * s * (3.0 - 2.0 * s)

    return w3


def _cycle(theta, t_tilt=2.0, t_hold=2.0, t_return=2.0, back=0.0):
    """Smooth tilt to w3 = theta, hold, smooth return to w3 = back [rad]."""
    tilt, ret = _smooth(0.0, theta, 0.0, t_tilt), _smooth(theta, back, t_tilt + t_hold, t_return)
    return lambda t: tilt(t) if t < t_tilt + t_hold else ret(t)


def _eta(X):
    return X[:, sim.QL] - X[:, sim.QT]


def _ratchet(X, p=PAPER):
    """The level of docs/MODEL.md item 7 from the recorded eta: min(h_s0, rim_level(max over the past of eta))."""
    peak = np.maximum.accumulate(_eta(X))
    return np.minimum(p.h_s0, [p.rim_level(e) for e in peak])


def _between_samples(X, p=PAPER, dt=DT_FINE):
    """How far eta [rad] and the rim level [m] can go past their sampled values between two samples dt [s]
    apart: only where eta peaks inside the interval (deta > 0 at its start, < 0 at its end), and there by at
    most |eta''| dt^2 / 8, eta'' taken from the recorded rates (doubled, for its variation over the interval);
    the level moves by |dh/deta| times that. The integrator pours up to its in-step peak (on a Hermite
    interpolant), the samples miss it: that is the only slack the ratchet checks allow."""
    deta = X[:, sim.DQL] - X[:, sim.DQT]
    peaked = (deta[:-1] > 0) & (deta[1:] < 0)
    d_eta = 2.0 * np.abs(np.diff(deta))[peaked].max(initial=0.0) * dt / 8.0
    slope = max(abs(rim_level(e, p.R, p.h_t)[1]) for e in _eta(X))
    return d_eta, slope * d_eta


def _domain(X, p=PAPER):
    P = p.as_array()
    return np.array([in_domain(X, k, P) for k in range(len(X))])


def _energy(X, p):
    return np.array([sum(model.mechanical_energy(x[:4], x[4:8], x[sim.HS], p)) for x in X])


def _integral(t, f):
    return np.concatenate([[0.0], np.cumsum((f[1:] + f[:-1]) / 2 * np.diff(t))])


# 1. Onset ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("fraction", [0.2, 0.4, 0.6, 0.8, 0.9, 0.95, 0.98, 0.99, 0.995, -0.5, -0.9])
def test_held_angle_below_onset_pours_nothing(fraction):
    """Tank tilted smoothly (3 s) to q_t = -fraction eta_c0 and held 2 s: while the margin to the onset angle
    eta_c0 of eq. (4) exceeds the slosh (the surface's tilt |q_l| plus the tank's overshoot), h_s stays h_s0
    exactly. Negative fractions tilt back (eta < 0): nothing pours and the back rim stays out of reach."""
    p = PAPER
    theta = -fraction * p.eta_c0
    t, X = _run(_smooth(0.0, theta, 0.0, 3.0), 5.0)
    overshoot = max(0.0, np.max(np.sign(theta) * X[:, sim.QT]) - abs(theta))
    slosh = np.abs(X[:, sim.QL]).max() + overshoot
    margin = p.eta_c0 - abs(theta)
    assert margin > slosh, (margin, slosh)  # the premise (measured slosh 0.2e-3 to 0.9e-3 rad)
    assert np.all(X[:, sim.HS] == p.h_s0)
    assert np.abs(_eta(X)).max() < p.eta_c0
    assert abs(X[-1, sim.QT] - theta) < 1e-3  # the tank did get there: law (8) tracks the held w3
    assert _domain(X).all()


@pytest.mark.parametrize("fraction", [0.5, 0.9, 0.95, 0.99])
def test_step_to_a_held_angle_pours_only_if_the_slosh_lifts_eta_past_onset(fraction):
    """A step of w3 to -fraction eta_c0 excites the slosh: outflow happens iff eta (at the fine sample) passes
    eta_c0, where the margin exceeds the slosh nothing pours, and outflow starts at the first sample past eta_c0.
    (Measured: eta overshoots the held angle by 5e-3 rad, so 1 % below onset does pour.)"""
    p = PAPER
    theta = -fraction * p.eta_c0
    t, X = _run(lambda t: theta, 4.0)
    eta, h = _eta(X), X[:, sim.HS]
    slosh = np.abs(X[:, sim.QL]).max() + max(0.0, -X[:, sim.QT].min() - abs(theta))
    d_eta, _ = _between_samples(X)
    poured = h[-1] < p.h_s0
    if p.eta_c0 - abs(theta) > slosh:
        assert not poured
    if abs(eta.max() - p.eta_c0) > d_eta:  # not decided between two samples
        assert poured == (eta.max() > p.eta_c0)
    if poured:
        assert np.argmax(h < p.h_s0) == np.argmax(eta > p.eta_c0)


@pytest.mark.parametrize("rate", [0.05, 0.3])
def test_outflow_starts_when_eta_reaches_the_onset_angle(rate):
    """A slow ramp of w3 (rate [rad/s], after a smooth 1 s start) through the onset angle: h_s = h_s0 exactly
    until the first fine sample at which eta >= eta_c0, and outflow starts there (so within 1 ms of the moment
    eta reaches eta_c0, interpolated between samples); at the env's 10 ms step (one RK4 step per period) it
    shows in the first period that ends after that moment."""
    p = PAPER

    def w3(t):
        if t < 1.0:  # rate ramped up smoothly: -rate (3 s^2 - 2 s^3), integrated
            return -rate * (t**3 - 0.5 * t**4)
        return -rate * (t - 0.5)

    t_end = 1.0 + (p.eta_c0 + 0.1) / rate
    t, X = _run(w3, t_end)
    eta, h = _eta(X), X[:, sim.HS]
    k = int(np.argmax(eta >= p.eta_c0))
    assert k > 0 and np.all(np.diff(eta[k - 10 : k + 10]) > 0)  # crossed once, rising
    t_cross = t[k - 1] + (p.eta_c0 - eta[k - 1]) / (eta[k] - eta[k - 1]) * DT_FINE
    assert np.all(h[:k] == p.h_s0)
    k_flow = int(np.argmax(h < p.h_s0))
    assert k_flow == k
    assert 0.0 <= t[k_flow] - t_cross <= DT_FINE  # measured 0.10 ms and 0.45 ms
    # the level then follows the rim: h_s = rim_level(eta) while the tilt goes on
    np.testing.assert_allclose(h[k:], [p.rim_level(e) for e in eta[k:]], rtol=0, atol=1e-12)
    # the env's step: 10 ms, one RK4 step per period (its trajectory is within 1e-5 rad of the fine one, so
    # it crosses eta_c0 within 1 ms of t_cross)
    t10, X10 = _run(w3, t_end, dt=PERIOD)
    k10 = int(np.argmax(X10[:, sim.HS] < p.h_s0))
    assert np.all(X10[:k10, sim.HS] == p.h_s0)
    assert -1e-3 < t10[k10] - t_cross <= PERIOD + 1e-3  # measured 4.1 ms and 2.4 ms


@pytest.mark.parametrize("fraction", [1.005, 1.05, 1.3])
def test_held_angle_past_onset_pours_to_the_rim_level_of_the_largest_eta(fraction):
    """The contrast: held past eta_c0, the tank pours; the level ends at rim_level(max eta), the ratchet."""
    p = PAPER
    t, X = _run(_smooth(0.0, -fraction * p.eta_c0, 0.0, 3.0), 5.0)
    h = X[:, sim.HS]
    _, dh = _between_samples(X)
    assert h[-1] < p.h_s0
    assert np.all(h <= _ratchet(X) + 1e-12) and np.all(h >= _ratchet(X) - dh - 1e-12)
    assert np.argmax(h < p.h_s0) == np.argmax(_eta(X) > p.eta_c0)


# 2. Outflow stops on the return -------------------------------------------------------------------


def _check_ratchet(X, p=PAPER):
    """h_s = min(h_s0, rim_level(max eta so far)) at every sample, up to the peaks between samples; and the
    level drops at a sample iff eta passes its previous maximum (and eta_c0) there."""
    h, eta = X[:, sim.HS], _eta(X)
    d_eta, dh = _between_samples(X, p)
    ratchet = _ratchet(X, p)
    assert np.all(h <= ratchet + 1e-12)
    assert np.all(h >= ratchet - dh - 1e-12)
    previous = np.maximum(np.maximum.accumulate(eta)[:-1], p.eta_c0)
    drop = h[1:] < h[:-1]
    reached = np.maximum(eta[:-1], eta[1:]) + d_eta  # the most eta can reach in each interval
    assert np.all(reached[drop] > previous[drop])  # a drop only where eta reached a new maximum
    assert np.all(drop[eta[1:] > previous + d_eta])  # and there, always
    return np.flatnonzero(drop & ~np.r_[False, drop[:-1]]) + 1  # the samples where outflow (re)starts


def test_smooth_return_stops_outflow_and_the_level_follows_the_ratchet():
    """Tilt past onset (w3 to -0.6 rad in 2 s), hold 2 s, smooth return to upright in 2 s: h_s follows the
    ratchet everywhere, and is constant from eta's largest value on (reached in the hold, before the return)."""
    p = PAPER
    t, X = _run(_cycle(-0.6), 8.0)
    eta, h = _eta(X), X[:, sim.HS]
    starts = _check_ratchet(X, p)
    k_return = int(round(4.0 / DT_FINE))
    k_peak = int(np.argmax(eta))  # in the hold (slosh on the tank's approach), before the return
    assert h[-1] < p.rim_level(0.55)  # it did pour (to 0.1229 m, 0.335 kg)
    assert k_peak < k_return and np.all(h[k_peak + 1 :] == h[-1])
    assert eta[-1] < 0.01 and abs(X[-1, sim.QT]) < 1e-2  # back upright
    assert t[starts[0]] > 1.0 and len(starts) >= 2  # outflow stopped and restarted in the hold (slosh)
    assert _domain(X).all()


def test_smooth_cycle_agrees_with_the_reference_solver():
    """The cycle above on the reference solver (events at every switch, h_s by eq. (6), not by the ratchet):
    the two agree to the tolerances of tests/test_physics.py, and the reference's level is the ratchet's."""
    p = PAPER
    w3 = _cycle(-0.6)
    t, X = _run(w3, 8.0)
    tr, Xr = _reference(w3, 8.0)
    np.testing.assert_allclose(tr, t, atol=1e-9)
    assert np.abs(Xr[:, :4] - X[:, :4]).max() < 1e-4  # measured 4e-7 rad
    assert np.abs(Xr[:, sim.HS] - X[:, sim.HS]).max() < 1e-6  # measured 3e-8 m
    np.testing.assert_allclose(Xr[:, sim.HS], _ratchet(Xr, p), rtol=0, atol=1e-8)
    k_return = int(round(4.0 / DT_FINE))
    assert np.all(Xr[k_return:, sim.HS] == Xr[k_return, sim.HS])  # eq. (7c) exactly: dh_s = 0


def _step_cycle(theta=-0.6, t_hold=3.0, back=0.0):
    return lambda t: theta if t < t_hold else back


def test_fast_return_restarts_outflow_only_where_eta_passes_its_previous_maximum():
    """A step of w3 to -0.6 rad, held 3 s, then a step back to 0: the steps excite a large slosh. Outflow
    (re)starts exactly at the samples where eta passes its previous maximum: three times in the hold (the slosh
    rides on the tank's approach), never after the return step (the slosh, |q_l| up to 0.05 rad, is far below
    the 0.6 rad the tank came back)."""
    p = PAPER
    t, X = _run(_step_cycle(), 6.0)
    starts = _check_ratchet(X, p)
    k_return = int(round(3.0 / DT_FINE))
    h = X[:, sim.HS]
    eta = _eta(X)
    assert np.abs(X[k_return:, sim.QL]).max() > 0.03  # the return does slosh (measured 0.046 rad)
    assert len(starts) >= 2 and t[starts[-1]] < 3.0
    assert eta[k_return:].max() < eta[:k_return].max()  # measured 0.5933 against 0.6019 rad
    assert np.all(h[k_return:] == h[k_return])
    assert _domain(X).all()


def test_fast_cycle_outflow_intervals_agree_with_the_reference_solver():
    """The step cycle on the reference solver: its outflow (located by events) starts and stops at the samples
    where the fast path's does, within a sample, and the levels agree to 1e-6 m."""
    p = PAPER
    w3 = _step_cycle()
    t, X = _run(w3, 6.0)
    _, Xr = _reference(w3, 6.0)
    assert np.abs(Xr[:, :4] - X[:, :4]).max() < 1e-4  # measured 4e-7 rad
    assert np.abs(Xr[:, sim.HS] - X[:, sim.HS]).max() < 1e-6  # measured 3e-8 m

    def edges(h):
        drop = np.r_[False, h[1:] < h[:-1]]
        return np.flatnonzero(drop[1:] != drop[:-1]) + 1

    fast, ref = edges(X[:, sim.HS]), edges(Xr[:, sim.HS])
    assert len(fast) == len(ref) >= 4
    assert np.abs(fast - ref).max() <= 1
    np.testing.assert_allclose(Xr[:, sim.HS], _ratchet(Xr, p), rtol=0, atol=_between_samples(Xr, p)[1] + 1e-8)


# 3. Energy and mass over the cycle ------------------------------------------------------------------


def _swinging_upright_tank(p):
    """Tank upright at rest, the surface tilted by 0.2 rad (below eta_c0), the arm hanging near its open-loop
    equilibrium (the task's raised arm would fall without input)."""
    return sim.initial_state(p, q=(-math.pi / 2 + 0.03, 0.03, 0.0, 0.2), dq=(0.0, 0.0, 0.0, 0.0))


def test_energy_is_conserved_from_an_upright_tank_without_viscosity():
    """Open loop, c = 0, no outflow: the fast path at the env's 10 ms step and the reference conserve energy."""
    p = PAPER.replace(c=0.0)
    x0 = _swinging_upright_tank(p)
    fast = sim.simulate(p, x0, np.zeros(sim.N_CTRL), 10.0, dt=0.01, n_sub=1, pid="open_loop")
    assert np.all(fast.X[:, sim.HS] == p.h_s0)  # nothing poured: energy must be conserved
    assert np.ptp(fast.X[:, sim.QT]) > 0.2 and np.ptp(_eta(fast.X)) > 0.3  # tank rocks, liquid sloshes
    E = _energy(fast.X, p)
    assert np.ptp(E) / abs(E[0]) < 1e-7  # measured 1.6e-8
    ref = reference_solve(p, x0, 10.0, control=sim.OPEN_LOOP, t_eval=fast.t)
    assert not ref.switches
    assert np.ptp(_energy(ref.X, p)) / abs(E[0]) < 1e-9


def test_viscous_dissipation_balances_the_energy_loss_from_an_upright_tank():
    """c > 0: E(t) - E(0) = -int c l_p^2 cos^2(q_l) deta^2 dt, on the reference and on the fast path (1 ms)."""
    p = PAPER
    P = p.as_array()
    x0 = _swinging_upright_tank(p)
    t = np.round(np.arange(3001) * DT_FINE, 12)
    ref = reference_solve(p, x0, 3.0, control=sim.OPEN_LOOP, t_eval=t)
    fast = sim.simulate(p, x0, np.zeros(sim.N_CTRL), 3.0, dt=DT_FINE, n_sub=1, pid="open_loop")
    for X in (ref.X, fast.X):
        assert np.all(X[:, sim.HS] == p.h_s0)
        E = _energy(X, p)
        loss = np.array([model.viscous_power(x[sim.QL], x[sim.DQT], x[sim.DQL], x[sim.HS], P) for x in X])
        dissipated = _integral(t, loss)
        assert dissipated[-1] > 5e-3  # measured 0.0123 J
        # measured 1.4e-10 |E0| on both (the trapezoid's error): 3e-4 of the energy dissipated at most
        np.testing.assert_allclose(E - E[0], -dissipated, atol=1e-8 * abs(E[0]))


def test_power_balance_over_a_sub_onset_cycle_from_the_raised_arm():
    """From the task's start, law (8) tilts the tank smoothly to 0.8 eta_c0 and back (w3 continuous in time, on
    the reference solver): no outflow, and dE/dt = u . dq - viscous loss, u the generalised forces of (8)."""
    p = PAPER
    P = p.as_array()
    K = sim.controller_row(p, 0.0)
    tilt, ret = _smooth(0.0, -0.8 * p.eta_c0, 0.0, 1.5), _smooth(-0.8 * p.eta_c0, 0.0, 2.0, 1.5)

    def torques(t, y):
        w3 = tilt(t) if t < 2.0 else ret(t)
        v = commanded_accelerations(*y[:3], *y[4:7], K[sim.K_QD1], K[sim.K_QD2], w3, K[sim.K_K1], K[sim.K_K2])
        return inverse_dynamics(*y[:3], *y[4:7], *v, P)

    t = np.round(np.arange(4001) * DT_FINE, 12)
    ref = reference_solve(p, _upright(p), 4.0, torques=torques, t_eval=t)
    X = ref.X
    assert np.all(X[:, sim.HS] == p.h_s0) and not ref.switches
    assert -X[:, sim.QT].min() > 0.75 * p.eta_c0
    u = np.array([torques(tk, x) for tk, x in zip(t, X)])
    loss = np.array([model.viscous_power(x[sim.QL], x[sim.DQT], x[sim.DQL], x[sim.HS], P) for x in X])
    work = _integral(t, np.einsum("ij,ij->i", u, X[:, sim.DQ1 : sim.DQT + 1]) - loss)
    E = _energy(X, p)
    assert np.abs(work).max() > 1e-1  # measured 0.167 J
    np.testing.assert_allclose(E - E[0], work, atol=1e-8 * np.abs(E).max())  # measured 2e-10


def _pid_cycle(p, qdt, t_phase=8.0):
    """The sampled PID (9) with the paper's gains at the env's 10 ms step (one RK4 step): reference q_dt from
    upright, then q_dt = 0 from where it got (the integrator carried on). Returns (t, X, K rows by period)."""
    K1, K2 = sim.controller_row(p, qdt, PAPER_GAINS), sim.controller_row(p, 0.0, PAPER_GAINS)
    a = sim.simulate(p, _upright(p), K1, t_phase, dt=PERIOD, n_sub=1, pid="sampled")
    b = sim.simulate(p, a.X[-1], K2, t_phase, dt=PERIOD, n_sub=1, pid="sampled")
    X = np.concatenate([a.X, b.X[1:]])
    n = int(round(t_phase / PERIOD))
    return PERIOD * np.arange(len(X)), X, [K1] * n + [K2] * n


def _pid_reference(p, X0, Ks):
    """The sampled PID on the reference solver: w3 sampled from the state at each period and held, then
    z += T (q_dt - q_t), as sim.advance_sampled_pid does. Returns X at the periods' ends and the largest eta
    (including the events: every maximum of eta while pouring)."""
    y = X0.copy()
    out, peak = [y.copy()], _eta(y[None, :])[0]
    for K in Ks:
        w3, e = sim.pid_sample(y[None, :], 0, K[None, :], -np.inf, np.inf)
        tr = reference_solve(p, y, PERIOD, K=K, w3=w3, control=sim.HOLD_W3)
        peak = max(peak, _eta(tr.X).max())
        y = tr.X[-1].copy()
        y[sim.Z] += PERIOD * e
        out.append(y.copy())
    return np.array(out), peak


def test_mass_over_a_sampled_pid_cycle_is_the_ratchets_and_the_references():
    """Tilt-pour-return under the sampled PID (q_dt = -0.6 rad for 8 s, then 0 for 8 s): the poured mass
    m_p0 - m_p(h_s) is params.poured_mass at rim_level(largest eta), the level never rises, and the fast path
    agrees with the reference solver to the tolerances of tests/test_physics.py."""
    p = PAPER
    t, X, Ks = _pid_cycle(p, -0.6)
    h = X[:, sim.HS]
    assert np.all(np.diff(h) <= 0.0)
    assert abs(X[-1, sim.QT]) < 0.05 and X[:, sim.QT].min() < -0.6  # tilted past -0.6 rad, came back
    Xr, peak = _pid_reference(p, X[0], Ks)
    assert np.abs(Xr[:, :4] - X[:, :4]).max() < 1e-4  # measured 1.2e-6 rad
    assert np.abs(Xr[:, sim.HS] - h).max() < 1e-6  # measured 1.0e-7 m
    poured = p.m_p0 - p.liquid_mass(h[-1])
    assert poured == pytest.approx(p.poured_mass(h[-1]), rel=1e-14)
    assert poured > 0.3  # 0.409 kg
    # the ratchet: the largest eta on the reference (events included) sets the level, to within 1e-6 m
    assert poured == pytest.approx(p.poured_mass(p.rim_level(peak)), abs=1e-6 * p.m_p0 / p.h_s0)
    # and on the fast path's own 10 ms samples, up to the peaks between them
    _, dh = _between_samples(X, p, dt=PERIOD)
    assert _ratchet(X, p)[-1] - dh - 1e-12 <= h[-1] <= _ratchet(X, p)[-1] + 1e-12


# 4. Rim geometry where the cycle visits it -----------------------------------------------------------


def test_large_pour_crosses_to_the_triangle_branch_with_a_continuous_level():
    """A cycle to w3 = -1.0 rad (past tan(eta) = h_t / R, h < h_t / 2) and back: the level passes h_t / 2 with
    no jump and no kink (the branches meet with equal value and slope), and the ratchet holds on both sides."""
    p = PAPER
    t, X = _run(_cycle(-1.0), 8.0)
    eta, h = _eta(X), X[:, sim.HS]
    assert eta.max() > ETA_TRIANGLE and h[-1] < p.h_t / 2
    _check_ratchet(X, p)
    k = int(np.argmax(h < p.h_t / 2))  # the sample past the switch
    assert eta[k - 1] <= ETA_TRIANGLE < eta[k]
    # no jump: dh per sample near the switch is dh/deta at the switch times deta per sample
    # (a chord's slope is dh/deta somewhere between its ends; d2h/deta2 / (dh/deta) is 2 tan(eta) = 2.4 on the
    # wall side and -2 / tan(eta) = -1.6 on the triangle side, so it is within 3 |eta - switch| of the slope there)
    slope = -p.R / 2 * (1.0 + (p.h_t / p.R) ** 2)  # the wall branch's dh/deta at the switch
    for j in (k - 1, k, k + 1):
        distance = max(abs(eta[j] - ETA_TRIANGLE), abs(eta[j - 1] - ETA_TRIANGLE))
        chord = (h[j] - h[j - 1]) / (eta[j] - eta[j - 1])
        assert chord == pytest.approx(slope, rel=3.0 * distance)  # measured 1e-3 at 5.5e-4 rad
    assert _domain(X).all()


@pytest.mark.parametrize("theta", [-0.6, -1.0])
@pytest.mark.parametrize("how", ["smooth", "step"])
def test_back_tilt_on_the_return_stays_in_the_domain(theta, how):
    """After a pour, a return past upright to w3 = W3_RANGE's top (back-tilted, eta < 0), smooth or a step: the
    state stays in the model's domain (the back rim stays out of reach, eta > -eta_c(h_s)) and nothing pours."""
    p = PAPER
    back = W3_RANGE[1]
    w3 = _cycle(theta, back=back) if how == "smooth" else _step_cycle(theta, t_hold=4.0, back=back)
    t, X = _run(w3, 8.0)
    eta, h = _eta(X), X[:, sim.HS]
    k_return = int(round(4.0 / DT_FINE))
    assert eta[k_return:].min() < -0.9 * back  # measured -0.099 to -0.116 rad
    assert np.all(h[k_return:] == h[-1])
    margin = eta[k_return:] + np.array([critical_angle(hk, p.R, p.h_t) for hk in h[k_return:]])
    assert margin.min() > 0.4  # measured 0.49 (0.6 rad tilt), 0.85 (1.0 rad): the pour lowered the level
    assert _domain(X).all()

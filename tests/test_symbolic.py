"""The CasADi model (pour_env.symbolic) against the compiled one it is retraced from."""

import numpy as np
import pytest

ca = pytest.importorskip("casadi")

from pour_env import sim, symbolic  # noqa: E402
from pour_env.control import tank_angle_for_mass  # noqa: E402
from pour_env.params import PAPER  # noqa: E402
from pour_env.scenarios import HARD_RANGES, sample  # noqa: E402


def _random_case(rng):
    """A random state near the pouring regime, with a randomised plant and its nominal model."""
    scen = sample(rng, HARD_RANGES, {})
    x = sim.initial_state(scen.plant)
    x[:4] += rng.normal(0, 0.2, 4)
    x[4:8] = rng.normal(0, 1.0, 4)
    x[sim.HS] = scen.plant.h_s0 * rng.uniform(0.6, 1.0)
    K = sim.controller_row(scen.nominal, rng.uniform(-1.0, -0.2))
    return x, rng.uniform(-1.2, 0.0), scen.plant.as_array(), scen.nominal.as_array(), K


@pytest.mark.parametrize("outflow", ["hold", "pouring"])
def test_symbolic_model_matches_the_compiled_one_at_random_states(outflow):
    f = symbolic.dynamics(outflow)
    rng = np.random.default_rng(7)
    for _ in range(50):
        x, w3, P, Pc, K = _random_case(rng)
        ref = sim.closed_loop_rhs(*x[:8], 0.0, x[sim.HS], w3, sim.HOLD_W3, outflow == "pouring", K, P, Pc)
        want = np.array([*ref[:8], ref[10]])
        got = np.array(f(x[: symbolic.N_X], w3, P, Pc, K)).ravel()
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)


def test_exact_outflow_switches_by_the_simulators_rule_and_smooth_converges_to_it():
    exact, hold, pour = (symbolic.dynamics(m) for m in ("exact", "hold", "pouring"))
    sharp = symbolic.dynamics("smooth", rate_sharpness=1e6, level_sharpness=1e8)
    rng = np.random.default_rng(3)
    seen = set()
    for _ in range(200):
        x, w3, P, Pc, K = _random_case(rng)
        x = x[: symbolic.N_X]
        rim = float(symbolic.rim(x, P))
        x[8] = rim + rng.choice([-1e-3, 1e-3])  # just below or above the rim
        pouring = x[7] > x[6] and rim <= x[8]
        seen.add(pouring)
        want = np.array((pour if pouring else hold)(x, w3, P, Pc, K)).ravel()
        np.testing.assert_array_equal(np.array(exact(x, w3, P, Pc, K)).ravel(), want)
        np.testing.assert_allclose(np.array(sharp(x, w3, P, Pc, K)).ravel(), want, rtol=1e-6, atol=1e-6)
    assert seen == {False, True}


def test_ratchet_and_rim_are_eq_5():
    x = np.zeros(symbolic.N_X)
    x[2], x[3], x[8] = -0.6, 0.05, PAPER.h_s0
    P = PAPER.as_array()
    assert float(symbolic.rim(x, P)) == pytest.approx(PAPER.rim_level(0.65), rel=1e-14)
    assert float(symbolic.ratchet(x, P)[8]) == pytest.approx(min(PAPER.h_s0, PAPER.rim_level(0.65)), rel=1e-14)


def test_linearization_matches_central_differences_of_the_compiled_model():
    q_t = tank_angle_for_mass(0.3, PAPER)
    h = PAPER.h_s0 * (1 - 0.3 / PAPER.m_p0)
    nominal = PAPER.replace(m_t=PAPER.m_t * 1.2)
    A, B, f0 = symbolic.linearize(q_t, h, PAPER, nominal)
    K = sim.controller_row(nominal, q_t)
    x0 = np.array([np.pi / 2, -np.pi / 2, q_t, 0, 0, 0, 0, 0])
    P, Pc = PAPER.as_array(), nominal.as_array()

    def f(x, w3):
        return np.array(sim.closed_loop_rhs(*x, 0.0, h, w3, sim.HOLD_W3, False, K, P, Pc)[:8])

    eps = 1e-6
    A_fd = np.column_stack([(f(x0 + eps * e, q_t) - f(x0 - eps * e, q_t)) / (2 * eps) for e in np.eye(8)])
    B_fd = (f(x0, q_t + eps) - f(x0, q_t - eps)) / (2 * eps)
    np.testing.assert_allclose(A, A_fd, atol=1e-6 * np.abs(A).max())
    np.testing.assert_allclose(B.ravel(), B_fd, atol=1e-6 * np.abs(B).max())
    np.testing.assert_allclose(f0, f(x0, q_t), atol=1e-12)
    assert np.abs(f0).max() > 0  # the nominal law misjudges the tank mass: a residual acceleration
    # the slosh mode: the lightly damped pair, near eq. (2)'s pendulum frequency at that level
    ev = np.linalg.eigvals(A)
    slosh = ev[np.argmax(np.abs(ev.imag))]
    assert abs(abs(slosh) / (2 * np.pi * PAPER.slosh_frequency(h)) - 1) < 0.1

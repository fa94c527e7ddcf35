"""The torch rollouts (pour_env.torch) against the numba path they are retraced from, and their gradients."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from pour_env import _generated, scenarios, sim  # noqa: E402
from pour_env import torch as pt  # noqa: E402
from pour_env.control import PAPER_GAINS, W3_RANGE  # noqa: E402
from pour_env.params import PourParams  # noqa: E402

AT_THE_RIM = {
    "target_mass": 0.30934391430432984,
    "h_s0": 0.12122482804178589,
    "c_scale": 1.4390146847121699,
    "m_t_scale": 1.0206564189562044,
    "dq_t0": -0.10472034403390085,
    "dq_l0": 0.3432055683175378,
}
"""A scenario whose initial state is at the rim to the last ulp: with torch's own sin and cos the first stage's
outflow decision flipped (1.6e-4 rad/s after one step), with the kernels' sincos it does not."""


def _batch(n_random, seed=1):
    """The paper's scenario under the paper's gains, the scenario at the rim, then random scenarios (hard ranges)
    under random gains."""
    rng = np.random.default_rng(seed)
    scs = [scenarios.build({}), scenarios.build(AT_THE_RIM)]
    scs += [scenarios.sample(rng, scenarios.HARD_RANGES, {}) for _ in range(n_random)]
    gains = [PAPER_GAINS, PAPER_GAINS] + [rng.uniform(0.0, 3.0, 3) for _ in range(n_random)]
    K = np.stack([sim.controller_row(s.nominal, s.q_dt, g) for s, g in zip(scs, gains)])
    X = np.stack([s.x0 for s in scs])
    return X, K, np.stack([s.plant.as_array() for s in scs]), np.stack([s.nominal.as_array() for s in scs])


def test_the_torch_path_runs_the_generated_code_objects():
    """One source of truth: the torch rates execute _generated's (and sim's) code, not a copy of it."""
    rhs = pt._rhs
    assert rhs.__code__ is sim._rhs_sc.py_func.__code__
    accelerations = rhs.__globals__["accelerations_sc"]
    system = accelerations.__globals__["_system"]
    assert system.__globals__["dynamics_terms_sc"].__code__ is _generated.dynamics_terms_sc.py_func.__code__
    forces = rhs.__globals__["control_forces"]
    inverse = forces.__globals__["inverse_dynamics_sc"]
    assert inverse.__globals__["controller_terms_sc"].__code__ is _generated.controller_terms_sc.py_func.__code__
    assert pt._hermite_peak.__code__ is sim._hermite_peak.py_func.__code__
    assert pt._outflow_on.__code__ is sim.outflow_on.py_func.__code__


def _assert_rollout_equals_the_numba_path(n_random: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """pt.rollout of _batch(n_random) over n 10 ms PID steps equals sim's to 1e-9; returns (sim's states, x0)."""
    X, K, P, Pc = _batch(n_random)
    ref, Xn = [X.copy()], X.copy()
    for _ in range(n):
        sim.advance_sampled_pid(Xn, K, P, Pc, 0.01, 1, *W3_RANGE)
        ref.append(Xn.copy())
    ref = np.stack(ref)
    got = pt.rollout(X, K, P, Pc, n_steps=n).numpy()
    assert got.shape == (n + 1, len(X), sim.N_STATE)
    assert np.abs(got[:, :, : sim.HS] - ref[:, :, : sim.HS]).max() < 1e-9  # angles [rad] and rates
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
    return ref, X


def test_a_short_rollout_equals_the_numba_path():
    """The fast loop's check of the torch rollout: 0.2 s of 4 scenarios (the slow test below runs 3 s of 32)."""
    _assert_rollout_equals_the_numba_path(2, 20)


@pytest.mark.slow
def test_rollouts_equal_the_numba_path_with_the_exact_ratchet():
    ref, X = _assert_rollout_equals_the_numba_path(30, 300)
    assert (ref[-1, :, sim.HS] < X[:, sim.HS]).all()  # every env poured: the outflow switch was exercised


_NAMES = PourParams.field_names()
_PLANT = [_NAMES.index(n) for n in ("m_t", "c", "R")]


def _loss(theta, ratchet, s, n=60):
    """A rollout loss of every row of theta = (f1, f2, f3, m_t, c, R): tracking error of eta, level, sloshing."""
    B = theta.shape[0]
    K = torch.tensor(sim.controller_row(s.nominal, s.q_dt)).repeat(B, 1)
    K = torch.cat([K[:, : sim.K_F1], theta[:, :3]], dim=1)
    P = torch.tensor(s.plant.as_array()).repeat(B, 1)
    P = P.index_put((torch.arange(B)[:, None], torch.tensor(_PLANT)[None]), theta[:, 3:])
    X = pt.rollout(np.tile(s.x0, (B, 1)), K, P, np.tile(s.nominal.as_array(), (B, 1)), n_steps=n, ratchet=ratchet)
    eta = X[:, :, sim.QL] - X[:, :, sim.QT]
    return 100 * ((eta + s.q_dt) ** 2).mean(0) + 10 * X[-1, :, sim.HS] + 10 * (X[:, :, sim.QL] ** 2).mean(0)


def _ad_and_fd(ratchet, rel_eps=1e-6):
    s = scenarios.build({})
    theta0 = torch.tensor([*PAPER_GAINS, *s.plant.as_array()[_PLANT]], dtype=torch.float64)
    theta = theta0[None].clone().requires_grad_()
    _loss(theta, ratchet, s).sum().backward()
    eps = rel_eps * theta0.abs().clamp(min=1.0)
    E = torch.diag(eps)
    with torch.no_grad():  # the 2 x 6 perturbed rollouts in one batch
        L = _loss(torch.cat([theta0 + E, theta0 - E]), ratchet, s)
    return theta.grad[0].numpy(), ((L[:6] - L[6:]) / (2 * eps)).numpy()


@pytest.mark.slow
def test_smoothed_ratchet_gradients_match_central_differences():
    ad, fd = _ad_and_fd("smooth")
    np.testing.assert_allclose(ad, fd, rtol=1e-5)


@pytest.mark.slow
def test_exact_ratchet_gradients_match_in_the_gains_not_in_the_rim_width():
    """docs/MODEL.md: the exact switch moves across an RK stage when R changes the rim level, a jump that finite
    differences see and the derivative of each branch does not; the gains do not move it over this window."""
    ad, fd = _ad_and_fd("exact")
    np.testing.assert_allclose(ad[:5], fd[:5], rtol=1e-5)
    assert abs(fd[5] / ad[5] - 1) > 1e-2


def test_bad_arguments_raise_one_clear_error():
    X, K, P, Pc = _batch(0)
    with pytest.raises(ValueError, match="ratchet"):
        pt.rollout(X, K, P, Pc, n_steps=1, ratchet="soft")
    with pytest.raises(ValueError, match=r"x0 must have shape \(B, 11\)"):
        pt.rollout(X[:, :5], K, P, Pc, n_steps=1)


@pytest.mark.slow
def test_pour_tune_gradient_with_a_small_budget_beats_the_paper_gains():
    """Five Adam steps of 8 starts (1 s rollouts, eager) reach feasible gains; the objective scores them."""
    from baselines.tune import run

    options = {"n_scenarios": 1, "horizon": 1.0, "compile": False, "lr": 0.1}
    r = run("gradient", budget=40, seed=0, options=options)
    assert r["feasible"] and r["cost"] <= r["paper_gains_cost"]
    assert r["evaluations"] == 40 and r["rollouts"] == 40 + 40
    assert r["cost"] == pytest.approx(r["scores"]["cost"]) and r["scores"]["settling_time"] < 15.0

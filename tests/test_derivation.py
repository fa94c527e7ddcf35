"""The generated model code is what the sympy derivation gives, and the derivation is sound."""

import pathlib

import numpy as np
import pytest
import sympy as sp

from pour_env import _derive, _generated, model
from pour_env.params import PAPER, PourParams


@pytest.fixture(scope="module")
def derived():
    return _derive.derive()


@pytest.mark.slow
def test_generated_file_is_up_to_date(derived):
    text = pathlib.Path(_generated.__file__).read_text()
    assert text == _derive.generate(derived), "run `python -m pour_env._derive` to regenerate pour_env/_generated.py"


@pytest.mark.slow
def test_the_torch_model_runs_a_fresh_generation(derived):
    """pour_env.torch executes the code objects of a fresh generation: its retraced model terms compare equal
    (bytecode, constants, names) to the functions compiled from the text the derivation gives now."""
    pytest.importorskip("torch")
    from pour_env import torch as pt

    fresh = compile(_derive.generate(derived), "fresh generation", "exec")
    codes = {c.co_name: c for c in fresh.co_consts if hasattr(c, "co_name")}
    system = pt._rhs.__globals__["accelerations_sc"].__globals__["_system"]
    inverse = pt._rhs.__globals__["control_forces"].__globals__["inverse_dynamics_sc"]
    assert system.__globals__["dynamics_terms_sc"].__code__ == codes["dynamics_terms_sc"]
    assert inverse.__globals__["controller_terms_sc"].__code__ == codes["controller_terms_sc"]


def _random_states(n, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = rng.uniform(-np.pi, np.pi, 4)
        dq = rng.uniform(-3, 3, 4)
        mp, lp = rng.uniform(0.5, 3.0), rng.uniform(0.04, 0.2)
        dmp, dlp, ddlp = rng.uniform(-1, 1, 3)
        p = PAPER.replace(m_t=rng.uniform(1, 3), l_t=rng.uniform(0.01, 0.1), I_t=rng.uniform(1e-3, 1e-2))
        yield q, dq, mp, lp, dmp, dlp, ddlp, p


@pytest.mark.slow
def test_rederived_terms_match_the_generated_code(derived):
    d = derived
    syms = [
        *d["q"],
        *d["dq"],
        d["mp"],
        d["lp"],
        d["dmp"],
        d["dlp"],
        d["ddlp"],
        *[d["P"][n] for n in PourParams.field_names()],
    ]
    f_M, f_n, f_b = (sp.lambdify(syms, d[k], "numpy") for k in ("M", "n", "b"))
    for q, dq, mp, lp, dmp, dlp, ddlp, p in _random_states(25):
        args = [*q, *dq, mp, lp, dmp, dlp, ddlp, *p.as_array()]
        terms = _generated.dynamics_terms(*q, *dq, mp, lp, dmp, dlp, p.as_array())
        M = np.array(f_M(*args), dtype=float)
        iu = np.triu_indices(4)
        np.testing.assert_allclose(terms[:10], M[iu], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(terms[10:14], np.array(f_n(*args), dtype=float).ravel(), rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(terms[14:], np.array(f_b(*args), dtype=float).ravel(), rtol=1e-12, atol=1e-12)


def test_mass_matrix_is_symmetric_positive_definite_and_b4_vanishes():
    for q, dq, mp, lp, dmp, dlp, ddlp, p in _random_states(25, seed=1):
        h = p.h_s0 * mp / p.m_p0
        D = model.mass_matrix(q, h, p)
        np.testing.assert_allclose(D, D.T, atol=0)
        assert np.all(np.linalg.eigvalsh(D) > 0)
        b = _generated.dynamics_terms(*q, *dq, mp, lp, dmp, dlp, p.as_array())[14:]
        assert b[3] == 0.0  # l_p'' is radial: no torque about the pivot (docs/MODEL.md item 8)


def test_christoffel_coriolis_makes_Ddot_minus_2C_skew():
    """Passivity of the frozen-parameter model: dD/dt - 2C is skew-symmetric."""
    p = PAPER
    for q, dq, *_ in _random_states(10, seed=2):
        e = 1e-6
        Ddot = (model.mass_matrix(q + e * dq, p.h_s0, p) - model.mass_matrix(q - e * dq, p.h_s0, p)) / (2 * e)
        N = Ddot - 2 * model.coriolis_matrix(q, dq, p.h_s0, p)
        np.testing.assert_allclose(N, -N.T, atol=1e-7)


def test_gravity_vector_is_the_gradient_of_the_potential():
    p = PAPER
    for q, *_ in _random_states(10, seed=3):
        e = 1e-6
        grad = [
            (
                model.mechanical_energy(q + e * np.eye(4)[i], np.zeros(4), 0.12, p)[1]
                - model.mechanical_energy(q - e * np.eye(4)[i], np.zeros(4), 0.12, p)[1]
            )
            / (2 * e)
            for i in range(4)
        ]
        np.testing.assert_allclose(model.gravity_vector(q, 0.12, p), grad, rtol=1e-7, atol=1e-8)


def test_controller_specialisation_equals_the_general_terms_at_level_liquid():
    """controller_terms_sc (q_l = dq_l = 0, no outflow) is the general terms' 3x3 block and bias there."""
    for q, dq, mp, lp, *_, p in _random_states(20, seed=4):
        P = p.as_array()
        t = _generated.dynamics_terms(q[0], q[1], q[2], 0.0, dq[0], dq[1], dq[2], 0.0, mp, lp, 0.0, 0.0, P)
        s1, c1, s12, c12, st, ct = (f(a) for a in (q[0], q[0] + q[1], q[2]) for f in (np.sin, np.cos))
        c = _generated.controller_terms_sc(s1, c1, s12, c12, st, ct, dq[0], dq[1], dq[2], mp, lp, P)
        general = [t[0], t[1], t[2], t[4], t[5], t[7], t[10], t[11], t[12]]  # M11 M12 M13 M22 M23 M33 n1 n2 n3
        np.testing.assert_allclose(c, general, rtol=1e-11, atol=1e-11)

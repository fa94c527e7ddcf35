"""PourParams: Table 1, validation, and the elementary equations (1)-(5)."""

import math

import numpy as np
import pytest

from pour_env.control import tank_angle_for_mass
from pour_env.params import PAPER, PourParams, critical_angle, pendulum_length, rim_level


def test_table1_values_and_derived_quantities():
    p = PAPER
    assert (p.m1, p.l1, p.I1, p.m_t, p.R, p.h_t, p.h_s0, p.m_p0, p.c) == (10, 1, 2, 1.68, 0.14, 0.17, 0.14, 2.744, 1.88)
    assert p.eta_c0 == pytest.approx(0.405, abs=5e-4)  # Section 4: q_t(0) = -eta_c0 = -0.405 rad
    assert p.pendulum_length(p.h_s0) == pytest.approx(0.0447, abs=5e-5)  # NOTES.md: eq. (3) gives 0.0447 m
    # eq. (3) is g / (2 pi f_s)^2 with f_s of eq. (2)
    fs = p.slosh_frequency(p.h_s0)
    assert p.pendulum_length(p.h_s0) == pytest.approx(p.g / (2 * math.pi * fs) ** 2, rel=1e-12)
    assert p.liquid_mass(p.h_s0) == pytest.approx(p.m_p0)


@pytest.mark.parametrize("name", PourParams.field_names())
def test_nonpositive_field_is_rejected_with_its_name(name):
    bad = -1.0
    with pytest.raises(ValueError, match=rf"PourParams\.{name}\b.*>"):
        PourParams(**{name: bad})


@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_nonfinite_rejected(value):
    with pytest.raises(ValueError, match="PourParams.R"):
        PourParams(R=value)


def test_level_above_tank_rejected():
    with pytest.raises(ValueError, match=r"h_s0.*h_t"):
        PourParams(h_s0=0.2)
    with pytest.raises(TypeError, match="nonsense"):
        PAPER.replace(nonsense=1.0)
    with pytest.raises(TypeError, match="m1"):
        PourParams(m1="heavy")


def test_rim_level_inverts_critical_angle_on_both_branches():
    p = PAPER
    for h in np.linspace(0.005, 0.169, 40):
        eta = critical_angle(h, p.R, p.h_t)
        assert rim_level(eta, p.R, p.h_t)[0] == pytest.approx(h, rel=1e-12)
    # eq. (5) on the wall branch
    assert rim_level(0.5, p.R, p.h_t)[0] == pytest.approx(p.h_t - p.R / 2 * math.tan(0.5))


def test_rim_level_is_c1_at_the_branch_junction_and_derivatives_are_right():
    p = PAPER
    eta_j = math.atan(p.h_t / p.R)
    lo, hi = rim_level(eta_j - 1e-9, p.R, p.h_t), rim_level(eta_j + 1e-9, p.R, p.h_t)
    assert lo[0] == pytest.approx(hi[0], abs=1e-8) and lo[1] == pytest.approx(hi[1], rel=1e-6)
    for eta in (0.3, 0.7, 1.0, 1.3):
        h, d1, d2 = rim_level(eta, p.R, p.h_t)
        e = 1e-5
        assert d1 == pytest.approx(
            (rim_level(eta + e, p.R, p.h_t)[0] - rim_level(eta - e, p.R, p.h_t)[0]) / (2 * e), rel=1e-7
        )
        assert d2 == pytest.approx(
            (rim_level(eta + e, p.R, p.h_t)[1] - rim_level(eta - e, p.R, p.h_t)[1]) / (2 * e), rel=1e-6
        )
    for h in (0.02, 0.08, 0.14):
        e = 1e-7
        l, d1, d2 = pendulum_length(h, p.R)
        assert d1 == pytest.approx(
            (pendulum_length(h + e, p.R)[0] - pendulum_length(h - e, p.R)[0]) / (2 * e), rel=1e-6
        )
        assert d2 == pytest.approx(
            (pendulum_length(h + e, p.R)[1] - pendulum_length(h - e, p.R)[1]) / (2 * e), rel=1e-5
        )


def test_tank_angle_for_mass_matches_the_paper_command():
    p = PAPER
    # Section 4: q_dt = -1.5 eta_c0 pours down to h_s = 0.1214 m, m_p = 2.3785 kg, i.e. 0.3655 kg
    assert tank_angle_for_mass(p.m_p0 - 2.3785, p) == pytest.approx(-1.5 * p.eta_c0, abs=2e-4)
    assert tank_angle_for_mass(0.0, p) == pytest.approx(-p.eta_c0)
    with pytest.raises(ValueError, match="poured_mass"):
        tank_angle_for_mass(p.m_p0, p)

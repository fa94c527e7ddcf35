"""Plant parameters of the pouring system: the paper's Table 1 in SI units.

Symbols follow the paper (Tzamtzi, Koumboulis & Skarpetis, Table 1):
h_s is the equivalent liquid level [m], eta = q_l - q_t the angle between the
liquid surface and the tank bottom [rad], m_p and l_p the sloshing pendulum's
mass [kg] and length [m].
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

CACHED = {"cache": True, "no_cfunc_wrapper": True}
"""Flags of every compiled function: cached on disk, and no C-callable (cfunc) wrapper, which nothing here calls
(each compile built and compiled one: about a tenth of the empty-cache cold start, issue 12)."""
KERNEL = {**CACHED, "error_model": "numpy"}
"""Compile flags of the simulator's hot path: a division by zero gives inf/NaN (which task.in_domain catches)
instead of raising inside a kernel, and no fastmath (strict IEEE arithmetic), so the one-env-at-a-time path
and the SIMD lane path (pour_env/lanes.py) give the same numbers bit for bit. Set explicitly on every hot
function: numba's flag inheritance depends on which caller compiles a function first."""
INLINED = {**KERNEL, "forceinline": True}
"""KERNEL, and always inlined (so the RK stage is one function and the lane loops vectorise)."""
GLUE = {**KERNEL, "inline": "always"}
"""KERNEL, for a thin function between compiled ones: inlined into each caller's numba IR, so it never compiles
on its own. A function compiled on its own links in and recompiles all the code it calls (the physics, for the
layers between a kernel and an RK stage), which made the empty-cache cold start (issue 12); the task kernels
call the integrators and the lane step through their addresses instead (pour_env.lanes.call_compiled). Inside a caller the
caller's flags apply: used where they do not change the function's own arithmetic (no division of its own)."""


def _f(default: float, doc: str, lo: float = 0.0, lo_open: bool = True) -> float:
    return field(default=default, metadata={"doc": doc, "lo": lo, "lo_open": lo_open})


@dataclass(frozen=True)
class PourParams:
    """Every value of the paper's Table 1, in SI units.

    The arm is the planar 2-link manipulator of Yao et al. (the paper's ref. [10]);
    the tank hangs from the end effector at its centre of rotation (CR). Along the
    tank's axis, from the CR towards the bottom: the pendulum pivot (the free
    surface at the initial level) at ``l_t``, the tank's centre of mass a further
    ``l_ct`` below it (see docs/MODEL.md for the conventions).
    """

    m1: float = _f(10.0, "mass of link 1 [kg]")
    m2: float = _f(10.0, "mass of link 2 [kg]")
    l1: float = _f(1.0, "length of link 1 [m]")
    l2: float = _f(1.0, "length of link 2 [m]")
    I1: float = _f(2.0, "moment of inertia of link 1 about its centre of mass [kg m^2]")
    I2: float = _f(2.0, "moment of inertia of link 2 about its centre of mass [kg m^2]")
    lc1: float = _f(0.5, "distance of link 1's centre of mass from joint 1 [m]")
    lc2: float = _f(0.5, "distance of link 2's centre of mass from joint 2 [m]")
    m_t: float = _f(1.68, "tank mass [kg]")
    l_t: float = _f(0.033, "distance from the tank's centre of rotation to the free surface (pendulum pivot) [m]")
    l_ct: float = _f(0.113, "distance from the free surface to the tank's centre of mass [m]")
    I_t: float = _f(7.193e-3, "tank's moment of inertia about its centre of mass [kg m^2]")
    R: float = _f(0.14, "distance between the tank's walls [m]")
    h_t: float = _f(0.17, "height of the tank [m]")
    h_s0: float = _f(0.14, "initial liquid level [m]")
    m_p0: float = _f(2.744, "initial liquid (pendulum) mass [kg]")
    l_p0: float = _f(
        0.0442, "initial pendulum length as printed in Table 1 [m]; the model uses l_p(h_s0) of eq. (3), 0.0447 m"
    )
    c: float = _f(1.88, "liquid's equivalent viscosity coefficient [N s/m]", lo_open=False)
    g: float = _f(9.81, "gravitational acceleration [m/s^2]")

    def __post_init__(self) -> None:
        for name, lo, lo_open, doc in _FIELDS:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise TypeError(f"PourParams.{name} must be a real number, got {value!r}")
            value = float(value)
            object.__setattr__(self, name, value)
            if not math.isfinite(value) or value < lo or (lo_open and value == lo):
                bound = f"> {lo}" if lo_open else f">= {lo}"
                raise ValueError(f"PourParams.{name} = {value!r}: must be finite and {bound} ({doc})")
        if not self.h_s0 < self.h_t:
            raise ValueError(f"PourParams.h_s0 = {self.h_s0!r}: must satisfy 0 < h_s0 < h_t = {self.h_t} [m]")
        if not self.lc1 <= self.l1:
            raise ValueError(f"PourParams.lc1 = {self.lc1!r}: must satisfy 0 < lc1 <= l1 = {self.l1} [m]")
        if not self.lc2 <= self.l2:
            raise ValueError(f"PourParams.lc2 = {self.lc2!r}: must satisfy 0 < lc2 <= l2 = {self.l2} [m]")

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f[0] for f in _FIELDS)

    def replace(self, **changes: float) -> PourParams:
        """A copy with some fields changed; unknown names raise TypeError."""
        unknown = sorted(set(changes) - set(self.field_names()))
        if unknown:
            raise TypeError(f"unknown PourParams field(s) {unknown}; allowed: {list(self.field_names())}")
        return dataclasses.replace(self, **changes)

    def widened(self, scale: float) -> PourParams:
        """The tank ``scale`` times as wide (R), the liquid's mass per metre of level with it (m_p0 at the same h_s0)."""
        return self.replace(R=self.R * scale, m_p0=self.m_p0 * scale)

    def as_array(self) -> np.ndarray:
        """The fields in declaration order as float64 (the compiled kernels' layout)."""
        return np.array([getattr(self, f[0]) for f in _FIELDS], dtype=np.float64)

    # Derived quantities (the equations live once, below, compiled for the kernels)
    @property
    def eta_c0(self) -> float:
        """Critical angle at the initial level, eq. (4) [rad]."""
        return float(critical_angle(self.h_s0, self.R, self.h_t))

    def liquid_mass(self, h_s: float) -> float:
        """Eq. (1): pendulum (liquid) mass at level h_s [m], in [kg]."""
        return self.m_p0 * h_s / self.h_s0

    def poured_mass(self, h_s: float) -> float:
        """Eq. (1): liquid poured [kg] when the level has fallen to h_s [m]."""
        return float(poured_mass(h_s, self.m_p0, self.h_s0))

    def slosh_frequency(self, h_s: float) -> float:
        """Eq. (2): first sloshing mode's natural frequency at level h_s [m], in [Hz]."""
        return float(slosh_frequency(h_s, self.R, self.g))

    def pendulum_length(self, h_s: float) -> float:
        """Eq. (3): equivalent pendulum length at level h_s [m], in [m]."""
        return float(pendulum_length(h_s, self.R)[0])

    def rim_level(self, eta: float) -> float:
        """Eq. (5): level [m] at which the surface tilted by eta [rad] touches the rim."""
        return float(rim_level(eta, self.R, self.h_t)[0])

    def critical_angle(self, h_s: float) -> float:
        """Eq. (4): eta [rad] at which the surface at level h_s [m] reaches the rim."""
        return float(critical_angle(h_s, self.R, self.h_t))


_FIELDS = tuple(
    (f.name, f.metadata["lo"], f.metadata["lo_open"], f.metadata["doc"]) for f in dataclasses.fields(PourParams)
)
"""(name, lower bound, bound open, doc) of every field, once (validation runs at every scenario reset)."""


# Elementary equations (1)-(5), compiled so that the kernels call the same code.


@njit(**CACHED)
def slosh_frequency(h_s: float, R: float, g: float) -> float:
    """Eq. (2): f_s = (1/2pi) sqrt(g pi / R tanh(pi h_s / R)) [Hz]."""
    return math.sqrt(g * math.pi / R * math.tanh(math.pi * h_s / R)) / (2.0 * math.pi)


@njit(**CACHED)
def pendulum_length(h_s: float, R: float) -> tuple[float, float, float]:
    """Eq. (3) l_p = g / (2 pi f_s)^2 = (R/pi) coth(pi h_s / R) [m], and dl_p/dh_s, d2l_p/dh_s2."""
    x = math.pi * h_s / R
    coth = 1.0 / math.tanh(x)
    csch2 = coth * coth - 1.0
    return R / math.pi * coth, -csch2, 2.0 * math.pi / R * csch2 * coth


@njit(**INLINED)
def select(condition, if_true, if_false):
    """``if_true if condition else if_false`` as a function: the model's few branches on the state go through it, so
    that :mod:`pour_env.backends` can run the same source on symbolic or batched arrays (``casadi.if_else``,
    ``torch.where``). Both operands are computed."""
    return if_true if condition else if_false


@njit(**INLINED)
def rim_level_tan(t: float, R: float, h_t: float) -> tuple[float, float, float]:
    """Level h [m] at which a surface tilted by eta [rad], given t = tan(eta), touches the rim; dh/deta, d2h/deta2.

    Eq. (5), h_t - (R/2) tan(eta), while the surface meets the far wall
    (tan(eta) <= h_t / R); past that it meets the bottom and the liquid is a
    triangle, h = h_t^2 / (2 R tan(eta)). The two branches join with equal slope.
    """
    sec2 = 1.0 + t * t
    a = h_t * h_t / (2.0 * R)  # triangle: h = a / tan(eta)
    wall = t * R <= h_t
    return (
        select(wall, h_t - 0.5 * R * t, a / t),
        select(wall, -0.5 * R * sec2, -a * sec2 / (t * t)),
        select(wall, -R * sec2 * t, 2.0 * a * sec2 / (t * t * t)),
    )


@njit(**CACHED)
def rim_level(eta: float, R: float, h_t: float) -> tuple[float, float, float]:
    """:func:`rim_level_tan` at the angle eta [rad]: the rim level h [m], dh/deta, d2h/deta2."""
    return rim_level_tan(math.tan(eta), R, h_t)


@njit(**INLINED)
def poured_mass(h_s: float, m_p0: float, h_s0: float) -> float:
    """Liquid poured at level h_s [m] [kg], eq. (1): m_p0 - m_p(h_s) = m_p0 (1 - h_s / h_s0)."""
    return m_p0 * (1.0 - h_s / h_s0)


@njit(**CACHED)
def critical_angle(h_s: float, R: float, h_t: float) -> float:
    """Eq. (4): the eta [rad] at which the surface at level h_s [m] reaches the rim (inverse of rim_level)."""
    if 2.0 * h_s >= h_t:
        return math.atan(2.0 * (h_t - h_s) / R)
    return math.atan(h_t * h_t / (2.0 * R * h_s))


PAPER = PourParams()
"""The paper's Table 1."""

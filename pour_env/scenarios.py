"""Pouring scenarios: the plant, the controller's nominal model, the target and the initial state.

A scenario is drawn by the env from ``self.np_random`` (``randomize``) or set
explicitly (``reset(options=...)``). The keys below are the scenario's free
quantities; a randomisation is a dict of (low, high) ranges over any of them,
and ``"default"`` means :data:`DEFAULT_RANGES`.

| key | meaning | unit | default range |
|---|---|---|---|
| target_mass | liquid to pour | kg | 0.15 - 0.8 |
| h_s0 | initial level (known to the controller) | m | 0.12 - 0.15 |
| c_scale | plant viscosity c / nominal | - | 0.5 - 2 |
| m_t_scale | plant tank mass / nominal | - | 0.8 - 1.2 |
| R_scale | plant tank width / nominal | - | 1 (not randomised by default) |
| dq_t0 | initial tank rate | rad/s | -pi/8 - 0 |
| dq_l0 | initial surface rate | rad/s | -pi/8 - pi/8 |

The liquid's mass per metre of level scales with the tank width, so
m_p0 = m_p0,nominal * (h_s0 / h_s0,nominal) * R_scale. In the outpouring task
(``task="pour"``) every scenario starts with the surface at the rim,
q_t(0) = -eta_c0 of the plant, the arm at (pi/2, -pi/2) and at rest, q_l(0) = 0;
in the whole pour (``task="cycle"``) the tank starts upright, q_t(0) = 0, and
the initial rates default to 0 (at rest; dq_l0 drawn: an initial slosh,
:data:`CYCLE_RANGES`). The controller's model is the nominal
plant with the scenario's (known) initial level; the viscosity, tank mass and
width are the plant's and unknown to it.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from pour_env import CYCLE_EPISODE_TIME, sim, task
from pour_env.control import tank_angle_for_mass
from pour_env.params import PAPER, PourParams

PAPER_TARGET_MASS = PAPER.poured_mass(PAPER.rim_level(1.5 * PAPER.eta_c0))
"""The outflow of the paper's command q_dt = -1.5 eta_c0: 0.3655 kg."""

PAPER_VALUES = {
    "target_mass": PAPER_TARGET_MASS,
    "h_s0": PAPER.h_s0,
    "c_scale": 1.0,
    "m_t_scale": 1.0,
    "R_scale": 1.0,
    "dq_t0": -math.pi / 12,
    "dq_l0": -math.pi / 16,
}
"""The paper's Section 4 scenario in scenario keys."""

DEFAULT_RANGES = {
    "target_mass": (0.15, 0.8),
    "h_s0": (0.12, 0.15),
    "c_scale": (0.5, 2.0),
    "m_t_scale": (0.8, 1.2),
    "dq_t0": (-math.pi / 8, 0.0),
    "dq_l0": (-math.pi / 8, math.pi / 8),
}
"""The default randomisation. The tank width is left out: it changes the rim geometry, hence the
angle that pours a given mass, and the controllers' nominal model does not know it; only the start
tilt (the surface starts at the rim) and a load cell show it (the width mismatch scenarios of the
comparison measure that on purpose; docs/BENCHMARK.md §6)."""
KEYS = ("target_mass", "h_s0", "c_scale", "m_t_scale", "R_scale", "dq_t0", "dq_l0")
VALID = {
    "target_mass": (1e-3, math.inf),
    "h_s0": (1e-3, math.inf),
    "c_scale": (0.0, math.inf),
    "m_t_scale": (1e-3, math.inf),
    "R_scale": (1e-3, math.inf),
    "dq_t0": (-5.0, 5.0),
    "dq_l0": (-5.0, 5.0),
}
"""Allowed values of each key (a target must also be less than the liquid in the tank)."""


@dataclass(frozen=True)
class Scenario:
    """One pouring task: the plant, the controller's model, the target [kg] and the initial state row."""

    values: dict
    plant: PourParams
    nominal: PourParams
    target_mass: float
    q_dt: float
    """The tank angle [rad] that pours the target on the nominal model at rest (eq. (5))."""
    x0: np.ndarray
    reset_row: np.ndarray = None
    """The scenario as the kernels' reset row (``pour_env.task.N_SCENARIO_ROW``: x0, plant, nominal,
    controller row, target): computed once, copied at every reset."""


def check_values(values: dict, where: str) -> None:
    """Raise ValueError/TypeError naming the key if a scenario value is unknown or out of range."""
    unknown = sorted(set(values) - set(KEYS))
    if unknown:
        raise ValueError(f"{where}: unknown scenario key(s) {unknown}; allowed: {list(KEYS)}")
    for k, v in values.items():
        lo, hi = VALID[k]
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not lo <= v <= hi:
            raise ValueError(f"{where}: {k} = {v!r} must be a number in [{lo}, {hi}]")


def check_ranges(ranges: dict, where: str = "randomize") -> dict:
    """Validate a randomisation: {key: (low, high)} with low <= high inside the allowed range."""
    unknown = sorted(set(ranges) - set(KEYS))
    if unknown:
        raise ValueError(f"{where}: unknown scenario key(s) {unknown}; allowed: {list(KEYS)}")
    out = {}
    for k, r in ranges.items():
        try:
            lo, hi = (float(v) for v in r)
        except (TypeError, ValueError):
            raise ValueError(f"{where}[{k!r}] = {r!r}: must be a (low, high) pair") from None
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"{where}[{k!r}] = {r!r}: bounds must be finite")
        if not lo <= hi:
            raise ValueError(f"{where}[{k!r}] = {r!r}: low must not exceed high")
        check_values({k: lo}, where)
        check_values({k: hi}, where)
        out[k] = (lo, hi)
    return out


def check_feasible(ranges: dict, fixed: dict, base: PourParams = PAPER, where: str = "randomize") -> None:
    """Raise ValueError unless every draw from ``ranges`` (with ``fixed`` set) is a valid scenario on ``base``.

    Each constraint of :func:`build` is monotone in each key (the tank holds m_p0 * h_s0 / h_s0,nominal *
    R_scale, the target must stay below 95 % of it, h_s0 below the rim), so it is enough that every corner
    of the ranges builds; the initial rates constrain nothing beyond their own range and are left out."""
    keys = [k for k in KEYS if k in ranges and k not in fixed and k not in ("dq_t0", "dq_l0")]
    for corner in itertools.product(*(sorted(set(ranges[k])) for k in keys)):
        values = {**fixed, **dict(zip(keys, corner))}
        try:
            build(values, base)
        except ValueError as e:
            raise ValueError(
                f"{where}: the ranges {ranges} are infeasible together (every draw must be a valid scenario): "
                f"at {dict(zip(keys, corner))}, {e}"
            ) from None


UPRIGHT = 0.0
"""The tank upright, q_t [rad]: where the whole pour starts and ends."""
START_TILT = {"pour": None, "cycle": UPRIGHT}
"""Each task's initial tank angle q_t(0) [rad]: at the rim (-eta_c0 of the plant: None) or upright."""


def base_values(base: PourParams, task_name: str = "pour") -> dict:
    """The paper's scenario on the plant ``base``: its own initial level, the paper's share of the
    liquid as the target (0.3655 kg of 2.744 kg for Table 1), the paper's initial rates (the outpouring
    task) or at rest (the whole pour)."""
    rates = {} if task_name == "pour" else {"dq_t0": 0.0, "dq_l0": 0.0}
    return {**PAPER_VALUES, "h_s0": base.h_s0, "target_mass": PAPER_TARGET_MASS / PAPER.m_p0 * base.m_p0, **rates}


def build(values: dict, base: PourParams = PAPER, task_name: str = "pour") -> Scenario:
    """The scenario of ``task_name`` ("pour", "cycle") for the given values (missing keys take
    :func:`base_values`)."""
    check_values(values, "scenario")
    v = {**base_values(base, task_name), **values}
    m_p0 = base.m_p0 if v["h_s0"] == base.h_s0 else base.m_p0 * v["h_s0"] / base.h_s0  # same liquid, its level
    try:
        nominal = base.replace(h_s0=v["h_s0"], m_p0=m_p0)
        plant = nominal.widened(v["R_scale"]).replace(c=base.c * v["c_scale"], m_t=base.m_t * v["m_t_scale"])
    except ValueError as e:
        raise ValueError(f"scenario {values}: {e}") from None
    if not v["target_mass"] < 0.95 * min(nominal.m_p0, plant.m_p0):
        raise ValueError(
            f"scenario: target_mass = {v['target_mass']!r} kg must be below 95% of the liquid in the "
            f"tank ({0.95 * min(nominal.m_p0, plant.m_p0):.4g} kg)"
        )
    q_dt = tank_angle_for_mass(v["target_mass"], nominal)
    q = (math.pi / 2, -math.pi / 2, START_TILT[task_name], 0.0)
    x0 = sim.initial_state(plant, q=q, dq=(0.0, 0.0, v["dq_t0"], v["dq_l0"]))
    row = task.scenario_row(
        x0, plant.as_array(), nominal.as_array(), sim.controller_row(nominal, q_dt, (0.0, 0.0, 0.0)), v["target_mass"]
    )
    return Scenario(v, plant, nominal, float(v["target_mass"]), q_dt, x0, row)


def sample(
    rng: np.random.Generator, ranges: dict, fixed: dict, base: PourParams = PAPER, task_name: str = "pour"
) -> Scenario:
    """Draw the keys of ``ranges`` uniformly; ``fixed`` sets others. Every key of KEYS consumes one uniform
    draw, in KEYS order, whether it is drawn, fixed or neither, so for one seed fixing or randomising a key
    leaves every other key's value unchanged (paired ablations)."""
    u = rng.random(len(KEYS))
    values = dict(fixed)
    for k, u_k in zip(KEYS, u):
        if k in ranges and k not in fixed:
            lo, hi = ranges[k]
            values[k] = float(lo + (hi - lo) * u_k)
    return build(values, base, task_name)


HARD_RANGES = {**DEFAULT_RANGES, "R_scale": (0.9, 1.1)}
"""The hard level's randomisation: the default one and the tank width +-10 %."""
CYCLE_RANGES = {k: r for k, r in DEFAULT_RANGES.items() if k != "dq_t0"} | {"dq_l0": (-math.pi / 16, math.pi / 16)}
"""The whole pour's randomisation: the default one with the tank at rest upright and an initial slosh of up to
pi/16 rad/s (0.0125 rad of amplitude at the full tank's 15.7 rad/s)."""
PRESETS = {"default": DEFAULT_RANGES, "hard": HARD_RANGES, "cycle": CYCLE_RANGES}
"""The randomisations a name gives (``randomize="default"``, ``"hard"``, ``"cycle"``)."""
NOISE_0005 = dict.fromkeys(("joint_angle", "joint_rate", "liquid_angle", "liquid_rate"), 0.005)
"""The sensor-noise family's noise: 0.005 rad (rad/s) on every angle and rate sensor."""


@dataclass(frozen=True)
class Suite:
    """A named family of scenarios for the comparison: the env arguments that define it (scenario ranges and
    sensors), merged under each controller's own (how it acts and what it observes)."""

    name: str
    description: str
    env_kwargs: dict
    trajectories: bool = False
    """Whether the comparison records and plots its (deterministic) episode's trajectories."""


SUITE = {
    s.name: s
    for s in [
        Suite("paper", "the paper's Section 4 scenario (deterministic)", {"randomize": None}, trajectories=True),
        Suite(
            "targets",
            "poured-mass targets 0.15-0.8 kg, otherwise the paper's plant",
            {"randomize": {"target_mass": (0.15, 0.8)}},
        ),
        Suite(
            "viscosity",
            "plant viscosity c x0.5-x2 (controllers designed on the nominal c)",
            {"randomize": {"c_scale": (0.5, 2.0)}},
        ),
        Suite("level", "initial level 0.12-0.15 m (known to the controller)", {"randomize": {"h_s0": (0.12, 0.15)}}),
        Suite(
            "tank_mass", "plant tank mass +-20% (unknown to the controller)", {"randomize": {"m_t_scale": (0.8, 1.2)}}
        ),
        Suite(
            "tank_width",
            "plant tank width +-10% (changes the rim geometry; unknown to the controller)",
            {"randomize": {"R_scale": (0.9, 1.1)}},
        ),
        Suite(
            "sensor_noise",
            "the default distribution with 0.005 rad (rad/s) Gaussian noise on every angle and rate sensor",
            {"randomize": "default", "sensor_noise": NOISE_0005},
        ),
        Suite(
            "robot_sensors",
            "the default distribution seen through a real robot's sensors (noise and load-cell lag, BENCHMARK.md)",
            {"randomize": "default", "sensor_noise": "robot", "sensor_delay": "robot"},
        ),
        Suite(
            "hard",
            "the hard level (PourHard-v0): default distribution, tank width +-10 %, a real robot's sensors",
            {"randomize": "hard", "sensor_noise": "robot", "sensor_delay": "robot"},
        ),
        Suite("default", "the default randomisation (the agents' training distribution)", {"randomize": "default"}),
    ]
}
"""The comparison's scenario suite (``pour compare --scenarios``)."""

_CYCLE = {"task": "cycle", "episode_time": CYCLE_EPISODE_TIME}
CYCLE_SUITE = {
    s.name: s
    for s in [
        Suite(
            "cycle",
            "the nominal whole pour: upright at rest, the paper's target (deterministic)",
            {**_CYCLE, "randomize": None},
            trajectories=True,
        ),
        Suite("cycle_default", "the whole pour's randomisation (CYCLE_RANGES)", {**_CYCLE, "randomize": "cycle"}),
        Suite(
            "cycle_robot_sensors",
            "the whole pour's randomisation through a real robot's sensors (noise and load-cell lag)",
            {**_CYCLE, "randomize": "cycle", "sensor_noise": "robot", "sensor_delay": "robot"},
        ),
    ]
}
"""The whole pour's scenario suite (``pour compare --task cycle``)."""

"""The observation spec: every entry of every observation layout, defined once.

The docstring tables of ``PourEnv``, the observation spaces, the compiled observation
writers' indices (``pour_env.task``), :func:`decode_observation` and the sensors (noise and
delay, ``pour_env.core``) all read :data:`LAYOUTS`. An entry's value is the physical
quantity divided by ``scale``, clipped to [low, high].

Layouts: ``"measured"`` (the joints, the command, the target, the clock: what the paper's
controller has), ``"load_cell"`` (+ the poured mass), ``"full"`` (+ the liquid's state) in
``action_mode="w3"``; ``"scenario"`` (the target and the initial level, what a controller knows
before it pours) and ``"scenario_privileged"`` (+ the plant's mismatch, which no controller can
know) in ``action_mode="pid_gains"``. Each layout extends the previous one of its mode, so an
entry has the same index in every layout that holds it.

Privileged entries (``privileged`` names what they reveal) are what a controller on a real robot would not have: the
liquid's state (no standard sensor measures a sloshing surface's tilt and rate; level probes on
both walls would) and the plant's true parameters. The comparison marks every controller whose
observation holds one.

Sensors (``sensor_noise``, ``sensor_delay`` of the env): each entry measured by a sensor reads a
*channel* (the measured signal); entries that read one channel share its noise and delay (e_t =
q_dt - q_t reads the q_t encoder, so its noise is that of q_t with the opposite sign). Noise
standard deviations are in the channel's physical unit (:data:`CHANNELS`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ObsEntry:
    """One observation entry: ``key`` (decode_observation's key), what it is (``label``, in ``unit``),
    value = physical / ``scale`` clipped to [``low``, ``high``], the ``sensor`` kind that measures it and the
    ``channel`` it reads with ``gain`` (entry = gain * channel + a known offset; None: known to the controller,
    not measured), and what it reveals if it is ``privileged`` (LIQUID or PLANT; module docstring)."""

    key: str
    label: str
    unit: str
    scale: float
    low: float
    high: float
    sensor: str | None
    channel: str | None = None
    gain: float = 1.0
    privileged: str | None = None


LIQUID, PLANT = "liquid state", "plant parameters"
"""What a privileged entry reveals."""
SENSORS = ("joint_angle", "joint_rate", "liquid_angle", "liquid_rate", "level", "load_cell")
"""Sensor kinds: joint encoders and their rates, the liquid surface's tilt and rate and its level (level
probes on the tank's walls), the load cell under the receiving vessel (``sensor_noise`` keys)."""
CHANNELS = {
    "q1": ("joint_angle", "rad"),
    "q2": ("joint_angle", "rad"),
    "q_t": ("joint_angle", "rad"),
    "dq1": ("joint_rate", "rad/s"),
    "dq2": ("joint_rate", "rad/s"),
    "dq_t": ("joint_rate", "rad/s"),
    "q_l": ("liquid_angle", "rad"),
    "dq_l": ("liquid_rate", "rad/s"),
    "h_s": ("level", "m"),
    "poured_mass": ("load_cell", "kg"),
}
"""The measured signals: channel -> (sensor kind, unit of its noise's standard deviation). The bounds of the
entries that read them leave room for noise around their true range (a load cell at rest reads either side of
zero), so clipping does not bias a noisy reading."""
ROBOT_SENSORS = {
    "joint_angle": 5e-4,
    "joint_rate": 0.01,
    "liquid_angle": 0.01,
    "liquid_rate": 0.1,
    "level": 1e-3,
    "load_cell": 1e-3,
}
"""``sensor_noise="robot"``: standard deviations a real set-up has, in CHANNELS' units (sources in
docs/BENCHMARK.md, "Sensors"): a 12-bit absolute joint encoder quantises to 2 pi / 4096 = 1.5e-3 rad
(standard deviation 1.5e-3 / sqrt(12) = 4.4e-4 rad); joint rates are encoder differences (sqrt(2) x 4.4e-4 rad
/ 10 ms = 0.06 rad/s raw) low-pass filtered to about 0.01 rad/s; a
level probe resolves about a millimetre, so a surface tilt from probes on both walls (R = 0.14 m apart) has
sqrt(2) x 1 mm / 0.14 m = 0.01 rad and its filtered rate about 0.1 rad/s; a load cell of 3 kg capacity in OIML R 60 accuracy class C3 has a
verification interval of 1 g."""
ROBOT_DELAY = {"load_cell": 10}
"""``sensor_delay="robot"`` [control periods]: the load cell's filter lag, 100 ms at the 10 ms control period
(a multiple of frame_skip 1 and 5); encoders and level probes within one period."""

_MEASURED = (
    ObsEntry("q1_error", "q1 - q_d1", "rad", 0.05, -20.0, 20.0, "joint_angle", "q1"),
    ObsEntry("q2_error", "q2 - q_d2", "rad", 0.05, -20.0, 20.0, "joint_angle", "q2"),
    ObsEntry("q_t", "q_t", "rad", 1.0, -3.0, 3.0, "joint_angle", "q_t"),
    ObsEntry("dq1", "dq1", "rad/s", 0.5, -100.0, 100.0, "joint_rate", "dq1"),
    ObsEntry("dq2", "dq2", "rad/s", 0.5, -100.0, 100.0, "joint_rate", "dq2"),
    ObsEntry("dq_t", "dq_t", "rad/s", 1.0, -50.0, 50.0, "joint_rate", "dq_t"),
    ObsEntry("e_t", "e_t = q_dt - q_t", "rad", 0.5, -10.0, 10.0, "joint_angle", "q_t", -1.0),
    ObsEntry("target_fraction", "target_mass / nominal m_p0", "-", 1.0, 0.0, 1.0, None),
    ObsEntry("time_fraction", "time / episode_time", "-", 1.0, 0.0, 10.0, None),
    ObsEntry("previous_action", "previous action", "-", 1.0, -1.0, 1.0, None),
)
_LOAD_CELL = (
    ObsEntry("poured_fraction", "poured_mass / nominal m_p0", "-", 1.0, -0.1, 1.0, "load_cell", "poured_mass"),
)
_FULL = (
    ObsEntry("q_l", "q_l", "rad", 0.05, -24.0, 24.0, "liquid_angle", "q_l", privileged=LIQUID),
    ObsEntry("dq_l", "dq_l", "rad/s", 0.5, -400.0, 400.0, "liquid_rate", "dq_l", privileged=LIQUID),
    ObsEntry("level_fraction", "h_s / h_s0", "-", 1.0, 0.0, 1.1, "level", "h_s", privileged=LIQUID),
)
_SCENARIO = (
    ObsEntry("target_fraction", "target_mass / nominal m_p0", "-", 1.0, 0.0, 1.0, None),
    ObsEntry("h_s0_fraction", "h_s0 / h_t", "-", 1.0, 0.0, 1.0, None),
)
_PLANT = (
    ObsEntry("c_scale", "c_scale (plant viscosity / nominal)", "-", 1.0, 0.0, 10.0, None, privileged=PLANT),
    ObsEntry("m_t_scale", "m_t_scale (plant tank mass / nominal)", "-", 1.0, 0.0, 10.0, None, privileged=PLANT),
    ObsEntry("R_scale", "R_scale (plant tank width / nominal)", "-", 1.0, 0.0, 10.0, None, privileged=PLANT),
)
LAYOUTS: dict[str, tuple[ObsEntry, ...]] = {
    "measured": _MEASURED,
    "load_cell": _MEASURED + _LOAD_CELL,
    "full": _MEASURED + _LOAD_CELL + _FULL,
    "scenario": _SCENARIO,
    "scenario_privileged": _SCENARIO + _PLANT,
}
W3_LAYOUTS = ("measured", "load_cell", "full")
"""The layouts of action_mode="w3" (``observation=``, default "measured")."""
GAINS_LAYOUTS = ("scenario", "scenario_privileged")
"""The layouts of action_mode="pid_gains" (default "scenario")."""
OBS_MEASURED, OBS_LOAD_CELL, OBS_FULL, OBS_SCENARIO, OBS_SCENARIO_PRIVILEGED = range(5)
"""The layouts' codes in the compiled writers (W3_LAYOUTS order, then GAINS_LAYOUTS)."""
CODES = {name: code for code, name in enumerate(W3_LAYOUTS + GAINS_LAYOUTS)}

_W3_KEYS = [e.key for e in LAYOUTS["full"]]
_SCENARIO_KEYS = [e.key for e in LAYOUTS["scenario_privileged"]]
(
    O_Q1_ERR,
    O_Q2_ERR,
    O_QT,
    O_DQ1,
    O_DQ2,
    O_DQT,
    O_ET,
    O_TARGET,
    O_TIME,
    O_PREV_ACTION,
    O_POURED,
    O_QL,
    O_DQL,
    O_LEVEL,
) = (
    np.int64(_W3_KEYS.index(k))
    for k in (
        "q1_error",
        "q2_error",
        "q_t",
        "dq1",
        "dq2",
        "dq_t",
        "e_t",
        "target_fraction",
        "time_fraction",
        "previous_action",
        "poured_fraction",
        "q_l",
        "dq_l",
        "level_fraction",
    )
)
"""Indices of the w3 layouts' entries, as the compiled writers use them: int64 scalars, not Python ints, or
numba would compile the writer once more for each literal index."""
(OS_TARGET, OS_HS0, OS_C, OS_MT, OS_R) = (
    np.int64(_SCENARIO_KEYS.index(k)) for k in ("target_fraction", "h_s0_fraction", "c_scale", "m_t_scale", "R_scale")
)
"""Indices of the scenario layouts' entries."""


def layout(name: str) -> tuple[ObsEntry, ...]:
    """The entries of layout ``name``; ValueError naming the allowed ones."""
    if name not in LAYOUTS:
        raise ValueError(f"observation = {name!r}: must be one of {list(LAYOUTS)}")
    return LAYOUTS[name]


def arrays(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(scale, low, high) of layout ``name`` as float64 arrays (the writers' arguments)."""
    entries = layout(name)
    return tuple(np.array([getattr(e, f) for e in entries]) for f in ("scale", "low", "high"))


def table(name: str, start: int = 0) -> str:
    """Layout ``name``'s entries from index ``start`` on as the docstring's markdown table."""
    rows = [
        "| Num | key | meaning | unit | scale | min | max | sensor | privileged |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for j, e in enumerate(layout(name)):
        if j >= start:
            rows.append(
                f"| {j} | {e.key} | {e.label} | {e.unit} | {e.scale:g} | {e.low:g} | {e.high:g} | {e.sensor or '-'} "
                f"| {e.privileged or '-'} |"
            )
    return "\n".join(rows)


def decode_observation(obs, observation: str = "measured") -> dict[str, np.ndarray]:
    """Physical values of (a batch of) observations of layout ``observation``, keyed by the entries' keys
    (values times their scales, in the entries' units)."""
    entries = layout(observation)
    obs = np.asarray(obs, dtype=np.float64)
    if obs.shape[-1] != len(entries):
        raise ValueError(f"observation has {obs.shape[-1]} entries; {observation!r} has {len(entries)}")
    return {e.key: obs[..., j] * e.scale for j, e in enumerate(entries)}


def privileged(observation: str) -> list[str]:
    """What layout ``observation``'s privileged entries reveal (LIQUID, PLANT; empty if none), in that order."""
    found = {e.privileged for e in layout(observation)}
    return [p for p in (LIQUID, PLANT) if p in found]

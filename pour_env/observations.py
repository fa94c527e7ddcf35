"""The observation spec: every entry of every observation layout, defined once.

The docstring tables of ``PourEnv``, the observation spaces, the compiled observation
writers' indices (``pour_env.task``), :func:`decode_observation` and the sensor-noise
injection of the comparison all read :data:`LAYOUTS`. An entry's value is the physical
quantity divided by ``scale``, clipped to [low, high].

Layouts: ``"measured"`` (the joints, the command, the target, the clock: what the paper's
controller has), ``"load_cell"`` (+ the poured mass), ``"full"`` (+ the liquid's state) in
``action_mode="w3"``; ``"scenario"`` in ``action_mode="pid_gains"``. Each w3 layout extends
the previous one, so an entry has the same index in every layout that holds it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ObsEntry:
    """One observation entry: ``key`` (decode_observation's key), what it is (``label``, in ``unit``),
    value = physical / ``scale`` clipped to [``low``, ``high``], and the ``sensor`` that measures it
    (None: known to the controller, not measured)."""

    key: str
    label: str
    unit: str
    scale: float
    low: float
    high: float
    sensor: str | None


SENSORS = ("joint_angle", "joint_rate", "liquid_angle", "liquid_rate", "level", "load_cell")
"""Sensor kinds: joint encoders and their rates, the liquid surface's tilt and rate and its level (level
probes on the tank's walls), the load cell under the receiving vessel."""
NOISY_SENSORS = ("joint_angle", "joint_rate", "liquid_angle", "liquid_rate")
"""The angle and rate sensors, on which the comparison's sensor-noise family adds Gaussian noise [rad, rad/s]."""

_MEASURED = (
    ObsEntry("q1_error", "q1 - q_d1", "rad", 0.05, -20.0, 20.0, "joint_angle"),
    ObsEntry("q2_error", "q2 - q_d2", "rad", 0.05, -20.0, 20.0, "joint_angle"),
    ObsEntry("q_t", "q_t", "rad", 1.0, -3.0, 3.0, "joint_angle"),
    ObsEntry("dq1", "dq1", "rad/s", 0.5, -100.0, 100.0, "joint_rate"),
    ObsEntry("dq2", "dq2", "rad/s", 0.5, -100.0, 100.0, "joint_rate"),
    ObsEntry("dq_t", "dq_t", "rad/s", 1.0, -50.0, 50.0, "joint_rate"),
    ObsEntry("e_t", "e_t = q_dt - q_t", "rad", 0.5, -10.0, 10.0, "joint_angle"),
    ObsEntry("target_fraction", "target_mass / nominal m_p0", "-", 1.0, 0.0, 1.0, None),
    ObsEntry("time_fraction", "time / episode_time", "-", 1.0, 0.0, 10.0, None),
    ObsEntry("previous_action", "previous action", "-", 1.0, -1.0, 1.0, None),
)
_LOAD_CELL = (ObsEntry("poured_fraction", "poured_mass / nominal m_p0", "-", 1.0, 0.0, 1.0, "load_cell"),)
_FULL = (
    ObsEntry("q_l", "q_l", "rad", 0.05, -24.0, 24.0, "liquid_angle"),
    ObsEntry("dq_l", "dq_l", "rad/s", 0.5, -400.0, 400.0, "liquid_rate"),
    ObsEntry("level_fraction", "h_s / h_s0", "-", 1.0, 0.0, 1.0, "level"),
)
_SCENARIO = (
    ObsEntry("target_fraction", "target_mass / m_p0", "-", 1.0, 0.0, 1.0, None),
    ObsEntry("h_s0_fraction", "h_s0 / h_t", "-", 1.0, 0.0, 1.0, None),
    ObsEntry("c_scale", "c_scale", "-", 1.0, 0.0, 10.0, None),
    ObsEntry("m_t_scale", "m_t_scale", "-", 1.0, 0.0, 10.0, None),
    ObsEntry("R_scale", "R_scale", "-", 1.0, 0.0, 10.0, None),
)
LAYOUTS: dict[str, tuple[ObsEntry, ...]] = {
    "measured": _MEASURED,
    "load_cell": _MEASURED + _LOAD_CELL,
    "full": _MEASURED + _LOAD_CELL + _FULL,
    "scenario": _SCENARIO,
}
W3_LAYOUTS = ("measured", "load_cell", "full")
"""The layouts of action_mode="w3" (``observation=``); pid_gains mode observes "scenario"."""
OBS_MEASURED, OBS_LOAD_CELL, OBS_FULL, OBS_SCENARIO = range(4)
"""The layouts' codes in the compiled writers (W3_LAYOUTS order, then the scenario)."""
CODES = {"measured": OBS_MEASURED, "load_cell": OBS_LOAD_CELL, "full": OBS_FULL, "scenario": OBS_SCENARIO}

_W3_KEYS = [e.key for e in LAYOUTS["full"]]
_SCENARIO_KEYS = [e.key for e in _SCENARIO]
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
"""Indices of the scenario layout's entries."""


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
    rows = ["| Num | key | meaning | unit | scale | min | max | sensor |", "|---|---|---|---|---|---|---|---|"]
    for j, e in enumerate(layout(name)):
        if j >= start:
            rows.append(
                f"| {j} | {e.key} | {e.label} | {e.unit} | {e.scale:g} | {e.low:g} | {e.high:g} | {e.sensor or '-'} |"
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


def sensor_indices(observation: str, sensors=NOISY_SENSORS) -> np.ndarray:
    """Indices of layout ``observation``'s entries measured by one of ``sensors``."""
    return np.array([j for j, e in enumerate(layout(observation)) if e.sensor in sensors], dtype=np.int64)

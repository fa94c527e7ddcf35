"""PourConfig: everything that defines a Pour-v0 task, validated once, frozen.

The scalar env, the vector env, the SB3 adapter and the evaluation all take a
config (``PourEnv(**kwargs)`` builds one from its keyword arguments); the derived
step time, episode length, observation spec, spaces and the kernels' task row are
computed here and nowhere else.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from gymnasium import spaces

from pour_env import observations, scenarios, task
from pour_env.params import PAPER, PourParams

ACTION_MODES = ("w3", "pid_gains")
TASKS = ("pour", "cycle")
"""``task``: "pour", the paper's outpouring phase (the surface starts at the rim, the tank stays tilted);
"cycle", the whole pour (from upright at rest: tilt, pour, return upright; PourCycle-v0)."""
_BOUNDED = {
    "control_period": (1e-4, 0.1),
    "episode_time": (0.01, 1e4),
    "mass_tolerance": (1e-6, 1.0),
    "flow_tolerance": (0.0, 1.0),
    "rate_tolerance": (0.0, 10.0),
    "q_l_tolerance": (0.0, 1.0),
    "dq_l_tolerance": (0.0, 10.0),
    "q_l_ref": (1e-4, 1.0),
    "settle_time": (0.0, 100.0),
    "q_l_limit": (1e-4, 1.0),
    "upright_tolerance": (1e-4, 1.0),
}
_WEIGHTS = ("w_mass", "w_excess", "w_slosh", "w_time", "w_band", "w_success", "w_failure", "w_return")
_INTEGERS = {"n_substeps": 1000, "frame_skip": 10000}
MAX_DELAY = 1000
"""Largest sensor delay [control periods]."""


@dataclass(frozen=True)
class PourConfig:
    """A Pour-v0 task (units SI; the Arguments table of PourEnv's docstring documents each field).
    ``params`` is normalised to a PourParams (None: the paper's Table 1; a dict: overrides of it),
    ``randomize`` to a dict of ranges (None: none; "default", "hard": scenarios.PRESETS), ``observation`` to
    its mode's default layout when None, ``sensor_noise`` and ``sensor_delay`` to dicts over every sensor kind."""

    action_mode: str = "w3"
    observation: str | None = None
    target_mass: float | None = None
    params: PourParams | dict | None = None
    randomize: str | dict | None = None
    control_period: float = 0.01
    n_substeps: int = 1
    frame_skip: int = 1
    episode_time: float = 15.0
    mass_tolerance: float = 0.005
    flow_tolerance: float = 1e-3
    rate_tolerance: float = 0.02
    q_l_tolerance: float = 0.01
    dq_l_tolerance: float = 0.05
    settle_time: float = 1.0
    terminate_on_success: bool = True
    sensor_noise: str | dict | None = None
    sensor_delay: str | int | dict = 0
    w_mass: float = 1.0
    w_excess: float = 1.0
    w_slosh: float = 4.0
    w_time: float = 0.5
    w_band: float = 10.0
    w_success: float = 10.0
    w_failure: float = 40.0
    q_l_ref: float = 0.02
    q_l_limit: float = 0.02
    task: str = "pour"
    upright_tolerance: float = 0.02
    w_return: float = 1.0

    def __post_init__(self) -> None:
        if self.action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode = {self.action_mode!r}: must be 'w3' or 'pid_gains'")
        if self.task not in TASKS:
            raise ValueError(f"task = {self.task!r}: must be one of {list(TASKS)}")
        if self.task == "cycle" and self.action_mode != "w3":
            raise ValueError(
                "action_mode = 'pid_gains': task='cycle' needs action_mode='w3' (the compiled PID tracks one constant "
                "angle; the cycle's PID on its three-phase reference is baselines.cycle.CyclePID)"
            )
        allowed = observations.W3_LAYOUTS if self.action_mode == "w3" else observations.GAINS_LAYOUTS
        if self.observation is None:
            object.__setattr__(self, "observation", allowed[0])
        if self.observation not in allowed:
            raise ValueError(
                f"observation = {self.observation!r}: must be one of {list(allowed)} in action_mode={self.action_mode!r}"
            )
        if not isinstance(self.terminate_on_success, (bool, np.bool_)):
            raise ValueError(f"terminate_on_success = {self.terminate_on_success!r}: must be True or False")
        object.__setattr__(self, "terminate_on_success", bool(self.terminate_on_success))
        object.__setattr__(self, "sensor_noise", _as_noise(self.sensor_noise))
        object.__setattr__(self, "sensor_delay", _as_delay(self.sensor_delay))
        if self.action_mode == "pid_gains" and (self.sensor_noise or any(self.sensor_delay.values())):
            raise ValueError(
                "sensor_noise, sensor_delay: pid_gains mode observes the scenario, not a sensor; put the sensors on "
                "the w3-mode env the gains are scored in"
            )
        object.__setattr__(self, "params", _as_params(self.params))
        object.__setattr__(self, "randomize", _as_ranges(self.randomize))
        if self.target_mass is not None:
            scenarios.check_values({"target_mass": self.target_mass}, "target_mass")
            scenarios.build({"target_mass": self.target_mass}, self.params, self.task)  # feasible in this tank?
            object.__setattr__(self, "target_mass", float(self.target_mass))
        scenarios.check_feasible(self.randomize, self.fixed_values, self.params)
        for name, (lo, hi) in _BOUNDED.items():
            _check_number(name, getattr(self, name), lo, hi)
        for name in _WEIGHTS:
            _check_number(name, getattr(self, name), 0.0, 1e6)
        for name, hi in _INTEGERS.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 1 <= value <= hi:
                raise ValueError(f"{name} = {value!r}: must be an integer in [1, {hi}]")
            object.__setattr__(self, name, int(value))
        for name in (*_BOUNDED, *_WEIGHTS):
            object.__setattr__(self, name, float(getattr(self, name)))
        for kind, periods in self.sensor_delay.items():
            if periods % self.frame_skip:
                raise ValueError(
                    f"sensor_delay[{kind!r}] = {periods}: must be a multiple of frame_skip ({self.frame_skip}) control "
                    "periods (observations are taken once per agent step)"
                )

    def __hash__(self) -> int:
        return hash(tuple((k, tuple(sorted(v.items())) if isinstance(v, dict) else v) for k, v in vars(self).items()
                          if k in self.field_names()))  # fmt: skip

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def parameters(cls) -> list[inspect.Parameter]:
        """The fields as keyword parameters (name, default, annotation): the adapters' signatures."""
        return [
            inspect.Parameter(f.name, inspect.Parameter.POSITIONAL_OR_KEYWORD, default=f.default, annotation=f.type)
            for f in dataclasses.fields(cls)
        ]

    def replace(self, **changes: Any) -> PourConfig:
        """A copy with ``changes`` (validated); this config itself when there are none."""
        return dataclasses.replace(self, **changes) if changes else self

    # Derived --------------------------------------------------------------------------------
    @property
    def step_time(self) -> float:
        """Length of one agent step [s]: control_period * frame_skip."""
        return self.control_period * self.frame_skip

    @property
    def episode_steps(self) -> int:
        """Agent steps in ``episode_time``: the pid_gains horizon and the time limit of the adapters."""
        return max(1, int(round(self.episode_time / self.step_time)))

    @property
    def cycle(self) -> bool:
        """Whether the task is the whole pour (``task="cycle"``): start upright, success back upright."""
        return self.task == "cycle"

    @property
    def w3_ceiling(self) -> float:
        """The largest w3 the task applies [rad]: upright (0) in the whole pour, which never needs the tank tilted
        back (an action above it is applied as upright); no limit below W3_RANGE's top in the outpouring task."""
        return scenarios.UPRIGHT if self.cycle else math.inf

    @property
    def layout(self) -> str:
        """The observation layout's name (``observation``; pour_env/observations.py)."""
        return self.observation

    @property
    def sensing(self) -> bool:
        """Whether observations pass through sensor noise or delay."""
        return bool(self.sensor_noise or any(self.sensor_delay.values()))

    @cached_property
    def obs_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(scale, low, high) of the observation entries (the compiled writers' arguments)."""
        return observations.arrays(self.layout)

    @property
    def obs_code(self) -> int:
        return observations.CODES[self.layout]

    @cached_property
    def observation_space(self) -> spaces.Box:
        _, low, high = self.obs_arrays
        return spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)

    @cached_property
    def action_space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (1 if self.action_mode == "w3" else 3,), np.float32)

    @cached_property
    def task_row(self) -> np.ndarray:
        """The kernels' task row (layout: pour_env.task's T_* columns); T_TARGET is set per scenario."""
        row = np.zeros(task.N_TASK)
        row[
            [
                task.T_TOL,
                task.T_W_MASS,
                task.T_W_SLOSH,
                task.T_W_TIME,
                task.T_W_SUCCESS,
                task.T_W_FAILURE,
                task.T_QL_REF,
                task.T_FLOW_TOL,
                task.T_RATE_TOL,
                task.T_QL_TOL,
                task.T_DQL_TOL,
                task.T_DT,
                task.T_NSUB,
                task.T_REPEAT,
                task.T_EPISODE_TIME,
                task.T_W_EXCESS,
                task.T_SETTLE_TIME,
                task.T_TERMINATE_SUCCESS,
                task.T_W_BAND,
                task.T_QL_LIMIT,
                task.T_UPRIGHT_TOL,
                task.T_W_RETURN,
                task.T_W3_CEILING,
            ]
        ] = [
            self.mass_tolerance,
            self.w_mass,
            self.w_slosh,
            self.w_time,
            self.w_success,
            self.w_failure,
            self.q_l_ref,
            self.flow_tolerance,
            self.rate_tolerance,
            self.q_l_tolerance,
            self.dq_l_tolerance,
            self.control_period,
            self.n_substeps,
            self.frame_skip,
            self.episode_time,
            self.w_excess,
            self.settle_time,
            float(self.terminate_on_success),
            self.w_band,
            self.q_l_limit,
            self.upright_tolerance if self.cycle else math.inf,
            self.w_return if self.cycle else 0.0,
            self.w3_ceiling,
        ]
        return row

    # Scenarios ------------------------------------------------------------------------------
    @cached_property
    def fixed_values(self) -> dict:
        """Scenario values fixed by the config (``target_mass``)."""
        return {} if self.target_mass is None else {"target_mass": self.target_mass}

    @cached_property
    def fixed_scenario(self) -> scenarios.Scenario | None:
        """The one scenario of every episode when nothing is randomised (built once), else None."""
        ranges = {k: r for k, r in self.randomize.items() if k not in self.fixed_values}
        return None if ranges else scenarios.build(self.fixed_values, self.params, self.task)

    def draw_scenario(self, rng: np.random.Generator, options: dict | None = None) -> scenarios.Scenario:
        """The next episode's scenario: ``options`` fixes values, ``randomize`` draws the rest from rng."""
        if options is not None and not isinstance(options, dict):
            raise TypeError(f"options must be a dict of scenario values, got {type(options).__name__}")
        if not options and self.fixed_scenario is not None:
            return self.fixed_scenario
        explicit = dict(options or {})
        scenarios.check_values(explicit, "reset(options)")
        fixed = {**self.fixed_values, **explicit}
        ranges = {k: r for k, r in self.randomize.items() if k not in fixed}
        return scenarios.sample(rng, ranges, fixed, self.params, self.task)


def _check_number(name, value, lo, hi):
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float, np.integer, np.floating))
        or not math.isfinite(value)
        or not lo <= value <= hi
    ):
        raise ValueError(f"{name} = {value!r}: must be a finite number in [{lo}, {hi}]")


def _as_params(params) -> PourParams:
    if params is None:
        return PAPER
    if isinstance(params, PourParams):
        return params
    if isinstance(params, dict):
        return PAPER.replace(**params)
    raise TypeError(f"params must be a PourParams, a dict of Table 1 overrides or None, got {type(params).__name__}")


def _as_noise(noise) -> dict:
    """sensor_noise as {sensor kind: standard deviation}: None (no noise), "robot" (observations.ROBOT_SENSORS)
    or a dict over observations.SENSORS, in the unit of the kind's channels (observations.CHANNELS)."""
    if noise is None:
        return {}
    if isinstance(noise, str):
        if noise != "robot":
            raise ValueError(f"sensor_noise = {noise!r}: must be None, 'robot' or a dict of standard deviations")
        return dict(observations.ROBOT_SENSORS)
    if not isinstance(noise, dict):
        raise TypeError(f"sensor_noise must be None, 'robot' or a dict, got {type(noise).__name__}")
    out = {}
    for kind, std in noise.items():
        if kind not in observations.SENSORS:
            raise ValueError(f"sensor_noise[{kind!r}]: unknown sensor; allowed: {list(observations.SENSORS)}")
        _check_number(f"sensor_noise[{kind!r}]", std, 0.0, 10.0)
        if std > 0:
            out[kind] = float(std)
    return out


def _as_delay(delay) -> dict:
    """sensor_delay as {sensor kind: control periods} over every kind: an int (every sensor), "robot"
    (observations.ROBOT_DELAY) or a dict over observations.SENSORS (missing kinds: 0)."""
    if isinstance(delay, str):
        if delay != "robot":
            raise ValueError(f"sensor_delay = {delay!r}: must be an int, 'robot' or a dict of control periods")
        delay = observations.ROBOT_DELAY
    if not isinstance(delay, dict):
        return dict.fromkeys(observations.SENSORS, _check_periods("sensor_delay", delay))
    out = dict.fromkeys(observations.SENSORS, 0)
    for kind, steps in delay.items():
        if kind not in observations.SENSORS:
            raise ValueError(f"sensor_delay[{kind!r}]: unknown sensor; allowed: {list(observations.SENSORS)}")
        out[kind] = _check_periods(f"sensor_delay[{kind!r}]", steps)
    return out


def _check_periods(name, steps) -> int:
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or not 0 <= steps <= MAX_DELAY:
        raise ValueError(f"{name} = {steps!r}: must be an integer in [0, {MAX_DELAY}] control periods")
    return int(steps)


def _as_ranges(randomize) -> dict:
    if randomize is None:
        return {}
    if isinstance(randomize, str):
        if randomize not in scenarios.PRESETS:
            raise ValueError(f"randomize = {randomize!r}: must be None, one of {list(scenarios.PRESETS)} or a dict")
        return dict(scenarios.PRESETS[randomize])
    if isinstance(randomize, dict):
        return scenarios.check_ranges(randomize)
    raise TypeError(
        f"randomize must be None, 'default' or a dict of (low, high) ranges, got {type(randomize).__name__}"
    )

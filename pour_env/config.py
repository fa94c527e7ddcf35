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
_BOUNDED = {
    "control_period": (1e-4, 0.1),
    "episode_time": (0.01, 1e4),
    "mass_tolerance": (1e-6, 1.0),
    "flow_tolerance": (0.0, 1.0),
    "rate_tolerance": (0.0, 10.0),
    "q_l_tolerance": (0.0, 1.0),
    "dq_l_tolerance": (0.0, 10.0),
    "q_l_ref": (1e-4, 1.0),
}
_WEIGHTS = ("w_mass", "w_excess", "w_slosh", "w_time", "w_success", "w_failure")
_INTEGERS = {"n_substeps": 1000, "frame_skip": 10000}


@dataclass(frozen=True)
class PourConfig:
    """A Pour-v0 task (units SI; the Arguments table of PourEnv's docstring documents each field).
    ``params`` is normalised to a PourParams (None: the paper's Table 1; a dict: overrides of it) and
    ``randomize`` to a dict of ranges (None: none; "default": scenarios.DEFAULT_RANGES)."""

    action_mode: str = "w3"
    observation: str = "measured"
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
    w_mass: float = 1.0
    w_excess: float = 1.0
    w_slosh: float = 4.0
    w_time: float = 0.5
    w_success: float = 10.0
    w_failure: float = 40.0
    q_l_ref: float = 0.02

    def __post_init__(self) -> None:
        if self.action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode = {self.action_mode!r}: must be 'w3' or 'pid_gains'")
        if self.observation not in observations.W3_LAYOUTS:
            raise ValueError(f"observation = {self.observation!r}: must be one of {list(observations.W3_LAYOUTS)}")
        object.__setattr__(self, "params", _as_params(self.params))
        object.__setattr__(self, "randomize", _as_ranges(self.randomize))
        if self.target_mass is not None:
            scenarios.check_values({"target_mass": self.target_mass}, "target_mass")
            scenarios.build({"target_mass": self.target_mass}, self.params)  # feasible in this tank?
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
    def layout(self) -> str:
        """The observation layout's name: ``observation`` in w3 mode, "scenario" in pid_gains mode."""
        return self.observation if self.action_mode == "w3" else "scenario"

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
        return None if ranges else scenarios.build(self.fixed_values, self.params)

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
        return scenarios.sample(rng, ranges, fixed, self.params)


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


def _as_ranges(randomize) -> dict:
    if randomize is None:
        return {}
    if isinstance(randomize, str):
        if randomize != "default":
            raise ValueError(f"randomize = {randomize!r}: must be None, 'default' or a dict of ranges")
        return dict(scenarios.DEFAULT_RANGES)
    if isinstance(randomize, dict):
        return scenarios.check_ranges(randomize)
    raise TypeError(
        f"randomize must be None, 'default' or a dict of (low, high) ranges, got {type(randomize).__name__}"
    )

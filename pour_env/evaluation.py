"""Scoring any controller on Pour-v0 scenarios: one code path for the PID, tuned PIDs and PPO.

A controller is an SB3-style ``PolicyPredictor`` acting in ``action_mode="w3"``:
``predict(obs, state=None, episode_start=None, deterministic=True) -> (actions, state)``
on a batch of observations. Episodes run side by side in one
:class:`pour_env.vector.PourVectorEnv`; a controller with a ``begin(venv)`` method
is shown the vector env once its scenarios are drawn (a gain-scheduled PID reads
them there, as pid_gains mode observes them).

Metrics per episode (SI units):

| metric | meaning |
|---|---|
| mass_error_kg | |final poured mass - target| |
| mass_error_pct | the same, in % of the target |
| overpour_kg | max(0, final poured mass - target) |
| q_l_abs_max | largest |q_l| [rad] |
| residual_slosh | largest |q_l| over the episode's last second [rad] |
| pouring_time_s | first time after which the poured mass stays within 1% of its final value (the outflow that follows is below 1%) |
| outflow_interruptions | how often outflow stopped and restarted |
| control_effort | int u3^2 dt [N^2 m^2 s] |
| success | the episode ended in the env's success state |
| episode_return | sum of rewards |
| episode_time_s | length of the episode [s] |
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from pour_env import observations, sim, task
from pour_env.config import PourConfig
from pour_env.env import PourEnv
from pour_env.vector import PourVectorEnv

METRICS = (
    "success",
    "mass_error_kg",
    "mass_error_pct",
    "overpour_kg",
    "q_l_abs_max",
    "residual_slosh",
    "pouring_time_s",
    "outflow_interruptions",
    "control_effort",
    "episode_return",
    "episode_time_s",
)


class PolicyPredictor(Protocol):
    def predict(self, observation, state=None, episode_start=None, deterministic: bool = False): ...


@dataclass
class EpisodeBatch:
    """Per-episode metrics (arrays over episodes) and the recorded trajectories (steps x episodes)."""

    metrics: dict[str, np.ndarray]
    t: np.ndarray
    traj: dict[str, np.ndarray] = field(default_factory=dict)


def measured_noise(obs: np.ndarray, std: float, rng: np.random.Generator, observation_space,
                   observation: str = "measured") -> np.ndarray:  # fmt: skip
    """Add Gaussian sensor noise of ``std`` [rad, rad/s] to the entries of ``observation``'s layout that the
    angle and rate sensors measure (``observations.NOISY_SENSORS``)."""
    idx = observations.sensor_indices(observation)
    scale = observations.arrays(observation)[0][idx]
    noisy = obs.copy()
    noisy[:, idx] += (rng.normal(0.0, std, (obs.shape[0], len(idx))) / scale).astype(np.float32)
    return np.clip(noisy, observation_space.low, observation_space.high)


def run_episodes(
    controller: PolicyPredictor,
    seeds,
    env_kwargs: dict | PourConfig | None = None,
    options: list | None = None,
    obs_noise: float = 0.0,
    record: bool = False,
) -> EpisodeBatch:
    """Run one episode per seed (scenario drawn by the env from that seed, or set by ``options[i]``),
    each at most the env's ``episode_time`` long, on the task ``env_kwargs`` (PourEnv's keyword arguments,
    or a PourConfig) in action_mode="w3"."""
    config = env_kwargs if isinstance(env_kwargs, PourConfig) else PourConfig(**(env_kwargs or {}))
    seeds = [int(s) for s in seeds]
    n = len(seeds)
    venv = PourVectorEnv(n, config=config.replace(action_mode="w3"))
    cfg = venv.config
    max_episode_steps = venv.max_episode_steps
    obs, _ = venv.reset(seed=seeds)
    if options is not None:
        for i, opt in enumerate(options):
            if opt:
                venv.reset_envs([i], opt)
        obs = venv.core.obs.copy()
    b = venv.core
    if hasattr(controller, "begin"):  # e.g. a gain-scheduled PID that reads the scenarios
        controller.begin(venv)
    rng = np.random.default_rng([s + 7919 for s in seeds])
    poured = [b.poured()]
    q_l = [b.X[:, sim.QL].copy()]
    h = [b.X[:, sim.HS].copy()]
    w3s, qts = [], [b.X[:, sim.QT].copy()]
    alive = np.ones(n, dtype=bool)
    length = np.zeros(n, dtype=np.int64)
    returns = np.zeros(n)
    success = np.zeros(n, dtype=bool)
    effort = np.zeros(n)
    state = None
    episode_start = np.ones(n, dtype=bool)
    for _ in range(max_episode_steps):
        seen = measured_noise(obs, obs_noise, rng, venv.single_observation_space, cfg.layout) if obs_noise > 0 else obs
        actions, state = controller.predict(seen, state=state, episode_start=episode_start, deterministic=True)
        episode_start = np.zeros(n, dtype=bool)
        actions = np.asarray(actions, dtype=np.float64).reshape(n, 1)
        w3s.append(np.where(alive, PourEnv.action_to_w3(np.clip(actions[:, 0], -1, 1)), np.nan))
        rewards, terminated, truncated = venv.step_raw(actions)
        obs = b.obs.copy()
        returns += np.where(alive, rewards, 0.0)
        length += alive
        success |= alive & (b.status == task.SUCCESS)
        effort = np.where(alive, b.X[:, sim.EFFORT], effort)
        poured.append(np.where(alive, b.poured(), poured[-1]))
        q_l.append(np.where(alive, b.X[:, sim.QL], np.nan))
        h.append(np.where(alive, b.X[:, sim.HS], h[-1]))
        qts.append(np.where(alive, b.X[:, sim.QT], np.nan))
        alive &= ~(terminated | truncated)
        if not alive.any():
            break
    step_time = cfg.step_time
    poured, q_l, h = np.array(poured), np.array(q_l), np.array(h)
    t = step_time * np.arange(len(poured))
    final = poured[-1]
    target = b.targets.copy()
    err = final - target
    tail = t[:, None] >= (length * step_time - 1.0)[None, :]
    within = np.abs(poured - final[None, :]) <= 0.01 * np.maximum(final[None, :], 1e-9)
    last_out = np.array([np.flatnonzero(~within[:, i])[-1] if (~within[:, i]).any() else -1 for i in range(n)])
    metrics = {
        "success": success.astype(float),
        "mass_error_kg": np.abs(err),
        "mass_error_pct": 100 * np.abs(err) / target,
        "overpour_kg": np.maximum(err, 0.0),
        "q_l_abs_max": np.nanmax(np.abs(q_l), axis=0),
        "residual_slosh": np.array([np.nanmax(np.abs(np.where(tail[:, i], q_l[:, i], np.nan))) for i in range(n)]),
        "pouring_time_s": (last_out + 1) * step_time,
        "outflow_interruptions": outflow_interruptions(h).astype(float),
        "control_effort": effort,
        "episode_return": returns,
        "episode_time_s": length * step_time,
    }
    traj = {}
    if record:
        traj = {
            "poured_mass": poured,
            "q_l": q_l,
            "q_t": np.array(qts),
            "w3": np.array(w3s + [w3s[-1]]),
            "target_mass": target,
        }
    venv.close()
    return EpisodeBatch(metrics, t, traj)


def summarize(metrics: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """Mean and standard deviation of each metric over episodes."""
    return {k: {"mean": float(np.mean(v)), "std": float(np.std(v))} for k, v in metrics.items()}


def as_row(metrics: dict[str, Any]) -> dict[str, float]:
    """Means only, keyed by metric (``success`` becomes ``success_rate``)."""
    return {("success_rate" if k == "success" else k): float(np.mean(v)) for k, v in metrics.items()}


EVAL_SEED0 = 1000
"""Evaluation scenarios are drawn from seeds EVAL_SEED0, EVAL_SEED0 + 1, ...: disjoint from training's
(``pour train --seed S`` seeds env i of its vector env with S + i, 0-31 for S = 0 and 32 envs, and its
EvalCallback's envs from S + 10,000). ``pour compare`` and ``pour evaluate`` both draw from them, so their
episodes are the same scenarios."""


def eval_seeds(n: int) -> range:
    """The first ``n`` evaluation seeds: EVAL_SEED0, ..., EVAL_SEED0 + n - 1."""
    return range(EVAL_SEED0, EVAL_SEED0 + n)


@dataclass
class Controller:
    """A named controller: ``make_policy()`` returns a fresh PolicyPredictor; ``env_kwargs`` are the
    Pour-v0 arguments it runs with (merged over the scenario's)."""

    name: str
    make_policy: Callable[[], PolicyPredictor]
    env_kwargs: dict = field(default_factory=dict)
    description: str = ""


def outflow_interruptions(h_s, axis: int = 0) -> np.ndarray | int:
    """How often outflow stopped and restarted, read off the level h_s [m] sampled once per agent step
    (along ``axis``): outflow is on over a period in which h_s fell; a restart is a period with outflow after
    one without (any stop of at least one period); the first start is not a restart.

    The metric ``outflow_interruptions`` of :func:`run_episodes` and of ``pour paper``; an int for a 1-D
    ``h_s``, else an array over the other axes.
    """
    falling = np.diff(np.asarray(h_s), axis=axis) < 0
    falling = np.moveaxis(falling, axis, 0)
    poured_before = np.cumsum(falling, axis=0) > 0
    n = (falling[1:] & ~falling[:-1] & poured_before[:-1]).sum(axis=0)
    return int(n) if np.ndim(n) == 0 else n

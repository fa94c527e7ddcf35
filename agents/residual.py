"""Residual agents: PPO (any w3 algorithm of agents/algos.py) correcting the scheduled LQG of baselines/lqg.py, or
the LQG that weighs with a load cell (baselines/weighing.py).

A config's ``residual: lqg`` or ``residual: lqg_weighing`` (not an rl-zoo3 key: ``pour train`` only) makes the
agent's action a correction to that controller (the base), which runs beside it on the same observations
(residual policy learning: Silver et al. 2018, Johannink et al. 2019):

- **Action.** a in [-1, 1] shifts the LQG's tank reference r by OFFSET_RANGE * a [rad]
  (``LQGPolicy.act``). The LQG's reference model follows the shifted reference, so its integrator does not
  fight a held offset: a constant offset moves the angle the tank settles at (what a tank of another width
  needs), a fast one passes to w3. The Kalman filter's time update uses the w3 applied. The weighing LQG's
  moves are offsets of the same reference; the agent's adds to them only until the weighing's first decision
  (the end of its first weighing, or the pour's end), whose move takes the corrected reference over
  (``WeighingLQG.act``): the agent aims the first move and its hold. With a = 0 the agent is its base, bit for
  bit.
- **Observation.** The env's observation and :data:`FEATURES`, the LQG's own estimates: the liquid's tilt and
  rate from the joints (its Kalman filter) and the level (its ratchet), scaled as the ``"full"`` layout scales
  the measured ones (pour_env/observations.py). Correcting the weighing LQG, it also observes
  :data:`START_WIDTH`, the width its start tilt shows, which the weighing LQG itself ignores.

:class:`ResidualVecEnv` is the training side (an SB3 VecEnvWrapper over the batched env, whose envs reset on
their own), :class:`ResidualPolicy` the evaluation side (a PolicyPredictor over a trained run); both go through
:func:`features` and :func:`offsets`.
"""

from __future__ import annotations

import types

import numpy as np

from pour_env.observations import LAYOUTS, ObsEntry

BASES = {"lqg": "the LQG", "lqg_weighing": "the weighing LQG"}
"""The controllers an agent may correct (a config's ``residual``), as a description names them."""
OFFSET_RANGE = 0.1
"""The largest correction [rad] of the tank reference (|a| = 1); set, not tuned, just above what the comparison's
widest plant change needs: the rim angle at the level that pours the target (``params.critical_angle``; a wider
tank holds more liquid, ``scenarios.build``) moves from the nominal width's by +0.049 to +0.088 rad at -10 % and
-0.040 to -0.077 rad at +10 % (h_s0 0.12-0.15 m, targets 0.15-0.8 kg)."""
FEATURES = tuple(e for e in LAYOUTS["full"] if e.key in ("q_l", "dq_l", "level_fraction"))
"""The LQG's estimates the agent observes after the env's observation: q_l, dq_l (Kalman filter) and the level
h_s / h_s0 (the ratchet on the largest estimated tilt), as the ``"full"`` layout's entries scale them."""
START_WIDTH = ObsEntry("start_width", "R_scale that the start tilt shows (eq. (4))", "-", 1.0, 0.5, 2.0, "joint_angle")
"""The width scale (plant / nominal) whose rim angle at the known initial level is the episode's first measured tank
angle (``baselines.weighing.width_at_rim``: the task starts with the surface at the rim), held over the episode, the
encoder's noise in it; observed by an agent that corrects the weighing LQG, after :data:`FEATURES`."""


def base_features(name: str) -> tuple[ObsEntry, ...]:
    """What an agent correcting the base ``name`` (one of :data:`BASES`) observes after the env's observation."""
    return FEATURES + ((START_WIDTH,) if name == "lqg_weighing" else ())


def observation_space(space, name: str = "lqg"):
    """The env's observation space with the features of the base ``name`` (:func:`base_features`) appended."""
    from gymnasium import spaces

    entries = base_features(name)
    low = np.append(space.low, [e.low for e in entries]).astype(np.float32)
    high = np.append(space.high, [e.high for e in entries]).astype(np.float32)
    return spaces.Box(low, high, dtype=np.float32)


def features(base, name: str = "lqg") -> np.ndarray:
    """:func:`base_features` of the base ``base``, named ``name``, after its measurement update (envs x 3 or 4,
    float32)."""
    x = base.estimate()
    h_s0 = np.array([s.nominal.h_s0 for s in base.scenarios])
    values = [x[:, 3], x[:, 7], base.reference.h / h_s0] + ([base.start_width] if name == "lqg_weighing" else [])
    entries = base_features(name)
    return np.column_stack([np.clip(v / e.scale, e.low, e.high) for v, e in zip(values, entries)]).astype(np.float32)


def offsets(action) -> np.ndarray:
    """The tank reference's correction [rad] per env from the agent's actions (envs x 1, clipped to [-1, 1])."""
    return OFFSET_RANGE * np.clip(np.asarray(action, dtype=np.float64).reshape(-1), -1.0, 1.0)


def require_control() -> None:
    """UserError unless the LQG's extra (python-control) is installed."""
    from pour_env.cli import require_modules

    require_modules("a residual agent", "control", "control")


def check_base(name: str, observation: str) -> None:
    """ValueError unless the base ``name`` can run on the env observation ``observation``: the weighing LQG needs
    the load cell."""
    if name == "lqg_weighing" and observation != "load_cell":
        raise ValueError(
            f"observation = {observation!r}: residual lqg_weighing weighs with the load cell, so the observation "
            "must be 'load_cell'"
        )


def new_base(config, name: str = "lqg"):
    """The base ``name`` (one of :data:`BASES`) for an env of ``config``: the LQG on its observation (the joints,
    with or without the load cell or the liquid), or the weighing LQG (the load cell's observation only)."""
    require_control()
    check_base(name, config.observation)
    if name == "lqg_weighing":
        from baselines.weighing import WeighingLQG

        return WeighingLQG()
    from baselines.lqg import LQGPolicy

    return LQGPolicy(observation=config.observation)


def _vec_env_wrapper():
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class ResidualVecEnv(VecEnvWrapper):
        """The batched SB3 VecEnv ``venv`` (pour_env.sb3.PourSB3VecEnv, w3 mode) as the env of an agent correcting
        the base ``name`` (module docstring): its observations carry the base's features (:func:`base_features`).
        An env that ends restarts the base's rows on its next scenario; ``terminal_observation`` carries the
        features of the ended episode's last step."""

        def __init__(self, venv, name: str = "lqg"):
            from agents.algos import check_residual_task

            self.config, self.name = venv.config, name
            check_residual_task({"action_mode": self.config.action_mode, "task": self.config.task}, "residual_env")
            self.base = new_base(self.config, name)
            super().__init__(venv, observation_space=observation_space(venv.observation_space, name))

        def reset(self) -> np.ndarray:
            obs = self.venv.reset()
            self.base.begin(types.SimpleNamespace(config=self.config, scenarios=self.venv.get_attr("scenario")))
            self.base.start(obs)
            self.base.observe(obs)
            return np.hstack([obs, features(self.base, self.name)])

        def step_async(self, actions: np.ndarray) -> None:
            w3 = self.base.act(offsets(actions))
            self.venv.step_async(as_action(w3))

        def step_wait(self):
            obs, rewards, dones, infos = self.venv.step_wait()
            ended = np.flatnonzero(dones)
            seen = obs.copy()
            for i in ended:
                seen[i] = infos[i]["terminal_observation"]
            self.base.observe(seen)
            last = features(self.base, self.name)
            for i in ended:
                infos[i]["terminal_observation"] = np.append(infos[i]["terminal_observation"], last[i])
            if len(ended):
                self.base.restart(ended, self.venv.get_attr("scenario", ended), obs[ended])
            return np.hstack([obs, features(self.base, self.name)]), rewards, dones, infos

    return ResidualVecEnv


def residual_env(venv, name: str = "lqg"):
    """``venv`` wrapped as the env of an agent correcting the base ``name`` (:class:`ResidualVecEnv`; SB3 imported
    on use)."""
    return _vec_env_wrapper()(venv, name)


class ResidualPolicy:
    """A trained residual run (``agent``: a PolicyPredictor on the augmented observations, agents.runs) with its
    base ``name``, as a PolicyPredictor of the env's observations; ``begin(venv)`` designs the base for the
    scenarios."""

    def __init__(self, agent, name: str = "lqg"):
        self.agent, self.name = agent, name

    def begin(self, venv) -> None:
        self.base = new_base(venv.config, self.name)
        self.base.begin(venv)
        self.scenarios, self._started = self.base.scenarios, False

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        from baselines.schedule import starts_all  # the LQG's module: installed (begin)

        obs = np.asarray(observation, dtype=np.float32)
        if starts_all(self, episode_start, len(obs)):
            self.base.start(obs)
        self.base.observe(obs)
        action, state = self.agent.predict(
            np.hstack([obs, features(self.base, self.name)]), state, episode_start, deterministic
        )
        return as_action(self.base.act(offsets(action))), state


def as_action(w3: np.ndarray) -> np.ndarray:
    """w3 [rad] per env as the env's actions (envs x 1, float32)."""
    from pour_env.env import PourEnv

    return PourEnv.w3_to_action(w3).astype(np.float32)[:, None]

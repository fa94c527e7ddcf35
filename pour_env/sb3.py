"""A stable-baselines3 ``VecEnv`` over the batched Pour-v0 (SB3 cannot take a Gymnasium VectorEnv).

Same-step autoreset as SB3 expects: when env i ends, ``infos[i]["terminal_observation"]``
holds its last observation, ``infos[i]["TimeLimit.truncated"]`` says whether the time
limit (not a terminal state) ended it, and the returned observation is the first of
its next episode. Seeds go through ``seed()`` and apply at the next ``reset()``, env i
getting ``seed + i`` as in ``make_vec_env``. ``get_attr``, ``set_attr`` and ``env_method``
act on each env as ``DummyVecEnv``'s do, through a :class:`pour_env.env.PourEnv` view of
that env's rows. Requires the ``agents`` extra.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from pour_env.config import PourConfig
from pour_env.env import PourEnv
from pour_env.vector import PourVectorEnv


class PourSB3VecEnv(VecEnv):
    """``num_envs`` Pour-v0 envs (PourEnv keyword arguments, or ``config``) in one batched SB3 VecEnv."""

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = None, config: PourConfig | None = None,
                 **kwargs: Any):  # fmt: skip
        """``max_episode_steps=None`` truncates after the env's ``episode_time`` (15 s by default),
        whatever the frame_skip, as every entry point does."""
        self.venv = PourVectorEnv(num_envs, max_episode_steps, config=config, **kwargs)
        self.config = self.venv.config
        self._views: list[PourEnv] | None = None
        super().__init__(num_envs, self.venv.single_observation_space, self.venv.single_action_space)
        self._actions = None

    @property
    def envs(self) -> list[PourEnv]:
        """One :class:`PourEnv` per env, each a view of its rows in the batched core."""
        if self._views is None:
            self._views = [PourEnv.view(self.venv.core, i) for i in range(self.num_envs)]
        return self._views

    def reset(self) -> np.ndarray:
        seed = None if self._seeds[0] is None else [int(s) for s in self._seeds]
        obs, _ = self.venv.reset(seed=seed)
        self._reset_seeds()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(self.num_envs, -1)

    def step_wait(self):
        v, core = self.venv, self.venv.core
        rewards, terminated, truncated = v.step_raw(self._actions)
        obs = core.obs.copy()
        infos = core.info_dicts(summary=self.config.action_mode == "pid_gains")
        dones = terminated | truncated
        ended = np.flatnonzero(dones)
        for i in ended:
            infos[i]["terminal_observation"] = obs[i].copy()
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        v.reset_envs(ended)
        obs[ended] = core.obs[ended]
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self.envs[i], attr_name) for i in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        if attr_name in PourConfig.field_names() or hasattr(type(self.envs[0]), attr_name):
            raise AttributeError(
                f"PourSB3VecEnv: {attr_name!r} is part of the envs' shared configuration or API; build a new "
                "PourSB3VecEnv to change it"
            )
        for i in self._get_indices(indices):
            setattr(self.envs[i], attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        return [getattr(self.envs[i], method_name)(*method_args, **method_kwargs) for i in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

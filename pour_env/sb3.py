"""A stable-baselines3 ``VecEnv`` over the batched Pour-v0 (SB3 cannot take a Gymnasium VectorEnv).

Same-step autoreset as SB3 expects: when env i ends, ``infos[i]["terminal_observation"]``
holds its last observation, ``infos[i]["TimeLimit.truncated"]`` says whether the time
limit (not a terminal state) ended it, and the returned observation is the first of
its next episode. Seeds go through ``seed()`` and apply at the next ``reset()``, env i
getting ``seed + i`` as in ``make_vec_env``. Requires the ``agents`` extra.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from pour_env.vector import PourVectorEnv


class PourSB3VecEnv(VecEnv):
    """``num_envs`` Pour-v0 envs (PourEnv keyword arguments) in one batched SB3 VecEnv."""

    def __init__(self, num_envs: int = 1, max_episode_steps: int | None = None, **kwargs: Any):
        """``max_episode_steps=None`` truncates after the env's ``episode_time`` (15 s by default),
        whatever the frame_skip."""
        self.venv = PourVectorEnv(num_envs, **kwargs)
        if max_episode_steps is None:
            max_episode_steps = self.venv.env.episode_steps
        self.venv.max_episode_steps = max_episode_steps
        self.env_kwargs = dict(kwargs)
        super().__init__(num_envs, self.venv.single_observation_space, self.venv.single_action_space)
        self._actions = None
        self.render_mode = None

    def reset(self) -> np.ndarray:
        seed = None if self._seeds[0] is None else [int(s) for s in self._seeds]
        obs, _ = self.venv.reset(seed=seed)
        self._reset_seeds()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(self.num_envs, -1)

    def step_wait(self):
        v = self.venv
        rewards, terminated, truncated = v.step_raw(self._actions)
        obs = v.batch.obs.copy()
        infos = _info_dicts(v)
        dones = terminated | truncated
        for i in np.flatnonzero(dones):
            infos[i]["terminal_observation"] = obs[i].copy()
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            v.reset_env(i)
            obs[i] = v.batch.obs[i]
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self.venv.env, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        raise AttributeError(f"PourSB3VecEnv shares one configuration across envs; cannot set {attr_name!r}")

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        return [getattr(self.venv.env, method_name)(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


def _info_dicts(v: PourVectorEnv) -> list[dict]:
    """Per-env info dicts as SB3 wants them, from the vector env's arrays."""
    infos = v._infos()
    keys = [k for k in infos if not k.startswith("_") and k != "reward_terms"]
    terms = infos["reward_terms"]
    names = [k for k in terms if not k.startswith("_")]
    return [
        {**{k: infos[k][i].item() for k in keys}, "reward_terms": {n: float(terms[n][i]) for n in names}}
        for i in range(v.num_envs)
    ]

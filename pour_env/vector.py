"""PourVectorEnv: N Pour-v0 envs stepped in one compiled, batched call.

``gym.make_vec("Pour-v0", num_envs=N)`` builds it (the registered vector entry
point). Same keyword arguments and numbers as N ``PourEnv``: env i seeded with
``seed + i`` follows ``PourEnv`` reset with that seed step for step. The vector
env truncates itself at ``max_episode_steps`` and autoresets in Gymnasium's
NEXT_STEP mode (the step after an env ends returns its reset observation,
reward 0, terminated = truncated = False); the envs that restart in a step are
reset in one compiled call.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from pour_env import task
from pour_env.config import PourConfig
from pour_env.core import INFO, PourCore
from pour_env.env import PourEnv, real_array


class PourVectorEnv(VectorEnv):
    """``num_envs`` copies of :class:`pour_env.env.PourEnv` (same arguments, or ``config``), batched.

    infos: a dict of arrays, one entry per env, with the keys of PourEnv's Info table (and its
    ``_key`` masks, as Gymnasium's vector envs do); ``reward_terms`` is a dict of arrays.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        config: PourConfig | None = None,
        **kwargs: Any,
    ):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs = {num_envs!r}: must be an integer >= 1")
        if max_episode_steps is not None and (
            isinstance(max_episode_steps, bool)
            or not isinstance(max_episode_steps, (int, np.integer))
            or max_episode_steps < 1
        ):
            raise ValueError(f"max_episode_steps = {max_episode_steps!r}: must be None or an integer >= 1")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode = {render_mode!r}: PourVectorEnv renders only 'rgb_array' (or None)")
        self.config = PourConfig(**kwargs) if config is None else config.replace(**kwargs)
        self.num_envs = int(num_envs)
        limit = self.config.episode_steps
        self.max_episode_steps = limit if max_episode_steps is None else min(int(max_episode_steps), limit)
        """Agent steps after which an env is truncated: the config's ``episode_steps``, or fewer if given (as
        gym.make's TimeLimit over the env's own limit: a larger value never lengthens an episode)."""
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": 1.0 / self.config.step_time}
        self.single_action_space = self.config.action_space
        self.single_observation_space = self.config.observation_space
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.core = PourCore(self.config, self.num_envs)
        self._seeded = False
        mask = np.ones(self.num_envs, dtype=bool)  # every env has every INFO entry, at every step
        self._info_masks = {"_" + k: mask for k in INFO}
        self._term_masks = {"_" + n: mask for n in task.TERM_NAMES}
        self._pid = self.config.action_mode == "pid_gains"
        self._renderers = None

    @property
    def scenarios(self) -> list:
        """Each env's current scenario."""
        return self.core.scenarios

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None):
        if seed is None:
            seeds = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"reset(seed=...) got {len(seeds)} seeds for {self.num_envs} envs")
        if not self._seeded or seed is not None:
            self.core.rngs[:], self.core.seeds[:] = zip(*(seeding.np_random(s) for s in seeds))
            self.core.seed_sensors(range(self.num_envs), seeds)
            self._seeded = True
        self._np_random = self.core.rngs[0]
        self.reset_envs(np.arange(self.num_envs), options)
        return self.core.obs.copy(), self._infos()

    def step(self, actions):
        core = self.core
        done_before = core.done.copy()
        if self._pid and done_before.all():  # every episode ended: restart, no rollout
            self._check_actions(actions)
            rewards, terminated, truncated = (np.zeros(self.num_envs), *np.zeros((2, self.num_envs), dtype=bool))
        else:
            rewards, terminated, truncated = self.step_raw(actions)
        if done_before.any():  # NEXT_STEP autoreset: envs that ended on the previous step restart now
            self.reset_envs(np.flatnonzero(done_before))
            rewards[done_before] = 0.0
            terminated[done_before] = False
            truncated[done_before] = False
        core.done[:] = terminated | truncated
        return core.obs.copy(), rewards, terminated, truncated, self._infos()

    def reset_envs(self, envs, options: dict | None = None) -> None:
        """Start each env of ``envs`` on its next scenario (drawn from its own generator), in one batched call."""
        self.core.reset(envs, options)

    def step_raw(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Step every env once, with no autoreset: (rewards, terminated, truncated); observations in
        ``self.core.obs``. The SB3 adapter (pour_env/sb3.py) builds its same-step autoreset on it."""
        a = self._check_actions(actions)
        if self.config.action_mode == "w3":
            rewards, terminated = self.core.step_w3(a[:, 0])
        else:
            rewards = self.rollout_gains(PourEnv.action_to_gains(np.clip(a, -1.0, 1.0)))
            terminated = np.ones(self.num_envs, dtype=bool)
            self.core.steps += 1
        truncated = np.zeros(self.num_envs, dtype=bool)
        if self.max_episode_steps is not None:
            truncated = ~terminated & (self.core.steps >= self.max_episode_steps)
        return rewards, terminated, truncated

    def _check_actions(self, actions) -> np.ndarray:
        """The actions as a float64 array of the action space's shape; ValueError naming what is wrong."""
        if not self._seeded:
            raise RuntimeError("call reset() before step()")
        a = real_array(actions, self.action_space.shape, "actions")
        if a.shape != self.action_space.shape:
            raise ValueError(f"actions have shape {a.shape}; expected {self.action_space.shape}")
        if not np.all(np.isfinite(a)):
            bad = np.flatnonzero(~np.all(np.isfinite(a.reshape(self.num_envs, -1)), axis=1))
            raise ValueError(f"actions of envs {bad.tolist()} contain NaN or inf")
        return a

    def rollout_gains(self, gains: np.ndarray) -> np.ndarray:
        """Run each env's current scenario to its end under the sampled PID with gains[i] = (f1, f2, f3);
        returns the episode returns (the summaries are in ``self.core.summaries``)."""
        return self.core.rollout_gains(gains)[:, task.S_RETURN].copy()

    def scenario_observations(self, layout: str = "scenario") -> np.ndarray:
        """Each env's current scenario as pid_gains mode observes it in ``layout`` (N x entries, float32)."""
        return self.core.scenario_observations(layout)

    def _infos(self) -> dict[str, Any]:
        core = self.core
        infos = core.info_arrays()
        infos.update(self._info_masks)
        infos["reward_terms"].update(self._term_masks)
        if self._pid and core.rolled_out.any():  # the summaries of the episodes that ended in this step
            mask = core.rolled_out.copy()
            for k, v in core.summary_arrays(self.config.step_time).items():
                infos[k] = {**v, **{"_" + n: mask for n in v}} if isinstance(v, dict) else v
                infos["_" + k] = mask
        return infos

    def render(self):
        """One rgb_array frame per env (a tuple), each of the plant of that env's current scenario."""
        if self.render_mode is None:
            return None
        if not self._seeded:
            raise RuntimeError("call reset() before render()")
        from pour_env.render import PourRenderer

        if self._renderers is None:
            self._renderers = [PourRenderer(s.plant, "rgb_array", self.metadata["render_fps"]) for s in self.scenarios]
        core = self.core
        poured = core.poured()
        frames = []
        for i, r in enumerate(self._renderers):
            r.params = core.scenarios[i].plant
            frames.append(r.draw(core.X[i], float(core.targets[i]), float(poured[i]), bool(core.outflowing[i]),
                                 float(core.E[i, task.E_TIME])))  # fmt: skip
        return tuple(frames)

    def __getstate__(self) -> dict:
        """Pickle without the renderers (pygame surfaces); a copy draws with new ones."""
        return {**self.__dict__, "_renderers": None}

    def close_extras(self, **kwargs):
        for r in getattr(self, "_renderers", None) or []:  # None too when __init__ refused its arguments
            r.close()
        self._renderers = None

"""PourVectorEnv: N Pour-v0 envs stepped in one compiled, batched call.

``gym.make_vec("Pour-v0", num_envs=N)`` builds it (the registered vector entry
point). Same keyword arguments and numbers as N ``PourEnv``: env i seeded with
``seed + i`` follows ``PourEnv`` reset with that seed step for step. The vector
env truncates itself at ``max_episode_steps`` and autoresets in Gymnasium's
NEXT_STEP mode (the step after an env ends returns its reset observation,
reward 0, terminated = truncated = False).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from pour_env import sim, task
from pour_env.control import W3_RANGE
from pour_env.env import Batch, PourEnv

PARALLEL_MIN_ENVS = 64
"""From this many envs on, the kernels run on all cores (numba prange); below, one thread is faster."""


class PourVectorEnv(VectorEnv):
    """``num_envs`` copies of :class:`pour_env.env.PourEnv` (same arguments), batched.

    infos: a dict of arrays, one entry per env (poured_mass, target_mass, h_s, eta,
    q_l [SI units], outflowing, time, is_success, overpour, out_of_domain, and the
    reward terms under ``reward_terms``), each with its ``_key`` mask as
    Gymnasium's vector envs do.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self, num_envs: int = 1, max_episode_steps: int | None = None, render_mode: str | None = None, **kwargs: Any
    ):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs = {num_envs!r}: must be an integer >= 1")
        if max_episode_steps is not None and (
            not isinstance(max_episode_steps, (int, np.integer)) or max_episode_steps < 1
        ):
            raise ValueError(f"max_episode_steps = {max_episode_steps!r}: must be None or an integer >= 1")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode = {render_mode!r}: PourVectorEnv renders only 'rgb_array' (or None)")
        self.env = PourEnv(**kwargs)  # validates the arguments and holds the configuration
        self.num_envs = int(num_envs)
        self.max_episode_steps = max_episode_steps
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": self.env.metadata["render_fps"]}
        self.single_action_space = self.env.action_space
        self.single_observation_space = self.env.observation_space
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.batch = Batch(self.num_envs, self.env)
        self._rngs: list[np.random.Generator] | None = None
        self._steps = np.zeros(self.num_envs, dtype=np.int64)
        self._done = np.zeros(self.num_envs, dtype=bool)
        self._parallel = self.num_envs >= PARALLEL_MIN_ENVS
        self._mask = np.ones(self.num_envs, dtype=bool)
        self.scenarios: list = [None] * self.num_envs

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None):
        if seed is None:
            seeds = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"reset(seed=...) got {len(seeds)} seeds for {self.num_envs} envs")
        if self._rngs is None or seed is not None:
            from gymnasium.utils import seeding

            self._rngs = [seeding.np_random(s)[0] for s in seeds]
        self._np_random = self._rngs[0]
        for i in range(self.num_envs):
            self.reset_env(i, options)
        self._done[:] = False
        return self.batch.obs.copy(), self._infos()

    def step(self, actions):
        done_before = self._done.copy()
        rewards, terminated, truncated = self.step_raw(actions)
        # NEXT_STEP autoreset: envs that ended on the previous step restart now
        for i in np.flatnonzero(done_before):
            self.reset_env(i)
        rewards[done_before] = 0.0
        terminated[done_before] = False
        truncated[done_before] = False
        self._done = terminated | truncated
        return self.batch.obs.copy(), rewards, terminated, truncated, self._infos()

    def reset_env(self, i: int, options: dict | None = None) -> None:
        """Start env i on its next scenario (drawn from its own generator)."""
        self.scenarios[i] = self.env.draw_scenario(self._rngs[i], options)
        self.batch.load(i, self.scenarios[i])
        self.batch.observe(i)
        self._steps[i] = 0

    def step_raw(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Step every env once, with no autoreset: (rewards, terminated, truncated); observations in
        ``self.batch.obs``. The SB3 adapter (pour_env/sb3.py) builds its same-step autoreset on it."""
        if self._rngs is None:
            raise RuntimeError("call reset() before step()")
        b = self.batch
        try:
            a = np.asarray(actions, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"actions {actions!r} are not numeric; expected shape {self.action_space.shape}") from None
        if a.shape != self.action_space.shape:
            raise ValueError(f"actions have shape {a.shape}; expected {self.action_space.shape}")
        if not np.all(np.isfinite(a)):
            bad = np.flatnonzero(~np.all(np.isfinite(a.reshape(self.num_envs, -1)), axis=1))
            raise ValueError(f"actions of envs {bad.tolist()} contain NaN or inf")
        if self.env.action_mode == "w3":
            h_before = b.X[:, sim.HS].copy()
            kernel = task.step_w3_batch_parallel if self._parallel else task.step_w3_batch
            kernel(
                a[:, 0],
                b.X,
                b.K,
                b.P,
                b.Pc,
                b.T,
                b.E,
                b.terms,
                b.status,
                b.obs,
                self.env._obs_code,
                self.env._obs_scale,
                self.env._obs_low,
                self.env._obs_high,
                *W3_RANGE,
            )
            b.outflowing[:] = b.X[:, sim.HS] < h_before
            rewards = b.terms.sum(axis=1)
            terminated = b.status != task.RUNNING
        else:
            rewards = self.rollout_gains(self.env.action_to_gains(np.clip(a, -1.0, 1.0)))
            terminated = np.ones(self.num_envs, dtype=bool)
        self._steps += 1
        truncated = np.zeros(self.num_envs, dtype=bool)
        if self.max_episode_steps is not None:
            truncated = ~terminated & (self._steps >= self.max_episode_steps)
        return rewards, terminated, truncated

    def rollout_gains(self, gains: np.ndarray) -> np.ndarray:
        """Run each env's current scenario to its end under the sampled PID with gains[i] = (f1, f2, f3);
        returns the episode returns and leaves the summaries in ``self.last_summaries``."""
        b, env = self.batch, self.env
        b.K[:, sim.K_F1 : sim.K_F3 + 1] = gains
        n_steps = env.episode_steps
        X0 = b.X.copy()
        summaries = task.rollout_pid_batch(b.X, b.K, b.P, b.Pc, b.T, n_steps, *W3_RANGE)
        b.status[:] = summaries[:, task.S_STATUS].astype(np.int64)
        b.E[:, task.E_TIME] = summaries[:, task.S_STEPS] * env.step_time
        b.terms[:] = summaries[:, task.S_TERMS : task.S_TERMS + task.N_TERMS]
        b.outflowing[:] = False
        for i in range(self.num_envs):
            b.observe(i)
        self.last_summaries = summaries
        self.last_initial_states = X0
        return summaries[:, task.S_RETURN].copy()

    def scenario_observations(self) -> np.ndarray:
        """Each env's current scenario as pid_gains mode observes it (N x 5, float32)."""
        from pour_env.env import SCENARIO_OBS

        scale = np.array([s for _, s, _, _ in SCENARIO_OBS])
        low = np.array([lo for *_, lo, _ in SCENARIO_OBS])
        high = np.array([hi for *_, hi in SCENARIO_OBS])
        out = np.zeros((self.num_envs, len(SCENARIO_OBS)), dtype=np.float32)
        b = self.batch
        for i in range(self.num_envs):
            task.observe(b.X, i, b.K, b.P, b.Pc, b.T, b.E, task.OBS_SCENARIO, scale, low, high, out[i])
        return out

    def _infos(self) -> dict[str, Any]:
        b = self.batch
        X = b.X
        values = {
            "poured_mass": b.poured_all(),
            "target_mass": b.targets.copy(),
            "h_s": X[:, sim.HS].copy(),
            "eta": X[:, sim.QL] - X[:, sim.QT],
            "q_l": X[:, sim.QL].copy(),
            "outflowing": b.outflowing.copy(),
            "time": b.E[:, task.E_TIME].copy(),
            "is_success": b.status == task.SUCCESS,
            "overpour": b.status == task.OVERPOUR,
            "out_of_domain": b.status == task.OUT_OF_DOMAIN,
            "reward_terms": {name: b.terms[:, k].copy() for k, name in enumerate(task.TERM_NAMES)},
        }
        infos: dict[str, Any] = {}
        for k, v in values.items():
            infos[k] = v
            infos["_" + k] = self._mask
        infos["reward_terms"] = {**values["reward_terms"], **{"_" + n: self._mask for n in task.TERM_NAMES}}
        return infos

    def render(self):
        if self.render_mode is None:
            return None
        from pour_env.render import PourRenderer

        if getattr(self, "_renderers", None) is None:
            self._renderers = [PourRenderer(s.plant, "rgb_array", self.metadata["render_fps"]) for s in self.scenarios]
        b = self.batch
        return tuple(
            r.draw(b.X[i], float(b.targets[i]), b.poured(i), bool(b.outflowing[i]), float(b.E[i, task.E_TIME]))
            for i, r in enumerate(self._renderers)
        )

    def close_extras(self, **kwargs):
        for r in getattr(self, "_renderers", None) or []:
            r.close()
        self._renderers = None

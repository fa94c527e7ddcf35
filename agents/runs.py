"""Trained runs as controllers: the loader of a ``pour train`` run folder and the PPO controller factory.

``pour evaluate`` and ``pour compare`` both load runs through :func:`ppo_controller`, so a run acts and
observes in the comparison as it was trained to (``RUN_KWARGS``). This module imports no job (benchmarks/),
and SB3 and pyyaml (the ``agents`` extra) only when a run is loaded.
"""

from __future__ import annotations

import pathlib

import numpy as np

from pour_env import observations
from pour_env.cli import UserError
from pour_env.evaluation import Controller

RUN_KWARGS = ("frame_skip", "control_period", "n_substeps", "observation")
"""A trained agent's env arguments kept when it is scored (how it acts and what it sees); its training
reward weights are not kept, so every controller's return is on the env's default reward."""


def config_frame_stack(hp: dict, where) -> int:
    """rl-zoo3's frame_stack of the hyperparameters ``hp`` read from ``where`` (1: no stacking)."""
    n = hp.get("frame_stack", 1)
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 64:
        raise UserError(f"{where}: frame_stack = {n!r} must be an integer in [1, 64]")
    return n


class NormalizedPolicy:
    """A trained run as a PolicyPredictor on raw observations: VecNormalize's statistics applied, then the
    last ``frame_stack`` observations stacked as VecFrameStack does (the stack is the ``state`` that
    ``predict`` returns and takes back, zeroed where ``episode_start`` is set)."""

    def __init__(self, run: str | pathlib.Path, best: bool = False):
        import pickle

        import yaml
        from stable_baselines3 import PPO

        run = pathlib.Path(run)
        model_path = run / ("best/best_model.zip" if best else "model.zip")
        if not model_path.exists():
            raise UserError(f"{run}: no {model_path.relative_to(run)} (not a finished pour train run folder?)")
        try:
            self.model = PPO.load(str(model_path), device="cpu")
        except Exception as e:  # a truncated or foreign zip
            raise UserError(f"{model_path}: cannot load ({type(e).__name__}: {e})") from None
        self.obs_rms = None
        vn = run / "vecnormalize.pkl"
        if vn.exists():
            try:
                with open(vn, "rb") as f:
                    v = pickle.load(f)
            except Exception as e:
                raise UserError(f"{vn}: cannot load ({type(e).__name__}: {e})") from None
            self.obs_rms, self.clip_obs, self.epsilon = v.obs_rms, v.clip_obs, v.epsilon
        try:
            config = yaml.safe_load((run / "config.yml").read_text()) if (run / "config.yml").exists() else {}
        except yaml.YAMLError as e:
            raise UserError(f"{run / 'config.yml'}: not valid YAML ({str(e).splitlines()[0]})") from None
        if not isinstance(config, dict):
            raise UserError(f"{run / 'config.yml'}: not a mapping of hyperparameters")
        self.env_kwargs = dict(config.get("env_kwargs") or {})
        self.mode = self.env_kwargs.get("action_mode", "w3")
        self.frame_stack = config_frame_stack(config, run / "config.yml")

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        if self.obs_rms is None:
            return obs
        return np.clip(
            (obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon), -self.clip_obs, self.clip_obs
        ).astype(np.float32)

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        observation = np.asarray(observation, dtype=np.float32)
        if self.frame_stack > 1 and observation.ndim == 1:  # one observation: SB3's predict gives one action
            action, state = self.predict(observation[None], state, episode_start, deterministic)
            return action[0], state
        obs = self.normalize(observation)
        if self.frame_stack > 1:
            width = obs.shape[1]
            if state is None:
                state = np.zeros((obs.shape[0], self.frame_stack * width), dtype=np.float32)
            else:
                state = np.roll(state, -width, axis=1)
            if episode_start is not None:
                state[np.asarray(episode_start, dtype=bool).reshape(-1)] = 0.0
            state[:, -width:] = obs
            obs = state
        action, _ = self.model.predict(obs, deterministic=deterministic)
        return action, state


def ppo_controller(run, name: str | None = None, best: bool = False) -> Controller:
    """A ``pour train`` run folder as a Controller, run as it was trained to act and observe (RUN_KWARGS):
    a w3 run acts directly; a pid_gains run picks the PID's gains per scenario (``GainScheduledPID``)."""
    from baselines.policy import GainScheduledPID

    run = pathlib.Path(run)
    policy = NormalizedPolicy(run, best=best)
    kwargs = {k: v for k, v in policy.env_kwargs.items() if k in RUN_KWARGS}
    how = ", ".join(f"{k} {v!r}" for k, v in sorted(kwargs.items()))
    if policy.mode == "w3":
        return Controller(name or run.name, lambda: NormalizedPolicy(run, best=best), kwargs, f"PPO setting w3 ({how})")
    layout = policy.env_kwargs.get("observation") or "scenario"
    return Controller(
        name or run.name,
        lambda: GainScheduledPID(NormalizedPolicy(run, best=best), layout=layout),
        {k: v for k, v in kwargs.items() if k != "observation"},
        f"PID with gains chosen per scenario by PPO (observing {layout!r})",
        observations.privileged(layout),
    )

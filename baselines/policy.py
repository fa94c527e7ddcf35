"""The paper's controller as a policy: the PID (9) on top of the env's inner law (8).

Pour-v0 (``action_mode="w3"``) always runs the inverse-dynamics law (8); its action is
the auxiliary input w3. :class:`IDPIDPolicy` supplies w3 as the paper's PID, sampled
like the env's pid_gains rollouts (``pour_env.task``; docs/MODEL.md, item 9):

    w3_k = w3_op + f1 e_k + f2 de_k + f3 z_k,   e = q_dt - q_t,  de = -dq_t,   (f1 P, f2 D, f3 I)
    z_{k+1} = z_k + T e_k                        (after computing w3_k),

w3 clipped to ``W3_RANGE`` and mapped to the normalised action with
``PourEnv.w3_to_action``. It reads only the measured observation (obs 5 = dq_t,
obs 6 = e_t; decoded with ``pour_env.env.decode_observation``), so its reference
q_dt is the env's, the tank angle that pours the target mass (e_t carries it).

It is an SB3 ``PolicyPredictor``: ``predict(obs, state, episode_start, deterministic)``
on one observation or a batch (rows are envs), so
``stable_baselines3.common.evaluation.evaluate_policy`` scores it like a trained agent.
The integrator z is per env; ``episode_start`` (as SB3 passes it) resets it, and so does
:meth:`reset`. The returned ``state`` is the integrator after the step (an array, one
entry per env); passing it back as ``state`` makes the policy stateless (otherwise it
keeps z itself).

**Operating point.** The env's PID mode uses w3_op = -eta_c0 of the controller's
nominal model at the scenario's initial level h_s0. The measured observation does not
carry h_s0, so the policy uses the paper's eta_c0 (h_s0 = 0.14 m) unless given
``w3_op`` (or built with :meth:`IDPIDPolicy.for_scenario`): on randomised initial
levels it then differs from ``action_mode="pid_gains"`` by that offset, which the
integrator removes in steady state.

This module imports no torch (SB3 is not needed to use the policy).
"""

from __future__ import annotations

import json
import math
import pathlib

import numpy as np

from pour_env.control import PAPER_GAINS, W3_RANGE
from pour_env.env import PourEnv
from pour_env.observations import LAYOUTS, W3_LAYOUTS, decode_observation
from pour_env.params import PAPER

GAIN_LABELS = ("f1 (P)", "f2 (D) [s]", "f3 (I) [1/s]")
"""How the gains (f1, f2, f3) of the PID (9) are shown to a user: proportional, derivative and integral
gain, with their units (w3 and e in rad)."""


def describe_gains(gains, digits: int = 4) -> str:
    """The gains as a control engineer reads them: ``"f1 (P) 1.8566, f2 (D) 2.4191 s, f3 (I) 0.5634 1/s"``."""
    f1, f2, f3 = (round(float(g), digits) for g in gains)
    return f"f1 (P) {f1}, f2 (D) {f2} s, f3 (I) {f3} 1/s"


class IDPIDPolicy:
    """The paper's PID (9) with ``gains`` (f1 (P) [-], f2 (D) [s], f3 (I) [1/s]) as a Pour-v0 w3-mode policy."""

    def __init__(
        self, gains=PAPER_GAINS, step_time: float = 0.01, observation: str = "measured", w3_op: float | None = None
    ):
        g = np.asarray(gains, dtype=np.float64).reshape(-1)
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise ValueError(f"gains = {gains!r}: must be three finite numbers ({', '.join(GAIN_LABELS)})")
        if observation not in W3_LAYOUTS:
            raise ValueError(f"observation = {observation!r}: must be one of {list(W3_LAYOUTS)}")
        if not (isinstance(step_time, (int, float)) and math.isfinite(step_time) and step_time > 0):
            raise ValueError(f"step_time = {step_time!r}: must be a finite number > 0 [s]")
        self.gains = g
        self.step_time = float(step_time)
        self.observation = observation
        self.w3_op = -PAPER.eta_c0 if w3_op is None else float(w3_op)
        self._n_obs = len(LAYOUTS[observation])
        self._z: np.ndarray | None = None

    @classmethod
    def for_scenario(
        cls, scenario, gains=PAPER_GAINS, step_time: float = 0.01, observation: str = "measured"
    ) -> IDPIDPolicy:
        """The policy with the env's operating point for ``scenario`` (w3_op = -eta_c0 of its nominal model)."""
        return cls(gains, step_time, observation, w3_op=-scenario.nominal.eta_c0)

    @classmethod
    def for_env(cls, env, gains=PAPER_GAINS, w3_op: float | None = None) -> IDPIDPolicy:
        """The policy matching a Pour-v0 env's agent step (control_period * frame_skip) and observation."""
        e = env.unwrapped
        if getattr(e, "action_mode", "w3") != "w3":
            raise ValueError("IDPIDPolicy drives action_mode='w3' envs")
        return cls(gains, e.step_time, e.observation_mode, w3_op)

    @classmethod
    def from_file(cls, path, **kwargs) -> IDPIDPolicy:
        """The policy with the gains saved by ``pour tune`` (its ``--json``, or the ``--gains-out`` text file)."""
        return cls(load_gains(path), **kwargs)

    def reset(self) -> None:
        """Forget the integrators (the next call starts every env at z = 0)."""
        self._z = None

    def w3(self, observation, z) -> tuple[np.ndarray, np.ndarray]:
        """w3 [rad] (clipped to W3_RANGE) and e [rad] for a batch of observations and integrators."""
        d = decode_observation(observation, self.observation)
        e, dqt = d["e_t"], d["dq_t"]
        f1, f2, f3 = self.gains
        w3 = self.w3_op + f1 * e - f2 * dqt + f3 * z
        return np.clip(w3, *W3_RANGE), e

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """Actions for one observation (shape (n_obs,) -> action (1,)) or a batch ((n, n_obs) -> (n, 1)).

        Returns (action, state); state is the integrator z after the step, shape (n,).
        """
        obs = np.asarray(observation, dtype=np.float64)
        single = obs.ndim == 1
        if obs.ndim not in (1, 2) or obs.shape[-1] != self._n_obs:
            raise ValueError(f"observation has shape {obs.shape}; expected ({self._n_obs},) or (n, {self._n_obs})")
        obs = obs.reshape(-1, self._n_obs)
        n = len(obs)
        if state is not None:
            z = np.array(state, dtype=np.float64).reshape(-1)
            if z.shape != (n,):
                raise ValueError(f"state has {z.size} entries for {n} observations")
        elif self._z is not None and len(self._z) == n:
            z = self._z.copy()
        else:
            z = np.zeros(n)
        if episode_start is not None:
            z[np.asarray(episode_start, dtype=bool).reshape(-1)] = 0.0
        w3, e = self.w3(obs, z)
        self._z = z + self.step_time * e
        action = np.clip(PourEnv.w3_to_action(w3), -1.0, 1.0).astype(np.float32)[:, None]
        return (action[0] if single else action), self._z.copy()

    def __call__(self, observation):
        """``predict(observation)[0]``: the action alone (keeps the integrator)."""
        return self.predict(observation)[0]

    def __repr__(self) -> str:
        return f"IDPIDPolicy(gains={self.gains.tolist()}, step_time={self.step_time}, w3_op={self.w3_op:.6g})"


def load_gains(path) -> np.ndarray:
    """Gains (f1 (P), f2 (D), f3 (I)) from a ``pour tune`` JSON (its ``gains``) or a text file of three numbers."""
    p = pathlib.Path(path)
    text = p.read_text()
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        data = None
    if isinstance(data, dict):
        if "gains" not in data:
            raise ValueError(f"{p}: JSON without a 'gains' entry")
        g = data["gains"]
    elif isinstance(data, list):
        g = data
    else:
        g = text.split()
    try:
        g = np.asarray([float(v) for v in g], dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{p}: gains must be three numbers, got {g!r}") from None
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise ValueError(f"{p}: gains must be three finite numbers, got {g.tolist()}")
    return g


class GainScheduledPID:
    """The PID (9) with gains picked per scenario by a pid_gains-mode policy (e.g. a trained PPO).

    ``begin(venv)`` (called by pour_env.evaluation once the scenarios are drawn) shows the
    gain policy each env's scenario as ``action_mode="pid_gains"`` observes it, maps its
    actions to gains, and from then on acts like an :class:`IDPIDPolicy` per env with the
    env's operating point. The episode is then the one pid_gains mode would simulate.
    """

    def __init__(self, gain_policy, step_time: float = 0.01, layout: str = "scenario"):
        self.gain_policy = gain_policy
        self.step_time = step_time
        self.layout = layout
        """The pid_gains observation layout the gain policy reads ("scenario" or "scenario_privileged")."""
        self.gains: np.ndarray | None = None
        self._pids: list[IDPIDPolicy] = []

    def begin(self, venv) -> None:
        actions, _ = self.gain_policy.predict(venv.scenario_observations(self.layout), deterministic=True)
        self.gains = PourEnv.action_to_gains(np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0))
        self.step_time = venv.config.step_time
        self._pids = [IDPIDPolicy.for_scenario(s, g, self.step_time) for s, g in zip(venv.scenarios, self.gains)]

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        obs = np.asarray(observation)
        if len(self._pids) != len(obs):
            raise RuntimeError("GainScheduledPID.begin(venv) must see the scenarios before predict()")
        starts = np.zeros(len(obs), bool) if episode_start is None else np.asarray(episode_start, bool)
        out = [
            pid.predict(o[None], episode_start=starts[i : i + 1])[0][0]
            for i, (pid, o) in enumerate(zip(self._pids, obs))
        ]
        return np.array(out, dtype=np.float32), state

"""The algorithms of ``pour train --algo`` and rl-zoo3's config conventions for them, read without running code.

Each algorithm has its rl-zoo3 name (its config file is ``agents/hyperparams/<zoo name>.yml``, as zoo's
``--algo`` finds it), its policy, and the hyperparameters a config may set, each with what it must be.
zoo evaluates two of its keys as Python when they are strings (``normalize: "dict(norm_obs=True, ...)"``,
``policy_kwargs: "dict(net_arch=[64, 64], activation_fn=nn.ReLU)"``); here they are parsed instead
(:func:`literal`): literals, ``dict(...)`` and torch.nn's activation classes, anything else a one-line error.
This module imports SB3 and torch only when a model is built.
"""

from __future__ import annotations

import ast
import math
from dataclasses import dataclass
from importlib.resources import files

from agents.residual import BASES as RESIDUAL_BASES
from pour_env.cli import UserError

HYPERPARAMS_DIR = files("agents") / "hyperparams"
"""The shipped configs (package data: found in an installed wheel as in the source tree)."""
ACTIVATIONS = ("ReLU", "Tanh", "ELU", "LeakyReLU", "SiLU", "GELU", "Sigmoid")
"""The torch.nn activation classes a policy_kwargs string may name (as nn.X, th.nn.X or torch.nn.X)."""
NORMALIZE_KEYS = ("norm_obs", "norm_reward", "clip_obs", "clip_reward", "epsilon")
"""VecNormalize's arguments a ``normalize`` mapping may set (its gamma is the config's, as zoo does)."""


class HyperparameterError(UserError, TypeError):
    """A config with an unknown key or a value outside its range: a TypeError, as an unknown keyword argument
    is, that the CLI prints as one line (a UserError)."""


def integer(lo, hi=None):
    """A check: an integer (not a bool) in [lo, hi] (no upper bound if hi is None)."""
    return lambda v: not isinstance(v, bool) and isinstance(v, int) and lo <= v and (hi is None or v <= hi)


def _number(lo, hi=math.inf, open_low=False):
    def ok(v):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            return False
        return (lo < v if open_low else lo <= v) and v <= hi

    return ok


def _prefixed(prefix: str, also=()):
    """A number > 0, or ``prefix`` followed by one (zoo's "lin_3e-4", SAC's "auto_0.1"), or one of ``also``."""

    def ok(v):
        if v in also:
            return True
        if isinstance(v, str) and v.startswith(prefix):
            try:
                v = float(v[len(prefix) :])
            except ValueError:
                return False
        return _number(0.0, open_low=True)(v)

    return ok


def _train_freq(v) -> bool:
    """SB3's train_freq: an integer >= 1 (steps) or [n, "step" | "episode"]."""
    if isinstance(v, list) and len(v) == 2:
        return integer(1)(v[0]) and v[1] in ("step", "episode")
    return integer(1)(v)


_flag = lambda v: isinstance(v, bool)
_optional_positive = lambda v: v is None or _number(0.0, open_low=True)(v)
_mapping_or_text = ("a mapping, or zoo's string form (see agents/algos.py)", lambda v: isinstance(v, (dict, str)))
SCHEDULE = ("a number > 0 or 'lin_<number > 0>'", _prefixed("lin_"))
COMMON_KEYS = {
    "learning_rate": SCHEDULE,
    "gamma": ("a number in [0, 1]", _number(0.0, 1.0)),
    "use_sde": ("true or false", _flag),
    "sde_sample_freq": ("an integer >= -1", integer(-1)),
    "policy_kwargs": _mapping_or_text,
}
PPO_KEYS = {  # SB3 PPO's arguments that a config may set: what each must be
    **COMMON_KEYS,
    "n_steps": ("an integer >= 1", integer(1)),
    "batch_size": ("an integer >= 2", integer(2)),
    "n_epochs": ("an integer >= 1", integer(1)),
    "gae_lambda": ("a number in [0, 1]", _number(0.0, 1.0)),
    "clip_range": SCHEDULE,
    "clip_range_vf": ("null or a number > 0", _optional_positive),
    "normalize_advantage": ("true or false", _flag),
    "ent_coef": ("a number >= 0", _number(0.0)),
    "vf_coef": ("a number >= 0", _number(0.0)),
    "max_grad_norm": ("a number > 0", _number(0.0, open_low=True)),
    "target_kl": ("null or a number > 0", _optional_positive),
}
OFF_POLICY_KEYS = {  # SB3's off-policy arguments shared by SAC and TD3, and zoo's action-noise keys
    **COMMON_KEYS,
    "buffer_size": ("an integer >= 1", integer(1)),
    "learning_starts": ("an integer >= 0", integer(0)),
    "batch_size": ("an integer >= 1", integer(1)),
    "tau": ("a number in [0, 1]", _number(0.0, 1.0)),
    "train_freq": ("an integer >= 1 or [n, 'step' | 'episode']", _train_freq),
    "gradient_steps": ("an integer >= -1, not 0", lambda v: integer(-1)(v) and v != 0),
    "noise_type": ("'normal' or 'ornstein-uhlenbeck'", lambda v: v in ("normal", "ornstein-uhlenbeck")),
    "noise_std": ("a number >= 0", _number(0.0)),
}
SAC_KEYS = {
    **OFF_POLICY_KEYS,
    "ent_coef": ("a number > 0, 'auto' or 'auto_<number > 0>'", _prefixed("auto_", also=("auto",))),
    "target_update_interval": ("an integer >= 1", integer(1)),
    "target_entropy": ("'auto' or a number", lambda v: v == "auto" or _number(-math.inf)(v)),
    "use_sde_at_warmup": ("true or false", _flag),
}
TD3_KEYS = {
    **OFF_POLICY_KEYS,
    "policy_delay": ("an integer >= 1", integer(1)),
    "target_policy_noise": ("a number >= 0", _number(0.0)),
    "target_noise_clip": ("a number >= 0", _number(0.0)),
}
ZOO_KEYS = {  # rl-zoo3's keys (frame_stack: agents.runs.config_frame_stack; policy: the algorithm's, Algo.policy)
    "n_envs": ("an integer in [1, 4096]", integer(1, 4096)),
    "n_timesteps": ("a number >= 1", _number(1.0)),
    "normalize": ("true, false, a mapping or zoo's string form", lambda v: isinstance(v, (bool, dict, str))),
    "frame_stack": ("an integer in [1, 64]", integer(1, 64)),
    "env_kwargs": ("a mapping of env arguments", lambda v: isinstance(v, dict)),
}
POUR_KEYS = {  # pour train's own keys, which rl-zoo3 does not know
    "residual": (f"one of {list(RESIDUAL_BASES)} (agents/residual.py)", lambda v: v in RESIDUAL_BASES),
}


@dataclass(frozen=True)
class Algo:
    """One algorithm of ``pour train --algo``."""

    name: str
    zoo: str  # rl-zoo3's name, and the config file's stem
    module: str
    cls: str
    policy: str
    keys: dict

    @property
    def on_policy(self) -> bool:
        return "n_steps" in self.keys

    @property
    def config(self):
        """The shipped config file."""
        return HYPERPARAMS_DIR / f"{self.zoo}.yml"

    def model_class(self):
        import importlib

        return getattr(importlib.import_module(self.module), self.cls)

    def policy_class(self):
        """The policy class that a saved model's ``policy_class`` entry stands for."""
        return self.model_class().policy_aliases[self.policy]


ALGOS = {
    a.name: a
    for a in (
        Algo("ppo", "ppo", "stable_baselines3", "PPO", "MlpPolicy", PPO_KEYS),
        Algo("sac", "sac", "stable_baselines3", "SAC", "MlpPolicy", SAC_KEYS),
        Algo("td3", "td3", "stable_baselines3", "TD3", "MlpPolicy", TD3_KEYS),
        Algo("recurrent_ppo", "ppo_lstm", "sb3_contrib", "RecurrentPPO", "MlpLstmPolicy", PPO_KEYS),
    )
}
"""``pour train --algo`` names -> algorithms (zoo calls RecurrentPPO "ppo_lstm")."""


def get_algo(name: str) -> Algo:
    if name not in ALGOS:
        raise UserError(f"--algo {name!r}: must be one of {list(ALGOS)}")
    return ALGOS[name]


def check_hyperparams(hp: dict, where, algo: str = "ppo") -> dict:
    """``hp`` if every key is known for ``algo`` and every value allowed; else HyperparameterError naming each bad
    key, its value and what it must be (one line). zoo's string forms are parsed here too."""
    a = get_algo(algo)
    rules = {**a.keys, **ZOO_KEYS, **POUR_KEYS, "policy": (repr(a.policy), lambda v: v == a.policy)}
    unknown = sorted(set(hp) - set(rules))
    if unknown:
        raise HyperparameterError(f"{where}: unknown hyperparameter(s) {unknown} for {algo}; allowed: {sorted(rules)}")
    bad = [f"{k} = {v!r} must be {rules[k][0]}" for k, v in hp.items() if not rules[k][1](v)]
    if bad:
        raise HyperparameterError(f"{where}: " + "; ".join(bad))
    if a.name == "recurrent_ppo" and hp.get("frame_stack", 1) > 1:
        raise HyperparameterError(f"{where}: frame_stack with recurrent_ppo: the LSTM is the agent's memory")
    if "residual" in hp:
        check_residual_task(hp.get("env_kwargs", {}), where)
    normalize_kwargs(hp, where)
    policy_kwargs(hp, where)
    return hp


def check_residual_task(env_kwargs: dict, where) -> None:
    """A residual agent's task: the outpouring (the LQG pours, it never turns the tank back) in w3 mode (it corrects
    the LQG's w3); HyperparameterError otherwise."""
    mode, task = env_kwargs.get("action_mode", "w3"), env_kwargs.get("task", "pour")
    if mode != "w3" or task != "pour":
        raise HyperparameterError(
            f"{where}: residual with action_mode {mode!r}, task {task!r}: a residual agent sets the LQG's w3 on the "
            "outpouring task (action_mode 'w3', task 'pour')"
        )


# zoo's string forms --------------------------------------------------------------------------------------


def literal(text: str, where: str):
    """The value of zoo's Python-string form ``text`` without evaluating it: numbers, strings, True/False/None,
    lists, tuples, dicts, ``dict(key=value, ...)``, and torch.nn activations (``nn.ReLU``: the class's name as a
    string, see :func:`policy_kwargs`); HyperparameterError naming ``where`` for anything else."""
    try:
        tree = ast.parse(text.strip(), mode="eval").body
    except SyntaxError:
        raise HyperparameterError(f"{where} = {text!r}: not a Python expression") from None

    def value(node):
        if isinstance(node, ast.Constant):
            return node.value
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub) and isinstance(node.operand, ast.Constant):
            return -node.operand.value
        if isinstance(node, (ast.List, ast.Tuple)):
            return [value(e) for e in node.elts]
        if isinstance(node, ast.Dict) and None not in node.keys:
            return {value(k): value(v) for k, v in zip(node.keys, node.values, strict=True)}
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict" and not node.args:
            return {k.arg: value(k.value) for k in node.keywords if k.arg is not None}
        name = ast.unparse(node)
        for prefix in ("nn.", "th.nn.", "torch.nn."):
            if name.startswith(prefix) and name[len(prefix) :] in ACTIVATIONS:
                return name[len(prefix) :]
        raise HyperparameterError(
            f"{where} = {text!r}: {name!r} is not read (only literals, dict(...) and torch.nn activations "
            f"{list(ACTIVATIONS)}: configs are never evaluated)"
        )

    return value(tree)


def normalize_kwargs(hp: dict, where) -> dict | None:
    """VecNormalize's arguments for a config's ``normalize`` (true, false, a mapping, or zoo's string of one),
    its gamma the config's (zoo's convention; 0.99 if unset); None if it normalises nothing."""
    v = hp.get("normalize", False)
    if isinstance(v, str):
        v = literal(v, f"{where}: normalize")
    if v is False:
        return None
    out = {} if v is True else v
    if not isinstance(out, dict) or set(out) - set(NORMALIZE_KEYS):
        raise HyperparameterError(f"{where}: normalize = {v!r} must be true, false or a mapping of {NORMALIZE_KEYS}")
    return {**out, "gamma": hp.get("gamma", 0.99)}


def policy_kwargs(hp: dict, where) -> dict:
    """A config's ``policy_kwargs`` (a mapping, or zoo's string of one) as the model takes them: activation names
    as torch.nn classes."""
    v = hp.get("policy_kwargs", {})
    if isinstance(v, str):
        v = literal(v, f"{where}: policy_kwargs")
    if not isinstance(v, dict):
        raise HyperparameterError(f"{where}: policy_kwargs = {v!r} must be a mapping")
    if "activation_fn" not in v:
        return v
    if v["activation_fn"] not in ACTIVATIONS:
        raise HyperparameterError(
            f"{where}: policy_kwargs activation_fn = {v['activation_fn']!r}: one of {ACTIVATIONS}"
        )
    import torch

    return {**v, "activation_fn": getattr(torch.nn, v["activation_fn"])}


def model_kwargs(hp: dict, algo: str, n_actions: int, where) -> dict:
    """The model's keyword arguments from a checked config: zoo's "lin_<x>" as linear schedules to 0, SAC's
    target_entropy and ent_coef as given, train_freq as a tuple, noise_type/noise_std as an action noise,
    policy_kwargs parsed."""
    import numpy as np

    a = get_algo(algo)
    out = {k: v for k, v in hp.items() if k in a.keys and k not in ("noise_type", "noise_std", "policy_kwargs")}
    for key in ("learning_rate", "clip_range"):
        v = out.get(key)
        if isinstance(v, str):
            start = float(v[4:])
            out[key] = lambda progress_remaining, start=start: progress_remaining * start
    if isinstance(out.get("train_freq"), list):
        out["train_freq"] = tuple(out["train_freq"])
    if "noise_type" in hp:
        from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

        noise = NormalActionNoise if hp["noise_type"] == "normal" else OrnsteinUhlenbeckActionNoise
        std = hp.get("noise_std", 0.1)
        out["action_noise"] = noise(np.zeros(n_actions), std * np.ones(n_actions))
    out["policy_kwargs"] = policy_kwargs(hp, where)
    return out

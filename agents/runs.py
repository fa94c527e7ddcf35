"""Trained runs as controllers: the loader of a ``pour train`` run folder (any algorithm of agents/algos.py) and
the controller factory.

``pour evaluate`` and ``pour compare`` both load runs through :func:`ppo_controller`, so a run acts and
observes in the comparison as it was trained to (``RUN_KWARGS``). This module imports no job (benchmarks/),
and SB3 and pyyaml (the ``agents`` extra) only when a run is loaded.

A run folder may come from anyone, so loading one runs none of its code:

* the normalisation statistics are ``vecnormalize.npz`` (numpy arrays, read with ``allow_pickle=False``);
* ``model.zip`` is read with SB3's own loader, every pickled entry of its ``data`` replaced through
  ``custom_objects`` by an object built here (the spaces from the run's config, the policy class, the
  schedules), after each of its torch files has loaded with ``weights_only=True`` (tensors only; SB3 2.6
  and 2.7 themselves load them with ``weights_only=False``);
* the old format, ``vecnormalize.pkl`` and model entries this loader does not know, is Python pickle, which
  runs arbitrary code when loaded: it is read only with ``trust_pickle`` (``--trust-pickle``), or from the
  package's own ``agents/pretrained`` folders (package data, as trusted as the code beside it).
  ``pour convert-run RUN`` rewrites a trusted old-format folder in the safe format.
"""

from __future__ import annotations

import json
import math
import pathlib
import zipfile
from importlib.resources import files

import numpy as np

from agents import residual
from pour_env import evaluation, observations
from pour_env.cli import UserError
from pour_env.evaluation import Controller

RUN_KWARGS = evaluation.CONTROLLER_KWARGS
"""A trained agent's env arguments kept when it is scored (how it acts and what it sees); its training
reward weights are not kept, so every controller's return is on the env's default reward."""
STATS = "vecnormalize.npz"
"""The normalisation statistics of a run (checkpoints: ``ppo_vecnormalize_N_steps.npz``)."""
PICKLE_RISK = "a Python pickle, which can run arbitrary code when loaded"
STATS_KEYS = ("obs_mean", "obs_var", "obs_count", "ret_mean", "ret_var", "ret_count",
              "clip_obs", "clip_reward", "gamma", "epsilon", "norm_obs", "norm_reward")  # fmt: skip
"""The arrays of a statistics file: VecNormalize's running means, variances and counts (observations,
returns), and its settings."""
SAFE_ENTRIES = ("policy_class", "observation_space", "action_space", "learning_rate", "lr_schedule", "clip_range",
                "clip_range_vf", "_last_obs", "_last_episode_starts", "_last_original_obs", "ep_info_buffer",
                "ep_success_buffer", "rollout_buffer_class", "replay_buffer_class", "train_freq", "action_noise",
                "policy_kwargs")  # fmt: skip
"""The pickled entries of a model.zip that :func:`load_model` replaces (none of them is unpickled)."""


def shipped(run: str | pathlib.Path) -> bool:
    """Whether ``run`` is one of the package's own ``agents/pretrained`` folders (trusted package data)."""
    root = pathlib.Path(str(files("agents") / "pretrained")).resolve()
    return pathlib.Path(run).resolve().parent == root


def config_frame_stack(hp: dict, where) -> int:
    """rl-zoo3's frame_stack of the hyperparameters ``hp`` read from ``where`` (1: no stacking)."""
    n = hp.get("frame_stack", 1)
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 64:
        raise UserError(f"{where}: frame_stack = {n!r} must be an integer in [1, 64]")
    return n


def read_yaml(path: pathlib.Path, what: str = "a mapping of hyperparameters") -> dict:
    """A YAML mapping from ``path``; UserError naming the file if it is missing, binary, invalid or no mapping."""
    import yaml

    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise UserError(f"{path} does not exist") from None
    except UnicodeDecodeError:
        raise UserError(f"{path}: not valid YAML (not UTF-8 text)") from None
    except yaml.YAMLError as e:
        raise UserError(f"{path}: not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise UserError(f"{path}: not {what}")
    return data


def env_config(env_kwargs, mode: str, where):
    """The PourConfig a run acts and observes in (its RUN_KWARGS, in ``mode``); UserError naming ``where``."""
    from pour_env.config import PourConfig

    if not isinstance(env_kwargs, dict):
        raise UserError(f"{where}: env_kwargs = {env_kwargs!r} must be a mapping of env arguments")
    try:
        return PourConfig(action_mode=mode, **{k: v for k, v in env_kwargs.items() if k in RUN_KWARGS})
    except (TypeError, ValueError) as e:
        raise UserError(f"{where}: env_kwargs: {e}") from None


def stacked(space, n: int):
    """``space`` (a Box) as VecFrameStack stacks ``n`` of it along its last axis."""
    from gymnasium import spaces

    if n == 1:
        return space
    return spaces.Box(np.repeat(space.low, n, axis=-1), np.repeat(space.high, n, axis=-1), dtype=space.dtype)


# Normalisation statistics ------------------------------------------------------------------------------


def write_npz(path: pathlib.Path, arrays: dict) -> pathlib.Path:
    """``arrays`` as the npz file ``path``, written atomically."""
    from pour_env.files import atomic_write

    def write(tmp):
        with open(tmp, "wb") as f:  # a file object: np.savez would add .npz to a name
            np.savez(f, **{k: np.asarray(v) for k, v in arrays.items()})

    return atomic_write(path, write)


def save_stats(venv, path: pathlib.Path) -> pathlib.Path:
    """VecNormalize ``venv``'s statistics and settings (STATS_KEYS) as the npz file ``path``."""
    return write_npz(path, {
        "obs_mean": venv.obs_rms.mean, "obs_var": venv.obs_rms.var, "obs_count": venv.obs_rms.count,
        "ret_mean": venv.ret_rms.mean, "ret_var": venv.ret_rms.var, "ret_count": venv.ret_rms.count,
        "clip_obs": venv.clip_obs, "clip_reward": venv.clip_reward, "gamma": venv.gamma, "epsilon": venv.epsilon,
        "norm_obs": venv.norm_obs, "norm_reward": venv.norm_reward,
    })  # fmt: skip


def stats_file(folder: pathlib.Path, stem: str = "vecnormalize") -> pathlib.Path | None:
    """``STEM.npz`` in ``folder``, else the old format's ``STEM.pkl``, else None."""
    for suffix in (".npz", ".pkl"):
        if (folder / f"{stem}{suffix}").exists():
            return folder / f"{stem}{suffix}"
    return None


def read_stats(path: pathlib.Path, obs_dim: int, trust_pickle: bool = False) -> dict:
    """The statistics in ``path`` as a dict of STATS_KEYS, checked against an observation of ``obs_dim`` values.

    npz: read without pickle. The old format (a pickled VecNormalize) only with ``trust_pickle``."""
    if path.suffix == ".pkl":
        if not trust_pickle:
            raise UserError(
                f"{path}: {PICKLE_RISK}; convert a folder you trust with `pour convert-run {path.parent}` "
                "(or pass --trust-pickle)"
            )
        stats = _unpickle_stats(path)
    else:
        try:
            with np.load(path, allow_pickle=False) as f:
                stats = {k: f[k] for k in STATS_KEYS}
        except KeyError as e:
            raise UserError(f"{path}: cannot load (no array {e} in it: not a pour train statistics file)") from None
        except Exception as e:  # truncated, not a zip, object arrays
            raise UserError(f"{path}: cannot load ({type(e).__name__}: {e})") from None
    for k in ("obs_mean", "obs_var"):
        a = stats[k]
        if a.shape != (obs_dim,) or not np.all(np.isfinite(a)) or (k == "obs_var" and np.any(a < 0)):
            raise UserError(
                f"{path}: {k} has shape {a.shape} (finite{', >= 0' if k == 'obs_var' else ''}); the run's "
                f"observation has {obs_dim} values (statistics of another agent?)"
            )
    for k in ("obs_count", "ret_count", "clip_obs", "clip_reward", "gamma", "epsilon"):
        v = stats[k]
        if v.shape != () or not math.isfinite(float(v)) or float(v) < 0:
            raise UserError(f"{path}: {k} = {v!r} must be a finite number >= 0")
    return stats


def _unpickle_stats(path: pathlib.Path) -> dict:
    import pickle

    from stable_baselines3.common.vec_env import VecNormalize

    try:
        with open(path, "rb") as f:
            v = pickle.load(f)
    except Exception as e:
        raise UserError(f"{path}: cannot load ({type(e).__name__}: {e})") from None
    if not isinstance(v, VecNormalize):
        raise UserError(f"{path}: cannot load (a pickled {type(v).__name__}, not VecNormalize statistics)")
    rms = v.obs_rms
    return {
        "obs_mean": np.asarray(rms.mean), "obs_var": np.asarray(rms.var), "obs_count": np.asarray(rms.count),
        "ret_mean": np.asarray(v.ret_rms.mean), "ret_var": np.asarray(v.ret_rms.var),
        "ret_count": np.asarray(v.ret_rms.count), "clip_obs": np.asarray(v.clip_obs),
        "clip_reward": np.asarray(v.clip_reward), "gamma": np.asarray(v.gamma), "epsilon": np.asarray(v.epsilon),
        "norm_obs": np.asarray(v.norm_obs), "norm_reward": np.asarray(v.norm_reward),
    }  # fmt: skip


def normalized(venv, stats: dict, training: bool):
    """``venv`` wrapped in a VecNormalize with ``stats`` (updated and normalising rewards if ``training``)."""
    from stable_baselines3.common.vec_env import VecNormalize

    v = VecNormalize(
        venv, training=training, norm_obs=bool(stats["norm_obs"]), norm_reward=training and bool(stats["norm_reward"]),
        clip_obs=float(stats["clip_obs"]), clip_reward=float(stats["clip_reward"]), gamma=float(stats["gamma"]),
        epsilon=float(stats["epsilon"]),
    )  # fmt: skip
    v.obs_rms.mean, v.obs_rms.var, v.obs_rms.count = (
        stats["obs_mean"].copy(),
        stats["obs_var"].copy(),
        float(stats["obs_count"]),
    )
    v.ret_rms.mean, v.ret_rms.var, v.ret_rms.count = (
        stats["ret_mean"].copy(),
        stats["ret_var"].copy(),
        float(stats["ret_count"]),
    )
    return v


# The model ---------------------------------------------------------------------------------------------


def load_model(path: pathlib.Path, observation_space, action_space, env=None, schedules: dict | None = None,
               trust_pickle: bool = False, algo: str = "ppo", policy_kwargs: dict | None = None):  # fmt: skip
    """A model.zip of ``algo`` loaded without unpickling anything (module docstring), for the given spaces
    (checked against the file's) and ``env``; ``schedules`` (learning_rate, clip_range) replace the saved ones,
    ``policy_kwargs`` (the run config's, agents.algos.policy_kwargs) a pickled one. Its weights must be finite."""
    import torch

    from agents.algos import get_algo

    a = get_algo(algo)

    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
            if not isinstance(data, dict):
                raise ValueError("its data entry is not a JSON object")
            for name in z.namelist():  # tensors only: SB3 2.6 and 2.7 load them with weights_only=False
                if name.endswith(".pth"):
                    with z.open(name) as f:
                        torch.load(f, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise UserError(f"{path}: no such file") from None
    except Exception as e:  # not a zip, truncated, no data entry, not JSON, a pickle in a .pth
        raise UserError(f"{path}: cannot load ({type(e).__name__}: {' '.join(str(e).split())[:300]})") from None
    for key, space in (("observation_space", observation_space), ("action_space", action_space)):
        saved = data.get(key)
        shape = saved.get("_shape") if isinstance(saved, dict) else None
        if shape is not None and tuple(shape) != space.shape:
            raise UserError(
                f"{path}: the model's {key} has shape {tuple(shape)}, the run's config gives {space.shape} "
                "(config.yml's env_kwargs or frame_stack do not match the model)"
            )
    safe = {
        "policy_class": a.policy_class(), "observation_space": observation_space, "action_space": action_space,
        "learning_rate": 0.0, "lr_schedule": None, "clip_range": 0.2, "clip_range_vf": None, "_last_obs": None,
        "_last_episode_starts": None, "_last_original_obs": None, "ep_info_buffer": None, "ep_success_buffer": None,
        "rollout_buffer_class": None, "replay_buffer_class": None, "train_freq": 1, "action_noise": None,
        **({} if policy_kwargs is None else {"policy_kwargs": _saved_policy_kwargs(a, policy_kwargs, data)}),
    }  # fmt: skip
    pickled = {k for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v}
    unknown = sorted(pickled - set(safe))
    if unknown and not trust_pickle:
        raise UserError(f"{path}: the entries {unknown} are {PICKLE_RISK}; pass --trust-pickle for a file you trust")
    custom = {k: v for k, v in safe.items() if k in pickled or k in ("observation_space", "action_space")}
    custom.update(schedules or {})
    try:
        model = a.model_class().load(str(path), env=env, device="cpu", custom_objects=custom)
    except Exception as e:  # another architecture, a truncated weight file, a pickle in a .pth
        raise UserError(f"{path}: cannot load ({type(e).__name__}: {' '.join(str(e).split())[:300]})") from None
    if not all(bool(p.isfinite().all()) for p in model.policy.parameters()):
        raise UserError(f"{path}: the policy's weights are not all finite (NaN or inf): cannot act")
    return model


def _saved_policy_kwargs(algo, policy_kwargs: dict, data: dict) -> dict:
    """The policy_kwargs a model of ``algo`` saved, from its config's: SAC adds its use_sde flag to them (SB3's
    off-policy algorithms with gSDE support do), read from the file's JSON."""
    return {**policy_kwargs, "use_sde": bool(data.get("use_sde"))} if algo.name == "sac" else policy_kwargs


# The controller ----------------------------------------------------------------------------------------


class NormalizedPolicy:
    """A trained run as a PolicyPredictor on raw observations: VecNormalize's statistics applied, then the
    last ``frame_stack`` observations stacked as VecFrameStack does (the stack is the ``state`` that
    ``predict`` returns and takes back, zeroed where ``episode_start`` is set); a recurrent_ppo run's state is
    its LSTM's."""

    def __init__(self, run: str | pathlib.Path, best: bool = False, trust_pickle: bool = False):
        run = pathlib.Path(run)
        model_path = run / ("best/best_model.zip" if best else "model.zip")
        if not model_path.exists():
            raise UserError(f"{run}: no {model_path.relative_to(run)} (not a finished pour train run folder?)")
        from agents.algos import normalize_kwargs, policy_kwargs

        trust = trust_pickle or shipped(run)
        config = read_yaml(run / "config.yml") if (run / "config.yml").exists() else {}
        saved = read_yaml(run / "args.yml", "a mapping of arguments") if (run / "args.yml").exists() else {}
        self.algo = saved.get("algo", "ppo")
        self.env_kwargs = config.get("env_kwargs") or {}
        self.mode = self.env_kwargs.get("action_mode", "w3") if isinstance(self.env_kwargs, dict) else "w3"
        cfg = env_config(self.env_kwargs, self.mode, run / "config.yml")
        self.frame_stack = config_frame_stack(config, run / "config.yml")
        self.residual = config.get("residual")
        if self.residual is not None:
            from agents.algos import check_residual_task

            if self.residual not in residual.BASES:
                raise UserError(
                    f"{run / 'config.yml'}: residual = {self.residual!r} must be one of {list(residual.BASES)}"
                )
            check_residual_task({"action_mode": self.mode, **self.env_kwargs}, run / "config.yml")
            try:
                residual.check_base(self.residual, cfg.observation)
            except ValueError as e:
                raise UserError(f"{run / 'config.yml'}: {e}") from None
            residual.require_control()
        normalize = normalize_kwargs(config, run / "config.yml") is not None
        seen = (
            residual.observation_space(cfg.observation_space, self.residual) if self.residual else cfg.observation_space
        )
        obs_space = stacked(seen, self.frame_stack)
        self.model = load_model(
            model_path, obs_space, cfg.action_space, trust_pickle=trust, algo=self.algo,
            policy_kwargs=policy_kwargs(config, run / "config.yml"),
        )  # fmt: skip
        self.stats = None
        if normalize:
            path = stats_file(model_path.parent)  # the best model's own statistics, in best/
            if path is None and best:
                raise UserError(
                    f"{run}: no best/{STATS}, the statistics of its best model (older runs saved none): use the "
                    "final model"
                )
            if path is None:
                raise UserError(
                    f"{run}: config.yml says normalize: true but there is no {STATS}: the policy would act on "
                    "unnormalised observations"
                )
            s = read_stats(path, seen.shape[0], trust)
            self.stats = s if bool(s["norm_obs"]) else None

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """VecNormalize's observation normalisation with the run's statistics (none if it has none)."""
        s = self.stats
        if s is None:
            return obs
        clip = float(s["clip_obs"])
        return np.clip((obs - s["obs_mean"]) / np.sqrt(s["obs_var"] + float(s["epsilon"])), -clip, clip).astype(
            np.float32
        )

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        observation = np.asarray(observation, dtype=np.float32)
        if self.algo == "recurrent_ppo":
            return self.model.predict(self.normalize(observation), state, episode_start, deterministic)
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


def ppo_controller(run, name: str | None = None, best: bool = False, trust_pickle: bool = False) -> Controller:
    """A ``pour train`` run folder as a Controller, run as it was trained to act and observe (RUN_KWARGS):
    a w3 run acts directly; a pid_gains run picks the PID's gains per scenario (``GainScheduledPID``)."""
    from agents.algos import ALGOS
    from baselines.policy import GainScheduledPID

    run = pathlib.Path(run)
    policy = NormalizedPolicy(run, best=best, trust_pickle=trust_pickle)
    kwargs = {k: v for k, v in policy.env_kwargs.items() if k in RUN_KWARGS}
    how = ", ".join(f"{k} {v!r}" for k, v in sorted(kwargs.items()))
    again = lambda: NormalizedPolicy(run, best=best, trust_pickle=trust_pickle)
    if policy.mode == "w3" and policy.residual:
        return Controller(
            name or run.name, lambda: residual.ResidualPolicy(again(), policy.residual), kwargs,
            f"{ALGOS[policy.algo].cls} correcting {residual.BASES[policy.residual]}'s tank reference ({how})",
            task=policy.env_kwargs.get("task", "pour"),
        )  # fmt: skip
    if policy.mode == "w3":
        trained_on = policy.env_kwargs.get("task", "pour")
        return Controller(
            name or run.name, again, kwargs, f"{ALGOS[policy.algo].cls} setting w3 ({how})", task=trained_on
        )
    layout = policy.env_kwargs.get("observation") or "scenario"
    return Controller(
        name or run.name,
        lambda: GainScheduledPID(again(), layout=layout),
        {k: v for k, v in kwargs.items() if k != "observation"},
        f"PID with gains chosen per scenario by PPO (observing {layout!r})",
        observations.privileged(layout),
        task="pour",
    )


# pour convert-run ---------------------------------------------------------------------------------------


def convert_run(run: pathlib.Path) -> list[pathlib.Path]:
    """Rewrite a trusted old-format run folder in the safe format: its ``vecnormalize.pkl`` and its checkpoints'
    ``ppo_vecnormalize_N_steps.pkl`` as ``.npz``, each pickle removed once its npz is written; returns the npz
    files. It unpickles them: for folders you trust only."""
    if not run.is_dir():
        raise UserError(f"{run}: no such run folder")
    written = []
    for pkl in sorted([*run.glob("vecnormalize.pkl"), *run.glob("checkpoints/ppo_vecnormalize_*_steps.pkl")]):
        written.append(write_npz(pkl.with_suffix(".npz"), _unpickle_stats(pkl)))
        pkl.unlink()
    return written


def add_command(sub) -> None:
    p = sub.add_parser(
        "convert-run",
        help="rewrite trusted old-format run folders (vecnormalize.pkl, a pickle) in the safe format (.npz)",
    )
    p.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run folders you trust: their pickles are loaded")
    p.set_defaults(func=main)


def main(args) -> int:
    for run in args.runs:
        written = convert_run(pathlib.Path(run))
        print(
            f"{run}: {len(written)} statistics file(s) converted to .npz" if written else f"{run}: nothing to convert"
        )
    return 0

"""PPO on Pour-v0 with stable-baselines3, following rl-baselines3-zoo's conventions.

``pour train --mode {w3,pid_gains}`` reads ``agents/hyperparams/ppo.yml`` (keyed by env
id: Pour-v0 for w3, PourGains-v0 for pid_gains), trains through the batched SB3 VecEnv
(pour_env/sb3.py) with VecNormalize, an EvalCallback on separately seeded envs, a
CheckpointCallback, TensorBoard logs and a progress bar, and writes into a new run
folder: model.zip, vecnormalize.pkl, config.yml, args.yml, evaluations.npz, the
learning curve learning_curve.png, and checkpoints/. Ctrl-C saves a checkpoint that
``--resume RUN_DIR`` continues.
"""

from __future__ import annotations

import dataclasses
import datetime
import pathlib
import time
from dataclasses import dataclass

import numpy as np
import yaml

from agents.runs import config_frame_stack
from pour_env import ENV_ID, GAINS_ENV_ID
from pour_env.cli import UserError
from pour_env.files import atomic_write, write_text

HYPERPARAMS = pathlib.Path(__file__).with_name("hyperparams") / "ppo.yml"
MODE_ENV_IDS = {"w3": ENV_ID, "pid_gains": GAINS_ENV_ID}
PPO_KEYS = {
    "learning_rate",
    "n_steps",
    "batch_size",
    "n_epochs",
    "gamma",
    "gae_lambda",
    "clip_range",
    "clip_range_vf",
    "normalize_advantage",
    "ent_coef",
    "vf_coef",
    "max_grad_norm",
    "use_sde",
    "sde_sample_freq",
    "target_kl",
    "policy_kwargs",
}
ZOO_KEYS = {"n_envs", "n_timesteps", "policy", "normalize", "frame_stack", "env_kwargs"}
EVAL_SEED_OFFSET = 10_000
"""Evaluation envs are seeded apart from the training envs."""


@dataclass
class TrainArgs:
    """The command line of ``pour train`` (saved as args.yml)."""

    mode: str = "w3"
    timesteps: int | None = None
    seed: int = 0
    n_envs: int | None = None
    config: str = str(HYPERPARAMS)
    out: str = "runs"
    resume: str | None = None
    eval_freq: int = 20_000
    eval_episodes: int = 16
    checkpoint_freq: int = 100_000
    progress: bool = True


def load_hyperparams(path: str | pathlib.Path, env_id: str) -> dict:
    """The entry ``env_id`` of an rl-zoo3 hyperparameter file; unknown keys raise TypeError."""
    path = pathlib.Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise UserError(f"config {path} does not exist") from None
    except yaml.YAMLError as e:
        raise UserError(f"config {path} is not valid YAML: {str(e).splitlines()[0]}") from None
    if not isinstance(data, dict) or env_id not in data:
        raise UserError(f"config {path} has no entry for {env_id!r}")
    if not isinstance(data[env_id], dict):
        raise UserError(f"config {path}: the entry {env_id!r} must be a mapping of hyperparameters")
    hp = dict(data[env_id])
    unknown = sorted(set(hp) - PPO_KEYS - ZOO_KEYS)
    if unknown:
        raise TypeError(
            f"{path}: unknown hyperparameter(s) {unknown} for {env_id}; allowed: {sorted(PPO_KEYS | ZOO_KEYS)}"
        )
    if isinstance(hp.get("policy_kwargs"), str):
        raise TypeError(f"{path}: policy_kwargs must be a mapping, not a string (configs are never evaluated)")
    return hp


def _schedules(ppo_kwargs: dict) -> dict:
    """rl-zoo3's "lin_<value>" strings for learning_rate / clip_range -> linear schedules to 0."""
    out = dict(ppo_kwargs)
    for key in ("learning_rate", "clip_range"):
        v = out.get(key)
        if isinstance(v, str):
            if not v.startswith("lin_"):
                raise TypeError(f"{key} = {v!r}: a number or 'lin_<number>'")
            start = float(v[4:])
            out[key] = lambda progress_remaining, start=start: progress_remaining * start
    return out


def _new_run_dir(out: str, mode: str, seed: int) -> pathlib.Path:
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = pathlib.Path(out) / f"ppo_{mode}_seed{seed}_{stamp}"
    run, k = base, 1
    while True:
        try:
            run.mkdir(parents=True, exist_ok=False)
            return run
        except FileExistsError:
            run = base.with_name(f"{base.name}_{k}")
            k += 1


def make_envs(
    mode: str,
    n_envs: int,
    seed: int,
    env_kwargs: dict,
    normalize: bool,
    training: bool = True,
    frame_stack: int = 1,
    stats: pathlib.Path | None = None,
):
    """The batched SB3 VecEnv seeded at ``seed``, wrapped as rl-zoo3 does: VecMonitor, VecNormalize (new, or
    loaded from ``stats``) if ``normalize``, then VecFrameStack if ``frame_stack`` > 1."""
    from stable_baselines3.common.vec_env import VecFrameStack, VecMonitor, VecNormalize

    from pour_env.sb3 import PourSB3VecEnv

    kwargs = {**env_kwargs, "action_mode": mode}  # max_episode_steps, if given, is the adapter's own
    venv = VecMonitor(PourSB3VecEnv(n_envs, **kwargs), info_keywords=("is_success",))
    venv.seed(seed)
    if normalize and stats is not None:
        venv = VecNormalize.load(str(stats), venv)
        venv.training, venv.norm_reward = training, training  # the file keeps the flags it was saved with
    elif normalize:
        venv = VecNormalize(venv, training=training, norm_obs=True, norm_reward=training, gamma=0.99)
    if frame_stack > 1:
        venv = VecFrameStack(venv, frame_stack)
    return venv


def train(args: TrainArgs) -> pathlib.Path:
    """Train (or continue) a PPO run; returns its folder."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import CallbackList, EvalCallback

    if args.resume:
        run = pathlib.Path(args.resume)
        try:
            hp = yaml.safe_load((run / "config.yml").read_text())
            saved = yaml.safe_load((run / "args.yml").read_text()) if (run / "args.yml").exists() else {}
        except (OSError, yaml.YAMLError) as e:
            raise UserError(
                f"--resume {run}: not a run folder (config.yml / args.yml: {type(e).__name__}: {e})"
            ) from None
        if not isinstance(hp, dict) or not isinstance(saved, dict):
            raise UserError(f"--resume {run}: not a run folder (config.yml / args.yml are not mappings)")
        # the run's mode and seed, not the command line's
        mode = (hp.get("env_kwargs") or {}).get("action_mode", saved.get("mode", args.mode))
        args = dataclasses.replace(args, mode=mode, seed=int(saved.get("seed", args.seed)))
    if args.mode not in MODE_ENV_IDS:
        raise UserError(f"--mode {args.mode!r}: must be one of {list(MODE_ENV_IDS)}")
    torch.set_num_threads(1)
    if not args.resume:
        hp = load_hyperparams(args.config, MODE_ENV_IDS[args.mode])
    n_envs = int(hp.get("n_envs", 8) if args.n_envs is None else args.n_envs)
    timesteps = int(hp.get("n_timesteps", 1e5) if args.timesteps is None else args.timesteps)
    if n_envs < 1 or timesteps < 1:
        raise UserError(f"--n-envs {n_envs} and --timesteps {timesteps} must be >= 1")
    env_kwargs = dict(hp.get("env_kwargs") or {})
    normalize = bool(hp.get("normalize", True))
    frame_stack = config_frame_stack(hp, run / "config.yml" if args.resume else args.config)
    try:  # build the envs before the run folder, so a bad config leaves nothing behind
        env = make_envs(args.mode, n_envs, args.seed, env_kwargs, normalize, frame_stack=frame_stack)
        eval_env = make_envs(
            args.mode,
            min(args.eval_episodes, 16),
            args.seed + EVAL_SEED_OFFSET,
            env_kwargs,
            normalize,
            training=False,
            frame_stack=frame_stack,
        )
    except (TypeError, ValueError) as e:
        raise UserError(f"env_kwargs {env_kwargs}: {e}") from None
    if not args.resume:
        run = _new_run_dir(args.out, args.mode, args.seed)
    ppo_kwargs = _schedules({k: v for k, v in hp.items() if k in PPO_KEYS})
    if not args.resume:
        write_text(run / "config.yml", yaml.safe_dump({**hp, "n_envs": n_envs, "n_timesteps": timesteps}))
        write_text(run / "args.yml", yaml.safe_dump(dataclasses.asdict(args)))
        model = PPO(
            hp.get("policy", "MlpPolicy"),
            env,
            seed=args.seed,
            device="cpu",
            verbose=0,
            tensorboard_log=str(run / "tb"),
            **ppo_kwargs,
        )
        done = 0
    else:
        latest = _latest_checkpoint(run)
        stats = _vecnormalize_path(latest)
        try:  # a missing, truncated or foreign file: say which, not a traceback
            if normalize:  # the same envs with the checkpoint's statistics
                env.close()
                env = make_envs(
                    args.mode, n_envs, args.seed, env_kwargs, normalize, frame_stack=frame_stack, stats=stats
                )
        except Exception as e:
            raise UserError(f"--resume {run}: cannot load {stats.name} ({type(e).__name__}: {e})") from None
        try:
            model = PPO.load(str(latest), env=env, device="cpu", tensorboard_log=str(run / "tb"))
        except Exception as e:
            raise UserError(f"--resume {run}: cannot load {latest.name} ({type(e).__name__}: {e})") from None
        done = model.num_timesteps
    callbacks = CallbackList(
        [
            _checkpoint_callback()(max(args.checkpoint_freq // n_envs, 1), run, normalize),
            EvalCallback(
                eval_env,
                n_eval_episodes=args.eval_episodes,
                eval_freq=max(args.eval_freq // n_envs, 1),
                log_path=str(run),
                best_model_save_path=str(run / "best"),
                deterministic=True,
                verbose=0,
            ),
        ]
    )
    t0 = time.perf_counter()
    try:
        model.learn(
            total_timesteps=max(timesteps - done, 0),
            callback=callbacks,
            progress_bar=args.progress,
            reset_num_timesteps=not args.resume,
            tb_log_name="ppo",
        )
    except KeyboardInterrupt:
        _save_checkpoint(model, run, normalize)
        print(f"interrupted at {model.num_timesteps} steps; checkpoint saved, continue with --resume {run}")
        raise
    wall = time.perf_counter() - t0
    _save_final(model, run, normalize)
    _save_checkpoint(model, run, normalize)
    prev = yaml.safe_load((run / "train.yml").read_text()) if (run / "train.yml").exists() else {}
    write_text(
        run / "train.yml",
        yaml.safe_dump(
            {
                "timesteps": int(model.num_timesteps),
                "wall_time_s": float(prev.get("wall_time_s", 0.0)) + wall,
                "seed": args.seed,
                "mode": args.mode,
            }
        ),
    )
    plot_learning_curve(run)
    return run


def _save_final(model, run: pathlib.Path, normalize: bool) -> None:
    atomic_write(run / "model.zip", lambda tmp: model.save(tmp))
    if normalize:
        atomic_write(run / "vecnormalize.pkl", lambda tmp: model.get_vec_normalize_env().save(tmp))


def _save_checkpoint(model, run: pathlib.Path, normalize: bool) -> None:
    """checkpoints/ppo_N_steps.zip and ppo_vecnormalize_N_steps.pkl (SB3's names), each written atomically,
    statistics first, so the newest zip always has its statistics."""
    ckpt = run / "checkpoints"
    ckpt.mkdir(parents=True, exist_ok=True)
    if normalize:
        atomic_write(
            ckpt / f"ppo_vecnormalize_{model.num_timesteps}_steps.pkl",
            lambda tmp: model.get_vec_normalize_env().save(tmp),
        )
    atomic_write(ckpt / f"ppo_{model.num_timesteps}_steps.zip", lambda tmp: model.save(tmp))


def _vecnormalize_path(checkpoint: pathlib.Path) -> pathlib.Path:
    """The statistics saved with a checkpoint (SB3's CheckpointCallback's name for them)."""
    return checkpoint.with_name(f"ppo_vecnormalize_{checkpoint.stem.split('_')[1]}_steps.pkl")


def _checkpoint_callback():
    from stable_baselines3.common.callbacks import BaseCallback

    class AtomicCheckpoint(BaseCallback):
        """Every ``every`` calls, :func:`_save_checkpoint` (SB3's CheckpointCallback writes in place)."""

        def __init__(self, every: int, run: pathlib.Path, normalize: bool):
            super().__init__()
            self.every, self.run, self.normalize = every, run, normalize

        def _on_step(self) -> bool:
            if self.n_calls % self.every == 0:
                _save_checkpoint(self.model, self.run, self.normalize)
            return True

    return AtomicCheckpoint


def _latest_checkpoint(run: pathlib.Path) -> pathlib.Path:
    ckpts = sorted((run / "checkpoints").glob("ppo_*_steps.zip"), key=lambda p: int(p.stem.split("_")[1]))
    if not ckpts:
        raise UserError(f"--resume {run}: no checkpoint in {run / 'checkpoints'}")
    return ckpts[-1]


def plot_learning_curve(run: pathlib.Path) -> pathlib.Path | None:
    """learning_curve.png from the EvalCallback's evaluations.npz: mean +- std return and success rate."""
    path = run / "evaluations.npz"
    if not path.exists():
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pour_env.files import save_figure

    d = np.load(path)
    steps, res = d["timesteps"], d["results"]
    fig, ax = plt.subplots(figsize=(6, 3.5), layout="constrained")
    ax.plot(steps, res.mean(1), label="eval return (mean)")
    ax.fill_between(steps, res.mean(1) - res.std(1), res.mean(1) + res.std(1), alpha=0.25)
    ax.set(xlabel="timesteps", ylabel="return", title=run.name)
    if "successes" in d and d["successes"].size:
        ax2 = ax.twinx()
        ax2.plot(steps, d["successes"].mean(1), color="C2", label="success rate")
        ax2.set_ylabel("success rate")
        ax2.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    out = save_figure(fig, run / "learning_curve.png", dpi=100)
    plt.close(fig)
    return out


# CLI ------------------------------------------------------------------------------------


def add_command(sub) -> None:
    p = sub.add_parser("train", help="train PPO on Pour-v0 (w3 or pid_gains mode)")
    p.add_argument("--mode", choices=sorted(MODE_ENV_IDS), default="w3")
    p.add_argument("--timesteps", type=int, help="total timesteps (default: the config's n_timesteps)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--n-envs", type=int, help="parallel envs (default: the config's n_envs)")
    p.add_argument("--config", default=str(HYPERPARAMS), help="rl-zoo3 hyperparameter YAML")
    p.add_argument("--out", default="runs", help="parent folder of the run folder (default: runs)")
    p.add_argument("--resume", metavar="RUN_DIR", help="continue a run from its last checkpoint")
    p.add_argument("--eval-freq", type=int, default=20_000, help="timesteps between evaluations")
    p.add_argument("--checkpoint-freq", type=int, default=100_000, help="timesteps between checkpoints")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    p.set_defaults(func=main)


def main(args) -> int:
    targs = TrainArgs(
        mode=args.mode,
        timesteps=args.timesteps,
        seed=args.seed,
        n_envs=args.n_envs,
        config=args.config,
        out=args.out,
        resume=args.resume,
        eval_freq=args.eval_freq,
        checkpoint_freq=args.checkpoint_freq,
        progress=args.progress,
    )
    try:
        run = train(targs)
    except KeyboardInterrupt:
        return 130
    except TypeError as e:
        raise UserError(str(e)) from None
    print(f"run folder: {run}")
    return 0

"""Agents on Pour-v0 with stable-baselines3 and sb3-contrib, following rl-baselines3-zoo's conventions.

``pour train --algo {ppo,sac,td3,recurrent_ppo} --mode {w3,pid_gains}`` reads the algorithm's config
``agents/hyperparams/<zoo name>.yml`` (agents/algos.py), keyed by registered env id (``--env`` picks an
entry; else the one for the mode), trains through the batched SB3 VecEnv (pour_env/sb3.py) with
VecNormalize, an EvalCallback on separately seeded envs, a CheckpointCallback, TensorBoard logs and a
progress bar, and writes into a new run folder: model.zip, vecnormalize.npz, config.yml, args.yml,
train.yml, evaluations.npz, best/best_model.zip, the learning curve learning_curve.png, and checkpoints/.

Nothing is lost: every file is written by rename (a kill leaves the previous version); SIGINT
(Ctrl-C, also in a background job, whose inherited SIG_IGN is overridden) and SIGTERM save a
checkpoint before exiting (status 130 / 143; a second signal stops at once); ``--resume RUN_DIR``
continues from the newest checkpoint with the run's own seed, mode and config, appends to its
evaluation history and keeps its best model and score; ``train.yml`` sums the wall time of every
segment (up to each one's last checkpoint). A run folder is locked while a process writes it; a
killed run's temporary files are removed by the next; a run that fails before its first step
leaves no folder.
"""

from __future__ import annotations

import dataclasses
import datetime
import os
import pathlib
import shutil
import signal
import threading
import time
import types
from dataclasses import dataclass

import numpy as np
import yaml

from agents.algos import (
    ALGOS,
    check_hyperparams,
    check_residual_task,
    get_algo,
    integer,
    model_kwargs,
    normalize_kwargs,
)
from agents.residual import residual_env
from agents.runs import (
    STATS,
    config_frame_stack,
    load_model,
    normalized,
    read_stats,
    read_yaml,
    save_stats,
    stats_file,
)
from pour_env import ENV_ID, GAINS_ENV_ID, VARIANTS
from pour_env.cli import UserError, count
from pour_env.files import atomic_write, remove_stale, write_text

HYPERPARAMS = ALGOS["ppo"].config
"""The shipped PPO hyperparameters (package data: found in an installed wheel as in the source tree)."""
MODE_ENV_IDS = {"w3": ENV_ID, "pid_gains": GAINS_ENV_ID}
"""The env ids whose config entries old configs key each mode by (new ones: a registered variant, VARIANTS)."""
EVAL_SEED_OFFSET = 10_000
"""Evaluation envs are seeded apart from the training envs."""
LOCK = ".pour-train.lock"
"""The lock file of a run folder (held while a process writes the run)."""


@dataclass
class TrainArgs:
    """The command line of ``pour train`` (saved as args.yml)."""

    mode: str | None = None  # None: the --env variant's, else w3
    algo: str = "ppo"
    env: str | None = None  # the config's entry (a registered id); None: its one entry for the mode
    timesteps: int | None = None
    seed: int = 0
    n_envs: int | None = None
    config: str | None = None  # None: the algorithm's shipped config (agents/algos.py)
    out: str = "runs"
    resume: str | None = None
    eval_freq: int = 20_000
    eval_episodes: int = 16
    checkpoint_freq: int = 100_000
    progress: bool = True
    trust_pickle: bool = False


class Interrupted(Exception):
    """Training stopped by a signal after saving a checkpoint; ``signum`` is the signal."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def load_hyperparams(path: str | pathlib.Path, env_id: str, algo: str = "ppo") -> dict:
    """The entry ``env_id`` of an rl-zoo3 hyperparameter file, checked for ``algo`` (agents.algos)."""
    path = pathlib.Path(path)
    data = read_yaml(path, "a mapping of env ids to hyperparameters")
    if env_id not in data:
        raise UserError(f"config {path} has no entry for {env_id!r}")
    if not isinstance(data[env_id], dict):
        raise UserError(f"config {path}: the entry {env_id!r} must be a mapping of hyperparameters")
    return check_hyperparams(dict(data[env_id]), f"config {path} ({env_id})", algo)


def variant_mode(env_id: str) -> str:
    """The action mode of the registered id ``env_id``."""
    return VARIANTS[env_id].get("action_mode", "w3")


def config_entry(path: str | pathlib.Path, mode: str | None, algo: str = "ppo", env: str | None = None):
    """``(env_id, hyperparameters)``: the entry ``env`` (a registered id) of an rl-zoo3 config, or else its one
    entry for ``mode`` (w3 if None), checked; env_kwargs carry the id's own arguments under the config's."""
    path = pathlib.Path(path)
    if env is None:
        data = read_yaml(path, "a mapping of env ids to hyperparameters")
        mode_ids = [i for i in VARIANTS if variant_mode(i) == (mode or "w3")]
        ids = [i for i in data if i in mode_ids]
        if not ids:
            raise UserError(f"config {path} has no entry for mode {mode or 'w3'} (one of the ids {mode_ids})")
        if len(ids) > 1:
            raise UserError(f"config {path} has entries {ids} for mode {mode or 'w3'}: name one with --env")
        env = ids[0]
    elif env not in VARIANTS:
        raise UserError(f"--env {env!r}: must be a registered id, one of {list(VARIANTS)}")
    hp = load_hyperparams(path, env, algo)
    env_kwargs = {**VARIANTS[env], **(hp.get("env_kwargs") or {})}
    env_kwargs["action_mode"] = env_kwargs.get("action_mode", "w3")
    if mode is not None and env_kwargs["action_mode"] != mode:
        raise UserError(f"--mode {mode}: the config's entry {env} is {env_kwargs['action_mode']}")
    if "residual" in hp:
        check_residual_task(env_kwargs, f"config {path} ({env})")
    return env, {**hp, "env_kwargs": env_kwargs}


def _new_run_dir(out: str, algo: str, mode: str, seed: int) -> pathlib.Path:
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = pathlib.Path(out) / f"{algo}_{mode}_seed{seed}_{stamp}"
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
    normalize: dict | bool | None,
    training: bool = True,
    frame_stack: int = 1,
    stats: dict | None = None,
    residual: str | None = None,
):
    """The batched SB3 VecEnv seeded at ``seed``, as the ``residual`` agent's env if one is named
    (agents.residual), wrapped as rl-zoo3 does: VecMonitor, VecNormalize (new, with the arguments ``normalize``
    (agents.algos.normalize_kwargs; True: the defaults), or with the statistics ``stats`` of
    :func:`agents.runs.read_stats`) if ``normalize``, then VecFrameStack if ``frame_stack`` > 1. Evaluation envs
    (not ``training``) normalise no reward."""
    from stable_baselines3.common.vec_env import VecFrameStack, VecMonitor, VecNormalize

    from pour_env.sb3 import PourSB3VecEnv

    kwargs = {**env_kwargs, "action_mode": mode}  # max_episode_steps, if given, is the adapter's own
    venv = PourSB3VecEnv(n_envs, **kwargs)
    venv.seed(seed)
    if residual is not None:
        venv = residual_env(venv, residual)
    venv = VecMonitor(venv, info_keywords=("is_success",))
    if normalize and stats is not None:
        venv = normalized(venv, stats, training)
    elif normalize:
        kwargs = {"gamma": 0.99, **({} if normalize is True else normalize)}
        kwargs["norm_reward"] = training and kwargs.get("norm_reward", True)
        venv = VecNormalize(venv, training=training, **kwargs)
    if frame_stack > 1:
        venv = VecFrameStack(venv, frame_stack)
    return venv


def _lock(run: pathlib.Path):
    """Hold the run folder's lock (filelock; released when the process ends); UserError if another holds it."""
    from filelock import FileLock, Timeout

    lock = FileLock(str(run / LOCK), timeout=0)
    try:
        lock.acquire()
    except Timeout:
        raise UserError(f"{run}: another pour train is writing this run folder (its lock {LOCK} is held)") from None
    return lock


def train(args: TrainArgs) -> pathlib.Path:
    """Train (or continue) a run of ``args.algo``; returns its folder. Raises :class:`Interrupted` after a
    signal."""
    import torch
    from threadpoolctl import threadpool_limits

    lock = None
    if args.resume:
        run = pathlib.Path(args.resume)
        if not (run / "config.yml").is_file():
            raise UserError(f"--resume {run}: not a run folder (no config.yml)")
        lock = _lock(run)
        saved = read_yaml(run / "args.yml", "a mapping of arguments") if (run / "args.yml").exists() else {}
        algo = get_algo(saved.get("algo", "ppo"))
        if not algo.on_policy:
            raise UserError(f"--resume {run}: a {algo.name} run cannot continue (its replay buffer is not saved)")
        hp = check_hyperparams(read_yaml(run / "config.yml"), run / "config.yml", algo.name)
        mode = hp.get("env_kwargs", {}).get("action_mode", saved.get("mode", args.mode))
        seed = saved.get("seed", args.seed)
        if mode not in MODE_ENV_IDS or not integer(0)(seed):
            raise UserError(f"--resume {run}: args.yml's mode {mode!r} / seed {seed!r} are not a pour train run's")
        args = dataclasses.replace(args, mode=mode, seed=seed, algo=algo.name)
        where = run / "config.yml"
    else:
        algo = get_algo(args.algo)
        config = args.config or str(algo.config)
        env_id, hp = config_entry(config, args.mode, algo.name, args.env)
        args = dataclasses.replace(args, mode=hp["env_kwargs"]["action_mode"], env=env_id, config=config)
        where = f"config {config}"
    torch.set_num_threads(1)
    n_envs = int(hp.get("n_envs", 8) if args.n_envs is None else args.n_envs)
    timesteps = int(hp.get("n_timesteps", 1e5) if args.timesteps is None else args.timesteps)
    if not 1 <= n_envs <= 4096 or timesteps < 1:
        raise UserError(f"--n-envs {n_envs} must be in [1, 4096] and --timesteps {timesteps} >= 1")
    env_kwargs = {k: v for k, v in hp["env_kwargs"].items() if k != "action_mode"} if "env_kwargs" in hp else {}
    normalize = normalize_kwargs(hp, where)
    frame_stack = config_frame_stack(hp, where)
    residual = hp.get("residual")
    if algo.on_policy and n_envs * hp.get("n_steps", 2048) < 2:
        raise UserError(f"{where}: n_steps x n_envs = {n_envs * hp['n_steps']} must be >= 2 (a rollout)")
    try:  # build the envs before the run folder, so a bad config leaves nothing behind
        env = make_envs(args.mode, n_envs, args.seed, env_kwargs, normalize, frame_stack=frame_stack, residual=residual)
        eval_env = make_envs(
            args.mode,
            min(args.eval_episodes, 16),
            args.seed + EVAL_SEED_OFFSET,
            env_kwargs,
            normalize,
            training=False,
            frame_stack=frame_stack,
            residual=residual,
        )
    except (TypeError, ValueError) as e:
        raise UserError(f"{where}: env_kwargs {env_kwargs}: {' '.join(str(e).split())}") from None
    kwargs = model_kwargs(hp, algo.name, env.action_space.shape[0], where)
    if args.resume:
        remove_stale(run)  # a killed segment's temporary files
        latest = _latest_checkpoint(run, algo.name)
        if normalize is not None:  # the same envs with the checkpoint's statistics
            stem = f"{algo.name}_vecnormalize_{_steps(latest)}_steps"
            stats = stats_file(latest.parent, stem)
            if stats is None:
                raise UserError(f"--resume {run}: no {stem}.npz beside {latest.name}")
            obs_dim = env.venv.observation_space.shape[0] if frame_stack > 1 else env.observation_space.shape[0]
            loaded = read_stats(stats, obs_dim, args.trust_pickle)
            env.close()
            env = make_envs(
                args.mode, n_envs, args.seed, env_kwargs, normalize, frame_stack=frame_stack, stats=loaded,
                residual=residual,
            )  # fmt: skip
        schedules = {
            "learning_rate": kwargs.get("learning_rate", 3e-4),
            "clip_range": kwargs.get("clip_range", 0.2),
            "clip_range_vf": kwargs.get("clip_range_vf"),
        }
        model = load_model(
            latest, env.observation_space, env.action_space, env, schedules, args.trust_pickle, algo.name,
            kwargs["policy_kwargs"],
        )  # fmt: skip
        model.tensorboard_log = str(run / "tb")
        done = model.num_timesteps
        if done >= timesteps:
            raise UserError(f"--resume {run}: the run has {done} steps already; --timesteps {timesteps} must be more")
    else:
        model = _new_model(algo, hp, kwargs, env, args.seed, where)
        done = 0
        run = _new_run_dir(args.out, algo.name, args.mode, args.seed)
        lock = _lock(run)
        model.tensorboard_log = str(run / "tb")
    try:
        if not args.resume:
            write_text(run / "config.yml", yaml.safe_dump({**hp, "n_envs": n_envs, "n_timesteps": timesteps}))
            write_text(run / "args.yml", yaml.safe_dump(dataclasses.asdict(args)))
        with threadpool_limits(limits=1, user_api="blas"):  # small matrices (the LQG of a residual agent): no gain
            return _learn(args, run, model, env, eval_env, normalize is not None, timesteps, done)
    except BaseException:
        if not args.resume and model.num_timesteps == 0:  # failed before its first step: nothing to keep
            lock.release()
            shutil.rmtree(run, ignore_errors=True)
        raise
    finally:
        lock.release()


def _new_model(algo, hp: dict, kwargs: dict, env, seed: int, where):
    try:
        return algo.model_class()(algo.policy, env, seed=seed, device="cpu", verbose=0, **kwargs)
    except (TypeError, ValueError, AssertionError, KeyError) as e:  # e.g. policy_kwargs SB3 refuses
        raise UserError(f"{where}: {algo.cls} refuses these hyperparameters ({type(e).__name__}: {e})") from None


def _learn(args: TrainArgs, run: pathlib.Path, model, env, eval_env, normalize: bool, timesteps: int, done: int):
    """Train ``model`` from ``done`` to ``timesteps`` steps with the callbacks, saving on a signal."""
    from stable_baselines3.common.callbacks import CallbackList

    prev = yaml.safe_load((run / "train.yml").read_text()) if (run / "train.yml").exists() else None
    wall0 = float(prev.get("wall_time_s", 0.0)) if isinstance(prev, dict) else 0.0
    t0 = time.perf_counter()

    def record() -> None:
        """train.yml: the steps so far and the wall time of every segment, this one up to now."""
        summary = {"timesteps": int(model.num_timesteps), "wall_time_s": wall0 + time.perf_counter() - t0}
        write_text(run / "train.yml", yaml.safe_dump({**summary, "seed": args.seed, "mode": args.mode}))

    stop, cb = _SignalStop(), _callbacks()
    callbacks = CallbackList(
        [
            cb.Checkpoint(max(args.checkpoint_freq // model.n_envs, 1), run, normalize, args.algo, record),
            cb.Eval(
                eval_env,
                run,
                done,
                n_eval_episodes=args.eval_episodes,
                eval_freq=max(args.eval_freq // model.n_envs, 1),
                deterministic=True,
                verbose=0,
            ),
            cb.Stop(stop),
            cb.Domain(),
            *([cb.Progress(done, timesteps)] if args.progress else []),
        ]
    )
    with stop:
        try:
            model.learn(
                total_timesteps=timesteps - done,
                callback=callbacks,
                progress_bar=False,  # cb.Progress
                reset_num_timesteps=not args.resume,
                tb_log_name=args.algo,
            )
        except KeyboardInterrupt:  # a second signal, or Ctrl-C where no handler could be installed
            stop.signum = stop.signum or signal.SIGINT
    if stop.signum:
        if model.num_timesteps > done:
            _save_checkpoint(model, run, normalize, args.algo)
            record()
        print(f"interrupted at {model.num_timesteps} steps; checkpoint saved, continue with --resume {run}")
        raise Interrupted(stop.signum)
    _save_final(model, run, normalize)
    _save_checkpoint(model, run, normalize, args.algo)
    record()
    plot_learning_curve(run)
    return run


class _SignalStop:
    """While entered: SIGINT and SIGTERM set ``signum`` (training stops at the next step, then saves); a second
    signal raises KeyboardInterrupt. Installed over any inherited handler (a background job's SIG_IGN too);
    the previous handlers come back on exit. Only in the main thread (elsewhere signals cannot be caught)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.signum = 0
        self._previous = {}

    def _handle(self, signum, frame):
        if self.signum:
            raise KeyboardInterrupt
        self.signum = signum

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._previous = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        return self

    def __exit__(self, *exc):
        for s, h in self._previous.items():
            signal.signal(s, h)


def _save_final(model, run: pathlib.Path, normalize: bool) -> None:
    atomic_write(run / "model.zip", lambda tmp: model.save(tmp))
    if normalize:
        save_stats(model.get_vec_normalize_env(), run / "vecnormalize.npz")


def _save_checkpoint(model, run: pathlib.Path, normalize: bool, algo: str) -> None:
    """checkpoints/ALGO_N_steps.zip and ALGO_vecnormalize_N_steps.npz (SB3's names, npz statistics), each written
    atomically, statistics first, so the newest zip always has its statistics."""
    ckpt = run / "checkpoints"
    ckpt.mkdir(parents=True, exist_ok=True)
    if normalize:
        save_stats(model.get_vec_normalize_env(), ckpt / f"{algo}_vecnormalize_{model.num_timesteps}_steps.npz")
    atomic_write(ckpt / f"{algo}_{model.num_timesteps}_steps.zip", lambda tmp: model.save(tmp))


def _steps(checkpoint: pathlib.Path) -> int:
    return int(checkpoint.stem.split("_")[-2])


def _callbacks():
    """The SB3 callbacks of a run (defined here so that SB3 is imported only when training)."""
    from stable_baselines3.common.callbacks import BaseCallback, EvalCallback

    class Checkpoint(BaseCallback):
        """Every ``every`` calls, :func:`_save_checkpoint` and ``record()`` (SB3's CheckpointCallback writes in
        place)."""

        def __init__(self, every: int, run: pathlib.Path, normalize: bool, algo: str, record):
            super().__init__()
            self.every, self.run, self.normalize, self.algo, self.record = every, run, normalize, algo, record

        def _on_step(self) -> bool:
            if self.n_calls % self.every == 0:
                _save_checkpoint(self.model, self.run, self.normalize, self.algo)
                self.record()
            return True

    class Eval(EvalCallback):
        """SB3's EvalCallback writing evaluations.npz and best/best_model.zip by rename (it writes them in place:
        a kill mid-write left a broken best model), with best/vecnormalize.npz, the statistics the best model was
        evaluated with (the training env's at that moment, which SB3 copies to the eval env), continuing a resumed
        run's history: the evaluations up to the checkpoint resumed from (``done`` steps), and the best score of
        all of them, so the best model is replaced only by a better one."""

        def __init__(self, eval_env, run: pathlib.Path, done: int, **kwargs):
            super().__init__(eval_env, log_path=str(run), best_model_save_path=str(run / "best"), **kwargs)
            self.run = run
            history = run / "evaluations.npz"
            if done and history.exists():
                try:
                    with np.load(history, allow_pickle=False) as h:
                        steps, results, lengths = h["timesteps"], h["results"], h["ep_lengths"]
                        successes = h["successes"] if "successes" in h else np.zeros((len(steps), 0))
                except Exception as e:
                    raise UserError(f"{history}: cannot load ({type(e).__name__}: {e})") from None
                if results.ndim != 2 or results.shape[1] != self.n_eval_episodes:
                    raise UserError(
                        f"{history}: {results.shape[-1]} episodes per evaluation; --eval-episodes "
                        f"{self.n_eval_episodes} must be the same to continue the history"
                    )
                keep = steps <= done
                self.evaluations_timesteps = list(steps[keep])
                self.evaluations_results = list(results[keep])
                self.evaluations_length = list(lengths[keep])
                self.evaluations_successes = list(successes[keep]) if successes.shape[1] else []
                if (run / "best" / "best_model.zip").exists() and len(results):
                    self.best_mean_reward = float(results.mean(axis=1).max())

        def _on_step(self) -> bool:
            if not (self.eval_freq > 0 and self.n_calls % self.eval_freq == 0):
                return super()._on_step()
            tmp = self.run / f".evaluations.{os.getpid()}.dir.tmp"  # removed by remove_stale if killed
            tmp.mkdir(exist_ok=True)
            self.log_path, self.best_model_save_path = str(tmp / "evaluations"), str(tmp)
            try:
                go_on = super()._on_step()
                stats = self.model.get_vec_normalize_env()
                if (tmp / "best_model.zip").exists() and stats is not None:  # what the best model was scored with
                    save_stats(stats, tmp / STATS)
                for name, target in (
                    ("evaluations.npz", self.run),
                    (STATS, self.run / "best"),  # before its model, as checkpoints are written
                    ("best_model.zip", self.run / "best"),
                ):
                    if (tmp / name).exists():
                        os.replace(tmp / name, target / name)
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
            return go_on

    class Stop(BaseCallback):
        """Stops training at the next step once a signal came (``_SignalStop``)."""

        def __init__(self, stop: _SignalStop):
            super().__init__()
            self.stop = stop

        def _on_step(self) -> bool:
            return not self.stop.signum

    class Domain(BaseCallback):
        """The task's own figures in TensorBoard, each episode's, averaged over the episodes that ended since the
        last log: ``pour/success`` (the fraction that ended in success), ``pour/mass_error_g`` (|poured - target|
        at the end, g), ``pour/max_abs_q_l_rad`` (the largest surface tilt |q_l| seen at the agent's steps, rad)
        and ``reward/<term>`` (each reward term summed over the episode, task.TERM_NAMES)."""

        def _on_training_start(self) -> None:
            from pour_env.task import TERM_NAMES

            self.terms = TERM_NAMES
            self.sums = np.zeros((self.training_env.num_envs, len(TERM_NAMES)))
            self.slosh = np.zeros(self.training_env.num_envs)

        def _on_step(self) -> bool:
            infos, dones = self.locals["infos"], self.locals["dones"]
            self.sums += [[info["reward_terms"][k] for k in self.terms] for info in infos]
            self.slosh = np.maximum(self.slosh, [abs(info["q_l"]) for info in infos])
            for i in np.flatnonzero(dones):
                info, log = infos[i], self.logger.record_mean
                log("pour/success", float(info["is_success"]))
                log("pour/mass_error_g", 1e3 * abs(info["poured_mass"] - info["target_mass"]))
                log("pour/max_abs_q_l_rad", float(self.slosh[i]))
                for k, v in zip(self.terms, self.sums[i], strict=True):
                    log(f"reward/{k}", float(v))
                self.sums[i], self.slosh[i] = 0.0, 0.0
            return True

    class Progress(BaseCallback):
        """A progress bar from ``done`` to the requested ``total`` steps that ends there (SB3's counts the last
        rollout's steps past it)."""

        def __init__(self, done: int, total: int):
            super().__init__()
            self.done, self.total = done, total

        def _on_training_start(self) -> None:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=self.total, initial=self.done, unit="step", dynamic_ncols=True)

        def _on_step(self) -> bool:
            self.bar.update(min(self.training_env.num_envs, self.total - self.bar.n))
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    return types.SimpleNamespace(Checkpoint=Checkpoint, Eval=Eval, Stop=Stop, Domain=Domain, Progress=Progress)


def _latest_checkpoint(run: pathlib.Path, algo: str) -> pathlib.Path:
    ckpts = sorted((run / "checkpoints").glob(f"{algo}_*_steps.zip"), key=_steps)
    if not ckpts:
        raise UserError(f"--resume {run}: no checkpoint in {run / 'checkpoints'}")
    return ckpts[-1]


def plot_learning_curve(run: pathlib.Path) -> pathlib.Path | None:
    """learning_curve.png from evaluations.npz: the mean return (band: +- one std over the evaluation's episodes)
    and, on the right axis, the success rate on [0, 1] (both ends visible), with a legend."""
    path = run / "evaluations.npz"
    if not path.exists():
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pour_env.files import save_figure

    with np.load(path, allow_pickle=False) as d:
        steps, res = d["timesteps"], d["results"]
        successes = d["successes"] if "successes" in d else None
    fig, ax = plt.subplots(figsize=(6, 3.5), layout="constrained")
    lines = ax.plot(steps, res.mean(1), marker=".", label="eval return (mean)")
    band = ax.fill_between(steps, res.mean(1) - res.std(1), res.mean(1) + res.std(1), alpha=0.25, label="± 1 std")
    handles = [*lines, band]
    ax.set(xlabel="timesteps", ylabel="return", title=run.name)
    if successes is not None and successes.size:
        ax2 = ax.twinx()
        handles += ax2.plot(steps, successes.mean(1), color="C2", marker=".", label="success rate")
        ax2.set_ylabel("success rate")
        ax2.set_ylim(-0.05, 1.05)  # 0 and 1 inside the frame, not on it
        ax2.set_yticks([0.0, 0.25, 0.5, 0.75, 1.0])
    ax.legend(handles=handles, loc="lower right", fontsize="small")
    ax.grid(alpha=0.3)
    out = save_figure(fig, run / "learning_curve.png", dpi=100)
    plt.close(fig)
    return out


# CLI ------------------------------------------------------------------------------------


RUN_OWN = ("algo", "mode", "env", "seed", "config", "out")
"""Options that --resume cannot take: the run's own (args.yml, config.yml) and its folder."""


def add_command(sub) -> None:
    p = sub.add_parser("train", help="train an agent (PPO, SAC, TD3, RecurrentPPO) on Pour-v0 (w3 or pid_gains mode)")
    p.add_argument("--algo", choices=list(ALGOS), help="default ppo; its config: agents/hyperparams/<zoo name>.yml")
    p.add_argument("--mode", choices=sorted(MODE_ENV_IDS), help="w3 (default) or pid_gains: the config's entry for it")
    p.add_argument("--env", choices=list(VARIANTS), help="the config's entry (a registered id) to train on")
    p.add_argument("--timesteps", type=count("--timesteps"), help="total timesteps (default: the config's n_timesteps)")
    p.add_argument("--seed", type=count("--seed", 0), help="default 0")
    p.add_argument("--n-envs", type=count("--n-envs"), help="parallel envs (default: the config's n_envs)")
    p.add_argument("--config", help="rl-zoo3 hyperparameter YAML (default: the algorithm's in agents/hyperparams)")
    p.add_argument("--out", help="parent folder of the run folder (default: runs)")
    p.add_argument("--resume", metavar="RUN_DIR", help="continue a run from its last checkpoint, with its own "
                   "mode, seed and config")  # fmt: skip
    p.add_argument("--eval-freq", type=count("--eval-freq"), default=20_000, help="timesteps between evaluations")
    p.add_argument("--eval-episodes", type=count("--eval-episodes"), default=16, help="episodes per evaluation")
    p.add_argument("--checkpoint-freq", type=count("--checkpoint-freq"), default=100_000,
                   help="timesteps between checkpoints")  # fmt: skip
    p.add_argument("--trust-pickle", action="store_true", help="--resume an old-format run whose statistics are "
                   "vecnormalize pickles (they can run code: only runs you trust; see pour convert-run)")  # fmt: skip
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    p.set_defaults(func=main)


def main(args) -> int:
    given = [f"--{k}" for k in RUN_OWN if getattr(args, k) is not None]
    if args.resume and given:
        raise UserError(f"--resume continues the run with its own mode, seed and config in its folder: drop {given}")
    defaults = TrainArgs()
    targs = TrainArgs(
        mode=args.mode,
        algo=args.algo or defaults.algo,
        env=args.env,
        timesteps=args.timesteps,
        seed=defaults.seed if args.seed is None else args.seed,
        n_envs=args.n_envs,
        config=args.config,
        out=args.out or defaults.out,
        resume=args.resume,
        eval_freq=args.eval_freq,
        eval_episodes=args.eval_episodes,
        checkpoint_freq=args.checkpoint_freq,
        progress=args.progress,
        trust_pickle=args.trust_pickle,
    )
    try:
        run = train(targs)
    except Interrupted as e:
        return 128 + e.signum
    except KeyboardInterrupt:
        return 130
    print(f"run folder: {run}")
    return 0

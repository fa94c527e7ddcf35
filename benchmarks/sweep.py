"""``pour sweep --config SWEEP.yml``: ``pour train`` trials over seeds and hyperparameters on Ray Tune.

Each trial trains one configuration with one seed (:func:`agents.train.train`, in a run folder of its own
under the trial's folder), then scores the trained agent on the evaluation scenarios
(:func:`agents.evaluate.evaluate_run`). The table gives, per configuration, every headline metric's mean and
95 % interval over its seeds' episodes (``evaluation.summarize`` over runs: resampling seeds and the scenarios they
share) and names the best configuration. Ray is local by default (``ray.init`` with the machine's CPUs), a running
cluster with ``--address``. A sweep's folder is Ray Tune's experiment: ``--resume`` continues a killed one
(finished trials are kept, an unfinished trial continues its run from its last checkpoint).

SWEEP.yml (every field but ``seeds`` optional; an example: benchmarks/sweeps/tiny.yml):

| field | meaning | default |
|---|---|---|
| mode | pour train's mode: w3 or pid_gains | w3 |
| config | the rl-zoo3 hyperparameter file swept over (relative to SWEEP.yml) | the shipped agents/hyperparams/ppo.yml |
| seeds | training seeds: every configuration is trained with each | - |
| space | hyperparameter -> a constant value, or ``{grid: [...]}``, ``{choice: [...]}``, ``{uniform: [lo, hi]}``, ``{loguniform: [lo, hi]}``, ``{randint: [lo, hi]}`` (hi excluded); a hyperparameter is a key of the config, ``env_kwargs.NAME`` or ``policy_kwargs.NAME`` | {} |
| samples | random draws of the non-grid distributions (each crossed with the grid) | 1 |
| cpus_per_trial | CPUs Ray reserves per trial; numba's threads in the trial | 1 |
| timesteps, eval_freq, eval_episodes, checkpoint_freq | pour train's options | pour train's |
| episodes | evaluation scenarios per trained agent | 32 |
| metric | the metric the best configuration is chosen by (pour_env/evaluation.py) | success_final |
| numba_cache | the numba cache folder every trial of a node shares, or ``per_trial`` (an empty cache per trial: what a worker pays without a shared cache) | benchmarks.cluster.numba_cache_dir() |

Outputs in ``--out``: Ray Tune's experiment (a folder per trial, with its run folder), sweep.md and
sweep.json (per configuration and per trial; each written atomically).
"""

# The trial runs in a Ray worker that imports this module to find it: nothing here imports pour_env (nor numba)
# at module level, so that the trial sets numba's cache folder and threads before the kernels load.
from __future__ import annotations

import json
import math
import os
import pathlib
import time

from benchmarks import cluster

SWEEP_KEYS = (
    "mode",
    "config",
    "seeds",
    "space",
    "samples",
    "cpus_per_trial",
    "timesteps",
    "eval_freq",
    "eval_episodes",
    "checkpoint_freq",
    "episodes",
    "metric",
    "numba_cache",
)
DISTRIBUTIONS = ("grid", "choice", "uniform", "loguniform", "randint")
"""A hyperparameter's search: ``grid`` is crossed with everything else, the others drawn ``samples`` times."""
HIGHER_IS_BETTER = ("success", "success_final", "success_2g", "success_5g", "success_10g", "success_20g")
"""Metrics the best configuration maximises; it minimises every other one (errors, slosh, times, effort)."""
TABLE = ("success_final", "success", "mass_error_kg", "q_l_abs_max")
"""The metrics of the printed table (sweep.json holds all of them)."""
PER_TRIAL = "per_trial"
SPEC = "sweep.yml"
"""The sweep's checked spec, saved in its folder (``--resume`` reads it)."""


def _error(message: str):
    from pour_env.cli import UserError

    return UserError(message)


def _is_int(v, lo: int) -> bool:
    return not isinstance(v, bool) and isinstance(v, int) and v >= lo


def load_spec(path: pathlib.Path) -> dict:
    """SWEEP.yml checked field by field (a UserError naming the field), with the base hyperparameters read in
    (so that trials need no file of the driver's) and every default filled in."""
    from agents.runs import read_yaml
    from agents.train import HYPERPARAMS, MODE_ENV_IDS, config_entry
    from pour_env import evaluation

    data = read_yaml(path, "a mapping of sweep fields")
    where = f"sweep {path}"
    unknown = sorted(set(data) - set(SWEEP_KEYS))
    if unknown:
        raise _error(f"{where}: unknown field(s) {unknown}; allowed: {list(SWEEP_KEYS)}")
    mode = data.get("mode", "w3")
    if mode not in MODE_ENV_IDS:
        raise _error(f"{where}: mode {mode!r} must be one of {list(MODE_ENV_IDS)}")
    seeds = data.get("seeds")
    if (
        not isinstance(seeds, list)
        or not seeds
        or not all(_is_int(s, 0) for s in seeds)
        or len(set(seeds)) < len(seeds)
    ):
        raise _error(f"{where}: seeds {seeds!r} must be a list of distinct integers >= 0")
    for key in ("samples", "cpus_per_trial", "timesteps", "eval_freq", "eval_episodes", "checkpoint_freq", "episodes"):
        if key in data and not _is_int(data[key], 1):
            raise _error(f"{where}: {key} {data[key]!r} must be an integer >= 1")
    metric = data.get("metric", "success_final")
    if metric not in evaluation.METRICS:
        raise _error(f"{where}: metric {metric!r} must be one of {list(evaluation.METRICS)}")
    cache = data.get("numba_cache", cluster.numba_cache_dir())
    if not isinstance(cache, str) or not cache:
        raise _error(f"{where}: numba_cache {cache!r} must be a folder or {PER_TRIAL!r}")
    if "config" in data and not isinstance(data["config"], str):
        raise _error(f"{where}: config {data['config']!r} must be the path of an rl-zoo3 hyperparameter file")
    config = pathlib.Path(path).parent / data["config"] if "config" in data else pathlib.Path(str(HYPERPARAMS))
    base = config_entry(config, mode)[1]  # its env_kwargs complete: the trials' configs key it by MODE_ENV_IDS
    space = data.get("space") or {}
    if not isinstance(space, dict):
        raise _error(f"{where}: space must be a mapping of hyperparameters to values or distributions")
    for key, dist in space.items():
        _check_dimension(where, base, mode, key, dist)
    return {
        "mode": mode,
        "base": base,
        "seeds": seeds,
        "space": space,
        "samples": data.get("samples", 1),
        "cpus_per_trial": data.get("cpus_per_trial", 1),
        "train": {k: data[k] for k in ("timesteps", "eval_freq", "eval_episodes", "checkpoint_freq") if k in data},
        "episodes": data.get("episodes", 32),
        "metric": metric,
        "numba_cache": cache if cache == PER_TRIAL else str(pathlib.Path(cache).expanduser().resolve()),
    }


def _check_dimension(where: str, base: dict, mode: str, key, dist) -> None:
    """One entry of ``space``: a known hyperparameter whose values (a grid's, a choice's, a range's ends) are each
    allowed in the config (agents.algos.check_hyperparams) and, for env_kwargs, by the env."""
    from agents.algos import HyperparameterError, check_hyperparams

    name = f"{where}: space.{key}"
    if (
        not isinstance(key, str)
        or key.count(".") > 1
        or (key.count(".") and key.split(".")[0] not in ("env_kwargs", "policy_kwargs"))
    ):
        raise _error(f"{name}: a hyperparameter is a config key, env_kwargs.NAME or policy_kwargs.NAME")
    if _distribution(dist):
        kind, values = _distribution(dist)
        if not isinstance(values, list) or not values:
            raise _error(f"{name}: {kind} takes a non-empty list")
        if kind in ("uniform", "loguniform", "randint"):
            ok = len(values) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
            ok = ok and values[0] < values[1] and (kind != "loguniform" or values[0] > 0)
            ok = ok and (kind != "randint" or all(isinstance(v, int) for v in values))
            if not ok:
                low = "0 < low < high" if kind == "loguniform" else "low < high"
                raise _error(
                    f"{name}: {kind} takes [low, high] with {low}" + (", integers" if kind == "randint" else "")
                )
            values = [values[0], values[1] - 1] if kind == "randint" else values
    else:
        values = [dist]
    for v in values:
        hp = _with(base, key, v)
        try:
            check_hyperparams(hp, name)
        except HyperparameterError as e:
            raise _error(str(e)) from None
        if key.startswith("env_kwargs."):
            _check_env(name, hp, mode)


def _check_env(name: str, hp: dict, mode: str) -> None:
    from pour_env.sb3 import PourSB3VecEnv

    try:
        PourSB3VecEnv(1, **{**(hp.get("env_kwargs") or {}), "action_mode": mode}).close()
    except (TypeError, ValueError) as e:
        raise _error(f"{name}: env_kwargs {hp.get('env_kwargs')}: {' '.join(str(e).split())}") from None


def _distribution(dist) -> tuple[str, list] | None:
    """(kind, values) of a search (a mapping of one of DISTRIBUTIONS); None for a constant value."""
    if isinstance(dist, dict) and len(dist) == 1 and next(iter(dist)) in DISTRIBUTIONS:
        return next(iter(dist.items()))
    return None


def _with(base: dict, key: str, value) -> dict:
    """``base`` with the hyperparameter ``key`` (``a`` or ``a.b``, into the mapping ``a``) set to ``value``."""
    out = dict(base)
    head, _, tail = key.partition(".")
    if tail:
        out[head] = {**(out.get(head) or {}), tail: value}
    else:
        out[head] = value
    return out


def hyperparams(spec: dict, config: dict) -> dict:
    """The trial's rl-zoo3 hyperparameters: the base config with each drawn value of ``config["hp"]``."""
    hp = spec["base"]
    for key, value in config["hp"].items():
        hp = _with(hp, key, value)
    return hp


def param_space(spec: dict) -> dict:
    """Ray Tune's search space: the seeds as a grid, ``hp`` the hyperparameters."""
    from ray import tune

    def dimension(dist):
        if not _distribution(dist):
            return dist
        kind, values = _distribution(dist)
        return {"grid": tune.grid_search, "choice": tune.choice}.get(kind, lambda v: getattr(tune, kind)(*v))(values)

    return {"seed": tune.grid_search(spec["seeds"]), "hp": {k: dimension(d) for k, d in spec["space"].items()}}


def tune_config(spec: dict):
    """``samples`` draws of the random dimensions, each crossed with the grid (the seeds' included): one draw for
    every seed of a configuration (``constant_grid_search``; by default each grid point draws its own)."""
    from ray import tune
    from ray.tune.search.basic_variant import BasicVariantGenerator

    return tune.TuneConfig(num_samples=spec["samples"], search_alg=BasicVariantGenerator(constant_grid_search=True))


# The trial (in a Ray worker) ----------------------------------------------------------------------------------


def _run_folder(trial_dir: pathlib.Path) -> pathlib.Path | None:
    """The run folder a previous attempt of this trial left with a checkpoint (None if there is none)."""
    runs = [p for p in sorted((trial_dir / "runs").glob("ppo_*")) if any((p / "checkpoints").glob("ppo_*_steps.zip"))]
    return runs[-1] if runs else None


def trial(config: dict, spec: dict) -> None:
    """One Tune trial: numba's cache folder and threads, a warm-up timed as the cold start, ``pour train`` (or
    its continuation), the evaluation; reports the scores and the per-episode metrics."""
    from ray import tune

    trial_dir = pathlib.Path(tune.get_context().get_trial_dir())
    cpus = spec["cpus_per_trial"]
    cache = spec["numba_cache"]
    os.environ["NUMBA_CACHE_DIR"] = str(trial_dir / "numba") if cache == PER_TRIAL else cache
    os.environ["NUMBA_NUM_THREADS"] = str(cpus)  # before numba loads, if it has not (then set_num_threads below)
    t0, cpu0 = time.perf_counter(), time.process_time()
    threads = cluster.set_numba_threads(cpus)
    import numpy as np

    from agents.evaluate import evaluate_run
    from agents.train import MODE_ENV_IDS, TrainArgs, train
    from pour_env.files import write_text
    from pour_env.sb3 import PourSB3VecEnv

    hp = hyperparams(spec, config)
    mode = spec["mode"]
    warm = PourSB3VecEnv(1, **{**(hp.get("env_kwargs") or {}), "action_mode": mode})  # compiles or loads kernels
    warm.reset()
    warm.step(np.zeros((1, *warm.action_space.shape), dtype=np.float32))
    warm.close()
    cold_start = time.perf_counter() - t0
    import yaml

    path = write_text(trial_dir / "hyperparams.yml", yaml.safe_dump({MODE_ENV_IDS[mode]: hp}))
    previous = _run_folder(trial_dir)
    options = {**spec["train"], "progress": False}
    if previous is not None and (previous / "model.zip").exists():
        run = previous  # trained; the evaluation had not reported
    elif previous is not None:
        run = train(TrainArgs(resume=str(previous), **options))
    else:
        run = train(TrainArgs(mode=mode, seed=config["seed"], config=str(path), out=str(trial_dir / "runs"), **options))
    scored = evaluate_run(run, episodes=spec["episodes"])
    wall = time.perf_counter() - t0
    tune.report(
        {
            **{k: scored[k]["mean"] for k in scored["episodes_metrics"]},
            "episodes_metrics": json.dumps(scored["episodes_metrics"]),  # a string: Tune logs no lists (NaN: JSON's)
            "cold_start_s": cold_start,
            "wall_time_s": wall,
            "cpu_use": (time.process_time() - cpu0) / wall,
            "numba_threads": threads,
            "run": str(run),
        }
    )


# The driver ---------------------------------------------------------------------------------------------------


def run_sweep(
    spec: dict, out: pathlib.Path, resume: bool = False, address: str | None = None, cpus: int | None = None
) -> dict:
    """Run (or continue) the sweep ``spec`` in the folder ``out`` on Ray at ``address`` (a local Ray of ``cpus``
    CPUs by default: benchmarks.cluster.connect); returns the summary (:func:`summary`)."""
    out = out.expanduser().resolve()
    started = cluster.connect(address, cpus)
    import ray
    from ray import tune

    try:
        trainable = tune.with_resources(tune.with_parameters(trial, spec=spec), {"cpu": spec["cpus_per_trial"]})
        if resume:
            if not tune.Tuner.can_restore(str(out)):
                raise _error(
                    f"--resume {out}: no Ray Tune experiment state (stopped before it was saved): start it anew"
                )
            tuner = tune.Tuner.restore(str(out), trainable, resume_errored=True)
        else:
            tuner = tune.Tuner(
                trainable,
                param_space=param_space(spec),
                tune_config=tune_config(spec),
                run_config=tune.RunConfig(name=out.name, storage_path=str(out.parent), verbose=0),
            )
        t0 = time.perf_counter()
        grid = tuner.fit()
        wall = time.perf_counter() - t0
    finally:
        if started:
            ray.shutdown()
    trials = []
    for r in sorted(grid, key=lambda r: r.path):
        config = r.config or {}  # None for a trial stopped before its first report
        entry = {"config": config.get("hp"), "seed": config.get("seed"), "path": r.path}
        if r.error is not None:
            entry["error"] = " ".join(str(r.error).split())[-400:]
        elif "episodes_metrics" not in (r.metrics or {}):
            entry["error"] = "not finished (the sweep was stopped)"
        else:
            entry.update({k: v for k, v in r.metrics.items() if k in _REPORTED})
        trials.append(entry)
    return summary(spec, trials, wall)


_REPORTED = ("episodes_metrics", "cold_start_s", "wall_time_s", "cpu_use", "numba_threads", "run")


def summary(spec: dict, trials: list[dict], wall_time_s: float) -> dict:
    """Per configuration (trials grouped by their hyperparameters): the seeds, and every metric's mean and 95 %
    interval over the seeds' episodes (evaluation.summarize over runs); the best configuration by the spec's
    metric; the trials themselves."""
    import numpy as np

    from pour_env import evaluation

    groups: dict[str, list[dict]] = {}
    for t in trials:
        if "episodes_metrics" in t:
            groups.setdefault(json.dumps(t["config"], sort_keys=True), []).append(t)
    configs = []
    for key, ts in groups.items():
        runs = [{k: np.array(v, dtype=np.float64) for k, v in json.loads(t["episodes_metrics"]).items()} for t in ts]
        configs.append(
            {"config": json.loads(key), "seeds": sorted(t["seed"] for t in ts), **evaluation.summarize(runs)}
        )
    metric, sign = spec["metric"], (1 if spec["metric"] in HIGHER_IS_BETTER else -1)
    ranked = [c for c in configs if math.isfinite(c[metric]["mean"])]
    best = max(ranked, key=lambda c: sign * c[metric]["mean"]) if ranked else None
    return {
        "metric": metric,
        "best": best and best["config"],
        "configs": configs,
        "trials": [{k: v for k, v in t.items() if k != "episodes_metrics"} for t in trials],
        "episodes": spec["episodes"],
        "wall_time_s": wall_time_s,
    }


def _cell(m: dict) -> str:
    return "-" if not math.isfinite(m["mean"]) else f"{m['mean']:.3g} [{m['ci_low']:.3g}, {m['ci_high']:.3g}]"


def markdown(result: dict) -> str:
    from benchmarks.compare import LABELS

    lines = [
        "| configuration | seeds | " + " | ".join(LABELS[k] for k in TABLE) + " |",
        "|---" * (len(TABLE) + 2) + "|",
    ]
    for c in result["configs"]:
        best = " (best)" if c["config"] == result["best"] else ""
        name = (", ".join(f"{k}={v}" for k, v in c["config"].items()) or "the config as it is") + best
        lines.append(f"| {name} | {len(c['seeds'])} | " + " | ".join(_cell(c[k]) for k in TABLE) + " |")
    lines += [
        "",
        f"Mean [95 % interval] over each configuration's seeds, {result['episodes']} evaluation episodes per seed "
        f"(seeds {_eval_seed0()}...); the interval resamples seeds and the scenarios they share. "
        f"Best by {result['metric']}.",
        "",
        "| trial | seed | cold start [s] | wall time [s] | CPU use [cores] | numba threads |",
        "|---|---|---|---|---|---|",
    ]
    for t in result["trials"]:
        if "error" in t:
            lines.append(f"| {pathlib.Path(t['path']).name} | {t['seed']} | error: {t['error']} | | | |")
        else:
            lines.append(
                f"| {pathlib.Path(t['path']).name} | {t['seed']} | {t['cold_start_s']:.1f} | {t['wall_time_s']:.1f} "
                f"| {t['cpu_use']:.2f} | {t['numba_threads']} |"
            )
    done = sum(t["wall_time_s"] for t in result["trials"] if "error" not in t)
    lines.append(
        f"\nWall time of this pour sweep (finished trials are not rerun): {result['wall_time_s']:.1f} s; the trials' "
        f"own wall times sum to {done:.1f} s."
    )
    return "\n".join(lines)


def _eval_seed0() -> int:
    from pour_env import evaluation

    return evaluation.EVAL_SEED0


def add_command(sub) -> None:
    p = sub.add_parser("sweep", help="pour train over seeds and hyperparameters on Ray Tune (local or a cluster)")
    p.add_argument("--config", metavar="SWEEP.yml", help="the sweep (fields: benchmarks/sweep.py)")
    p.add_argument("--address", help="a running Ray cluster (e.g. HEAD:6379, or auto); default: a local Ray")
    p.add_argument("--cpus", type=int, help="a local Ray's CPUs (default: the machine's; 1 runs the "
                   "trials one after another)")  # fmt: skip
    p.add_argument("--out", default="out/sweep", help="the sweep's folder (default out/sweep)")
    p.add_argument("--resume", action="store_true", help="continue the sweep in --out (its own SWEEP.yml)")
    p.set_defaults(func=main)


def main(args) -> int:
    import yaml

    from pour_env.files import write_json, write_text

    out = pathlib.Path(args.out)
    if args.cpus is not None and args.cpus < 1:
        raise _error(f"--cpus {args.cpus}: must be >= 1")
    if args.resume:
        if args.config:
            raise _error("--resume continues the sweep in --out with its own SWEEP.yml: drop --config")
        if not (out / SPEC).is_file():
            raise _error(f"--resume {out}: not a sweep folder (no {SPEC})")
        spec = yaml.safe_load((out / SPEC).read_text())
    else:
        if not args.config:
            raise _error("--config SWEEP.yml is required (or --resume a sweep in --out)")
        if any(out.glob("experiment_state-*.json")):
            raise _error(f"--out {out} holds a sweep already: --resume it, or give another --out")
        spec = load_spec(pathlib.Path(args.config))
        write_text(out / SPEC, yaml.safe_dump(spec))
    result = run_sweep(spec, out, resume=args.resume, address=args.address, cpus=args.cpus)
    write_json(out / "sweep.json", result)
    write_text(out / "sweep.md", markdown(result) + "\n")
    print(markdown(result))
    errors = [t for t in result["trials"] if "error" in t]
    if errors:
        print(f"{len(errors)} trial(s) failed or did not finish; see their folders, then --resume to rerun them")
        return 1
    return 0

"""``pour evaluate --model RUN_DIR [RUN_DIR ...]``: trained runs scored with the comparison's metrics.

Several runs (e.g. training seeds) are scored on the same scenarios; ``across_runs`` pools their
episodes, with a 95 % bootstrap interval that resamples runs and the scenarios they share (so it widens with the
spread between seeds), next to the paper's ID+PID on those scenarios. Metrics: pour_env/evaluation.py.
``--json`` writes one run's metrics as they are, or, for several runs or with ``--paper``,
``{"runs": [...], "across_runs": {...}, "paper": {...}, "against_paper": {...}}`` (the keys that apply).
``--paper`` also pairs the runs' episodes with the paper's on the same scenarios (``against_paper``:
evaluation.paired_differences on success at the end, pouring time, max |q_l| and over-pour) and says whether the
runs beat the paper on all four: each difference's 95 % interval on the better side of 0 (not for whole-pour runs).

A run trained on the whole pour (``task="cycle"``) is scored on the cycle's randomisation (``randomize="cycle"``,
its 20 s limit), and ``--paper`` then scores the paper's ID+PID there too (which never turns back); runs of the
two tasks cannot be pooled.
"""

from __future__ import annotations

import pathlib

import numpy as np

from pour_env import evaluation, scenarios
from pour_env.cli import UserError

CYCLE_FAMILY = scenarios.CYCLE_SUITE["cycle_default"].env_kwargs
"""The scenarios a whole-pour run is scored on: the cycle comparison's randomised family."""


def scenario_family(run_env_kwargs: dict, randomize="default") -> dict:
    """The env arguments of the scenarios a run is scored on: its own task's (CYCLE_FAMILY for a whole-pour run),
    else the outpouring task with ``randomize``."""
    return dict(CYCLE_FAMILY) if run_env_kwargs.get("task") == "cycle" else {"randomize": randomize}


def evaluate_run(
    run: str | pathlib.Path,
    episodes: int = 32,
    randomize="default",
    best: bool = False,
    task: dict | None = None,
    trust_pickle: bool = False,
) -> dict:
    """Every comparison metric over ``episodes`` scenarios (seeds ``evaluation.EVAL_SEED0``...): the summary
    (evaluation.summarize) and, under ``"episodes_metrics"``, the per-episode values. ``task`` overrides env
    arguments of the scoring (e.g. ``{"settle_time": 0.0}``: the old instantaneous success); ``trust_pickle``:
    load an old-format run's pickles (agents/runs.py: they can run code)."""
    from agents.runs import ppo_controller
    from baselines.policy import GainScheduledPID

    ctrl = ppo_controller(run, best=best, trust_pickle=trust_pickle)
    policy = ctrl.make_policy()
    family = scenario_family(getattr(policy, "env_kwargs", {}), randomize)
    batch = evaluation.run_episodes(
        policy, evaluation.eval_seeds(episodes), {**ctrl.env_kwargs, **family, **(task or {})}
    )
    mode = "pid_gains" if isinstance(policy, GainScheduledPID) else "w3"
    return {
        "run": str(run),
        "mode": mode,
        "family": family,
        "episodes": episodes,
        **evaluation.summarize(batch.metrics),
        "episodes_metrics": {k: v.tolist() for k, v in batch.metrics.items()},
    }


def evaluate_paper(episodes: int = 32, randomize="default", task: dict | None = None, family=None) -> dict:
    """The paper's ID+PID (its gains, 10 ms control period) on the scenarios of :func:`evaluate_run` (``family``:
    a run's :func:`scenario_family`; default the outpouring task with ``randomize``)."""
    from baselines.policy import IDPIDPolicy

    kwargs = {**(family or {"randomize": randomize}), **(task or {})}
    batch = evaluation.run_episodes(IDPIDPolicy(), evaluation.eval_seeds(episodes), kwargs)
    return {
        "run": "paper ID+PID",
        "mode": "w3",
        "episodes": episodes,
        **evaluation.summarize(batch.metrics),
        "episodes_metrics": {k: v.tolist() for k, v in batch.metrics.items()},
    }


def against_paper(results: list[dict], paper: dict) -> dict:
    """The runs' episodes paired with the paper's on the same scenarios (evaluation.paired_differences, run - paper)
    and ``beats``: better on every one of the four measures."""
    diffs = evaluation.paired_differences(
        [{k: np.asarray(v) for k, v in r["episodes_metrics"].items()} for r in results],
        {k: np.asarray(v) for k, v in paper["episodes_metrics"].items()},
    )
    return {"differences": diffs, "beats": all(d["better"] for d in diffs.values())}


def across_runs(results: list[dict]) -> dict:
    """The runs' episodes pooled (evaluation.summarize over runs), plus ``run_means_std``: the standard deviation
    (numpy's, ddof 0) of the runs' own means, the spread between training seeds."""
    out = evaluation.summarize([{k: np.asarray(v) for k, v in r["episodes_metrics"].items()} for r in results])
    for k in out:
        out[k]["run_means_std"] = float(np.nanstd([r[k]["mean"] for r in results]))
    return out


def add_command(sub) -> None:
    p = sub.add_parser(
        "evaluate",
        help="score trained runs (model.zip + vecnormalize.npz) on their task's randomisation (default, or the cycle's)",
    )
    p.add_argument(
        "--model",
        required=True,
        nargs="+",
        metavar="RUN_DIR",
        help="run folder(s) written by pour train; several are pooled, with an interval over runs and episodes",
    )
    p.add_argument("--episodes", type=int, default=32)
    p.add_argument("--best", action="store_true", help="use the EvalCallback's best model instead of the final one")
    p.add_argument(
        "--paper",
        action="store_true",
        help="also score the paper's ID+PID on the same scenarios, and pair the runs' episodes with it (it succeeds in "
        "about a quarter of the default scenarios, so pouring time is judged only from about 40 episodes up)",
    )
    p.add_argument(
        "--settle-time",
        type=float,
        default=None,
        help="score with this dwell [s] instead of the env's 1 s (0: the instantaneous success of pour-env < 0.3)",
    )
    p.add_argument(
        "--trust-pickle",
        action="store_true",
        help="load old-format runs (vecnormalize.pkl, pickled model entries): pickles can run arbitrary code, so "
        "only for runs you trust; `pour convert-run RUN` converts one for good",
    )
    p.add_argument("--json", help="write the metrics here")
    p.set_defaults(func=main)


def _print(title: str, res: dict) -> None:
    print(title)
    for k in evaluation.METRICS:
        m = res[k]
        count = f"  (n={m['n']})" if k in evaluation.SUCCESS_ONLY else ""
        print(f"  {k:24s} {m['mean']:10.4g}  [{m['ci_low']:.4g}, {m['ci_high']:.4g}]{count}")


def _print_against(res: dict) -> None:
    print("against the paper, paired on the same scenarios (run - paper; mean [95 % interval])")
    for k, d in res["differences"].items():
        verdict = "better" if d["better"] else "not better"
        print(f"  {k:24s} {d['mean']:+10.4g}  [{d['ci_low']:.4g}, {d['ci_high']:.4g}]  (n={d['n']})  {verdict}")
    worse = [k for k, d in res["differences"].items() if not d["better"]]
    print("beats the paper on all four: " + ("yes" if res["beats"] else f"no (not on {', '.join(worse)})"))


def main(args) -> int:
    from pour_env.files import write_json

    if args.episodes < 1:
        raise UserError(f"--episodes {args.episodes}: must be >= 1")
    for run in args.model:
        if not pathlib.Path(run).is_dir():
            raise UserError(f"--model {run}: no such run folder")
    task = {}
    if getattr(args, "settle_time", None) is not None:
        if not 0.0 <= args.settle_time <= 100.0:
            raise UserError(f"--settle-time {args.settle_time}: must be in [0, 100] s")
        task["settle_time"] = args.settle_time
    from agents.runs import read_yaml

    def trained_kwargs(run):
        config = pathlib.Path(run) / "config.yml"
        kwargs = (read_yaml(config) if config.exists() else {}).get("env_kwargs")
        return kwargs if isinstance(kwargs, dict) else {}  # a bad one: evaluate_run names the problem

    families = {tuple(sorted(scenario_family(trained_kwargs(run)).items())) for run in args.model}
    if len(families) > 1:
        raise UserError("--model: the runs were trained on different tasks (the outpouring task, the whole pour); "
                        "score each task's runs apart")  # fmt: skip
    runs = [
        evaluate_run(run, args.episodes, best=args.best, task=task, trust_pickle=args.trust_pickle)
        for run in args.model
    ]
    for res in runs:
        _print(f"{res['run']} ({res['mode']}, {args.episodes} episodes; mean [95 % bootstrap interval])", res)
    out = {"runs": runs}
    if len(runs) > 1:
        out["across_runs"] = across_runs(runs)
        _print(f"the {len(runs)} runs pooled (interval over runs and episodes)", out["across_runs"])
    if args.paper:
        out["paper"] = evaluate_paper(args.episodes, task=task, family=runs[0]["family"])
        _print(f"paper ID+PID ({args.episodes} episodes, same scenarios)", out["paper"])
        if runs[0]["family"].get("task") != "cycle":  # the paper's PID never returns: its whole pour is never over
            out["against_paper"] = against_paper(runs, out["paper"])
            _print_against(out["against_paper"])
    if len(out) == 1:
        out = runs[0]  # one run: its metrics
    if args.json:
        write_json(args.json, out)
    return 0

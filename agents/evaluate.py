"""``pour evaluate --model RUN_DIR [RUN_DIR ...]``: trained runs scored with the comparison's metrics.

Several runs (e.g. training seeds) are scored on the same scenarios; the summary gives the mean
and standard deviation of each run's episode mean, next to the paper's ID+PID on those scenarios.
``--json`` writes one run's metrics as they are, or, for several runs or with ``--paper``,
``{"runs": [...], "across_runs": {...}, "paper": {...}}`` (the keys that apply).
"""

from __future__ import annotations

import pathlib

import numpy as np

from pour_env import evaluation
from pour_env.cli import UserError


def evaluate_run(
    run: str | pathlib.Path, episodes: int = 32, randomize="default", best: bool = False, trust_pickle: bool = False
) -> dict:
    """Mean and std of every comparison metric over ``episodes`` scenarios (seeds ``evaluation.EVAL_SEED0``...).
    ``trust_pickle``: load an old-format run's pickles (agents/runs.py: they can run code)."""
    from agents.runs import ppo_controller
    from baselines.policy import GainScheduledPID

    ctrl = ppo_controller(run, best=best, trust_pickle=trust_pickle)
    policy = ctrl.make_policy()
    batch = evaluation.run_episodes(
        policy, evaluation.eval_seeds(episodes), {**ctrl.env_kwargs, "randomize": randomize}
    )
    mode = "pid_gains" if isinstance(policy, GainScheduledPID) else "w3"
    return {"run": str(run), "mode": mode, "episodes": episodes, **evaluation.summarize(batch.metrics)}


def evaluate_paper(episodes: int = 32, randomize="default") -> dict:
    """The paper's ID+PID (its gains, 10 ms control period) on the scenarios of :func:`evaluate_run`."""
    from baselines.policy import IDPIDPolicy

    batch = evaluation.run_episodes(IDPIDPolicy(), evaluation.eval_seeds(episodes), {"randomize": randomize})
    return {"run": "paper ID+PID", "mode": "w3", "episodes": episodes, **evaluation.summarize(batch.metrics)}


def across_runs(results: list[dict]) -> dict:
    """Mean and std (numpy's, ddof 0) over runs of each run's episode mean: the spread between training seeds."""
    return {
        k: {
            "mean": float(np.mean([r[k]["mean"] for r in results])),
            "std": float(np.std([r[k]["mean"] for r in results])),
        }
        for k in evaluation.METRICS
    }


def add_command(sub) -> None:
    p = sub.add_parser("evaluate", help="score trained runs (model.zip + vecnormalize.npz) on the default scenarios")
    p.add_argument(
        "--model",
        required=True,
        nargs="+",
        metavar="RUN_DIR",
        help="run folder(s) written by pour train; several are summarised as mean ± std over runs",
    )
    p.add_argument("--episodes", type=int, default=32)
    p.add_argument("--best", action="store_true", help="use the EvalCallback's best model instead of the final one")
    p.add_argument("--paper", action="store_true", help="also score the paper's ID+PID on the same scenarios")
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
        print(f"  {k:22s} {res[k]['mean']:10.4g} ± {res[k]['std']:.3g}")


def main(args) -> int:
    from pour_env.files import write_json

    if args.episodes < 1:
        raise UserError(f"--episodes {args.episodes}: must be >= 1")
    for run in args.model:
        if not pathlib.Path(run).is_dir():
            raise UserError(f"--model {run}: no such run folder")
    runs = [evaluate_run(run, args.episodes, best=args.best, trust_pickle=args.trust_pickle) for run in args.model]
    for res in runs:
        _print(f"{res['run']} ({res['mode']}, {args.episodes} episodes; mean ± std over episodes)", res)
    out = {"runs": runs}
    if len(runs) > 1:
        out["across_runs"] = across_runs(runs)
        _print(f"mean ± std over the {len(runs)} runs' means", out["across_runs"])
    if args.paper:
        out["paper"] = evaluate_paper(args.episodes)
        _print(f"paper ID+PID ({args.episodes} episodes, same scenarios)", out["paper"])
    if len(out) == 1:
        out = runs[0]  # one run: its metrics, as before
    if args.json:
        write_json(args.json, out)
    return 0

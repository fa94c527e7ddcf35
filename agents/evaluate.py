"""``pour evaluate --model RUN_DIR``: a trained run scored with the comparison's metrics."""

from __future__ import annotations

import pathlib

from pour_env import evaluation
from pour_env.cli import UserError


def evaluate_run(run: str | pathlib.Path, episodes: int = 32, randomize="default", best: bool = False) -> dict:
    """Mean and std of every comparison metric over ``episodes`` scenarios (seeds 1000...)."""
    from agents.train import NormalizedPolicy
    from baselines.policy import GainScheduledPID
    from benchmarks.compare import RUN_KWARGS

    policy = NormalizedPolicy(run, best=best)
    kwargs = {k: v for k, v in policy.env_kwargs.items() if k in RUN_KWARGS}
    kwargs["randomize"] = randomize
    controller = GainScheduledPID(policy) if policy.mode == "pid_gains" else policy
    batch = evaluation.run_episodes(controller, range(1000, 1000 + episodes), kwargs)
    return {"run": str(run), "mode": policy.mode, "episodes": episodes, **evaluation.summarize(batch.metrics)}


def add_command(sub) -> None:
    p = sub.add_parser("evaluate", help="score a trained run (model.zip + vecnormalize.pkl) on the default scenarios")
    p.add_argument("--model", required=True, help="run folder written by pour train")
    p.add_argument("--episodes", type=int, default=32)
    p.add_argument("--best", action="store_true", help="use the EvalCallback's best model instead of the final one")
    p.add_argument("--json", help="write the metrics here")
    p.set_defaults(func=main)


def main(args) -> int:
    from pour_env.files import write_json

    if args.episodes < 1:
        raise UserError(f"--episodes {args.episodes}: must be >= 1")
    if not pathlib.Path(args.model).is_dir():
        raise UserError(f"--model {args.model}: no such run folder")
    res = evaluate_run(args.model, args.episodes, best=args.best)
    for k in evaluation.METRICS:
        print(f"{k:22s} {res[k]['mean']:10.4g} ± {res[k]['std']:.3g}")
    if args.json:
        write_json(args.json, res)
    return 0

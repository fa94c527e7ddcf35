"""``pour tune``: tune the PID gains f1 (P), f2 (D) [s], f3 (I) [1/s] of eq. (9) on the constrained problem of
``baselines/objective.py`` with the paper's metaheuristic, CMA-ES, differential evolution or Adam through
differentiable rollouts (``gradient``, needs torch).

    pour tune --method metaheuristic                 # the paper's tuner, on the linearisation
    pour tune --method cmaes --json out/tune/cmaes.json --gains-out out/tune/cmaes.gains
    pour tune --method gradient --json out/tune/gradient.json   # then CMA-ES at its wall time and its rollouts:
    pour tune --method cmaes --budget 100000000 --time-limit T  # T, R: wall_time_s, rollouts of gradient.json
    pour tune --method cmaes --budget R
    pour paper --gains $(cat out/tune/cmaes.gains)   # the tuned gains in the paper's Section 4
    pour paper --gains $(python -c "import json; print(*json.load(open('out/tune/cmaes.json'))['gains'])")

``--model`` defaults to ``linear`` for the metaheuristic (as the paper tunes) and to
``nonlinear`` (the hybrid model of Pour-v0) for CMA-ES, DE and the gradient tuner (which needs
it). Whatever the model tuned on, the result is also re-scored on the other one (``rescored`` in
the JSON), and the paper's gains are scored by the same objective in the same run
(``paper_gains_cost``). ``rollouts`` counts every simulated rollout (the gradient tuner's torch
rollouts too), ``--time-limit`` stops any tuner at a wall time.
``IDPIDPolicy.from_file(PATH)`` reads either file.

``--task cycle`` tunes the gains of the whole pour's controller (``baselines.cycle.CyclePID``) on
``baselines.cycle.CycleObjective`` instead (the design scenarios of the cycle's randomisation, run on the
env): the same tuners, the paper's gains and the shaped PID's defaults scored beside the result.
"""

from __future__ import annotations

import math
import time

import numpy as np

from baselines.objective import LINEAR_STARTS, MODELS, PourObjective, paper_scores
from baselines.policy import describe_gains
from baselines.tuners import DEFAULT_BUDGET, DEFAULT_GRADIENT_BUDGET, METHODS, default_budget, tune
from pour_env.config import TASKS

DEFAULT_MODEL = {"metaheuristic": "linear", "cmaes": "nonlinear", "de": "nonlinear", "gradient": "nonlinear"}
RESCORE = [
    ("linear", "linear", "rest"),
    ("linear_scenario_start", "linear", "scenario"),
    ("nonlinear", "nonlinear", "rest"),
]
"""(name, model, linear_start) of the models every result is re-scored on (all but the one tuned on)."""


def run(
    method: str,
    model: str | None = None,
    budget: int | None = None,
    seed: int = 0,
    target_mass: float | None = None,
    progress: bool = False,
    linear_start: str = "rest",
    time_limit: float | None = None,
    options: dict | None = None,
) -> dict:
    """Tune, then score the result and the paper's gains on every model; returns the JSON report. ``budget``
    defaults to the method's (``tuners.default_budget``); ``options`` are the tuner's own keywords."""
    model = model or DEFAULT_MODEL[method]
    budget = default_budget(method) if budget is None else budget
    obj = PourObjective(model, target_mass=target_mass, linear_start=linear_start)
    paper = paper_scores(obj)
    res = tune(method, obj, budget=budget, seed=seed, progress=progress, time_limit=time_limit, **(options or {}))
    tuned = obj.evaluate(res.gains).row(0)
    rescored = {}
    for name, m, start in RESCORE:
        if (m, start if m == "linear" else "rest") == (model, linear_start if model == "linear" else "rest"):
            continue
        o = PourObjective(m, scenario=obj.scenario, linear_start=start)
        rescored[name] = {"gains": o.evaluate(res.gains).row(0), "paper_gains": paper_scores(o)}
    return {
        "method": method,
        "model": model,
        "linear_start": linear_start,
        "seed": seed,
        "budget": budget,
        "gains": [float(g) for g in res.gains],
        "cost": float(res.cost),
        "feasible": tuned["feasible"],
        "evaluations": int(res.evaluations),
        "rollouts": int(res.rollouts),
        "iterations": int(res.iterations),
        "wall_time_s": float(res.wall_time_s),
        "time_limit_s": time_limit,
        "tuner_details": res.details,
        "paper_gains_cost": paper["cost"],
        "paper_gains_feasible": paper["feasible"],
        "scores": tuned,
        "paper_gains_scores": paper,
        "rescored": rescored,
        "objective": obj.describe(),
        "history": [float(c) for c in res.history],
        "paper_command": "pour paper --gains " + " ".join(repr(float(g)) for g in res.gains),
    }


CYCLE_BUDGET = 320
"""Candidates ``--task cycle`` scores by default (66-100 s on 2 cores: each is 8 episodes of 20 s)."""


def run_cycle(
    method: str, budget: int | None = None, seed: int = 0, progress: bool = False, time_limit: float | None = None
) -> dict:
    """Tune the cycle controller's gains on the cycle objective; returns the JSON report."""
    from baselines.cycle import CycleObjective
    from baselines.shaping import SHAPED_GAINS
    from pour_env.control import PAPER_GAINS

    if method == "gradient":
        raise ValueError("--method gradient differentiates the outpouring task's rollouts; --task cycle takes "
                         "metaheuristic, cmaes or de")  # fmt: skip
    budget = CYCLE_BUDGET if budget is None else budget
    obj = CycleObjective()
    res = tune(method, obj, budget=budget, seed=seed, progress=progress, time_limit=time_limit)
    references = {"gains": res.gains, "paper_gains": PAPER_GAINS, "shaped_gains": SHAPED_GAINS}
    metrics = obj.metrics(np.array([references[k] for k in references]))
    scores = {}
    for j, (k, c) in enumerate(zip(references, obj.cost(metrics))):
        won = metrics["success"][j] > 0
        scores[k] = {
            "cost": float(c),
            "success": float(won.mean()),
            "mean_time_to_success_s": float(metrics["pouring_time_s"][j][won].mean()) if won.any() else None,
        }
    return {
        "task": "cycle",
        "method": method,
        "seed": seed,
        "budget": budget,
        "gains": [float(g) for g in res.gains],
        "cost": float(res.cost),
        "evaluations": int(res.evaluations),
        "iterations": int(res.iterations),
        "wall_time_s": float(res.wall_time_s),
        "time_limit_s": time_limit,
        "scores": scores,
        "objective": obj.describe(),
        "history": [float(c) for c in res.history],
    }


def add_command(sub) -> None:
    """``pour tune``."""
    from pour_env.cli import count, positive

    p = sub.add_parser(
        "tune",
        help="tune the PID gains (paper's metaheuristic, CMA-ES, DE or gradient descent)",
        description="Tune the PID gains f1 (P), f2 (D) [s], f3 (I) [1/s] of eq. (9): minimise the pouring time subject to no excess outpouring, uninterrupted outflow, bounded sloshing and stability (baselines/objective.py).",
    )
    p.add_argument(
        "--method", choices=METHODS, default="metaheuristic", help="tuner (default: metaheuristic, the paper's)"
    )
    p.add_argument(
        "--task",
        choices=TASKS,
        default="pour",
        help="pour: the PID (9) on the outpouring phase (default); cycle: the whole pour's PID on its three-phase "
        "reference (baselines/cycle.py), scored on the cycle env",
    )
    p.add_argument(
        "--model",
        choices=MODELS,
        default=None,
        help="model that scores candidates (default: linear for metaheuristic, nonlinear otherwise)",
    )
    p.add_argument(
        "--linear-start",
        choices=LINEAR_STARTS,
        default="rest",
        help="linear model's initial state: rest at the operating point (the paper's) or the "
        "scenario's initial rates (default: rest)",
    )
    p.add_argument(
        "--budget",
        type=count("--budget"),
        default=None,
        help=f"candidates to score (default {DEFAULT_BUDGET}; gradient: {DEFAULT_GRADIENT_BUDGET}; --task cycle: "
        f"{CYCLE_BUDGET})",
    )
    p.add_argument(
        "--time-limit",
        type=positive("--time-limit"),
        default=None,
        help="also stop after this many seconds of wall time (for comparisons at equal time)",
    )
    p.add_argument(
        "--scenarios",
        type=count("--scenarios"),
        default=None,
        help="gradient tuner: scenarios its surrogate averages over, the objective's and N-1 plant draws (default 4)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument(
        "--target-mass",
        type=positive("--target-mass"),
        default=None,
        help="liquid to pour [kg] (default: the paper's 0.3655)",
    )
    p.add_argument(
        "--json",
        help="write the report to this JSON file (gains = [f1 (P), f2 (D) [s], f3 (I) [1/s]], cost, feasible, "
        "scores: settling_time, outflow_interruptions, broken_stream_restarts, ...)",
    )
    p.add_argument(
        "--gains-out", help="write 'f1 f2 f3' (P, D, I) to this text file (for pour paper --gains $(cat FILE))"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=main)


def main(args) -> int:
    from pour_env.cli import UserError, check_outputs

    check_outputs(files=[("--json", args.json), ("--gains-out", args.gains_out)])
    if args.scenarios is not None and args.method != "gradient":
        raise UserError("--scenarios is an option of --method gradient")
    if args.task == "cycle":
        return _main_cycle(args)
    t0 = time.perf_counter()
    try:
        report = run(
            args.method,
            args.model,
            args.budget,
            args.seed,
            args.target_mass,
            not args.no_progress,
            args.linear_start,
            args.time_limit,
            None if args.scenarios is None else {"n_scenarios": args.scenarios},
        )
    except ValueError as e:
        raise UserError(str(e)) from None
    report["total_wall_time_s"] = time.perf_counter() - t0
    s, ps = report["scores"], report["paper_gains_scores"]
    model = report["model"] + (
        " (scenario start)" if report["model"] == "linear" and report["linear_start"] == "scenario" else ""
    )
    print(f"method {report['method']} on the {model} model, seed {report['seed']}")
    print(f"gains                 {describe_gains(report['gains'])}")
    print(f"cost                  {report['cost']:.4f}  feasible {report['feasible']}")
    print(f"paper gains' cost     {report['paper_gains_cost']:.4f}  feasible {report['paper_gains_feasible']}")
    print(
        f"evaluations           {report['evaluations']} ({report['rollouts']} rollouts) in {report['wall_time_s']:.2f} s"
    )
    rows = [("tuned", s), ("paper", ps)]
    for name, r in report["rescored"].items():
        rows += [(f"tuned on {name}", r["gains"]), (f"paper on {name}", r["paper_gains"])]
    for name, row in rows:
        print(f"{name:34s}{_line(row)}")
    _write(args, report, f"  (pour paper --gains $(cat {args.gains_out}))")
    return 0


def _main_cycle(args) -> int:
    from pour_env.cli import UserError

    given = [o for o, v in (("--model", args.model), ("--target-mass", args.target_mass)) if v is not None]
    if given or args.linear_start != "rest":
        raise UserError(
            f"{', '.join(given) or '--linear-start'}: options of --task pour (the cycle is scored on the env)"
        )
    t0 = time.perf_counter()
    try:
        report = run_cycle(args.method, args.budget, args.seed, not args.no_progress, args.time_limit)
    except ValueError as e:
        raise UserError(str(e)) from None
    report["total_wall_time_s"] = time.perf_counter() - t0
    print(f"method {report['method']} on the whole pour (cycle objective), seed {report['seed']}")
    for name, row in report["scores"].items():
        gains = report["gains"] if name == "gains" else None
        label = "tuned" if name == "gains" else name.replace("_", " ")
        time_s = row["mean_time_to_success_s"]
        print(f"{label:14s}cost {row['cost']:.4f}  success {row['success']:.3f}  mean time to success "
              + ("-" if time_s is None else f"{time_s:.2f} s") + (f"  ({describe_gains(gains)})" if gains else ""))  # fmt: skip
    print(f"evaluations {report['evaluations']} in {report['wall_time_s']:.1f} s")
    _write(args, report)
    return 0


def _write(args, report: dict, hint: str = "") -> None:
    """The report to ``--json`` and its gains to ``--gains-out``, where given."""
    from pour_env.files import write_json, write_text

    if args.json:
        write_json(args.json, report)
        print(f"wrote {args.json}")
    if args.gains_out:
        write_text(args.gains_out, " ".join(repr(float(v)) for v in report["gains"]) + "\n")
        print(f"wrote {args.gains_out}{hint}")


def _line(row: dict) -> str:
    def f(v, spec):
        return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)

    return (
        f"cost {f(row['cost'], '.4f')}  t_s {f(row['settling_time'], '.3f')} s  "
        f"overshoot {f(row['overshoot'], '.2e')} rad  outflow eta_dot min {f(row['outflow_eta_dot_min'], '.3g')} "
        f"rad/s (outflow interrupted {row['outflow_interruptions']} times, {row['broken_stream_restarts']} broken-stream restarts)  |q_l| max {f(row['q_l_abs_max'], '.4f')} rad  "
        f"{'stable' if row['stable'] else 'UNSTABLE'}"
    )

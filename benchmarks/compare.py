"""``pour compare``: every controller on the same scenarios, one table and plots.

Controllers are scored through one code path, :func:`pour_env.evaluation.run_episodes`:
each is a PolicyPredictor acting in Pour-v0's w3 mode, with its own env arguments
(e.g. the frame_skip a PPO agent was trained with). Register your own with
:func:`register` or pass ``--controllers module:factory`` where ``factory()``
returns a :class:`pour_env.evaluation.Controller`, or a ``pour train`` run folder (named by
its folder's name), so a run is compared before it is shipped.

Outputs (in ``--out``, each written atomically): compare.md, compare.csv,
compare.json, compare_metrics.png (bars per metric, scenario and controller),
compare_paper_trajectories.png (q_t, q_l, poured mass and w3 of every controller
on the paper's scenario). With ``paper_pid`` among the controllers, compare.md and the JSON (``against_paper``)
also pair every other controller's episodes with its own on the same scenarios (evaluation.paired_differences; not
for ``--task cycle``, where the paper's PID, which never returns, is never over).

``--task cycle`` compares the controllers of the whole pour (:data:`CYCLE_DEFAULT`) on its own suite
(``pour_env.scenarios.CYCLE_SUITE``), with its own table and figures (compare_cycle_trajectories.png).

``--gif PATH`` also writes an animation (pour_env.render.write_gif) of the first controller's episode on the
deterministic family whose trajectories are recorded (``paper``, or ``cycle`` with ``--task cycle``).
"""

from __future__ import annotations

import csv
import importlib
import io
import json
import pathlib
import time
from collections.abc import Callable
from importlib.resources import files

import numpy as np

from agents.runs import ppo_controller
from baselines.policy import IDPIDPolicy, describe_gains
from pour_env import evaluation, scenarios
from pour_env.cli import UserError, check_outputs, require_modules
from pour_env.config import TASKS
from pour_env.control import PAPER_GAINS
from pour_env.evaluation import Controller

TUNED = files("baselines") / "tuned"
"""Shipped ``pour tune`` results, one JSON per method (README gives the commands that wrote them); package data,
so found in an installed wheel as in the source tree."""
PRETRAINED = files("agents") / "pretrained"


def _pid(name: str, gains, description: str) -> Controller:
    return Controller(name, lambda: IDPIDPolicy(gains=tuple(gains)), {}, description)


def _tuned(method: str) -> Callable[[], Controller]:
    def make() -> Controller:
        path = TUNED / f"{method}.json"
        if not path.is_file():
            raise UserError(f"{path} is missing (pour tune --method {method} --json {path} writes it)")
        gains = json.loads(path.read_text())["gains"]
        return _pid(f"{method}_pid", gains, f"PID with {method}-tuned gains {describe_gains(gains)}")

    return make


def _ppo(name: str) -> Callable[[], Controller]:
    """The shipped checkpoint agents/pretrained/<name>."""
    return lambda: ppo_controller(PRETRAINED / name, name)


def _model_based(
    name: str, policy: str, args: tuple, env_kwargs: dict, description: str, task: str | None = None
) -> Callable[[], Controller]:
    """A controller of baselines/ whose module needs the ``control`` extra (casadi, python-control): ``policy`` is
    ``module:class`` there, built with ``args``."""

    def make() -> Controller:
        module, _, cls = policy.partition(":")
        try:
            policy_class = getattr(importlib.import_module(f"baselines.{module}"), cls)
        except ModuleNotFoundError as e:
            raise UserError(
                f"controller {name!r} needs the control extra ({e}): pip install 'pour-env[control]'"
            ) from None
        return Controller(name, lambda: policy_class(*args), env_kwargs, description, task=task)

    return make


REGISTRY: dict[str, Callable[[], Controller]] = {
    "paper_pid": lambda: _pid("paper_pid", PAPER_GAINS, f"the paper's ID+PID, its gains {describe_gains(PAPER_GAINS)}"),
    "metaheuristic_pid": _tuned("metaheuristic"),
    "cmaes_pid": _tuned("cmaes"),
    "ppo_w3": _ppo("ppo_w3"),
    "ppo_w3_measured": _ppo("ppo_w3_measured"),
    "ppo_w3_noise": _ppo("ppo_w3_noise"),
    "ppo_pid_gains": _ppo("ppo_pid_gains"),
    "ppo_lqg_residual": _ppo("ppo_lqg_residual"),
    "ppo_weighing_residual": _ppo("ppo_weighing_residual"),
    "shaped_pid": _model_based(
        "shaped_pid", "shaping:ShapedPID", ("zvd",), {}, "ID+PID on a time-varying ZVD-shaped reference"
    ),
    "shaped_pid_zv": _model_based(
        "shaped_pid_zv", "shaping:ShapedPID", ("zv",), {}, "ID+PID on a time-varying ZV-shaped reference"
    ),
    "lqg": _model_based("lqg", "lqg:LQGPolicy", (), {}, "scheduled LQR + Kalman filter of the slosh from the joints"),
    "lqg_50ms": _model_based(
        "lqg_50ms",
        "lqg:LQGPolicy",
        (),
        {"frame_skip": 5},
        "the scheduled LQG deciding every 50 ms (ppo_lqg_residual's)",
    ),
    "lqg_full": _model_based(
        "lqg_full", "lqg:LQGPolicy", ("full",), {"observation": "full"}, "scheduled LQG, the liquid measured"
    ),
    "lqg_full_50ms": _model_based(
        "lqg_full_50ms",
        "lqg:LQGPolicy",
        ("full",),
        {"frame_skip": 5, "observation": "full"},
        "the scheduled LQG, the liquid measured, deciding every 50 ms (the one a PourRandomFull-v0 residual corrects)",
    ),
    "lqg_weighing": _model_based(
        "lqg_weighing",
        "weighing:WeighingLQG",
        (),
        {"observation": "load_cell"},
        "the scheduled LQG with a load cell, pouring in weighed moves (the tank width within +-10 %)",
    ),
    "lqg_weighing_20ms": _model_based(
        "lqg_weighing_20ms",
        "weighing:WeighingLQG",
        (),
        {"observation": "load_cell", "frame_skip": 2},
        "the weighing LQG deciding every 20 ms (the one ppo_weighing_residual corrects)",
    ),
    "lqg_start_tilt": _model_based(
        "lqg_start_tilt",
        "weighing:StartTiltLQG",
        (),
        {},
        "the scheduled LQG aimed by the tank width its start tilt shows (the surface starts at the rim)",
    ),
    "mpc": _model_based(
        "mpc", "mpc:LinearMPC", (), {"frame_skip": 5}, "constrained linear MPC on a joints-only Kalman estimate"
    ),
    "mpc_full": _model_based(
        "mpc_full",
        "mpc:LinearMPC",
        ("full",),
        {"frame_skip": 5, "observation": "full"},
        "linear MPC, the liquid measured",
    ),
    "nmpc": _model_based(
        "nmpc",
        "mpc:NonlinearMPC",
        (),
        {"frame_skip": 5, "observation": "full"},
        "nonlinear MPC (IPOPT) on the symbolic model, the liquid measured",
    ),
    "cycle_pid": lambda: _cycle_pid("metaheuristic"),
    "cycle_pid_paper_gains": lambda: _model_based(
        "cycle_pid_paper_gains",
        "cycle:CyclePID",
        (PAPER_GAINS,),
        {},
        f"the whole pour's three-phase shaped reference, the paper's gains {describe_gains(PAPER_GAINS)}",
        task="cycle",
    )(),
    "ppo_cycle": _ppo("ppo_cycle"),
}
"""Controller factories by name (``pour compare --controllers``)."""
CYCLE_ONLY = ("cycle_pid", "cycle_pid_paper_gains", "ppo_cycle")
"""The whole pour's controllers, which the outpouring comparison leaves out."""
CYCLE_DEFAULT = [*CYCLE_ONLY, "paper_pid"]
"""The controllers ``pour compare --task cycle`` runs (paper_pid: the outpouring controller, which never returns)."""
DEFAULT = [
    name
    for name in REGISTRY
    if name
    not in ("shaped_pid_zv", "lqg_50ms", "lqg_full_50ms", "lqg_weighing_20ms", "lqg_start_tilt", "nmpc", *CYCLE_ONLY)
]
"""The controllers ``pour compare`` runs without ``--controllers`` (shaped_pid_zv: ZVD's less robust sibling;
lqg_50ms, lqg_full_50ms and lqg_weighing_20ms: the LQGs that ppo_lqg_residual, a PourRandomFull-v0 residual and
ppo_weighing_residual correct, slower than the 10 ms of lqg, lqg_full and lqg_weighing; lqg_start_tilt: reads the
width off a start convention of the task (docs/BENCHMARK.md §6); nmpc: about 0.5 s per decision and env on the
paper's scenario, days for the whole suite on one machine)."""


def _cycle_pid(method: str) -> Controller:
    """The whole pour's controller with the gains ``pour tune --task cycle --method METHOD`` shipped."""
    path = TUNED / f"cycle_{method}.json"
    if not path.is_file():
        raise UserError(f"{path} is missing (pour tune --task cycle --method {method} --json {path} writes it)")
    gains = json.loads(path.read_text())["gains"]
    description = f"the whole pour's three-phase shaped reference, {method}-tuned gains {describe_gains(gains)}"
    return _model_based("cycle_pid", "cycle:CyclePID", (tuple(gains),), {}, description, task="cycle")()


def register(name: str, factory: Callable[[], Controller]) -> None:
    """Add a controller to the comparison: ``factory()`` returns a :class:`pour_env.evaluation.Controller`."""
    REGISTRY[name] = factory


def resolve(names) -> list[Controller]:
    out = []
    for name in names:
        if name in REGISTRY:
            out.append(REGISTRY[name]())
        elif pathlib.Path(name).is_dir():
            out.append(ppo_controller(name, pathlib.Path(name).resolve().name))
        elif ":" in name:
            mod, _, attr = name.partition(":")
            try:
                factory = getattr(importlib.import_module(mod), attr)
            except (ImportError, AttributeError) as e:
                raise UserError(f"--controllers {name!r}: cannot import ({e})") from None
            if not callable(factory):
                raise UserError(f"--controllers {name!r}: a {type(factory).__name__}, not a factory of a Controller")
            try:
                ctrl = factory()
            except Exception as e:  # e.g. json:loads, which needs an argument
                raise UserError(f"--controllers {name!r}: the factory failed ({type(e).__name__}: {e})") from None
            if not isinstance(ctrl, Controller):
                raise UserError(f"--controllers {name!r}: the factory returned {type(ctrl).__name__}, not a Controller")
            out.append(ctrl)
        else:
            raise UserError(f"unknown controller {name!r}; known: {sorted(REGISTRY)} (or module:factory, or RUN_DIR)")
    return out


HEADLINE = (
    "success_final",
    "success",
    "success_2g",
    "success_20g",
    "mass_error_kg",
    "q_l_abs_max",
    "residual_slosh",
    "pouring_time_s",
    "overpour_kg",
    "compute_ms",
)
"""The metrics of the headline table (all of evaluation.METRICS are in the per-scenario tables and files)."""
REFERENCE = "paper_pid"
"""The controller every other is paired with when it is compared too (``against_paper``: evaluation.paired_differences
on the families' episodes pooled)."""
CYCLE_HEADLINE = (*HEADLINE[:-1], "poured_after_max_tilt_kg", "poured_during_return_kg", "compute_ms")
"""The whole pour's headline: the same and the mass the return added."""
LABELS = {
    "success": "task success",
    "success_final": "success at the end",
    "success_2g": "within 2 g",
    "success_5g": "within 5 g",
    "success_10g": "within 10 g",
    "success_20g": "within 20 g",
    "mass_error_kg": "mass error [kg]",
    "mass_error_pct": "mass error [%]",
    "overpour_kg": "over-pour [kg]",
    "success_not_final": "success not final",
    "poured_after_success_kg": "poured after success [kg]",
    "poured_after_max_tilt_kg": "poured after the largest tilt [kg]",
    "poured_during_return_kg": "poured during the return [kg]",
    "q_l_abs_max": "max |q_l| [rad]",
    "residual_slosh": "residual slosh [rad]",
    "pouring_time_s": "pouring time [s]",
    "outflow_interruptions": "outflow restarts",
    "control_effort": "control effort [N² m² s]",
    "compute_ms": "compute [ms/decision]",
}
"""Each metric as a table header or axis label, with its unit (pour_env/evaluation.py defines them)."""


def family(controllers: list[Controller], suite: scenarios.Suite, seeds: int, done=lambda name: None) -> dict:
    """Every controller on one scenario family (``seeds`` episodes; one if the family is deterministic):
    ``{controller name: evaluation.EpisodeBatch}``, the paper's trajectories recorded; ``done(name)`` after each."""
    deterministic = suite.env_kwargs.get("randomize") is None and not suite.env_kwargs.get("sensor_noise")
    seeds_ = evaluation.eval_seeds(1 if deterministic else seeds)
    out = {}
    for c in controllers:
        kwargs = {**suite.env_kwargs, **c.env_kwargs}
        out[c.name] = evaluation.run_episodes(c.make_policy(), seeds_, kwargs, record=suite.trajectories)
        done(c.name)
    return out


def run(
    controllers: list[Controller], suites: list[scenarios.Suite], seeds: int, progress: bool = True, address=None
) -> dict:
    """Score every controller on every suite (``seeds`` episodes each); returns the results dict: per
    controller its ``overall`` summary (the episodes of every suite pooled) and one per suite
    (evaluation.summarize: mean, std, 95 % bootstrap interval, count). With ``address`` (benchmarks.cluster),
    the suites are spread over Ray, one task each: the same scenarios, so the same numbers."""
    from rich.progress import Progress

    results = {"controllers": {}, "scenarios": {s.name: s.description for s in suites}, "seeds": seeds}
    if address is None:
        with Progress(disable=not progress, transient=True) as bar:
            job = bar.add_task("comparing", total=len(controllers) * len(suites))
            done = lambda name, s: bar.update(job, advance=1, description=f"{name} on {s.name}")
            batches = [family(controllers, s, seeds, lambda name: done(name, s)) for s in suites]
    else:
        from benchmarks import cluster

        batches = cluster.map_remote(family, [(controllers, s, seeds) for s in suites], address)
    trajectories, episodes = {}, {}
    for c in controllers:
        per = {}
        pooled = {k: [] for k in evaluation.METRICS}
        for s, by_controller in zip(suites, batches):
            batch = by_controller[c.name]
            if s.trajectories:  # the family's one episode: its series over time, its target and plant
                trajectories[c.name] = {
                    "t": batch.t,
                    **{k: v[0] if k in evaluation.PER_EPISODE else v[:, 0] for k, v in batch.traj.items()},
                }
                results["_trajectory_family"] = s.name
            per[s.name] = {"episodes": len(batch.metrics["success"]), **evaluation.summarize(batch.metrics)}
            for k, v in batch.metrics.items():
                pooled[k].append(v)
        episodes[c.name] = {k: np.concatenate(v) for k, v in pooled.items()}
        results["controllers"][c.name] = {
            "description": c.description,
            "env_kwargs": c.env_kwargs,
            "privileged": c.privileged,
            "overall": evaluation.summarize(episodes[c.name]),
            "by_scenario": per,
        }
    cycle = any(s.env_kwargs.get("task") == "cycle" for s in suites)  # the paper's PID never returns: no pour over
    if REFERENCE in episodes and not cycle:  # every controller's episode i is the paper's episode i: family and seed
        for name, r in results["controllers"].items():
            if name != REFERENCE:
                r["against_paper"] = evaluation.paired_differences([episodes[name]], episodes[REFERENCE])
    results["_trajectories"] = trajectories
    return results


def _difference(d: dict) -> str:
    """A paired difference's mean and 95 % interval, and a check mark where it is better."""
    if not np.isfinite(d["mean"]):
        return "-"
    return f"{d['mean']:+.3g} [{d['ci_low']:.3g}, {d['ci_high']:.3g}]" + (" ✓" if d["better"] else "")


def _cell(m: dict) -> str:
    """A metric's mean and 95 % interval, and its count where it covers only some episodes."""
    if not np.isfinite(m["mean"]):
        return "-"
    return f"{m['mean']:.3g} [{m['ci_low']:.3g}, {m['ci_high']:.3g}]"


def _privileged(r: dict) -> str:
    return ", ".join(r["privileged"]) or "-"


def _table(rows: dict, keys, counts: bool = True) -> list[str]:
    lines = [
        "| controller | privileged | " + " | ".join(LABELS[k].replace("|", "\\|") for k in keys) + " |",
        "|---" * (len(keys) + 2) + "|",
    ]
    for n, (r, m) in rows.items():
        cells = [_cell(m[k]) + (f" (n={m[k]['n']})" if counts and k in evaluation.SUCCESS_ONLY else "") for k in keys]
        lines.append(f"| {n} | {_privileged(r)} | " + " | ".join(cells) + " |")
    return lines


def markdown(results: dict) -> str:
    ctrls = results["controllers"]
    cycle = results.get("task") == "cycle"
    deterministic = "the nominal cycle" if cycle else "the paper's scenario"
    lines = _table({n: (r, r["overall"]) for n, r in ctrls.items()}, CYCLE_HEADLINE if cycle else HEADLINE)
    lines += [
        "",
        f"Mean [95 % interval] over the episodes of every scenario family pooled: each randomised family "
        f"has {results['seeds']} episodes (seeds {evaluation.EVAL_SEED0}...), {deterministic} one deterministic "
        "run. Every episode runs the whole horizon with the controller acting after its success: 'success at the "
        "end' is settled within 5 g at the end of it, 'task success' what the terminating env reports; n counts "
        "the successes a successes-only metric is over. Intervals: Wilson's for rates of one family, a bootstrap "
        "otherwise. 'privileged': what the controller knows that a real robot's would not (docs/BENCHMARK.md)."
        + (
            " The whole pour: success asks the tank back upright, so 'pouring time' is when the whole cycle was "
            "over (tilted, poured, returned, settled); 'poured after the largest tilt' is what the slosh carried over the rim once "
            "the tank stopped tilting, 'poured during the return' what followed once the tank was 0.05 rad back."
            if cycle
            else ""
        ),
        "",
        "Success at the end, per family:",
        "",
        "| family | " + " | ".join(ctrls) + " |",
        "|---|" + "---|" * len(ctrls),
    ]
    for s in results["scenarios"]:
        cells = [f"{r['by_scenario'][s]['success_final']['mean']:.2f}" for r in ctrls.values()]
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    lines.append("")
    against = {n: r["against_paper"] for n, r in ctrls.items() if "against_paper" in r}
    if against:
        measures = list(evaluation.BEAT_MEASURES)
        few = lambda d: d["scenarios"] < evaluation.MIN_PAIRS  # noqa: E731 (a count shown where it decides)
        lines += [
            "Against the paper's ID+PID, paired on the same scenarios (the families' episodes pooled; controller - "
            f"paper, mean [95 % interval]; ✓: the interval on the better side of 0, with pairs on "
            f"{evaluation.MIN_PAIRS} scenarios or more; pouring time over the episodes where both succeeded):",
            "",
            "| controller | privileged | "
            + " | ".join(LABELS[k].replace("|", "\\|") for k in measures)
            + " | better on all four |",
            "|---" * (len(measures) + 3) + "|",
        ]
        for n, d in against.items():
            every = "yes" if all(d[k]["better"] for k in measures) else "no"
            cells = [
                _difference(d[k]) + (f" (n={d[k]['n']})" if k in evaluation.SUCCESS_ONLY or few(d[k]) else "")
                for k in measures
            ]
            lines.append(f"| {n} | {_privileged(ctrls[n])} | " + " | ".join(cells) + f" | {every} |")
        lines.append("")
    for s, desc in results["scenarios"].items():
        lines += [f"### {s}: {desc}", ""]
        lines += _table({n: (r, r["by_scenario"][s]) for n, r in ctrls.items()}, evaluation.METRICS)
        lines.append("")
    return "\n".join(lines)


def csv_text(results: dict) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    stats = ("mean", "ci_low", "ci_high", "n")
    w.writerow(["controller", "scenario", "episodes", *[f"{k}_{s}" for k in evaluation.METRICS for s in stats]])
    for n, r in results["controllers"].items():
        for s, m in r["by_scenario"].items():
            w.writerow([n, s, m["episodes"], *[f"{m[k][stat]:.6g}" for k in evaluation.METRICS for stat in stats]])
    return buf.getvalue()


def figures(results: dict, out: pathlib.Path) -> list[pathlib.Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pour_env.files import save_figure

    names = list(results["controllers"])
    color = {n: plt.get_cmap("tab20")(j % 20) for j, n in enumerate(names)}  # 11+ controllers: more than 10 colours
    suites = list(results["scenarios"])
    keys = ("success_final", "success", "mass_error_kg", "q_l_abs_max", "pouring_time_s", "overpour_kg")
    fig, axes = plt.subplots(len(keys), 1, figsize=(11, 2.3 * len(keys)), layout="constrained", sharex=True)
    width = 0.8 / len(names)
    x = np.arange(len(suites))
    for ax, k in zip(axes, keys):
        for j, n in enumerate(names):
            per = results["controllers"][n]["by_scenario"]
            mean = np.array([per[s][k]["mean"] for s in suites])
            lo = np.array([per[s][k]["ci_low"] for s in suites])
            hi = np.array([per[s][k]["ci_high"] for s in suites])
            err = np.nan_to_num(np.stack([mean - lo, hi - mean]))
            ax.bar(x + (j - (len(names) - 1) / 2) * width, mean, width, yerr=err, capsize=2, label=n, color=color[n])
        ax.set_ylabel(LABELS[k])
        ax.set_ylim(bottom=0)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(ncol=min(len(names), 6), fontsize=8, loc="lower center", bbox_to_anchor=(0.5, 1.0))
    axes[-1].set_xticks(x, suites)
    fig.supxlabel("scenario family (bars: mean, whiskers: 95 % bootstrap interval)")
    paths = [save_figure(fig, out / "compare_metrics.png", dpi=90)]
    plt.close(fig)
    traj = results.get("_trajectories") or {}
    if traj:
        fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), layout="constrained", sharex=True)
        for ax, key, label in zip(
            axes.flat, ("q_t", "q_l", "poured_mass", "w3"), ("q_t [rad]", "q_l [rad]", "poured mass [kg]", "w3 [rad]")
        ):
            for n, tr in traj.items():
                ax.plot(tr["t"], tr[key], lw=1.1, label=n, color=color.get(n))
            ax.set(ylabel=label)
            ax.grid(alpha=0.3)
        axes[0, 1].axhline(0, color="k", lw=0.5)
        axes[1, 0].axhline(scenarios.PAPER_TARGET_MASS, color="k", lw=0.8, ls="--", label="target")
        axes[1, 0].legend(fontsize=8)
        for ax in axes[1]:
            ax.set_xlabel("t [s]")
        family_name = results.get("_trajectory_family", "paper")
        fig.suptitle(f"{results['scenarios'][family_name]}: every controller")
        paths.append(save_figure(fig, out / f"compare_{family_name}_trajectories.png", dpi=90))
        plt.close(fig)
    return paths


def print_table(results: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    keys = ("success_final", "success", "mass_error_kg", "q_l_abs_max", "pouring_time_s")
    t = Table(title=f"pour compare: {len(results['scenarios'])} scenario families pooled, mean [95 % CI]")
    t.add_column("controller")
    t.add_column("privileged")
    for k in keys:
        t.add_column(LABELS[k], justify="right")
    for n, r in results["controllers"].items():
        m = r["overall"]
        t.add_row(n, _privileged(r), *[_cell(m[k]) for k in keys])
    Console().print(t)


def add_command(sub) -> None:
    p = sub.add_parser("compare", help="every controller on the same scenarios: table, CSV, JSON and plots")
    p.add_argument("--quick", action="store_true", help="2 scenarios x 4 seeds (a smoke run)")
    p.add_argument(
        "--task",
        choices=TASKS,
        default="pour",
        help=f"pour: the outpouring phase (default); cycle: the whole pour, controllers {CYCLE_DEFAULT} on "
        f"{list(scenarios.CYCLE_SUITE)} (default --out out/compare-cycle)",
    )
    p.add_argument(
        "--controllers",
        nargs="+",
        default=None,
        help=f"default: {DEFAULT}; also {sorted(set(REGISTRY) - set(DEFAULT))}, module:factory or a run folder",
    )
    p.add_argument(
        "--scenarios",
        nargs="+",
        default=None,
        help=f"default: {list(scenarios.SUITE)} (--task cycle: {list(scenarios.CYCLE_SUITE)})",
    )
    p.add_argument("--seeds", type=int, default=None, help="episodes per randomised scenario (default 32; quick 4)")
    p.add_argument("--out", default=None, help="output folder (default out/compare, --task cycle: out/compare-cycle)")
    p.add_argument("--json", help="path of the JSON results (default OUT/compare.json)")
    p.add_argument("--address", help="spread the scenario families over Ray: a cluster (HOST:PORT, auto) or local")
    p.add_argument(
        "--gif",
        metavar="PATH",
        help="also write an animated GIF of the FIRST controller's episode on the deterministic family (paper; "
        "--task cycle: cycle), which --scenarios must include (render extra), e.g. pour compare --task cycle "
        "--controllers cycle_pid --scenarios cycle --gif docs/cycle_pid.gif",
    )
    p.set_defaults(func=main)


def main(args) -> int:
    from pour_env.files import (
        save_figure,  # noqa: F401  (fail early if matplotlib is missing)
        write_json,
        write_text,
    )

    cycle = args.task == "cycle"
    suite = scenarios.CYCLE_SUITE if cycle else scenarios.SUITE
    names = args.controllers or (CYCLE_DEFAULT if cycle else DEFAULT)
    quick = ["cycle", "cycle_default"] if cycle else ["paper", "default"]
    suite_names = args.scenarios or (quick if args.quick else list(suite))
    unknown = [s for s in suite_names if s not in suite]
    if unknown:
        raise UserError(f"unknown scenario(s) {unknown} for --task {args.task}; known: {list(suite)}")
    seeds = (4 if args.quick else 32) if args.seeds is None else args.seeds
    if seeds < 1:
        raise UserError(f"--seeds {seeds}: must be >= 1")
    if args.gif:
        recorded = [s for s in suite_names if suite[s].trajectories]
        if not recorded:
            raise UserError(
                f"--gif: no scenario family with a recorded episode among {suite_names}; add "
                f"{[s for s in suite if suite[s].trajectories]} to --scenarios"
            )
        require_modules("--gif", "render", "pygame", "PIL")  # before the comparison's minutes, not after
    out = pathlib.Path(args.out or ("out/compare-cycle" if cycle else "out/compare"))
    json_path = pathlib.Path(args.json) if args.json else out / "compare.json"
    check_outputs(folders=[("--out", out)], files=[("--json", json_path), ("--gif", args.gif)])
    controllers = resolve(names)
    other = [f"{c.name} ({c.task})" for c in controllers if c.task not in (None, args.task)]
    if other:
        raise UserError(
            f"--controllers: {', '.join(other)} belong to another task than --task {args.task}; compare them with "
            "--task of their own"
        )
    t0 = time.perf_counter()
    results = run(controllers, [suite[s] for s in suite_names], seeds, address=args.address)
    results["task"] = args.task
    results["wall_time_s"] = time.perf_counter() - t0
    figures(results, out)
    trajectories = results.pop("_trajectories", None)
    results.pop("_trajectory_family", None)
    write_text(out / "compare.md", markdown(results) + "\n")
    write_text(out / "compare.csv", csv_text(results))
    write_json(json_path, results)
    if args.gif:  # after the tables: a failed animation loses none of them
        from pour_env.params import PourParams
        from pour_env.render import write_gif

        tr = trajectories[controllers[0].name]
        write_gif(PourParams(*tr["plant"]), tr["t"], tr["state"], tr["target_mass"], args.gif)
    print_table(results)
    print(
        f"{len(controllers)} controllers x {len(suite_names)} scenarios in {results['wall_time_s']:.1f} s; "
        f"wrote {out}/compare.md, .csv, .json and figures" + (f", the animation {args.gif}" if args.gif else "")
    )
    return 0

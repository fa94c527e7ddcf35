"""Scoring any controller on Pour-v0 scenarios: one code path for the PID, tuned PIDs and PPO.

A controller is an SB3-style ``PolicyPredictor`` acting in ``action_mode="w3"``:
``predict(obs, state=None, episode_start=None, deterministic=True) -> (actions, state)``
on a batch of observations. Episodes run side by side in one
:class:`pour_env.vector.PourVectorEnv`; a controller with a ``begin(venv)`` method
is shown the vector env once its scenarios are drawn (a gain-scheduled PID reads
them there, as pid_gains mode observes them).

Every episode runs the whole horizon (``episode_time``) with the controller still acting after the
task's success: the evaluation env is the task with ``terminate_on_success=False`` and an over-pour
limit of 1 kg (EVAL_OVERPOUR_LIMIT; only leaving the model's domain ends an episode early in practice), so
one trajectory gives every metric below, none of them cut short by an over-pour; the task's own success
is read off it exactly as the terminating env scores it (a test holds the two equal).

Metrics per episode (SI units; "successes only" metrics are NaN in the other episodes):

| metric | meaning |
|---|---|
| success | the task's success, as the terminating env scores it: the settled conditions held for settle_time and the mass is then within mass_tolerance |
| success_final | at the end of the horizon the liquid is settled (for settle_time) and the mass within mass_tolerance |
| success_2g, success_5g, success_10g, success_20g | the same with the mass within 2, 5, 10 and 20 g |
| mass_error_kg | abs(poured mass - target) at the end of the horizon |
| mass_error_pct | the same, in % of the target |
| overpour_kg | max(0, poured mass - target) at the end of the horizon |
| success_not_final | 1 where the task succeeded but the mass at the end of the horizon is outside mass_tolerance (successes only; the mass alone, so not 1 - success_final) |
| poured_after_success_kg | mass poured from the task's success to the end of the horizon (successes only) |
| poured_after_max_tilt_kg | mass poured after the tank's largest tilt (its most negative q_t over the horizon) to the end: what the slosh carries over the rim once the tank stops tilting, then during any hold and return |
| poured_during_return_kg | mass poured from the step the tank is back RETURN_MARGIN (0.05 rad) from its largest tilt to the end: in the whole pour, what the return costs (0 where it never turns back) |
| q_l_abs_max | largest abs(q_l) over the horizon [rad] |
| residual_slosh | largest abs(q_l) from the task's success to the end of the horizon [rad] (successes only) |
| pouring_time_s | when the pour was over: the start of the settled window that made the success (successes only) |
| outflow_interruptions | how often outflow stopped and restarted |
| control_effort | int u3^2 dt over the horizon [N^2 m^2 s] |
| compute_ms | the controller's wall time per decision and env [ms]: its predict calls' total over (decisions x envs), the same for every episode of a batch |

:func:`summarize` gives each metric's mean over the episodes where it is defined, their count and a 95 %
interval: Wilson's for the 0/1 metrics of one run, else a bootstrap (:func:`bootstrap_ci`; over runs and the
scenarios they share when there are several runs).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from pour_env import observations, sim, task
from pour_env.config import PourConfig
from pour_env.env import PourEnv
from pour_env.vector import PourVectorEnv

SUCCESS_THRESHOLDS = {"success_2g": 0.002, "success_5g": 0.005, "success_10g": 0.010, "success_20g": 0.020}
"""Mass tolerances [kg] of the threshold successes (real-robot pouring reports mean errors of 4-38 ml)."""
METRICS = (
    "success",
    "success_final",
    *SUCCESS_THRESHOLDS,
    "mass_error_kg",
    "mass_error_pct",
    "overpour_kg",
    "success_not_final",
    "poured_after_success_kg",
    "poured_after_max_tilt_kg",
    "poured_during_return_kg",
    "q_l_abs_max",
    "residual_slosh",
    "pouring_time_s",
    "outflow_interruptions",
    "control_effort",
    "compute_ms",
)
SUCCESS_ONLY = ("success_not_final", "poured_after_success_kg", "residual_slosh", "pouring_time_s")
"""Metrics defined only in the episodes that succeed (NaN in the others): two controllers' values cover
different episodes (their counts ``n`` say how many)."""
BINARY = ("success", "success_final", *SUCCESS_THRESHOLDS, "success_not_final")
"""The 0/1 metrics: one run's interval is Wilson's score interval (a bootstrap undercovers a proportion)."""
EVAL_OVERPOUR_LIMIT = 1.0
"""The evaluation env's mass_tolerance [kg] (the largest allowed): it ends an episode only past 1 kg."""
CONTROLLER_KWARGS = ("frame_skip", "control_period", "n_substeps", "observation")
"""What a controller's own env arguments may set (how it acts and what it observes); the task and the
scenario family (randomisation, sensors, tolerances, time limit) are the same for every controller."""
PER_EPISODE = ("target_mass", "plant")
"""The recorded trajectories' (EpisodeBatch.traj) keys indexed by episode first; the others are steps x episodes."""
RETURN_MARGIN = 0.05
"""How far back from its largest tilt [rad] the tank must be for ``poured_during_return_kg`` to count: past the
slosh of the stop (a tank braking at its tilt oscillates by a few mrad), and well inside any return."""
CONFIDENCE = 0.95
N_RESAMPLES = 2000


class PolicyPredictor(Protocol):
    def predict(self, observation, state=None, episode_start=None, deterministic: bool = False): ...


@dataclass
class EpisodeBatch:
    """Per-episode metrics (arrays over episodes), the times ``t`` [s] of the steps and, with
    ``run_episodes(record=True)``, the recorded trajectories ``traj`` (else empty):

    | key | shape | meaning |
    |---|---|---|
    | q_t, q_l | steps x episodes | tank and liquid angle [rad], NaN after an episode's end |
    | poured_mass | steps x episodes | poured mass [kg], held after an episode's end |
    | w3 | steps x episodes | the command w3 [rad] held over the step that starts at t (the last one repeated) |
    | state | steps x episodes x sim.N_STATE | the full state rows (sim layout), NaN after an episode's end |
    | target_mass | episodes | the target [kg] |
    | plant | episodes x fields | the plant, ``PourParams.as_array()`` layout: ``PourParams(*plant[i])`` |

    An episode renders with ``pour_env.render.write_gif(PourParams(*traj["plant"][i]), t, traj["state"][:, i],
    traj["target_mass"][i], path)``.
    """

    metrics: dict[str, np.ndarray]
    t: np.ndarray
    traj: dict[str, np.ndarray] = field(default_factory=dict)


def run_episodes(
    controller: PolicyPredictor,
    seeds,
    env_kwargs: dict | PourConfig | None = None,
    options: list | None = None,
    record: bool = False,
) -> EpisodeBatch:
    """Run one episode per seed (scenario drawn by the env from that seed, or set by ``options[i]``) over the
    whole ``episode_time`` on the task ``env_kwargs`` (PourEnv's keyword arguments, or a PourConfig; its
    sensors included) in action_mode="w3", and score it (module docstring). ``record`` keeps the trajectories,
    full state rows included (:class:`EpisodeBatch`): about 120 bytes per step and episode, so only when asked."""
    config = env_kwargs if isinstance(env_kwargs, PourConfig) else PourConfig(**(env_kwargs or {}))
    if config.action_mode != "w3":
        config = config.replace(action_mode="w3", observation=None)
    seeds = [int(s) for s in seeds]
    n = len(seeds)
    venv = PourVectorEnv(n, config=config.replace(terminate_on_success=False, mass_tolerance=EVAL_OVERPOUR_LIMIT))
    obs, _ = venv.reset(seed=seeds)
    if options is not None:  # drawn from the same seed as without options, so only the given values change
        for i, opt in enumerate(options):
            if opt:
                venv.core.rngs[i] = np.random.default_rng(seeds[i])
                venv.core.seed_sensors([i], [seeds[i]])
                venv.reset_envs([i], opt)
        obs = venv.core.obs.copy()
    b = venv.core
    if hasattr(controller, "begin"):  # e.g. a gain-scheduled PID that reads the scenarios
        controller.begin(venv)
    poured = [b.poured()]
    settled = [np.zeros(n)]
    q_l = [b.X[:, sim.QL].copy()]
    h = [b.X[:, sim.HS].copy()]
    w3s, qts = [], [b.X[:, sim.QT].copy()]
    states = [b.X.copy()] if record else None
    alive = np.ones(n, dtype=bool)
    effort = np.zeros(n)
    state = None
    episode_start = np.ones(n, dtype=bool)
    compute, decisions = 0.0, 0
    for _ in range(venv.max_episode_steps):
        start = time.perf_counter()
        actions, state = controller.predict(obs, state=state, episode_start=episode_start, deterministic=True)
        compute += time.perf_counter() - start
        decisions += 1
        episode_start = np.zeros(n, dtype=bool)
        actions = np.asarray(actions, dtype=np.float64).reshape(n, 1)
        w3 = np.minimum(PourEnv.action_to_w3(np.clip(actions[:, 0], -1, 1)), config.w3_ceiling)
        w3s.append(np.where(alive, w3, np.nan))
        _, terminated, truncated = venv.step_raw(actions)
        obs = b.obs.copy()
        effort = np.where(alive, b.X[:, sim.EFFORT], effort)
        poured.append(np.where(alive, b.poured(), poured[-1]))
        settled.append(np.where(alive, b.E[:, task.E_SETTLED], 0.0))
        q_l.append(np.where(alive, b.X[:, sim.QL], np.nan))
        h.append(np.where(alive, b.X[:, sim.HS], h[-1]))
        qts.append(np.where(alive, b.X[:, sim.QT], np.nan))
        if record:
            states.append(np.where(alive[:, None], b.X, np.nan))
        alive &= ~(terminated | truncated)
        if not alive.any():
            break
    reached_end = ~(b.status == task.OVERPOUR) & ~(b.status == task.OUT_OF_DOMAIN)
    poured, settled, q_l, h, q_t = np.array(poured), np.array(settled), np.array(q_l), np.array(h), np.array(qts)
    t = config.step_time * np.arange(len(poured))
    target = b.targets.copy()
    err = poured - target[None, :]
    done = task.pour_over(settled, err, config.settle_time, config.mass_tolerance)
    success = done.any(axis=0)
    k = np.where(success, done.argmax(axis=0), len(t) - 1)  # the step of the task's success
    cols = np.arange(n)
    after = np.arange(len(t))[:, None] >= k[None, :]
    final = err[-1]
    k_tilt = np.nanargmin(q_t, axis=0)  # the largest tilt (q_t most negative)
    steps = np.arange(len(t))[:, None]
    back = (steps >= k_tilt[None, :]) & (q_t > q_t[k_tilt, cols][None, :] + RETURN_MARGIN)
    k_back = np.where(back.any(axis=0), back.argmax(axis=0), len(t) - 1)  # back RETURN_MARGIN from it

    def over_at_end(tol):  # the pour is over at the end of the horizon, within tol
        return (reached_end & task.pour_over(settled[-1], final, config.settle_time, tol)).astype(float)

    metrics = {
        "success": success.astype(float),
        "success_final": over_at_end(config.mass_tolerance),
        **{name: over_at_end(tol) for name, tol in SUCCESS_THRESHOLDS.items()},
        "mass_error_kg": np.abs(final),
        "mass_error_pct": 100 * np.abs(final) / target,
        "overpour_kg": np.maximum(final, 0.0),
        "success_not_final": np.where(success, np.abs(final) > config.mass_tolerance, np.nan),
        "poured_after_success_kg": np.where(success, poured[-1] - poured[k, cols], np.nan),
        "poured_after_max_tilt_kg": poured[-1] - poured[k_tilt, cols],
        "poured_during_return_kg": poured[-1] - poured[k_back, cols],
        "q_l_abs_max": np.nanmax(np.abs(q_l), axis=0),
        "residual_slosh": np.where(success, np.max(np.where(after, np.nan_to_num(np.abs(q_l)), 0.0), axis=0), np.nan),
        "pouring_time_s": np.where(success, t[k] - settled[k, cols], np.nan),
        "outflow_interruptions": outflow_interruptions(h).astype(float),
        "control_effort": effort,
        "compute_ms": np.full(n, 1e3 * compute / (decisions * n)),
    }
    traj = {}
    if record:
        traj = {
            "poured_mass": poured,
            "q_l": q_l,
            "q_t": q_t,
            "w3": np.array(w3s + [w3s[-1]]),
            "state": np.array(states),
            "target_mass": target,
            "plant": b.P.copy(),
        }
    venv.close()
    return EpisodeBatch(metrics, t, traj)


def wilson_ci(successes: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Wilson's score interval of a proportion ``successes / n`` ((nan, nan) when n is 0)."""
    if n == 0:
        return float("nan"), float("nan")
    from scipy.stats import binomtest

    ci = binomtest(successes, n).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def bootstrap_ci(runs, confidence: float = CONFIDENCE, n_resamples: int = N_RESAMPLES, seed: int = 0):
    """Percentile bootstrap interval of the mean of ``runs``: one array of episode values (NaN where undefined), or a
    list of per-run arrays over the same scenarios (run j's episode i is scenario i, as ``pour evaluate`` scores
    training seeds). One run: each resample draws its defined values with replacement. Several: each resample draws
    the runs with replacement and one set of scenarios with replacement, the same for every drawn run (the runs'
    errors share the scenario), and averages the defined values drawn; resampling each run's episodes on its own
    would count n runs x m episodes as independent where there are m scenarios. (nan, nan) when there is no value."""
    runs = [np.asarray(r, dtype=np.float64) for r in (runs if isinstance(runs, list) else [runs])]
    alpha = (1.0 - confidence) / 2
    rng = np.random.default_rng(seed)
    if len(runs) == 1:
        values = runs[0][np.isfinite(runs[0])]
        if not values.size:
            return float("nan"), float("nan")
        means = np.array([np.mean(values[rng.integers(0, values.size, values.size)]) for _ in range(n_resamples)])
    else:
        if len({r.size for r in runs}) > 1:
            raise ValueError(f"runs over the same scenarios have as many episodes each, got {[r.size for r in runs]}")
        table = np.array(runs)
        defined = np.isfinite(table)
        if not defined.any():
            return float("nan"), float("nan")
        values = np.where(defined, table, 0.0)
        n_runs, n_scenarios = table.shape
        means = np.empty(n_resamples)
        for b in range(n_resamples):
            cells = np.ix_(rng.integers(0, n_runs, n_runs), rng.integers(0, n_scenarios, n_scenarios))
            count = defined[cells].sum()
            means[b] = values[cells].sum() / count if count else np.nan
        means = means[np.isfinite(means)]
    lo, hi = np.quantile(means, [alpha, 1.0 - alpha])
    return float(lo), float(hi)


def summarize(metrics: dict[str, np.ndarray] | list[dict[str, np.ndarray]]) -> dict[str, dict[str, float]]:
    """Each metric's mean over the episodes where it is defined (``n`` of them), its standard deviation and
    95 % interval (``ci_low``, ``ci_high``): Wilson's for a 0/1 metric of one run, else the bootstrap's. A list
    of metric dicts (one per run over the same scenarios, e.g. training seeds) pools the episodes and resamples the
    runs and the scenarios they share (:func:`bootstrap_ci`)."""
    runs = metrics if isinstance(metrics, list) else [metrics]
    out = {}
    for k in runs[0]:
        values = [np.asarray(r[k], dtype=np.float64) for r in runs]
        pooled = np.concatenate(values)
        pooled = pooled[np.isfinite(pooled)]
        if k in BINARY and len(runs) == 1:
            lo, hi = wilson_ci(int(pooled.sum()), pooled.size)
        else:
            lo, hi = bootstrap_ci(values)
        mean = float(np.mean(pooled)) if pooled.size else float("nan")
        std = float(np.std(pooled)) if pooled.size else float("nan")
        out[k] = {"mean": mean, "std": std, "ci_low": lo, "ci_high": hi, "n": int(pooled.size)}
    return out


BEAT_MEASURES = {"success_final": 1, "pouring_time_s": -1, "q_l_abs_max": -1, "overpour_kg": -1}
"""The four measures on which one controller beats another (success at the end, pouring time, sloshing, over-pour),
each with the sign of a better value: +1 higher, -1 lower."""
MIN_PAIRS = 10
"""The fewest scenarios with a pair on which a difference can be called better: a percentile bootstrap of fewer
undercovers (one pair gives an interval of zero width)."""


def paired_differences(runs: list[dict[str, np.ndarray]], reference: dict[str, np.ndarray]) -> dict[str, dict]:
    """Per :data:`BEAT_MEASURES` measure, the mean of (run - reference) over the episodes of the same scenarios
    (each run's episode i against the reference's i) where both are defined (``n`` pairs, on ``scenarios`` of them;
    pouring time: where both succeeded) and its 95 % bootstrap interval (:func:`bootstrap_ci`: over runs and
    scenarios); ``better``: the interval lies entirely on the better side of 0, with pairs on MIN_PAIRS scenarios or
    more (no margin: any such difference).
    Pairing takes out what the scenario itself decides (the drawn initial slosh, most of max |q_l|), so it resolves
    differences that two unpaired intervals cannot."""
    out = {}
    for k, sign in BEAT_MEASURES.items():
        diffs = np.array(
            [np.asarray(r[k], dtype=np.float64) - np.asarray(reference[k], dtype=np.float64) for r in runs]
        )
        paired = np.isfinite(diffs)
        n_scenarios = int(paired.any(axis=0).sum())
        lo, hi = bootstrap_ci(list(diffs))
        better = n_scenarios >= MIN_PAIRS and (lo > 0 if sign > 0 else hi < 0)
        mean = float(np.mean(diffs[paired])) if paired.any() else float("nan")
        out[k] = {
            "mean": mean,
            "ci_low": lo,
            "ci_high": hi,
            "n": int(paired.sum()),
            "scenarios": n_scenarios,
            "better": better,
        }
    return out


EVAL_SEED0 = 1000
"""Evaluation scenarios are drawn from seeds EVAL_SEED0, EVAL_SEED0 + 1, ...: disjoint from training's
(``pour train --seed S`` seeds env i of its vector env with S + i, 0-31 for S = 0 and 32 envs, and its
EvalCallback's envs from S + 10,000). ``pour compare`` and ``pour evaluate`` both draw from them, so their
episodes are the same scenarios."""


def eval_seeds(n: int) -> range:
    """The first ``n`` evaluation seeds: EVAL_SEED0, ..., EVAL_SEED0 + n - 1."""
    return range(EVAL_SEED0, EVAL_SEED0 + n)


@dataclass
class Controller:
    """A named controller: ``make_policy()`` returns a fresh PolicyPredictor; ``env_kwargs`` are the
    Pour-v0 arguments it runs with (merged over the scenario's); ``privileged`` lists what it knows that a
    controller on a real robot would not (observations.LIQUID, PLANT; by default what its observation
    layout reveals); ``task`` the task it belongs to, if only one."""

    name: str
    make_policy: Callable[[], PolicyPredictor]
    env_kwargs: dict = field(default_factory=dict)
    description: str = ""
    privileged: list[str] | None = None
    task: str | None = None
    """The task (``PourConfig.task``) it was trained or designed for, where it acts only there (a trained run, the
    whole pour's controllers); None: scored on either (the paper's PID in the cycle's table never turns back)."""

    def __post_init__(self) -> None:
        other = sorted(set(self.env_kwargs) - set(CONTROLLER_KWARGS))
        if other:
            raise ValueError(
                f"Controller {self.name!r}: env_kwargs {other} would change the task; a controller may set only "
                f"{list(CONTROLLER_KWARGS)}"
            )
        if self.privileged is None:
            self.privileged = observations.privileged(self.env_kwargs.get("observation") or "measured")


def outflow_interruptions(h_s, axis: int = 0) -> np.ndarray | int:
    """How often outflow stopped and restarted, read off the level h_s [m] sampled once per agent step
    (along ``axis``): outflow is on over a period in which h_s fell; a restart is a period with outflow after
    one without (any stop of at least one period); the first start is not a restart.

    The metric ``outflow_interruptions`` of :func:`run_episodes` and of ``pour paper``; an int for a 1-D
    ``h_s``, else an array over the other axes.
    """
    falling = np.diff(np.asarray(h_s), axis=axis) < 0
    falling = np.moveaxis(falling, axis, 0)
    poured_before = np.cumsum(falling, axis=0) > 0
    n = (falling[1:] & ~falling[:-1] & poured_before[:-1]).sum(axis=0)
    return int(n) if np.ndim(n) == 0 else n

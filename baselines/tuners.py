"""Tuners for the PID gains f1 (P), f2 (D), f3 (I): the paper's metaheuristic, CMA-ES and differential evolution.

Every tuner minimises ``objective``, a callable on a population array (n, 3) -> (n,) costs
(``baselines.objective.PourObjective`` or any other), within the box [low, high]
(default ``pour_env.control.GAIN_LOW`` .. ``GAIN_HIGH``), scores each generation in one call,
stops once ``budget`` candidates have been scored, and is deterministic for a
fixed ``seed``. ``progress=True`` shows a tqdm bar (on stderr) over the budget.

* :func:`metaheuristic` - the paper's tuner (Koumboulis & Tzamtzi, the paper's ref. [9]),
  a Luus-Jaakola-style repeated random search: ``samples`` points are drawn uniformly
  in a hyperrectangle (clipped to the box); the rectangle is re-centred on the best
  point found so far (the best feasible one once any is feasible: every feasible cost
  is below every infeasible one) and shrunk by ``shrink`` after an iteration in which
  no sample improved on it. When it has shrunk below ``min_size`` of its initial size, a
  new pass starts from the best point with the initial size (the "repeated" search).
* :func:`cmaes` - ``cma.CMAEvolutionStrategy`` in coordinates normalised to [0, 1]^3
  (bounds handled by cma's BoundTransform), restarted from a random point while budget
  remains.
* :func:`de` - ``scipy.optimize.differential_evolution`` with ``vectorized=True``
  (so ``updating="deferred"``), no polishing.
* :func:`gradient` - Adam through batched, differentiable rollouts of the nonlinear model
  (``baselines.gradient``, torch: the ``diff`` extra), every iterate scored by the objective.

``time_limit`` [s] also stops a tuner once that much wall time has passed (after the generation
under way), for comparisons at equal wall time.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from pour_env.control import GAIN_HIGH, GAIN_LOW

METHODS = ("metaheuristic", "cmaes", "de", "gradient")
DEFAULT_BUDGET = 3000
"""Default number of candidates scored per run (a few seconds on the nonlinear model on 2 cores)."""
DEFAULT_GRADIENT_BUDGET = 320
"""The gradient tuner's default: 40 Adam steps of 8 starts (each differentiates 32 rollouts of 4 s)."""


@dataclass
class TuneResult:
    """What a tuner found: the best gains, their cost, and how much it took."""

    method: str
    gains: np.ndarray
    cost: float
    evaluations: int
    iterations: int
    wall_time_s: float
    history: list = field(default_factory=list)
    """Best cost after each iteration (generation)."""
    rollouts: int = 0
    """Rollouts simulated: the objective's (one per candidate) and any the tuner runs itself (the gradient
    tuner's torch rollouts, of ``details["torch_horizon_s"]`` each)."""
    details: dict = field(default_factory=dict)


class _Tracker:
    """Counts evaluations, keeps the best point, and drives the progress bar."""

    def __init__(self, objective, budget, method, progress, low, high, time_limit=None):
        if not (isinstance(budget, (int, np.integer)) and budget >= 1):
            raise ValueError(f"budget = {budget!r}: must be an integer >= 1")
        if time_limit is not None and not time_limit > 0:
            raise ValueError(f"time_limit = {time_limit!r}: must be > 0 [s]")
        self.time_limit = time_limit
        self.objective, self.budget, self.method = objective, int(budget), method
        self.low, self.high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
        if self.low.shape != (3,) or self.high.shape != (3,) or not np.all(self.low < self.high):
            raise ValueError("low and high must be 3 bounds with low < high")
        self.evaluations, self.iterations = 0, 0
        self.best_x, self.best_cost = None, np.inf
        self.history = []
        self.t0 = time.perf_counter()
        self.bar = None
        if progress:
            from tqdm import tqdm

            self.bar = tqdm(total=self.budget, desc=method, unit="eval", leave=True, dynamic_ncols=True)

    @property
    def remaining(self) -> int:
        if self.time_limit is not None and time.perf_counter() - self.t0 >= self.time_limit:
            return 0
        return self.budget - self.evaluations

    def __call__(self, X) -> np.ndarray:
        """Score a population (n, 3) in one objective call."""
        X = np.clip(np.asarray(X, dtype=np.float64).reshape(-1, 3), self.low, self.high)
        costs = np.asarray(self.objective(X), dtype=np.float64).reshape(len(X))
        costs = np.where(np.isfinite(costs), costs, np.inf)
        self.evaluations += len(X)
        self.iterations += 1
        j = int(np.argmin(costs))
        if costs[j] < self.best_cost:
            self.best_cost, self.best_x = float(costs[j]), X[j].copy()
        self.history.append(self.best_cost)
        if self.bar is not None:
            self.bar.update(len(X))
            self.bar.set_postfix(best=f"{self.best_cost:.4g}", refresh=False)
        return costs

    def result(self) -> TuneResult:
        if self.bar is not None:
            self.bar.close()
        return TuneResult(
            self.method,
            self.best_x.copy(),
            self.best_cost,
            self.evaluations,
            self.iterations,
            time.perf_counter() - self.t0,
            list(self.history),
            self.evaluations,
        )


def metaheuristic(
    objective: Callable[[np.ndarray], np.ndarray],
    budget: int = DEFAULT_BUDGET,
    seed: int = 0,
    samples: int = 20,
    shrink: float = 0.7,
    min_size: float = 1e-2,
    x0=None,
    low=GAIN_LOW,
    high=GAIN_HIGH,
    progress: bool = False,
    time_limit: float | None = None,
) -> TuneResult:
    """The paper's repeated random search in a shrinking, re-centred hyperrectangle (module docstring).

    The first rectangle is the whole box (centre ``x0``, default the box's centre, half-widths
    half the box), so the first iteration is a uniform sample of the box.
    """
    if not 0.0 < shrink < 1.0:
        raise ValueError(f"shrink = {shrink!r}: must be in (0, 1)")
    if not (isinstance(samples, (int, np.integer)) and samples >= 1):
        raise ValueError(f"samples = {samples!r}: must be an integer >= 1")
    f = _Tracker(objective, budget, "metaheuristic", progress, low, high, time_limit)
    rng = np.random.default_rng(seed)
    r0 = 0.5 * (f.high - f.low)
    first = 0.5 * (f.low + f.high) if x0 is None else np.clip(np.asarray(x0, dtype=np.float64), f.low, f.high)
    centre, r, pass_best = first.copy(), r0.copy(), np.inf
    while f.remaining > 0:
        n = min(samples, f.remaining)
        X = np.clip(centre + r * rng.uniform(-1.0, 1.0, (n, 3)), f.low, f.high)
        costs = f(X)
        j = int(np.argmin(costs))
        if costs[j] < pass_best:  # re-centre on the pass's best point
            pass_best, centre = float(costs[j]), X[j].copy()
        else:
            r = r * shrink
            if np.max(r / r0) < min_size:  # the pass has converged: start a new one on the whole box
                centre, r, pass_best = first.copy(), r0.copy(), np.inf
    return f.result()


def cmaes(
    objective: Callable[[np.ndarray], np.ndarray],
    budget: int = DEFAULT_BUDGET,
    seed: int = 0,
    popsize: int = 24,
    sigma0: float = 0.3,
    x0=None,
    low=GAIN_LOW,
    high=GAIN_HIGH,
    progress: bool = False,
    time_limit: float | None = None,
) -> TuneResult:
    """CMA-ES (``cma``) on the gains normalised to [0, 1]^3, one objective call per generation.

    Starts at ``x0`` (default the box's centre) with step ``sigma0`` (a fraction of the box);
    when cma stops before the budget is spent it restarts from a uniformly drawn point.
    cma seeds numpy's global generator from its ``seed`` option; the seeds here are derived
    from ``seed`` (cma treats 0 as "from the clock", so none is 0).
    """
    import cma

    f = _Tracker(objective, budget, "cmaes", progress, low, high, time_limit)
    span = f.high - f.low
    rng = np.random.default_rng(seed)
    start = np.full(3, 0.5) if x0 is None else (np.asarray(x0, dtype=np.float64) - f.low) / span
    while f.remaining > 0:
        opts = {
            "bounds": [0.0, 1.0],
            "popsize": popsize,
            "seed": int(rng.integers(1, 2**31 - 1)),
            "verbose": -9,
            "tolfun": 1e-9,
            "tolx": 1e-7,
        }
        es = cma.CMAEvolutionStrategy(np.clip(start, 0.0, 1.0).tolist(), sigma0, opts)
        while not es.stop() and f.remaining > 0:
            n = min(popsize, f.remaining)  # the last generation may be cut short by the budget
            U = [np.asarray(u, dtype=np.float64) for u in es.ask(n)]
            costs = f(f.low + np.clip(np.array(U), 0.0, 1.0) * span)
            if n < popsize:
                break
            es.tell(U, costs.tolist())
        start = rng.uniform(0.0, 1.0, 3)
    return f.result()


def de(
    objective: Callable[[np.ndarray], np.ndarray],
    budget: int = DEFAULT_BUDGET,
    seed: int = 0,
    popsize: int = 15,
    mutation=(0.5, 1.0),
    recombination: float = 0.7,
    strategy: str = "best1bin",
    low=GAIN_LOW,
    high=GAIN_HIGH,
    progress: bool = False,
    time_limit: float | None = None,
) -> TuneResult:
    """Differential evolution (scipy, ``vectorized=True``): ``popsize * 3`` members per generation and as
    many generations as the budget allows, so it scores ``popsize * 3 * (generations + 1)`` <= budget
    candidates (but at least two generations, 90 candidates with the default popsize)."""
    from scipy.optimize import differential_evolution

    f = _Tracker(objective, budget, "de", progress, low, high, time_limit)
    members = popsize * 3
    maxiter = max(1, f.budget // members - 1)

    def fun(x):  # vectorized: x has shape (3, S)
        return f(np.asarray(x).T)

    differential_evolution(
        fun,
        list(zip(f.low, f.high)),
        strategy=strategy,
        maxiter=maxiter,
        popsize=popsize,
        tol=0.0,
        atol=0.0,
        mutation=mutation,
        recombination=recombination,
        rng=seed,
        polish=False,
        callback=lambda *_: f.remaining <= 0,
        init="latinhypercube",
        updating="deferred",
        vectorized=True,
    )
    return f.result()


def gradient(
    objective,
    budget: int = DEFAULT_GRADIENT_BUDGET,
    seed: int = 0,
    low=GAIN_LOW,
    high=GAIN_HIGH,
    progress: bool = False,
    time_limit: float | None = None,
    **kwargs,
) -> TuneResult:
    """Adam through batched, differentiable torch rollouts (``baselines.gradient.descend``, its keywords in
    ``kwargs``); ``objective`` must be a ``PourObjective`` on the nonlinear model (its scenario and constraints
    define the surrogate)."""
    if getattr(objective, "model", None) != "nonlinear":
        raise ValueError("the gradient tuner descends the nonlinear model: use model nonlinear")
    try:
        import torch  # noqa: F401
    except ImportError:
        raise ValueError("the gradient tuner needs torch: pip install 'pour-env[diff]'") from None
    from baselines.gradient import descend

    f = _Tracker(objective, budget, "gradient", progress, low, high, time_limit)
    details = descend(objective, f, seed=seed, **kwargs)
    res = f.result()
    res.rollouts += details["torch_rollouts"]
    res.details = details
    return res


TUNERS = {"metaheuristic": metaheuristic, "cmaes": cmaes, "de": de, "gradient": gradient}


def tune(
    method: str, objective, budget: int | None = None, seed: int = 0, progress: bool = False, **kwargs
) -> TuneResult:
    """Run the tuner ``method`` (one of METHODS); ``budget`` defaults to :func:`default_budget`."""
    if method not in TUNERS:
        raise ValueError(f"method = {method!r}: must be one of {list(METHODS)}")
    budget = default_budget(method) if budget is None else budget
    return TUNERS[method](objective, budget=budget, seed=seed, progress=progress, **kwargs)


def default_budget(method: str) -> int:
    """Candidates scored by default: DEFAULT_GRADIENT_BUDGET for the gradient tuner, else DEFAULT_BUDGET."""
    return DEFAULT_GRADIENT_BUDGET if method == "gradient" else DEFAULT_BUDGET

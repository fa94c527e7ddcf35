"""Gradient-based tuning of the PID gains f1 (P), f2 (D) [s], f3 (I) [1/s] through batched, differentiable rollouts
(:mod:`pour_env.torch`), DiffTune-style.

The objective of ``baselines/objective.py`` (the settling time if the constraints hold, else a violation score)
is piecewise constant and has no useful gradient. Adam descends a smooth surrogate of it instead, and every
iterate is scored by the objective itself, so the result, its cost and its feasibility follow the same rules as
the other tuners' (``baselines.tuners``). The surrogate, per scenario, over the first ``horizon`` seconds of
the sampled-PID rollout (smoothed ratchet), at the samples t_k of the control period:

    L = mean_k (t_k / horizon) log(1 + e_k^2)                  e = (eta - eta*) / (band eta*)   (settle early)
      + W sum_k [relu(eta_k - eta* - tol / 2) / tol]^2                        (no excess outpouring)
      + W sum_k [eta_k < eta*] [relu(-deta_k) / DETA_SCALE]^2                 (outflow unbroken)
      + W sum_k [relu(abs(q_l,k) - 0.8 q_l_bound) / (0.1 q_l_bound)]^2      (bounded sloshing)

(tol, band and q_l_bound are the objective's; the logarithm saturates the start's large errors, which no gain
removes quickly; the overshoot and slosh penalties start inside the feasible set), averaged over the
objective's scenario and ``n_scenarios - 1`` plants drawn around it (viscosity and tank mass from
``pour_env.scenarios.DEFAULT_RANGES``; target, level and initial rates fixed: drawn initial rates that start
with eta falling make an unbroken stream impossible and pull the descent away from the objective's scenario).
``starts`` descents run side by side in the batch, the paper's gains and uniform draws in the box, on the gains
normalised to [0, 1]^3: Adam on the logarithm of the surrogate (it spans decades), a cosine-annealed step,
projected back into the box after each step.
"""

from __future__ import annotations

import numpy as np

from baselines.objective import PourObjective
from pour_env import scenarios, sim
from pour_env.control import PAPER_GAINS

HORIZON = 4.0
"""Simulated time of the surrogate's rollouts [s]: the good gains settle within 1-2 s."""
PENALTY = 1.0
"""W: weight of the constraints' squared violations against the tracking term."""
DETA_SCALE = 1e-4
"""eta_dot deficit [rad/s] that counts as one unit of the surrogate's penalty."""
RANDOM_KEYS = ("c_scale", "m_t_scale")
"""Scenario keys the surrogate's extra scenarios draw (from DEFAULT_RANGES)."""


def surrogate(X, eta_target, objective: PourObjective, horizon: float):
    """The surrogate loss (module docstring) of every rollout in X (n + 1, B, 11) with targets eta_target (B,)."""
    import torch

    relu = torch.relu
    eta = X[1:, :, sim.QL] - X[1:, :, sim.QT]
    deta = X[1:, :, sim.DQL] - X[1:, :, sim.DQT]
    ql = X[1:, :, sim.QL].abs()
    n = eta.shape[0]
    t = torch.arange(1, n + 1, dtype=X.dtype, device=X.device)[:, None] * objective.control_period
    e = (eta - eta_target) / (objective.band * eta_target)
    tol, bound = objective.overshoot_tol, objective.q_l_bound
    over = relu(eta - eta_target - tol / 2) / tol
    broken = (eta < eta_target) * relu(-deta) / DETA_SCALE
    slosh = relu(ql - 0.8 * bound) / (0.1 * bound)
    return (t / horizon * torch.log1p(e**2)).mean(0) + PENALTY * (over**2 + broken**2 + slosh**2).sum(0)


def descend(
    objective: PourObjective,
    tracker,
    seed: int = 0,
    starts: int = 8,
    n_scenarios: int = 4,
    lr: float = 0.05,
    horizon: float = HORIZON,
    device=None,
    compile: bool = True,
) -> dict:
    """Adam on the surrogate from ``starts`` points at once (module docstring) until ``tracker`` (a
    ``baselines.tuners`` tracker: the objective, the budget of scored candidates, the box) is spent; each
    iteration scores the ``starts`` iterates with the objective. ``compile``: the rollouts' RK4 step through
    torch.compile (``pour_env.torch.rollout``). Returns the torch rollouts' count and horizon, and the
    surrogate of every start at every iteration."""
    import torch

    from pour_env import torch as pt

    if not (isinstance(starts, int) and starts >= 1 and isinstance(n_scenarios, int) and n_scenarios >= 1):
        raise ValueError(f"starts = {starts!r}, n_scenarios = {n_scenarios!r}: must be integers >= 1")
    if not (lr > 0 and horizon > 0):
        raise ValueError(f"lr = {lr!r}, horizon = {horizon!r}: must be > 0")
    f = tracker
    rng = np.random.default_rng(seed)
    base = objective.scenario
    fixed = {k: v for k, v in base.values.items() if k not in RANDOM_KEYS}
    ranges = {k: scenarios.DEFAULT_RANGES[k] for k in RANDOM_KEYS}
    scs = [base] + [scenarios.sample(rng, ranges, fixed) for _ in range(n_scenarios - 1)]
    S, N = starts, len(scs)
    per_scenario = [
        np.stack(a)
        for a in zip(
            *[(s.x0, sim.controller_row(s.nominal, s.q_dt), s.plant.as_array(), s.nominal.as_array()) for s in scs]
        )
    ]  # row start * N + scenario: every start on every scenario
    x0, K0, P, Pc = (torch.tensor(np.tile(a, (S, 1)), device=device) for a in per_scenario)
    eta_target = -K0[:, sim.K_QDT]
    low, span = (torch.tensor(v, device=device) for v in (f.low, f.high - f.low))
    u0 = rng.uniform(0.0, 1.0, (S, 3))
    u0[0] = (np.asarray(PAPER_GAINS) - f.low) / (f.high - f.low)
    u = torch.tensor(np.clip(u0, 0.0, 1.0), device=device, requires_grad=True)
    opt = torch.optim.Adam([u], lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, f.budget // S), eta_min=lr / 10)
    n_steps = int(round(horizon / objective.control_period))
    rollouts, losses = 0, []
    while f.remaining > 0:
        gains = low + span * u
        K = torch.cat([K0[:, : sim.K_F1], gains.repeat_interleave(N, dim=0)], dim=1)
        X = pt.rollout(x0, K, P, Pc, n_steps=n_steps, dt=objective.control_period, ratchet="smooth", compile=compile)
        loss = surrogate(X, eta_target, objective, horizon).reshape(S, N).mean(1)
        rollouts += S * N
        losses.append(loss.detach().cpu().tolist())
        f(gains.detach().cpu().numpy()[: f.remaining])
        opt.zero_grad()
        torch.log(loss).sum().backward()  # the surrogate spans decades: descend its logarithm
        u.grad = torch.nan_to_num(u.grad, nan=0.0)
        opt.step()
        sched.step()
        with torch.no_grad():
            u.clamp_(0.0, 1.0)
    return {"torch_rollouts": rollouts, "torch_horizon_s": horizon, "starts": S, "scenarios": N, "surrogate": losses}

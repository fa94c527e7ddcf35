"""Batched, differentiable rollouts of the closed loop (7)+(8)+(9) in torch: float64, on any device.

One source of truth. The rates of an RK stage are :func:`pour_env.sim._rhs_sc` itself, retraced by
:func:`pour_env.backends.retrace` onto torch tensors: the same Python source the numba kernels compile,
and through it the code objects of ``_generated.py`` (the sympy Euler-Lagrange terms, regenerated and
diffed by ``tests/test_derivation.py``), law (8), the PID (9), eqs. (1)-(5) and the implicit solve. The
outflow rule (:func:`pour_env.sim.outflow_on`), the peak test and the Hermite peak of the ratchet
(``sim.peak_inside``, ``sim._hermite_peak``) are retraced the same way. What is written here is only the
bookkeeping the numba kernels do with Python branches: the RK4 loop, the stage's level
min(h_prev, rim), the ratchet's choice between the peak and the endpoint, the sampled PID's clip and
integrator. Sine and cosine are the kernels' own (``model.sincos``, retraced), not torch's: a state at the
rim (every scenario starts there) compares with the level as in the kernels, ulp for ulp. A test holds the rollouts to the numba path to 1e-9 rad and checks that the torch path runs
``_generated``'s code objects.

Every env is a column: x0 (B, 11), K (B, 9), P and Pc (B, 19) in ``sim``'s layouts; any of them (and the
gains in K) may require grad. ``ratchet="exact"`` is the simulator's hybrid model; ``ratchet="smooth"``
replaces its three switches by smooth ones of sharpness ``level_sharpness`` [1/m] and
``rate_sharpness`` [s/rad] (docs/MODEL.md, "The smoothed ratchet"), for useful gradients through the
outflow switch. Needs torch (the ``diff`` extra); nothing in the core imports this module.
"""

from __future__ import annotations

import functools

import torch

from pour_env import backends, sim
from pour_env.control import W3_RANGE, pid_w3
from pour_env.model import I_HS0, I_HT, I_RT, rim_level_sc, sincos
from pour_env.params import pendulum_length, rim_level_tan

RATCHETS = ("exact", "smooth")
LEVEL_SHARPNESS = 1e5
"""Default sharpness of the smoothed ratchet in the level's margin to the rim [1/m]: the soft minimum is
0.007 mm below the hard one where they meet, 0.88 of the pouring weight at 0.02 mm past the rim."""
RATE_SHARPNESS = 200.0
"""Default sharpness of the smoothed outflow rule in deta/dt [s/rad]: weight 0.88 at 0.01 rad/s."""

_LIB = backends.namespace(torch, torch.where)
TORCH = {**_LIB, "sincos": backends.retrace(sincos, _LIB)}
"""The rebinding: torch's functions, and the kernels' own sine and cosine (``model.sincos``), so that a state at
the rim compares with the level as it does in the kernels."""
_rhs = backends.retrace(sim._rhs_sc, TORCH)
_outflow_on = backends.retrace(sim.outflow_on, TORCH)
_peak_inside = backends.retrace(sim.peak_inside, TORCH)
_hermite_peak = backends.retrace(sim._hermite_peak, TORCH)
_rim_at = backends.retrace(sim._rim_at, TORCH)
_rim_tan = backends.retrace(rim_level_tan, TORCH)
_pendulum_length = backends.retrace(pendulum_length, TORCH)
_pid_w3 = backends.retrace(pid_w3, TORCH)
_rim_sc = backends.retrace(rim_level_sc, TORCH)
_sincos = TORCH["sincos"]
_N_STAGE = sim.N_RATES - 1
"""A stage's state: q, dq and z (the effort and h_s are not inputs of the rates)."""


def _soft_min(a, b, k):
    """min(a, b) smoothed with sharpness k: a - softplus(k (a - b)) / k (below both, by log 2 / k where they meet)."""
    return a - torch.nn.functional.softplus(a - b, beta=k)


def _stage(x, c, rate, dt_sub, h_prev, w3, K, P, Pc, lp0c, smooth):
    """The rates of one RK stage at x + c dt_sub rate, with the outflow mode from the stage's own state (as
    ``sim._stage``)."""
    q1, q2, qt, ql, dq1, dq2, dqt, dql, z = (x[j] + c * dt_sub * rate[j] for j in range(_N_STAGE))
    s1, c1 = _sincos(q1)
    s12, c12 = _sincos(q1 + q2)
    st, ct = _sincos(qt)
    sl, cl = _sincos(ql)
    rim, dh_deta, d2h_deta2 = _rim_sc(sl, cl, st, ct, P[I_RT], P[I_HT])
    if smooth:
        lk, rk = smooth
        weight = torch.sigmoid(rk * (dql - dqt)) * torch.sigmoid(lk * (h_prev - rim))
        h_s = _soft_min(h_prev, rim, lk)
        dh_deta, d2h_deta2 = weight * dh_deta, weight * d2h_deta2
    else:  # (7b) or (7c); (7c) is (7b) with the rim's slopes zero, which makes the level rate and beta zero
        pouring = _outflow_on(dql, dqt, rim, h_prev)
        h_s = torch.where(rim < h_prev, rim, h_prev)
        dh_deta, d2h_deta2 = torch.where(pouring, dh_deta, 0.0), torch.where(pouring, d2h_deta2, 0.0)
    lp, dlp_dh, d2lp_dh2 = _pendulum_length(h_s, P[I_RT])
    rates = _rhs(
        s1, c1, s12, c12, st, ct, sl, cl, q1, q2, qt, dq1, dq2, dqt, dql, z, h_s, lp, dlp_dh, d2lp_dh2,
        True, dh_deta, d2h_deta2, w3, sim.HOLD_W3, K, P, Pc, lp0c,
    )  # fmt: skip
    return rates[: sim.N_RATES]


def _ratchet(x, y, dt_sub, R, h_t, smooth):
    """The level after the step x -> y (state tuples): h_s lowered to the rim level of the largest eta reached, at
    the step's end or at eta's peak inside it (as ``sim.rk4_finish``)."""
    eta1, deta0, deta1 = y[sim.QL] - y[sim.QT], x[sim.DQL] - x[sim.DQT], y[sim.DQL] - y[sim.DQT]
    inside = _peak_inside(deta0, deta1)
    # rows without a peak inside get a harmless stand-in (rates +1, -1) so their unused branch has finite gradients
    peak = _hermite_peak(
        x[sim.QL] - x[sim.QT], torch.where(inside, deta0, 1.0), eta1, torch.where(inside, deta1, -1.0), dt_sub
    )
    peaked = inside & (peak > eta1)
    sp, cp = _sincos(peak)
    rim = torch.where(peaked, _rim_tan(sp / cp, R, h_t)[0], _rim_at(y[sim.QL], y[sim.QT], R, h_t))
    return _soft_min(x[sim.HS], rim, smooth[0]) if smooth else torch.minimum(x[sim.HS], rim)


def _rk4(x, dt_sub, w3, K, P, Pc, lp0c, smooth):
    """One RK4 step of dt_sub [s] with w3 [rad] held, then the ratchet (``sim._rk4``)."""
    h_prev = x[sim.HS]
    zero = (0.0,) * sim.N_RATES
    r1 = _stage(x, 0.0, zero, dt_sub, h_prev, w3, K, P, Pc, lp0c, smooth)
    r2 = _stage(x, 0.5, r1, dt_sub, h_prev, w3, K, P, Pc, lp0c, smooth)
    r3 = _stage(x, 0.5, r2, dt_sub, h_prev, w3, K, P, Pc, lp0c, smooth)
    r4 = _stage(x, 1.0, r3, dt_sub, h_prev, w3, K, P, Pc, lp0c, smooth)
    w = dt_sub / 6.0
    integrated = [j for j in range(sim.N_STATE) if j != sim.HS]
    y = list(x)
    for r, j in enumerate(integrated):
        y[j] = x[j] + w * (r1[r] + 2.0 * r2[r] + 2.0 * r3[r] + r4[r])
    y[sim.HS] = _ratchet(x, y, dt_sub, P[I_RT], P[I_HT], smooth)
    return tuple(y)


@functools.cache
def _compiled_rk4():
    """:func:`_rk4` through torch.compile, made once per process (it recompiles for new shapes or ratchets)."""
    return torch.compile(_rk4, dynamic=False)


def _columns(a, n: int, name: str, device):
    t = torch.as_tensor(a, dtype=torch.float64, device=device)
    if t.ndim != 2 or t.shape[1] != n:
        raise ValueError(f"{name} must have shape (B, {n}), got {tuple(t.shape)}")
    return t.T


def rollout(
    x0,
    K,
    P,
    Pc=None,
    n_steps: int = 1500,
    dt: float = 0.01,
    n_sub: int = 1,
    w3_range=W3_RANGE,
    ratchet: str = "exact",
    level_sharpness: float = LEVEL_SHARPNESS,
    rate_sharpness: float = RATE_SHARPNESS,
    device=None,
    compile: bool = False,
) -> torch.Tensor:
    """B envs under the sampled PID (9) for ``n_steps`` control periods of dt [s] (n_sub RK4 substeps each, w3
    clipped to ``w3_range`` [rad] and held, then z += dt e), as ``task``'s PID rollouts and ``baselines.objective``
    run them. x0 (B, 11), K (B, 9), P and Pc (B, 19, default P) in ``sim``'s layouts, arrays or tensors (their
    autograd graph is kept). Returns the states at the samples, (n_steps + 1, B, 11), float64 on ``device``
    (default: that of a tensor argument, else the CPU). ``compile=True`` runs the RK4 step through
    ``torch.compile``: minutes of compilation (forward and backward; torch caches it on disk), then on the CPU an
    order of magnitude fewer seconds per step, for long optimisations (the same numbers)."""
    if ratchet not in RATCHETS:
        raise ValueError(f"ratchet = {ratchet!r}: must be one of {list(RATCHETS)}")
    if not (level_sharpness > 0 and rate_sharpness > 0):
        raise ValueError(f"sharpness must be > 0, got level {level_sharpness!r}, rate {rate_sharpness!r}")
    if device is None:
        device = next((a.device for a in (x0, K, P, Pc) if isinstance(a, torch.Tensor)), "cpu")
    X = _columns(x0, sim.N_STATE, "x0", device)
    K = _columns(K, sim.N_CTRL, "K", device)
    P = _columns(P, sim.N_PARAMS, "P", device)
    Pc = P if Pc is None else _columns(Pc, sim.N_PARAMS, "Pc", device)
    smooth = (float(level_sharpness), float(rate_sharpness)) if ratchet == "smooth" else None
    lo, hi = w3_range
    dt_sub = dt / n_sub
    lp0c = _pendulum_length(Pc[I_HS0], Pc[I_RT])[0]
    step = _compiled_rk4() if compile else _rk4
    x = tuple(X)
    out = [torch.stack(x, dim=1)]
    for _ in range(n_steps):
        qdt = K[sim.K_QDT]
        w3 = _pid_w3(x[sim.QT], x[sim.DQT], x[sim.Z], qdt, K[sim.K_W3OP], K[sim.K_F1], K[sim.K_F2], K[sim.K_F3])
        w3 = torch.clamp(w3, lo, hi)
        e = qdt - x[sim.QT]
        for _ in range(n_sub):
            x = step(x, dt_sub, w3, K, P, Pc, lp0c, smooth)
        x = x[: sim.Z] + (x[sim.Z] + dt * e,) + x[sim.Z + 1 :]
        out.append(torch.stack(x, dim=1))
    return torch.stack(out)

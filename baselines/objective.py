"""The constrained tuning problem for the PID gains f1 (P), f2 (D) [s], f3 (I) [1/s] of eq. (9), and its scoring.

The paper tunes (9) by "an optimization under constraints problem" defined in the
authors' reference [8], which is not available. This module defines one from the
design requirements I-III of the paper's Section 2.3 (the project decides how). A
candidate is scored by simulating a pouring scenario (default: the paper's
Section 4, target 0.3655 kg) on one of two models:

* ``model="linear"`` (what the paper's tuner does): the LTI closed loop
  ``pour_env.linear.linearize(gains)`` around the operating point (tank at
  q_t = -eta_c0, level h_s0, surface level, at rest, no outflow), continuous PID,
  driven by the step of the command q_dt from -eta_c0 to the target, **from rest**
  at the operating point. It is discretised exactly (zero-order hold is exact for
  a step) by the matrix exponential of [[A, B], [0, 0]] T at the control period T
  (a compiled scaling-and-squaring Taylor expm, equal to ``scipy.linalg.expm`` to
  1e-11; scipy's goes through threaded BLAS, which is ms per 10x10 matrix on a busy
  2-core machine) and sampled there. ``linear_start="scenario"`` starts it from the
  scenario's initial rates instead (deviations from the operating point), which tells
  the effect of the linearisation from that of the initial state. The level is frozen, so "outflow" is read off eta: liquid pours whenever eta
  exceeds its running maximum (the ratchet of docs/MODEL.md, to first order).
* ``model="nonlinear"``: the hybrid model of the env with the sampled PID, exactly
  as Pour-v0 runs it (10 ms period, one RK4 step, w3 clipped to ``W3_RANGE``,
  z += T e after each sample), from the scenario's initial state (q_t = -eta_c0,
  dq_t = -pi/12, dq_l = -pi/16 rad/s: liquid already pouring). A population is
  simulated in one compiled, threaded call (:func:`_nonlinear_metrics`).

Both record, at every control sample t_k = k T up to the horizon (15 s):

| metric | definition |
|---|---|
| settling time t_s | the time after which abs(eta - eta*) <= 2 % eta* up to the horizon: the crossing of the band, interpolated linearly between the last sample outside it and the next (inf if the last sample is outside); ``baselines.metrics.settling_time``, computed online |
| overshoot | max_k eta_k - eta* [rad] |
| outflow eta_dot min | min of eta_dot over the samples from the start of pouring up to (excluding) the last control period with outflow (+inf if nothing pours) |
| outflow interruptions | how often outflow stopped and restarted: a control period with outflow after one without (``pour_env.evaluation.outflow_interruptions``, which ``pour compare`` and ``pour paper`` report, computed online; outflow already on at t = 0, which the level alone does not show, counts as the first start) |
| broken-stream restarts | the stricter count the constraint below is about: restarts of outflow after eta fell faster than ``ETA_DOT_TOL`` since the last outflow |
| q_l max | max_k abs(q_l) [rad] |
| stable | every eigenvalue of the linearisation has Re < 0 (both models); nonlinear also: the state stays in the model's domain (``pour_env.task.in_domain``) |

eta* = -q_dt is the target of eta = q_l - q_t: the critical angle at the level
that leaves the target poured (q_l = 0 at rest).

**The problem.** Minimise the pouring time t_s (requirement I) subject to

1. no excess outpouring (II): overshoot <= ``OVERSHOOT_TOL`` = 1e-4 rad. Outflow is a
   ratchet, so the largest eta sets the poured mass; 1e-4 rad is 0.2 g at the paper's
   target (dm/deta = 2.03 kg/rad there), 1/25 of the env's 5 g mass tolerance;
2. uninterrupted outflow (II, III): outflow eta_dot min >= -``ETA_DOT_TOL`` (1e-6 rad/s,
   a numerical zero). A sample with eta_dot < 0 counts only if outflow resumes later:
   eta falling after the last pour is the end of pouring, not an interruption;
   eta_dot < 0 followed by more outflow is a stream that broke and restarted;
3. bounded sloshing (III): q_l max <= ``Q_L_BOUND`` = 0.05 rad (the env's ``q_l_ref``);
4. closed-loop stability (as above) and settling within the horizon.

**Cost.** ``cost = t_s`` [s] if feasible, else ``INFEASIBLE_COST`` (100, above any
horizon) plus the sum of the normalised violations, each capped at ``VIOLATION_CAP``
(10): overshoot excess / 0.01 rad, eta_dot deficit / 0.1 rad/s, slosh excess /
``Q_L_BOUND``, 1 if not settled, 10 if unstable. Every feasible point beats every
infeasible one, and among infeasible points the less violating wins, so one scalar
serves random search, CMA-ES and DE alike.

**The paper's gains under this objective** (paper scenario, 15 s horizon):

* linear model: feasible, t_s = 5.30 s; the step response from rest has eta_dot >= 0
  throughout, which is the paper's Fig. 9 claim;
* nonlinear model: infeasible. t_s = 5.73 s and no overshoot, but the controller
  brakes the initially falling tank within 10 ms (docs/MODEL.md), eta_dot falls to
  -0.14 rad/s, and the sloshing then makes outflow stop and resume 7 times. The
  initial dip comes from the scenario's initial rates, not from the nonlinearity:
  the same linearisation started from those rates (``linear_start="scenario"``) dips to
  -0.12 rad/s, with 6 broken-stream restarts and t_s = 5.39 s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from baselines.metrics import SETTLING_BAND, band_crossing_fraction
from baselines.policy import GAIN_LABELS
from pour_env import linear, scenarios, sim, task
from pour_env.control import GAIN_HIGH, GAIN_LOW, PAPER_GAINS, W3_RANGE
from pour_env.model import I_HT, I_RT
from pour_env.params import rim_level
from pour_env.sim import DQL, DQT, HOLD_W3, HS, QL, QT, Z, advance_one, pid_integrate, pid_sample

MODELS = ("linear", "nonlinear")
LINEAR_STARTS = ("rest", "scenario")
"""Initial state of the linear model's response: at rest at the operating point (the paper's tuner), or
the scenario's initial rates (dq_t, dq_l) as deviations (to tell the linearisation from the start)."""
HORIZON = 15.0
"""Simulated time [s] (Pour-v0's episode length)."""
CONTROL_PERIOD = 0.01
"""Sampling period [s] of the scoring (Pour-v0's control period)."""
OVERSHOOT_TOL = 1e-4
"""Allowed overshoot of eta above its target [rad] (0.2 g of excess liquid at the paper's target)."""
ETA_DOT_TOL = 1e-6
"""Allowed eta_dot below zero while pouring [rad/s]: a numerical zero."""
Q_L_BOUND = 0.05
"""Sloshing bound on abs(q_l) [rad] (2.9 deg; Pour-v0's q_l_ref)."""
INFEASIBLE_COST = 100.0
"""Base cost of an infeasible candidate [s]; larger than any settling time within the horizon."""
VIOLATION_CAP = 10.0
"""Each normalised violation is capped here, so the cost of any candidate is finite."""
OVERSHOOT_SCALE = 0.01
"""Overshoot [rad] that counts as one unit of violation."""
ETA_DOT_SCALE = 0.1
"""eta_dot deficit [rad/s] that counts as one unit of violation."""
UNSETTLED_VIOLATION = 1.0
UNSTABLE_VIOLATION = 10.0

N_METRICS = 9
(M_OK, M_SETTLE, M_ETA_MAX, M_FLOW_DOT_MIN, M_BROKEN_RESTARTS, M_QL_MAX, M_ETA_END, M_ETA_DOT_MIN, M_INTERRUPTIONS) = (
    range(N_METRICS)
)
"""Columns of the kernels' metric rows: in domain (1/0), settling time [s], max eta [rad], outflow eta_dot min
[rad/s], broken-stream restarts, max abs(q_l) [rad], final eta [rad], min eta_dot over all samples [rad/s],
outflow interruptions (both counts as in the module docstring's table)."""

# indices of the linear model's state (pour_env.linear.STATE_NAMES)
_LQT, _LQL, _LDQT, _LDQL = (linear.STATE_NAMES.index(n) for n in ("q_t", "q_l", "dq_t", "dq_l"))


@njit(cache=True)
def _record(k, eta, eta_dot, ql, fell, eta_tgt, band, m, st):
    """Fold the sample at step k (after the step) into the metric row m; st = [pending, poured, flowing,
    last sample outside the band, its distance from the target, the next sample's distance].

    pending: min eta_dot since the last outflow; it is committed to M_FLOW_DOT_MIN when outflow
    resumes, so only samples followed by more outflow count (see the module docstring).
    """
    if fell:
        if st[1] > 0.0:
            m[M_FLOW_DOT_MIN] = min(m[M_FLOW_DOT_MIN], st[0])
            if st[2] == 0.0:
                m[M_INTERRUPTIONS] += 1.0
                if st[0] < -ETA_DOT_TOL:
                    m[M_BROKEN_RESTARTS] += 1.0
        st[0] = math.inf
        st[1] = 1.0
    st[2] = 1.0 if fell else 0.0
    st[0] = min(st[0], eta_dot)
    m[M_ETA_DOT_MIN] = min(m[M_ETA_DOT_MIN], eta_dot)
    d = abs(eta - eta_tgt)
    if d > band * eta_tgt:
        st[3] = k
        st[4] = d
        st[5] = math.nan
    elif math.isnan(st[5]):
        st[5] = d
    m[M_ETA_MAX] = max(m[M_ETA_MAX], eta)
    m[M_QL_MAX] = max(m[M_QL_MAX], abs(ql))
    m[M_ETA_END] = eta


@njit(cache=True)
def _start(eta, eta_dot, ql, pouring, eta_tgt, band, m, st):
    m[M_OK] = 1.0
    m[M_FLOW_DOT_MIN] = math.inf
    m[M_BROKEN_RESTARTS] = 0.0
    m[M_INTERRUPTIONS] = 0.0
    m[M_ETA_MAX] = eta
    m[M_ETA_DOT_MIN] = eta_dot
    m[M_QL_MAX] = abs(ql)
    m[M_ETA_END] = eta
    st[0] = eta_dot
    st[1] = 1.0 if pouring else 0.0
    st[2] = st[1]
    d = abs(eta - eta_tgt)
    st[3] = 0.0 if d > band * eta_tgt else -1.0
    st[4] = d
    st[5] = math.nan


@njit(cache=True)
def _finish(n_steps, dt, band_abs, m, st):
    """Settling time, as ``baselines.metrics.settling_time`` reads it off the samples: the band crossing
    interpolated between the last sample outside the band and the next one."""
    if st[3] >= n_steps:
        m[M_SETTLE] = math.inf
    elif st[3] < 0.0:
        m[M_SETTLE] = 0.0
    else:
        m[M_SETTLE] = (st[3] + band_crossing_fraction(st[4], st[5], band_abs)) * dt


@njit(cache=True)
def _nonlinear_row(X, i, K, P, Pc, dt, n_sub, n_steps, eta_tgt, band, w3_lo, w3_hi, m):
    """Run row i of X under the sampled PID (9) (gains in K[i]) for n_steps control periods of dt [s], as
    Pour-v0's pid_gains rollouts do (``pour_env.task``, without the reward), recording the metrics into m online.
    A row that leaves the model's domain stops there with M_OK = 0."""
    st = np.zeros(6)
    rim = rim_level(X[i, QL] - X[i, QT], P[i, I_RT], P[i, I_HT])[0]
    pouring = X[i, DQL] > X[i, DQT] and rim <= X[i, HS]
    _start(X[i, QL] - X[i, QT], X[i, DQL] - X[i, DQT], X[i, QL], pouring, eta_tgt, band, m, st)
    for k in range(1, n_steps + 1):
        h = X[i, HS]
        w3, e = pid_sample(X, i, K, w3_lo, w3_hi)
        advance_one(X, i, w3, HOLD_W3, K, P, Pc, dt, n_sub)
        pid_integrate(X, i, e, dt)
        if not task.in_domain(X, i, P[i]):
            m[M_OK] = 0.0
            st[3] = n_steps
            break
        _record(k, X[i, QL] - X[i, QT], X[i, DQL] - X[i, DQT], X[i, QL], X[i, HS] < h, eta_tgt, band, m, st)
    _finish(n_steps, dt, band * eta_tgt, m, st)


@njit(cache=True, parallel=True)
def _nonlinear_metrics(X, K, P, Pc, dt, n_sub, n_steps, eta_tgt, band, w3_lo, w3_hi):
    """:func:`_nonlinear_row` for every row (a population), spread over threads. Returns (n, N_METRICS)."""
    out = np.zeros((X.shape[0], N_METRICS))
    for i in prange(X.shape[0]):
        _nonlinear_row(X, i, K, P, Pc, dt, n_sub, n_steps, eta_tgt, band, w3_lo, w3_hi, out[i])
    return out


@njit(cache=True)
def _linear_row(A, B, i, du, x0, pouring, x_op_eta, n_steps, dt, eta_tgt, band, m):
    """Response of row i's LTI loop (A[i], B[i]) to the command step du [rad] from the deviation x0
    (pouring: whether outflow is on at t = 0), exactly discretised at dt [s]: x_{k+1} = Ad x_k + bd
    (eta = x_op_eta + q_l - q_t). Same metrics as :func:`_nonlinear_row`; outflow is eta above its
    running maximum."""
    nx = B.shape[1]
    M = np.zeros((nx + 1, nx + 1))
    for r in range(nx):
        for c in range(nx):
            M[r, c] = A[i, r, c] * dt
        M[r, nx] = B[i, r] * dt
    E = _expm(M)
    st = np.zeros(6)
    x = x0.copy()
    y = np.zeros(nx)
    eta_run = x_op_eta + x[_LQL] - x[_LQT]
    _start(eta_run, x[_LDQL] - x[_LDQT], x[_LQL], pouring, eta_tgt, band, m, st)
    for k in range(1, n_steps + 1):
        for r in range(nx):
            acc = E[r, nx] * du
            for c in range(nx):
                acc += E[r, c] * x[c]
            y[r] = acc
        x[:] = y
        eta = x_op_eta + x[_LQL] - x[_LQT]
        if not (math.isfinite(eta) and abs(eta) < 1e6):
            m[M_OK] = 0.0
            st[3] = n_steps
            break
        fell = eta > eta_run
        if fell:
            eta_run = eta
        _record(k, eta, x[_LDQL] - x[_LDQT], x[_LQL], fell, eta_tgt, band, m, st)
    _finish(n_steps, dt, band * eta_tgt, m, st)


@njit(cache=True)
def _linear_metrics_serial(A, B, du, x0, pouring, x_op_eta, n_steps, dt, eta_tgt, band):
    out = np.zeros((B.shape[0], N_METRICS))
    for i in range(B.shape[0]):
        _linear_row(A, B, i, du, x0, pouring, x_op_eta, n_steps, dt, eta_tgt, band, out[i])
    return out


@njit(cache=True, parallel=True)
def _linear_metrics_parallel(A, B, du, x0, pouring, x_op_eta, n_steps, dt, eta_tgt, band):
    out = np.zeros((B.shape[0], N_METRICS))
    for i in prange(B.shape[0]):
        _linear_row(A, B, i, du, x0, pouring, x_op_eta, n_steps, dt, eta_tgt, band, out[i])
    return out


LINEAR_PARALLEL_MIN = 256
"""Populations at least this large are scored on the linear model over threads; smaller ones serially
(a linear candidate costs ~0.1 ms, less than waking the threads on a busy machine)."""


@njit(cache=True)
def _expm(M):
    """exp(M) by scaling and squaring of its degree-12 Taylor polynomial (||M / 2^s||_1 <= 1/4, so the
    truncation error is below 1e-16 relative); no BLAS, so it stays fast on busy small machines.
    Checked against ``scipy.linalg.expm`` in the tests."""
    n = M.shape[0]
    norm = 0.0
    for c in range(n):
        col = 0.0
        for r in range(n):
            col += abs(M[r, c])
        norm = max(norm, col)
    s = 0
    if norm > 0.25:
        s = int(math.ceil(math.log2(norm / 0.25)))
    X = M / (2.0**s)
    E = np.eye(n)
    term = np.eye(n)
    tmp = np.empty((n, n))
    for k in range(1, 13):
        _matmul(term, X, tmp)
        for r in range(n):
            for c in range(n):
                term[r, c] = tmp[r, c] / k
                E[r, c] += term[r, c]
    for _ in range(s):
        _matmul(E, E, tmp)
        E[:, :] = tmp
    return E


@njit(cache=True)
def _matmul(A, B, out):
    """out = A @ B for small square matrices, without BLAS."""
    n = A.shape[0]
    for r in range(n):
        for c in range(n):
            acc = 0.0
            for j in range(n):
                acc += A[r, j] * B[j, c]
            out[r, c] = acc


@dataclass
class Scores:
    """Scores of a population (one entry per candidate)."""

    gains: np.ndarray
    cost: np.ndarray
    feasible: np.ndarray
    violation: np.ndarray
    metrics: np.ndarray
    """(n, N_METRICS) rows of the kernel."""
    max_real_eigenvalue: np.ndarray
    eta_target: float
    """eta* [rad]."""

    def row(self, i: int = 0) -> dict:
        """Candidate i's scores as plain Python values (inf and nan as None: strict JSON): ``gains`` [f1 (P),
        f2 (D) [s], f3 (I) [1/s]], then the cost and the metrics of the module docstring's table."""
        m = self.metrics[i]

        def num(v):
            v = float(v)
            return v if math.isfinite(v) else None

        return {
            "gains": [float(g) for g in self.gains[i]],
            "cost": float(self.cost[i]),
            "feasible": bool(self.feasible[i]),
            "violation": float(self.violation[i]),
            "settling_time": num(m[M_SETTLE]),
            "overshoot": num(m[M_ETA_MAX] - self.eta_target),
            "outflow_eta_dot_min": num(m[M_FLOW_DOT_MIN]),
            "outflow_interruptions": int(m[M_INTERRUPTIONS]),
            "broken_stream_restarts": int(m[M_BROKEN_RESTARTS]),
            "eta_dot_min": num(m[M_ETA_DOT_MIN]),
            "q_l_abs_max": num(m[M_QL_MAX]),
            "eta_final": num(m[M_ETA_END]),
            "in_domain": bool(m[M_OK]),
            "max_real_eigenvalue": num(self.max_real_eigenvalue[i]),
            "stable": bool(m[M_OK]) and bool(self.max_real_eigenvalue[i] < 0.0),
        }


class PourObjective:
    """Cost of PID gains on a pouring scenario (module docstring); call it on a population (n, 3) -> (n,).

    ``target_mass`` [kg] picks the paper's scenario with another target; ``scenario`` (a
    ``pour_env.scenarios.Scenario``) overrides it. ``evaluations`` counts the candidates scored.
    """

    def __init__(
        self,
        model: str = "nonlinear",
        target_mass: float | None = None,
        scenario: scenarios.Scenario | None = None,
        horizon: float = HORIZON,
        control_period: float = CONTROL_PERIOD,
        q_l_bound: float = Q_L_BOUND,
        overshoot_tol: float = OVERSHOOT_TOL,
        band: float = SETTLING_BAND,
        linear_start: str = "rest",
    ):
        if model not in MODELS:
            raise ValueError(f"model = {model!r}: must be one of {list(MODELS)}")
        if scenario is None:
            scenario = scenarios.build({} if target_mass is None else {"target_mass": float(target_mass)})
        for name, v in [
            ("horizon", horizon),
            ("control_period", control_period),
            ("q_l_bound", q_l_bound),
            ("band", band),
        ]:
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r}: must be a finite number > 0")
        if linear_start not in LINEAR_STARTS:
            raise ValueError(f"linear_start = {linear_start!r}: must be one of {list(LINEAR_STARTS)}")
        self.model, self.scenario, self.linear_start = model, scenario, linear_start
        self.horizon, self.control_period = float(horizon), float(control_period)
        self.n_steps = int(round(horizon / control_period))
        self.q_l_bound, self.overshoot_tol, self.band = float(q_l_bound), float(overshoot_tol), float(band)
        self.q_dt = float(scenario.q_dt)
        self.eta_target = -self.q_dt
        self.evaluations = 0
        self._basis = None

    # the linearisation is affine in the gains: A(f) = A0 + sum f_j (A(e_j) - A0), the same for B
    def _linear_basis(self):
        if self._basis is None:
            s = self.scenario
            mods = [linear.linearize(g, p=s.plant, p_ctrl=s.nominal) for g in np.vstack([np.zeros(3), np.eye(3)])]
            A = np.stack([m.A for m in mods])
            B = np.stack([m.B[:, 0] for m in mods])
            self._basis = (A[0], A[1:] - A[0], B[0], B[1:] - B[0], mods[0])
        return self._basis

    def linear_models(self, gains) -> tuple[np.ndarray, np.ndarray]:
        """A (n, 9, 9) and B (n, 9) of the linearised closed loop for each gain row."""
        G = _population(gains)
        A0, dA, B0, dB, _ = self._linear_basis()
        return A0 + np.einsum("nj,jrc->nrc", G, dA), B0 + G @ dB

    def max_real_eigenvalue(self, gains) -> np.ndarray:
        A, _ = self.linear_models(gains)
        return np.linalg.eigvals(A).real.max(axis=1)

    def evaluate(self, gains) -> Scores:
        """Score every row of ``gains`` (f1, f2, f3)."""
        G = _population(gains)
        n = len(G)
        self.evaluations += n
        lam = self.max_real_eigenvalue(G)
        if self.model == "linear":
            metrics = self._linear(G)
        else:
            metrics = self._nonlinear(G)
        cost, feasible, violation = self._cost(metrics, lam)
        return Scores(G, cost, feasible, violation, metrics, lam, self.eta_target)

    def __call__(self, gains) -> np.ndarray:
        return self.evaluate(gains).cost

    def _nonlinear(self, G):
        s, n = self.scenario, len(G)
        K = np.tile(sim.controller_row(s.nominal, s.q_dt, (0.0, 0.0, 0.0)), (n, 1))
        K[:, sim.K_F1 : sim.K_F3 + 1] = G
        X = np.tile(s.x0, (n, 1))
        P = np.tile(s.plant.as_array(), (n, 1))
        Pc = np.tile(s.nominal.as_array(), (n, 1))
        return _nonlinear_metrics(
            X, K, P, Pc, self.control_period, 1, self.n_steps, self.eta_target, self.band, *W3_RANGE
        )

    def _linear(self, G):
        A, B = self.linear_models(G)
        lin0 = self._linear_basis()[4]
        du = self.q_dt - lin0.u_op
        eta_op = float(lin0.C[2] @ lin0.x_op)
        x0 = np.zeros(B.shape[1])
        pouring = False
        if self.linear_start == "scenario":  # the scenario's initial state as a deviation (its rates)
            x0 = np.append(self.scenario.x0[:8], self.scenario.x0[Z]) - lin0.x_op
            pouring = bool(x0[_LDQL] > x0[_LDQT])
        kernel = _linear_metrics_parallel if len(G) >= LINEAR_PARALLEL_MIN else _linear_metrics_serial
        return kernel(
            np.ascontiguousarray(A),
            np.ascontiguousarray(B),
            du,
            x0,
            pouring,
            eta_op,
            self.n_steps,
            self.control_period,
            self.eta_target,
            self.band,
        )

    def _cost(self, m, lam):
        with np.errstate(invalid="ignore"):
            v_over = np.maximum(m[:, M_ETA_MAX] - self.eta_target - self.overshoot_tol, 0.0) / OVERSHOOT_SCALE
            v_flow = np.maximum(-m[:, M_FLOW_DOT_MIN] - ETA_DOT_TOL, 0.0) / ETA_DOT_SCALE
            v_slosh = np.maximum(m[:, M_QL_MAX] - self.q_l_bound, 0.0) / self.q_l_bound
        stable = (m[:, M_OK] > 0) & (lam < 0)
        v_settle = np.where(np.isfinite(m[:, M_SETTLE]), 0.0, UNSETTLED_VIOLATION)
        v_stab = np.where(stable, 0.0, UNSTABLE_VIOLATION)
        terms = np.stack([v_over, v_flow, v_slosh, v_settle, v_stab])
        terms = np.where(np.isfinite(terms), np.minimum(terms, VIOLATION_CAP), VIOLATION_CAP)
        violation = terms.sum(axis=0)
        feasible = violation == 0.0
        cost = np.where(feasible, m[:, M_SETTLE], INFEASIBLE_COST + violation)
        return cost, feasible, violation

    def describe(self) -> dict:
        """The problem's definition and constants (for JSON reports)."""
        return {
            "model": self.model,
            "linear_start": self.linear_start,
            "target_mass": self.scenario.target_mass,
            "q_dt": self.q_dt,
            "eta_target": self.eta_target,
            "horizon": self.horizon,
            "control_period": self.control_period,
            "settling_band": self.band,
            "overshoot_tol": self.overshoot_tol,
            "eta_dot_tol": ETA_DOT_TOL,
            "q_l_bound": self.q_l_bound,
            "infeasible_cost": INFEASIBLE_COST,
            "violation_cap": VIOLATION_CAP,
            "gains": list(GAIN_LABELS),
            "search_box": {"low": GAIN_LOW.tolist(), "high": GAIN_HIGH.tolist()},
            "cost": "settling time of eta in the band [s] if feasible, else infeasible_cost + sum of "
            "normalised violations",
        }


def _population(gains) -> np.ndarray:
    G = np.asarray(gains, dtype=np.float64)
    if G.ndim == 1:
        G = G[None, :]
    if G.ndim != 2 or G.shape[1] != 3:
        raise ValueError(f"gains must have shape (n, 3) or (3,), got {G.shape}")
    return np.ascontiguousarray(G)


def paper_scores(objective: PourObjective) -> dict:
    """The paper's gains scored by ``objective`` (does not count towards its evaluations)."""
    n = objective.evaluations
    row = objective.evaluate(np.array(PAPER_GAINS)).row(0)
    objective.evaluations = n
    return row

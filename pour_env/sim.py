"""Simulation of the closed loop (8)+(9) around the hybrid model (7).

Two solvers call the same model functions:

* :func:`advance`, the fast path: fixed-step RK4 with substeps, compiled, batched
  over envs. The level is not integrated: after each substep the ratchet
  h_s = min(h_s, rim_level(eta)) sets it exactly, and inside a step each RK stage
  evaluates the outflow mode (7b)/(7c) from its own state, so mass bookkeeping
  holds to rounding whatever the step.
* :func:`reference_solve`, the high-accuracy solver: scipy ``solve_ivp`` (DOP853)
  with event detection at every mode switch and h_s integrated as a state by
  eq. (6). Tests use it to check the fast path.

State layout (columns of X): q1, q2, q_t, q_l [rad], their rates [rad/s], h_s [m],
the PID integrator z [rad s], the control effort int u3^2 dt [N^2 m^2 s].
Controller layout (columns of K): k1, k2, q_d1, q_d2, q_dt, w3_op, f1, f2, f3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange
from scipy.integrate import solve_ivp

from pour_env.control import commanded_accelerations, inverse_dynamics, pid_w3
from pour_env.model import I_HT, I_RT, accelerations
from pour_env.params import PourParams, rim_level

N_STATE = 11
Q1, Q2, QT, QL, DQ1, DQ2, DQT, DQL, HS, Z, EFFORT = range(N_STATE)
N_CTRL = 9
K_K1, K_K2, K_QD1, K_QD2, K_QDT, K_W3OP, K_F1, K_F2, K_F3 = range(N_CTRL)
HOLD_W3, CONTINUOUS_PID, OPEN_LOOP = 0, 1, 2
"""The ``control`` modes of the kernels."""


@njit(cache=True)
def closed_loop_rhs(q1, q2, qt, ql, dq1, dq2, dqt, dql, z, h_s, w3_hold, control, pouring, K, P, Pc):
    """Time derivatives of (q, dq, z, effort) under ``control``: (8) with w3 held (HOLD_W3), (8) with
    the continuous PID (9) (CONTINUOUS_PID), or no input at all (OPEN_LOOP).

    Returns the 8 state rates, dz/dt, u3^2 and the level rate dh_s/dt [m/s].
    """
    dz = 0.0
    if control == OPEN_LOOP:
        u1 = u2 = u3 = 0.0
    else:
        if control == CONTINUOUS_PID:
            w3 = pid_w3(qt, dqt, z, K[K_QDT], K[K_W3OP], K[K_F1], K[K_F2], K[K_F3])
            dz = K[K_QDT] - qt
        else:
            w3 = w3_hold
        v1, v2, v3 = commanded_accelerations(q1, q2, qt, dq1, dq2, dqt, K[K_QD1], K[K_QD2], w3, K[K_K1], K[K_K2])
        u1, u2, u3 = inverse_dynamics(q1, q2, qt, dq1, dq2, dqt, v1, v2, v3, Pc)
    a1, a2, a3, a4, dh = accelerations(q1, q2, qt, ql, dq1, dq2, dqt, dql, h_s, pouring, u1, u2, u3, P)
    return dq1, dq2, dqt, dql, a1, a2, a3, a4, dz, u3 * u3, dh


@njit(cache=True)
def _stage(X, i, c, k, h, h_prev, w3, control, K, P, Pc):
    """One RK stage at X[i] + c h k (k: rates of q, dq, z, effort); outflow mode from the stage's own state."""
    q1 = X[i, Q1] + c * h * k[0]
    q2 = X[i, Q2] + c * h * k[1]
    qt = X[i, QT] + c * h * k[2]
    ql = X[i, QL] + c * h * k[3]
    dq1 = X[i, DQ1] + c * h * k[4]
    dq2 = X[i, DQ2] + c * h * k[5]
    dqt = X[i, DQT] + c * h * k[6]
    dql = X[i, DQL] + c * h * k[7]
    z = X[i, Z] + c * h * k[8]
    rim = rim_level(ql - qt, P[I_RT], P[I_HT])[0]
    pouring = dql > dqt and rim <= h_prev  # eq. (7b): at (or past) the rim with eta rising
    h_s = min(h_prev, rim)
    r = closed_loop_rhs(q1, q2, qt, ql, dq1, dq2, dqt, dql, z, h_s, w3, control, pouring, K, P, Pc)
    return r[:10]


@njit(cache=True)
def _hermite_peak(y0, dy0, y1, dy1, h):
    """Maximum over the step of the cubic Hermite interpolant through (y0, dy0), (y1, dy1), given
    dy0 > 0 > dy1 (exactly one stationary point inside)."""
    d = y0 - y1
    a = 6.0 * d + 3.0 * h * (dy0 + dy1)
    b = -6.0 * d - h * (4.0 * dy0 + 2.0 * dy1)
    c = h * dy0
    if abs(a) < 1e-14 * (abs(b) + abs(c)):
        s = -c / b
    else:  # the stable quadratic formula; take the root inside [0, 1]
        q = -0.5 * (b + math.copysign(math.sqrt(max(b * b - 4.0 * a * c, 0.0)), b))
        s = q / a
        if not 0.0 <= s <= 1.0 and q != 0.0:
            s = c / q
    s = min(max(s, 0.0), 1.0)
    s2, s3 = s * s, s * s * s
    return (2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * h * dy0 + (-2 * s3 + 3 * s2) * y1 + (s3 - s2) * h * dy1


@njit(cache=True)
def rk4_substep(X, i, h, w3, control, K, P, Pc):
    """Advance env i by one RK4 step of h [s], then apply the outflow ratchet to h_s (at the step's
    end, or at eta's peak inside the step, located on the cubic Hermite interpolant)."""
    h_prev = X[i, HS]
    eta0, deta0 = X[i, QL] - X[i, QT], X[i, DQL] - X[i, DQT]
    zero = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    k1 = _stage(X, i, 0.0, zero, h, h_prev, w3, control, K, P, Pc)
    k2 = _stage(X, i, 0.5, k1, h, h_prev, w3, control, K, P, Pc)
    k3 = _stage(X, i, 0.5, k2, h, h_prev, w3, control, K, P, Pc)
    k4 = _stage(X, i, 1.0, k3, h, h_prev, w3, control, K, P, Pc)
    for j in range(8):
        X[i, j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
    X[i, Z] += h / 6.0 * (k1[8] + 2.0 * k2[8] + 2.0 * k3[8] + k4[8])
    X[i, EFFORT] += h / 6.0 * (k1[9] + 2.0 * k2[9] + 2.0 * k3[9] + k4[9])
    eta1, deta1 = X[i, QL] - X[i, QT], X[i, DQL] - X[i, DQT]
    eta_max = eta1
    if deta0 > 0.0 and deta1 < 0.0:  # eta peaked inside the step: pour up to the peak, not the endpoint
        eta_max = max(eta1, _hermite_peak(eta0, deta0, eta1, deta1, h))
    X[i, HS] = min(h_prev, rim_level(eta_max, P[I_RT], P[I_HT])[0])


@njit(cache=True)
def _advance_one(X, i, w3, control, K, P, Pc, dt, n_sub):
    h = dt / n_sub
    for _ in range(n_sub):
        rk4_substep(X, i, h, w3, control, K[i], P[i], Pc[i])


@njit(cache=True)
def advance(X, w3, control, K, P, Pc, dt, n_sub):
    """Advance every env (rows of X) by dt [s] in n_sub RK4 substeps, w3[i] [rad] held."""
    for i in range(X.shape[0]):
        _advance_one(X, i, w3[i], control, K, P, Pc, dt, n_sub)


@njit(cache=True, parallel=True)
def advance_parallel(X, w3, control, K, P, Pc, dt, n_sub):
    """:func:`advance` with the envs spread over threads."""
    for i in prange(X.shape[0]):
        _advance_one(X, i, w3[i], control, K, P, Pc, dt, n_sub)


@njit(cache=True)
def pid_sample(X, i, K, w3_lo, w3_hi):
    """The PID (9) sampled from env i's state: (w3 clipped to [w3_lo, w3_hi] [rad], e = q_dt - q_t [rad])."""
    Ki = K[i]
    w3 = pid_w3(X[i, QT], X[i, DQT], X[i, Z], Ki[K_QDT], Ki[K_W3OP], Ki[K_F1], Ki[K_F2], Ki[K_F3])
    return min(max(w3, w3_lo), w3_hi), Ki[K_QDT] - X[i, QT]


@njit(cache=True)
def advance_sampled_pid(X, K, P, Pc, dt, n_sub, w3_lo, w3_hi):
    """One control period dt [s] of the sampled PID: w3 from the state at the sample, held; then the
    forward-Euler update of the integrator, z += dt (q_dt - q_t)."""
    for i in range(X.shape[0]):
        w3, e = pid_sample(X, i, K, w3_lo, w3_hi)
        _advance_one(X, i, w3, HOLD_W3, K, P, Pc, dt, n_sub)
        X[i, Z] += dt * e


def simulate(p: PourParams, x0, K, t_end: float, dt: float = 0.01, n_sub: int = 4, pid: str = "continuous",
             p_ctrl: PourParams | None = None) -> Trajectory:
    """The closed loop (8)+(9) on the fast integrator, sampled every dt [s] up to t_end [s].

    ``pid="continuous"`` integrates the PID with the plant (the paper's setting);
    ``pid="sampled"`` holds w3 over each control period dt, as the env does;
    ``pid="open_loop"`` applies no input (for energy checks).
    """
    modes = {"continuous": CONTINUOUS_PID, "sampled": HOLD_W3, "open_loop": OPEN_LOOP}
    if pid not in modes:
        raise ValueError(f"pid = {pid!r}: must be one of {list(modes)}")
    n = int(round(t_end / dt))
    X = np.asarray(x0, dtype=np.float64).reshape(1, N_STATE).copy()
    Kb = np.asarray(K, dtype=np.float64).reshape(1, N_CTRL)
    Pb = p.as_array()[None, :]
    Pcb = (p_ctrl or p).as_array()[None, :]
    out = np.empty((n + 1, N_STATE))
    flows = np.zeros(n + 1, dtype=bool)
    out[0] = X[0]
    w3 = np.zeros(1)
    for k in range(n):
        if pid == "sampled":
            advance_sampled_pid(X, Kb, Pb, Pcb, dt, n_sub, -np.inf, np.inf)
        else:
            advance(X, w3, modes[pid], Kb, Pb, Pcb, dt, n_sub)
        flows[k + 1] = X[0, HS] < out[k, HS]
        out[k + 1] = X[0]
    return Trajectory(dt * np.arange(n + 1), out, flows, [])


# Building states and controller rows ------------------------------------------------


def initial_state(p: PourParams, q=(math.pi / 2, -math.pi / 2, None, 0.0),
                  dq=(0.0, 0.0, -math.pi / 12, -math.pi / 16)) -> np.ndarray:
    """A state row; defaults are the paper's Section 4 (q_t = -eta_c0, liquid already outpouring)."""
    q = list(q)
    if q[2] is None:
        q[2] = -p.eta_c0
    x = np.zeros(N_STATE)
    x[:4], x[4:8], x[HS] = q, dq, p.h_s0
    return x


def controller_row(p_nominal: PourParams, qdt: float, gains=(0.0, 0.0, 0.0), k1=None, k2=None,
                   qd=(math.pi / 2, -math.pi / 2)) -> np.ndarray:
    """A controller row for constant commands (q_d1, q_d2, q_dt) [rad] and PID gains (f1, f2, f3)."""
    from pour_env.control import K1, K2, operating_point_w3

    return np.array([K1 if k1 is None else k1, K2 if k2 is None else k2, qd[0], qd[1], qdt,
                     operating_point_w3(p_nominal), *gains], dtype=np.float64)


# Reference solver --------------------------------------------------------------------


@dataclass
class Trajectory:
    """A simulated trajectory: t [s] and the state rows X[k] (columns as in this module)."""

    t: np.ndarray
    X: np.ndarray
    outflow: np.ndarray
    """Outflow mode (7b) active on the interval that starts at t[k]."""
    switches: list
    """Times [s] at which the outflow mode switched."""


def reference_solve(p: PourParams, x0, t_end: float, K=None, w3=0.0, control=CONTINUOUS_PID, p_ctrl=None,
                    outflow=True, torques=None, t_eval=None, rtol=1e-11, atol=1e-12, max_step=0.01) -> Trajectory:
    """Integrate the closed loop with DOP853, locating every outflow switch as an event.

    h_s is a state integrated by eq. (6) (not the ratchet), so comparing the two
    solvers checks the outflow bookkeeping. With ``torques`` (a function of
    (t, y) returning (u1, u2, u3) [N m]) the controller is bypassed (open loop);
    ``outflow=False`` freezes the level. Returns the solver's points, or those
    of ``t_eval`` [s].
    """
    P = p.as_array()
    Pc = (p_ctrl or p).as_array()
    K = np.zeros(N_CTRL) if K is None else np.asarray(K, dtype=np.float64)

    def rhs(t, y, pouring):
        if torques is not None:
            u1, u2, u3 = torques(t, y)
            a = accelerations(*y[:8], y[HS], pouring, u1, u2, u3, P)
            return np.array([*y[4:8], *a[:4], a[4], 0.0, u3 * u3])
        r = closed_loop_rhs(*y[:8], y[Z], y[HS], w3, control, pouring, K, P, Pc)
        return np.array([*r[:8], r[10], r[8], r[9]])

    def rim_gap(t, y, *_):  # > 0 while the surface is below the rim (eta < eta_c(h_s))
        return rim_level(y[QL] - y[QT], P[I_RT], P[I_HT])[0] - y[HS]

    def eta_rate(t, y, *_):
        return y[DQL] - y[DQT]

    rim_gap.terminal = eta_rate.terminal = True
    rim_gap.direction = eta_rate.direction = -1.0
    y = np.asarray(x0, dtype=np.float64).copy()
    pouring = outflow and rim_gap(0.0, y) <= 1e-12 and eta_rate(0.0, y) > 0
    t0 = 0.0
    ts, ys, modes, switches = [], [], [], []
    if t_eval is None or t_eval[0] == 0.0:
        ts, ys, modes = [np.array([0.0])], [y[None, :]], [np.array([pouring])]
    while True:
        events = [eta_rate if pouring else rim_gap] if outflow else None
        te = None if t_eval is None else t_eval[(t_eval > t0) & (t_eval <= t_end)]
        sol = solve_ivp(rhs, (t0, t_end), y, method="DOP853", rtol=rtol, atol=atol, max_step=max_step,
                        events=events, args=(pouring,), t_eval=te)
        if not sol.success and sol.status != 1:
            raise RuntimeError(f"reference solver failed at t = {sol.t[-1]:.6g} s: {sol.message}")
        keep = slice(1, None) if t_eval is None else slice(None)
        ts.append(np.asarray(sol.t)[keep])
        ys.append(np.asarray(sol.y).reshape(len(y), -1)[:, keep].T)
        modes.append(np.full(len(ts[-1]), pouring))
        if sol.status != 1:
            break
        t0 = float(sol.t_events[0][-1])
        y = sol.y_events[0][-1].copy()
        # leaving the rim ends outflow; reaching it starts outflow only while eta rises
        pouring = False if pouring else eta_rate(t0, y) > 0
        switches.append(t0)
        if t_end - t0 < 1e-12:
            break
    return Trajectory(np.concatenate(ts), np.concatenate(ys), np.concatenate(modes), switches)

"""Simulation of the closed loop (8)+(9) around the hybrid model (7): one env, fixed-step RK4.

The closed loop's right-hand side (:func:`closed_loop_rhs`), one RK4 step of one env
(:func:`advance_one`, the scalar path), the sampled PID, :func:`simulate` and the builders of
state and controller rows. The level is not integrated: after each substep the ratchet
h_s = min(h_s, rim_level(eta)) sets it exactly, and inside a step each RK stage evaluates the
outflow mode (7b)/(7c) from its own state (:func:`outflow_mode`), so mass bookkeeping holds to
rounding whatever the step. A stage takes sin/cos of the four absolute angles once
(``model.sincos``, no library call) and the model terms expand every other angle through them.

Many envs at once: :mod:`pour_env.lanes` (``advance``, ``advance_parallel``: LANES envs per SIMD
lane set, the same numbers bit for bit). The high-accuracy solver that checks this one:
:mod:`pour_env.reference`.

State layout (columns of X): q1, q2, q_t, q_l [rad], their rates [rad/s], h_s [m],
the PID integrator z [rad s], the control effort int u3^2 dt [N^2 m^2 s].
Controller layout (columns of K): k1, k2, q_d1, q_d2, q_dt, w3_op, f1, f2, f3.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
from numba import njit
from numba.np.unsafe.ndarray import to_fixed_tuple

from pour_env.control import commanded_accelerations, inverse_dynamics_sc, pid_w3
from pour_env.model import I_HS0, I_HT, I_MP0, I_RT, accelerations_sc, rim_level_sc, sincos, stage_geometry
from pour_env.params import CACHED, GLUE, INLINED, KERNEL, PourParams, pendulum_length, rim_level_tan, select

# OpenMP threads that spin between parallel regions (libgomp's default) fight for the CPU when the
# machine is oversubscribed (e.g. training processes alongside): measured on 2 cores with other jobs
# running, a 2-thread kernel call then waited for a scheduler time slice (7 us per env-step instead of
# 0.3). Sleeping workers avoid that. numba loads its OpenMP layer at the first parallel call, after this
# import; an explicit OMP_WAIT_POLICY wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

N_STATE = 11
Q1, Q2, QT, QL, DQ1, DQ2, DQT, DQL, HS, Z, EFFORT = range(N_STATE)
N_RATES = N_STATE - 1
"""An RK stage's rates: of q, dq, z and the effort, not of h_s (the ratchet sets it)."""
_NO_RATES = (0.0,) * N_RATES
STAGE_C = (0.0, 0.5, 0.5, 1.0)
"""RK4's stage offsets: stage m evaluates the rates at x + STAGE_C[m] dt_sub (stage m-1's rates)."""
STAGE_WEIGHT = (1.0, 2.0, 2.0, 1.0)
"""RK4's stage weights: the update takes dt_sub / 6 times the sum of STAGE_WEIGHT[m] (stage m's rates)."""
NO_RATE_SUM = (-0.0,) * N_RATES
"""The weighted sum of no stage rates: -0.0, to which adding v gives v exactly (so the sum accumulated stage by
stage, (((-0 + 1 r1) + 2 r2) + 2 r3) + 1 r4, is bit for bit r1 + 2 r2 + 2 r3 + r4)."""
N_CTRL = 9
K_K1, K_K2, K_QD1, K_QD2, K_QDT, K_W3OP, K_F1, K_F2, K_F3 = range(N_CTRL)
N_PARAMS = len(PourParams.field_names())
HOLD_W3, CONTINUOUS_PID, OPEN_LOOP = 0, 1, 2
"""The ``control`` modes of the kernels."""
HOLD = np.int64(HOLD_W3)
"""HOLD_W3 as the kernels pass it internally: an int64, not a literal, so numba compiles the stepping code
once for all modes instead of once more for the literal 0."""
ROW0 = np.int64(0)
"""Row 0 (or a range's start) as the kernels pass it: an int64, not the literal 0, so a kernel called with it
compiles the same specialisation as for any other row (a literal argument makes numba compile one more)."""

# The scalar path (one env at a time, here) and the lane path (LANES envs at a time, SIMD: pour_env.lanes)
# call the same functions in the same order under model.KERNEL's flags (strict IEEE), so they agree bit for
# bit.


@njit(**GLUE)
def control_forces(s1, c1, s12, c12, st, ct, q1, q2, qt, dq1, dq2, dqt, z, w3_hold, control, K, Pc, lp0c):
    """(u1, u2, u3) [N m] of the inverse-dynamics law (8) under ``control``, and dz/dt."""
    if control == OPEN_LOOP:
        return 0.0, 0.0, 0.0, 0.0
    dz = 0.0
    if control == CONTINUOUS_PID:
        w3 = pid_w3(qt, dqt, z, K[K_QDT], K[K_W3OP], K[K_F1], K[K_F2], K[K_F3])
        dz = K[K_QDT] - qt
    else:
        w3 = w3_hold
    v1, v2, v3 = commanded_accelerations(q1, q2, qt, dq1, dq2, dqt, K[K_QD1], K[K_QD2], w3, K[K_K1], K[K_K2])
    u1, u2, u3 = inverse_dynamics_sc(s1, c1, s12, c12, st, ct, dq1, dq2, dqt, v1, v2, v3, Pc[I_MP0], lp0c, Pc)
    return u1, u2, u3, dz


@njit(**GLUE)
def _rhs_sc(
    s1,
    c1,
    s12,
    c12,
    st,
    ct,
    sl,
    cl,
    q1,
    q2,
    qt,
    dq1,
    dq2,
    dqt,
    dql,
    z,
    h_s,
    lp,
    dlp_dh,
    d2lp_dh2,
    pouring,
    dh_deta,
    d2h_deta2,
    w3_hold,
    control,
    K,
    P,
    Pc,
    lp0c,
):
    """:func:`closed_loop_rhs` from the sines and cosines of q1, q1 + q2, q_t, q_l, the plant's
    l_p(h_s) with its derivatives, the rim's dh/deta, d2h/deta2 (used while pouring) and the controller's
    l_p(h_s0) [m] ``lp0c``: the model terms are evaluated without a trig call of their own."""
    u1, u2, u3, dz = control_forces(
        s1, c1, s12, c12, st, ct, q1, q2, qt, dq1, dq2, dqt, z, w3_hold, control, K, Pc, lp0c
    )
    a1, a2, a3, a4, dh = accelerations_sc(
        s1,
        c1,
        s12,
        c12,
        st,
        ct,
        sl,
        cl,
        dq1,
        dq2,
        dqt,
        dql,
        h_s,
        lp,
        dlp_dh,
        d2lp_dh2,
        pouring,
        dh_deta,
        d2h_deta2,
        u1,
        u2,
        u3,
        P,
    )
    return dq1, dq2, dqt, dql, a1, a2, a3, a4, dz, u3 * u3, dh


@njit(**CACHED)
def closed_loop_rhs(q1, q2, qt, ql, dq1, dq2, dqt, dql, z, h_s, w3_hold, control, pouring, K, P, Pc):
    """Time derivatives of (q, dq, z, effort) under ``control``: (8) with w3 held (HOLD_W3), (8) with
    the continuous PID (9) (CONTINUOUS_PID), or no input at all (OPEN_LOOP).

    Returns the 8 state rates, dz/dt, u3^2 and the level rate dh_s/dt [m/s].
    """
    s1, c1, s12, c12, st, ct, sl, cl, lp, dlp_dh, d2lp_dh2, dh_deta, d2h_deta2 = stage_geometry(
        q1, q2, qt, ql, h_s, pouring, P
    )
    lp0c = pendulum_length(Pc[I_HS0], Pc[I_RT])[0]
    return _rhs_sc(
        s1,
        c1,
        s12,
        c12,
        st,
        ct,
        sl,
        cl,
        q1,
        q2,
        qt,
        dq1,
        dq2,
        dqt,
        dql,
        z,
        h_s,
        lp,
        dlp_dh,
        d2lp_dh2,
        pouring,
        dh_deta,
        d2h_deta2,
        w3_hold,
        control,
        K,
        P,
        Pc,
        lp0c,
    )


@njit(**INLINED)
def outflow_on(dql, dqt, rim, h_prev):
    """The outflow rule, eq. (7b) rather than (7c): eta rising (dq_l > dq_t [rad/s]) with the rim level [m] at or
    below the level h_prev [m]. Element-wise (``&``), so :mod:`pour_env.backends` runs it on batched tensors."""
    return (dql > dqt) & (rim <= h_prev)


@njit(**INLINED)
def outflow_mode(dql, dqt, rim, h_prev, R, lp_prev):
    """Eq. (7b) or (7c) at a stage: (pouring, h_s = min(h_prev, rim) [m], l_p(h_s) and its derivatives)."""
    pouring = outflow_on(dql, dqt, rim, h_prev)
    if rim < h_prev:
        lp, dlp_dh, d2lp_dh2 = pendulum_length(rim, R)
        return pouring, rim, lp, dlp_dh, d2lp_dh2
    return pouring, h_prev, lp_prev[0], lp_prev[1], lp_prev[2]


@njit(**GLUE)
def _stage(x, c, rate, dt_sub, h_prev, lp_prev, w3, control, K, P, Pc, lp0c):
    """One RK stage at x + c dt_sub rate (x: the state tuple, rate: the previous stage's rates of q, dq, z,
    effort; dt_sub: the RK4 step [s]); outflow mode from the stage's own state. ``lp_prev`` is
    pendulum_length(h_prev), ``lp0c`` the controller's l_p(h_s0) [m]; K, P, Pc are tuples (no array traffic
    in the hot path). Returns the stage's rates."""
    q1 = x[Q1] + c * dt_sub * rate[0]
    q2 = x[Q2] + c * dt_sub * rate[1]
    qt = x[QT] + c * dt_sub * rate[2]
    ql = x[QL] + c * dt_sub * rate[3]
    dq1 = x[DQ1] + c * dt_sub * rate[4]
    dq2 = x[DQ2] + c * dt_sub * rate[5]
    dqt = x[DQT] + c * dt_sub * rate[6]
    dql = x[DQL] + c * dt_sub * rate[7]
    z = x[Z] + c * dt_sub * rate[8]
    s1, c1 = sincos(q1)
    s12, c12 = sincos(q1 + q2)
    st, ct = sincos(qt)
    sl, cl = sincos(ql)
    rim, dh_deta, d2h_deta2 = rim_level_sc(sl, cl, st, ct, P[I_RT], P[I_HT])
    pouring, h_s, lp, dlp_dh, d2lp_dh2 = outflow_mode(dql, dqt, rim, h_prev, P[I_RT], lp_prev)
    rates = _rhs_sc(
        s1,
        c1,
        s12,
        c12,
        st,
        ct,
        sl,
        cl,
        q1,
        q2,
        qt,
        dq1,
        dq2,
        dqt,
        dql,
        z,
        h_s,
        lp,
        dlp_dh,
        d2lp_dh2,
        pouring,
        dh_deta,
        d2h_deta2,
        w3,
        control,
        K,
        P,
        Pc,
        lp0c,
    )
    return rates[:N_RATES]


@njit(**INLINED)
def _rim_at(ql, qt, R, h_t):
    """rim_level(q_l - q_t) [m] computed as the RK stages compute it (so a state at the rim compares equal)."""
    sl, cl = sincos(ql)
    st, ct = sincos(qt)
    return rim_level_sc(sl, cl, st, ct, R, h_t)[0]


@njit(**INLINED)
def peak_inside(deta0, deta1):
    """eta rising at a step's start (deta0 > 0) and falling at its end (deta1 < 0) [rad/s]: it peaked inside."""
    return (deta0 > 0.0) & (deta1 < 0.0)


@njit(**INLINED)
def _hermite_peak(y0, dy0, y1, dy1, dt_sub):
    """Maximum over the step of dt_sub [s] of the cubic Hermite interpolant through (y0, dy0), (y1, dy1), given
    dy0 > 0 > dy1 (exactly one stationary point inside). Branches through ``select`` (traceable)."""
    d = y0 - y1
    a = 6.0 * d + 3.0 * dt_sub * (dy0 + dy1)
    b = -6.0 * d - dt_sub * (4.0 * dy0 + 2.0 * dy1)
    c = dt_sub * dy0
    disc = b * b - 4.0 * a * c
    # the stable quadratic formula; take the root inside [0, 1]; nearly linear (a ~ 0): the linear root
    q = -0.5 * (b + math.copysign(math.sqrt(select(disc < 0.0, 0.0, disc)), b))
    s = q / a
    s = select((0.0 <= s) & (s <= 1.0) | (q == 0.0), s, c / q)
    s = select(abs(a) < 1e-14 * (abs(b) + abs(c)), -c / b, s)
    s = select(s < 0.0, 0.0, s)  # min(max(s, 0), 1), as Python's max and min order their operands
    s = select(s > 1.0, 1.0, s)
    s2, s3 = s * s, s * s * s
    return (
        (2 * s3 - 3 * s2 + 1) * y0
        + (s3 - 2 * s2 + s) * dt_sub * dy0
        + (-2 * s3 + 3 * s2) * y1
        + (s3 - s2) * dt_sub * dy1
    )


@njit(**INLINED)
def rk4_accumulate(rate_sum, weight, rate):
    """rate_sum + weight rate, element by element: one stage's rates added to the RK4 update's weighted sum."""
    return (
        rate_sum[0] + weight * rate[0],
        rate_sum[1] + weight * rate[1],
        rate_sum[2] + weight * rate[2],
        rate_sum[3] + weight * rate[3],
        rate_sum[4] + weight * rate[4],
        rate_sum[5] + weight * rate[5],
        rate_sum[6] + weight * rate[6],
        rate_sum[7] + weight * rate[7],
        rate_sum[8] + weight * rate[8],
        rate_sum[9] + weight * rate[9],
    )


@njit(**INLINED)
def rk4_finish(x, rate_sum, dt_sub, R, h_t):
    """The RK4 update of the state tuple x from the stage rates' weighted sum (:func:`rk4_accumulate`), then the
    outflow ratchet on h_s: the level of the largest eta reached, at the step's end or at eta's peak inside the
    step (located on the cubic Hermite interpolant). Returns the new state tuple."""
    w = dt_sub / 6.0
    q1 = x[Q1] + w * rate_sum[0]
    q2 = x[Q2] + w * rate_sum[1]
    qt = x[QT] + w * rate_sum[2]
    ql = x[QL] + w * rate_sum[3]
    dq1 = x[DQ1] + w * rate_sum[4]
    dq2 = x[DQ2] + w * rate_sum[5]
    dqt = x[DQT] + w * rate_sum[6]
    dql = x[DQL] + w * rate_sum[7]
    z = x[Z] + w * rate_sum[8]
    effort = x[EFFORT] + w * rate_sum[9]
    eta1, deta0, deta1 = ql - qt, x[DQL] - x[DQT], dql - dqt
    peaked = False
    if peak_inside(deta0, deta1):  # eta peaked inside the step: pour up to the peak, not the endpoint
        peak = _hermite_peak(x[QL] - x[QT], deta0, eta1, deta1, dt_sub)
        peaked = peak > eta1
    if peaked:
        sp, cp = sincos(peak)
        rim = rim_level_tan(sp / cp, R, h_t)[0]
    else:
        rim = _rim_at(ql, qt, R, h_t)
    return q1, q2, qt, ql, dq1, dq2, dqt, dql, min(x[HS], rim), z, effort


@njit(**GLUE)
def _rk4(x, dt_sub, w3, control, K, P, Pc, lp0c):
    """One RK4 step of dt_sub [s] from the state tuple x (K, P, Pc: tuples); returns the new state tuple. The
    stages run as a loop (one copy of the stage's code, not four)."""
    h_prev = x[HS]
    lp_prev = pendulum_length(h_prev, P[I_RT])
    rate, rate_sum = _NO_RATES, NO_RATE_SUM
    for m in range(4):
        rate = _stage(x, STAGE_C[m], rate, dt_sub, h_prev, lp_prev, w3, control, K, P, Pc, lp0c)
        rate_sum = rk4_accumulate(rate_sum, STAGE_WEIGHT[m], rate)
    return rk4_finish(x, rate_sum, dt_sub, P[I_RT], P[I_HT])


@njit(**INLINED)
def _store(X, i, x):
    for j in range(N_STATE):
        X[i, j] = x[j]


@njit(**KERNEL)
def advance_one(X, i, w3, control, K, P, Pc, dt, n_sub):
    """Advance env i by dt [s] in n_sub RK4 substeps with w3 [rad] held (one env at a time)."""
    dt_sub = dt / n_sub
    Ki, Pi, Pci = to_fixed_tuple(K[i], N_CTRL), to_fixed_tuple(P[i], N_PARAMS), to_fixed_tuple(Pc[i], N_PARAMS)
    lp0c = pendulum_length(Pci[I_HS0], Pci[I_RT])[0]
    x = to_fixed_tuple(X[i], N_STATE)
    for _ in range(n_sub):
        x = _rk4(x, dt_sub, w3, control, Ki, Pi, Pci, lp0c)
    _store(X, i, x)


@njit(**INLINED)
def pid_sample(X, i, K, w3_lo, w3_hi):
    """The PID (9) sampled from env i's state: (w3 clipped to [w3_lo, w3_hi] [rad], e = q_dt - q_t [rad])."""
    w3 = pid_w3(X[i, QT], X[i, DQT], X[i, Z], K[i, K_QDT], K[i, K_W3OP], K[i, K_F1], K[i, K_F2], K[i, K_F3])
    return min(max(w3, w3_lo), w3_hi), K[i, K_QDT] - X[i, QT]


@njit(**INLINED)
def pid_integrate(X, i, e, period):
    """The sampled PID's integrator after its sample e [rad] is held for ``period`` [s]: z += period e
    (forward Euler, docs/MODEL.md item 9)."""
    X[i, Z] += period * e


@njit(**CACHED)
def advance_sampled_pid(X, K, P, Pc, dt, n_sub, w3_lo, w3_hi):
    """One control period dt [s] of the sampled PID: w3 from the state at the sample, held; then the
    forward-Euler update of the integrator, z += dt (q_dt - q_t)."""
    for i in range(X.shape[0]):
        w3, e = pid_sample(X, i, K, w3_lo, w3_hi)
        advance_one(X, i, w3, HOLD, K, P, Pc, dt, n_sub)
        pid_integrate(X, i, e, dt)


@dataclass
class Trajectory:
    """A simulated trajectory (of :func:`simulate` or :func:`pour_env.reference.reference_solve`): t [s] and the
    state rows X[k] (the state layout of this module)."""

    t: np.ndarray
    X: np.ndarray
    outflow: np.ndarray
    """Outflow mode (7b) active on the interval that starts at t[k]."""
    switches: list
    """Times [s] at which the outflow mode switched."""


def simulate(
    p: PourParams,
    x0,
    K,
    t_end: float,
    dt: float = 0.01,
    n_sub: int = 4,
    pid: str = "continuous",
    p_ctrl: PourParams | None = None,
) -> Trajectory:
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
    for k in range(n):
        if pid == "sampled":
            advance_sampled_pid(X, Kb, Pb, Pcb, dt, n_sub, -np.inf, np.inf)
        else:
            advance_one(X, 0, 0.0, modes[pid], Kb, Pb, Pcb, dt, n_sub)
        flows[k + 1] = X[0, HS] < out[k, HS]
        out[k + 1] = X[0]
    return Trajectory(dt * np.arange(n + 1), out, flows, [])


# Building states and controller rows ------------------------------------------------


def initial_state(
    p: PourParams, q=(math.pi / 2, -math.pi / 2, None, 0.0), dq=(0.0, 0.0, -math.pi / 12, -math.pi / 16)
) -> np.ndarray:
    """A state row; defaults are the paper's Section 4 (q_t = -eta_c0, liquid already outpouring)."""
    q = list(q)
    if q[2] is None:
        q[2] = -p.eta_c0
    x = np.zeros(N_STATE)
    x[:4], x[4:8], x[HS] = q, dq, p.h_s0
    return x


def controller_row(
    p_nominal: PourParams, qdt: float, gains=(0.0, 0.0, 0.0), k1=None, k2=None, qd=(math.pi / 2, -math.pi / 2)
) -> np.ndarray:
    """A controller row for constant commands (q_d1, q_d2, q_dt) [rad] and PID gains (f1, f2, f3)."""
    from pour_env.control import K1, K2, operating_point_w3

    return np.array(
        [K1 if k1 is None else k1, K2 if k2 is None else k2, qd[0], qd[1], qdt, operating_point_w3(p_nominal), *gains],
        dtype=np.float64,
    )

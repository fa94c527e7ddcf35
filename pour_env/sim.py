"""Simulation of the closed loop (8)+(9) around the hybrid model (7).

Two solvers call the same model functions:

* :func:`advance`, the fast path: fixed-step RK4 with substeps, compiled, batched
  over envs. The level is not integrated: after each substep the ratchet
  h_s = min(h_s, rim_level(eta)) sets it exactly, and inside a step each RK stage
  evaluates the outflow mode (7b)/(7c) from its own state, so mass bookkeeping
  holds to rounding whatever the step. One env at a time (:func:`_advance_one`)
  or LANES envs at a time (``lanes_*``: each RK stage as loops over the envs that
  LLVM turns into SIMD code); both give the same numbers bit for bit. A stage
  takes sin/cos of the four absolute angles once (``model.sincos``, no library
  call) and the model terms expand every other angle through them.
* :func:`reference_solve`, the high-accuracy solver: scipy ``solve_ivp`` (DOP853)
  with event detection at every mode switch and h_s integrated as a state by
  eq. (6). Tests use it to check the fast path.

State layout (columns of X): q1, q2, q_t, q_l [rad], their rates [rad/s], h_s [m],
the PID integrator z [rad s], the control effort int u3^2 dt [N^2 m^2 s].
Controller layout (columns of K): k1, k2, q_d1, q_d2, q_dt, w3_op, f1, f2, f3.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
from numba import njit, prange
from numba.np.unsafe.ndarray import to_fixed_tuple
from scipy.integrate import solve_ivp

from pour_env.control import commanded_accelerations, inverse_dynamics_sc, pid_w3
from pour_env.model import (
    I_HS0,
    I_HT,
    I_MP0,
    I_RT,
    accelerations,
    accelerations_sc,
    accelerations_sc_lanes,
    rim_level_sc,
    sincos,
    stage_geometry,
)
from pour_env.params import INLINED, KERNEL, PourParams, pendulum_length, rim_level, rim_level_tan

# OpenMP threads that spin between parallel regions (libgomp's default) fight for the CPU when the
# machine is oversubscribed (e.g. training processes alongside): measured on 2 cores with other jobs
# running, a 2-thread kernel call then waited for a scheduler time slice (7 us per env-step instead of
# 0.3). Sleeping workers avoid that. numba loads its OpenMP layer at the first parallel call, after this
# import; an explicit OMP_WAIT_POLICY wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

N_STATE = 11
Q1, Q2, QT, QL, DQ1, DQ2, DQT, DQL, HS, Z, EFFORT = range(N_STATE)
N_CTRL = 9
K_K1, K_K2, K_QD1, K_QD2, K_QDT, K_W3OP, K_F1, K_F2, K_F3 = range(N_CTRL)
N_PARAMS = len(PourParams.field_names())
HOLD_W3, CONTINUOUS_PID, OPEN_LOOP = 0, 1, 2
"""The ``control`` modes of the kernels."""
HOLD = np.int64(HOLD_W3)
"""HOLD_W3 as the kernels pass it internally: an int64, not a literal, so numba compiles the stepping code
once for all modes instead of once more for the literal 0."""

# The scalar path (one env at a time) and the lane path (LANES envs at a time, SIMD) call the same
# functions in the same order under model.KERNEL's flags (strict IEEE), so they agree bit for bit.


@njit(**INLINED)
def _control_forces(s1, c1, s12, c12, st, ct, q1, q2, qt, dq1, dq2, dqt, z, w3_hold, control, K, Pc, lp0c):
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


@njit(**INLINED)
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
    u1, u2, u3, dz = _control_forces(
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


@njit(**INLINED)
def _rhs_lanes(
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
    """:func:`_rhs_sc` (the same numbers) with the branch-free solve, for the lane loops."""
    u1, u2, u3, dz = _control_forces(
        s1, c1, s12, c12, st, ct, q1, q2, qt, dq1, dq2, dqt, z, w3_hold, control, K, Pc, lp0c
    )
    a1, a2, a3, a4, dh = accelerations_sc_lanes(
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


@njit(cache=True)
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
def _outflow_mode(dql, dqt, rim, h_prev, R, lp_prev):
    """Eq. (7b) or (7c) at a stage: (pouring, h_s = min(h_prev, rim) [m], l_p(h_s) and its derivatives)."""
    pouring = dql > dqt and rim <= h_prev  # at (or past) the rim with eta rising
    if rim < h_prev:
        lp, dlp_dh, d2lp_dh2 = pendulum_length(rim, R)
        return pouring, rim, lp, dlp_dh, d2lp_dh2
    return pouring, h_prev, lp_prev[0], lp_prev[1], lp_prev[2]


@njit(**INLINED)
def _stage(x, c, k, h, h_prev, lp_prev, w3, control, K, P, Pc, lp0c):
    """One RK stage at x + c h k (x: the state tuple, k: rates of q, dq, z, effort); outflow mode from the
    stage's own state. ``lp_prev`` is pendulum_length(h_prev), ``lp0c`` the controller's l_p(h_s0) [m];
    K, P, Pc are tuples (no array traffic in the hot path)."""
    q1 = x[Q1] + c * h * k[0]
    q2 = x[Q2] + c * h * k[1]
    qt = x[QT] + c * h * k[2]
    ql = x[QL] + c * h * k[3]
    dq1 = x[DQ1] + c * h * k[4]
    dq2 = x[DQ2] + c * h * k[5]
    dqt = x[DQT] + c * h * k[6]
    dql = x[DQL] + c * h * k[7]
    z = x[Z] + c * h * k[8]
    s1, c1 = sincos(q1)
    s12, c12 = sincos(q1 + q2)
    st, ct = sincos(qt)
    sl, cl = sincos(ql)
    rim, dh_deta, d2h_deta2 = rim_level_sc(sl, cl, st, ct, P[I_RT], P[I_HT])
    pouring, h_s, lp, dlp_dh, d2lp_dh2 = _outflow_mode(dql, dqt, rim, h_prev, P[I_RT], lp_prev)
    r = _rhs_sc(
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
    return r[:10]


@njit(**INLINED)
def _rim_at(ql, qt, R, h_t):
    """rim_level(q_l - q_t) [m] computed as the RK stages compute it (so a state at the rim compares equal)."""
    sl, cl = sincos(ql)
    st, ct = sincos(qt)
    return rim_level_sc(sl, cl, st, ct, R, h_t)[0]


@njit(**INLINED)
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


@njit(**INLINED)
def _rk4_finish(x, k1, k2, k3, k4, h, R, h_t):
    """The RK4 update of the state tuple x from the stage rates, then the outflow ratchet on h_s: the
    level of the largest eta reached, at the step's end or at eta's peak inside the step (located on the
    cubic Hermite interpolant). Returns the new state tuple."""
    w = h / 6.0
    q1 = x[Q1] + w * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
    q2 = x[Q2] + w * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
    qt = x[QT] + w * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
    ql = x[QL] + w * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
    dq1 = x[DQ1] + w * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4])
    dq2 = x[DQ2] + w * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5])
    dqt = x[DQT] + w * (k1[6] + 2.0 * k2[6] + 2.0 * k3[6] + k4[6])
    dql = x[DQL] + w * (k1[7] + 2.0 * k2[7] + 2.0 * k3[7] + k4[7])
    z = x[Z] + w * (k1[8] + 2.0 * k2[8] + 2.0 * k3[8] + k4[8])
    effort = x[EFFORT] + w * (k1[9] + 2.0 * k2[9] + 2.0 * k3[9] + k4[9])
    eta1, deta0, deta1 = ql - qt, x[DQL] - x[DQT], dql - dqt
    peaked = False
    if deta0 > 0.0 and deta1 < 0.0:  # eta peaked inside the step: pour up to the peak, not the endpoint
        peak = _hermite_peak(x[QL] - x[QT], deta0, eta1, deta1, h)
        peaked = peak > eta1
    if peaked:
        sp, cp = sincos(peak)
        rim = rim_level_tan(sp / cp, R, h_t)[0]
    else:
        rim = _rim_at(ql, qt, R, h_t)
    return q1, q2, qt, ql, dq1, dq2, dqt, dql, min(x[HS], rim), z, effort


@njit(**KERNEL)
def _rk4(x, h, w3, control, K, P, Pc, lp0c):
    """One RK4 step of h [s] from the state tuple x (K, P, Pc: tuples); returns the new state tuple."""
    h_prev = x[HS]
    lp_prev = pendulum_length(h_prev, P[I_RT])
    zero = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    k1 = _stage(x, 0.0, zero, h, h_prev, lp_prev, w3, control, K, P, Pc, lp0c)
    k2 = _stage(x, 0.5, k1, h, h_prev, lp_prev, w3, control, K, P, Pc, lp0c)
    k3 = _stage(x, 0.5, k2, h, h_prev, lp_prev, w3, control, K, P, Pc, lp0c)
    k4 = _stage(x, 1.0, k3, h, h_prev, lp_prev, w3, control, K, P, Pc, lp0c)
    return _rk4_finish(x, k1, k2, k3, k4, h, P[I_RT], P[I_HT])


@njit(**INLINED)
def _store(X, i, x):
    for j in range(N_STATE):
        X[i, j] = x[j]


@njit(cache=True)
def rk4_substep(X, i, h, w3, control, K, P, Pc):
    """Advance env i by one RK4 step of h [s] (K, P, Pc: env i's rows), then apply the outflow ratchet
    to h_s (at the step's end, or at eta's peak inside the step, located on the cubic Hermite interpolant)."""
    lp0c = pendulum_length(Pc[I_HS0], Pc[I_RT])[0]
    _store(
        X,
        i,
        _rk4(
            to_fixed_tuple(X[i], N_STATE),
            h,
            w3,
            control,
            to_fixed_tuple(K, N_CTRL),
            to_fixed_tuple(P, N_PARAMS),
            to_fixed_tuple(Pc, N_PARAMS),
            lp0c,
        ),
    )


@njit(**KERNEL)
def _advance_one(X, i, w3, control, K, P, Pc, dt, n_sub):
    """Advance env i by dt [s] in n_sub RK4 substeps with w3 [rad] held (one env at a time)."""
    h = dt / n_sub
    Ki, Pi, Pci = to_fixed_tuple(K[i], N_CTRL), to_fixed_tuple(P[i], N_PARAMS), to_fixed_tuple(Pc[i], N_PARAMS)
    lp0c = pendulum_length(Pci[I_HS0], Pci[I_RT])[0]
    x = to_fixed_tuple(X[i], N_STATE)
    for _ in range(n_sub):
        x = _rk4(x, h, w3, control, Ki, Pi, Pci, lp0c)
    _store(X, i, x)


# Lanes: LANES envs stepped together, each RK stage as loops over the lanes that LLVM vectorises.
# A lane set is one float array W of N_ROWS rows x LANES lanes (structure of arrays, row r of lane j
# at W[r * LANES + j]); constant row offsets and trip counts let LLVM prove the rows independent:
#   R_X   the state at the substep's start (rows as the columns of X)
#   R_P   the env's constants: P (N_PARAMS rows), Pc, K, then l_p(h_s0) of Pc and the held w3
#   R_S   the stage's state (9 rows), sin/cos of q1, q1 + q2, q_t, q_l, and rim_level's 3 values
#   R_L   the stage's outflow mode: h_s, l_p and its 2 derivatives, pouring (0/1); l_p(h_prev) (3 rows)
#   R_K   the rates: the previous stage's (10 rows; zeros for the first), the stage's own, then the 4
#         stages' for the RK4 update
# Only the outflow mode (a tanh while pouring) and the ratchet run lane by lane. Lanes past the
# set's envs repeat lane 0 (computed, never stored).
LANES = 32
LANES_MIN = 8
"""From this many envs on, the batched kernels step lane sets rather than one env at a time."""
MAX_CHUNKS = 16
"""The parallel kernels split the lane sets into at most this many chunks (one lane set allocation each)."""
R_X = 0
R_P = R_X + N_STATE
P_PC, P_K = N_PARAMS, 2 * N_PARAMS
P_LP0C, P_W3 = 2 * N_PARAMS + N_CTRL, 2 * N_PARAMS + N_CTRL + 1
R_S = R_P + P_W3 + 1
S_TRIG, S_RIM = 9, 17
R_L = R_S + 20
L_HS, L_LP, L_POUR, L_LPPREV = 0, 1, 4, 5
R_K = R_L + 8
K_PREV, K_CUR, K_STAGES = 0, 10, 20
N_ROWS = R_K + 60
assert N_PARAMS == 19 and N_CTRL == 9 and N_STATE == 11, "update _params_at, _ctrl_at, _lanes_finish"


@njit(**INLINED)
def _params_at(W, r, j):
    o = r * LANES + j
    L = LANES
    return (
        W[o],
        W[o + L],
        W[o + 2 * L],
        W[o + 3 * L],
        W[o + 4 * L],
        W[o + 5 * L],
        W[o + 6 * L],
        W[o + 7 * L],
        W[o + 8 * L],
        W[o + 9 * L],
        W[o + 10 * L],
        W[o + 11 * L],
        W[o + 12 * L],
        W[o + 13 * L],
        W[o + 14 * L],
        W[o + 15 * L],
        W[o + 16 * L],
        W[o + 17 * L],
        W[o + 18 * L],
    )


@njit(**INLINED)
def _ctrl_at(W, r, j):
    o = r * LANES + j
    L = LANES
    return (
        W[o],
        W[o + L],
        W[o + 2 * L],
        W[o + 3 * L],
        W[o + 4 * L],
        W[o + 5 * L],
        W[o + 6 * L],
        W[o + 7 * L],
        W[o + 8 * L],
    )


@njit(**INLINED)
def _rates_at(W, r, j):
    o = r * LANES + j
    L = LANES
    return (
        W[o],
        W[o + L],
        W[o + 2 * L],
        W[o + 3 * L],
        W[o + 4 * L],
        W[o + 5 * L],
        W[o + 6 * L],
        W[o + 7 * L],
        W[o + 8 * L],
        W[o + 9 * L],
    )


@njit(**KERNEL)
def lanes_new():
    """An empty lane set (see the comment above LANES)."""
    return np.zeros(N_ROWS * LANES)


@njit(**INLINED)
def lanes_load(W, j, X, i, w3, K, P, Pc):
    """Put env i (state, constants, held w3 [rad]) into lane j."""
    for r in range(N_STATE):
        W[(R_X + r) * LANES + j] = X[i, r]
    for r in range(N_PARAMS):
        W[(R_P + r) * LANES + j] = P[i, r]
        W[(R_P + P_PC + r) * LANES + j] = Pc[i, r]
    for r in range(N_CTRL):
        W[(R_P + P_K + r) * LANES + j] = K[i, r]
    W[(R_P + P_LP0C) * LANES + j] = pendulum_length(Pc[i, I_HS0], Pc[i, I_RT])[0]
    W[(R_P + P_W3) * LANES + j] = w3


@njit(**KERNEL)
def lanes_pad(W, nb):
    """Fill lanes nb..LANES-1 with copies of lane 0."""
    for r in range(R_S):
        for j in range(nb, LANES):
            W[r * LANES + j] = W[r * LANES]


@njit(**INLINED)
def lanes_reload(W, j, X, i, w3):
    """Refresh lane j's state from env i (its constants already loaded) and set its held w3 [rad]."""
    for r in range(N_STATE):
        W[(R_X + r) * LANES + j] = X[i, r]
    W[(R_P + P_W3) * LANES + j] = w3


@njit(**INLINED)
def lanes_copy(W_from, j_from, W_to, j_to):
    """Copy a lane's state and constants to another lane."""
    for r in range(R_S):
        W_to[r * LANES + j_to] = W_from[r * LANES + j_from]


@njit(**INLINED)
def lanes_store(W, j, X, i):
    """Write lane j's state back to env i."""
    for r in range(N_STATE):
        X[i, r] = W[(R_X + r) * LANES + j]


@njit(**INLINED)
def _lanes_stage_state(W, c, h):
    """Vectorised: the stage's state x + c h k (k: the previous stage's rates), its trig and rim level."""
    rk = R_K + K_PREV
    for j in range(LANES):
        q1 = W[(R_X + Q1) * LANES + j] + c * h * W[rk * LANES + j]
        q2 = W[(R_X + Q2) * LANES + j] + c * h * W[(rk + 1) * LANES + j]
        qt = W[(R_X + QT) * LANES + j] + c * h * W[(rk + 2) * LANES + j]
        ql = W[(R_X + QL) * LANES + j] + c * h * W[(rk + 3) * LANES + j]
        s1, c1 = sincos(q1)
        s12, c12 = sincos(q1 + q2)
        st, ct = sincos(qt)
        sl, cl = sincos(ql)
        rim, dh_deta, d2h_deta2 = rim_level_sc(sl, cl, st, ct, W[(R_P + I_RT) * LANES + j], W[(R_P + I_HT) * LANES + j])
        W[R_S * LANES + j] = q1
        W[(R_S + 1) * LANES + j] = q2
        W[(R_S + 2) * LANES + j] = qt
        W[(R_S + 3) * LANES + j] = ql
        W[(R_S + 4) * LANES + j] = W[(R_X + DQ1) * LANES + j] + c * h * W[(rk + 4) * LANES + j]
        W[(R_S + 5) * LANES + j] = W[(R_X + DQ2) * LANES + j] + c * h * W[(rk + 5) * LANES + j]
        W[(R_S + 6) * LANES + j] = W[(R_X + DQT) * LANES + j] + c * h * W[(rk + 6) * LANES + j]
        W[(R_S + 7) * LANES + j] = W[(R_X + DQL) * LANES + j] + c * h * W[(rk + 7) * LANES + j]
        W[(R_S + 8) * LANES + j] = W[(R_X + Z) * LANES + j] + c * h * W[(rk + 8) * LANES + j]
        W[(R_S + S_TRIG) * LANES + j] = s1
        W[(R_S + S_TRIG + 1) * LANES + j] = c1
        W[(R_S + S_TRIG + 2) * LANES + j] = s12
        W[(R_S + S_TRIG + 3) * LANES + j] = c12
        W[(R_S + S_TRIG + 4) * LANES + j] = st
        W[(R_S + S_TRIG + 5) * LANES + j] = ct
        W[(R_S + S_TRIG + 6) * LANES + j] = sl
        W[(R_S + S_TRIG + 7) * LANES + j] = cl
        W[(R_S + S_RIM) * LANES + j] = rim
        W[(R_S + S_RIM + 1) * LANES + j] = dh_deta
        W[(R_S + S_RIM + 2) * LANES + j] = d2h_deta2


@njit(**KERNEL)
def _lanes_outflow(W):
    """Lane by lane: the stage's outflow mode (a tanh for l_p(h_s) while the level drops)."""
    for j in range(LANES):
        pouring, h_s, lp, dlp_dh, d2lp_dh2 = _outflow_mode(
            W[(R_S + 7) * LANES + j],
            W[(R_S + 6) * LANES + j],
            W[(R_S + S_RIM) * LANES + j],
            W[(R_X + HS) * LANES + j],
            W[(R_P + I_RT) * LANES + j],
            (W[(R_L + L_LPPREV) * LANES + j], W[(R_L + L_LPPREV + 1) * LANES + j], W[(R_L + L_LPPREV + 2) * LANES + j]),
        )
        W[(R_L + L_HS) * LANES + j] = h_s
        W[(R_L + L_LP) * LANES + j] = lp
        W[(R_L + L_LP + 1) * LANES + j] = dlp_dh
        W[(R_L + L_LP + 2) * LANES + j] = d2lp_dh2
        W[(R_L + L_POUR) * LANES + j] = 1.0 if pouring else 0.0


@njit(**INLINED)
def _lanes_rates(W, control):
    """Vectorised: the closed loop's rates at the stage."""
    rk = R_K + K_CUR
    L = LANES
    for j in range(LANES):
        o = R_S * L + j  # the stage's state (9 rows), then its trig (8 rows)
        t = o + S_TRIG * L
        r = _rhs_lanes(
            W[t],
            W[t + L],
            W[t + 2 * L],
            W[t + 3 * L],
            W[t + 4 * L],
            W[t + 5 * L],
            W[t + 6 * L],
            W[t + 7 * L],
            W[o],
            W[o + L],
            W[o + 2 * L],
            W[o + 4 * L],
            W[o + 5 * L],
            W[o + 6 * L],
            W[o + 7 * L],
            W[o + 8 * L],
            W[(R_L + L_HS) * L + j],
            W[(R_L + L_LP) * L + j],
            W[(R_L + L_LP + 1) * L + j],
            W[(R_L + L_LP + 2) * L + j],
            W[(R_L + L_POUR) * L + j] != 0.0,
            W[(R_S + S_RIM + 1) * L + j],
            W[(R_S + S_RIM + 2) * L + j],
            W[(R_P + P_W3) * L + j],
            control,
            _ctrl_at(W, R_P + P_K, j),
            _params_at(W, R_P, j),
            _params_at(W, R_P + P_PC, j),
            W[(R_P + P_LP0C) * L + j],
        )
        for q in range(10):
            W[(rk + q) * LANES + j] = r[q]


@njit(**KERNEL)
def _lanes_finish(W, h):
    """Lane by lane: the RK4 update and the ratchet (:func:`_rk4_finish`)."""
    L = LANES
    for j in range(LANES):
        o = R_X * L + j
        x = (
            W[o],
            W[o + L],
            W[o + 2 * L],
            W[o + 3 * L],
            W[o + 4 * L],
            W[o + 5 * L],
            W[o + 6 * L],
            W[o + 7 * L],
            W[o + 8 * L],
            W[o + 9 * L],
            W[o + 10 * L],
        )
        k = R_K + K_STAGES
        y = _rk4_finish(
            x,
            _rates_at(W, k, j),
            _rates_at(W, k + 10, j),
            _rates_at(W, k + 20, j),
            _rates_at(W, k + 30, j),
            h,
            W[(R_P + I_RT) * L + j],
            W[(R_P + I_HT) * L + j],
        )
        for r in range(N_STATE):
            W[o + r * L] = y[r]


@njit(**KERNEL)
def _lanes_keep_rates(W, m):
    """The stage's rates become stage m's (m = 0..3) and the next stage's input."""
    for r in range(10 * LANES):
        v = W[(R_K + K_CUR) * LANES + r]
        W[(R_K + K_STAGES + 10 * m) * LANES + r] = v
        W[(R_K + K_PREV) * LANES + r] = v


@njit(**KERNEL)
def lanes_run(W, h, n, control):
    """Advance every lane by n RK4 substeps of h [s] (the same numbers as :func:`_advance_one`)."""
    for _ in range(n):
        for j in range(LANES):
            lp, dlp_dh, d2lp_dh2 = pendulum_length(W[(R_X + HS) * LANES + j], W[(R_P + I_RT) * LANES + j])
            W[(R_L + L_LPPREV) * LANES + j] = lp
            W[(R_L + L_LPPREV + 1) * LANES + j] = dlp_dh
            W[(R_L + L_LPPREV + 2) * LANES + j] = d2lp_dh2
        for r in range(10 * LANES):
            W[(R_K + K_PREV) * LANES + r] = 0.0
        for m in range(4):
            _lanes_stage_state(W, 0.0 if m == 0 else (1.0 if m == 3 else 0.5), h)
            _lanes_outflow(W)
            _lanes_rates(W, control)
            _lanes_keep_rates(W, m)
        _lanes_finish(W, h)


@njit(**KERNEL)
def _advance_range(X, w3, control, K, P, Pc, dt, n_sub, lo, hi, lanes):
    """Advance envs lo..hi-1 lane set by lane set (one at a time if they are fewer than LANES_MIN)."""
    if hi - lo < LANES_MIN:
        for i in range(lo, hi):
            _advance_one(X, i, w3[i], control, K, P, Pc, dt, n_sub)
        return
    h = dt / n_sub
    for b0 in range(lo, hi, LANES):
        nb = min(LANES, hi - b0)
        for j in range(nb):
            lanes_load(lanes, j, X, b0 + j, w3[b0 + j], K, P, Pc)
        lanes_pad(lanes, nb)
        lanes_run(lanes, h, n_sub, control)
        for j in range(nb):
            lanes_store(lanes, j, X, b0 + j)


@njit(**KERNEL)
def advance(X, w3, control, K, P, Pc, dt, n_sub):
    """Advance every env (rows of X) by dt [s] in n_sub RK4 substeps, w3[i] [rad] held."""
    _advance_range(X, w3, control, K, P, Pc, dt, n_sub, 0, X.shape[0], lanes_new())


@njit(**INLINED)
def lane_chunks(n, max_chunks):
    """How many thread chunks n envs are split into: whole sets of LANES, at most max_chunks."""
    return min((n + LANES - 1) // LANES, max_chunks)


@njit(**INLINED)
def lane_chunk(n, c, n_chunks):
    """Envs [lo, hi) of thread chunk c of n_chunks: whole sets of LANES (only the last set may be short)."""
    n_sets = (n + LANES - 1) // LANES
    return min(n, (c * n_sets // n_chunks) * LANES), min(n, ((c + 1) * n_sets // n_chunks) * LANES)


@njit(cache=True, parallel=True, error_model="numpy")
def advance_parallel(X, w3, control, K, P, Pc, dt, n_sub):
    """:func:`advance` with the envs spread over threads (the same numbers)."""
    n = X.shape[0]
    n_chunks = lane_chunks(n, MAX_CHUNKS)
    for c in prange(n_chunks):
        lo, hi = lane_chunk(n, c, n_chunks)
        _advance_range(X, w3, control, K, P, Pc, dt, n_sub, lo, hi, lanes_new())


@njit(**INLINED)
def pid_sample(X, i, K, w3_lo, w3_hi):
    """The PID (9) sampled from env i's state: (w3 clipped to [w3_lo, w3_hi] [rad], e = q_dt - q_t [rad])."""
    w3 = pid_w3(X[i, QT], X[i, DQT], X[i, Z], K[i, K_QDT], K[i, K_W3OP], K[i, K_F1], K[i, K_F2], K[i, K_F3])
    return min(max(w3, w3_lo), w3_hi), K[i, K_QDT] - X[i, QT]


@njit(cache=True)
def advance_sampled_pid(X, K, P, Pc, dt, n_sub, w3_lo, w3_hi):
    """One control period dt [s] of the sampled PID: w3 from the state at the sample, held; then the
    forward-Euler update of the integrator, z += dt (q_dt - q_t)."""
    for i in range(X.shape[0]):
        w3, e = pid_sample(X, i, K, w3_lo, w3_hi)
        _advance_one(X, i, w3, HOLD, K, P, Pc, dt, n_sub)
        X[i, Z] += dt * e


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


def reference_solve(
    p: PourParams,
    x0,
    t_end: float,
    K=None,
    w3=0.0,
    control=CONTINUOUS_PID,
    p_ctrl=None,
    outflow=True,
    torques=None,
    t_eval=None,
    rtol=1e-11,
    atol=1e-12,
    max_step=0.01,
) -> Trajectory:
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
        sol = solve_ivp(
            rhs,
            (t0, t_end),
            y,
            method="DOP853",
            rtol=rtol,
            atol=atol,
            max_step=max_step,
            events=events,
            args=(pouring,),
            t_eval=te,
        )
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

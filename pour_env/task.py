"""The pouring task: one control step with its reward terms and episode end, compiled.

The scalar env, the vector env and the batched pid_gains rollouts all call
:func:`control_step`, so a reward is computed once, from the post-step state.

Reward per control step of length T [s] (weights are env keyword arguments):

    mass    = -w_mass  * |m_poured - m_target| / m_target * T
    excess  = -w_excess * max(m_poured - m_target, 0) / mass_tolerance * T
    slosh   = -w_slosh * (q_l / q_l_ref)^2 * T
    time    = -w_time  * T
    success = Phi(after) - Phi(before),  Phi = w_band + w_success * min(settled, settle_time) / settle_time
              while the mass is within the tolerance (else 0): a credit for reaching the band and for the
              settled window's progress, paid as they come and taken back when they go (the window
              breaks, or an over-pour); potential-based shaping, so an episode's success terms sum to
              w_band + w_success exactly when it ends in success
    failure = -w_failure   once, when it ends by over-pouring or leaving the model's domain
    return  = -w_return * |q_t| * T  while the poured mass is within the tolerance or beyond: bring the tank back
              upright (the whole pour, ``task="cycle"``; w_return is 0 in the outpouring task)

Success is final: the pour is over when the settled conditions (outflow <= T_FLOW_TOL over each
step, |dq_t| <= T_RATE_TOL, |q_l| <= T_QL_TOL, |dq_l| <= T_DQL_TOL) have held at every agent step of
the last T_SETTLE_TIME seconds and the mass is then within T_TOL of the target (in the whole pour, the
settled conditions also ask |q_t| <= T_UPRIGHT_TOL, the tank back upright; inf in the outpouring task). The env's status is
SUCCESS at every step where that holds; it ends the episode when T_TERMINATE_SUCCESS is 1.

Task row layout (columns of TASK): see the T_* indices below.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit, prange, vectorize

from pour_env.lanes import (
    LANES,
    LANES_MIN,
    MAX_CHUNKS,
    N_ROWS,
    call_compiled,
    check_compiled,
    compiled_ref,
    lane_chunk,
    lane_chunks,
    lanes_copy,
    lanes_load,
    lanes_new,
    lanes_pad,
    lanes_reload,
    lanes_run,
    lanes_store,
)
from pour_env.model import I_C, I_HS0, I_HT, I_MP0, I_MT, I_RT
from pour_env.observations import (
    O_DQ1,
    O_DQ2,
    O_DQL,
    O_DQT,
    O_ET,
    O_LEVEL,
    O_POURED,
    O_PREV_ACTION,
    O_Q1_ERR,
    O_Q2_ERR,
    O_QL,
    O_QT,
    O_TARGET,
    O_TIME,
    OBS_FULL,
    OBS_LOAD_CELL,
    OBS_SCENARIO,
    OBS_SCENARIO_PRIVILEGED,
    OS_C,
    OS_HS0,
    OS_MT,
    OS_R,
    OS_TARGET,
)
from pour_env.params import CACHED, GLUE, INLINED, KERNEL, critical_angle, poured_mass, rim_level
from pour_env.sim import (
    DQ1,
    DQ2,
    DQL,
    DQT,
    EFFORT,
    HOLD,
    HS,
    K_QD1,
    K_QD2,
    K_QDT,
    N_CTRL,
    N_PARAMS,
    N_STATE,
    Q1,
    Q2,
    QL,
    QT,
    ROW0,
    advance_one,
    outflow_on,
    pid_integrate,
    pid_sample,
)

N_TASK = 24
(
    T_TARGET,
    T_TOL,
    T_W_MASS,
    T_W_SLOSH,
    T_W_TIME,
    T_W_SUCCESS,
    T_W_FAILURE,
    T_QL_REF,
    T_FLOW_TOL,
    T_RATE_TOL,
    T_QL_TOL,
    T_DT,
    T_NSUB,
    T_REPEAT,
    T_EPISODE_TIME,
    T_W_EXCESS,
    T_DQL_TOL,
    T_SETTLE_TIME,
    T_TERMINATE_SUCCESS,
    T_W_BAND,
    T_QL_LIMIT,
    T_UPRIGHT_TOL,
    T_W_RETURN,
    T_W3_CEILING,
) = range(N_TASK)


@functools.cache
def advance_ref() -> tuple[int, int]:
    """:func:`advance_one` as compiled in this process (:func:`pour_env.lanes.compiled_ref`): the task kernels call
    the integrators through such references (``advance_ref``, ``lanes_ref``) rather than each linking in a copy."""
    X, K, P = np.zeros((1, N_STATE)), np.zeros((1, N_CTRL)), np.zeros((1, N_PARAMS))
    return compiled_ref(advance_one, X, ROW0, 0.0, HOLD, K, P, P, 0.0, ROW0)


@functools.cache
def lanes_ref() -> tuple[int, int]:
    """:func:`pour_env.lanes.lanes_run` as compiled in this process (see :func:`advance_ref`)."""
    return compiled_ref(lanes_run, lanes_new(), 0.0, ROW0, HOLD)


RUNNING, SUCCESS, OVERPOUR, OUT_OF_DOMAIN = 0, 1, 2, 3
"""Status codes returned by :func:`control_step`: SUCCESS while the pour is over (settled for T_SETTLE_TIME
within the tolerance); OVERPOUR and OUT_OF_DOMAIN (the failures, the codes >= OVERPOUR) end the episode."""
N_EPISODE = 4
E_TIME, E_PREV_ACTION, E_SETTLED, E_CREDIT = range(N_EPISODE)
"""Per-env episode row: elapsed time [s], previous (clipped) normalised action, time the settled conditions
have held without a break [s], the success credit Phi paid so far (module docstring)."""
SETTLE_EPS = 1e-9
"""Rounding allowance [s] when the settled time (a sum of step times) is compared with T_SETTLE_TIME."""
N_TERMS = 7
R_MASS, R_EXCESS, R_SLOSH, R_TIME, R_SUCCESS, R_FAILURE, R_RETURN = range(N_TERMS)
TERM_NAMES = ("mass", "excess", "slosh", "time", "success", "failure", "return")
assert N_TERMS == 7, "update _score, _put_terms, control_step, _track_step, step_w3_single and core.info_dict"

H_MIN_FRACTION = 0.02
"""The model's domain ends when less than this fraction of the initial level is left."""
QL_MAX = 1.2
"""... or the surface tilts by more than this [rad] (the pendulum model is a small-slosh model)."""
RIM_ROUNDING = 1e-9
"""Relative allowance when a reset state is tested for the surface at the rim (a start at -eta_c0 reaches the rim
level through atan and tan, to rounding)."""


@njit(**INLINED)
def _in_domain(X, i, h_s0, R, h_t):
    for j in range(N_STATE):
        if not math.isfinite(X[i, j]):
            return False
    h = X[i, HS]
    if h < H_MIN_FRACTION * h_s0:
        return False
    eta = X[i, QL] - X[i, QT]
    # critical_angle > 0, so only a back-tilted surface (eta < 0) can be over the back rim
    if eta >= 0.5 * math.pi - 1e-3 or (eta < 0.0 and eta <= -critical_angle(h, R, h_t)):
        return False  # tank emptied sideways, or liquid over the back rim
    return (
        abs(X[i, QL]) < QL_MAX
        and abs(X[i, DQT]) < 50.0
        and abs(X[i, DQL]) < 200.0
        and abs(X[i, DQ1]) < 50.0
        and abs(X[i, DQ2]) < 50.0
    )


@njit(**CACHED)
def in_domain(X, i, P):
    """Whether env i's state lies where the model's formulas hold (docs/MODEL.md)."""
    return _in_domain(X, i, P[I_HS0], P[I_RT], P[I_HT])


@njit(**INLINED)
def _state_row(X, i):
    """Env i's state as a tuple (on the stack: no allocation, no array view)."""
    return (X[i, 0], X[i, 1], X[i, 2], X[i, 3], X[i, 4], X[i, 5], X[i, 6], X[i, 7], X[i, 8], X[i, 9], X[i, 10])


@vectorize(["boolean(float64, float64, float64, float64)"], cache=True)
def pour_over(settled, err, settle_time, tol):
    """Whether the pour is over: the settled conditions have held without a break for ``settled`` > 0 s, at
    least settle_time [s], and the mass error err [kg] is within tol [kg] (the kernels' and the evaluation's
    success, one definition)."""
    return abs(err) <= tol and 0.0 < settled >= settle_time - SETTLE_EPS


@njit(**INLINED)
def _cost(X, i, status, TASK):
    """Env i's constrained-RL step cost: [abs(q_l) > T_QL_LIMIT] + [over-pour or out of domain]."""
    return (1.0 if abs(X[i, QL]) > TASK[i, T_QL_LIMIT] else 0.0) + (1.0 if status >= OVERPOUR else 0.0)


@vectorize(["boolean(int64, float64)"], cache=True)
def episode_ends(status, terminate_on_success):
    """Whether an episode ends with ``status``: a failure always, a success only when terminate_on_success
    (T_TERMINATE_SUCCESS) is 1 (the kernels' and PourCore's rule, one definition)."""
    return status >= OVERPOUR or (status == SUCCESS and terminate_on_success != 0.0)


@njit(**INLINED)
def _ends(status, TASK, i):
    """:func:`episode_ends` of env i."""
    return episode_ends(status, TASK[i, T_TERMINATE_SUCCESS])


@njit(**INLINED)
def _score(X, i, before, P, TASK, D, k):
    """Score env i's agent step from its state ``before`` (a tuple) and after it (X[i]): returns the status and
    the N_TERMS reward terms (R_MASS .. R_RETURN). D[k] is the env's episode row (E_* columns): the time its
    settled conditions have held (E_SETTLED) and the success credit paid (E_CREDIT) are updated here. A state
    outside the model's domain is restored to ``before``."""
    step_time = TASK[i, T_DT] * TASK[i, T_REPEAT]
    credit = D[k, E_CREDIT]
    if not _in_domain(X, i, P[i, I_HS0], P[i, I_RT], P[i, I_HT]):
        for j in range(N_STATE):
            X[i, j] = before[j]
        D[k, E_CREDIT] = 0.0
        return OUT_OF_DOMAIN, 0.0, 0.0, 0.0, 0.0, -credit, -TASK[i, T_W_FAILURE], 0.0
    target = TASK[i, T_TARGET]
    err = poured_mass(X[i, HS], P[i, I_MP0], P[i, I_HS0]) - target
    ql = X[i, QL] / TASK[i, T_QL_REF]
    mass = -TASK[i, T_W_MASS] * abs(err) / target * step_time
    excess = -TASK[i, T_W_EXCESS] * max(err, 0.0) / TASK[i, T_TOL] * step_time
    slosh = -TASK[i, T_W_SLOSH] * ql * ql * step_time
    time = -TASK[i, T_W_TIME] * step_time
    return_term = -TASK[i, T_W_RETURN] * abs(X[i, QT]) * step_time if err >= -TASK[i, T_TOL] else 0.0
    if err > TASK[i, T_TOL]:
        D[k, E_CREDIT] = 0.0
        return OVERPOUR, mass, excess, slosh, time, -credit, -TASK[i, T_W_FAILURE], return_term
    flow = P[i, I_MP0] / P[i, I_HS0] * (before[HS] - X[i, HS]) / step_time
    if (
        flow <= TASK[i, T_FLOW_TOL]
        and abs(X[i, DQT]) <= TASK[i, T_RATE_TOL]
        and abs(X[i, QL]) <= TASK[i, T_QL_TOL]
        and abs(X[i, DQL]) <= TASK[i, T_DQL_TOL]
        and abs(X[i, QT]) <= TASK[i, T_UPRIGHT_TOL]
    ):
        D[k, E_SETTLED] += step_time
    else:
        D[k, E_SETTLED] = 0.0
    settled, settle_time = D[k, E_SETTLED], TASK[i, T_SETTLE_TIME]
    within = abs(err) <= TASK[i, T_TOL]
    phi = 0.0
    if within:
        progress = 0.0 if settled == 0.0 else (min(settled / settle_time, 1.0) if settle_time > 0.0 else 1.0)
        phi = TASK[i, T_W_BAND] + TASK[i, T_W_SUCCESS] * progress
    D[k, E_CREDIT] = phi
    if pour_over(settled, err, settle_time, TASK[i, T_TOL]):
        return SUCCESS, mass, excess, slosh, time, phi - credit, 0.0, return_term
    return RUNNING, mass, excess, slosh, time, phi - credit, 0.0, return_term


@njit(**INLINED)
def _put_terms(terms, t, score):
    """Write _score's N_TERMS reward terms into row t of the 2-D terms; returns the status."""
    status, terms[t, 0], terms[t, 1], terms[t, 2], terms[t, 3], terms[t, 4], terms[t, 5], terms[t, 6] = score
    return status


@njit(**GLUE)
def control_step(X, i, w3, K, P, Pc, TASK, E, terms, advance_ref):
    """Hold w3 [rad] on env i for one agent step (TASK[T_REPEAT] control periods), then score it.

    Writes the reward terms into ``terms`` (length N_TERMS) and returns the status.
    A state that leaves the model's domain is restored to the last good one
    (finite observation) and ends the episode.
    """
    before = _state_row(X, i)
    _hold(X, i, w3, K, P, Pc, TASK, advance_ref)
    status, terms[0], terms[1], terms[2], terms[3], terms[4], terms[5], terms[6] = _score(X, i, before, P, TASK, E, i)
    return status


@njit(**GLUE)
def _hold(X, i, w3, K, P, Pc, TASK, advance_ref):
    """Hold w3 [rad] on env i for one agent step: TASK[T_REPEAT] control periods of :func:`advance_one`."""
    for _ in range(int(TASK[i, T_REPEAT])):
        call_compiled(advance_ref, advance_one, _advance_one_args(X, i, w3, K, P, Pc, TASK))


@njit(**GLUE)
def _advance_one_args(X, i, w3, K, P, Pc, TASK):
    """advance_one's arguments for one control period of env i with w3 [rad] held."""
    return (X, i, w3, HOLD, K, P, Pc, TASK[i, T_DT], int(TASK[i, T_NSUB]))


@njit(**GLUE)
def _lanes_run_args(W, TASK, i0):
    """lanes_run's arguments for one agent step of lane set W: T_REPEAT control periods of T_NSUB substeps (the
    timing of env i0)."""
    n_sub = int(TASK[i0, T_NSUB])
    return (W, TASK[i0, T_DT] / n_sub, int(TASK[i0, T_REPEAT]) * n_sub, HOLD)


@njit(**GLUE)
def _check_integrators(X, K, P, Pc, TASK, advance_ref, lanes_ref):
    """Raise RuntimeError unless the references are the integrators at the kernels' argument types (a parallel
    kernel checks before its prange, whose workers drop errors)."""
    if X.shape[0] > 0:
        check_compiled(advance_ref, advance_one, _advance_one_args(X, ROW0, 0.0, K, P, Pc, TASK))
        check_compiled(lanes_ref, lanes_run, _lanes_run_args(np.empty(0), TASK, ROW0))


@njit(**INLINED)
def _same_timing(TASK, lo, hi):
    """Whether envs lo..hi-1 share control period, substeps and frame skip (so they can share lanes)."""
    for i in range(lo + 1, hi):
        if (
            TASK[i, T_DT] != TASK[lo, T_DT]
            or TASK[i, T_NSUB] != TASK[lo, T_NSUB]
            or TASK[i, T_REPEAT] != TASK[lo, T_REPEAT]
        ):
            return False
    return True


@njit(**GLUE)
def _advance_lanes(W, nb, TASK, i0, lanes_ref):
    """One agent step of the nb loaded lanes (timing of env i0): T_REPEAT control periods of T_NSUB substeps."""
    lanes_pad(W, nb)
    call_compiled(lanes_ref, lanes_run, _lanes_run_args(W, TASK, i0))


N_SUMMARY = 8 + N_TERMS
S_RETURN, S_STATUS, S_STEPS, S_POURED, S_QL_MAX, S_EFFORT, S_INTERRUPTIONS, S_ETA_DOT_MIN, S_TERMS = range(9)
"""Summary row of a rollout; S_TERMS.. S_TERMS + N_TERMS - 1 hold each reward term's episode sum."""
N_TRACK = N_EPISODE + 8
ROLLOUT_CHUNKS = 8
"""rollout_pid_batch splits the envs into at most this many chunks (threads take whole chunks): envs that end
leave their lane to a running env of the same chunk, so bigger chunks waste fewer lanes (measured on 2 cores:
4,000 episodes/s with 2-4 chunks, 3,800 with 8, 3,300 with 16)."""
TR_TOTAL, TR_QL_MAX, TR_ETA_DOT_MIN, TR_FLOWING, TR_INTERRUPTIONS, TR_STEPS, TR_POURED, TR_STATUS = range(
    N_EPISODE, N_TRACK
)
"""A rollout tracker row starts with an episode row (E_* columns: _score keeps the settled time there), then
the episode's running sums and extremes."""


@njit(**INLINED)
def _track_start(X, i, tr, k):
    """Row k of the rollout tracker for env i at the episode's start."""
    for c in range(N_EPISODE):
        tr[k, c] = 0.0
    tr[k, TR_STATUS] = RUNNING
    tr[k, TR_TOTAL] = 0.0
    tr[k, TR_QL_MAX] = abs(X[i, QL])
    tr[k, TR_ETA_DOT_MIN] = X[i, DQL] - X[i, DQT]
    tr[k, TR_FLOWING] = 0.0
    tr[k, TR_POURED] = 0.0
    tr[k, TR_INTERRUPTIONS] = 0.0
    tr[k, TR_STEPS] = 0.0


@njit(**INLINED)
def _track_step(X, i, h_before, score, tr, k, out):
    """Account one agent step of env i (tracker row k, summary row out[i]); returns the status."""
    status, t0, t1, t2, t3, t4, t5, t6 = score
    tr[k, TR_TOTAL] += t0 + t1 + t2 + t3 + t4 + t5 + t6
    out[i, S_TERMS] += t0
    out[i, S_TERMS + 1] += t1
    out[i, S_TERMS + 2] += t2
    out[i, S_TERMS + 3] += t3
    out[i, S_TERMS + 4] += t4
    out[i, S_TERMS + 5] += t5
    out[i, S_TERMS + 6] += t6
    tr[k, TR_STEPS] += 1.0
    tr[k, TR_QL_MAX] = max(tr[k, TR_QL_MAX], abs(X[i, QL]))
    tr[k, TR_ETA_DOT_MIN] = min(tr[k, TR_ETA_DOT_MIN], X[i, DQL] - X[i, DQT])
    now = X[i, HS] < h_before  # outflow over this step (as evaluation.outflow_interruptions reads the level)
    if now and tr[k, TR_FLOWING] == 0.0 and tr[k, TR_POURED] != 0.0:
        tr[k, TR_INTERRUPTIONS] += 1.0  # a restart; the first start is none
    tr[k, TR_FLOWING] = 1.0 if now else 0.0
    tr[k, TR_POURED] = 1.0 if now else tr[k, TR_POURED]
    tr[k, TR_STATUS] = status
    return status


@njit(**INLINED)
def _track_end(X, i, P, tr, k, out):
    out[i, S_RETURN] = tr[k, TR_TOTAL]
    out[i, S_STATUS] = tr[k, TR_STATUS]
    out[i, S_STEPS] = tr[k, TR_STEPS]
    out[i, S_POURED] = poured_mass(X[i, HS], P[i, I_MP0], P[i, I_HS0])
    out[i, S_QL_MAX] = tr[k, TR_QL_MAX]
    out[i, S_EFFORT] = X[i, EFFORT]
    out[i, S_INTERRUPTIONS] = tr[k, TR_INTERRUPTIONS]
    out[i, S_ETA_DOT_MIN] = tr[k, TR_ETA_DOT_MIN]


@njit(**KERNEL)
def _rollout_one(X, i, K, P, Pc, TASK, n_steps, w3_lo, w3_hi, out, tr, k, advance_ref):
    """Env i's whole episode under the sampled PID (9), one env at a time (summary in out[i])."""
    _track_start(X, i, tr, k)
    for _ in range(n_steps):
        h = X[i, HS]
        w3, e = pid_sample(X, i, K, w3_lo, w3_hi)
        before = _state_row(X, i)
        _hold(X, i, w3, K, P, Pc, TASK, advance_ref)
        score = _score(X, i, before, P, TASK, tr, k)
        pid_integrate(X, i, e, TASK[i, T_DT] * TASK[i, T_REPEAT])
        if _ends(_track_step(X, i, h, score, tr, k, out), TASK, i):
            break
    _track_end(X, i, P, tr, k, out)


@njit(**KERNEL)
def _rollout_lanes(X, K, P, Pc, TASK, n_steps, w3_lo, w3_hi, out, lo, hi, lanes_ref):
    """The episodes of envs lo..hi-1 (sharing their timing) in lockstep, LANES envs per lane set: the
    same numbers as :func:`_rollout_one`. Envs that end leave their lane to the last running env."""
    n = hi - lo
    n_sets = (n + LANES - 1) // LANES
    W = np.zeros((n_sets, N_ROWS * LANES))
    tr = np.empty((n, N_TRACK))
    env = np.empty(n, dtype=np.int64)  # running envs, by position: lane set p // LANES, lane p % LANES
    e = np.empty(n)
    h = np.empty(n)
    for p in range(n):
        env[p] = lo + p
        _track_start(X, lo + p, tr, p)
        lanes_load(W[p // LANES], p % LANES, X, lo + p, 0.0, K, P, Pc)
    running = n
    for _ in range(n_steps):
        if running == 0:
            break
        for p in range(running):  # the PID samples each env's state (the lane holds the same state)
            i = env[p]
            h[p] = X[i, HS]
            w3, e[p] = pid_sample(X, i, K, w3_lo, w3_hi)
            lanes_reload(W[p // LANES], p % LANES, X, i, w3)
        for q in range((running + LANES - 1) // LANES):
            _advance_lanes(W[q], min(LANES, running - q * LANES), TASK, lo, lanes_ref)
        p = 0
        while p < running:
            i = env[p]
            Wp = W[p // LANES]
            before = _state_row(X, i)
            lanes_store(Wp, p % LANES, X, i)
            score = _score(X, i, before, P, TASK, tr, i - lo)
            pid_integrate(X, i, e[p], TASK[i, T_DT] * TASK[i, T_REPEAT])
            if not _ends(_track_step(X, i, h[p], score, tr, i - lo, out), TASK, i):
                p += 1
                continue
            _track_end(X, i, P, tr, i - lo, out)
            running -= 1  # the last running env takes over position p (and is scored next)
            if p < running:
                env[p] = env[running]
                h[p] = h[running]
                e[p] = e[running]
                lanes_copy(W[running // LANES], running % LANES, Wp, p % LANES)
    for p in range(running):  # n_steps reached
        _track_end(X, env[p], P, tr, env[p] - lo, out)


@njit(**CACHED)
def rollout_pid(X, K, P, Pc, TASK, n_steps, w3_lo, w3_hi, advance_ref):
    """Run env 0 under the sampled PID (9) for up to n_steps agent steps; returns its summary row."""
    out = np.zeros((1, N_SUMMARY))
    _rollout_one(X, ROW0, K, P, Pc, TASK, n_steps, w3_lo, w3_hi, out, np.empty((1, N_TRACK)), ROW0, advance_ref)
    return out[0]


@njit(**KERNEL, parallel=True)
def rollout_pid_batch(X, K, P, Pc, TASK, n_steps, w3_lo, w3_hi, advance_ref, lanes_ref):
    """:func:`rollout_pid` for every row of X (a population of gains in K), spread over threads: the same
    numbers, computed LANES envs at a time (SIMD) where envs share their timing."""
    n = X.shape[0]
    out = np.zeros((n, N_SUMMARY))
    n_chunks = lane_chunks(n, ROLLOUT_CHUNKS)
    _check_integrators(X, K, P, Pc, TASK, advance_ref, lanes_ref)
    (a0, a1), (r0, r1) = advance_ref, lanes_ref  # a parfor takes no tuples: rebuilt in the loop
    for c in prange(n_chunks):
        lo, hi = lane_chunk(n, c, n_chunks)
        if hi - lo >= LANES_MIN and _same_timing(TASK, lo, hi):
            _rollout_lanes(X, K, P, Pc, TASK, n_steps, w3_lo, w3_hi, out, lo, hi, (r0, r1))
        else:
            tr = np.empty((hi - lo, N_TRACK))
            for i in range(lo, hi):
                _rollout_one(X, i, K, P, Pc, TASK, n_steps, w3_lo, w3_hi, out, tr, i - lo, (a0, a1))
    return out


# Observations and actions, shared by the scalar and the vector env ---------------------


@vectorize(["float64(float64, float64, float64)"], cache=True)
def action_to_w3(action, w3_lo, w3_hi):
    """Normalised action in [-1, 1] -> w3 [rad], affine onto [w3_lo, w3_hi] (no clipping)."""
    return w3_lo + (action + 1.0) * 0.5 * (w3_hi - w3_lo)


@njit(**INLINED)
def _obs_value(obs, t, j, value, scale, low, high):
    """obs[t, j] = the float32 value divided by scale[j], clipped to [low[j], high[j]] (NaN, which clipping
    would pass through, reads low[j]: a non-finite state never reaches an agent)."""
    x = np.float64(np.float32(value)) / scale[j]
    obs[t, j] = min(max(x, low[j]), high[j]) if x == x else low[j]


@njit(**INLINED)
def _observe_scenario(X, i, K, P, Pc, TASK, E, mode, scale, low, high, obs, t):
    """The scenario as the controller knows it (target over the nominal m_p0, initial level); the plant's
    mismatch (privileged) in OBS_SCENARIO_PRIVILEGED."""
    _obs_value(obs, t, OS_TARGET, TASK[i, T_TARGET] / Pc[i, I_MP0], scale, low, high)
    _obs_value(obs, t, OS_HS0, Pc[i, I_HS0] / Pc[i, I_HT], scale, low, high)
    if mode == OBS_SCENARIO_PRIVILEGED:
        _obs_value(obs, t, OS_C, P[i, I_C] / Pc[i, I_C] if Pc[i, I_C] > 0.0 else 1.0, scale, low, high)
        _obs_value(obs, t, OS_MT, P[i, I_MT] / Pc[i, I_MT], scale, low, high)
        _obs_value(obs, t, OS_R, P[i, I_RT] / Pc[i, I_RT], scale, low, high)


@njit(**INLINED)
def _observe_measured(X, i, K, P, Pc, TASK, E, scale, low, high, obs, t):
    _obs_value(obs, t, O_Q1_ERR, X[i, Q1] - K[i, K_QD1], scale, low, high)
    _obs_value(obs, t, O_Q2_ERR, X[i, Q2] - K[i, K_QD2], scale, low, high)
    _obs_value(obs, t, O_QT, X[i, QT], scale, low, high)
    _obs_value(obs, t, O_DQ1, X[i, DQ1], scale, low, high)
    _obs_value(obs, t, O_DQ2, X[i, DQ2], scale, low, high)
    _obs_value(obs, t, O_DQT, X[i, DQT], scale, low, high)
    _obs_value(obs, t, O_ET, K[i, K_QDT] - X[i, QT], scale, low, high)
    _obs_value(obs, t, O_TARGET, TASK[i, T_TARGET] / Pc[i, I_MP0], scale, low, high)
    _obs_value(obs, t, O_TIME, E[i, E_TIME] / TASK[i, T_EPISODE_TIME], scale, low, high)
    _obs_value(obs, t, O_PREV_ACTION, E[i, E_PREV_ACTION], scale, low, high)


@njit(**INLINED)
def _observe_load_cell(X, i, P, Pc, scale, low, high, obs, t):
    """The load cell in the target's unit: the plant's poured mass over the nominal m_p0 (as obs O_TARGET)."""
    _obs_value(obs, t, O_POURED, poured_mass(X[i, HS], P[i, I_MP0], P[i, I_HS0]) / Pc[i, I_MP0], scale, low, high)


@njit(**INLINED)
def _observe_full(X, i, P, scale, low, high, obs, t):
    _obs_value(obs, t, O_QL, X[i, QL], scale, low, high)
    _obs_value(obs, t, O_DQL, X[i, DQL], scale, low, high)
    _obs_value(obs, t, O_LEVEL, X[i, HS] / P[i, I_HS0], scale, low, high)


@njit(**GLUE)
def _observe(X, i, K, P, Pc, TASK, E, mode, scale, low, high, obs, t):
    """:func:`observe` into row t of the 2-D float32 obs (no array views in the batched kernels)."""
    if mode >= OBS_SCENARIO:
        _observe_scenario(X, i, K, P, Pc, TASK, E, mode, scale, low, high, obs, t)
        return
    _observe_measured(X, i, K, P, Pc, TASK, E, scale, low, high, obs, t)
    if mode >= OBS_LOAD_CELL:
        _observe_load_cell(X, i, P, Pc, scale, low, high, obs, t)
    if mode == OBS_FULL:
        _observe_full(X, i, P, scale, low, high, obs, t)


@njit(**GLUE)
def _observe_rows(X, lo, hi, K, P, Pc, TASK, E, mode, scale, low, high, obs):
    """:func:`_observe` of envs lo..hi-1 into their rows of obs, one branch-free loop per part."""
    if mode >= OBS_SCENARIO:
        for i in range(lo, hi):
            _observe_scenario(X, i, K, P, Pc, TASK, E, mode, scale, low, high, obs, i)
        return
    for i in range(lo, hi):
        _observe_measured(X, i, K, P, Pc, TASK, E, scale, low, high, obs, i)
    if mode >= OBS_LOAD_CELL:
        for i in range(lo, hi):
            _observe_load_cell(X, i, P, Pc, scale, low, high, obs, i)
    if mode == OBS_FULL:
        for i in range(lo, hi):
            _observe_full(X, i, P, scale, low, high, obs, i)


@njit(**CACHED)
def observe(X, i, K, P, Pc, TASK, E, mode, scale, low, high, out):
    """Write env i's observation (layout ``mode``; tables in PourEnv's docstring) into out (float32)."""
    _observe(X, i, K, P, Pc, TASK, E, mode, scale, low, high, out.reshape((1, out.shape[0])), ROW0)


@njit(**INLINED)
def applied_w3(a, TASK, i, w3_lo, w3_hi):
    """The w3 [rad] env i applies for the clipped normalised action a: affine onto [w3_lo, w3_hi], then at most
    T_W3_CEILING (the whole pour's upright, 0; inf in the outpouring task)."""
    return min(action_to_w3(a, w3_lo, w3_hi), TASK[i, T_W3_CEILING])


@njit(**GLUE)
def act_w3(X, i, action, K, P, Pc, TASK, E, terms, w3_lo, w3_hi, advance_ref):
    """One w3-mode agent step of env i: clip the action, map it to w3, hold it, score. Returns the status."""
    a = min(max(action, -1.0), 1.0)
    status = control_step(X, i, applied_w3(a, TASK, i, w3_lo, w3_hi), K, P, Pc, TASK, E, terms, advance_ref)
    E[i, E_TIME] += TASK[i, T_DT] * TASK[i, T_REPEAT]
    E[i, E_PREV_ACTION] = a
    return status


@njit(**GLUE)
def _step_w3_rows(i, actions, X, K, P, Pc, TASK, E, terms, status, obs, mode, scale, low, high, w3_lo, w3_hi, adv_ref):
    status[i] = act_w3(X, i, actions[i], K, P, Pc, TASK, E, terms[i], w3_lo, w3_hi, adv_ref)
    _observe(X, i, K, P, Pc, TASK, E, mode, scale, low, high, obs, i)


@njit(**KERNEL)
def step_w3_range(
    actions, X, K, P, Pc, TASK, E, terms, status, obs, mode, scale, low, high, w3_lo, w3_hi, lo, hi, W, advance_ref,
    lanes_ref,
):  # fmt: skip
    """w3-mode agent step of envs lo..hi-1, LANES at a time in lane set W where they share their timing (the same
    numbers as one env at a time: :func:`act_w3` then :func:`observe`). :func:`step_w3_parallel` calls it through
    its reference (:func:`pour_env.lanes.compiled_ref`), so it compiles once for both."""
    if hi - lo < LANES_MIN or not _same_timing(TASK, lo, hi):
        for i in range(lo, hi):
            _step_w3_rows(
                i, actions, X, K, P, Pc, TASK, E, terms, status, obs, mode, scale, low, high, w3_lo, w3_hi, advance_ref
            )
        return
    for b0 in range(lo, hi, LANES):
        nb = min(LANES, hi - b0)
        for j in range(nb):
            a = min(max(actions[b0 + j], -1.0), 1.0)
            lanes_load(W, j, X, b0 + j, applied_w3(a, TASK, b0 + j, w3_lo, w3_hi), K, P, Pc)
        _advance_lanes(W, nb, TASK, b0, lanes_ref)
        for j in range(nb):
            i = b0 + j
            before = _state_row(X, i)
            lanes_store(W, j, X, i)
            status[i] = _put_terms(terms, i, _score(X, i, before, P, TASK, E, i))
            E[i, E_TIME] += TASK[i, T_DT] * TASK[i, T_REPEAT]
            E[i, E_PREV_ACTION] = min(max(actions[i], -1.0), 1.0)
        _observe_rows(X, b0, b0 + nb, K, P, Pc, TASK, E, mode, scale, low, high, obs)


@njit(**KERNEL, parallel=True)
def step_w3_parallel(
    step_ref, actions, X, K, P, Pc, TASK, E, terms, status, obs, mode, scale, low, high, w3_lo, w3_hi, advance_ref,
    lanes_ref,
):  # fmt: skip
    """:func:`step_w3_range` (through ``step_ref``, its :func:`pour_env.lanes.compiled_ref`) of every env (rows),
    spread over threads in lane-set chunks (the same numbers)."""
    n = X.shape[0]
    n_chunks = lane_chunks(n, MAX_CHUNKS)
    _check_integrators(X, K, P, Pc, TASK, advance_ref, lanes_ref)
    head = (actions, X, K, P, Pc, TASK, E, terms, status, obs, mode, scale, low, high, w3_lo, w3_hi, ROW0, n)
    check_compiled(step_ref, step_w3_range, (*head, np.empty(0), advance_ref, lanes_ref))
    (s0, s1), (a0, a1), (r0, r1) = step_ref, advance_ref, lanes_ref  # a parfor takes no tuples: rebuilt in the loop
    for c in prange(n_chunks):
        lo, hi = lane_chunk(n, c, n_chunks)
        args = (actions, X, K, P, Pc, TASK, E, terms, status, obs, mode, scale, low, high, w3_lo, w3_hi, lo, hi)
        call_compiled((s0, s1), step_w3_range, (*args, lanes_new(), (a0, a1), (r0, r1)))


@njit(**CACHED)
def step_w3_single(
    X, K, P, Pc, TASK, E, terms, status, outflowing, obs, mode, scale, low, high, w3_lo, w3_hi, advance_ref, action
):
    """The scalar env's w3 step of row 0 in one compiled call (status and outflowing written to their rows):
    returns (status, terminated, reward, poured_mass [kg], target_mass [kg], h_s [m], eta [rad], q_l [rad],
    time [s], outflowing, settled_time [s], cost, then the N_TERMS reward terms)."""
    h_before = X[0, HS]
    status[0] = act_w3(X, ROW0, action, K, P, Pc, TASK, E, terms[ROW0], w3_lo, w3_hi, advance_ref)
    outflowing[0] = X[0, HS] < h_before
    _observe(X, ROW0, K, P, Pc, TASK, E, mode, scale, low, high, obs, ROW0)
    t = terms[0]
    return (
        status[0],
        _ends(status[0], TASK, ROW0),
        t[0] + t[1] + t[2] + t[3] + t[4] + t[5] + t[6],
        poured_mass(X[0, HS], P[0, I_MP0], P[0, I_HS0]),
        TASK[0, T_TARGET],
        X[0, HS],
        X[0, QL] - X[0, QT],
        X[0, QL],
        E[0, E_TIME],
        outflowing[0],
        E[0, E_SETTLED],
        _cost(X, ROW0, status[0], TASK),
        t[0],
        t[1],
        t[2],
        t[3],
        t[4],
        t[5],
        t[6],
    )


N_INFO = 8
INFO_POURED, INFO_TARGET, INFO_HS, INFO_ETA, INFO_QL, INFO_TIME, INFO_SETTLED, INFO_COST = range(N_INFO)
"""Rows of :func:`info_columns`: the float entries of every env's info."""


@njit(**CACHED)
def info_columns(X, P, TASK, E, status):
    """The float info entries of every env in one call (rows INFO_*): poured mass [kg], target [kg], h_s [m],
    eta [rad], q_l [rad], time [s], settled time [s], and the constrained-RL cost (:func:`_cost`)."""
    n = X.shape[0]
    out = np.empty((N_INFO, n))
    for i in range(n):
        out[INFO_POURED, i] = poured_mass(X[i, HS], P[i, I_MP0], P[i, I_HS0])
        out[INFO_TARGET, i] = TASK[i, T_TARGET]
        out[INFO_HS, i] = X[i, HS]
        out[INFO_ETA, i] = X[i, QL] - X[i, QT]
        out[INFO_QL, i] = X[i, QL]
        out[INFO_TIME, i] = E[i, E_TIME]
        out[INFO_SETTLED, i] = E[i, E_SETTLED]
        out[INFO_COST, i] = _cost(X, i, status[i], TASK)
    return out


N_SCENARIO_ROW = N_STATE + 2 * N_PARAMS + N_CTRL + 1
"""A scenario as one row (``Scenario.reset_row``): initial state, plant, nominal model, controller row, target."""
_R_P, _R_PC, _R_K, R_TARGET = N_STATE, N_STATE + N_PARAMS, N_STATE + 2 * N_PARAMS, N_STATE + 2 * N_PARAMS + N_CTRL


def scenario_row(x0, plant, nominal, controller, target_mass: float) -> np.ndarray:
    """The reset row of a scenario (layout N_SCENARIO_ROW) from its state, model and controller rows and target [kg]."""
    return np.concatenate([x0, plant, nominal, controller, [target_mass]])


@njit(**CACHED)
def reset_rows(envs, src, R, X, K, P, Pc, TASK, E, terms, status, outflowing, obs, mode, scale, low, high):
    """Start each env envs[j] on the scenario row R[src[j]] (layout N_SCENARIO_ROW): its state, model and
    controller rows, target, a zero episode row and reward terms, status RUNNING, outflowing (eta rising with the
    surface at the rim), and its first observation."""
    for j in range(envs.shape[0]):
        i, r = envs[j], src[j]
        for c in range(N_STATE):
            X[i, c] = R[r, c]
        for c in range(N_PARAMS):
            P[i, c] = R[r, _R_P + c]
            Pc[i, c] = R[r, _R_PC + c]
        for c in range(N_CTRL):
            K[i, c] = R[r, _R_K + c]
        TASK[i, T_TARGET] = R[r, R_TARGET]
        for c in range(N_EPISODE):
            E[i, c] = 0.0
        for c in range(N_TERMS):
            terms[i, c] = 0.0
        status[i] = RUNNING
        rim = rim_level(X[i, QL] - X[i, QT], P[i, I_RT], P[i, I_HT])[0]
        outflowing[i] = outflow_on(X[i, DQL], X[i, DQT], rim, X[i, HS] * (1.0 + RIM_ROUNDING))
        _observe(X, i, K, P, Pc, TASK, E, mode, scale, low, high, obs, i)

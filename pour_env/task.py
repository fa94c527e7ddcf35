"""The pouring task: one control step with its reward terms and episode end, compiled.

The scalar env, the vector env and the batched pid_gains rollouts all call
:func:`control_step`, so a reward is computed once, from the post-step state.

Reward per control step of length T [s] (weights are env keyword arguments):

    mass    = -w_mass  * |m_poured - m_target| / m_target * T
    excess  = -w_excess * max(m_poured - m_target, 0) / mass_tolerance * T
    slosh   = -w_slosh * (q_l / q_l_ref)^2 * T
    time    = -w_time  * T
    success = +w_success   once, when the episode ends in success
    failure = -w_failure   once, when it ends by over-pouring or leaving the model's domain

Task row layout (columns of TASK): see the T_* indices below.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange, vectorize

from pour_env.model import I_C, I_HS0, I_HT, I_MP0, I_MT, I_RT
from pour_env.params import critical_angle
from pour_env.sim import (
    DQ1,
    DQ2,
    DQL,
    DQT,
    EFFORT,
    HOLD_W3,
    HS,
    K_QD1,
    K_QD2,
    K_QDT,
    N_STATE,
    Q1,
    Q2,
    QL,
    QT,
    Z,
    _advance_one,
    pid_sample,
)

N_TASK = 16
(T_TARGET, T_TOL, T_W_MASS, T_W_SLOSH, T_W_TIME, T_W_SUCCESS, T_W_FAILURE, T_QL_REF,
 T_FLOW_TOL, T_RATE_TOL, T_QL_TOL, T_DT, T_NSUB, T_REPEAT, T_EPISODE_TIME, T_W_EXCESS) = range(N_TASK)

RUNNING, SUCCESS, OVERPOUR, OUT_OF_DOMAIN = 0, 1, 2, 3
"""Episode status codes returned by :func:`control_step`."""
N_TERMS = 6
R_MASS, R_EXCESS, R_SLOSH, R_TIME, R_SUCCESS, R_FAILURE = range(N_TERMS)
TERM_NAMES = ("mass", "excess", "slosh", "time", "success", "failure")

H_MIN_FRACTION = 0.02
"""The model's domain ends when less than this fraction of the initial level is left."""
QL_MAX = 1.2
"""... or the surface tilts by more than this [rad] (the pendulum model is a small-slosh model)."""


@njit(cache=True)
def in_domain(X, i, P):
    """Whether env i's state lies where the model's formulas hold (docs/MODEL.md)."""
    for j in range(N_STATE):
        if not math.isfinite(X[i, j]):
            return False
    h = X[i, HS]
    if h < H_MIN_FRACTION * P[I_HS0]:
        return False
    eta = X[i, QL] - X[i, QT]
    if eta >= 0.5 * math.pi - 1e-3 or eta <= -critical_angle(h, P[I_RT], P[I_HT]):
        return False  # tank emptied sideways, or liquid over the back rim
    return abs(X[i, QL]) < QL_MAX and abs(X[i, DQT]) < 50.0 and abs(X[i, DQL]) < 200.0 \
        and abs(X[i, DQ1]) < 50.0 and abs(X[i, DQ2]) < 50.0


@njit(cache=True)
def poured_mass(X, i, P):
    """Liquid poured so far [kg], eq. (1): m_p0 - m_p(h_s)."""
    return P[I_MP0] * (1.0 - X[i, HS] / P[I_HS0])


@njit(cache=True)
def control_step(X, i, w3, K, P, Pc, TASK, terms):
    """Hold w3 [rad] on env i for one agent step (TASK[T_REPEAT] control periods), then score it.

    Writes the reward terms into ``terms`` (length N_TERMS) and returns the status.
    A state that leaves the model's domain is restored to the last good one
    (finite observation) and ends the episode.
    """
    Ti = TASK[i]
    step_time = Ti[T_DT] * Ti[T_REPEAT]
    before = X[i].copy()
    for _ in range(int(Ti[T_REPEAT])):
        _advance_one(X, i, w3, HOLD_W3, K, P, Pc, Ti[T_DT], int(Ti[T_NSUB]))
    Pi = P[i]
    for j in range(N_TERMS):
        terms[j] = 0.0
    if not in_domain(X, i, Pi):
        X[i, :] = before
        terms[R_FAILURE] = -Ti[T_W_FAILURE]
        return OUT_OF_DOMAIN
    target = Ti[T_TARGET]
    err = poured_mass(X, i, Pi) - target
    ql = X[i, QL] / Ti[T_QL_REF]
    terms[R_MASS] = -Ti[T_W_MASS] * abs(err) / target * step_time
    terms[R_EXCESS] = -Ti[T_W_EXCESS] * max(err, 0.0) / Ti[T_TOL] * step_time
    terms[R_SLOSH] = -Ti[T_W_SLOSH] * ql * ql * step_time
    terms[R_TIME] = -Ti[T_W_TIME] * step_time
    if err > Ti[T_TOL]:
        terms[R_FAILURE] = -Ti[T_W_FAILURE]
        return OVERPOUR
    flow = Pi[I_MP0] / Pi[I_HS0] * (before[HS] - X[i, HS]) / step_time
    if (abs(err) <= Ti[T_TOL] and flow <= Ti[T_FLOW_TOL] and abs(X[i, DQT]) <= Ti[T_RATE_TOL]
            and abs(X[i, QL]) <= Ti[T_QL_TOL] and abs(X[i, DQL]) <= 5.0 * Ti[T_QL_TOL]):
        terms[R_SUCCESS] = Ti[T_W_SUCCESS]
        return SUCCESS
    return RUNNING


@njit(cache=True)
def pid_step(X, i, K, P, Pc, TASK, terms, w3_lo, w3_hi):
    """One agent step of the sampled PID (9): w3 from the state, clipped to [w3_lo, w3_hi] [rad], held
    for the step; then z += step_time * e. Returns (status, w3)."""
    w3, e = pid_sample(X, i, K, w3_lo, w3_hi)
    status = control_step(X, i, w3, K, P, Pc, TASK, terms)
    X[i, Z] += TASK[i, T_DT] * TASK[i, T_REPEAT] * e
    return status, w3


N_SUMMARY = 8 + N_TERMS
S_RETURN, S_STATUS, S_STEPS, S_POURED, S_QL_MAX, S_EFFORT, S_INTERRUPTIONS, S_ETA_DOT_MIN, S_TERMS = range(9)
"""Summary row of a rollout; S_TERMS.. S_TERMS + N_TERMS - 1 hold each reward term's episode sum."""


@njit(cache=True)
def _rollout_one(X, i, K, P, Pc, TASK, n_steps, w3_lo, w3_hi, out):
    terms = np.zeros(N_TERMS)
    total = 0.0
    status = RUNNING
    ql_max = abs(X[i, QL])
    eta_dot_min = X[i, DQL] - X[i, DQT]
    flowing = X[i, DQL] > X[i, DQT]
    interruptions = 0
    steps = 0
    for _ in range(n_steps):
        h = X[i, HS]
        status, _ = pid_step(X, i, K, P, Pc, TASK, terms, w3_lo, w3_hi)
        total += terms[0] + terms[1] + terms[2] + terms[3] + terms[4] + terms[5]
        for j in range(N_TERMS):
            out[S_TERMS + j] += terms[j]
        steps += 1
        ql_max = max(ql_max, abs(X[i, QL]))
        eta_dot_min = min(eta_dot_min, X[i, DQL] - X[i, DQT])
        now = X[i, HS] < h
        if now and not flowing and steps > 1:
            interruptions += 1
        flowing = now
        if status != RUNNING:
            break
    out[S_RETURN] = total
    out[S_STATUS] = status
    out[S_STEPS] = steps
    out[S_POURED] = poured_mass(X, i, P[i])
    out[S_QL_MAX] = ql_max
    out[S_EFFORT] = X[i, EFFORT]
    out[S_INTERRUPTIONS] = interruptions
    out[S_ETA_DOT_MIN] = eta_dot_min


@njit(cache=True)
def rollout_pid(X, K, P, Pc, TASK, n_steps, w3_lo, w3_hi):
    """Run env 0 under the sampled PID (9) for up to n_steps agent steps; returns its summary row."""
    out = np.zeros(N_SUMMARY)
    _rollout_one(X, 0, K, P, Pc, TASK, n_steps, w3_lo, w3_hi, out)
    return out


@njit(cache=True, parallel=True)
def rollout_pid_batch(X, K, P, Pc, TASK, n_steps, w3_lo, w3_hi):
    """:func:`rollout_pid` for every row of X (a population of gains in K), spread over threads."""
    out = np.zeros((X.shape[0], N_SUMMARY))
    for i in prange(X.shape[0]):
        _rollout_one(X, i, K, P, Pc, TASK, n_steps, w3_lo, w3_hi, out[i])
    return out


def summary_dict(row, step_time: float) -> dict:
    """The pid_gains episode summary as ``info`` entries (SI units)."""
    status = int(row[S_STATUS])
    return {"episode_return": float(row[S_RETURN]), "steps": int(row[S_STEPS]),
            "episode_time": float(row[S_STEPS] * step_time), "final_poured_mass": float(row[S_POURED]),
            "q_l_abs_max": float(row[S_QL_MAX]), "control_effort": float(row[S_EFFORT]),
            "outflow_interruptions": int(row[S_INTERRUPTIONS]), "eta_dot_min": float(row[S_ETA_DOT_MIN]),
            "success": status == SUCCESS,
            "episode_reward_terms": dict(zip(TERM_NAMES, (float(v) for v in row[S_TERMS:S_TERMS + N_TERMS])))}


# Observations and actions, shared by the scalar and the vector env ---------------------

OBS_MEASURED, OBS_LOAD_CELL, OBS_FULL, OBS_SCENARIO = 0, 1, 2, 3
N_EPISODE = 2
E_TIME, E_PREV_ACTION = range(N_EPISODE)
"""Per-env episode row: elapsed time [s], previous (clipped) normalised action."""


@vectorize(["float64(float64, float64, float64)"], cache=True)
def action_to_w3(action, w3_lo, w3_hi):
    """Normalised action in [-1, 1] -> w3 [rad], affine onto [w3_lo, w3_hi] (no clipping)."""
    return w3_lo + (action + 1.0) * 0.5 * (w3_hi - w3_lo)


@njit(cache=True)
def observe(X, i, K, P, Pc, TASK, E, mode, scale, low, high, out):
    """Write env i's observation (layout ``mode``; tables in PourEnv's docstring) into out (float32)."""
    Pi, Pci = P[i], Pc[i]
    n = 0
    if mode == OBS_SCENARIO:
        out[0] = TASK[i, T_TARGET] / Pi[I_MP0]
        out[1] = Pi[I_HS0] / Pi[I_HT]
        out[2] = Pi[I_C] / Pci[I_C] if Pci[I_C] > 0.0 else 1.0
        out[3] = Pi[I_MT] / Pci[I_MT]
        out[4] = Pi[I_RT] / Pci[I_RT]
        n = 5
    else:
        out[0] = X[i, Q1] - K[i, K_QD1]
        out[1] = X[i, Q2] - K[i, K_QD2]
        out[2] = X[i, QT]
        out[3] = X[i, DQ1]
        out[4] = X[i, DQ2]
        out[5] = X[i, DQT]
        out[6] = K[i, K_QDT] - X[i, QT]
        out[7] = TASK[i, T_TARGET] / Pci[I_MP0]
        out[8] = E[i, E_TIME] / TASK[i, T_EPISODE_TIME]
        out[9] = E[i, E_PREV_ACTION]
        n = 10
        if mode >= OBS_LOAD_CELL:
            out[10] = poured_mass(X, i, Pi) / Pi[I_MP0]
            n = 11
        if mode == OBS_FULL:
            out[11] = X[i, QL]
            out[12] = X[i, DQL]
            out[13] = X[i, HS] / Pi[I_HS0]
            n = 14
    for j in range(n):
        out[j] = min(max(out[j] / scale[j], low[j]), high[j])


@njit(cache=True)
def act_w3(X, i, action, K, P, Pc, TASK, E, terms, w3_lo, w3_hi):
    """One w3-mode agent step of env i: clip the action, map it to w3, hold it, score. Returns the status."""
    a = min(max(action, -1.0), 1.0)
    status = control_step(X, i, action_to_w3(a, w3_lo, w3_hi), K, P, Pc, TASK, terms)
    E[i, E_TIME] += TASK[i, T_DT] * TASK[i, T_REPEAT]
    E[i, E_PREV_ACTION] = a
    return status


@njit(cache=True)
def _step_w3_rows(i, actions, X, K, P, Pc, TASK, E, terms, status, obs, mode, scale, low, high, w3_lo, w3_hi):
    status[i] = act_w3(X, i, actions[i], K, P, Pc, TASK, E, terms[i], w3_lo, w3_hi)
    observe(X, i, K, P, Pc, TASK, E, mode, scale, low, high, obs[i])


@njit(cache=True)
def step_w3_batch(actions, X, K, P, Pc, TASK, E, terms, status, obs, mode, scale, low, high, w3_lo, w3_hi):
    """w3-mode agent step of every env (rows), writing status, reward terms and observations."""
    for i in range(X.shape[0]):
        _step_w3_rows(i, actions, X, K, P, Pc, TASK, E, terms, status, obs, mode, scale, low, high, w3_lo, w3_hi)


@njit(cache=True, parallel=True)
def step_w3_batch_parallel(actions, X, K, P, Pc, TASK, E, terms, status, obs, mode, scale, low, high, w3_lo, w3_hi):
    """:func:`step_w3_batch` spread over threads."""
    for i in prange(X.shape[0]):
        _step_w3_rows(i, actions, X, K, P, Pc, TASK, E, terms, status, obs, mode, scale, low, high, w3_lo, w3_hi)


@njit(cache=True)
def step_w3_single(action, X, K, P, Pc, TASK, E, terms, obs, mode, scale, low, high, w3_lo, w3_hi):
    """The scalar env's w3 step in one compiled call: returns (status, reward, poured_mass [kg],
    h_s [m], eta [rad], q_l [rad], time [s], outflowing)."""
    h_before = X[0, HS]
    status = act_w3(X, 0, action, K, P, Pc, TASK, E, terms[0], w3_lo, w3_hi)
    observe(X, 0, K, P, Pc, TASK, E, mode, scale, low, high, obs[0])
    t = terms[0]
    reward = t[0] + t[1] + t[2] + t[3] + t[4] + t[5]
    return (status, reward, poured_mass(X, 0, P[0]), X[0, HS], X[0, QL] - X[0, QT], X[0, QL], E[0, E_TIME],
            X[0, HS] < h_before)

"""Many envs at once: LANES envs per SIMD lane set, and the batched :func:`advance`.

Each RK stage of :func:`pour_env.sim.advance_one` runs as loops over the lanes of a lane set that
LLVM turns into SIMD code; the same functions in the same order as the scalar path, so the numbers
are the same bit for bit. :func:`advance` steps every env of a batch (lane sets, or one env at a
time below LANES_MIN envs), :func:`advance_parallel` spreads the lane sets over threads; the task's
kernels (pour_env/task.py) drive the ``lanes_*`` functions themselves, and call the compiled integrators through
their addresses (:func:`call_compiled`), so each compiles once.
"""

from __future__ import annotations

import hashlib
import operator

import numpy as np
from numba import njit, prange, typeof, types
from numba.core.errors import RequireLiteralValue, TypingError
from numba.core.typing import signature
from numba.extending import intrinsic

from pour_env.model import I_HS0, I_HT, I_RT, accelerations_sc_lanes, rim_level_sc, sincos
from pour_env.params import GLUE, INLINED, KERNEL, pendulum_length
from pour_env.sim import (
    DQ1,
    DQ2,
    DQL,
    DQT,
    HS,
    N_CTRL,
    N_PARAMS,
    N_RATES,
    N_STATE,
    NO_RATE_SUM,
    Q1,
    Q2,
    QL,
    QT,
    ROW0,
    STAGE_C,
    STAGE_WEIGHT,
    Z,
    advance_one,
    control_forces,
    outflow_mode,
    rk4_finish,
)

# Lanes: LANES envs stepped together, each RK stage as loops over the lanes that LLVM vectorises.
# A lane set is one float array W of N_ROWS rows x LANES lanes (structure of arrays, row r of lane j
# at W[r * LANES + j]); constant row offsets and trip counts let LLVM prove the rows independent:
#   R_X    the state at the substep's start (rows as the columns of X)
#   R_P    the env's constants: P (N_PARAMS rows), Pc, K, then l_p(h_s0) of Pc and the held w3
#   R_S    the stage's state (9 rows), sin/cos of q1, q1 + q2, q_t, q_l, and rim_level's 3 values
#   R_L    the stage's outflow mode: h_s, l_p and its 2 derivatives, pouring (0/1); l_p(h_prev) (3 rows)
#   R_RATE the RK stage rates: the previous stage's (N_RATES rows; zeros for the first), the stage's own, then
#          the RK4 update's weighted sum of the stages' (sim.rk4_accumulate)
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
R_RATE = R_L + 8
RATE_PREV, RATE_CUR, RATE_SUM = 0, N_RATES, 2 * N_RATES
N_ROWS = R_RATE + 3 * N_RATES


@intrinsic
def _lane_rows(typingctx, W, o, n):
    """The n-tuple (W[o], W[o + LANES], ..., W[o + (n - 1) LANES]), n a compile-time constant.

    Straight-line code, one load per element, as if written out by hand (lanes_run's machine code is the
    same as with the tuples unrolled in the source), so the tuples follow N_PARAMS, N_CTRL, N_STATE and
    N_RATES at no cost; ``to_fixed_tuple`` of a strided view kept LLVM from vectorising the lane loops
    (2-4x slower)."""
    if not isinstance(n, types.IntegerLiteral):
        raise RequireLiteralValue("_lane_rows: n must be a compile-time constant")
    count = n.literal_value
    tuple_type = types.UniTuple(W.dtype, count)
    getitem_sig = signature(W.dtype, W, types.intp)

    def codegen(context, builder, sig, args):
        getitem = context.get_function(operator.getitem, getitem_sig)
        o = context.cast(builder, args[1], sig.args[1], types.intp)
        out = context.get_constant_undef(tuple_type)
        for q in range(count):
            i = builder.add(o, context.get_constant(types.intp, q * LANES))
            out = builder.insert_value(out, getitem(builder, (args[0], i)), q)
        return out

    return tuple_type(W, o, n), codegen


def _signature_key(function, arg_types, return_type) -> int:
    """A compiled function's name, argument and return types as a 64-bit number, to check a reference against its
    call."""
    name = f"{function.__module__}.{function.__qualname__}"
    text = repr((name, tuple(types.unliteral(t) for t in arg_types), return_type))
    return int.from_bytes(hashlib.blake2b(text.encode(), digest_size=8).digest(), "little", signed=True)


def compiled_ref(kernel, *args) -> tuple[int, int]:
    """kernel compiled (or loaded from numba's cache) for args' types: (the address of its machine code, its
    signature key), for :func:`call_compiled`. Valid in this process only (and its forks): never pickle one."""
    arg_types = tuple(typeof(a) for a in args)
    kernel.compile(arg_types)
    compiled = kernel.overloads[arg_types]
    address = compiled.library.get_pointer_to_function(compiled.fndesc.llvm_func_name)
    return address, _signature_key(kernel.py_func, arg_types, compiled.signature.return_type)


def _callee(kernel, args):
    """The signature kernel compiles to for the argument tuple type args, and its key."""
    arg_types = tuple(types.unliteral(t) for t in args.types)
    kernel.dispatcher.compile(arg_types)
    callee = kernel.dispatcher.overloads[arg_types].signature
    if isinstance(callee.return_type, types.Optional):
        raise TypingError(f"call_compiled: {kernel.dispatcher.__name__} returns an Optional, which it cannot pass")
    return callee, _signature_key(kernel.dispatcher.py_func, arg_types, callee.return_type)


def _raise_unless_made_for(context, builder, ref, kernel, callee, key):
    ref_key = builder.extract_value(ref, 1)
    with builder.if_then(builder.icmp_signed("!=", ref_key, context.get_constant(types.int64, key)), likely=False):
        message = f"call_compiled: the reference was not made for {kernel.dispatcher.__name__}{callee}"
        context.call_conv.return_user_exc(builder, RuntimeError, (message,))


@intrinsic
def call_compiled(typingctx, ref, kernel, args):
    """kernel(*args) through its machine code at ``ref`` (:func:`compiled_ref` for args' types), not linked into
    the caller: a function compiled on its own links in, re-optimises and re-emits all the code it calls, which
    made most of the empty-cache cold start (issue 12). Raises RuntimeError if ref was made for another function or
    other types (a stale numba cache after a callee's signature changed, too), and kernel's errors propagate as
    from a direct call; inside a prange neither reaches the caller (numba's parallel workers drop them), so a
    parallel kernel checks its references with :func:`check_compiled` before its prange."""
    callee, key = _callee(kernel, args)

    def codegen(context, builder, sig, llargs):
        _raise_unless_made_for(context, builder, llargs[0], kernel, callee, key)
        fn_type = context.call_conv.get_function_type(callee.return_type, callee.args).as_pointer()
        values = [
            context.cast(builder, builder.extract_value(llargs[2], k), args.types[k], callee.args[k])
            for k in range(len(callee.args))
        ]
        fn = builder.inttoptr(builder.extract_value(llargs[0], 0), fn_type)
        status, result = context.call_conv.call_function(builder, fn, callee.return_type, callee.args, values)
        with builder.if_then(status.is_error, likely=False):
            context.call_conv.return_status_propagate(builder, status)
        return result

    return signature(callee.return_type, types.UniTuple(types.int64, 2), kernel, args), codegen


@intrinsic
def check_compiled(typingctx, ref, kernel, args):
    """:func:`call_compiled`'s check alone: raises RuntimeError unless ref was made for kernel at args' types."""
    callee, key = _callee(kernel, args)

    def codegen(context, builder, sig, llargs):
        _raise_unless_made_for(context, builder, llargs[0], kernel, callee, key)
        return context.get_dummy_value()

    return signature(types.none, types.UniTuple(types.int64, 2), kernel, args), codegen


@njit(**GLUE)
def _rows_at(W, r, j, n):
    """Lane j's rows r..r+n-1 as an n-tuple (n: N_PARAMS, N_CTRL, N_STATE or N_RATES)."""
    return _lane_rows(W, r * LANES + j, n)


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
def _lanes_stage_state(W, c, dt_sub):
    """Vectorised: the stage's state x + c dt_sub rate (rate: the previous stage's rates), its trig and rim level."""
    rr = R_RATE + RATE_PREV
    for j in range(LANES):
        q1 = W[(R_X + Q1) * LANES + j] + c * dt_sub * W[rr * LANES + j]
        q2 = W[(R_X + Q2) * LANES + j] + c * dt_sub * W[(rr + 1) * LANES + j]
        qt = W[(R_X + QT) * LANES + j] + c * dt_sub * W[(rr + 2) * LANES + j]
        ql = W[(R_X + QL) * LANES + j] + c * dt_sub * W[(rr + 3) * LANES + j]
        s1, c1 = sincos(q1)
        s12, c12 = sincos(q1 + q2)
        st, ct = sincos(qt)
        sl, cl = sincos(ql)
        rim, dh_deta, d2h_deta2 = rim_level_sc(sl, cl, st, ct, W[(R_P + I_RT) * LANES + j], W[(R_P + I_HT) * LANES + j])
        W[R_S * LANES + j] = q1
        W[(R_S + 1) * LANES + j] = q2
        W[(R_S + 2) * LANES + j] = qt
        W[(R_S + 3) * LANES + j] = ql
        W[(R_S + 4) * LANES + j] = W[(R_X + DQ1) * LANES + j] + c * dt_sub * W[(rr + 4) * LANES + j]
        W[(R_S + 5) * LANES + j] = W[(R_X + DQ2) * LANES + j] + c * dt_sub * W[(rr + 5) * LANES + j]
        W[(R_S + 6) * LANES + j] = W[(R_X + DQT) * LANES + j] + c * dt_sub * W[(rr + 6) * LANES + j]
        W[(R_S + 7) * LANES + j] = W[(R_X + DQL) * LANES + j] + c * dt_sub * W[(rr + 7) * LANES + j]
        W[(R_S + 8) * LANES + j] = W[(R_X + Z) * LANES + j] + c * dt_sub * W[(rr + 8) * LANES + j]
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
        pouring, h_s, lp, dlp_dh, d2lp_dh2 = outflow_mode(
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


@njit(**GLUE)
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
    """:func:`pour_env.sim.closed_loop_rhs` at a stage (the same numbers as the scalar path) with the
    branch-free solve, for the lane loops."""
    u1, u2, u3, dz = control_forces(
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


@njit(**INLINED)
def _lanes_rates(W, control):
    """Vectorised: the closed loop's rates at the stage."""
    rr = R_RATE + RATE_CUR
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
            _rows_at(W, R_P + P_K, j, N_CTRL),
            _rows_at(W, R_P, j, N_PARAMS),
            _rows_at(W, R_P + P_PC, j, N_PARAMS),
            W[(R_P + P_LP0C) * L + j],
        )
        for q in range(N_RATES):
            W[(rr + q) * LANES + j] = r[q]


@njit(**KERNEL)
def _lanes_finish(W, dt_sub):
    """Lane by lane: the RK4 update and the ratchet (:func:`rk4_finish`)."""
    L = LANES
    for j in range(LANES):
        o = R_X * L + j
        x = _rows_at(W, R_X, j, N_STATE)
        y = rk4_finish(
            x,
            _rows_at(W, R_RATE + RATE_SUM, j, N_RATES),
            dt_sub,
            W[(R_P + I_RT) * L + j],
            W[(R_P + I_HT) * L + j],
        )
        for r in range(N_STATE):
            W[o + r * L] = y[r]


@njit(**KERNEL)
def _lanes_keep_rates(W, weight):
    """The stage's rates, with their RK4 weight, join the weighted sum (sim.rk4_accumulate) and become the next
    stage's input."""
    for r in range(N_RATES * LANES):
        v = W[(R_RATE + RATE_CUR) * LANES + r]
        W[(R_RATE + RATE_SUM) * LANES + r] = W[(R_RATE + RATE_SUM) * LANES + r] + weight * v
        W[(R_RATE + RATE_PREV) * LANES + r] = v


@njit(**KERNEL)
def lanes_run(W, dt_sub, n, control):
    """Advance every lane by n RK4 substeps of dt_sub [s] (the same numbers as :func:`advance_one`)."""
    for _ in range(n):
        for j in range(LANES):
            lp, dlp_dh, d2lp_dh2 = pendulum_length(W[(R_X + HS) * LANES + j], W[(R_P + I_RT) * LANES + j])
            W[(R_L + L_LPPREV) * LANES + j] = lp
            W[(R_L + L_LPPREV + 1) * LANES + j] = dlp_dh
            W[(R_L + L_LPPREV + 2) * LANES + j] = d2lp_dh2
        for r in range(N_RATES * LANES):
            W[(R_RATE + RATE_PREV) * LANES + r] = 0.0
            W[(R_RATE + RATE_SUM) * LANES + r] = NO_RATE_SUM[0]
        for m in range(4):
            _lanes_stage_state(W, STAGE_C[m], dt_sub)
            _lanes_outflow(W)
            _lanes_rates(W, control)
            _lanes_keep_rates(W, STAGE_WEIGHT[m])
        _lanes_finish(W, dt_sub)


@njit(**KERNEL)
def _advance_range(X, w3, control, K, P, Pc, dt, n_sub, lo, hi, lanes):
    """Advance envs lo..hi-1 lane set by lane set (one at a time if they are fewer than LANES_MIN)."""
    if hi - lo < LANES_MIN:
        for i in range(lo, hi):
            advance_one(X, i, w3[i], control, K, P, Pc, dt, n_sub)
        return
    dt_sub = dt / n_sub
    for b0 in range(lo, hi, LANES):
        nb = min(LANES, hi - b0)
        for j in range(nb):
            lanes_load(lanes, j, X, b0 + j, w3[b0 + j], K, P, Pc)
        lanes_pad(lanes, nb)
        lanes_run(lanes, dt_sub, n_sub, control)
        for j in range(nb):
            lanes_store(lanes, j, X, b0 + j)


@njit(**KERNEL)
def advance(X, w3, control, K, P, Pc, dt, n_sub):
    """Advance every env (rows of X) by dt [s] in n_sub RK4 substeps, w3[i] [rad] held."""
    _advance_range(X, w3, control, K, P, Pc, dt, n_sub, ROW0, X.shape[0], lanes_new())


@njit(**INLINED)
def lane_chunks(n, max_chunks):
    """How many thread chunks n envs are split into: whole sets of LANES, at most max_chunks."""
    return min((n + LANES - 1) // LANES, max_chunks)


@njit(**INLINED)
def lane_chunk(n, c, n_chunks):
    """Envs [lo, hi) of thread chunk c of n_chunks: whole sets of LANES (only the last set may be short)."""
    n_sets = (n + LANES - 1) // LANES
    return min(n, (c * n_sets // n_chunks) * LANES), min(n, ((c + 1) * n_sets // n_chunks) * LANES)


@njit(**KERNEL, parallel=True)
def advance_parallel(X, w3, control, K, P, Pc, dt, n_sub):
    """:func:`advance` with the envs spread over threads (the same numbers)."""
    n = X.shape[0]
    n_chunks = lane_chunks(n, MAX_CHUNKS)
    for c in prange(n_chunks):
        lo, hi = lane_chunk(n, c, n_chunks)
        _advance_range(X, w3, control, K, P, Pc, dt, n_sub, lo, hi, lanes_new())

"""The pouring model as CasADi expressions: the dynamics (7), the outflow law, law (8), the linearisation.

Built by :func:`pour_env.backends.retrace` from the compiled model's own source (``sim.closed_loop_rhs``
and everything it calls, ``_generated.py`` included), so it cannot drift from the simulator; a test holds
the two together at random states in both outflow modes. For optimal control (``baselines.mpc``) and
exact Jacobians (``baselines.lqg``). Needs the ``control`` extra (casadi).

State x = [q1, q2, q_t, q_l, dq1, dq2, dq_t, dq_l, h_s] (rad, rad/s, m: ``sim``'s layout without the PID
integrator and the effort), input w3 [rad] held under law (8). The plant's parameters P and the
controller's nominal model Pc (``PourParams.as_array()``) are separate inputs of every function, so a
controller can plan on its nominal model while the plant differs (safe-control-gym's ``prior_prop``).

Outflow (``outflow=``): ``"hold"`` is eq. (7c), ``"pouring"`` eq. (7b), ``"exact"`` switches between them
by the simulator's rule (at or past the rim with eta rising) and ``"smooth"`` blends them with
logistic weights of sharpness (``rate_sharpness`` [s/rad] on deta/dt, ``level_sharpness`` [1/m] on the
level's margin to the rim) for gradient-based solvers. The simulator's ratchet, h_s = min(h_s,
rim_level(eta)) after each step, is :func:`ratchet`.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from pour_env import backends, sim
from pour_env.params import PAPER, PourParams, rim_level

N_X = 9
STATE_NAMES = ("q1", "q2", "q_t", "q_l", "dq1", "dq2", "dq_t", "dq_l", "h_s")
N_P = sim.N_PARAMS
OUTFLOW = ("hold", "pouring", "exact", "smooth")
RATE_SHARPNESS = 1000.0
"""Default sharpness of the smooth outflow in deta/dt [s/rad]: the weight is 0.88 at 2 mrad/s."""
LEVEL_SHARPNESS = 2.0e4
"""Default sharpness of the smooth outflow in the level's margin to the rim [1/m]: 0.88 at 0.1 mm (10 times softer,
the nonlinear MPC's model pours below the rim and stops its tilt short of the target)."""

CASADI = backends.namespace(ca, ca.if_else)
_rhs = backends.retrace(sim.closed_loop_rhs, CASADI)
_rim = backends.retrace(rim_level, CASADI)
_I_R, _I_HT = PourParams.field_names().index("R"), PourParams.field_names().index("h_t")


def closed_loop_rhs(
    x, w3, P, Pc, K, outflow: str = "exact", rate_sharpness=RATE_SHARPNESS, level_sharpness=LEVEL_SHARPNESS
):
    """dx/dt (9 entries) of the plant under law (8) with w3 [rad] held; K is ``sim.controller_row``'s row
    (its k1, k2, q_d1, q_d2 are used)."""
    if outflow not in OUTFLOW:
        raise ValueError(f"outflow = {outflow!r}: must be one of {list(OUTFLOW)}")
    K = [K[i] for i in range(sim.N_CTRL)]

    def mode(pouring: bool):
        r = _rhs(*(x[i] for i in range(8)), 0.0, x[8], w3, sim.HOLD_W3, pouring, K, P, Pc)
        return ca.vertcat(*r[:8], r[10])

    if outflow in ("hold", "pouring"):
        return mode(outflow == "pouring")
    hold, pour = mode(False), mode(True)
    deta = x[7] - x[6]
    margin = x[8] - rim(x, P)
    if outflow == "exact":
        return ca.if_else(ca.logic_and(deta > 0, margin >= 0), pour, hold)
    # the logistic function as 0.5 (1 + tanh(x / 2)): the same values, no overflow of exp far from the switch
    weight = 0.25 * (1 + ca.tanh(0.5 * rate_sharpness * deta)) * (1 + ca.tanh(0.5 * level_sharpness * margin))
    return hold + weight * (pour - hold)


def rim(x, P):
    """Eq. (5) at the state's tilt eta = q_l - q_t: the level [m] at which the surface touches the rim."""
    return _rim(x[3] - x[2], P[_I_R], P[_I_HT])[0]


def ratchet(x, P):
    """The simulator's outflow ratchet: x with h_s = min(h_s, rim level at eta)."""
    return ca.vertcat(x[:8], ca.fmin(x[8], rim(x, P)))


def dynamics(outflow: str = "exact", rate_sharpness=RATE_SHARPNESS, level_sharpness=LEVEL_SHARPNESS) -> ca.Function:
    """``f(x, w3, P, Pc, K) -> dx/dt`` as a CasADi Function."""
    x, w3 = ca.SX.sym("x", N_X), ca.SX.sym("w3")
    P, Pc, K = ca.SX.sym("P", N_P), ca.SX.sym("Pc", N_P), ca.SX.sym("K", sim.N_CTRL)
    dx = closed_loop_rhs(x, w3, P, Pc, K, outflow, rate_sharpness, level_sharpness)
    return ca.Function("pour_rhs", [x, w3, P, Pc, K], [dx], ["x", "w3", "P", "Pc", "K"], ["dx"])


def rk4(f: ca.Function, dt: float, n_sub: int = 1) -> ca.Function:
    """``F(x, w3, P, Pc, K) -> x_next``: ``n_sub`` RK4 steps of ``f`` over dt [s] with w3 held."""
    x, w3 = ca.MX.sym("x", N_X), ca.MX.sym("w3")
    P, Pc, K = ca.MX.sym("P", N_P), ca.MX.sym("Pc", N_P), ca.MX.sym("K", sim.N_CTRL)
    h = dt / n_sub
    xk = x
    for _ in range(n_sub):
        k1 = f(xk, w3, P, Pc, K)
        k2 = f(xk + h / 2 * k1, w3, P, Pc, K)
        k3 = f(xk + h / 2 * k2, w3, P, Pc, K)
        k4 = f(xk + h * k3, w3, P, Pc, K)
        xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("pour_rk4", [x, w3, P, Pc, K], [xk], ["x", "w3", "P", "Pc", "K"], ["x_next"])


def _jacobians() -> ca.Function:
    x, w3, h = ca.SX.sym("x", 8), ca.SX.sym("w3"), ca.SX.sym("h_s")
    P, Pc, K = ca.SX.sym("P", N_P), ca.SX.sym("Pc", N_P), ca.SX.sym("K", sim.N_CTRL)
    dx = closed_loop_rhs(ca.vertcat(x, h), w3, P, Pc, K, "hold")[:8]
    return ca.Function("linearization", [x, w3, h, P, Pc, K], [dx, ca.jacobian(dx, x), ca.jacobian(dx, w3)])


_JACOBIANS = _jacobians()


def linearize(
    q_t: float, h_s: float, plant: PourParams = PAPER, nominal: PourParams | None = None, K=None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact Jacobians of eq. (7c) under law (8) at rest with the tank at q_t [rad], the surface level (q_l = 0), the
    level h_s [m] frozen and w3 = q_t: (A (8x8), B (8x1), f0 (8,)) with d(dx)/dt = f0 + A dx + B dw3 over the
    8 states q, dq. f0 is the residual acceleration of the nominal law on the true plant (0 when they agree)."""
    nominal = nominal or plant
    K = sim.controller_row(nominal, q_t) if K is None else np.asarray(K, dtype=np.float64)
    x0 = np.array([K[sim.K_QD1], K[sim.K_QD2], q_t, 0, 0, 0, 0, 0], dtype=np.float64)
    f0, A, B = (
        np.array(v, dtype=np.float64) for v in _JACOBIANS(x0, q_t, h_s, plant.as_array(), nominal.as_array(), K)
    )
    return A, B, f0.ravel()

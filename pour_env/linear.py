"""Linearisation of the closed loop (8)+(9) on the time-invariant model.

Around the paper's operating point: arm at (pi/2, -pi/2), tank at q_t = -eta_c0,
surface level (q_l = 0), h_s = h_s0, no outflow, at rest, PID integrator z = 0.
State x = [q1, q2, q_t, q_l, dq1, dq2, dq_t, dq_l, z] (deviations), input the
tank command q_dt [rad], outputs y = [q_t, q_l, eta] [rad]. The Jacobians are
central differences of the same compiled right-hand side the simulators use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pour_env import sim
from pour_env.control import PAPER_GAINS
from pour_env.params import PAPER, PourParams

STATE_NAMES = ("q1", "q2", "q_t", "q_l", "dq1", "dq2", "dq_t", "dq_l", "z")
OUTPUT_NAMES = ("q_t", "q_l", "eta")


@dataclass(frozen=True)
class LinearModel:
    """dx/dt = A x + B u, y = C x + D u around ``x_op`` with ``u_op``."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    x_op: np.ndarray
    u_op: float

    @property
    def eigenvalues(self) -> np.ndarray:
        """Closed-loop poles [1/s], sorted by real part."""
        ev = np.linalg.eigvals(self.A)
        return ev[np.lexsort((ev.imag, ev.real))]

    @property
    def stable(self) -> bool:
        return bool(np.all(self.eigenvalues.real < 0))


def operating_point(p: PourParams = PAPER) -> np.ndarray:
    """The 9-state operating point (an equilibrium of the closed loop with q_dt = -eta_c0)."""
    return np.array([math.pi / 2, -math.pi / 2, -p.eta_c0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])


def closed_loop_field(x9: np.ndarray, q_dt: float, gains, p: PourParams, p_ctrl: PourParams | None = None):
    """dx/dt of the 9-state closed loop with the continuous PID, level frozen at h_s0."""
    K = sim.controller_row(p_ctrl or p, q_dt, gains)
    r = sim.closed_loop_rhs(
        *x9[:8], x9[8], p.h_s0, 0.0, sim.CONTINUOUS_PID, False, K, p.as_array(), (p_ctrl or p).as_array()
    )
    return np.array(r[:9])


def linearize(
    gains=PAPER_GAINS, p: PourParams = PAPER, p_ctrl: PourParams | None = None, eps: float = 1e-6
) -> LinearModel:
    """A, B, C, D of the closed loop (8)+(9) around :func:`operating_point`."""
    x0 = operating_point(p)
    u0 = -p.eta_c0
    n = len(x0)
    A = np.zeros((n, n))
    for j in range(n):
        dx = np.zeros(n)
        dx[j] = eps
        A[:, j] = (
            closed_loop_field(x0 + dx, u0, gains, p, p_ctrl) - closed_loop_field(x0 - dx, u0, gains, p, p_ctrl)
        ) / (2 * eps)
    B = (
        (closed_loop_field(x0, u0 + eps, gains, p, p_ctrl) - closed_loop_field(x0, u0 - eps, gains, p, p_ctrl))
        / (2 * eps)
    )[:, None]
    C = np.zeros((3, n))
    C[0, 2] = 1.0
    C[1, 3] = 1.0
    C[2, 3], C[2, 2] = 1.0, -1.0
    return LinearModel(A, B, C, np.zeros((3, 1)), x0, u0)

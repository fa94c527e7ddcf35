"""Linear models of the pour scheduled on the liquid level, for the model-based controllers (shaping, LQG, MPC).

At each level h of a grid from the scenario's initial level down past the target's, the nominal plant under
law (8) is linearised (:func:`pour_env.symbolic.linearize`, exact Jacobians) at rest with the surface at the
rim, q_t = -critical_angle(h) (eq. (4)), and sampled with a zero-order hold on w3 (python-control's
``c2d``). A controller that measures only the joints estimates the level from the largest tilt eta reached
(the ratchet, eq. (5)): :meth:`LevelSchedule.update_level`.

Coordinates: the 8 states x = [q1, q2, q_t, q_l, dq1, dq2, dq_t, dq_l] (rad, rad/s), absolute. At level i the
sampled model is x+ = x_eq(i) + Ad (x - x_eq(i)) + Bd (w3 - q_eq(i)) + d(i), x_eq the linearisation point.
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np

from pour_env import sim, symbolic
from pour_env.params import PourParams

N_LEVELS = 6
"""Grid points of the schedule (the slosh frequency changes by about 2 % between neighbours over a pour)."""
JOINTS = (0, 1, 2, 4, 5, 6)
"""The measured states (q1, q2, q_t and their rates) among the 8."""


def slosh_mode(A: np.ndarray) -> tuple[float, float]:
    """The lightly damped oscillatory pole pair of A: (natural frequency [rad/s], damping ratio)."""
    ev = np.linalg.eigvals(A)
    pole = ev[np.argmax(ev.imag)]
    omega = abs(pole)
    return float(omega), float(-pole.real / omega)


@dataclass(frozen=True)
class LinearPoint:
    """The sampled model at one level h [m] around the tank angle q_eq [rad] (A, B continuous; Ad, Bd, d sampled),
    and the same with a constant disturbance on w3 as a 9th state (Ad9, Bd9, d9), so that an estimator absorbs the
    offset the nominal law leaves on the true plant (offset-free estimation) instead of reading it as slosh."""

    h: float
    q_eq: float
    x_eq: np.ndarray
    A: np.ndarray
    B: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    d: np.ndarray
    Ad9: np.ndarray
    Bd9: np.ndarray
    d9: np.ndarray

    def step(self, x9: np.ndarray, w3: float) -> np.ndarray:
        """The 9-state (the 8 states and the w3 disturbance [rad]) one sample on with w3 [rad] held."""
        x_eq9 = np.append(self.x_eq, 0.0)
        return x_eq9 + self.Ad9 @ (x9 - x_eq9) + self.Bd9 * (w3 - self.q_eq) + self.d9


class LevelSchedule:
    """Linear models of ``nominal`` under law (8) (controller row ``K``) sampled every ``period`` [s], at
    N_LEVELS levels from nominal.h_s0 down to ``h_low`` [m]."""

    def __init__(self, nominal: PourParams, K, period: float, h_low: float, n_levels: int = N_LEVELS):
        self.nominal = nominal
        self.period = float(period)
        self.levels = np.linspace(nominal.h_s0, h_low, n_levels)
        self.points = [self._point(h, np.asarray(K, dtype=np.float64)) for h in self.levels]

    def _point(self, h: float, K) -> LinearPoint:
        q = -self.nominal.critical_angle(h)
        A, B, f0 = symbolic.linearize(q, h, self.nominal, self.nominal, K)
        x_eq = np.array([K[sim.K_QD1], K[sim.K_QD2], q, 0, 0, 0, 0, 0])
        sampled = control.c2d(control.ss(A, np.column_stack([B, f0]), np.eye(8), 0), self.period, "zoh")
        Ad, Bd, d = sampled.A, sampled.B[:, :1], sampled.B[:, 1]
        Ad9 = np.zeros((9, 9))
        Ad9[:8, :8], Ad9[:8, 8], Ad9[8, 8] = Ad, Bd[:, 0], 1.0
        return LinearPoint(h, q, x_eq, A, B, Ad, Bd, d, Ad9, np.append(Bd[:, 0], 0.0), np.append(d, 0.0))

    def index(self, h: float) -> int:
        """The grid point nearest to level h [m]."""
        return int(np.argmin(np.abs(self.levels - h)))

    def update_level(self, h: float, eta: float) -> float:
        """The ratchet on the estimate: min(h, rim level at eta) [m] on the nominal model (eq. (5))."""
        return min(h, self.nominal.rim_level(eta))


def starts_all(policy, episode_start, n: int) -> bool:
    """Whether every env starts an episode at this ``predict`` call. The model-based policies are designed per
    scenario by ``begin(venv)`` and run a batch of episodes side by side, started together (as
    pour_env.evaluation.run_episodes does); anything else is an error that says so."""
    name = type(policy).__name__
    if getattr(policy, "scenarios", None) is None:
        raise RuntimeError(f"{name}.begin(venv) must see the scenarios before predict()")
    if n != len(policy.scenarios):
        raise ValueError(f"{name}: {n} observations for the {len(policy.scenarios)} envs begin(venv) saw")
    starts = np.zeros(n, dtype=bool) if episode_start is None else np.asarray(episode_start, dtype=bool).reshape(-1)
    if starts.any() and not starts.all():
        raise ValueError(f"{name} restarts all its envs together, not {int(starts.sum())} of {n}")
    if not starts.all() and not getattr(policy, "_started", False):
        raise RuntimeError(f"{name}: the first predict() after begin(venv) must pass episode_start (all True)")
    policy._started = True
    return bool(starts.all())

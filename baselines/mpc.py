"""Model-predictive control of the pour: a linear MPC on the scheduled model, and an opt-in nonlinear MPC.

:class:`LinearMPC` (in the default comparison): every decision it solves, over N steps of the decision
period, the QP

    min  1/2 sum_k [(q_t,k - m_k)^2 / s_qt^2 + q_l,k^2 / s_ql^2 + (w3_k - w3_k-1)^2 / s_dw^2] + rho (e1 + e2)
         + rho/2 (e1^2 + e2^2)
    s.t. w3_k in W3_RANGE,
         eta_k = q_l,k - q_t,k <= eta* - b + e1   (no mass beyond the target: eta* its tilt at rest, b a back-off)
         |q_l,k| <= q_l_bound + e2,   e1, e2 >= 0   (soft: an estimate off by a little keeps the QP feasible)

on the schedule's model at the estimated level (``baselines.schedule``), condensed (the inputs are the only
unknowns besides the slacks), with DAQP (a dual active-set QP solver) through CasADi's ``conic``. m_k is the
planned tank angle of ``baselines.shaping`` (a 1 s ramp to q_dt through a time-varying ZVD shaper, law (8)'s
nominal response to it) over the horizon: regulating straight to q_dt, the QP tilted fast and, on a joints-only
estimate, over-poured (0.28 success at the end on the design seeds against 0.88). Its state is the offset-free
Kalman estimate of ``baselines.lqg`` (the 8 states and a disturbance on w3). It decides every ``frame_skip``
control periods (``pour compare`` runs it at frame_skip 5: 50 ms, 1 s of horizon in 20 steps).

The |q_l| bound is on with the liquid measured (Q_L_MAX - Q_L_MARGIN) and off on the joints alone, where it acts
on an estimate that carries the encoders' noise (design seeds: 0.81 success with a bound of 0.03 rad, 0.88
without). The constraints hold at the decisions on the linear model; between decisions the tilt runs on, so on
the paper's scenario the liquid-measured MPC pours 2.6 g past the target (within the task's 5 g). Its solve time
per decision is the ``compute_ms`` column of ``pour compare``.

:class:`NonlinearMPC` (opt-in, ``pour compare --controllers nmpc``): the same task on the symbolic model.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from baselines.lqg import OBSERVATIONS, JointsObserver, kalman_gain
from baselines.schedule import starts_all
from baselines.shaping import RAMP_TIME
from pour_env import sim
from pour_env.control import W3_RANGE
from pour_env.env import PourEnv
from pour_env.observations import decode_observation

HORIZON = 20
"""Steps of the prediction (of frame_skip control periods each)."""
SCALES = {"q_t": 0.005, "q_l": 0.1, "dw3": 0.01}
"""The cost's scales s_qt, s_ql [rad] and s_dw [rad per step]: q_l loose for the reason of ``baselines.lqg.WEIGHTS``
(its estimate from the joints carries their noise). On the default randomisation's seeds 20000-20015 the joints-only
MPC's success at the end was 0.75 with s_ql 0.005 rad and s_dw 0.05 rad, 0.88 with these."""
Q_L_MAX = 0.02
"""The bound on |q_l| [rad] (the task's q_l_limit)."""
Q_L_MARGIN = 0.005
"""How far [rad] inside Q_L_MAX the QP keeps its predicted |q_l|: the linear model's error over a swing (on the paper
scenario with the liquid measured, a margin of 0.002 rad leaves a largest |q_l| of 0.0191 rad, 0.005 one of 0.0166)."""
SLACK_WEIGHT = 1e6
"""rho, the price of a unit of constraint violation [1/rad]."""
QP_OPTIONS = {"error_on_fail": False}
"""DAQP through CasADi's ``conic``: a failed solve returns its last iterate (clipped to W3_RANGE)."""


class _Prediction:
    """Condensed prediction at one schedule point: X = Phi x0 + Gamma U + c over N steps, for the 9-state model
    (8 states, the w3 disturbance) in deviations from the point's x_eq, input w3 - q_eq."""

    def __init__(self, point, n: int):
        A, B, c0 = point.Ad9, point.Bd9, point.d9
        self.point = point
        self.Phi = np.zeros((n, 9, 9))
        self.Gamma = np.zeros((n, 9, n))
        self.c = np.zeros((n, 9))
        Ak, ck = np.eye(9), np.zeros(9)
        for k in range(n):
            Ak = A @ Ak
            ck = A @ ck + c0
            self.Phi[k], self.c[k] = Ak, ck
            for j in range(k + 1):
                self.Gamma[k, :, j] = np.linalg.matrix_power(A, k - j) @ B


class LinearMPC(JointsObserver):
    """The linear MPC (module docstring) as a PolicyPredictor of Pour-v0's w3 mode at ``frame_skip`` 5;
    ``observation`` one of OBSERVATIONS: "measured" or "load_cell" (the joints) or "full" (the liquid too)."""

    def __init__(
        self,
        observation: str = "measured",
        horizon: int = HORIZON,
        scales: dict = SCALES,
        back_off: float = 0.0,
        q_l_bound: float | None | str = "auto",
        shaper: str = "zvd",
        ramp_time: float = RAMP_TIME,
    ):
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation = {observation!r}: must be one of {list(OBSERVATIONS)}")
        self.observation, self.horizon, self.scales = observation, int(horizon), scales
        self.back_off = float(back_off)
        if q_l_bound == "auto":
            q_l_bound = Q_L_MAX - Q_L_MARGIN if observation == "full" else None
        self.q_l_bound = q_l_bound
        self.shaper, self.ramp_time = shaper, ramp_time

    def begin(self, venv) -> None:
        std = self._begin(venv)
        n = self.horizon
        self.plans = []
        for s, sched in zip(self.scenarios, self.reference.schedules):
            preds = [_Prediction(p, n) for p in sched.points]
            gains = [kalman_gain(p.Ad9, self.period, self.measured, std) for p in sched.points]
            self.plans.append((sched, preds, gains, -s.q_dt - self.back_off))
        nv, nc = n + 2, (3 if self.q_l_bound is not None else 1) * n
        self._qp = ca.conic("mpc", "daqp", {"h": ca.Sparsity.dense(nv, nv), "a": ca.Sparsity.dense(nc, nv)}, QP_OPTIONS)
        D = np.eye(n) - np.eye(n, k=-1)  # w3_k - w3_k-1
        self._D = D
        self.solve_times = []

    def _solve(self, pred: _Prediction, x: np.ndarray, w3_prev: float, ref: np.ndarray, eta_max: float) -> float:
        n, s = self.horizon, self.scales
        p = pred.point
        dx0 = np.append(x[:8] - p.x_eq, x[8])
        free = np.einsum("kij,j->ki", pred.Phi, dx0) + pred.c  # deviations with U = q_eq (zero input deviation)
        G = pred.Gamma
        qt_free, ql_free = free[:, 2] + p.x_eq[2], free[:, 3]
        # cost in U (absolute w3): deviation input u - q_eq
        Gt, Gl = G[:, 2, :], G[:, 3, :]
        H = Gt.T @ Gt / s["q_t"] ** 2 + Gl.T @ Gl / s["q_l"] ** 2 + self._D.T @ self._D / s["dw3"] ** 2
        e_prev = np.zeros(n)
        e_prev[0] = w3_prev
        off = -p.q_eq  # U_dev = U + off
        g = (
            Gt.T @ (qt_free + Gt @ np.full(n, off) - ref) / s["q_t"] ** 2
            + Gl.T @ (ql_free + Gl @ np.full(n, off)) / s["q_l"] ** 2
            - self._D.T @ e_prev / s["dw3"] ** 2
        )
        Hf = np.zeros((n + 2, n + 2))
        Hf[:n, :n] = H
        Hf[n, n] = Hf[n + 1, n + 1] = SLACK_WEIGHT  # and a quadratic price: DAQP wants a strictly convex QP
        gf = np.concatenate([g, [SLACK_WEIGHT, SLACK_WEIGHT]])
        # constraints: eta_k - e1 <= eta_max; q_l,k - e2 <= q_l_bound; -q_l,k - e2 <= q_l_bound (with one)
        eta_free = ql_free - qt_free + (Gl - Gt) @ np.full(n, off)
        ql_fixed = ql_free + Gl @ np.full(n, off)
        A = np.zeros((3 * n, n + 2))
        A[:n, :n], A[:n, n] = Gl - Gt, -1.0
        A[n : 2 * n, :n], A[n : 2 * n, n + 1] = Gl, -1.0
        A[2 * n :, :n], A[2 * n :, n + 1] = -Gl, -1.0
        bound = np.inf if self.q_l_bound is None else self.q_l_bound
        uba = np.concatenate([eta_max - eta_free, bound - ql_fixed, bound + ql_fixed])
        rows = n if self.q_l_bound is None else 3 * n
        lbx = np.concatenate([np.full(n, W3_RANGE[0]), [0.0, 0.0]])
        ubx = np.concatenate([np.full(n, W3_RANGE[1]), [1.0, 1.0]])  # a slack beyond 1 rad is no solution
        sol = self._qp(h=Hf, g=gf, a=A[:rows], lba=np.full(rows, -1e3), uba=uba[:rows], lbx=lbx, ubx=ubx)
        return float(np.clip(float(sol["x"][0]), *W3_RANGE))

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        d, y, start = self._observe(observation, episode_start)
        n = len(y)
        if start:
            self._w3 = d["q_t"].copy()
        for i, (sched, _, gains, _) in enumerate(self.plans):  # measurement update
            self._x[i] += gains[sched.index(self.reference.h[i])] @ (y[i] - self._x[i, list(self.measured)])
        self.reference.step(self._x[:, 3] - self._x[:, 2])
        future = self.reference.preview(self.horizon)
        w3 = np.empty(n)
        for i, (sched, preds, gains, eta_max) in enumerate(self.plans):
            x = self._x[i]
            k = sched.index(self.reference.h[i])
            t0 = time.perf_counter()
            w3[i] = self._solve(preds[k], x, self._w3[i], future[i], eta_max)
            self.solve_times.append(time.perf_counter() - t0)
            self._x[i] = preds[k].point.step(x, w3[i])
        self._w3 = w3
        return PourEnv.w3_to_action(w3).astype(np.float32)[:, None], None


NMPC_STEP = 0.05
"""The nonlinear MPC's decision period and shooting interval [s] (frame_skip 5)."""
NMPC_HORIZON = 12
"""Shooting intervals (0.6 s, 1.5 slosh periods)."""
NMPC_SCALES = {"h_s": 5e-4, "q_l": 0.005, "dw3": 0.05}
"""Its cost's scales: the level [m] (0.5 mm is 10 g of the paper's liquid), q_l [rad], w3's change per step [rad]."""


class NonlinearMPC:
    """Nonlinear MPC on the symbolic model (:mod:`pour_env.symbolic`), opt-in (``pour compare --controllers nmpc``).

    Every 50 ms it solves, by multiple shooting over NMPC_HORIZON intervals of RK4 (two substeps each) on the
    nominal model with the smooth outflow (so that the poured mass has gradients), with IPOPT warm-started from the
    previous solution:

        min  sum_k ((h_s,k - h*) / s_h)^2 + (q_l,k / s_ql)^2 + ((w3_k - w3_k-1) / s_dw)^2 + rho e
        s.t. w3_k in W3_RANGE,  h_s,k >= h* - e,  |q_l,k| <= Q_L_MAX - Q_L_MARGIN + e,  e >= 0,

    h* the level at which the target has been poured. It needs the whole state, so it observes the liquid
    (``observation="full"``: q_l, dq_l and the level; privileged).
    """

    def __init__(self, horizon: int = NMPC_HORIZON, scales: dict = NMPC_SCALES):
        self.horizon, self.scales = int(horizon), scales

    def begin(self, venv) -> None:
        from pour_env import symbolic

        cfg = venv.config
        if cfg.observation != "full" or abs(cfg.step_time - NMPC_STEP) > 1e-12:
            raise ValueError(f"NonlinearMPC runs on observation='full' every {NMPC_STEP} s (frame_skip 5)")
        self.scenarios, self._started = venv.scenarios, False
        f = symbolic.rk4(symbolic.dynamics("smooth"), NMPC_STEP, 2).expand()
        n, s = self.horizon, self.scales
        opti = ca.Opti()
        X, U, e = opti.variable(symbolic.N_X, n + 1), opti.variable(1, n), opti.variable()
        x0, w3_prev, h_min = opti.parameter(symbolic.N_X), opti.parameter(), opti.parameter()
        P, K = opti.parameter(symbolic.N_P), opti.parameter(sim.N_CTRL)
        opti.subject_to(X[:, 0] == x0)
        cost = 0
        for k in range(n):
            opti.subject_to(X[:, k + 1] == f(X[:, k], U[k], P, P, K))
            du = U[k] - (w3_prev if k == 0 else U[k - 1])
            cost += ((X[8, k + 1] - h_min) / s["h_s"]) ** 2 + (X[3, k + 1] / s["q_l"]) ** 2 + (du / s["dw3"]) ** 2
        bound = Q_L_MAX - Q_L_MARGIN
        opti.subject_to(opti.bounded(W3_RANGE[0], U, W3_RANGE[1]))
        opti.subject_to(X[8, 1:] >= h_min - e)
        opti.subject_to(opti.bounded(-bound - e, X[3, 1:], bound + e))
        opti.subject_to(e >= 0)
        opti.minimize(cost + SLACK_WEIGHT * e)
        opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "max_iter": 200, "sb": "yes"})
        self._opti, self._vars, self._params = opti, (X, U, e), (x0, w3_prev, h_min, P, K)
        self._guess = [None] * len(self.scenarios)
        self.solve_times = []

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        obs = np.asarray(observation, dtype=np.float64)
        start = starts_all(self, episode_start, len(obs))
        d = decode_observation(obs, "full")
        if start:
            self._w3 = d["q_t"].copy()
            self._guess = [None] * len(obs)
        X, U, e = self._vars
        x0, w3_prev, h_min, P, K = self._params
        w3 = np.empty(len(obs))
        for i, s in enumerate(self.scenarios):
            Kr = sim.controller_row(s.nominal, s.q_dt)
            x = np.array(
                [d["q1_error"][i] + Kr[sim.K_QD1], d["q2_error"][i] + Kr[sim.K_QD2], d["q_t"][i], d["q_l"][i]]
                + [d["dq1"][i], d["dq2"][i], d["dq_t"][i], d["dq_l"][i], d["level_fraction"][i] * s.nominal.h_s0]
            )
            opti = self._opti
            opti.set_value(x0, x)
            opti.set_value(w3_prev, self._w3[i])
            opti.set_value(h_min, s.nominal.h_s0 * (1.0 - s.target_mass / s.nominal.m_p0))
            opti.set_value(P, s.nominal.as_array())
            opti.set_value(K, Kr)
            if self._guess[i] is None:
                opti.set_initial(X, np.repeat(x[:, None], self.horizon + 1, axis=1))
                opti.set_initial(U, np.full(self.horizon, s.q_dt))
            else:
                opti.set_initial(X, self._guess[i][0])
                opti.set_initial(U, self._guess[i][1])
            t0 = time.perf_counter()
            try:
                sol = opti.solve()
                Xs, Us = sol.value(X), np.atleast_1d(sol.value(U))
            except RuntimeError:  # IPOPT did not converge: its last iterate
                Xs, Us = opti.debug.value(X), np.atleast_1d(opti.debug.value(U))
            self.solve_times.append(time.perf_counter() - t0)
            w3[i] = float(np.clip(Us[0], *W3_RANGE))
            self._guess[i] = (np.column_stack([Xs[:, 1:], Xs[:, -1:]]), np.append(Us[1:], Us[-1]))
        self._w3 = w3
        return PourEnv.w3_to_action(w3).astype(np.float32)[:, None], None

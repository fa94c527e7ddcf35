"""The high-accuracy reference solver that the fast path (pour_env/sim.py, pour_env/lanes.py) is checked
against: scipy ``solve_ivp`` (DOP853) with event detection at every mode switch and h_s integrated
as a state by eq. (6), not by the ratchet. Tests use it to check the fast path.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from pour_env.model import I_HT, I_RT, accelerations
from pour_env.params import PourParams, rim_level
from pour_env.sim import CONTINUOUS_PID, DQL, DQT, HS, N_CTRL, QL, QT, Trajectory, Z, closed_loop_rhs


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

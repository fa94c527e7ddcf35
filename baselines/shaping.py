"""Input shaping: the paper's ID+PID with its tank reference passed through a time-varying ZV or ZVD shaper.

A shaper replaces the step of the tank reference, from the tank's angle at the start to q_dt (the angle
that pours the target), by a staircase of impulses timed on the slosh mode so that the oscillation each
impulse excites cancels the previous ones' (Singer & Seering's ZV: 2 impulses over half a period; ZVD: 3
over a period, robust to a frequency error). The mode changes as the tank empties, so the shaper is
time-varying (as for tilting containers, Noda et al.): impulse i fires when the damped phase
int omega_d(h(t)) dt reaches i pi, with omega_d and the damping ratio of the current level's mode. The
level is estimated from the tank angle alone (the surface at the rim, the ratchet: baselines.schedule), so
the controller needs no liquid sensor.

The mode is the lightly damped pole pair of the closed loop this reference drives: law (8) with the PID
(9) on the nominal plant, linearised at the level (``mode="linearized"``, default), or eq. (2)'s pendulum
frequency with the pendulum's own viscous damping c / (2 m_p omega) (``mode="eq2"``), which ignore the
tank's motion: at the paper's target level eq. (2) gives 14.8 rad/s and damping 0.025 where the closed
loop has 15.7 rad/s and 0.076.

The PID acts around the shaped reference: w3 = r + f1 e + f2 de/dt + f3 z with e = m - q_t, z = int e dt,
where m(t) is the tank angle law (8) makes of w3 = r on the nominal model (its reference model: m'' = -k1 m'
+ k2 (r - m), from the tank's angle and rate at the start). Its operating point follows the reference (w3 = r
holds the tank at r at rest under law (8)): the paper's fixed w3_op = -eta_c0 leaves the integrator to carry
the whole move, which takes it about 11 s. And e is the tank's departure from the nominal response, not from
r: an integrator of r - q_t winds up over the move and tilts past the target (measured: 160 g over-poured),
while this one removes only the offset the nominal law leaves on the true plant (about 9 mrad at the paper's
target, the law's model holding the full tank's liquid).
"""

from __future__ import annotations

import copy
import functools
import math

import numpy as np

from baselines.schedule import LevelSchedule, slosh_mode, starts_all
from pour_env import sim
from pour_env.control import K1, K2, W3_RANGE
from pour_env.env import PourEnv
from pour_env.observations import decode_observation

SHAPERS = ("zv", "zvd")
MODES = ("linearized", "eq2")
RAMP_TIME = 1.0
"""The unshaped move's duration [s] (0: a step). Picked from 0, 0.25, 0.5, 1 and 1.5 s by the ZVD shaped PID's
success on the default randomisation's seeds 20000-20031 (no evaluation uses them): 0.72, 0.84, 0.94, 1.0, 1.0
(``pour compare`` on those seeds, mean pouring time 2.5, 2.6, 2.7, 3.2, 3.7 s)."""
LEAD_TIME = 0.25
"""How long [s] the reference takes to let go of the tank's rate at the start. The reference starts ahead of the
tank by K1/K2 dq_t, the w3 under which law (8) keeps the tank's rate (no acceleration), and that lead is shaped
away (a ramp of LEAD_TIME through the same shaper) while the move begins. Without it the reference starts at
the tank's angle and law (8) brakes a tank that starts turning (the default randomisation's dq_t0 down to
-pi/8 rad/s) by up to 4 rad/s^2 in the first period, which adds to the initial slosh's first peak. Picked from
0 (no lead), 0.125, 0.25, 0.5 and 1 s on the default randomisation's seeds 20000-20031 (no evaluation uses them)
by the success of the ZVD shaped PID, then of the LQG on the same reference: 1.0 / 0.94, 1.0 / 0.97, 1.0 / 0.97,
1.0 / 0.94, 0.97 / 0.91; mean max abs(q_l) 0.0167, 0.0149, 0.0148, 0.0146, 0.0145 rad (the paper's PID 0.0157)."""
SHAPED_GAINS = (1.0, 0.0, 4.0)
"""Default PID gains (f1 (P) [-], f2 (D) [s], f3 (I) [1/s]) on the shaped reference: the feed-forward w3 = r
moves the tank under law (8) (poles -5, -6 1/s); the integrator removes the offset the nominal law leaves on a
plant whose tank mass and liquid differ from its model. Picked on a grid (f1 in {0.5, 1, 2}, f2 in {0, 0.1, 0.3},
f3 in {2, 3, 4}) by the success of the ZVD shaper on the default randomisation's seeds 20000-20031, which no
evaluation uses (``pour_env.evaluation.eval_seeds``)."""


def impulses(kind: str, zeta: float) -> tuple[np.ndarray, np.ndarray]:
    """The shaper's impulse amplitudes (summing to 1) and their times in half damped periods (0, 1[, 2])."""
    if kind not in SHAPERS:
        raise ValueError(f"shaper = {kind!r}: must be one of {list(SHAPERS)}")
    K = math.exp(-zeta * math.pi / math.sqrt(1.0 - zeta * zeta))
    if kind == "zv":
        return np.array([1.0, K]) / (1.0 + K), np.array([0.0, 1.0])
    return np.array([1.0, 2.0 * K, K * K]) / (1.0 + K) ** 2, np.array([0.0, 1.0, 2.0])


def lead_angle(dq_t: np.ndarray) -> np.ndarray:
    """The reference's lead over a tank turning at dq_t [rad/s] at a start [rad]: K1/K2 dq_t, the w3 under which
    law (8) keeps the tank's rate (:data:`LEAD_TIME`)."""
    return K1 / K2 * dq_t


def closed_loop_mode(A: np.ndarray, B: np.ndarray, gains) -> tuple[float, float]:
    """Slosh mode (natural frequency [rad/s], damping ratio) of the linearised plant (A, B; input w3) closed by
    the PID (9) on q_t with ``gains``."""
    f1, f2, f3 = gains
    Acl = np.zeros((9, 9))
    Acl[:8, :8] = A - np.outer(B[:, 0], f1 * np.eye(8)[2] + f2 * np.eye(8)[6])
    Acl[:8, 8] = B[:, 0] * f3
    Acl[8, 2] = -1.0
    return slosh_mode(Acl)


class TimeVaryingShaper:
    """A ``kind`` shaper ("zv", "zvd") per env for a move from r0 to r1 [rad] that is a ramp of ``ramp_time`` [s]
    (0: a step); the mode (omega_n [rad/s], damping ratio) is given at each call, so it may follow the level.
    Shaping is a convolution, so the shaped ramp leaves no residual vibration either."""

    def __init__(self, kind: str, r0: np.ndarray, r1: np.ndarray, ramp_time: float = 0.0):
        impulses(kind, 0.0)  # validates kind
        self.kind, self.ramp_time = kind, float(ramp_time)
        self.r0, self.r1 = np.array(r0, dtype=np.float64), np.array(r1, dtype=np.float64)
        n, n_imp = len(self.r0), len(impulses(kind, 0.0)[0])
        self.phase = np.zeros(n)
        self.t = np.zeros(n)
        """Each env's time since its move's start [s]."""
        self.fire_time = np.full((n, n_imp), np.inf)
        """When each impulse fired [s] (inf: not yet)."""
        self.amplitude = np.zeros((n, n_imp))
        self.count = np.zeros(n, dtype=np.int64)

    def restart(self, rows, r0: np.ndarray, r1: np.ndarray) -> None:
        """A new move from r0 to r1 [rad] for the envs ``rows`` (indices), the others' moves going on."""
        self.r0[rows], self.r1[rows] = r0, r1
        self.phase[rows], self.t[rows], self.count[rows] = 0.0, 0.0, 0
        self.fire_time[rows], self.amplitude[rows] = np.inf, 0.0

    def step(self, dt: float, omega: np.ndarray, zeta: np.ndarray, active=None) -> np.ndarray:
        """The shaped reference [rad] held over the next dt [s]; then the phase advanced by dt. Impulse i fires at
        the sample nearest to the phase reaching i pi (its ramp starts at that instant exactly); its amplitude is the
        current damping's, and the last one takes what is left (so r ends at r1 exactly). Only the envs where
        ``active`` (default: all) have started the move: its first impulse fires at their first active sample."""
        n_imp = self.amplitude.shape[1]
        active = np.ones(len(self.r0), dtype=bool) if active is None else np.asarray(active, dtype=bool)
        omega_d = omega * np.sqrt(1.0 - zeta * zeta) * active
        for i in np.flatnonzero(active):
            amps, times = impulses(self.kind, float(zeta[i]))
            while self.count[i] < n_imp and self.phase[i] + 0.5 * dt * omega_d[i] >= times[self.count[i]] * math.pi:
                j = self.count[i]
                self.amplitude[i, j] = 1.0 - self.amplitude[i, :j].sum() if j == n_imp - 1 else amps[j]
                self.fire_time[i, j] = self.t[i] + (times[j] * math.pi - self.phase[i]) / omega_d[i]
                self.count[i] += 1
        if self.ramp_time > 0:
            progress = np.clip((self.t[:, None] - self.fire_time) / self.ramp_time, 0.0, 1.0)
        else:
            progress = np.isfinite(self.fire_time) * 1.0
        r = self.r0 + (self.r1 - self.r0) * (self.amplitude * progress).sum(axis=1)
        self.phase += dt * omega_d
        self.t += dt
        return r

    def end_time(self) -> np.ndarray:
        """When each env's move is over [s]: its last impulse's ramp done (inf until that impulse fired)."""
        return self.fire_time[:, -1] + self.ramp_time


@functools.lru_cache(maxsize=512)
def level_schedule(nominal, q_dt: float, period: float, target_mass: float) -> LevelSchedule:
    """The schedule of a scenario's nominal model under law (8) towards q_dt [rad], sampled every period [s],
    from its initial level down to 5 mm below the target's (shared by the envs that run one scenario)."""
    h_target = nominal.h_s0 * (1.0 - target_mass / nominal.m_p0)
    return LevelSchedule(nominal, sim.controller_row(nominal, q_dt), period, h_target - 0.005)


class ShapedReference:
    """Per env: the tank reference r(t), a ``shaper`` step from the tank's angle at the start to q_dt timed on the
    slosh mode at the estimated level plus the shaped-away lead of the tank's rate at the start (:data:`LEAD_TIME`),
    and m(t), m'(t), law (8)'s nominal tank response to w3 = r (the reference
    model). ``gains`` are those of the PID (9) closing the loop the mode is taken from ((0, 0, 0): w3 held; one
    row per env: each env's own)."""

    def __init__(
        self, venv, shaper: str = "zvd", gains=(0.0, 0.0, 0.0), mode: str = "linearized", ramp_time: float = 0.0
    ):
        impulses(shaper, 0.0)
        if mode not in MODES:
            raise ValueError(f"mode = {mode!r}: must be one of {list(MODES)}")
        self.shaper, self.ramp_time, self.mode = shaper, ramp_time, mode
        self.period = venv.config.step_time
        self.scenarios = list(venv.scenarios)
        self.gains = np.broadcast_to(np.asarray(gains, dtype=np.float64), (len(self.scenarios), 3))
        self.schedules, self.modes = [], []  # per env: the schedule, (levels ascending, omega_n, zeta)
        for s, g in zip(self.scenarios, self.gains):
            sched, mode_of_level = self._design(s, g)
            self.schedules.append(sched)
            self.modes.append(mode_of_level)

    def _design(self, s, gains) -> tuple:
        """Scenario s's schedule and its slosh mode by level (levels ascending, omega_n, zeta) under ``gains``."""
        sched = level_schedule(s.nominal, s.q_dt, self.period, s.target_mass)
        if self.mode == "linearized":
            pairs = [closed_loop_mode(p.A, p.B, gains) for p in sched.points]
        else:
            pairs = []
            for h in sched.levels:
                omega = 2.0 * math.pi * s.nominal.slosh_frequency(h)
                pairs.append((omega, s.nominal.c / (2.0 * s.nominal.liquid_mass(h) * omega)))
        omega, zeta = np.array(pairs).T
        return sched, (sched.levels[::-1], omega[::-1], zeta[::-1])

    def start(self, q_t: np.ndarray, dq_t: np.ndarray, q_dt: np.ndarray) -> None:
        """A new episode from the tank's angle q_t [rad] and rate dq_t [rad/s] towards q_dt [rad]."""
        self._shaper = TimeVaryingShaper(self.shaper, q_t, q_dt, self.ramp_time)
        self._start_model(q_t, dq_t)

    def restart(self, rows, scenarios, q_t: np.ndarray, dq_t: np.ndarray, q_dt: np.ndarray) -> None:
        """The envs ``rows`` (indices) start new episodes on ``scenarios`` (as :meth:`start` does for all), the
        others' going on: what an env that resets on its own needs."""
        for i, s in zip(rows, scenarios):
            self.scenarios[i] = s
            self.schedules[i], self.modes[i] = self._design(s, self.gains[i])
        self._shaper.restart(rows, q_t, q_dt)
        self.h[rows] = [s.nominal.h_s0 for s in scenarios]
        self.m[rows], self.dm[rows] = q_t, dq_t
        self._lead.restart(rows, lead_angle(self.dm[rows]), 0.0)

    def _start_model(self, q_t: np.ndarray, dq_t: np.ndarray) -> None:
        """The level estimate, the reference's lead (:data:`LEAD_TIME`) and the reference model at an episode's
        start."""
        self.h = np.array([s.nominal.h_s0 for s in self.scenarios])
        self.m, self.dm = np.array(q_t, dtype=np.float64), np.array(dq_t, dtype=np.float64)
        self._lead = TimeVaryingShaper(self.shaper, lead_angle(self.dm), np.zeros_like(self.dm), LEAD_TIME)

    def step(self, eta: np.ndarray, tank=None, offset=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(r, m, m') now, given the tilt eta [rad] now (the level estimate's ratchet) and the measured tank
        (q_t [rad], dq_t [rad/s]: read by a reference whose moves wait for the tank; unused here); then one period
        on. ``offset`` [rad] per env, if given, is added to r, and the reference model follows r with it."""
        for i, sched in enumerate(self.schedules):
            self.h[i] = sched.update_level(self.h[i], eta[i])
        return self._advance(*self.current_mode(), offset)

    def end_time(self) -> np.ndarray:
        """When each env's move is over [s after its start]: its last impulse's ramp done (inf until it fired)."""
        return self._shaper.end_time()

    def preview(self, n: int) -> np.ndarray:
        """m [rad] at the next n periods (n columns per env) with the mode at the level estimated now; the
        reference's own state is left as it was."""
        saved = copy.deepcopy((self._shaper, self._lead)), self.m.copy(), self.dm.copy()
        omega, zeta = self.current_mode()
        future = np.empty((len(self.m), n))
        for k in range(n):
            future[:, k] = self._advance(omega, zeta)[1]  # m at the start of period k + 1 from now
        (self._shaper, self._lead), self.m, self.dm = saved
        return future

    def current_mode(self) -> tuple[np.ndarray, np.ndarray]:
        """The slosh mode (omega_n [rad/s], damping ratio) per env at the estimated level."""
        omega = np.array([np.interp(h, levels, om) for h, (levels, om, _) in zip(self.h, self.modes)])
        zeta = np.array([np.interp(h, levels, ze) for h, (levels, _, ze) in zip(self.h, self.modes)])
        return omega, zeta

    def _advance(self, omega: np.ndarray, zeta: np.ndarray, offset=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        r = self._shaper.step(self.period, omega, zeta) + self._lead.step(self.period, omega, zeta)
        if offset is not None:
            r = r + offset
        m, dm = self.m.copy(), self.dm.copy()
        n = max(1, int(round(self.period / 1e-3)))
        h = self.period / n
        for _ in range(n):  # semi-implicit Euler at 1 ms: well inside the 0.2 s and 0.17 s poles
            self.dm += h * (-K1 * self.dm + K2 * (r - self.m))
            self.m += h * self.dm
        return r, m, dm


class ShapedPID:
    """The ID+PID with a time-varying ``shaper`` ("zv", "zvd") on its tank reference, as a PolicyPredictor of the
    measured observation (module docstring); ``begin(venv)`` reads each env's nominal model, target angle and
    control period. ``gains``: (f1, f2, f3), or one row per env of the venv (a population scored side by side)."""

    def __init__(self, shaper: str = "zvd", gains=SHAPED_GAINS, mode: str = "linearized", ramp_time: float = RAMP_TIME):
        impulses(shaper, 0.0)
        if mode not in MODES:
            raise ValueError(f"mode = {mode!r}: must be one of {list(MODES)}")
        if not (math.isfinite(ramp_time) and ramp_time >= 0):
            raise ValueError(f"ramp_time = {ramp_time!r}: must be a finite number >= 0 [s]")
        gains = np.asarray(gains, dtype=np.float64)
        if gains.shape[-1:] != (3,) or gains.ndim > 2 or not np.all(np.isfinite(gains)):
            raise ValueError(f"gains = {gains.tolist()!r}: must be (f1, f2, f3), finite, or one such row per env")
        self.shaper, self.gains, self.mode = shaper, gains, mode
        self.ramp_time = float(ramp_time)

    def begin(self, venv) -> None:
        self.period = venv.config.step_time
        self.observation = venv.config.observation
        self.w3_max = min(W3_RANGE[1], venv.config.w3_ceiling)
        """The largest w3 [rad] the env applies (the whole pour's: upright)."""
        self.reference = self._reference(venv)
        self.scenarios, self._started = venv.scenarios, False

    def _reference(self, venv) -> ShapedReference:
        return ShapedReference(venv, self.shaper, self.gains, self.mode, self.ramp_time)

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        obs = np.asarray(observation, dtype=np.float64)
        start = starts_all(self, episode_start, len(obs))
        d = decode_observation(obs, self.observation)
        q_t, dq_t = d["q_t"], d["dq_t"]
        if start:
            self.reference.start(q_t, dq_t, d["e_t"] + q_t)
            self._z = np.zeros(len(obs))
        r, m, dm = self.reference.step(-q_t, (q_t, dq_t))
        f1, f2, f3 = self.gains.T
        e, de = m - q_t, dm - dq_t
        w3 = np.clip(r + f1 * e + f2 * de + f3 * self._z, W3_RANGE[0], self.w3_max)
        self._z += self.period * e
        return PourEnv.w3_to_action(w3).astype(np.float32)[:, None], None

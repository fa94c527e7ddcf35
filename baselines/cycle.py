"""The classical whole pour: the paper's ID+PID on a three-phase shaped tank reference (tilt, pour, return).

The reference moves the tank through three waypoints: from its start (upright) to the onset angle -eta_c0 of
eq. (4), where the surface at rest reaches the rim (nothing pours before it); on to q_dt, the angle that pours
the target (eq. (5)); and, HOLD_TIME after that move is over, back upright. Each move is a ramp through a
time-varying ZVD shaper timed on the slosh mode at the estimated level (``baselines.shaping``), and the next
move starts when the previous one's last impulse has finished its ramp: the shaper leaves no residual slosh at
the onset angle (where slosh would pour early), at q_dt (where it would pour past the target) and upright
(where it would push liquid over the rim again: the ratchet keeps what is poured). The PID acts around law
(8)'s nominal response to the reference, as :class:`baselines.shaping.ShapedPID` does.

:class:`CycleObjective` scores a population of PID gains on the cycle task for the tuners of
``baselines.tuners`` (``pour tune --task cycle``).
"""

from __future__ import annotations

import math

import numpy as np

from baselines.shaping import SHAPED_GAINS, ShapedPID, ShapedReference, TimeVaryingShaper
from pour_env import CYCLE_EPISODE_TIME, evaluation
from pour_env.config import PourConfig
from pour_env.scenarios import UPRIGHT

TILT_TIME = 0.5
"""Ramp of the tilt from upright to the onset angle [s]. The three ramps were picked together from 0.5, 1 and 2 s
on the cycle's randomisation, seeds 20000-20031 (no evaluation uses them), with the gains (0.378, 0, 4) the
metaheuristic had found for 1 s ramps (re-tuned since: CyclePID's default gains are SHAPED_GAINS): every one
succeeded on all 32 (on clean sensors and on a robot's), the cycle over after 5.1, 6.2 and 8.8 s."""
POUR_TIME = 0.5
"""Ramp of the pour from the onset angle to q_dt [s] (TILT_TIME says how it was picked)."""
ARRIVAL_TOLERANCE = 0.001
"""The return waits for the tank to arrive at q_dt: within this [rad] of it ... (picked from 1, 2 and 4 mrad on the
design seeds: mean mass error 0.5, 1.0 and 1.2 g, the cycle 0.1 s longer at 1 mrad; 0.8 g through a robot's
sensors, whose joint encoders read 0.5 mrad of noise)"""
ARRIVAL_RATE = 0.01
"""... and turning slower than this [rad/s] (the joint encoders' reading; the tank there has poured the target).
Through a robot's encoders (0.5 mrad, 0.01 rad/s of noise) the test is partly passed by the noise: the return then
starts a little early or late, which the design seeds through those sensors show costs no success."""
HOLD_TIME = 0.2
"""Wait after the tank has arrived at q_dt, before the return [s] (0, 0.2 and 0.5 s on the design seeds: mean mass
error 3.4, 1.0 and 0.5 g at 2 mrad, the cycle over after 6.0, 6.2 and 6.5 s)."""
RETURN_TIME = 0.5
"""Ramp of the return upright [s] (TILT_TIME says how it was picked)."""


class ShapedMoves:
    """Per env, moves through ``waypoints`` (arrays over envs, [rad]), move k a ramp of ``ramp_times[k]`` [s]
    through a ``kind`` shaper. Move k + 1 starts ``holds[k]`` [s] after move k is over and, where
    ``arrivals[k]`` is a (tolerance [rad], rate [rad/s]) pair, the tank (``tank``: q_t, dq_t measured, set before
    each step) has arrived at move k's end: within the tolerance of it, turning slower than the rate. The same
    ``step`` as :class:`TimeVaryingShaper` (shaping is linear: the reference is the sum of the shaped moves)."""

    def __init__(self, kind: str, waypoints, ramp_times, holds, arrivals):
        self.waypoints = [np.asarray(w, dtype=np.float64) for w in waypoints]
        self.r0 = self.waypoints[0]
        self.moves = [
            TimeVaryingShaper(kind, a, b, T) for a, b, T in zip(self.waypoints[:-1], self.waypoints[1:], ramp_times)
        ]
        self.holds, self.arrivals = list(holds), list(arrivals)
        self.start = np.full((len(self.moves), len(self.r0)), np.inf)
        """When each move starts, per env [s] (inf: not yet known)."""
        self.start[0] = 0.0
        self.t = 0.0
        self.tank = None

    def step(self, dt: float, omega: np.ndarray, zeta: np.ndarray) -> np.ndarray:
        r = self.r0.copy()
        for k, move in enumerate(self.moves):
            r += move.step(dt, omega, zeta, self.t >= self.start[k] - 0.5 * dt) - move.r0
            if k + 1 < len(self.moves):
                ready = (self.t >= move.end_time() - 0.5 * dt) & ~np.isfinite(self.start[k + 1])
                if self.arrivals[k] is not None:
                    tolerance, rate = self.arrivals[k]
                    q_t, dq_t = self.tank
                    ready &= (np.abs(q_t - self.waypoints[k + 1]) <= tolerance) & (np.abs(dq_t) <= rate)
                self.start[k + 1] = np.where(ready, self.t + self.holds[k], self.start[k + 1])
        self.t += dt
        return r


class CycleReference(ShapedReference):
    """:class:`ShapedReference` through the cycle's waypoints: start, onset angle, q_dt, upright."""

    def __init__(self, venv, shaper, gains, mode, ramp_times, hold_time):
        super().__init__(venv, shaper, gains, mode)
        self.ramp_times, self.hold_time = ramp_times, hold_time

    def start(self, q_t: np.ndarray, dq_t: np.ndarray, q_dt: np.ndarray) -> None:
        onset = np.array([-s.nominal.eta_c0 for s in self.scenarios])
        waypoints = [q_t, onset, q_dt, np.full_like(q_dt, UPRIGHT)]
        arrivals = (None, (ARRIVAL_TOLERANCE, ARRIVAL_RATE))
        self._shaper = ShapedMoves(self.shaper, waypoints, self.ramp_times, (0.0, self.hold_time), arrivals)
        self._start_model(q_t, dq_t)

    def step(self, eta: np.ndarray, tank=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self._shaper.tank = tank
        return super().step(eta)

    def restart(self, rows, scenarios, q_t, dq_t, q_dt) -> None:
        raise NotImplementedError("the whole pour's reference starts all its envs together (start)")


class CyclePID(ShapedPID):
    """The ID+PID on the cycle's three-phase ZVD-shaped reference (module docstring), a PolicyPredictor of the
    measured observation; ``gains`` (f1 (P), f2 (D) [s], f3 (I) [1/s]) or one row per env."""

    def __init__(
        self,
        gains=SHAPED_GAINS,
        tilt_time: float = TILT_TIME,
        pour_time: float = POUR_TIME,
        hold_time: float = HOLD_TIME,
        return_time: float = RETURN_TIME,
        shaper: str = "zvd",
    ):
        super().__init__(shaper, gains)
        times = {"tilt_time": tilt_time, "pour_time": pour_time, "hold_time": hold_time, "return_time": return_time}
        for name, value in times.items():
            if not (isinstance(value, (int, float)) and math.isfinite(value) and 0 <= value <= 100):
                raise ValueError(f"{name} = {value!r}: must be a number in [0, 100] [s]")
        self.ramp_times = (float(tilt_time), float(pour_time), float(return_time))
        self.hold_time = float(hold_time)

    def _reference(self, venv) -> CycleReference:
        return CycleReference(venv, self.shaper, self.gains, self.mode, self.ramp_times, self.hold_time)


DESIGN_SEED0 = 20000
"""The cycle objective's scenarios are drawn from seeds 20000, 20001, ... (no evaluation uses them:
``pour_env.evaluation.eval_seeds`` starts at 1000, training's below 11,000)."""
TIME_WEIGHT = 0.1
"""Cost of a cycle that takes the whole episode, against 1 for a failed one."""


class CycleObjective:
    """The cycle controller's cost of each row of a population of gains (n, 3) -> (n,): over ``n_scenarios``
    design scenarios of the cycle task (``randomize``: a preset or ranges; None: the nominal cycle), the share
    that fails plus TIME_WEIGHT x the mean time to success over the episode time (a failure counts the whole
    episode). Feasible (cost < 1) only if every scenario succeeds. The whole population runs side by side in one
    vector env."""

    def __init__(self, n_scenarios: int = 8, randomize="cycle", episode_time: float = CYCLE_EPISODE_TIME):
        if not (isinstance(n_scenarios, int) and n_scenarios >= 1):
            raise ValueError(f"n_scenarios = {n_scenarios!r}: must be an integer >= 1")
        self.n_scenarios = n_scenarios if randomize is not None else 1
        self.config = PourConfig(task="cycle", randomize=randomize, episode_time=episode_time)
        self.seeds = list(range(DESIGN_SEED0, DESIGN_SEED0 + self.n_scenarios))

    def metrics(self, gains) -> dict[str, np.ndarray]:
        """evaluation.run_episodes' metrics of every (candidate, scenario) pair, shape (n, n_scenarios)."""
        G = np.atleast_2d(np.asarray(gains, dtype=np.float64))
        rows = np.repeat(G, self.n_scenarios, axis=0)
        batch = evaluation.run_episodes(CyclePID(rows), self.seeds * len(G), self.config)
        return {k: v.reshape(len(G), self.n_scenarios) for k, v in batch.metrics.items()}

    def __call__(self, gains) -> np.ndarray:
        return self.cost(self.metrics(gains))

    def cost(self, m: dict[str, np.ndarray]) -> np.ndarray:
        """The cost of each candidate from its :meth:`metrics`."""
        time = np.where(m["success"] > 0, m["pouring_time_s"], self.config.episode_time) / self.config.episode_time
        return (1.0 - m["success"]).mean(axis=1) + TIME_WEIGHT * time.mean(axis=1)

    def describe(self) -> dict:
        return {
            "task": "cycle",
            "randomize": self.config.randomize,
            "seeds": self.seeds,
            "episode_time_s": self.config.episode_time,
            "cost": f"share failed + {TIME_WEIGHT} x mean(time to success, or the episode time) / episode time",
        }

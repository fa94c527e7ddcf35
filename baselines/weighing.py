"""The scheduled LQG of ``baselines.lqg`` for a tank whose width is known only within WIDTH_TOLERANCE: weighing what
it pours with a load cell (WeighingLQG, ``lqg_weighing``), or reading the width off the start tilt (StartTiltLQG,
``lqg_start_tilt``).

The width scales the liquid's mass per metre of level and moves the rim (eq. (5)), so the angle that pours a mass
is the plant's: the nominal q_dt pours 1.26-1.93 times the target from a 10 % wider tank and 0.22-0.77 times it
from a 10 % narrower one (targets 0.15 and 0.8 kg, levels 0.12 and 0.15 m). As a weigh filler does, the controller
pours in moves it weighs:

1. it tilts to the angle that pours FIRST_SHARE of the target from the widest tank still possible (at first
   1 + WIDTH_TOLERANCE times the nominal), so that no tank in the range over-pours at rest;
2. it holds the angle HOLD_TIME after the move, for the outflow to stop, and weighs over the hold's last
   WEIGH_TIME (the load cell's mean, the tank angle's mean);
3. if the load cell reads less than MIN_SHARE of the target, the width is at most the one whose static model
   (eqs. (1), (4), (5): the liquid at rest, its surface at the rim) pours that much at the held tilt: that is the
   widest tank still possible, and it moves on as in 1;
4. otherwise the width is the one whose static model pours the weighed mass at the held tilt, and the next move
   goes to the angle that pours the target from that tank (what the start's slosh poured beyond the static model
   biases this estimate wide, so the move falls short, and the next weighing corrects it);
5. it is done at the first sample where the load cell reads within TOP_UP_GAP of the target, or when too little of
   the episode is left for another move (LAST_MOVE), and then turns back by BACK_OFF. The moves before only tilt
   further: the outflow is a ratchet, so a move that pours too little can be topped up and one that pours too much
   cannot be undone.

What it cannot undo is what the start pours before anything is weighed. The static angle of step 1 leaves no room
for the surface's tilt past the tank's in the drawn initial slosh and rate. So the smallest target from the widest
tank at the lowest level can be over-poured in the first 0.5 s (``tests/test_weighing.py``). A margin of 0.01-0.03
rad on the first move did not help: the corner's over-pour fell from 9.7 g to 3-7.4 g, but a narrow tank's top-up
then over-poured (11.8-25.8 g).

The constants were picked on the seeds 20000-20031 of the default, tank_width, robot_sensors, hard and
sensor_noise families, which no evaluation uses. BACK_OFF 0, 0.005, 0.01, 0.02 rad (TOP_UP_GAP 2.5 g, done once
weighed): success at the end 1 in the default and tank_width families; robot_sensors and hard 0.84 without the
back-off and 1 with it; sensor_noise 0.41, 0.78, 0.81, 0.81. Then TOP_UP_GAP 0, 1, 2.5 g, done at the first sample:
1 in all five families at 1 and 2.5 g (1 g kept: the nearer the target), 0.97 under sensor noise at 0 g.

The outpouring task starts with the surface at the rim (q_t(0) = -eta_c0 of the plant, eq. (4)), so the start tilt
at the known initial level fixes the width too (StartTiltLQG), from one sample of the tank's encoder, without a load
cell: exact on clean encoders, but one sample of a noisy encoder is all it has (the tank is turning from the start).
WeighingLQG does not use it: its first move assumes only the tolerance.

Each move after the first is the reference's shaper (the same kind, ramp and mode) on an offset of the LQG's
tank reference (``LQGPolicy.act``), which its reference model follows.

A residual agent (agents/residual.py) drives it as it drives the LQG: ``start``, ``observe``, ``act`` with its
correction added to that offset, and ``restart`` for the envs that reset on their own. The correction applies until
the weighing's first decision (the end of its first weighing, or the pour's end), whose move starts from the corrected
reference: the agent aims the first move and its hold, the weighing finishes the pour. ``predict`` is the same path
with no correction.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

from baselines.lqg import LQGPolicy
from baselines.shaping import TimeVaryingShaper
from pour_env.control import tank_angle_for_mass
from pour_env.env import PourEnv
from pour_env.observations import decode_observation
from pour_env.params import PourParams

WIDTH_TOLERANCE = 0.1
"""How far [share of the nominal] the tank's width may be from the nominal model's: the hard level's +-10 %."""
FIRST_SHARE = 0.8
"""The share of the target a move pours from the widest tank still possible."""
MIN_SHARE = 0.1
"""The weighed share of the target below which a move only bounds the width (step 3 of the module docstring). Not
picked on a grid: in the evaluated episodes the start's transient pours more than this before the first weighing (even
from rest), so step 3 is a guard, held to its rule by ``tests/test_weighing.py``."""
HOLD_TIME = 1.0
"""How long [s] a move's angle is held before it is weighed, from the move's end. On the design seeds (module
docstring) 0.5, 0.75 and 1 s scored 1 each in the default and tank_width families, 0.34, 0.84, 1 through a robot's
sensors and 0.47, 0.88, 1 on the hard level (the load cell's 100 ms lag and its noise), for mean pouring times on the
default family of 4.85, 5.39 and 5.79 s."""
WEIGH_TIME = 0.25
"""The end of the hold [s] over which the load cell and the tank angle are averaged."""
BACK_OFF = 0.01
"""How far [rad] the tank turns back once the pour is done, so that the jitter noisy feedback puts on the tilt stays
below the rim (the outflow is a ratchet: turning back pours nothing and undoes nothing)."""
TOP_UP_GAP = 0.001
"""How far [kg] below the target the load cell may read for the pour to be done."""
LAST_MOVE = 3.0
"""This long [s] before the episode's end every pour still going is done (turned back): a move takes about 1.5 s
(the ramp and the shaper), and success asks 1 s settled after it."""


def static_pour(eta: float, nominal: PourParams, scale: float) -> float:
    """The mass [kg] that a tank ``scale`` times as wide as ``nominal`` has poured at rest at the tilt eta [rad]
    (negative: the surface is below the rim by that much liquid)."""
    p = nominal.widened(scale)
    return p.poured_mass(p.rim_level(eta))


def pouring_angle(mass: float, nominal: PourParams, scale: float) -> float:
    """The tank angle [rad] that pours ``mass`` [kg] at rest from a tank ``scale`` times as wide as ``nominal``."""
    return tank_angle_for_mass(mass, nominal.widened(scale))


def width_for_pour(eta: float, poured: float, nominal: PourParams, lo: float, hi: float) -> float:
    """The width scale in [lo, hi] whose static model pours ``poured`` [kg] at the tilt eta [rad] (an end of the
    range if none does): the static pour grows with the width at a fixed tilt."""
    excess = lambda scale: static_pour(eta, nominal, scale) - poured  # noqa: E731
    if excess(lo) >= 0:
        return lo
    if excess(hi) <= 0:
        return hi
    return float(brentq(excess, lo, hi, xtol=1e-9))


def width_at_rim(eta: float, nominal: PourParams) -> float:
    """The width scale (plant / nominal) whose eq. (4) angle at the nominal initial level is eta [rad]: the width a
    tank shows by the tilt at which its surface reaches the rim (eq. (4) falls as the tank widens)."""
    excess = lambda scale: nominal.widened(scale).critical_angle(nominal.h_s0) - eta  # noqa: E731
    return float(brentq(excess, 0.5, 2.0, xtol=1e-12))


def _width_shown(eta: float, nominal: PourParams) -> float:
    """:func:`width_at_rim`, nan where no width scale in [0.5, 2] has its rim at eta [rad] (an upright start)."""
    try:
        return width_at_rim(eta, nominal)
    except ValueError:
        return math.nan


class StartTiltLQG(LQGPolicy):
    """The scheduled LQG aimed at the angle that pours the target from the tank its start tilt shows (module
    docstring), as a PolicyPredictor of Pour-v0's w3 mode on the joints (``observation`` as LQGPolicy's)."""

    def _move_target(self, d: dict, scenarios: list) -> np.ndarray:
        widths = [width_at_rim(-q_t, s.nominal) for q_t, s in zip(d["q_t"], scenarios)]
        return np.array([pouring_angle(s.target_mass, s.nominal, w) for w, s in zip(widths, scenarios)])


class WeighingLQG(LQGPolicy):
    """The scheduled LQG pouring in weighed moves (module docstring), as a PolicyPredictor of Pour-v0's w3 mode with
    ``observation="load_cell"``. ``width_estimate`` holds each env's width scale (plant / nominal) from its last
    weighing that estimated one (step 4; nan before), ``start_width`` the one its start tilt shows
    (:func:`width_at_rim` of the episode's first tank angle; nan if none does), which it does not use (a residual
    agent observes it)."""

    def __init__(
        self,
        width_tolerance: float = WIDTH_TOLERANCE,
        first_share: float = FIRST_SHARE,
        min_share: float = MIN_SHARE,
        hold_time: float = HOLD_TIME,
        weigh_time: float = WEIGH_TIME,
        top_up_gap: float = TOP_UP_GAP,
        back_off: float = BACK_OFF,
        **lqg_kwargs,
    ):
        checks = {  # name: (value, lower bound, whether the bound is allowed, upper bound)
            "width_tolerance": (width_tolerance, 0.0, False, 0.5),
            "first_share": (first_share, 0.0, False, 1.0),
            "min_share": (min_share, 0.0, False, 1.0),
            "hold_time": (hold_time, 0.0, False, 10.0),
            "weigh_time": (weigh_time, 0.0, False, hold_time),
            "top_up_gap": (top_up_gap, 0.0, True, 1.0),
            "back_off": (back_off, 0.0, True, 0.2),
        }
        for name, (value, lo, closed, hi) in checks.items():
            if not (np.isfinite(value) and (lo <= value if closed else lo < value) and value <= hi):
                raise ValueError(f"{name} = {value!r}: must be in {'[' if closed else '('}{lo}, {hi}]")
        super().__init__(observation="load_cell", **lqg_kwargs)
        self.width_tolerance, self.first_share, self.min_share = width_tolerance, first_share, min_share
        self.hold_time, self.weigh_time, self.top_up_gap = hold_time, weigh_time, top_up_gap
        self.back_off = back_off

    def begin(self, venv) -> None:
        super().begin(venv)
        if self.weigh_time < self.period:
            raise ValueError(f"weigh_time = {self.weigh_time!r}: must be at least the control period {self.period} s")
        self._last_move = venv.config.episode_time - LAST_MOVE
        n = len(self.scenarios)
        self._target, self._m_p0, self._first = np.zeros(n), np.zeros(n), np.zeros(n)
        self._t, self._move_start, self._offset = np.zeros(n), np.zeros(n), np.zeros(n)
        self._widest, self.width_estimate, self.start_width = np.zeros(n), np.zeros(n), np.zeros(n)
        self._weighed = np.zeros((n, 3))  # per env: the sums of the load cell [kg], the tilt [rad] and the samples
        self._reading = np.zeros((n, 3))  # per env: the last observation's load cell [kg], tilt [rad] and 1
        self._moved, self._done = np.zeros(n, bool), np.zeros(n, bool)
        self._corrected = np.zeros(n, bool)  # per env: whether a residual agent's correction still applies
        self._moves = TimeVaryingShaper(self.reference.shaper, np.zeros(n), np.zeros(n), self.reference.ramp_time)

    def _move_target(self, d: dict, scenarios: list) -> np.ndarray:
        """The first move's angle [rad] per scenario: FIRST_SHARE of the target from the widest tank in the
        tolerance."""
        widest = 1.0 + self.width_tolerance
        return np.array([pouring_angle(self.first_share * s.target_mass, s.nominal, widest) for s in scenarios])

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        d, y, start = self._observe(observation, episode_start)
        if start:
            self._z = np.zeros(len(y))
            self._start_weighing(np.arange(len(y)), d)
        self.update(y)
        self._read(d)
        return PourEnv.w3_to_action(self.act()).astype(np.float32)[:, None], None

    def start(self, observation) -> None:
        """Every env starts an episode from ``observation``, its weighing too (``LQGPolicy.start``)."""
        super().start(observation)
        d = decode_observation(np.asarray(observation, dtype=np.float64), self.observation)
        self._start_weighing(np.arange(len(observation)), d)

    def restart(self, rows, scenarios, observation) -> None:
        """The envs ``rows`` start new episodes on ``scenarios``, their weighing too (``LQGPolicy.restart``)."""
        super().restart(rows, scenarios, observation)
        rows = np.asarray(rows, dtype=np.int64)
        d = decode_observation(np.asarray(observation, dtype=np.float64), self.observation)
        self._start_weighing(rows, d)
        self._reading[rows] = self._readings(d, rows)

    def observe(self, observation) -> None:
        """The measurement update (``LQGPolicy.observe``), and the load cell and the tilt kept for the weighing."""
        super().observe(observation)
        self._read(decode_observation(np.asarray(observation, dtype=np.float64), self.observation))

    def act(self, offset=None) -> np.ndarray:
        """w3 [rad] per env (``LQGPolicy.act``) after the weighing of the last observed sample (module docstring,
        steps 2-5), on the weighed moves' offset of the tank reference; ``offset`` [rad] per env (a residual agent's
        correction), if given, is added to it until the weighing's first decision (module docstring), whose move
        starts from the corrected reference."""
        correction = np.zeros(len(self._t)) if offset is None else np.asarray(offset, dtype=np.float64)
        self._weigh(correction)
        correction = np.where(self._corrected, correction, 0.0)
        omega, zeta = self.reference.current_mode()
        self._offset = self._moves.step(self.period, omega, zeta, active=self._moved)
        w3 = super().act(self._offset if offset is None else self._offset + correction)
        self._t += self.period
        return w3

    def _start_weighing(self, rows: np.ndarray, d: dict) -> None:
        """The weighing's state of the envs ``rows`` (indices) at the start of their episodes, from their first
        decoded observations ``d`` (one row each)."""
        scenarios = [self.scenarios[i] for i in rows]
        self._target[rows] = [s.target_mass for s in scenarios]
        self._m_p0[rows] = [s.nominal.m_p0 for s in scenarios]
        self._first[rows] = self._move_target(d, scenarios)
        self._t[rows], self._move_start[rows], self._offset[rows] = 0.0, 0.0, 0.0
        self._widest[rows], self.width_estimate[rows] = 1.0 + self.width_tolerance, np.nan
        self.start_width[rows] = [_width_shown(-q_t, s.nominal) for q_t, s in zip(d["q_t"], scenarios)]
        self._weighed[rows] = 0.0
        self._moved[rows], self._done[rows], self._corrected[rows] = False, False, True
        self._moves.restart(rows, 0.0, 0.0)

    def _readings(self, d: dict, rows) -> np.ndarray:
        """(the load cell [kg], the tilt -q_t [rad], 1) per env ``rows`` from their decoded observations ``d``."""
        return np.column_stack([d["poured_fraction"] * self._m_p0[rows], -d["q_t"], np.ones(len(d["q_t"]))])

    def _read(self, d: dict) -> None:
        """Keep every env's reading of the decoded observations ``d`` for the next weighing."""
        self._reading = self._readings(d, slice(None))

    def _weigh(self, correction: np.ndarray) -> None:
        """Weigh the envs at the end of a hold, and start their next move (module docstring, steps 2-5); correction
        [rad] per env: what a residual agent adds to the tank reference now."""
        moved = np.where(self._moved, self._move_start + self._moves.end_time(), self.reference.end_time())
        end = moved + self.hold_time
        weighing = ~self._done & (self._t >= end - self.weigh_time) & (self._t < end)
        reading = self._reading
        self._weighed[weighing] += reading[weighing]
        full = ~self._done & ((reading[:, 0] >= self._target - self.top_up_gap) | (self._t > self._last_move))
        for i in np.flatnonzero(full):  # done: back below the rim, from where the reference model has the tank now
            self._move(i, self.reference.m[i] + self.back_off, correction[i])
            self._done[i] = True
        due = ~self._done & (self._t >= end) & (self._weighed[:, 2] > 0)
        lo = 1.0 - self.width_tolerance
        for i in np.flatnonzero(due):
            s = self.scenarios[i]
            poured, eta = self._weighed[i, :2] / self._weighed[i, 2]
            self._weighed[i] = 0.0
            held = self._held(i) + (correction[i] if self._corrected[i] else 0.0)
            if poured < self.min_share * s.target_mass:  # the width is at most the one that pours that much
                self._widest[i] = width_for_pour(eta, self.min_share * s.target_mass, s.nominal, lo, self._widest[i])
                angle = min(held, pouring_angle(self.first_share * s.target_mass, s.nominal, self._widest[i]))
            else:
                self.width_estimate[i] = width_for_pour(eta, poured, s.nominal, lo, self._widest[i])
                angle = min(held, pouring_angle(s.target_mass, s.nominal, self.width_estimate[i]))
            self._move(i, angle, correction[i])

    def _held(self, i: int) -> float:
        """The tank angle [rad] env i's moves end at: the first move's and the offset's (a residual agent's correction
        aside)."""
        return self._first[i] + self._moves.r1[i]

    def _move(self, i: int, angle: float, correction: float = 0.0) -> None:
        """Start env i's next move, to the tank angle ``angle`` [rad], from its tank reference as a residual agent's
        ``correction`` [rad] shifts it while it applies (the move takes it over: it applies no more)."""
        start = self._offset[i] + (correction if self._corrected[i] else 0.0)
        self._moves.restart([i], start, angle - self._first[i])
        self._move_start[i], self._moved[i], self._corrected[i] = self._t[i], True, False

"""LQG: an LQR with integral action on the scheduled linear model and a Kalman filter of the slosh from the joints.

At each level of the schedule (``baselines.schedule``: the nominal plant under law (8), linearised with
exact Jacobians and sampled at the control period) python-control designs

- the LQR (``dlqr``) of the tank and the liquid (q_t, q_l and their rates; the arm is law (8)'s) and the
  integral z of q_t - m, input w3, with Bryson's weights
  (``WEIGHTS``: the deviation of each state that costs as much as the others' at their scale; with the liquid
  measured by noise-free sensors ``LIQUID_MEASURED_WEIGHTS``, its tilt as costly as the tank's), and
- the steady-state Kalman filter (``dlqe``) of the 8 states and a constant disturbance on w3 (offset-free:
  ``LinearPoint.Ad9``) from the joint encoders (q1, q2, q_t and their
  rates; with ``observation="full"`` also q_l and dq_l), its sensor covariance the env's ``sensor_noise``
  (a floor where none is set) and its process noise the model error on the accelerations (``PROCESS_STD``:
  the tank mass, viscosity and the liquid's mass differ from the nominal model).

The slosh mode is observable from the joints alone (its reaction on the tank, about 1 % of q_l's rate in
dq_t at the operating point), so the filter estimates q_l and dq_l without a liquid sensor. The gains are
scheduled on the level estimated from the largest tilt eta = q_l - q_t reached (the ratchet).

It tracks the shaped reference of ``baselines.shaping`` (a 1 s ramp to q_dt, the angle that pours the target,
through a time-varying ZVD shaper) with its feed-forward: w3 = r - K [x_hat - x_ref; z], x_ref the nominal
tank response m(t), m'(t) to w3 = r with the arm at its command and the liquid at rest, z = int (q_t - m) dt.
Regulating straight to rest at q_dt instead saturates w3 and tilts 60 mrad past the target (measured on
the paper's scenario): over-pour is irreversible, so the move must be planned, not left to the regulator.
"""

from __future__ import annotations

import control
import numpy as np

from baselines.schedule import JOINTS, starts_all
from baselines.shaping import RAMP_TIME, ShapedReference
from pour_env.control import W3_RANGE
from pour_env.env import PourEnv
from pour_env.observations import decode_observation

WEIGHTS = {"q_t": 0.01, "q_l": 0.1, "dq_t": 0.2, "dq_l": 1.0, "z": 0.005, "w3": 0.1}
"""Bryson's scales of the LQR: rad for angles, rad/s for rates, rad s for the integral z, rad for w3. The liquid's
(q_l 0.1 rad, dq_l 1 rad/s) are loose on purpose: the joints see the slosh only through its reaction, so the
estimate of q_l carries the rate encoders' noise, and with q_l at 0.005 rad the LQR put 0.02 rad of jitter per
step into w3 (robot sensors), and every jitter above the target's tilt pours (the ratchet). On the default
randomisation's seeds 20000-20015 (success at the end: default / robot sensors / 0.005 noise): q_l 0.005 rad
0.81 / 0 / 0, 0.02 rad 0.94 / 0 / 0, 0.05 rad 0.94 / 0.88 / 0.25, 0.1 rad 0.94 / 0.94 / 0.62, 1 rad
0.81 / 0.75 / 0.50 (dq_l ten times q_l each)."""
LIQUID_MEASURED_WEIGHTS = {**WEIGHTS, "q_l": WEIGHTS["q_t"], "dq_l": 10 * WEIGHTS["q_t"]}
"""Bryson's scales with the liquid measured by noise-free sensors (``observation="full"``, no ``sensor_noise`` on
``liquid_angle`` or ``liquid_rate``): no estimate's noise to keep out of w3, so the liquid's tilt costs as much as
the tank's (q_l the scale of q_t, dq_l ten times it, as in WEIGHTS). On the design seeds 20000-20031 (success at
the end / max |q_l| [rad] / pouring time [s], the liquid measured): default 1.00 / 0.0120 / 3.2 against WEIGHTS'
1.00 / 0.0148 / 2.9, and 1.00 in the tank-mass, viscosity, level and target families as with WEIGHTS; under the
noise family's 0.005 rad (rad/s) on every sensor 0.75 against 0.56, through a robot's sensors 0 against 0.94
(hence clean sensors only)."""
PROCESS_STD = {"joints": 0.1, "liquid": 0.7, "disturbance": 0.02}
"""Standard deviations [rad/s^2] of the model error on the joints' accelerations (the tank mass differs from the
nominal model's) and on the liquid's (its viscosity, and the pendulum itself a model): the Kalman filter's process
noise; and the rate [rad/s] at which the disturbance on w3 (the 9th state) may drift.

WEIGHTS' q_l, dq_l and the joints' value were picked on a grid (0.03, 0.1, 0.3 rad/s^2 on every acceleration; q_l
0.002, 0.005 rad) by success on the default randomisation's seeds 20000-20031 (no evaluation uses them): a filter
that trusts the model more (0.03) reads the tank-mass mismatch as slosh, one that trusts it less (above 1) loses the
slosh. The liquid's value is the smallest of 0.3, 0.5, 0.7 rad/s^2 with which the estimate of a slosh converges to
within 10 % in a second on the linear plant (24 %, 13 %, 7 %; tests/test_classical.py); its success on the design
seeds: 0.91, 0.97, 0.88."""
SENSOR_FLOOR = {"joint_angle": 1e-4, "joint_rate": 1e-3, "liquid_angle": 1e-4, "liquid_rate": 1e-3}
"""Sensor standard deviations the filter assumes where the env sets none (rad, rad/s)."""
OBSERVATIONS = ("measured", "load_cell", "full")
"""The env observations the observers run on: the joints (with ``"load_cell"`` the env observes the poured mass too,
which they do not read), or the joints and the liquid."""
LIQUID = (3, 7)
"""q_l and dq_l among the 8 states."""
TANK = (2, 3, 6, 7)
"""q_t, q_l, dq_t, dq_l among the 8 states: what the LQR feeds back."""


def lqr_weights(weights: dict = WEIGHTS) -> tuple[np.ndarray, np.ndarray]:
    """Q (5x5: q_t, q_l, dq_t, dq_l, z) and R (1x1) from Bryson's scales."""
    w = weights
    scales = [w["q_t"], w["q_l"], w["dq_t"], w["dq_l"], w["z"]]
    return np.diag(1.0 / np.square(scales)), np.array([[1.0 / w["w3"] ** 2]])


def design(point, period: float, measured: tuple, sensor_std: np.ndarray, weights: dict = WEIGHTS):
    """(K (1x9 over the 8 states and z) of the LQR with integral action, M (9 x len(measured)) the measurement-update
    gain of the Kalman filter of the 8 states and the disturbance on w3) at one ``LinearPoint``.

    The LQR is designed on the tank and the liquid (q_t, q_l and their rates) with the arm held by law (8): it
    leaves the arm's joints to their own loop (gain 0). On all 8 states it fed the arm's encoders back with a gain
    of 44 on q1 (the arm's small motions move the tank's pivot), which put 0.2 rad into w3 from 5 mrad of encoder
    noise."""
    Ad, Bd = point.Ad[np.ix_(TANK, TANK)], point.Bd[list(TANK)]
    Aa = np.zeros((5, 5))
    Aa[:4, :4], Aa[4, 0], Aa[4, 4] = Ad, period, 1.0
    Ba = np.vstack([Bd, [[0.0]]])
    K_tank, _, _ = control.dlqr(Aa, Ba, *lqr_weights(weights))
    K = np.zeros((1, 9))
    K[0, list(TANK)], K[0, 8] = K_tank[0, :4], K_tank[0, 4]
    return K, kalman_gain(point.Ad9, period, measured, sensor_std)


def kalman_gain(Ad: np.ndarray, period: float, measured: tuple, sensor_std: np.ndarray) -> np.ndarray:
    """The steady-state Kalman filter's measurement-update gain M (n x len(measured)) for x+ = Ad x + ..., the
    first 8 states q, dq and any further state (PROCESS_STD)."""
    n = len(Ad)
    C = np.eye(n)[list(measured)]
    G = np.eye(n)[:, 4:] * period  # the model error enters the accelerations (and any further state)
    std = np.array([PROCESS_STD["joints"]] * 3 + [PROCESS_STD["liquid"]] + [PROCESS_STD["disturbance"]] * (n - 8))
    QN = np.diag(std**2)
    RN = np.diag(np.square(sensor_std))
    _, P, _ = control.dlqe(Ad, G, C, QN, RN)
    return P @ C.T @ np.linalg.inv(C @ P @ C.T + RN)


def measurements(d: dict, qd: np.ndarray, observation: str) -> np.ndarray:
    """The measured states per env (columns q1, q2, q_t, dq1, dq2, dq_t, and q_l, dq_l with ``observation="full"``)
    from a decoded observation ``d``; qd (envs x 2) the arm's commands q_d1, q_d2 [rad]."""
    y = [d["q1_error"] + qd[:, 0], d["q2_error"] + qd[:, 1], d["q_t"], d["dq1"], d["dq2"], d["dq_t"]]
    return np.column_stack(y + ([d["q_l"], d["dq_l"]] if observation == "full" else []))


def initial_estimate(y: np.ndarray) -> np.ndarray:
    """The filters' first estimate of the 8 states and the w3 disturbance: what is measured (``measurements``), the
    rest (the liquid on the joints alone, the disturbance) zero."""
    x = np.zeros((len(y), 9))
    x[:, list(JOINTS + LIQUID)[: y.shape[1]]] = y
    return x


def sensor_std(config, n_measured: int) -> np.ndarray:
    """The standard deviations of the first ``n_measured`` of q1, q2, q_t, dq1, dq2, dq_t, q_l, dq_l that the
    filter assumes: the env's sensor_noise, SENSOR_FLOOR where it sets none."""
    kinds = ["joint_angle"] * 3 + ["joint_rate"] * 3 + ["liquid_angle", "liquid_rate"]
    noise = config.sensor_noise or {}
    return np.array([noise.get(k) or SENSOR_FLOOR[k] for k in kinds[:n_measured]])


def default_weights(config, observation: str) -> dict:
    """The LQR's scales for an env of ``config`` observed as ``observation``: LIQUID_MEASURED_WEIGHTS where the
    liquid is measured by noise-free sensors, else WEIGHTS."""
    noise = config.sensor_noise or {}
    clean = not (noise.get("liquid_angle") or noise.get("liquid_rate"))
    return LIQUID_MEASURED_WEIGHTS if observation == "full" and clean else WEIGHTS


class JointsObserver:
    """What the LQG and the MPC share: ``begin``'s checks and the shaped reference (``_begin``), a batch's
    observations decoded into measurements, and at the episodes' start the Kalman estimate initialised and the
    reference started (``_observe``). The subclass sets ``observation``, ``shaper`` and ``ramp_time``."""

    def _begin(self, venv) -> np.ndarray:
        """The shared part of ``begin``: check the env's observation, take its period, scenarios and the arm's
        commands, start the shaped reference; returns the sensor standard deviations the filter assumes."""
        cfg = venv.config
        if cfg.observation != self.observation:
            name = type(self).__name__
            raise ValueError(f"{name}(observation={self.observation!r}) on an env observing {cfg.observation!r}")
        self.period = cfg.step_time
        self.measured = JOINTS + (LIQUID if self.observation == "full" else ())
        self.reference = ShapedReference(venv, self.shaper, ramp_time=self.ramp_time)
        self.scenarios, self._started = self.reference.scenarios, False  # one list: restart changes both
        self._qd = np.array([sched.points[0].x_eq[:2] for sched in self.reference.schedules])
        self._sensor_std = sensor_std(cfg, len(self.measured))
        return self._sensor_std

    def _observe(self, observation, episode_start):
        """(decoded observation, measurements, whether the episodes start now)."""
        obs = np.asarray(observation, dtype=np.float64)
        start = starts_all(self, episode_start, len(obs))
        d = decode_observation(obs, self.observation)
        y = measurements(d, self._qd, self.observation)
        if start:
            self._x = initial_estimate(y)
            self.reference.start(d["q_t"], d["dq_t"], self._move_target(d, self.scenarios))
        return d, y, start

    def _move_target(self, d: dict, scenarios: list) -> np.ndarray:
        """The angle [rad] the reference moves each tank to, from the decoded observations at the start of episodes
        on ``scenarios`` (one each): q_dt (the env's e_t + q_t)."""
        return d["e_t"] + d["q_t"]


class LQGPolicy(JointsObserver):
    """The scheduled LQG as a PolicyPredictor of Pour-v0's w3 mode (``observation`` one of OBSERVATIONS: the
    joints, or the joints and the liquid); ``begin(venv)`` designs it for each env's nominal model and target, with
    ``weights`` (Bryson's scales; default: :func:`default_weights` for the env)."""

    def __init__(
        self,
        observation: str = "measured",
        weights: dict | None = None,
        shaper: str = "zvd",
        ramp_time: float = RAMP_TIME,
    ):
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation = {observation!r}: must be one of {list(OBSERVATIONS)}")
        self.observation, self.weights, self.shaper, self.ramp_time = observation, weights, shaper, ramp_time

    def begin(self, venv) -> None:
        self._begin(venv)
        self._weights = self.weights or default_weights(venv.config, self.observation)
        self.schedules = [(sched, self._designs(sched)) for sched in self.reference.schedules]

    def _designs(self, sched) -> list:
        """The LQR and Kalman gains at each level of ``sched``."""
        return [design(p, self.period, self.measured, self._sensor_std, self._weights) for p in sched.points]

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        d, y, start = self._observe(observation, episode_start)
        if start:
            self._z = np.zeros(len(y))
        self.update(y)
        return PourEnv.w3_to_action(self.act()).astype(np.float32)[:, None], None

    def start(self, observation) -> None:
        """Every env starts an episode from ``observation`` (after ``begin``), as a ``predict`` with every
        ``episode_start`` set does before its update."""
        self._observe(observation, np.ones(len(observation), dtype=bool))
        self._z = np.zeros(len(observation))

    def restart(self, rows, scenarios, observation) -> None:
        """The envs ``rows`` (indices) start new episodes on ``scenarios`` from their first ``observation`` (one row
        each), the others' going on: designed for their scenarios and the estimate and reference started, as
        ``begin`` and a starting ``predict`` do for all (their measurement update is then no change). For the
        envs of a VecEnv that reset on their own, after an :meth:`update`."""
        rows = np.asarray(rows, dtype=np.int64)
        d = decode_observation(np.asarray(observation, dtype=np.float64), self.observation)
        self.reference.restart(rows, scenarios, d["q_t"], d["dq_t"], self._move_target(d, scenarios))
        for i in rows:
            sched = self.reference.schedules[i]
            self.schedules[i] = (sched, self._designs(sched))
            self._qd[i] = sched.points[0].x_eq[:2]
        y = measurements(d, self._qd[rows], self.observation)
        self._x[rows], self._y[rows], self._z[rows] = initial_estimate(y), y, 0.0  # measured: no innovation left

    def measure(self, observation) -> np.ndarray:
        """The measured states of a batch of observations (``measurements``)."""
        d = decode_observation(np.asarray(observation, dtype=np.float64), self.observation)
        return measurements(d, self._qd, self.observation)

    def update(self, y: np.ndarray) -> None:
        """The Kalman filter's measurement update with the measured states y (envs x measured)."""
        for i, (sched, designs) in enumerate(self.schedules):
            M = designs[sched.index(self.reference.h[i])][1]
            self._x[i] += M @ (y[i] - self._x[i, list(self.measured)])
        self._y = np.array(y, dtype=np.float64)

    def observe(self, observation) -> None:
        """The measurement update from a batch of observations (:meth:`measure`, :meth:`update`)."""
        self.update(self.measure(observation))

    def estimate(self) -> np.ndarray:
        """The filter's estimate of the 8 states and the w3 disturbance [rad, rad/s] (envs x 9), after the last
        :meth:`update`."""
        return self._x.copy()

    def act(self, offset=None) -> np.ndarray:
        """w3 [rad] per env from the estimate of the last :meth:`update`, with ``offset`` [rad] per env (if given)
        added to the tank reference r; then the filter's time update with that w3 and the integrator's step."""
        r, m, dm = self.reference.step(self._x[:, 3] - self._x[:, 2], offset=offset)
        w3 = np.empty(len(self._x))
        for i, (sched, designs) in enumerate(self.schedules):
            k = sched.index(self.reference.h[i])
            p = sched.points[k]
            x_ref = p.x_eq.copy()
            x_ref[2], x_ref[6] = m[i], dm[i]
            feedback = designs[k][0][0] @ np.append(self._x[i, :8] - x_ref, self._z[i])
            w3[i] = np.clip(r[i] - feedback - self._x[i, 8], *W3_RANGE)  # the disturbance estimate cancelled
            self._x[i] = p.step(self._x[i], w3[i])  # time update
            self._z[i] += self.period * (self._y[i, 2] - m[i])
        return w3

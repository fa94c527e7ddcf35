"""Pour-v0: the Gymnasium environment, a thin layer over the compiled task step."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from pour_env import scenarios, sim, task
from pour_env.control import GAIN_HIGH, GAIN_LOW, PAPER_GAINS, W3_RANGE
from pour_env.model import I_HS0, I_MP0
from pour_env.params import PAPER, PourParams

_STATUS = {
    task.RUNNING: "running",
    task.SUCCESS: "success",
    task.OVERPOUR: "overpour",
    task.OUT_OF_DOMAIN: "out_of_domain",
}
# (name, scale, low, high) of the measured observation: value = physical / scale, clipped to [low, high]
_MEASURED = [
    ("q1 - q_d1 [rad]", 0.05, -20.0, 20.0),
    ("q2 - q_d2 [rad]", 0.05, -20.0, 20.0),
    ("q_t [rad]", 1.0, -3.0, 3.0),
    ("dq1 [rad/s]", 0.5, -100.0, 100.0),
    ("dq2 [rad/s]", 0.5, -100.0, 100.0),
    ("dq_t [rad/s]", 1.0, -50.0, 50.0),
    ("e_t = q_dt - q_t [rad]", 0.5, -10.0, 10.0),
    ("target_mass / m_p0 [-]", 1.0, 0.0, 1.0),
    ("time / episode_time [-]", 1.0, 0.0, 10.0),
    ("previous action [-]", 1.0, -1.0, 1.0),
]
_LOAD_CELL = [("poured_mass / m_p0 [-]", 1.0, 0.0, 1.0)]
_FULL = [("q_l [rad]", 0.05, -24.0, 24.0), ("dq_l [rad/s]", 0.5, -400.0, 400.0), ("h_s / h_s0 [-]", 1.0, 0.0, 1.0)]
OBSERVATION_LAYOUTS = {
    "measured": _MEASURED,
    "load_cell": _MEASURED + _LOAD_CELL,
    "full": _MEASURED + _LOAD_CELL + _FULL,
}
SCENARIO_OBS = [
    ("target_mass / m_p0 [-]", 1.0, 0.0, 1.0),
    ("h_s0 / h_t [-]", 1.0, 0.0, 1.0),
    ("c_scale [-]", 1.0, 0.0, 10.0),
    ("m_t_scale [-]", 1.0, 0.0, 10.0),
    ("R_scale [-]", 1.0, 0.0, 10.0),
]


class PourEnv(gym.Env):
    """Pouring the target mass out of a tank carried by a 2-link arm, without sloshing.

    ## Description
    The plant is the hybrid model of Tzamtzi, Koumboulis & Skarpetis (docs/MODEL.md):
    a planar 2-link arm carries a tank; the liquid is a pendulum whose mass and
    length shrink as it outpours over the rim. The paper's partial inverse-dynamics
    law (8) always runs inside the env as the inner torque loop; it holds the arm
    and drives the tank towards the auxiliary input w3. The agent replaces the
    paper's PID (9) (``action_mode="w3"``), or picks the PID's gains for a whole
    episode (``action_mode="pid_gains"``). By default the liquid's motion is not measured.

    ## Action Space
    ``action_mode="w3"``: ``Box(-1, 1, (1,), float32)`` mapped affinely onto
    w3 in [-1.5, 0.1] rad (``action_to_w3``), held for ``frame_skip`` control
    periods. Out-of-range actions are clipped; NaN/inf raise ValueError.

    | Num | meaning | min | max | unit |
    |-----|---------|-----|-----|------|
    | 0   | w3      | -1.5 | 0.1 | rad |

    ``action_mode="pid_gains"``: ``Box(-1, 1, (3,), float32)`` mapped onto the
    gains of (9) (``action_to_gains``); one action is one whole episode.

    | Num | meaning | min | max | unit |
    |-----|---------|-----|-----|------|
    | 0   | f1      | 0   | 4   | -    |
    | 1   | f2      | 0   | 4   | s    |
    | 2   | f3      | 0   | 4   | 1/s  |

    ## Observation Space
    A flat float32 Box; each entry is the physical value divided by a scale
    (values clipped to the bounds). ``observation="measured"`` (default):

    | Num | meaning | scale | min | max |
    |-----|---------|-------|-----|-----|
    | 0   | q1 - q_d1 [rad] | 0.05 | -20 | 20 |
    | 1   | q2 - q_d2 [rad] | 0.05 | -20 | 20 |
    | 2   | q_t [rad] | 1 | -3 | 3 |
    | 3   | dq1 [rad/s] | 0.5 | -100 | 100 |
    | 4   | dq2 [rad/s] | 0.5 | -100 | 100 |
    | 5   | dq_t [rad/s] | 1 | -50 | 50 |
    | 6   | e_t = q_dt - q_t [rad] | 0.5 | -10 | 10 |
    | 7   | target_mass / m_p0 [-] | 1 | 0 | 1 |
    | 8   | time / episode_time [-] | 1 | 0 | 10 |
    | 9   | previous action [-] | 1 | -1 | 1 |

    ``observation="load_cell"`` appends the scale under the mould:

    | Num | meaning | scale | min | max |
    |-----|---------|-------|-----|-----|
    | 10  | poured_mass / m_p0 [-] | 1 | 0 | 1 |

    ``observation="full"`` appends the liquid's state, what surface sensors on the tank (level probes
    on both walls: level and surface tilt) would measure and the paper's controller does not have:

    | Num | meaning | scale | min | max |
    |-----|---------|-------|-----|-----|
    | 11  | q_l [rad] | 0.05 | -24 | 24 |
    | 12  | dq_l [rad/s] | 0.5 | -400 | 400 |
    | 13  | h_s / h_s0 [-] | 1 | 0 | 1 |

    q_dt is the tank angle that pours the target at rest (``target_tank_angle``).
    In ``action_mode="pid_gains"`` the observation is the scenario:

    | Num | meaning | scale | min | max |
    |-----|---------|-------|-----|-----|
    | 0   | target_mass / m_p0 [-] | 1 | 0 | 1 |
    | 1   | h_s0 / h_t [-] | 1 | 0 | 1 |
    | 2   | c_scale [-] | 1 | 0 | 10 |
    | 3   | m_t_scale [-] | 1 | 0 | 10 |
    | 4   | R_scale [-] | 1 | 0 | 10 |

    ## Rewards
    Per step of length T = control_period * frame_skip [s], from the post-step state:
    ``r = -w_mass |m - m*| / m* T - w_excess max(m - m*, 0) / mass_tolerance T
    - w_slosh (q_l / q_l_ref)^2 T - w_time T + w_success [success] - w_failure [over-pour or out of domain]``;
    each term is in ``info["reward_terms"]`` and ``reward == sum(terms)``.
    In pid_gains mode the reward is the sum of the rewards the sampled PID would
    collect step by step in w3 mode on the same scenario, and ``info["reward_terms"]``
    holds each term's episode sum (they add up to the reward to rounding, ~1e-13).

    ## Starting State
    The paper's Section 4 (``randomize=None``): surface at the rim, q_t = -eta_c0,
    dq_t = -pi/12, dq_l = -pi/16 rad/s (liquid already outpouring), target
    0.3655 kg. With ``randomize`` the scenario is drawn (pour_env/scenarios.py).

    ## Episode End
    Terminated on success (|m - m*| <= mass_tolerance, outflow below 1 g/s,
    |dq_t| <= 0.02 rad/s, |q_l| <= 0.01 rad, |dq_l| <= 0.05 rad/s), on over-pour
    (m - m* > mass_tolerance: liquid cannot come back), or when the state leaves the
    model's domain (``info["out_of_domain"]``; the state is restored to the last
    valid one). Truncation only by the TimeLimit (registered: 1500 steps = 15 s).
    pid_gains episodes always terminate after their one step.

    ## Arguments
    | name | type | default | meaning |
    |------|------|---------|---------|
    | action_mode | str | "w3" | "w3" or "pid_gains" |
    | observation | str | "measured" | "measured", "load_cell" or "full" |
    | target_mass | float | None | liquid to pour [kg]; None: the paper's 0.3655 kg, or drawn with ``randomize``; a number fixes it even when randomising |
    | params | PourParams or dict | None | the nominal plant (dict: overrides of Table 1) |
    | randomize | None, "default" or dict | None | scenario ranges (pour_env/scenarios.py) |
    | control_period | float | 0.01 | control period [s]; the PID is stable when sampled only below ~0.025 s |
    | n_substeps | int | 1 | RK4 steps per control period (1: 10 ms steps, within 1e-5 rad of the reference solver) |
    | frame_skip | int | 1 | control periods per agent step (action repeat) |
    | episode_time | float | 15.0 | horizon of a pid_gains episode and the time scale of obs 8 [s] |
    | mass_tolerance | float | 0.005 | success band and over-pour limit [kg] |
    | w_mass | float | 1.0 | weight of the relative mass error [1/s] |
    | w_excess | float | 1.0 | weight of the mass poured beyond the target, in units of mass_tolerance [1/s] |
    | w_slosh | float | 4.0 | weight of (q_l / q_l_ref)^2 [1/s] |
    | w_time | float | 0.5 | weight of elapsed time [1/s] |
    | w_success | float | 10.0 | bonus on success |
    | w_failure | float | 40.0 | penalty on over-pour or leaving the domain (above the (w_mass + w_excess + w_time) * 15 s = 37.5 that the other terms can still cost, so ending early does not pay) |
    | q_l_ref | float | 0.02 | sloshing angle that costs w_slosh per second [rad] |
    | render_mode | str | None | "human" or "rgb_array" |

    ## Version History
    * v0: initial version.

    ## References
    M. P. Tzamtzi, F. N. Koumboulis, M. G. Skarpetis, "On the Controller Design for
    the Outpouring Phase of the Pouring Process".
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 100}

    def __init__(
        self,
        action_mode: str = "w3",
        observation: str = "measured",
        target_mass: float | None = None,
        params: PourParams | dict | None = None,
        randomize: str | dict | None = None,
        control_period: float = 0.01,
        n_substeps: int = 1,
        frame_skip: int = 1,
        episode_time: float = 15.0,
        mass_tolerance: float = 0.005,
        w_mass: float = 1.0,
        w_excess: float = 1.0,
        w_slosh: float = 4.0,
        w_time: float = 0.5,
        w_success: float = 10.0,
        w_failure: float = 40.0,
        q_l_ref: float = 0.02,
        render_mode: str | None = None,
    ):
        if action_mode not in ("w3", "pid_gains"):
            raise ValueError(f"action_mode = {action_mode!r}: must be 'w3' or 'pid_gains'")
        if observation not in OBSERVATION_LAYOUTS:
            raise ValueError(f"observation = {observation!r}: must be one of {list(OBSERVATION_LAYOUTS)}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode = {render_mode!r}: must be None or one of {self.metadata['render_modes']}")
        self.action_mode, self.observation_mode, self.render_mode = action_mode, observation, render_mode
        self.base_params = _as_params(params)
        self.randomize = _as_ranges(randomize)
        self.fixed_values = {}
        if target_mass is not None:
            scenarios.check_values({"target_mass": target_mass}, "target_mass")
            scenarios.build({"target_mass": target_mass}, self.base_params)  # feasible in this tank?
            self.fixed_values["target_mass"] = float(target_mass)
        for name, value, lo, hi in [
            ("control_period", control_period, 1e-4, 0.1),
            ("episode_time", episode_time, 0.01, 1e4),
            ("mass_tolerance", mass_tolerance, 1e-6, 1.0),
            ("q_l_ref", q_l_ref, 1e-4, 1.0),
        ]:
            _check_number(name, value, lo, hi)
        for name, value in [
            ("w_mass", w_mass),
            ("w_excess", w_excess),
            ("w_slosh", w_slosh),
            ("w_time", w_time),
            ("w_success", w_success),
            ("w_failure", w_failure),
        ]:
            _check_number(name, value, 0.0, 1e6)
        for name, value, hi in [("n_substeps", n_substeps, 1000), ("frame_skip", frame_skip, 10000)]:
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 1 <= value <= hi:
                raise ValueError(f"{name} = {value!r}: must be an integer in [1, {hi}]")
        self.control_period, self.n_substeps, self.frame_skip = float(control_period), int(n_substeps), int(frame_skip)
        self.episode_time = float(episode_time)
        self.step_time = self.control_period * self.frame_skip
        self.episode_steps = max(1, int(round(self.episode_time / self.step_time)))
        """Agent steps in ``episode_time``: the pid_gains horizon, and the time limit the SB3 adapter and the
        evaluation use."""
        self.metadata = {**self.metadata, "render_fps": 1.0 / self.step_time}
        self._task_row = np.zeros(task.N_TASK)
        self._task_row[
            [
                task.T_TOL,
                task.T_W_MASS,
                task.T_W_SLOSH,
                task.T_W_TIME,
                task.T_W_SUCCESS,
                task.T_W_FAILURE,
                task.T_QL_REF,
                task.T_FLOW_TOL,
                task.T_RATE_TOL,
                task.T_QL_TOL,
                task.T_DT,
                task.T_NSUB,
                task.T_REPEAT,
                task.T_EPISODE_TIME,
                task.T_W_EXCESS,
            ]
        ] = [
            mass_tolerance,
            w_mass,
            w_slosh,
            w_time,
            w_success,
            w_failure,
            q_l_ref,
            1e-3,
            0.02,
            0.01,
            self.control_period,
            self.n_substeps,
            self.frame_skip,
            self.episode_time,
            w_excess,
        ]
        if action_mode == "w3":
            self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
            self._obs_code = {"measured": task.OBS_MEASURED, "load_cell": task.OBS_LOAD_CELL, "full": task.OBS_FULL}[
                observation
            ]
            layout = OBSERVATION_LAYOUTS[observation]
        else:
            self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
            self._obs_code = task.OBS_SCENARIO
            layout = SCENARIO_OBS
        self._obs_scale = np.array([s for _, s, _, _ in layout])
        self._obs_low = np.array([lo for *_, lo, _ in layout])
        self._obs_high = np.array([hi for *_, hi in layout])
        self.observation_space = spaces.Box(
            self._obs_low.astype(np.float32), self._obs_high.astype(np.float32), dtype=np.float32
        )
        self._renderer = None
        self._fixed_scenario: scenarios.Scenario | None = None
        self.scenario: scenarios.Scenario | None = None
        self._b = Batch(1, self)

    # Public maps between normalised actions and physical values -------------------
    @staticmethod
    def action_to_w3(action) -> np.ndarray:
        """Normalised action in [-1, 1] -> w3 [rad] (affine onto W3_RANGE; not clipped)."""
        return task.action_to_w3(np.asarray(action, dtype=np.float64), *W3_RANGE)

    @staticmethod
    def w3_to_action(w3) -> np.ndarray:
        """w3 [rad] -> normalised action (inverse of action_to_w3; not clipped)."""
        lo, hi = W3_RANGE
        return 2.0 * (np.asarray(w3, dtype=np.float64) - lo) / (hi - lo) - 1.0

    @staticmethod
    def action_to_gains(action) -> np.ndarray:
        """Normalised action in [-1, 1]^3 -> PID gains (f1, f2, f3) on the GAIN_LOW..GAIN_HIGH box."""
        return GAIN_LOW + (np.asarray(action, dtype=np.float64) + 1.0) * 0.5 * (GAIN_HIGH - GAIN_LOW)

    @staticmethod
    def gains_to_action(gains) -> np.ndarray:
        """PID gains (f1, f2, f3) -> normalised action (inverse of action_to_gains; not clipped)."""
        return 2.0 * (np.asarray(gains, dtype=np.float64) - GAIN_LOW) / (GAIN_HIGH - GAIN_LOW) - 1.0

    @staticmethod
    def target_tank_angle(target_mass: float, params: PourParams = PAPER) -> float:
        """The tank angle q_dt [rad] that pours target_mass [kg] at rest (eqs. (1), (5))."""
        from pour_env.control import tank_angle_for_mass

        return tank_angle_for_mass(target_mass, params)

    def decode_observation(self, obs) -> dict[str, np.ndarray]:
        """Physical values of (a batch of) this env's observations (see :func:`decode_observation`)."""
        return decode_observation(obs, self.observation_mode if self.action_mode == "w3" else "scenario")

    # Gymnasium API ------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.scenario = self.draw_scenario(self.np_random, options)
        b = self._b
        b.load(0, self.scenario)
        b.observe(0)
        if self.render_mode == "human":
            self.render()
        return b.obs[0].copy(), b.info(0)

    def draw_scenario(self, rng: np.random.Generator, options: dict | None) -> scenarios.Scenario:
        """The next episode's scenario: ``options`` fixes values, ``randomize`` draws the rest from rng."""
        if options is not None and not isinstance(options, dict):
            raise TypeError(f"options must be a dict of scenario values, got {type(options).__name__}")
        explicit = dict(options or {})
        scenarios.check_values(explicit, "reset(options)")
        fixed = {**self.fixed_values, **explicit}
        ranges = {k: r for k, r in self.randomize.items() if k not in fixed}
        if not ranges and not explicit:  # the same scenario every episode: build it once
            if self._fixed_scenario is None:
                self._fixed_scenario = scenarios.sample(rng, {}, fixed, self.base_params)
            return self._fixed_scenario
        return scenarios.sample(rng, ranges, fixed, self.base_params)

    def step(self, action):
        if self.scenario is None:
            raise RuntimeError("call reset() before step()")
        b = self._b
        if self.action_mode == "w3":
            (status, reward, poured, h_s, eta, q_l, time, flowing) = task.step_w3_single(
                _check_w3_action(action),
                b.X,
                b.K,
                b.P,
                b.Pc,
                b.T,
                b.E,
                b.terms,
                b.obs,
                self._obs_code,
                self._obs_scale,
                self._obs_low,
                self._obs_high,
                *W3_RANGE,
            )
            b.status[0], b.outflowing[0] = status, flowing
            t = b.terms[0]
            info = {
                "poured_mass": poured,
                "target_mass": float(b.targets[0]),
                "h_s": h_s,
                "eta": eta,
                "q_l": q_l,
                "outflowing": flowing,
                "time": time,
                "status": _STATUS[status],
                "is_success": status == task.SUCCESS,
                "out_of_domain": status == task.OUT_OF_DOMAIN,
                "reward_terms": {
                    "mass": t[0],
                    "excess": t[1],
                    "slosh": t[2],
                    "time": t[3],
                    "success": t[4],
                    "failure": t[5],
                },
            }
        else:
            a = _check_action(action, self.action_space.shape)
            summary = b.rollout_gains(0, self.action_to_gains(np.clip(a, -1.0, 1.0)))
            info = b.info(0)
            info.update(task.summary_dict(summary, self.step_time))
            info["gains"] = b.K[0, sim.K_F1 : sim.K_F3 + 1].copy()
            reward = float(summary[task.S_RETURN])
        terminated = b.status[0] != task.RUNNING or self.action_mode == "pid_gains"
        if self.render_mode == "human":
            self.render()
        return b.obs[0].copy(), reward, bool(terminated), False, info

    @property
    def state(self) -> np.ndarray:
        """The simulator's state row (a copy; layout in pour_env/sim.py), SI units."""
        return self._b.X[0].copy()

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        if self.scenario is None:
            raise RuntimeError("call reset() before render()")
        if self._renderer is None:
            from pour_env.render import PourRenderer

            self._renderer = PourRenderer(self.scenario.plant, self.render_mode, self.metadata["render_fps"])
        self._renderer.params = self.scenario.plant
        b = self._b
        return self._renderer.draw(
            b.X[0], self.scenario.target_mass, b.poured(0), bool(b.outflowing[0]), float(b.E[0, task.E_TIME])
        )

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class Batch:
    """The arrays of N envs that the compiled kernels step (rows are envs), configured like ``env``."""

    def __init__(self, n: int, env: PourEnv):
        self.env = env
        self.X = np.zeros((n, sim.N_STATE))
        self.K = np.zeros((n, sim.N_CTRL))
        self.P = np.tile(env.base_params.as_array(), (n, 1))
        self.Pc = self.P.copy()
        self.T = np.tile(env._task_row, (n, 1))
        self.E = np.zeros((n, task.N_EPISODE))
        self.terms = np.zeros((n, task.N_TERMS))
        self.status = np.zeros(n, dtype=np.int64)
        self.outflowing = np.zeros(n, dtype=bool)
        self.obs = np.zeros((n, env.observation_space.shape[0]), dtype=np.float32)
        self.targets = np.zeros(n)

    def load(self, i: int, s: scenarios.Scenario) -> None:
        """Start env i on scenario s."""
        self.X[i] = s.x0
        self.P[i], self.Pc[i], self.K[i] = s.rows
        self.T[i, task.T_TARGET] = s.target_mass
        self.targets[i] = s.target_mass
        self.E[i] = 0.0
        self.terms[i] = 0.0
        self.status[i] = task.RUNNING
        self.outflowing[i] = s.x0[sim.DQL] > s.x0[sim.DQT]

    def observe(self, i: int) -> None:
        env = self.env
        task.observe(
            self.X,
            i,
            self.K,
            self.P,
            self.Pc,
            self.T,
            self.E,
            env._obs_code,
            env._obs_scale,
            env._obs_low,
            env._obs_high,
            self.obs[i],
        )

    def poured(self, i: int) -> float:
        return float(task.poured_mass(self.X, i, self.P[i]))

    def poured_all(self) -> np.ndarray:
        """Poured mass of every env [kg], eq. (1)."""
        return self.P[:, I_MP0] * (1.0 - self.X[:, sim.HS] / self.P[:, I_HS0])

    def rollout_gains(self, i: int, gains) -> np.ndarray:
        """Run env i's whole episode under the sampled PID with ``gains``; returns the summary row."""
        env = self.env
        self.K[i, sim.K_F1 : sim.K_F3 + 1] = gains
        n_steps = env.episode_steps
        r = slice(i, i + 1)  # views: the rollout writes env i's final state in place
        summary = task.rollout_pid(self.X[r], self.K[r], self.P[r], self.Pc[r], self.T[r], n_steps, *W3_RANGE)
        self.status[i] = int(summary[task.S_STATUS])
        self.E[i, task.E_TIME] = summary[task.S_STEPS] * env.step_time
        self.terms[i] = summary[task.S_TERMS : task.S_TERMS + task.N_TERMS]
        self.outflowing[i] = False
        self.observe(i)
        return summary

    def info(self, i: int) -> dict[str, Any]:
        x = self.X[i]
        status = int(self.status[i])
        return {
            "poured_mass": self.poured(i),
            "target_mass": float(self.targets[i]),
            "h_s": float(x[sim.HS]),
            "eta": float(x[sim.QL] - x[sim.QT]),
            "q_l": float(x[sim.QL]),
            "outflowing": bool(self.outflowing[i]),
            "time": float(self.E[i, task.E_TIME]),
            "status": _STATUS[status],
            "is_success": status == task.SUCCESS,
            "out_of_domain": status == task.OUT_OF_DOMAIN,
            "reward_terms": dict(zip(task.TERM_NAMES, self.terms[i].tolist())),  # pid_gains: episode sums
        }


def decode_observation(obs, observation: str = "measured") -> dict[str, np.ndarray]:
    """Physical values of (a batch of) observations, keyed by the docstring table's names
    (``observation`` is "measured", "load_cell", "full", or "scenario" for pid_gains mode)."""
    layout = SCENARIO_OBS if observation == "scenario" else OBSERVATION_LAYOUTS.get(observation)
    if layout is None:
        raise ValueError(f"observation = {observation!r}: must be one of {[*OBSERVATION_LAYOUTS, 'scenario']}")
    obs = np.asarray(obs, dtype=np.float64)
    if obs.shape[-1] != len(layout):
        raise ValueError(f"observation has {obs.shape[-1]} entries; {observation!r} has {len(layout)}")
    return {name: obs[..., k] * scale for k, (name, scale, _, _) in enumerate(layout)}


def _check_number(name, value, lo, hi):
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float, np.integer, np.floating))
        or not math.isfinite(value)
        or not lo <= value <= hi
    ):
        raise ValueError(f"{name} = {value!r}: must be a finite number in [{lo}, {hi}]")


def _check_w3_action(action) -> float:
    """The w3-mode action as a float; ValueError if it is not one finite number (shape (1,) or scalar)."""
    if type(action) is np.ndarray and action.shape == (1,) and action.dtype.kind == "f":
        v = float(action[0])
    else:
        v = float(_check_action(action, (1,))[0])
    if not math.isfinite(v):
        raise ValueError(f"action [{v}] contains NaN or inf")
    return v


def _check_action(action, shape) -> np.ndarray:
    if np.iscomplexobj(action):
        raise ValueError(f"action {action!r} is complex; expected real numbers of shape {shape}")
    try:
        a = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"action {action!r} is not numeric; expected an array of shape {shape}") from None
    if a.shape != shape:
        if not (a.ndim == 0 and shape == (1,)):
            raise ValueError(f"action has shape {a.shape}; expected {shape}")
        a = a.reshape(shape)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action {a.tolist()} contains NaN or inf")
    return a


def _as_params(params) -> PourParams:
    if params is None:
        return PAPER
    if isinstance(params, PourParams):
        return params
    if isinstance(params, dict):
        return PAPER.replace(**params)
    raise TypeError(f"params must be a PourParams, a dict of Table 1 overrides or None, got {type(params).__name__}")


def _as_ranges(randomize) -> dict:
    if randomize is None:
        return {}
    if isinstance(randomize, str):
        if randomize != "default":
            raise ValueError(f"randomize = {randomize!r}: must be None, 'default' or a dict of ranges")
        return dict(scenarios.DEFAULT_RANGES)
    if isinstance(randomize, dict):
        return scenarios.check_ranges(randomize)
    raise TypeError(
        f"randomize must be None, 'default' or a dict of (low, high) ranges, got {type(randomize).__name__}"
    )


__all__ = ["PourEnv", "W3_RANGE", "GAIN_LOW", "GAIN_HIGH", "PAPER_GAINS"]

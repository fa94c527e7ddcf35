"""Pour-v0: the Gymnasium environment, a thin adapter over one row of a :class:`pour_env.core.PourCore`."""

from __future__ import annotations

import inspect
import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding

from pour_env import scenarios, task
from pour_env.config import PourConfig
from pour_env.control import GAIN_HIGH, GAIN_LOW, PAPER_GAINS, W3_RANGE
from pour_env.core import PourCore, info_dict
from pour_env.observations import decode_observation
from pour_env.params import PAPER, PourParams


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
    ``task="pour"`` (default) is the paper's outpouring phase; ``task="cycle"`` the whole pour
    (``PourCycle-v0``): tilt the tank from upright, pour the target, return upright without spilling.

    ## Action Space
    ``action_mode="w3"``: ``Box(-1, 1, (1,), float32)`` mapped affinely onto
    w3 in [-1.5, 0.1] rad (``action_to_w3``), held for ``frame_skip`` control
    periods. Out-of-range actions are clipped; NaN/inf raise ValueError. In the whole pour (``task="cycle"``) w3
    above 0 is applied as 0: the tank goes back upright, never past it (the top of the range is upright).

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
    (values clipped to the bounds), in the layout of pour_env/observations.py
    (``decode_observation`` returns the physical values by key). ``observation="measured"``
    (default): the joints, the command, the target and the clock, what the paper's controller has:

    | Num | key | meaning | unit | scale | min | max | sensor | privileged |
    |---|---|---|---|---|---|---|---|---|
    | 0 | q1_error | q1 - q_d1 | rad | 0.05 | -20 | 20 | joint_angle | - |
    | 1 | q2_error | q2 - q_d2 | rad | 0.05 | -20 | 20 | joint_angle | - |
    | 2 | q_t | q_t | rad | 1 | -3 | 3 | joint_angle | - |
    | 3 | dq1 | dq1 | rad/s | 0.5 | -100 | 100 | joint_rate | - |
    | 4 | dq2 | dq2 | rad/s | 0.5 | -100 | 100 | joint_rate | - |
    | 5 | dq_t | dq_t | rad/s | 1 | -50 | 50 | joint_rate | - |
    | 6 | e_t | e_t = q_dt - q_t | rad | 0.5 | -10 | 10 | joint_angle | - |
    | 7 | target_fraction | target_mass / nominal m_p0 | - | 1 | 0 | 1 | - | - |
    | 8 | time_fraction | time / episode_time | - | 1 | 0 | 10 | - | - |
    | 9 | previous_action | previous action | - | 1 | -1 | 1 | - | - |

    ``observation="load_cell"`` appends the scale under the receiving vessel, in the target's unit (both
    over the controller's nominal m_p0, so the agent compares like with like when the plant's tank differs):

    | Num | key | meaning | unit | scale | min | max | sensor | privileged |
    |---|---|---|---|---|---|---|---|---|
    | 10 | poured_fraction | poured_mass / nominal m_p0 | - | 1 | -0.1 | 1 | load_cell | - |

    ``observation="full"`` appends the liquid's state, what surface sensors on the tank (level probes
    on both walls: level and surface tilt) would measure and the paper's controller does not have
    (privileged: the comparison marks the controllers that see it):

    | Num | key | meaning | unit | scale | min | max | sensor | privileged |
    |---|---|---|---|---|---|---|---|---|
    | 11 | q_l | q_l | rad | 0.05 | -24 | 24 | liquid_angle | liquid state |
    | 12 | dq_l | dq_l | rad/s | 0.5 | -400 | 400 | liquid_rate | liquid state |
    | 13 | level_fraction | h_s / h_s0 | - | 1 | 0 | 1.1 | level | liquid state |

    q_dt is the tank angle that pours the target at rest (``target_tank_angle``).
    In ``action_mode="pid_gains"`` the observation is the scenario as a controller knows it before it pours
    (``observation="scenario"``, default):

    | Num | key | meaning | unit | scale | min | max | sensor | privileged |
    |---|---|---|---|---|---|---|---|---|
    | 0 | target_fraction | target_mass / nominal m_p0 | - | 1 | 0 | 1 | - | - |
    | 1 | h_s0_fraction | h_s0 / h_t | - | 1 | 0 | 1 | - | - |

    ``observation="scenario_privileged"`` appends the plant's mismatch, which no real controller knows:

    | Num | key | meaning | unit | scale | min | max | sensor | privileged |
    |---|---|---|---|---|---|---|---|---|
    | 2 | c_scale | c_scale (plant viscosity / nominal) | - | 1 | 0 | 10 | - | plant parameters |
    | 3 | m_t_scale | m_t_scale (plant tank mass / nominal) | - | 1 | 0 | 10 | - | plant parameters |
    | 4 | R_scale | R_scale (plant tank width / nominal) | - | 1 | 0 | 10 | - | plant parameters |

    **Sensors** (w3 mode): ``sensor_noise`` adds Gaussian noise per sensor kind (the table's sensor
    column; standard deviations in rad, rad/s, m for the level and kg for the load cell; ``"robot"``: a real
    set-up's, docs/BENCHMARK.md) and ``sensor_delay`` delays each kind by a number of control periods (a
    multiple of frame_skip; ``"robot"``: the load cell's 100 ms). Entries that read one signal share its
    noise (e_t carries q_t's, with the opposite sign); each env draws its noise from its own generator,
    seeded by its ``reset(seed=...)`` seed apart from the scenario draws (a vector env's env i from its i-th
    seed), so an env's noise does not depend on the batch it runs in. pid_gains mode observes no sensor. The inner law (8) always acts on the true joint state
    (a robot's servo loop runs on its own encoders at a far higher rate).

    ## Rewards
    Per step of length T = control_period * frame_skip [s], from the post-step state:
    ``r = -w_mass |m - m*| / m* T - w_excess max(m - m*, 0) / mass_tolerance T
    - w_slosh (q_l / q_l_ref)^2 T - w_time T + (Phi' - Phi) - w_failure [over-pour or out of domain]
    - w_return |q_t| T [m >= m* - mass_tolerance]``, the last term only in the whole pour (``task="cycle"``:
    once the target is poured, bring the tank back upright),
    Phi = [abs(m - m*) <= mass_tolerance] (w_band + w_success min(settled_time / settle_time, 1)): the
    success term credits reaching the mass band and the settled window's progress as they come and takes
    them back when they go (potential-based shaping), so an episode's success terms sum to
    w_band + w_success when it ends in success (Episode End);
    each term is in ``info["reward_terms"]`` and ``reward == sum(terms)``. ``info["cost"]`` is a separate per-step cost for constrained RL
    (Safety-Gymnasium's convention): 1 while abs(q_l) > ``q_l_limit``, plus 1 at an over-pour or a step out of
    the model's domain (in pid_gains mode, of the episode's last state).
    In pid_gains mode the reward is the sum of the rewards the sampled PID would
    collect step by step in w3 mode on the same scenario, and ``info["reward_terms"]``
    holds each term's episode sum (they add up to the reward to rounding, ~1e-13).

    ## Starting State
    The paper's Section 4 (``randomize=None``): surface at the rim, q_t = -eta_c0,
    dq_t = -pi/12, dq_l = -pi/16 rad/s (liquid already outpouring), target
    0.3655 kg. With ``randomize`` the scenario is drawn (pour_env/scenarios.py). The whole pour
    (``task="cycle"``) starts upright at rest, q_t = q_l = 0 (the surface 30 mm below the rim), the same
    target; ``randomize="cycle"`` draws the default ranges with the tank at rest and an initial slosh (dq_l up
    to pi/16 rad/s).

    ## Info
    The same keys, with the same types, from ``PourEnv``, ``PourVectorEnv`` (one array per key, with
    Gymnasium's ``_key`` masks) and ``PourSB3VecEnv`` (one dict per env); SI units:

    | key | type | unit | meaning |
    |---|---|---|---|
    | poured_mass | float | kg | liquid poured so far, eq. (1) |
    | target_mass | float | kg | the scenario's target |
    | h_s | float | m | equivalent liquid level |
    | eta | float | rad | surface angle to the tank bottom, q_l - q_t |
    | q_l | float | rad | surface tilt (sloshing angle) |
    | outflowing | bool | - | liquid poured during the last step (at reset: eta rising with the surface at the rim) |
    | time | float | s | elapsed episode time |
    | status | str | - | running, success, overpour or out_of_domain |
    | is_success | bool | - | the pour is over: settled for settle_time, within the mass tolerance |
    | settled_time | float | s | how long the settled conditions have held without a break |
    | overpour | bool | - | the episode ended by pouring beyond the tolerance |
    | out_of_domain | bool | - | the state left the model's domain (restored to the last valid one) |
    | cost | float | - | constrained RL's step cost: [abs(q_l) > q_l_limit] + [over-pour] |
    | reward_terms | dict | - | the step's reward terms (mass, excess, slosh, time, success, failure, return; floats) |

    A pid_gains step (one whole episode) adds its summary:

    | key | type | unit | meaning |
    |---|---|---|---|
    | episode_return | float | - | the episode's return |
    | steps | int | - | agent steps the episode lasted |
    | episode_time | float | s | the episode's length |
    | final_poured_mass | float | kg | poured mass at the episode's end |
    | q_l_abs_max | float | rad | largest abs(q_l) |
    | control_effort | float | N^2 m^2 s | int u3^2 dt |
    | outflow_interruptions | int | - | how often outflow stopped and restarted |
    | eta_dot_min | float | rad/s | smallest d(eta)/dt |
    | success | bool | - | the episode ended in success |
    | episode_reward_terms | dict | - | each reward term's episode sum |
    | gains | ndarray | -, s, 1/s | the PID gains (f1 (P), f2 (D), f3 (I)) the action selected |

    ## Episode End
    **Success is final**: the pour is over when the settled conditions (outflow <= flow_tolerance over the
    step, abs(dq_t) <= rate_tolerance, abs(q_l) <= q_l_tolerance, abs(dq_l) <= dq_l_tolerance) have held at
    every agent step of the last ``settle_time`` seconds (1 s: more than two periods of the slowest slosh mode
    over the benchmark's scenarios, 0.46 s at the lowest level and widest tank) and the poured mass is then
    within mass_tolerance of the target; in the whole pour (``task="cycle"``) the settled conditions also ask
    the tank back upright, abs(q_t) <= upright_tolerance. ``info["is_success"]`` is True at every step where that holds;
    the episode terminates there (``terminate_on_success=True``, default) or runs on to its time limit
    (``terminate_on_success=False``), so what the controller does after its success can be scored.
    Terminated on over-pour (m - m* > mass_tolerance: liquid cannot come back), or when the state leaves the
    model's domain (``info["out_of_domain"]``; the state is restored to the last valid one). Truncated after
    ``episode_time`` (``episode_steps`` = episode_time / step_time agent steps) by every entry point: the env
    itself (registered without a TimeLimit; a ``max_episode_steps`` given to ``gym.make``, the vector envs or
    the SB3 adapter can only end an episode earlier) and the evaluation.
    pid_gains episodes always terminate after their one step (the sampled PID runs until the episode would
    end in w3 mode). A step after ``terminated`` (without a reset) warns once and returns the last
    observation, reward 0 and terminated again; nothing is simulated.

    ## Arguments
    | name | type | default | meaning |
    |------|------|---------|---------|
    | action_mode | str | "w3" | "w3" or "pid_gains" |
    | observation | str | None | w3 mode: "measured" (None), "load_cell" or "full"; pid_gains mode: "scenario" (None) or "scenario_privileged" |
    | target_mass | float | None | liquid to pour [kg]; None: the paper's 0.3655 kg, or drawn with ``randomize``; a number fixes it even when randomising |
    | params | PourParams or dict | None | the nominal plant (dict: overrides of Table 1) |
    | randomize | None, "default", "hard" or dict | None | scenario ranges (pour_env/scenarios.py) |
    | control_period | float | 0.01 | control period [s]; the PID is stable when sampled only below ~0.025 s |
    | n_substeps | int | 1 | RK4 steps per control period (1: 10 ms steps, within 1e-5 rad of the reference solver) |
    | frame_skip | int | 1 | control periods per agent step (action repeat) |
    | episode_time | float | 15.0 | the time limit of every entry point, the horizon of a pid_gains episode and the time scale of obs 8 [s]; the cycle's ids and comparison use 20 s (``CYCLE_EPISODE_TIME``), which a ``PourEnv(task="cycle")`` must be given to see their clock |
    | mass_tolerance | float | 0.005 | success band and over-pour limit [kg] |
    | flow_tolerance | float | 0.001 | success: outflow over the last step at most this [kg/s] |
    | rate_tolerance | float | 0.02 | success: abs(dq_t) at most this [rad/s] |
    | q_l_tolerance | float | 0.01 | success: abs(q_l) at most this [rad] |
    | dq_l_tolerance | float | 0.05 | success: abs(dq_l) at most this [rad/s] |
    | settle_time | float | 1.0 | success: the settled conditions hold this long without a break [s] (must be below episode_time for a success to be possible) |
    | terminate_on_success | bool | True | end the episode at success; False: run to the time limit, ``info["is_success"]`` per step |
    | sensor_noise | None, "robot" or dict | None | Gaussian noise per sensor kind (Observation Space, Sensors) |
    | sensor_delay | int, "robot" or dict | 0 | delay per sensor kind [control periods, multiples of frame_skip] |
    | w_mass | float | 1.0 | weight of the relative mass error [1/s] |
    | w_excess | float | 1.0 | weight of the mass poured beyond the target, in units of mass_tolerance [1/s] |
    | w_slosh | float | 4.0 | weight of (q_l / q_l_ref)^2 [1/s] |
    | w_time | float | 0.5 | weight of elapsed time [1/s] |
    | w_band | float | 10.0 | credit while the poured mass is within mass_tolerance (paid on entering the band, taken back at an over-pour) |
    | w_success | float | 10.0 | credit for the settled window, paid as it grows to settle_time, taken back when it breaks |
    | w_failure | float | 40.0 | penalty on over-pour or leaving the domain (above the (w_mass + w_excess + w_time) * 15 s = 37.5 that the other terms can still cost, so ending early does not pay; not so in the cycle's 20 s with its return term, where the bound is 50 and more) |
    | q_l_ref | float | 0.02 | sloshing angle that costs w_slosh per second [rad] |
    | q_l_limit | float | 0.02 | the sloshing limit of ``info["cost"]`` [rad] |
    | task | str | "pour" | "pour": the outpouring phase (start at the rim); "cycle": the whole pour (start upright, success back upright; w3 mode only) |
    | upright_tolerance | float | 0.02 | the cycle's success: abs(q_t) at most this [rad] |
    | w_return | float | 1.0 | the cycle's weight of abs(q_t) once the target is poured [1/(rad s)]; the cycle also applies w3 above 0 as 0 (upright) |
    | render_mode | str | None | "human" or "rgb_array" |
    | config | PourConfig | None | the task as one object (pour_env/config.py); keyword arguments override its fields |

    ## Version History
    * v0: initial version. Since 0.2: the info keys are the same in every adapter (``overpour`` added to
      the scalar env, ``status`` to the vector envs), ``reward_terms`` are Python floats after every step,
      ``decode_observation`` is keyed by the observation spec's keys (``"q_t"``, ``"poured_fraction"``, ...),
      the success tolerances are arguments (defaults unchanged), and a pid_gains step's
      ``outflow_interruptions`` no longer counts the first start of outflow when the episode starts with the
      surface falling back from the rim (as the evaluation counts); the load cell (obs 10) is over the nominal m_p0 like the target (obs 7), not the
      plant's (they differed when the tank width is off, R_scale != 1), and every entry point truncates at
      ``episode_time`` (Pour-v0 is registered without its 1500-step TimeLimit, which gave 75 s at frame_skip 5;
      ``pour_env.MAX_EPISODE_STEPS`` is gone; a ``max_episode_steps`` can only shorten an episode);
      a step after ``terminated`` warns once and returns reward 0 without simulating (it went on pouring and
      charged the failure penalty again), and actions must be real numbers (strings, complex numbers,
      booleans, dates and Decimals raise ValueError); no reward or dynamics changed.
      Since 0.3 (the benchmark protocol, docs/BENCHMARK.md): success is final (``settle_time``, 1 s, of
      settled conditions; the old rule was the first step that met them, ``settle_time=0``), with
      ``terminate_on_success``; ``info`` adds ``settled_time`` and ``cost``; sensor noise and delay are env
      options (``sensor_noise``, ``sensor_delay``); pid_gains mode observes only the target and the initial
      level (``observation="scenario"``, its target now over the nominal m_p0 like w3 mode's), the plant's
      scales behind ``observation="scenario_privileged"``; every scenario key consumes its random draw,
      so fixing one leaves the others unchanged (the draws of a seed differ from 0.2's); the success term is
      a potential (``w_band`` in the mass band, ``w_success`` over the settled window) instead of a one-off
      bonus; ``info["cost"]``; the load cell's and the level's bounds leave room for noise; PourHard-v0.
      Since 0.4: the env, its observations, rewards and dynamics are unchanged (every bit-exactness test
      passes as before); the evaluation adds the metric ``compute_ms``, and the comparison the classical
      competitors (input shaping, LQG, MPC; docs/BENCHMARK.md section 6).
      Since 0.5: the whole pour (``task``, ``PourCycle-v0``, ``PourCycleRandom-v0``); ``info["reward_terms"]``
      adds ``return`` (0 in the outpouring task, so Pour-v0's rewards, observations and dynamics are unchanged;
      the cycle applies w3 above 0 as 0);
      the evaluation adds the metrics ``poured_after_max_tilt_kg`` and ``poured_during_return_kg``.
      Since 0.6: the env, its observations, rewards and dynamics are unchanged (every bit-exactness test passes
      as before; the kernels compile faster from an empty cache); the comparison's numbers change: the shaped
      reference of the shaped PID, the LQG and the linear MPC starts ahead of a turning tank
      (``baselines.shaping.LEAD_TIME``), and the default controllers add ``ppo_w3_noise``.
      Since 0.7: the env is unchanged; the default controllers add ``ppo_lqg_residual`` (PPO correcting the LQG,
      agents/residual.py).
      Since 0.8: the env is unchanged; the default controllers add ``lqg_weighing`` (the LQG that weighs with a
      load cell, baselines/weighing.py), the opt-in ones ``lqg_start_tilt``.
      Since 0.9: the env is unchanged; the default controllers add ``ppo_weighing_residual`` (PPO aiming the
      weighing LQG's first move, agents/residual.py), the opt-in ones ``lqg_weighing_20ms``.
      Since 0.10: the env is unchanged; with the liquid measured by noise-free sensors the LQG weighs its tilt as
      the tank's (``baselines.lqg.LIQUID_MEASURED_WEIGHTS``): ``lqg_full`` and an agent correcting it on
      ``observation="full"`` change; the opt-in controllers add ``lqg_full_50ms``.

    ## References
    M. P. Tzamtzi, F. N. Koumboulis, M. G. Skarpetis, "On the Controller Design for
    the Outpouring Phase of the Pouring Process".
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 100}

    def __init__(self, *args: Any, **kwargs: Any):
        """The parameters of the Arguments table, positional or by name (``inspect.signature`` lists them):
        PourConfig's fields, then render_mode and config (whose fields the others override)."""
        given = _SIGNATURE.bind(self, *args, **kwargs).arguments
        del given["self"]
        render_mode, config = given.pop("render_mode", None), given.pop("config", None)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode = {render_mode!r}: must be None or one of {self.metadata['render_modes']}")
        config = PourConfig(**given) if config is None else config.replace(**given)
        self._bind(PourCore(config, 1), 0, render_mode)

    @classmethod
    def view(cls, core: PourCore, index: int) -> PourEnv:
        """Env ``index`` of a batched core as a Gymnasium env (what the SB3 adapter's ``get_attr`` and
        ``env_method`` act on): its reset, step and render touch only that env's rows."""
        env = cls.__new__(cls)
        env._bind(core, index, None)
        return env

    def _bind(self, core: PourCore, index: int, render_mode: str | None) -> None:
        self.core, self.index, self.config = core, index, core.config
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": 1.0 / self.config.step_time}
        self.action_space = self.config.action_space
        self.observation_space = self.config.observation_space
        self._w3 = self.config.action_mode == "w3"
        self._episode_steps = self.config.episode_steps
        self._sensing = self.config.sensing
        self._w3_step = None  # the core's compiled w3 step, made on the first (compiling it then)
        self._obs = core.obs[index]
        self._renderer = None
        self._warned_after_end = False

    def __getstate__(self) -> dict:
        """Pickle and deepcopy without the cached views of the core's rows (they would come back as copies)
        and without the renderer."""
        state = dict(self.__dict__)
        del state["_obs"]
        state["_w3_step"] = None
        state["_renderer"] = None  # pygame surfaces do not pickle; a copy draws with a new renderer
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._obs = self.core.obs[self.index]

    def __getattr__(self, name: str):
        """The config's fields and derived values (``env.frame_skip``, ``env.step_time``, ...) read through."""
        if name != "config" and "config" in self.__dict__ and hasattr(self.config, name):
            return getattr(self.config, name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    @property
    def observation_mode(self) -> str:
        """The observation layout's name ("measured", "load_cell", "full"; "scenario" in pid_gains mode)."""
        return self.config.layout

    @property
    def scenario(self) -> scenarios.Scenario | None:
        """The current episode's scenario (None before the first reset)."""
        return self.core.scenarios[self.index]

    @property
    def np_random(self) -> np.random.Generator:
        """This env's scenario generator (shared with the core, so a vector env's env i draws from it too)."""
        core, i = self.core, self.index
        if core.rngs[i] is None:
            core.rngs[i], core.seeds[i] = seeding.np_random()
        return core.rngs[i]

    @np_random.setter
    def np_random(self, value: np.random.Generator) -> None:
        self.core.rngs[self.index], self.core.seeds[self.index] = value, -1

    @property
    def np_random_seed(self) -> int:
        """The seed of :attr:`np_random` (-1 if a generator was set directly), as Gymnasium's Env gives it."""
        self.np_random  # noqa: B018  (makes a seeded generator if there is none)
        return self.core.seeds[self.index]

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
        """Normalised action in [-1, 1]^3 -> PID gains (f1 (P), f2 (D) [s], f3 (I) [1/s]) on the gain box."""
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
        """Physical values of (a batch of) this env's observations, by key (pour_env/observations.py)."""
        return decode_observation(obs, self.config.layout)

    # Gymnasium API ------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.core.rngs[self.index], self.core.seeds[self.index] = self._np_random, self._np_random_seed
            self.core.seed_sensors([self.index], [seed])
        i = self.index
        self.core.start([i], [self.config.draw_scenario(self.np_random, options)])
        self._warned_after_end = False
        if self.render_mode == "human":
            self.render()
        return self._obs.copy(), self.core.info_dicts([i])[0]

    def step(self, action):
        core, i = self.core, self.index
        if core.scenarios[i] is None:
            raise RuntimeError("call reset() before step()")
        if core.done[i]:
            return self._step_after_end(action)
        if self._w3:
            if self._w3_step is None:
                self._w3_step = core.w3_stepper(i)
            step = self._w3_step(_check_w3_action(action))
            steps = core.steps
            steps[i] += 1
            if self._sensing:
                core.sense(i)
            terminated = step[1]
            if terminated:
                core.done[i] = True  # cleared by the next reset
            truncated = not terminated and int(steps[i]) >= self._episode_steps
            if self.render_mode == "human":
                self.render()
            return self._obs.copy(), step[2], terminated, truncated, info_dict(step)
        a = _check_action(action, self.action_space.shape)  # pid_gains: one step is the whole episode
        summary = core.rollout_gains(self.action_to_gains(np.clip(a, -1.0, 1.0)), envs=(i,))
        core.done[i] = True
        if self.render_mode == "human":
            self.render()
        return self._obs.copy(), float(summary[0, task.S_RETURN]), True, False, core.info_dicts([i], summary=True)[0]

    def _step_after_end(self, action):
        """A step after ``terminated``: Gymnasium's convention (CartPole's): warn once, and return the last
        observation with reward 0 and terminated again; nothing is simulated, no term is charged."""
        core, i = self.core, self.index
        (_check_w3_action if self._w3 else lambda a: _check_action(a, self.action_space.shape))(action)
        if not self._warned_after_end:
            gym.logger.warn(
                "You are calling 'step()' even though this environment has already returned terminated = True. "
                "You should always call 'reset()' once you receive 'terminated = True': this step does nothing "
                "and returns reward 0."
            )
            self._warned_after_end = True
        core.terms[i] = 0.0
        return self._obs.copy(), 0.0, True, False, core.info_dicts([i])[0]

    @property
    def state(self) -> np.ndarray:
        """The simulator's state row (a copy; layout in pour_env/sim.py), SI units."""
        return self.core.X[self.index].copy()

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
        core, i = self.core, self.index
        return self._renderer.draw(
            core.X[i], self.scenario.target_mass, float(core.poured()[i]), bool(core.outflowing[i]),
            float(core.E[i, task.E_TIME]),
        )  # fmt: skip

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


_SIGNATURE = inspect.Signature(
    [
        inspect.Parameter("self", inspect.Parameter.POSITIONAL_OR_KEYWORD),
        *PourConfig.parameters(),
        inspect.Parameter(
            "render_mode", inspect.Parameter.POSITIONAL_OR_KEYWORD, default=None, annotation="str | None"
        ),
        inspect.Parameter(
            "config", inspect.Parameter.POSITIONAL_OR_KEYWORD, default=None, annotation="PourConfig | None"
        ),
    ]
)
PourEnv.__init__.__signature__ = _SIGNATURE


def real_array(values, shape, what: str = "action") -> np.ndarray:
    """``values`` as a float64 array; ValueError unless they are real numbers (ints or floats: not booleans,
    strings, complex numbers, dates or objects such as Decimal)."""
    try:
        a = np.asarray(values)
    except (TypeError, ValueError):
        a = np.asarray(None)  # ragged: reported as not numeric below
    if a.dtype.kind not in "iuf":
        raise ValueError(f"{what} {values!r} not numeric (dtype {a.dtype}): expected real numbers of shape {shape}")
    return a.astype(np.float64)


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
    a = real_array(action, shape)
    if a.shape != shape:
        if not (a.ndim == 0 and shape == (1,)):
            raise ValueError(f"action has shape {a.shape}; expected {shape}")
        a = a.reshape(shape)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action {a.tolist()} contains NaN or inf")
    return a


__all__ = ["PourEnv", "PourConfig", "decode_observation", "W3_RANGE", "GAIN_LOW", "GAIN_HIGH", "PAPER_GAINS"]

"""PourCore: the batched arrays of N Pour-v0 envs and the only caller of the task kernels.

The scalar env (one row), the vector env, the SB3 adapter and the evaluation are thin
adapters over a core: it resets rows (one compiled call for every env that restarts),
steps, rolls out pid_gains episodes, and builds ``info`` with the keys of :data:`INFO`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import numpy as np

from pour_env import lanes, observations, sim, task
from pour_env.config import PourConfig
from pour_env.control import W3_RANGE
from pour_env.model import I_HS0, I_MP0
from pour_env.params import poured_mass
from pour_env.scenarios import Scenario

PARALLEL_MIN_ENVS = 64
"""From this many envs on, the kernels run on all cores (numba prange); below, one thread is faster."""

STATUS_NAMES = ("running", "success", "overpour", "out_of_domain")
"""``info["status"]`` by the kernels' status code (task.RUNNING, SUCCESS, OVERPOUR, OUT_OF_DOMAIN)."""
_STATUS_ARRAY = np.array(STATUS_NAMES)

INFO = {
    "poured_mass": (float, "kg", "liquid poured so far, eq. (1)"),
    "target_mass": (float, "kg", "the scenario's target"),
    "h_s": (float, "m", "equivalent liquid level"),
    "eta": (float, "rad", "surface angle to the tank bottom, q_l - q_t"),
    "q_l": (float, "rad", "surface tilt (sloshing angle)"),
    "outflowing": (bool, "-", "liquid poured during the last step (at reset: eta rising with the surface at the rim)"),
    "time": (float, "s", "elapsed episode time"),
    "status": (str, "-", "running, success, overpour or out_of_domain"),
    "is_success": (bool, "-", "the pour is over: settled for settle_time, within the mass tolerance"),
    "settled_time": (float, "s", "how long the settled conditions have held without a break"),
    "overpour": (bool, "-", "the episode ended by pouring beyond the tolerance"),
    "out_of_domain": (bool, "-", "the state left the model's domain (restored to the last valid one)"),
    "cost": (float, "-", "constrained RL's step cost: [abs(q_l) > q_l_limit] + [over-pour or out of domain]"),
    "reward_terms": (
        dict,
        "-",
        "the step's reward terms (mass, excess, slosh, time, success, failure, return; floats)",
    ),
}
"""Every adapter's ``info`` entries: key -> (Python type per env, unit, meaning). Vector envs hold one array
per key (``reward_terms``: a dict of arrays)."""
SUMMARY_INFO = {
    "episode_return": (float, "-", "the episode's return"),
    "steps": (int, "-", "agent steps the episode lasted"),
    "episode_time": (float, "s", "the episode's length"),
    "final_poured_mass": (float, "kg", "poured mass at the episode's end"),
    "q_l_abs_max": (float, "rad", "largest abs(q_l)"),
    "control_effort": (float, "N^2 m^2 s", "int u3^2 dt"),
    "outflow_interruptions": (int, "-", "how often outflow stopped and restarted"),
    "eta_dot_min": (float, "rad/s", "smallest d(eta)/dt"),
    "success": (bool, "-", "the episode ended in success"),
    "episode_reward_terms": (dict, "-", "each reward term's episode sum"),
    "gains": (np.ndarray, "-, s, 1/s", "the PID gains (f1 (P), f2 (D), f3 (I)) the action selected"),
}
"""Added to ``info`` by a pid_gains step (one step = one whole episode under the sampled PID)."""


class _CompiledStep(functools.partial):
    """A compiled step bound to a core's row; it holds this process's kernel references, so it pickles as the core
    and row it steps and is rebuilt from them."""

    def __reduce__(self):
        return PourCore.w3_stepper, (self.core, self.row)


class PourCore:
    """N envs of one :class:`PourConfig`: state X, controller K, plant P, nominal model Pc, task row T,
    episode row E (time, previous action), reward terms, status and observations, one row per env."""

    def __init__(self, config: PourConfig, n: int = 1):
        self.config = config
        self.n = n
        self.X = np.zeros((n, sim.N_STATE))
        self.K = np.zeros((n, sim.N_CTRL))
        self.P = np.tile(config.params.as_array(), (n, 1))
        self.Pc = self.P.copy()
        self.T = np.tile(config.task_row, (n, 1))
        self.E = np.zeros((n, task.N_EPISODE))
        self.terms = np.zeros((n, task.N_TERMS))
        self.status = np.zeros(n, dtype=np.int64)
        self.outflowing = np.zeros(n, dtype=bool)
        self.obs = np.zeros((n,) + config.observation_space.shape, dtype=np.float32)
        """What each env's agent observes (through the sensors when ``config.sensing``)."""
        self.sensors = Sensors(config, n) if config.sensing else None
        self._kernel_obs = self.obs if self.sensors is None else np.zeros_like(self.obs)
        """The observations the kernels write: the true values (the agent's, when there are no sensors)."""
        self.summaries = np.zeros((n, task.N_SUMMARY))
        """The pid_gains rollout summary of each env's current episode (task.S_* columns), valid where
        ``rolled_out``."""
        self.rolled_out = np.zeros(n, dtype=bool)
        self.steps = np.zeros(n, dtype=np.int64)
        """Agent steps of each env since its reset (the vector envs' time limit counts them)."""
        self.done = np.zeros(n, dtype=bool)
        """Whether each env's episode ended at its last step (the vector env's NEXT_STEP autoreset)."""
        self.seeds: list[int | None] = [None] * n
        """The seed each env's generator was made from (None: unseeded)."""
        self.scenarios: list[Scenario | None] = [None] * n
        self.rngs: list[np.random.Generator | None] = [None] * n
        """Env i's scenario generator (the scalar env's np_random, or the vector env's i-th)."""
        self.parallel = n >= PARALLEL_MIN_ENVS
        self._obs_args = (config.obs_code, *config.obs_arrays)
        self._rows: list[tuple | None] = [None] * n
        self._lanes = lanes.lanes_new()
        """The lane set of the one-thread kernels."""
        self._step_ref: tuple[int, int] | None = None
        """task.step_w3_range's reference in this process (made on the first threaded w3 step)."""

    def __getstate__(self) -> dict:
        """Pickle and deepcopy without the cached row views (they would come back as copies, not views) and the
        kernel reference (valid only in this process)."""
        return {**self.__dict__, "_rows": [None] * self.n, "_step_ref": None}

    def _w3_args(self, actions: np.ndarray) -> tuple:
        """task.step_w3_range's arguments for every env, without the lane set (actions: normalised, shape (n,))."""
        return (
            actions, self.X, self.K, self.P, self.Pc, self.T, self.E, self.terms, self.status, self._kernel_obs,
            *self._obs_args, *W3_RANGE,
        )  # fmt: skip

    def rows(self, i: int) -> tuple[np.ndarray, ...]:
        """Views of env i's rows (X, K, P, Pc, T, E, terms, status, outflowing, obs) as 1-row arrays, for the
        scalar kernels (made once per env: the arrays are never reallocated)."""
        views = self._rows[i]
        if views is None:
            r = slice(i, i + 1)
            arrays = (self.X, self.K, self.P, self.Pc, self.T, self.E, self.terms, self.status, self.outflowing)
            views = self._rows[i] = tuple(a[r] for a in (*arrays, self._kernel_obs))
        return views

    # Resets ---------------------------------------------------------------------------------
    def reset(self, envs, options: dict | None = None) -> None:
        """Draw the next scenario of each env in ``envs`` (from its own generator) and start it, in one
        compiled call for all of them."""
        envs = np.asarray(envs, dtype=np.int64).reshape(-1)
        if envs.size == 0:
            return
        drawn = [self.config.draw_scenario(self.rngs[i], options) for i in envs]
        self.start(envs, drawn)

    def start(self, envs, drawn: list[Scenario]) -> None:
        """Start env envs[j] on scenario drawn[j]."""
        envs = np.asarray(envs, dtype=np.int64).reshape(-1)
        first = drawn[0]
        if all(s is first for s in drawn):  # the fixed scenario: one row for all
            R, src = first.reset_row[None, :], np.zeros(len(envs), dtype=np.int64)
        else:
            R, src = np.stack([s.reset_row for s in drawn]), np.arange(len(envs), dtype=np.int64)
        for i, s in zip(envs, drawn):
            self.scenarios[i] = s
        self.steps[envs] = 0
        self.done[envs] = False
        self.rolled_out[envs] = False
        task.reset_rows(
            envs, src, R, self.X, self.K, self.P, self.Pc, self.T, self.E, self.terms, self.status, self.outflowing,
            self._kernel_obs, *self._obs_args,
        )  # fmt: skip
        if self.sensors is not None:
            self.sensors.restart(envs, self)

    # Steps ----------------------------------------------------------------------------------
    def step_w3(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One w3-mode agent step of every env (actions: normalised, shape (n,)): (rewards, terminated)."""
        actions = np.ascontiguousarray(actions, dtype=np.float64)  # the one type the step's reference is made for
        h_before = self.X[:, sim.HS].copy()
        w3_args, refs = self._w3_args(actions), (task.advance_ref(), task.lanes_ref())
        whole = (*w3_args, sim.ROW0, self.n, self._lanes, *refs)  # step_w3_range's arguments for every env
        if not self.parallel:
            task.step_w3_range(*whole)
        else:
            if self._step_ref is None:
                self._step_ref = lanes.compiled_ref(task.step_w3_range, *whole)
            task.step_w3_parallel(self._step_ref, *w3_args, *refs)
        self.outflowing[:] = self.X[:, sim.HS] < h_before
        self.steps += 1
        if self.sensors is not None:
            self.sensors.read(slice(None), self)
        return self.terms.sum(axis=1), self.terminated()

    def terminated(self) -> np.ndarray:
        """Whether each env's episode ended at its last step: over-pour, out of domain, or a success when
        ``terminate_on_success``."""
        return task.episode_ends(self.status, self.T[:, task.T_TERMINATE_SUCCESS])

    def sense(self, i: int) -> None:
        """Env i's observation through its sensors, after a step of its own (the scalar env's)."""
        self.sensors.read(slice(i, i + 1), self)

    def seed_sensors(self, envs, seeds: list[int | None]) -> None:
        """Seed env envs[j]'s sensor noise from seeds[j] (None: unseeded), apart from its scenario draws."""
        if self.sensors is not None:
            for i, seed in zip(envs, seeds):
                self.sensors.rngs[i] = np.random.default_rng(None if seed is None else [seed, SENSOR_STREAM])

    def w3_stepper(self, i: int) -> Callable[[float], tuple]:
        """Env i's w3 step as one compiled call of its action (the scalar env's hot path; pickled, it is rebuilt in
        the process that loads it): returns
        task.step_w3_single's tuple (status, reward, poured_mass, target_mass, h_s, eta, q_l, time, outflowing,
        the reward terms)."""
        step = _CompiledStep(task.step_w3_single, *self.rows(i), *self._obs_args, *W3_RANGE, task.advance_ref())
        step.core, step.row = self, i
        return step

    def rollout_gains(self, gains: np.ndarray, envs=None) -> np.ndarray:
        """Run each env's (or each of ``envs``') scenario to its end under the sampled PID with gains[j] = (f1, f2,
        f3); returns the summary rows (also in ``self.summaries``)."""
        cfg = self.config
        if envs is None:
            rows = (self.X, self.K, self.P, self.Pc, self.T)
            self.K[:, sim.K_F1 : sim.K_F3 + 1] = gains
            summaries = task.rollout_pid_batch(
                *rows, cfg.episode_steps, *W3_RANGE, task.advance_ref(), task.lanes_ref()
            )
            sel = slice(None)
        else:  # one env: the serial kernel on views of its rows
            (i,) = envs
            X, K, P, Pc, T = self.rows(i)[:5]
            K[0, sim.K_F1 : sim.K_F3 + 1] = gains
            summaries = task.rollout_pid(X, K, P, Pc, T, cfg.episode_steps, *W3_RANGE, task.advance_ref())[None, :]
            sel = slice(i, i + 1)
        self.status[sel] = summaries[:, task.S_STATUS].astype(np.int64)
        self.E[sel, task.E_TIME] = summaries[:, task.S_STEPS] * cfg.step_time
        self.terms[sel] = summaries[:, task.S_TERMS : task.S_TERMS + task.N_TERMS]
        self.outflowing[sel] = False
        for i in range(self.n)[sel]:
            task.observe(self.X, i, self.K, self.P, self.Pc, self.T, self.E, *self._obs_args, self._kernel_obs[i])
        self.summaries[sel] = summaries
        self.rolled_out[sel] = True
        return summaries

    # Readings -------------------------------------------------------------------------------
    @property
    def targets(self) -> np.ndarray:
        """Each env's target mass [kg] (a view of the task rows)."""
        return self.T[:, task.T_TARGET]

    def poured(self) -> np.ndarray:
        """Poured mass of every env [kg], eq. (1)."""
        return poured_mass.py_func(self.X[:, sim.HS], self.P[:, I_MP0], self.P[:, I_HS0])

    def scenario_observations(self, layout: str = "scenario") -> np.ndarray:
        """Each env's scenario as pid_gains mode observes it in ``layout`` (n x entries, float32)."""
        arrays = observations.arrays(layout)
        out = np.zeros((self.n, len(arrays[0])), dtype=np.float32)
        code = observations.CODES[layout]
        for i in range(self.n):
            task.observe(self.X, i, self.K, self.P, self.Pc, self.T, self.E, code, *arrays, out[i])
        return out

    def info_arrays(self) -> dict[str, Any]:
        """The :data:`INFO` entries of every env as arrays (``reward_terms``: a dict of arrays)."""
        status = self.status
        c = task.info_columns(self.X, self.P, self.T, self.E, status)
        terms = self.terms.T.copy()
        return {
            "poured_mass": c[task.INFO_POURED],
            "target_mass": c[task.INFO_TARGET],
            "h_s": c[task.INFO_HS],
            "eta": c[task.INFO_ETA],
            "q_l": c[task.INFO_QL],
            "outflowing": self.outflowing.copy(),
            "time": c[task.INFO_TIME],
            "status": _STATUS_ARRAY[status],
            "is_success": status == task.SUCCESS,
            "settled_time": c[task.INFO_SETTLED],
            "overpour": status == task.OVERPOUR,
            "out_of_domain": status == task.OUT_OF_DOMAIN,
            "cost": c[task.INFO_COST],
            "reward_terms": dict(zip(task.TERM_NAMES, terms)),
        }

    def summary_arrays(self, step_time: float) -> dict[str, Any]:
        """The :data:`SUMMARY_INFO` entries of each env's pid_gains rollout, one array per key (valid where
        ``rolled_out``)."""
        s = self.summaries
        return {
            "episode_return": s[:, task.S_RETURN].copy(),
            "steps": s[:, task.S_STEPS].astype(np.int64),
            "episode_time": s[:, task.S_STEPS] * step_time,
            "final_poured_mass": s[:, task.S_POURED].copy(),
            "q_l_abs_max": s[:, task.S_QL_MAX].copy(),
            "control_effort": s[:, task.S_EFFORT].copy(),
            "outflow_interruptions": s[:, task.S_INTERRUPTIONS].astype(np.int64),
            "eta_dot_min": s[:, task.S_ETA_DOT_MIN].copy(),
            "success": s[:, task.S_STATUS] == task.SUCCESS,
            "episode_reward_terms": {name: s[:, task.S_TERMS + k].copy() for k, name in enumerate(task.TERM_NAMES)},
            "gains": self.K[:, sim.K_F1 : sim.K_F3 + 1].copy(),
        }

    def info_dicts(self, envs=None, summary: bool = False) -> list[dict[str, Any]]:
        """Per-env info dicts (Python types, as :data:`INFO` lists them) of ``envs`` (default: all), with
        the pid_gains summary when ``summary``."""
        arrays = self.info_arrays()
        envs = range(self.n) if envs is None else envs
        infos = [_item(arrays, i) for i in envs]
        if summary and self.rolled_out.any():
            summaries = self.summary_arrays(self.config.step_time)
            for info, i in zip(infos, envs):
                if self.rolled_out[i]:
                    info.update(_item(summaries, i))
        return infos


def info_dict(step: tuple) -> dict[str, Any]:
    """One env's :data:`INFO` entries from :meth:`PourCore.w3_stepper`'s tuple (the scalar env's fast path;
    the keys are INFO's, which a test holds against every adapter)."""
    status = step[0]
    return {
        "poured_mass": step[3],
        "target_mass": step[4],
        "h_s": step[5],
        "eta": step[6],
        "q_l": step[7],
        "outflowing": step[9],
        "time": step[8],
        "status": STATUS_NAMES[status],
        "is_success": status == task.SUCCESS,
        "settled_time": step[10],
        "overpour": status == task.OVERPOUR,
        "out_of_domain": status == task.OUT_OF_DOMAIN,
        "cost": step[11],
        "reward_terms": {
            "mass": step[12],
            "excess": step[13],
            "slosh": step[14],
            "time": step[15],
            "success": step[16],
            "failure": step[17],
            "return": step[18],
        },  # task.TERM_NAMES, spelled out: this dict is built at every scalar step
    }


SENSOR_STREAM = 0x5E115
"""Mixed into the seeds of the sensor noise's generator, so its stream differs from the scenario draws'."""
_RELATIVE = {"poured_mass": I_MP0, "h_s": I_HS0}
"""Channels whose entries are fractions of the nominal model's column (poured mass / m_p0, h_s / h_s0)."""


class Sensors:
    """The sensors between the true observations and the agent (``sensor_noise``, ``sensor_delay``): each
    measured entry shows its channel's value ``delay`` agent steps ago plus Gaussian noise drawn per channel
    (entries that read one channel share it, with their gain), clipped to the entry's bounds."""

    def __init__(self, config: PourConfig, n: int):
        entries = observations.layout(config.layout)
        self.cols = np.array([j for j, e in enumerate(entries) if e.sensor], dtype=np.int64)
        measured = [entries[j] for j in self.cols]
        self.channel = np.array([list(observations.CHANNELS).index(e.channel) for e in measured], dtype=np.int64)
        """Each measured entry's channel (position in observations.CHANNELS: every env draws noise for all of
        them at every step, so an env's noise depends on its seed alone, not on the layout or the batch)."""
        self.std_physical = np.array([config.sensor_noise.get(e.sensor, 0.0) for e in measured])
        self.gain = np.array([e.gain / e.scale for e in measured])
        self.relative = [(k, _RELATIVE.get(e.channel)) for k, e in enumerate(measured)]
        self.delay = np.array([config.sensor_delay[e.sensor] // config.frame_skip for e in measured], dtype=np.int64)
        """Each measured entry's delay [agent steps]."""
        self.length = int(self.delay.max()) + 1
        self.buffer = np.zeros((self.length, n, len(self.cols)), dtype=np.float32)
        self.std = np.zeros((n, len(self.cols)))
        """Each env's noise per measured entry in the entry's unit (signed by its gain)."""
        _, low, high = config.obs_arrays
        self.low, self.high = low[self.cols], high[self.cols]
        self.noisy = bool(self.std_physical.any())
        self.rngs = [np.random.default_rng() for _ in range(n)]
        """Each env's noise generator (``PourCore.seed_sensors``)."""

    def restart(self, envs: np.ndarray, core: PourCore) -> None:
        """Envs ``envs`` start an episode: the delay line holds their first reading, their noise scales follow
        their scenario (the load cell and the level are fractions of its nominal m_p0 and h_s0)."""
        true = core._kernel_obs[envs][:, self.cols]
        self.buffer[:, envs] = true[None]
        std = np.tile(self.std_physical * self.gain, (len(envs), 1))
        for k, column in self.relative:
            if column is not None:
                std[:, k] /= core.Pc[envs, column]
        self.std[envs] = std
        self.read(envs, core, write=False)

    def read(self, envs, core: PourCore, write: bool = True) -> None:
        """The agent's observation of ``envs`` (an index array or a slice) from their true one after a step."""
        true = core._kernel_obs[envs]
        rows = np.arange(core.n)[envs]
        steps = core.steps[rows]
        if write:
            self.buffer[steps % self.length, rows] = true[:, self.cols]
        if self.length > 1:
            slot = (steps[:, None] - self.delay[None, :]) % self.length
            seen = self.buffer[slot, rows[:, None], np.arange(len(self.cols))[None, :]].astype(np.float64)
        else:
            seen = true[:, self.cols].astype(np.float64)
        if self.noisy:
            z = np.array([self.rngs[i].standard_normal(len(observations.CHANNELS)) for i in rows])
            seen += z[:, self.channel] * self.std[rows]
        out = true.copy()
        out[:, self.cols] = np.clip(seen, self.low, self.high)
        core.obs[rows] = out


def _item(arrays: dict, i: int) -> dict[str, Any]:
    out = {}
    for k, v in arrays.items():
        if isinstance(v, dict):
            out[k] = {n: a[i].item() for n, a in v.items()}
        elif v.ndim > 1:
            out[k] = v[i].copy()
        else:
            out[k] = v[i].item()
    return out

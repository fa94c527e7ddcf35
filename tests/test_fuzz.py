"""Property-based tests of Pour-v0's invariants (issue 8, items 1 and 2).

Hypothesis draws valid plants (Table 1 values scaled by up to 2^+-1.5), scenarios
(every scenario key, with the extremes of the initial rates), env arguments (both
action modes, every observation mode, control period, substeps, frame skip, every
reward weight, tolerance) and action sequences (uniform noise beyond the box,
bang-bang at any period, constant extremes and interior constants). After every
step of the scalar env, the batched vector env (including its threaded path at
N >= 64) and pid_gains episodes:

* observations are float32, finite and inside the declared space; rewards and every
  numeric info entry are finite;
* h_s never rises within an episode and stays >= 0; liquid left + poured = initial
  liquid to rounding; the poured mass never decreases;
* the reward equals the sum of ``info["reward_terms"]``; the success and failure
  terms appear exactly on the steps that end that way; the penalty terms are <= 0;
* the status flags are exclusive and ``terminated`` is exactly "status != running";
* after every step the state lies in the model's domain (task.in_domain), since a
  step that leaves it is undone and flagged.

Profiles are derandomised and database-free, so CI runs the same examples every
time. Cases that fuzzing shrank to are kept below as regression tests.
"""

import inspect
import math
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, assume, event, example, given, note, settings
from hypothesis import strategies as st

from pour_env import observations, scenarios, sim, task
from pour_env.core import PARALLEL_MIN_ENVS
from pour_env.env import PourEnv
from pour_env.params import PAPER, PourParams
from pour_env.vector import PourVectorEnv

FIELDS = PourParams.field_names()
WEIGHTS = tuple(n for n in inspect.signature(PourEnv).parameters if n.startswith("w_"))
"""The reward weights the env takes now (read from its signature, so new terms are fuzzed too)."""
OBS_MODES = ("measured", "load_cell", "full")
GAINS_LAYOUTS = observations.GAINS_LAYOUTS
STATUS_FLAGS = ("is_success", "out_of_domain")
REL = 1e-12  # "to rounding" for sums of a handful of doubles


def fuzz(n: int):
    """Deterministic, database-free hypothesis settings with ``n`` examples."""
    return settings(
        max_examples=n,
        deadline=None,
        derandomize=True,
        database=None,
        print_blob=True,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
    )


# Strategies ----------------------------------------------------------------------------


@st.composite
def plants(draw) -> PourParams:
    """A valid plant: a random subset of Table 1 scaled by 2^u, u in [-1.5, 1.5]; c may be 0.

    h_s0 is set per scenario (reset options), so it is not drawn here."""
    scale = draw(
        st.dictionaries(st.sampled_from([f for f in FIELDS if f != "h_s0"]), st.floats(-1.5, 1.5), max_size=len(FIELDS))
    )
    v = {f: getattr(PAPER, f) * 2.0 ** scale.get(f, 0.0) for f in FIELDS}
    if draw(st.booleans()) and draw(st.booleans()):
        v["c"] = 0.0
    v["lc1"], v["lc2"] = min(v["lc1"], v["l1"]), min(v["lc2"], v["l2"])
    v["h_s0"] = min(PAPER.h_s0, 0.9 * v["h_t"])
    return PourParams(**v)


rates = st.one_of(st.floats(-1.0, 1.0), st.sampled_from([-5.0, 5.0, 0.0]))


@st.composite
def scenario_options(draw, plant: PourParams) -> dict:
    """reset(options) for a feasible scenario on ``plant``: every key, the target a fraction of the liquid."""
    h_s0 = draw(st.floats(0.3, 0.95)) * plant.h_t
    opts = {
        "h_s0": h_s0,
        "c_scale": draw(st.floats(0.0, 3.0)),
        "m_t_scale": draw(st.floats(0.5, 2.0)),
        "R_scale": draw(st.floats(0.6, 1.6)),
        "dq_t0": draw(rates),
        "dq_l0": draw(rates),
    }
    liquid = plant.m_p0 * h_s0 / plant.h_s0 * min(1.0, opts["R_scale"])
    opts["target_mass"] = max(draw(st.floats(0.02, 0.9)) * 0.95 * liquid, 1e-3)
    assume(opts["target_mass"] < 0.95 * liquid)
    return opts


@st.composite
def env_kwargs(draw, action_mode: str) -> dict:
    kw = {
        "action_mode": action_mode,
        "observation": draw(st.sampled_from(OBS_MODES if action_mode == "w3" else GAINS_LAYOUTS)),
        "settle_time": draw(st.sampled_from([0.0, 0.05, 1.0])),
        "terminate_on_success": draw(st.booleans()),
        "control_period": draw(st.sampled_from([0.002, 0.005, 0.01, 0.02, 0.05, 0.1])),
        "n_substeps": draw(st.integers(1, 3)),
        "frame_skip": draw(st.integers(1, 5)),
        "mass_tolerance": draw(st.sampled_from([0.005, 0.05, 1.0])),
        "q_l_ref": draw(st.sampled_from([1e-3, 0.05, 1.0])),
        "episode_time": draw(st.sampled_from([0.5, 2.0, 15.0] if action_mode == "w3" else [0.2, 1.0, 3.0])),
    }
    for w in WEIGHTS:
        kw[w] = draw(st.one_of(st.just(None), st.floats(0.0, 100.0)))
    return {k: v for k, v in kw.items() if v is not None}


@st.composite
def w3_actions(draw, max_len: int = 120) -> list[float]:
    """Action sequences: noise beyond [-1, 1], bang-bang (any period and phase), constants (extremes or not)."""
    n = draw(st.integers(1, max_len))
    kind = draw(st.sampled_from(["bang", "const", "noise"]))
    if kind == "const":
        a = draw(st.one_of(st.sampled_from([-1.0, 1.0]), st.floats(-1.0, 1.0)))
        return [a] * n
    if kind == "bang":
        period, phase = draw(st.integers(1, 40)), draw(st.integers(0, 40))
        lo, hi = draw(st.sampled_from([(-1.0, 1.0), (-1.0, 0.0), (-3.0, 3.0)]))
        return [hi if ((k + phase) // period) % 2 else lo for k in range(n)]
    return draw(st.lists(st.floats(-2.0, 2.0), min_size=n, max_size=n))


gain_actions = st.lists(st.one_of(st.sampled_from([-1.0, 1.0]), st.floats(-1.5, 1.5)), min_size=3, max_size=3)


# Invariant checks ----------------------------------------------------------------------


def assert_finite_info(info: dict, where: str) -> None:
    for k, v in info.items():
        if isinstance(v, dict):
            assert_finite_info(v, f"{where}[{k!r}]")
        elif isinstance(v, (bool, np.bool_, str)):
            continue
        else:
            assert np.all(np.isfinite(np.asarray(v, dtype=np.float64))), f"{where}[{k!r}] = {v!r} is not finite"


def assert_obs_ok(space, obs, where: str) -> None:
    assert isinstance(obs, np.ndarray) and obs.dtype == np.float32, f"{where}: {type(obs)} {obs.dtype}"
    assert obs.shape == space.shape, f"{where}: shape {obs.shape}"
    assert np.all(np.isfinite(obs)), f"{where}: non-finite observation {obs}"
    assert space.contains(obs), f"{where}: observation outside the space {obs}"


def assert_conserved(plant: PourParams, h_s: float, poured: float, where: str) -> None:
    left = plant.liquid_mass(h_s)
    assert abs(left + poured - plant.m_p0) <= 4 * REL * plant.m_p0, (
        f"{where}: left {left!r} + poured {poured!r} != m_p0 {plant.m_p0!r}"
    )


def assert_terms(terms: dict, reward: float, status: str, w: dict, where: str, rel=REL) -> None:
    assert set(terms) == set(task.TERM_NAMES), f"{where}: terms {sorted(terms)}"
    total = sum(terms.values())
    assert math.isclose(reward, total, rel_tol=rel, abs_tol=rel), f"{where}: reward {reward!r} != sum {total!r}"
    for name, v in terms.items():
        assert math.isfinite(v), f"{where}: term {name} = {v}"
        if name != "success":  # the success credit is paid and taken back (see credit())
            assert v <= 0.0, f"{where}: term {name} = {v} has the wrong sign"
    if status != "pid_gains":
        assert abs(terms["success"]) <= w["w_band"] + w["w_success"] + 1e-9, f"{where}: {terms}"
        failed = status in ("overpour", "out_of_domain")
        assert terms["failure"] == (-w["w_failure"] if failed else 0.0), f"{where}: {terms}"


def credit(env: PourEnv, info: dict, w: dict) -> float:
    """The success credit Phi the episode's success terms must add up to after a step (pour_env/task.py):
    w_band + w_success * the settled window's progress while the mass is within the tolerance."""
    cfg = env.config
    if info["status"] in ("overpour", "out_of_domain"):
        return 0.0
    if abs(info["poured_mass"] - info["target_mass"]) > cfg.mass_tolerance:
        return 0.0
    progress = (
        min(info["settled_time"] / cfg.settle_time, 1.0) if cfg.settle_time > 0 else float(info["settled_time"] > 0)
    )
    return w["w_band"] + w["w_success"] * progress


def weights(env: PourEnv) -> dict:
    defaults = {n: p.default for n, p in inspect.signature(PourEnv).parameters.items() if n in WEIGHTS}
    return {**defaults, **getattr(env, "_fuzz_weights", {})}


def make_env(kw: dict) -> PourEnv:
    env = PourEnv(**kw)
    env._fuzz_weights = {k: v for k, v in kw.items() if k in WEIGHTS}
    return env


def in_domain(state: np.ndarray, plant: PourParams) -> bool:
    return bool(task.in_domain(state[None, :], 0, plant.as_array()))


def run_w3_episode(env: PourEnv, opts: dict, actions) -> list[str]:
    """Reset on ``opts``, step through ``actions`` (stopping at the end of the episode), check every
    invariant; returns the statuses seen."""
    obs, info = env.reset(seed=0, options=opts)
    plant = env.scenario.plant
    assert_obs_ok(env.observation_space, obs, "reset")
    assert_finite_info(info, "reset info")
    assert in_domain(env.state, plant), f"initial state outside the model's domain: {env.state}"
    h_prev, poured_prev = info["h_s"], info["poured_mass"]
    assert h_prev == plant.h_s0 and poured_prev == 0.0
    w = weights(env)
    statuses = []
    paid = 0.0
    for k, a in enumerate(actions):
        where = f"step {k} (action {a!r})"
        obs, reward, terminated, truncated, info = env.step(np.array([a], dtype=np.float32))
        statuses.append(info["status"])
        assert_obs_ok(env.observation_space, obs, where)
        assert isinstance(reward, float) and math.isfinite(reward), f"{where}: reward {reward!r}"
        assert_finite_info(info, where)
        assert isinstance(terminated, bool) and truncated is (not terminated and k + 1 >= env.episode_steps)
        ends = info["status"] in ("overpour", "out_of_domain") or (
            info["status"] == "success" and env.config.terminate_on_success
        )
        assert terminated == ends, f"{where}: {info['status']} terminated={terminated}"
        assert sum(bool(info[f]) for f in STATUS_FLAGS) <= 1
        assert info["is_success"] == (info["status"] == "success")
        assert info["out_of_domain"] == (info["status"] == "out_of_domain")
        h, poured = info["h_s"], info["poured_mass"]
        x = env.state
        assert h == x[sim.HS] and info["q_l"] == x[sim.QL] and info["eta"] == x[sim.QL] - x[sim.QT]
        assert 0.0 <= h <= h_prev, f"{where}: h_s went {h_prev!r} -> {h!r}"
        assert poured >= poured_prev, f"{where}: poured mass went {poured_prev!r} -> {poured!r}"
        assert_conserved(plant, h, poured, where)
        assert_terms(info["reward_terms"], reward, info["status"], w, where)
        paid += info["reward_terms"]["success"]
        assert math.isclose(paid, credit(env, info, w), abs_tol=1e-9), f"{where}: credit {paid} != Phi"
        assert in_domain(x, plant), f"{where}: state left the domain without being restored: {x}"
        assert math.isclose(info["time"], (k + 1) * env.step_time, rel_tol=1e-9)
        d = env.decode_observation(obs)
        if env.observation_mode != "measured":
            assert math.isclose(
                d["poured_fraction"], min(max(poured / env.scenario.nominal.m_p0, 0.0), 1.0), rel_tol=1e-6, abs_tol=1e-7
            )
        if env.observation_mode == "full":
            assert math.isclose(d["level_fraction"], h / plant.h_s0, rel_tol=1e-6, abs_tol=1e-7)
        h_prev, poured_prev = h, poured
        if terminated:
            break
    return statuses


# Scalar env, w3 mode ----------------------------------------------------------------------


@st.composite
def w3_cases(draw):
    plant = draw(plants())
    return {
        "params": plant,
        "kwargs": draw(env_kwargs("w3")),
        "options": draw(scenario_options(plant)),
        "actions": draw(w3_actions()),
    }


# Cases kept from fuzzing and the extremes (bang-bang and constant extremes on the paper's plant).
PAPER_OPTS = {"h_s0": PAPER.h_s0, "target_mass": scenarios.PAPER_TARGET_MASS}


@pytest.mark.slow
@fuzz(1500)
@given(case=w3_cases())
@example(case={"params": PAPER, "kwargs": {"observation": "full"}, "options": PAPER_OPTS, "actions": [-1.0] * 200})
@example(case={"params": PAPER, "kwargs": {"observation": "full"}, "options": PAPER_OPTS, "actions": [1.0] * 200})
@example(
    case={
        "params": PAPER,
        "kwargs": {"observation": "load_cell", "mass_tolerance": 1.0},
        "options": {**PAPER_OPTS, "target_mass": 0.05, "dq_t0": -5.0, "dq_l0": 5.0},
        "actions": [1.0 if (k // 7) % 2 else -1.0 for k in range(300)],
    }
)
@example(
    case={
        "params": PAPER,
        "kwargs": {"observation": "full", "control_period": 0.1, "frame_skip": 5},
        "options": {**PAPER_OPTS, "dq_t0": -5.0, "dq_l0": -5.0},
        "actions": [-1.0] * 5,
    }
)
def test_w3_invariants(case):
    note(f"case: {case}")
    env = make_env({**case["kwargs"], "params": case["params"]})
    statuses = run_w3_episode(env, case["options"], case["actions"])
    event(f"episode ended: {statuses[-1]}")
    event(f"steps: {'1' if len(statuses) == 1 else '2-9' if len(statuses) < 10 else '10+'}")


# Scalar env, pid_gains mode -------------------------------------------------------------


@st.composite
def gains_cases(draw):
    plant = draw(plants())
    return {
        "params": plant,
        "kwargs": draw(env_kwargs("pid_gains")),
        "options": draw(scenario_options(plant)),
        "action": draw(gain_actions),
    }


@pytest.mark.slow
@fuzz(500)
@given(case=gains_cases())
@example(
    case={"params": PAPER, "kwargs": {"action_mode": "pid_gains"}, "options": PAPER_OPTS, "action": [1.0, 1.0, 1.0]}
)
@example(
    case={"params": PAPER, "kwargs": {"action_mode": "pid_gains"}, "options": PAPER_OPTS, "action": [-1.0, -1.0, -1.0]}
)
@example(
    case={"params": PAPER, "kwargs": {"action_mode": "pid_gains"}, "options": PAPER_OPTS, "action": [1.0, -1.0, 1.0]}
)
def test_pid_gains_invariants(case):
    note(f"case: {case}")
    env = make_env({**case["kwargs"], "params": case["params"]})
    obs, info = env.reset(seed=0, options=case["options"])
    plant = env.scenario.plant
    assert_obs_ok(env.observation_space, obs, "reset")
    assert in_domain(env.state, plant)
    h0 = env.state[sim.HS]
    obs, reward, terminated, truncated, info = env.step(np.array(case["action"], dtype=np.float32))
    assert_obs_ok(env.observation_space, obs, "step")
    assert isinstance(reward, float) and math.isfinite(reward)
    assert terminated is True and truncated is False
    assert_finite_info(info, "info")
    h = env.state[sim.HS]
    assert 0.0 <= h <= h0
    assert in_domain(env.state, plant)
    assert_conserved(plant, h, info["final_poured_mass"], "pid_gains")
    assert_conserved(plant, info["h_s"], info["poured_mass"], "pid_gains info")
    # episode sums of the per-step terms: equal to the return up to the rounding of ~episode_steps additions
    rel = 1e-12 * max(info["steps"], 1)
    assert_terms(info["reward_terms"], reward, "pid_gains", weights(env), "pid_gains", rel=rel)
    assert math.isclose(reward, info["episode_return"], rel_tol=REL)
    assert 1 <= info["steps"] <= env.episode_steps
    assert (info["steps"] < env.episode_steps) <= (info["status"] != "running")
    assert np.all((info["gains"] >= 0.0) & np.isfinite(info["gains"]))
    event(f"episode ended: {info['status']}")


# Vector env -------------------------------------------------------------------------------


@st.composite
def vector_cases(draw):
    """A vector env with randomised scenarios (ranges drawn inside the valid, feasible region)."""
    plant = draw(plants())
    mode = draw(st.sampled_from(["w3", "w3", "pid_gains"]))
    kw = draw(env_kwargs(mode))
    n = draw(st.sampled_from([1, 2, 5, PARALLEL_MIN_ENVS]))
    h_lo = draw(st.floats(0.3, 0.9)) * plant.h_t
    h_hi = min(h_lo + draw(st.floats(0.0, 0.3)) * plant.h_t, 0.95 * plant.h_t)
    ranges = {"h_s0": (h_lo, h_hi)}
    r_lo = draw(st.floats(0.7, 1.0))
    for key, rng_ in [
        ("c_scale", (0.0, 3.0)),
        ("m_t_scale", (0.5, 2.0)),
        ("R_scale", (r_lo, 1.4)),
        ("dq_t0", (-5.0, 5.0)),
        ("dq_l0", (-5.0, 5.0)),
    ]:
        if draw(st.booleans()):
            ranges[key] = rng_
    liquid = plant.m_p0 * h_lo / plant.h_s0 * r_lo
    ranges["target_mass"] = (max(0.02 * liquid, 1e-3), max(0.9 * liquid, 1.1e-3))
    assume(ranges["target_mass"][1] < 0.95 * liquid)
    max_steps = draw(st.one_of(st.none(), st.integers(1, 30)))
    n_steps = draw(st.integers(1, 60 if mode == "w3" else 3))
    if mode == "w3":
        actions = draw(
            st.lists(w3_actions(max_len=n_steps).map(lambda a: (a * n_steps)[:n_steps]), min_size=1, max_size=3)
        )
    else:
        actions = draw(st.lists(gain_actions, min_size=1, max_size=3))
    return {
        "params": plant,
        "kwargs": kw,
        "randomize": ranges,
        "num_envs": n,
        "max_episode_steps": max_steps,
        "n_steps": n_steps,
        "actions": actions,
    }


@pytest.mark.slow
@fuzz(300)
@given(case=vector_cases())
def test_vector_env_invariants(case):
    note(f"case: {case}")
    kw = {**case["kwargs"], "params": case["params"], "randomize": case["randomize"]}
    n = case["num_envs"]
    venv = PourVectorEnv(n, max_episode_steps=case["max_episode_steps"], **kw)
    w = weights(make_env(kw))
    obs, infos = venv.reset(seed=123)
    assert_obs_ok(venv.observation_space, obs, "reset")
    mode = venv.config.action_mode
    h_prev = infos["h_s"].copy()
    poured_prev = infos["poured_mass"].copy()
    done_prev = np.zeros(n, dtype=bool)
    steps = np.zeros(n, dtype=int)
    rows = case["actions"]
    for k in range(case["n_steps"]):
        # env i follows action sequence i % len(rows)
        if mode == "w3":
            a = np.array([[rows[i % len(rows)][k]] for i in range(n)], dtype=np.float32)
        else:
            a = np.array([rows[i % len(rows)] for i in range(n)], dtype=np.float32)
        obs, rewards, terminated, truncated, infos = venv.step(a)
        where = f"step {k}"
        assert_obs_ok(venv.observation_space, obs, where)
        assert rewards.shape == (n,) and np.all(np.isfinite(rewards)), f"{where}: rewards {rewards}"
        assert terminated.dtype == bool and truncated.dtype == bool
        assert not np.any(terminated & truncated)
        terms = {name: infos["reward_terms"][name] for name in task.TERM_NAMES}
        for key, v in infos.items():
            if key == "status":
                assert set(v) <= {"running", "success", "overpour", "out_of_domain"}, f"{where}: status {v}"
            elif isinstance(v, dict):
                for name, u in v.items():
                    if not name.startswith("_"):
                        assert np.all(np.isfinite(u)), f"{where}: infos[{key!r}][{name!r}] = {u}"
            elif not key.startswith("_"):
                assert np.all(np.isfinite(np.asarray(v, dtype=np.float64))), f"{where}: infos[{key!r}] = {v}"
        for i in range(n):
            plant = venv.scenarios[i].plant
            h, poured = infos["h_s"][i], infos["poured_mass"][i]
            assert_conserved(plant, h, poured, f"{where} env {i}")
            assert in_domain(venv.core.X[i], plant), f"{where} env {i}: state outside the domain"
            t = {name: float(terms[name][i]) for name in task.TERM_NAMES}
            if done_prev[i]:  # NEXT_STEP autoreset: this step restarted env i
                assert rewards[i] == 0.0 and not terminated[i] and not truncated[i]
                assert h == plant.h_s0 and poured == 0.0 and all(v == 0.0 for v in t.values())
                steps[i] = 0
                continue
            steps[i] += 1
            flags = [bool(infos[f][i]) for f in ("is_success", "overpour", "out_of_domain")]
            assert sum(flags) <= 1
            # w3: terminated exactly on over-pour, domain exit or (when it ends episodes) success; pid_gains: every
            # step ends an episode
            ends = flags[1] or flags[2] or (flags[0] and venv.config.terminate_on_success)
            assert terminated[i] == (ends or mode == "pid_gains"), f"{where} env {i}: {flags} {terminated[i]}"
            status = ["success", "overpour", "out_of_domain"][flags.index(True)] if any(flags) else "running"
            if mode == "w3":
                assert 0.0 <= h <= h_prev[i], f"{where} env {i}: h_s went {h_prev[i]!r} -> {h!r}"
                assert poured >= poured_prev[i]
                assert_terms(t, float(rewards[i]), status, w, f"{where} env {i}")
                limit = venv.max_episode_steps  # the case's, or the config's episode_steps when None
                assert truncated[i] == (not terminated[i] and steps[i] >= limit)
            else:
                assert terminated[i] and 0.0 <= h <= plant.h_s0
                assert_terms(
                    t, float(rewards[i]), "pid_gains", w, f"{where} env {i}", rel=1e-12 * venv.config.episode_steps
                )
        h_prev, poured_prev = infos["h_s"].copy(), infos["poured_mass"].copy()
        done_prev = terminated | truncated


# Leaving the model's domain (issue 8, item 2) -------------------------------------------------

TIPPED = {"target_mass": 0.05, "dq_t0": 0.0, "dq_l0": 5.0, "R_scale": 0.5, "h_s0": 0.1}
"""A narrow tank, the liquid thrown towards the lip and the tank driven to the full tilt: the level
falls below 2% of h_s0 and eta towards pi/2, where the model's formulas end. With mass_tolerance 1 kg
(more than this tank holds) over-pouring cannot end the episode first."""


def _drive_out(env, opts, action, n=1500):
    obs, info = env.reset(seed=0, options=opts)
    last_state = env.state
    for k in range(n):
        obs, reward, terminated, truncated, info = env.step(action)
        if terminated:
            return k, last_state, obs, reward, info
        last_state = env.state
    pytest.fail(f"the episode did not end in {n} steps (status {info['status']})")


@pytest.mark.parametrize("observation", OBS_MODES)
def test_tipping_the_tank_past_the_domain_ends_the_episode_with_a_flag(observation):
    env = PourEnv(observation=observation, mass_tolerance=1.0)
    k, last, obs, reward, info = _drive_out(env, TIPPED, np.array([-1.0], np.float32))
    assert info["status"] == "out_of_domain" and info["out_of_domain"] is True and not info["is_success"]
    assert_obs_ok(env.observation_space, obs, "out-of-domain step")
    assert_finite_info(info, "info")
    w = weights(env)  # within the (1 kg) band from the start: the band's credit is taken back at the end
    assert reward == -w["w_failure"] - w["w_band"] and info["reward_terms"]["success"] == -w["w_band"]
    assert_terms(info["reward_terms"], reward, "out_of_domain", w, "out-of-domain step")
    # the state is the last valid one: the step that left the domain is undone
    assert np.array_equal(env.state[: sim.HS + 1], last[: sim.HS + 1])
    assert in_domain(env.state, env.scenario.plant)
    assert_conserved(env.scenario.plant, info["h_s"], info["poured_mass"], "out of domain")


def test_vector_env_flags_the_domain_exit_and_autoresets():
    venv = PourVectorEnv(3, mass_tolerance=1.0)
    venv.reset(seed=0, options=TIPPED)
    a = -np.ones((3, 1), np.float32)
    for _ in range(1500):
        obs, rewards, terminated, truncated, infos = venv.step(a)
        if terminated.any():
            break
    assert terminated.all() and infos["out_of_domain"].all()
    assert np.all(np.isfinite(obs)) and venv.observation_space.contains(obs)
    assert np.all(np.isfinite(rewards))
    obs, rewards, terminated, truncated, infos = venv.step(a)  # NEXT_STEP autoreset
    assert not infos["out_of_domain"].any() and np.all(rewards == 0.0)
    # reset(options) applies to that reset only: the autoreset draws the env's own scenario again
    assert np.all(infos["h_s"] == [s.plant.h_s0 for s in venv.scenarios])


def test_coarse_steps_that_blow_up_are_undone():
    """0.5 s agent steps (control period 0.1 s x 5) from the fastest initial rates: the integrator leaves
    the domain in the first step; the env restores the initial state and flags it."""
    env = PourEnv(observation="full", control_period=0.1, frame_skip=5)
    opts = {"dq_t0": -5.0, "dq_l0": -5.0}
    obs0, _ = env.reset(seed=0, options=opts)
    x0 = env.state
    obs, reward, terminated, truncated, info = env.step(np.array([-1.0], np.float32))
    assert terminated and info["out_of_domain"]
    assert np.array_equal(env.state[: sim.HS + 1], x0[: sim.HS + 1])
    assert_obs_ok(env.observation_space, obs, "step")


@pytest.mark.parametrize("column", [sim.QT, sim.DQT, sim.DQL])
def test_a_state_broken_outside_the_api_ends_the_episode_with_a_finite_observation(column):
    """White-box: corrupt the state row (tank tipped past the formulas' range, or an infinite rate),
    then step. The episode must end flagged, with finite numbers."""
    env = PourEnv(observation="full")
    env.reset(seed=0)
    env.core.X[0, column] = -2.0 if column == sim.QT else math.inf
    obs, reward, terminated, truncated, info = env.step(np.array([0.0], np.float32))
    assert terminated and info["out_of_domain"]
    assert math.isfinite(reward)
    assert_obs_ok(env.observation_space, obs, "step")


def test_a_nan_state_does_not_reach_the_observation():
    env = PourEnv(observation="full")
    env.reset(seed=0)
    env.core.X[0, sim.DQL] = math.nan
    obs, reward, terminated, truncated, info = env.step(np.array([0.0], np.float32))
    assert terminated and info["out_of_domain"]
    assert np.all(np.isfinite(obs)), obs


# Regression tests from fuzzing -----------------------------------------------------------------


@st.composite
def plants_with_level(draw) -> PourParams:
    p = draw(plants())
    return p.replace(h_s0=draw(st.floats(0.3, 0.95)) * p.h_t)


@settings(
    max_examples=100,
    deadline=None,
    derandomize=True,
    database=None,
    phases=[Phase.generate],
    report_multiple_bugs=False,
)  # no shrinking while the bug is known (the shrunk cases are below)
@given(plant=plants_with_level())
def test_reset_runs_the_plant_given_as_params(plant):
    env = PourEnv(params=plant)
    try:
        env.reset(seed=0)
    except ValueError as e:
        assert "target_mass" in str(e), str(e)  # only the paper's default target may not fit a small tank
        return
    assert env.scenario.nominal == plant and env.scenario.plant == plant


# The two cases hypothesis shrank the property above to:


def test_params_h_s0_is_the_initial_level():
    plant = PAPER.replace(h_s0=0.085)
    env = PourEnv(params=plant)
    env.reset(seed=0)
    assert env.scenario.plant.h_s0 == 0.085  # got 0.14
    assert env.scenario.plant.m_p0 == PAPER.m_p0  # got 2.744 * 0.14 / 0.085 = 4.52 kg


def test_a_short_tank_can_be_reset():
    plant = PAPER.replace(h_t=0.085, h_s0=0.0425)  # a valid PourParams
    env = PourEnv(params=plant)
    env.reset(seed=0)  # ValueError: PourParams.h_s0 = 0.14: must satisfy 0 < h_s0 < h_t = 0.085 [m]
    assert env.scenario.plant == plant


@pytest.mark.parametrize("key", ["c_scale", "target_mass"])
def test_infinite_randomisation_bound_is_rejected_at_construction(key):
    with pytest.raises(ValueError, match=key):
        env = PourEnv(randomize={key: (0.2, math.inf)})
        env.reset(seed=0)


# Bad input gets a clear error (issue 8, item 3): fuzzed ---------------------------------------

nonfinite = st.sampled_from([math.nan, math.inf, -math.inf])
ENV_PARAMS = set(inspect.signature(PourEnv).parameters) | {"num_envs", "max_episode_steps"}
identifiers = st.text("abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=12).filter(
    lambda s: s.isidentifier() and s not in ENV_PARAMS
)


@fuzz(150)
@given(mode=st.sampled_from(["w3", "pid_gains"]), data=st.data())
def test_nonfinite_or_misshaped_actions_raise_value_error(mode, data):
    env = PourEnv(action_mode=mode)
    env.reset(seed=0)
    good = env.action_space.shape
    shape = data.draw(st.one_of(st.just(good), st.lists(st.integers(0, 3), max_size=3).map(tuple)), label="shape")
    a = np.asarray(
        data.draw(st.lists(st.floats(-2, 2), min_size=int(np.prod(shape)), max_size=int(np.prod(shape)))),
        dtype=np.float64,
    ).reshape(shape)
    valid_shape = shape == good or (mode == "w3" and shape == ())
    bad_entry = a.size > 0 and data.draw(st.booleans(), label="put a non-finite entry")
    if bad_entry:
        a.flat[data.draw(st.integers(0, a.size - 1))] = data.draw(nonfinite)
    if valid_shape and not bad_entry:
        env.step(a)
        return
    with pytest.raises(ValueError, match="NaN or inf" if valid_shape else "shape"):
        env.step(a.astype(data.draw(st.sampled_from([np.float32, np.float64]))))


@fuzz(60)
@given(n=st.integers(1, 4), mode=st.sampled_from(["w3", "pid_gains"]), data=st.data())
def test_vector_env_nonfinite_or_misshaped_actions_raise_value_error(n, mode, data):
    venv = PourVectorEnv(n, action_mode=mode)
    venv.reset(seed=0)
    good = venv.action_space.shape
    shape = data.draw(st.one_of(st.just(good), st.lists(st.integers(0, 4), max_size=3).map(tuple)), label="shape")
    a = np.zeros(shape)
    bad_entry = a.size > 0 and data.draw(st.booleans())
    if bad_entry:
        a.flat[data.draw(st.integers(0, a.size - 1))] = data.draw(nonfinite)
    if shape == good and not bad_entry:
        venv.step(a)
        return
    with pytest.raises(ValueError, match="NaN or inf" if shape == good else "shape"):
        venv.step(a)


@fuzz(40)
@given(name=identifiers, make=st.sampled_from(["PourEnv", "gym.make", "PourVectorEnv", "gym.make_vec"]))
def test_unknown_keyword_arguments_raise_type_error_naming_them(name, make):
    import gymnasium as gym

    import pour_env  # noqa: F401

    factory = {
        "PourEnv": PourEnv,
        "gym.make": lambda **k: gym.make("Pour-v0", **k),
        "PourVectorEnv": lambda **k: PourVectorEnv(2, **k),
        "gym.make_vec": lambda **k: gym.make_vec("Pour-v0", num_envs=2, **k),
    }[make]
    with pytest.raises(TypeError, match=rf"\b{name}\b"):
        factory(**{name: 1})


@fuzz(40)
@given(name=identifiers.filter(lambda s: s not in scenarios.KEYS), vector=st.booleans())
def test_unknown_reset_options_raise_value_error_naming_them(name, vector):
    env = PourVectorEnv(2) if vector else PourEnv()
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        env.reset(seed=0, options={name: 0.1})


@fuzz(120)
@given(field=st.sampled_from(FIELDS), bad=st.sampled_from([0.0, -1.0, -1e-9, math.nan, math.inf, -math.inf]))
def test_invalid_plant_values_raise_value_error_naming_field_and_range(field, bad):
    from dataclasses import fields

    meta = {f.name: f.metadata for f in fields(PourParams)}[field]
    lo, lo_open = meta["lo"], meta["lo_open"]
    if math.isfinite(bad) and (bad > lo or (bad == lo and not lo_open)):
        return  # a valid value (c = 0)
    bound = f"> {lo}" if lo_open else f">= {lo}"
    with pytest.raises(ValueError, match=rf"PourParams\.{field} = .*must be finite and {re.escape(bound)}"):
        PourEnv(params={field: bad})


@fuzz(80)
@given(
    name=st.sampled_from(
        ["control_period", "episode_time", "mass_tolerance", "q_l_ref", *WEIGHTS, "n_substeps", "frame_skip"]
    ),
    bad=st.sampled_from([-1.0, 0.0, 1e7, math.nan, math.inf, -math.inf, "1", None, True]),
)
def test_invalid_env_arguments_raise_value_error_naming_them_and_the_range(name, bad):
    try:
        PourEnv(**{name: bad})
    except ValueError as e:
        msg = str(e)
        assert msg.startswith(f"{name} = ") and re.search(r"\[[-0-9.e+]+, [-0-9.e+]+\]", msg), msg
        return
    assert bad == 0.0 and name in WEIGHTS, f"{name} = {bad!r} was accepted"  # a weight may be 0


@fuzz(80)
@given(key=st.sampled_from(scenarios.KEYS), bad=st.sampled_from([-10.0, -1e-9, 0.0, 6.0, math.nan, "0.1", None]))
def test_invalid_scenario_values_raise_value_error_naming_key_and_range(key, bad):
    lo, hi = scenarios.VALID[key]
    if isinstance(bad, float) and lo <= bad <= hi:
        return
    with pytest.raises(
        ValueError, match=rf"{key} = .* must be a number in \[{re.escape(str(lo))}, {re.escape(str(hi))}\]"
    ):
        PourEnv().reset(seed=0, options={key: bad})


def test_complex_actions_raise_value_error():
    import warnings

    env = PourEnv()
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(ValueError):
            env.step(np.array([0.5 + 1j]))


def test_vector_env_non_numeric_actions_raise_value_error():
    venv = PourVectorEnv(2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="numeric"):
        venv.step({"a": 1})

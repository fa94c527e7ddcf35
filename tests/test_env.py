"""Acceptance tests of Pour-v0: registration, the checkers, seeding, copies, argument validation,
the docstring against the spaces and the signature, observations, rewards, the pid_gains identity,
the paper's controller through the env, rendering and frame skip."""

import ast
import copy
import decimal
import inspect
import math
import pickle
import re
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import pour_env
from pour_env import control, scenarios, sim
from pour_env.control import GAIN_HIGH, GAIN_LOW, PAPER_GAINS, W3_RANGE
from pour_env.env import PourEnv, decode_observation
from pour_env.evaluation import outflow_interruptions
from pour_env.observations import GAINS_LAYOUTS

ACTION_MODES = ("w3", "pid_gains")
OBS_MODES = ("measured", "load_cell", "full")
OTHER_GAINS = (1.0, 1.5, 0.3)  # inside the GAIN_LOW..GAIN_HIGH box, not the paper's
STEP = 0.01  # the default control period [s]


# Helpers ----------------------------------------------------------------------------


def assert_same(a, b, path="root"):
    """Exact equality of (nested) observations/infos: same keys, same floats bit for bit."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), path
        for k in a:
            assert_same(a[k], b[k], f"{path}[{k!r}]")
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        assert a.dtype == b.dtype and a.shape == b.shape, path
        assert np.array_equal(a, b), f"{path}: {a} != {b}"
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for k, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{path}[{k}]")
    else:
        assert type(a) is type(b), f"{path}: {type(a)} vs {type(b)}"
        assert a == b, f"{path}: {a!r} != {b!r}"


def run_actions(env, actions, seed=None):
    """Step env through actions (resetting on episode end); returns the list of transitions."""
    out = []
    if seed is not None:
        out.append(env.reset(seed=seed))
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append((obs, r, term, trunc, info))
        if term or trunc:
            out.append(env.reset())
    return out


def operating_point(env) -> float:
    """w3's operating point of the env's controller row (K_W3OP)."""
    u = env.unwrapped
    if hasattr(u, "_K"):
        return float(u._K[0, sim.K_W3OP])
    return control.operating_point_w3(u.scenario.nominal)  # what sim.controller_row puts in K_W3OP


def stepwise_pid(env, gains, t_max_steps=None):
    """The sampled PID (9) run by hand in w3 mode from env's current (just reset) state.

    Returns (sum of rewards, number of steps, last info, list of states after each step incl. the first)."""
    u = env.unwrapped
    q_dt, w3_op = u.scenario.q_dt, operating_point(env)
    f1, f2, f3 = gains
    z, total, n = 0.0, 0.0, 0
    states = [u.state]
    info = None
    while t_max_steps is None or n < t_max_steps:
        x = u.state
        w3 = control.pid_w3(x[sim.QT], x[sim.DQT], z, q_dt, w3_op, f1, f2, f3)
        w3 = min(max(w3, W3_RANGE[0]), W3_RANGE[1])
        _, r, term, trunc, info = env.step(np.array([PourEnv.w3_to_action(w3)], dtype=np.float64))
        z += STEP * (q_dt - x[sim.QT])
        total += r
        n += 1
        states.append(u.state)
        if term or trunc:
            break
    return total, n, info, np.array(states)


def _doc_section(title):
    doc = inspect.cleandoc(PourEnv.__doc__)
    m = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", doc, re.DOTALL | re.MULTILINE)
    assert m, f"PourEnv docstring has no '## {title}' section"
    return m.group(1)


def _doc_tables(title):
    """The Markdown tables of a docstring section, as lists of {header: cell} rows."""
    tables, block = [], []
    for line in _doc_section(title).splitlines() + [""]:
        if line.strip().startswith("|"):
            block.append([c.strip() for c in line.strip().strip("|").split("|")])
        elif block:
            header, sep, *rows = block
            assert all(set(c) <= set("-: ") for c in sep), f"malformed table in {title}: {block}"
            tables.append([dict(zip(header, r, strict=True)) for r in rows])
            block = []
    return tables


def _observation_tables():
    """{mode: rows} from the Observation Space section: measured, load_cell and full extend each other."""
    measured, load_cell, full, scenario, plant = _doc_tables("Observation Space")
    return {
        "measured": measured,
        "load_cell": measured + load_cell,
        "full": measured + load_cell + full,
        "scenario": scenario,
        "scenario_privileged": scenario + plant,
    }


# 1. Registration and the time limit ---------------------------------------------------


def test_make_after_import_and_spec():
    env = gym.make("Pour-v0")
    assert isinstance(env.unwrapped, PourEnv)
    assert env.spec.id == pour_env.ENV_ID == "Pour-v0"
    assert env.spec.entry_point == "pour_env.env:PourEnv"
    assert env.spec.max_episode_steps is None  # the env truncates itself at episode_time
    assert not any(isinstance(w, gym.wrappers.TimeLimit) for w in _wrappers(env))
    env.close()


def _wrappers(env):
    while isinstance(env, gym.Wrapper):
        yield env
        env = env.env


def test_make_with_module_prefix_in_fresh_process(run_python):
    code = (
        "import sys, gymnasium as gym\n"
        "assert 'pour_env' not in sys.modules\n"
        "env = gym.make('pour_env:Pour-v0')\n"
        "obs, info = env.reset(seed=0)\n"
        "obs, r, term, trunc, info = env.step(env.action_space.sample())\n"
        "print(type(env.unwrapped).__name__, env.spec.max_episode_steps, obs.shape, obs.dtype)\n"
    )
    res = run_python("-c", code, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["PourEnv", "None", "(10,)", "float32"]


def test_truncation_at_1500_steps():
    env = gym.make("Pour-v0")
    env.reset(seed=0)
    # hold the tank at its operating point: pours a little, never reaches the target, never over-pours
    a = np.array([PourEnv.w3_to_action(operating_point(env))], dtype=np.float32)
    for k in range(1, 1501):
        _, _, term, trunc, info = env.step(a)
        assert not term, f"terminated early at step {k}: {info['status']}"
        assert trunc == (k == 1500), k
    assert info["time"] == pytest.approx(15.0, abs=1e-9)
    assert info["status"] == "running"
    env.close()


def test_env_truncates_itself_at_episode_time():
    env = PourEnv()
    env.reset(seed=0)
    a = np.array([PourEnv.w3_to_action(operating_point(env))])
    for k in range(1, 1501):
        _, _, term, trunc, _ = env.step(a)
        assert not term and trunc is (k == 1500)  # 15 s of 10 ms steps


# 2. Checkers ----------------------------------------------------------------------------


CHECK_CASES = [
    (am, ob, rnd)
    for am, layouts in (("w3", OBS_MODES), ("pid_gains", GAINS_LAYOUTS))
    for ob in layouts
    for rnd in (None, "default")
]


@pytest.mark.parametrize("action_mode, observation, randomize", CHECK_CASES)
def test_gymnasium_check_env(action_mode, observation, randomize):
    env = gym.make("Pour-v0", action_mode=action_mode, observation=observation, randomize=randomize)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env.unwrapped)
    env.close()


def test_gymnasium_check_env_with_rendering():
    env = gym.make("Pour-v0", render_mode="rgb_array", randomize="default")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env.unwrapped)
    env.close()


@pytest.mark.parametrize("action_mode, observation, randomize", CHECK_CASES)
def test_sb3_check_env(action_mode, observation, randomize):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = gym.make("Pour-v0", action_mode=action_mode, observation=observation, randomize=randomize)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_checker.check_env(env, warn=True)
        sb3_checker.check_env(env.unwrapped, warn=True)
    env.close()


# 3. Seeding ----------------------------------------------------------------------------


@pytest.mark.parametrize("observation", ["measured", "full"])
def test_same_seed_same_episode_exactly(observation):
    actions = np.random.default_rng(0).uniform(-1.2, 1.2, (400, 1)).astype(np.float32)
    a = gym.make("Pour-v0", observation=observation, randomize="default")
    b = gym.make("Pour-v0", observation=observation, randomize="default")
    ra, rb = run_actions(a, actions, seed=7), run_actions(b, actions, seed=7)
    assert len(ra) == len(rb) > len(actions)
    for k, (x, y) in enumerate(zip(ra, rb)):
        assert_same(x, y, f"transition {k}")


def test_same_seed_same_pid_gains_episodes_exactly():
    actions = np.random.default_rng(1).uniform(-1, 1, (4, 3)).astype(np.float32)
    a = gym.make("Pour-v0", action_mode="pid_gains", randomize="default")
    b = gym.make("Pour-v0", action_mode="pid_gains", randomize="default")
    ra, rb = run_actions(a, actions, seed=3), run_actions(b, actions, seed=3)
    for k, (x, y) in enumerate(zip(ra, rb)):
        assert_same(x, y, f"transition {k}")


def test_different_seeds_different_scenarios():
    env = gym.make("Pour-v0", randomize="default")
    targets = [env.reset(seed=s)[1]["target_mass"] for s in range(5)]
    assert len(set(targets)) == 5, targets
    obs = [env.reset(seed=s)[0] for s in range(5)]
    assert all(not np.array_equal(obs[0], o) for o in obs[1:])
    # a seed always gives its scenario
    assert env.reset(seed=2)[1]["target_mass"] == targets[2]
    # unseeded resets continue the stream and keep drawing new scenarios
    assert len({env.reset()[1]["target_mass"] for _ in range(5)}) == 5


def test_fixed_scenario_ignores_the_seed():
    env = gym.make("Pour-v0")
    (o0, i0), (o1, i1) = env.reset(seed=0), env.reset(seed=1)
    assert_same(o0, o1)
    assert_same(i0, i1)


# 4. Copies and close ---------------------------------------------------------------------


@pytest.mark.parametrize("clone", ["pickle", "deepcopy", "pickle_unwrapped"])
def test_copy_mid_episode_continues_identically(clone):
    rng = np.random.default_rng(5)
    before, after = rng.uniform(-1, 1, (60, 1)), rng.uniform(-1, 1, (250, 1))
    env = gym.make("Pour-v0", randomize="default", observation="full")
    run_actions(env, before, seed=11)
    target = env.unwrapped if clone == "pickle_unwrapped" else env
    twin = copy.deepcopy(target) if clone == "deepcopy" else pickle.loads(pickle.dumps(target))
    assert np.array_equal(twin.unwrapped.state, env.unwrapped.state)
    ra = run_actions(target, after)  # run the original first: a twin sharing memory would diverge
    rb = run_actions(twin, after)
    assert any(t[2] for t in ra if len(t) == 5), "the check should cross an episode end (reset + np_random)"
    for k, (x, y) in enumerate(zip(ra, rb)):
        assert_same(x, y, f"transition {k}")


@pytest.mark.slow  # two child processes
def test_a_pickled_env_continues_identically_in_a_new_process(tmp_path, run_python):
    """The kernels' addresses (pour_env.lanes.compiled_ref) belong to one process: a pickle carries none of them, and
    the env unpickled elsewhere compiles or loads its own."""
    actions = np.random.default_rng(6).uniform(-1, 1, (40, 1))
    env = gym.make("Pour-v0", randomize="default", observation="full")
    run_actions(env, actions[:10], seed=12)
    (tmp_path / "env.pkl").write_bytes(pickle.dumps(env))
    script = (
        "import pickle, sys, numpy as np\n"
        "env = pickle.loads(open(sys.argv[1], 'rb').read())\n"
        "obs = [env.step(a)[0] for a in np.load(sys.argv[2])]\n"
        "np.save(sys.argv[3], np.array(obs))\n"
    )
    np.save(tmp_path / "actions.npy", actions[10:])
    out = run_python("-c", script, tmp_path / "env.pkl", tmp_path / "actions.npy", tmp_path / "obs.npy")
    assert out.returncode == 0, out.stderr[-2000:]
    here = np.array([env.step(a)[0] for a in actions[10:]])
    np.testing.assert_array_equal(np.load(tmp_path / "obs.npy"), here)
    (tmp_path / "step.pkl").write_bytes(pickle.dumps(env.unwrapped.core.w3_stepper(0)))  # the compiled step alone
    script = "import pickle, sys\nprint(pickle.loads(open(sys.argv[1], 'rb').read())(0.5)[4])\n"
    out = run_python("-c", script, tmp_path / "step.pkl")
    assert out.returncode == 0, out.stderr[-2000:]
    assert float(out.stdout) == env.unwrapped.core.w3_stepper(0)(0.5)[4]  # target_mass, from the same rows


def test_close_twice():
    env = gym.make("Pour-v0")
    env.reset(seed=0)
    env.close()
    env.close()
    env = gym.make("Pour-v0", render_mode="rgb_array")
    env.reset(seed=0)
    env.render()
    env.close()
    env.close()


# 5. Actions and arguments ---------------------------------------------------------------


def _twins(**kw):
    a, b = PourEnv(randomize="default", **kw), PourEnv(randomize="default", **kw)
    a.reset(seed=4)
    b.reset(seed=4)
    return a, b


@pytest.mark.parametrize("raw, clipped", [(5.0, 1.0), (-7.0, -1.0), (1.0 + 1e-6, 1.0), (1e300, 1.0)])
def test_out_of_bounds_w3_action_acts_like_the_clipped_one(raw, clipped):
    a, b = _twins(observation="full")
    for _ in range(3):
        ra = a.step(np.array([raw]))
        rb = b.step(np.array([clipped], dtype=np.float32))
        assert_same(ra, rb)
        assert np.array_equal(a.state, b.state)


def test_out_of_bounds_gains_action_acts_like_the_clipped_one():
    a, b = _twins(action_mode="pid_gains")
    ra = a.step(np.array([3.0, -2.0, 0.25]))
    rb = b.step(np.array([1.0, -1.0, 0.25]))
    assert_same(ra, rb)
    np.testing.assert_array_equal(ra[4]["gains"], [GAIN_HIGH[0], GAIN_LOW[1], PourEnv.action_to_gains(0.25)[2]])


@pytest.mark.parametrize(
    "action_mode, bad",
    [
        ("w3", [np.nan]),
        ("w3", [np.inf]),
        ("w3", [-np.inf]),
        ("w3", np.array([np.nan], dtype=np.float32)),
        ("pid_gains", [0.0, np.nan, 0.0]),
        ("pid_gains", [np.inf, 0.0, 0.0]),
    ],
)
def test_non_finite_action_raises(action_mode, bad):
    env = PourEnv(action_mode=action_mode)
    env.reset(seed=0)
    x = env.state
    with pytest.raises(ValueError, match=r"(?i)nan|inf"):
        env.step(np.asarray(bad))
    assert np.array_equal(env.state, x), "a rejected action must not move the state"


@pytest.mark.parametrize(
    "action_mode, bad",
    [
        ("w3", np.zeros(2)),
        ("w3", np.zeros((1, 1))),
        ("w3", np.zeros(0)),
        ("w3", [0.0, 0.0]),
        ("pid_gains", np.zeros(2)),
        ("pid_gains", np.zeros(1)),
        ("pid_gains", 0.0),
        ("pid_gains", np.zeros((3, 1))),
        ("w3", "abc"),
    ],
)
def test_wrong_shaped_action_raises(action_mode, bad):
    env = PourEnv(action_mode=action_mode)
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(bad)


NOT_REAL = ["0.5", np.array(["0.5"]), decimal.Decimal("0.5"), np.datetime64("2020-01-01"), 0.5 + 0j, [True]]
"""Actions that numpy would turn into floats but that are not real numbers (issue 18)."""


@pytest.mark.parametrize("bad", NOT_REAL, ids=repr)
def test_non_real_action_raises_naming_its_type(bad):
    env = PourEnv()
    env.reset(seed=0)
    x = env.state
    with pytest.raises(ValueError, match="dtype"):
        env.step(bad)
    assert np.array_equal(env.state, x)


@pytest.mark.parametrize(
    "bad", [np.array([["0.5"], ["0.1"]]), np.array([[0.5 + 1j], [0.1]]), [[None], [0.1]]], ids=repr
)
def test_vector_env_rejects_non_real_actions(bad):
    from pour_env.vector import PourVectorEnv

    venv = PourVectorEnv(2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="dtype"):
        venv.step(bad)


@pytest.mark.parametrize("action_mode, action", [("w3", [-1.0]), ("pid_gains", [1.0, -1.0, 1.0])])
def test_step_after_terminated_warns_once_and_charges_nothing(action_mode, action):
    """Issue 18: Gymnasium's convention (CartPole's): a step after terminated=True warns once, returns reward 0
    and terminated again, and simulates nothing (w3 over-pour went on pouring and charging -40 per step)."""
    env = PourEnv(action_mode=action_mode, target_mass=0.2)
    env.reset(seed=0)
    terminated = False
    while not terminated:
        obs, _, terminated, truncated, info = env.step(np.asarray(action, np.float32))
        assert not truncated
    x = env.state
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        after = [env.step(np.asarray(action, np.float32)) for _ in range(3)]
    assert len([w for w in caught if "terminated = True" in str(w.message)]) == 1
    for obs2, reward, term2, trunc2, info2 in after:
        assert reward == 0.0 and term2 and not trunc2 and sum(info2["reward_terms"].values()) == 0.0
        assert np.array_equal(obs2, obs) and info2["poured_mass"] == info["poured_mass"]
    assert np.array_equal(env.state, x)
    env.reset(seed=1)  # a reset starts afresh: stepping works again
    assert env.step(np.asarray(action, np.float32))[1] != 0.0


@pytest.mark.parametrize("make", ["gym.make", "PourEnv"])
def test_unknown_keyword_raises_type_error_naming_it(make):
    with pytest.raises(TypeError, match="bogus_option"):
        gym.make("Pour-v0", bogus_option=1) if make == "gym.make" else PourEnv(bogus_option=1)


INVALID = [
    ({"control_period": -1}, "control_period"),
    ({"control_period": 0.0}, "control_period"),
    ({"action_mode": "x"}, "action_mode"),
    ({"observation": "x"}, "observation"),
    ({"randomize": {"bogus": (0, 1)}}, "bogus"),
    ({"randomize": {"c_scale": (2, 1)}}, "c_scale"),
    ({"randomize": "x"}, "randomize"),
    ({"randomize": {"h_s0": (0.1,)}}, "h_s0"),
    ({"target_mass": -1.0}, "target_mass"),
    ({"target_mass": math.nan}, "target_mass"),
    ({"frame_skip": 0}, "frame_skip"),
    ({"n_substeps": 1.5}, "n_substeps"),
    ({"render_mode": "x"}, "render_mode"),
    ({"w_mass": math.nan}, "w_mass"),
    ({"w_failure": -1.0}, "w_failure"),
    ({"episode_time": 0.0}, "episode_time"),
    ({"mass_tolerance": 0.0}, "mass_tolerance"),
    ({"q_l_ref": math.inf}, "q_l_ref"),
]


@pytest.mark.parametrize("make", ["gym.make", "PourEnv"])
@pytest.mark.parametrize("kwargs, field", INVALID, ids=[f for _, f in INVALID])
def test_invalid_value_raises_value_error_naming_the_field(make, kwargs, field):
    with pytest.raises(ValueError, match=re.escape(field)), warnings.catch_warnings():
        warnings.filterwarnings("ignore", ".*is being initialised with render_mode")  # gym.make's
        gym.make("Pour-v0", **kwargs) if make == "gym.make" else PourEnv(**kwargs)


def test_infeasible_target_mass_raises_at_construction():
    with pytest.raises(ValueError, match="target_mass"):
        PourEnv(target_mass=5.0)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"randomize": {"h_s0": (0.001, 0.169)}}, "h_s0"),  # the paper's target outgrows a shallow tank
        ({"randomize": {"target_mass": (0.15, 0.8), "R_scale": (0.1, 1.0)}}, "R_scale"),
        ({"target_mass": 2.0, "randomize": {"h_s0": (0.1, 0.15)}}, "h_s0"),
    ],
)
def test_jointly_infeasible_ranges_raise_at_construction(kwargs, field):
    """Issue 18: ranges valid one by one but not together passed the constructor, then 19 of 200 resets raised
    (and the vector env died on autoreset)."""
    with pytest.raises(ValueError, match=f"infeasible together.*{field}"):
        PourEnv(**kwargs)
    from pour_env.vector import PourVectorEnv

    with pytest.raises(ValueError, match="infeasible together"):
        PourVectorEnv(4, **kwargs)


def test_feasible_ranges_never_fail_a_reset():
    env = PourEnv(randomize={"h_s0": (0.06, 0.169), "R_scale": (0.8, 1.25), "target_mass": (0.15, 0.7)})
    for seed in range(200):
        env.reset(seed=seed)


def test_infeasible_target_mass_raises_by_reset_at_the_latest():
    with pytest.raises(ValueError, match="target_mass"):
        PourEnv(target_mass=5.0).reset(seed=0)


def test_reset_options():
    env = gym.make("Pour-v0")
    with pytest.raises(ValueError, match="nonsense"):
        env.reset(options={"nonsense": 1})
    with pytest.raises(ValueError, match="target_mass"):
        env.reset(options={"target_mass": 5.0})
    obs, info = env.reset(seed=0, options={"target_mass": 0.5})
    assert info["target_mass"] == 0.5
    s = env.unwrapped.scenario
    assert s.target_mass == 0.5
    assert obs[7] == np.float32(0.5 / s.nominal.m_p0)  # the option reaches the observation
    assert s.q_dt == pytest.approx(PourEnv.target_tank_angle(0.5, s.nominal), abs=1e-12)
    # an option holds for that reset only
    assert env.reset()[1]["target_mass"] == pytest.approx(0.3655, abs=1e-4)


def test_constructor_target_mass_reaches_the_scenario():
    env = gym.make("Pour-v0", target_mass=0.6)
    assert env.reset(seed=0)[1]["target_mass"] == 0.6
    # it holds while the target is not randomised ...
    env = gym.make("Pour-v0", target_mass=0.6, randomize={"c_scale": (0.5, 2.0), "h_s0": (0.12, 0.15)})
    assert {env.reset(seed=s)[1]["target_mass"] for s in range(3)} == {0.6}
    # ... and, as the Arguments table says, also when randomize would draw it; without it, it is drawn
    env = gym.make("Pour-v0", target_mass=0.6, randomize="default")
    assert {env.reset(seed=s)[1]["target_mass"] for s in range(3)} == {0.6}
    env = gym.make("Pour-v0", randomize="default")
    assert len({env.reset(seed=s)[1]["target_mass"] for s in range(3)}) == 3


# 6. The docstring against the spaces and the signature -------------------------------------


def test_docstring_has_the_sections():
    doc = inspect.cleandoc(PourEnv.__doc__)
    heads = re.findall(r"^## (.+)$", doc, re.MULTILINE)
    assert heads == [
        "Description",
        "Action Space",
        "Observation Space",
        "Rewards",
        "Starting State",
        "Info",
        "Episode End",
        "Arguments",
        "Version History",
        "References",
    ]


@pytest.mark.parametrize("mode", [*OBS_MODES, *GAINS_LAYOUTS])
def test_observation_tables_match_the_space(mode):
    rows = _observation_tables()[mode]
    env = PourEnv(action_mode="pid_gains" if mode in GAINS_LAYOUTS else "w3", observation=mode)
    space = env.observation_space
    assert space.dtype == np.float32
    assert space.shape == (len(rows),)
    assert [int(r["Num"]) for r in rows] == list(range(len(rows)))
    np.testing.assert_array_equal(space.low, np.array([float(r["min"]) for r in rows], dtype=np.float32))
    np.testing.assert_array_equal(space.high, np.array([float(r["max"]) for r in rows], dtype=np.float32))
    # decode_observation is keyed by the table's keys and multiplies by its scales
    decoded = env.decode_observation(np.ones(len(rows), dtype=np.float32))
    assert list(decoded) == [r["key"] for r in rows]
    np.testing.assert_allclose([float(v) for v in decoded.values()], [float(r["scale"]) for r in rows], rtol=0)


def test_action_tables_match_the_maps():
    w3_rows, gain_rows = _doc_tables("Action Space")
    for mode, rows, to_phys in [
        ("w3", w3_rows, PourEnv.action_to_w3),
        ("pid_gains", gain_rows, PourEnv.action_to_gains),
    ]:
        space = PourEnv(action_mode=mode).action_space
        assert space.shape == (len(rows),) and space.dtype == np.float32
        np.testing.assert_array_equal(space.low, -1.0)
        np.testing.assert_array_equal(space.high, 1.0)
        assert [int(r["Num"]) for r in rows] == list(range(len(rows)))
        n = len(rows)
        lo = to_phys(-np.ones(n)) if mode == "pid_gains" else np.atleast_1d(to_phys(-1.0))
        hi = to_phys(np.ones(n)) if mode == "pid_gains" else np.atleast_1d(to_phys(1.0))
        np.testing.assert_allclose(lo, [float(r["min"]) for r in rows], rtol=0, atol=1e-12)
        np.testing.assert_allclose(hi, [float(r["max"]) for r in rows], rtol=0, atol=1e-12)
    np.testing.assert_allclose([PourEnv.action_to_w3(-1.0), PourEnv.action_to_w3(1.0)], W3_RANGE, atol=1e-12)
    assert [r["meaning"] for r in gain_rows] == ["f1", "f2", "f3"]
    # the inverse maps invert
    g = np.array([1.8566, 2.4191, 0.5634])
    np.testing.assert_allclose(PourEnv.action_to_gains(PourEnv.gains_to_action(g)), g, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(PourEnv.action_to_w3(PourEnv.w3_to_action(-0.6)), -0.6, rtol=1e-15)


def _argument_rows():
    (rows,) = _doc_tables("Arguments")
    return {r["name"]: r for r in rows}


_SIGNATURE = inspect.signature(PourEnv.__init__).parameters
_PARAMS = [p for p in _SIGNATURE if p != "self"]


def test_arguments_table_lists_exactly_the_parameters():
    assert list(_argument_rows()) == _PARAMS
    assert all(_SIGNATURE[p].kind is inspect.Parameter.POSITIONAL_OR_KEYWORD for p in _PARAMS)


@pytest.mark.parametrize("name", _PARAMS)
def test_documented_default_equals_the_signature_default(name):
    row = _argument_rows()[name]
    documented = ast.literal_eval(row["default"])
    actual = _SIGNATURE[name].default
    assert type(documented) is type(actual) and documented == actual, (name, documented, actual)


@pytest.mark.parametrize("name", _PARAMS)
def test_documented_type_appears_in_the_annotation(name):
    doc_type = _argument_rows()[name]["type"]
    annotation = str(_SIGNATURE[name].annotation)
    words = {"str" if w.startswith('"') else w for w in re.findall(r'"[^"]*"|[A-Za-z_]\w*', doc_type)} - {"or"}
    for w in words:
        assert w in annotation, (name, doc_type, annotation)


# 7. Observations ---------------------------------------------------------------------------


def _physical_values(env, info, action):
    """The docstring's observation quantities computed from the simulator state and the scenario."""
    u = env.unwrapped
    s, x = u.scenario, u.state
    vals = [
        x[sim.Q1] - math.pi / 2,
        x[sim.Q2] + math.pi / 2,
        x[sim.QT],
        x[sim.DQ1],
        x[sim.DQ2],
        x[sim.DQT],
        s.q_dt - x[sim.QT],
        s.target_mass / s.nominal.m_p0,
        info["time"] / u.episode_time,
        float(np.clip(action, -1, 1)[0]) if action is not None else 0.0,
    ]
    if u.observation_mode != "measured":
        vals.append(info["poured_mass"] / s.nominal.m_p0)
    if u.observation_mode == "full":
        vals += [x[sim.QL], x[sim.DQL], x[sim.HS] / s.plant.h_s0]
    return np.array(vals)


@pytest.mark.parametrize("observation", OBS_MODES)
def test_observations_are_float32_finite_inside_the_space_and_decode(observation):
    env = gym.make("Pour-v0", observation=observation, randomize="default")
    space = env.observation_space
    actions = np.random.default_rng(2).uniform(-1.3, 1.3, (300, 1)).astype(np.float32)
    obs, info = env.reset(seed=21)
    action, n_checked, episodes = None, 0, 1
    for a in [*actions, None]:
        assert obs.dtype == np.float32 and obs.shape == space.shape
        assert np.all(np.isfinite(obs)) and space.contains(obs), obs
        x = env.unwrapped.state
        assert obs[2] == np.float32(x[sim.QT])  # q_t: scale 1
        decoded = env.unwrapped.decode_observation(obs)
        assert decoded["q_t"] == pytest.approx(x[sim.QT], rel=2**-24, abs=1e-30)
        phys = _physical_values(env, info, action)
        got = np.array(list(decoded.values()))
        inside = (obs > space.low) & (obs < space.high)  # clipped entries do not decode
        np.testing.assert_allclose(got[inside], phys[inside], rtol=3e-7, atol=1e-9)
        n_checked += int(inside.sum())
        if a is None:
            break
        obs, _, term, trunc, info = env.step(a)
        action = a
        if term or trunc:
            obs, info = env.reset()
            action, episodes = None, episodes + 1
    assert n_checked > 250 * space.shape[0] and episodes > 1


@pytest.mark.parametrize("observation", GAINS_LAYOUTS)
def test_pid_gains_observation_is_the_scenario_and_the_plant_only_when_privileged(observation):
    ranges = {**scenarios.DEFAULT_RANGES, "R_scale": (0.9, 1.1)}
    env = gym.make("Pour-v0", action_mode="pid_gains", randomize=ranges, observation=observation)
    obs, _ = env.reset(seed=3)
    s = env.unwrapped.scenario
    d = decode_observation(obs, observation)
    known = [s.target_mass / s.nominal.m_p0, s.nominal.h_s0 / s.nominal.h_t]  # what a controller knows
    plant = [s.values["c_scale"], s.values["m_t_scale"], s.values["R_scale"]]
    np.testing.assert_allclose(list(d.values()), known + (plant if observation == "scenario_privileged" else []),
                               rtol=2**-23)  # fmt: skip
    if observation == "scenario":  # another plant with the same known values: the same observation
        other, _ = env.reset(options={**{k: s.values[k] for k in ("target_mass", "h_s0")}, "c_scale": 1.7,
                                      "m_t_scale": 0.85, "R_scale": 1.08})  # fmt: skip
        np.testing.assert_array_equal(other, obs)
    obs2, _, term, _, _ = env.step(env.action_space.sample())
    assert term and env.observation_space.contains(obs2)


# 8. Rewards and episode end ------------------------------------------------------------------


def test_reward_is_the_sum_of_its_terms_every_step():
    env = gym.make("Pour-v0", randomize="default")
    env.reset(seed=8)
    rng = np.random.default_rng(8)
    statuses = set()
    for _ in range(400):
        _, r, term, trunc, info = env.step(rng.uniform(-1, 1, 1))
        terms = info["reward_terms"]
        assert set(terms) == {"mass", "excess", "slosh", "time", "success", "failure", "return"}
        assert isinstance(r, float)
        assert r == sum(terms.values())
        assert terms["time"] == -0.5 * STEP
        statuses.add(info["status"])
        if term or trunc:
            env.reset()
    assert len(statuses) > 1


def test_pid_gains_reward_is_the_episode_return():
    env = gym.make("Pour-v0", action_mode="pid_gains")
    env.reset(seed=0)
    _, r, term, _, info = env.step(PourEnv.gains_to_action(PAPER_GAINS))
    assert term and r == info["episode_return"]
    assert r == pytest.approx(sum(info["reward_terms"].values()), rel=1e-12)
    assert info["reward_terms"] == info["episode_reward_terms"]


@pytest.mark.parametrize("w_failure", [10.0, 3.0])
def test_over_pour_terminates_with_the_failure_term(w_failure):
    env = gym.make("Pour-v0", w_failure=w_failure)
    env.reset(seed=0)
    for k in range(1500):
        _, r, term, trunc, info = env.step(np.array([-1.0], dtype=np.float32))  # w3 = -1.5 rad, most tilted
        if term or trunc:
            break
    assert term and not trunc
    assert info["status"] == "overpour" and not info["is_success"] and not info["out_of_domain"]
    assert info["reward_terms"]["failure"] == -w_failure
    assert info["poured_mass"] - info["target_mass"] > 0.005
    assert r == sum(info["reward_terms"].values()) < -w_failure


def test_paper_scenario_target():
    _, info = gym.make("Pour-v0").reset(seed=0)
    assert info["target_mass"] == pytest.approx(0.3655, abs=1e-4)
    assert info["poured_mass"] == 0.0 and info["status"] == "running"


# 9. The pid_gains identity -----------------------------------------------------------------


@pytest.mark.parametrize("gains", [PAPER_GAINS, OTHER_GAINS], ids=["paper_gains", "other_gains"])
@pytest.mark.parametrize(
    "randomize, seed",
    [(None, 0), ("default", 1), ("default", 2), ("default", 3), ("default", 10)],
    ids=["paper", "random1", "random2", "random3", "random10_not_yet_pouring"],
)
def test_pid_gains_reward_is_the_stepwise_pid_return_in_w3_mode(randomize, seed, gains):
    g_env = gym.make("Pour-v0", action_mode="pid_gains", randomize=randomize)
    g_env.reset(seed=seed)
    _, r_gains, term, _, info = g_env.step(PourEnv.gains_to_action(gains))
    assert term
    np.testing.assert_allclose(info["gains"], gains, rtol=1e-15, atol=1e-15)

    w_env = gym.make("Pour-v0", randomize=randomize)  # truncated after 1500 steps = the pid_gains horizon of 15 s
    w_env.reset(seed=seed)
    assert w_env.unwrapped.scenario.values == g_env.unwrapped.scenario.values
    total, n, w_info, states = stepwise_pid(w_env, gains)
    assert n == info["steps"], (n, info["steps"], w_info["status"], info["status"])
    # the rollout kernel counts outflow interruptions as the evaluation does, from the level per step
    assert info["outflow_interruptions"] == outflow_interruptions(states[:, sim.HS])
    assert w_info["status"] == info["status"]
    assert total == pytest.approx(r_gains, rel=1e-9), (total, r_gains, abs(total - r_gains))
    assert w_info["poured_mass"] == pytest.approx(info["final_poured_mass"], rel=1e-9)


# 10. The paper's controller through the env -----------------------------------------------


def test_paper_controller_through_the_env_matches_the_baseline():
    from baselines import paper

    env = gym.make("Pour-v0")
    env.reset(seed=0)
    _, n, info, X = stepwise_pid(env, PAPER_GAINS, t_max_steps=1000)
    assert n == 1000 and info["status"] == "running"
    ref = paper.run(control_period=0.01, t_end=10).traj.X
    assert ref.shape[0] == X.shape[0] == 1001
    np.testing.assert_allclose(X[:, sim.QT], ref[:, sim.QT], rtol=0, atol=1e-6)
    np.testing.assert_allclose(X[:, sim.QL], ref[:, sim.QL], rtol=0, atol=1e-6)
    assert np.ptp(X[:, sim.QL]) > 0.01  # there is sloshing to compare


# 11. Rendering ------------------------------------------------------------------------------


def test_rgb_array_frames():
    pytest.importorskip("pygame")
    env = gym.make("Pour-v0", render_mode="rgb_array")
    env.reset(seed=0)
    f0 = env.render()
    assert isinstance(f0, np.ndarray) and f0.dtype == np.uint8 and f0.ndim == 3 and f0.shape[2] == 3
    assert f0.shape[0] > 0 and f0.shape[1] > 0 and np.ptp(f0) > 0
    for _ in range(50):
        if env.step(np.array([-1.0], dtype=np.float32))[2]:
            break
    f1 = env.render()
    assert f1.dtype == np.uint8 and f1.shape == f0.shape
    assert not np.array_equal(f0, f1), "tilting the tank should change the picture"
    env.close()


@pytest.mark.parametrize("control_period, frame_skip", [(0.01, 1), (0.02, 5), (0.005, 3)])
def test_render_fps(control_period, frame_skip):
    env = gym.make("Pour-v0", control_period=control_period, frame_skip=frame_skip)
    assert env.metadata["render_fps"] == pytest.approx(1.0 / (control_period * frame_skip), rel=1e-12)
    assert env.unwrapped.metadata["render_fps"] == pytest.approx(1.0 / (control_period * frame_skip), rel=1e-12)
    assert PourEnv.metadata["render_fps"] == 100  # the class attribute is not mutated


# 12. Frame skip -------------------------------------------------------------------------------


def test_frame_skip_advances_time_and_repeats_the_action():
    skip = gym.make("Pour-v0", frame_skip=5)
    one = gym.make("Pour-v0")
    skip.reset(seed=0)
    one.reset(seed=0)
    a = np.array([-0.3], dtype=np.float32)
    obs, _, _, _, info = skip.step(a)
    assert info["time"] == pytest.approx(0.05, abs=1e-12)
    assert info["reward_terms"]["time"] == pytest.approx(-0.5 * 0.05, abs=1e-15)
    assert obs[8] == np.float32(info["time"] / 15.0)
    for _ in range(5):
        _, _, _, _, info1 = one.step(a)
    assert info1["time"] == pytest.approx(0.05, abs=1e-12)
    assert np.array_equal(skip.unwrapped.state, one.unwrapped.state)
    _, _, _, _, info = skip.step(a)
    assert info["time"] == pytest.approx(0.10, abs=1e-12)

"""The env core: one config, one observation spec, one info builder, per-env SB3 attributes, batched resets."""

from __future__ import annotations

import inspect
import re

import numpy as np
import pytest

from pour_env import observations, sim
from pour_env.config import PourConfig
from pour_env.core import INFO, SUMMARY_INFO, PourCore
from pour_env.env import PourEnv
from pour_env.sb3 import PourSB3VecEnv
from pour_env.vector import PourVectorEnv


def _types(d: dict) -> dict:
    return {k: (type(v), sorted(v) if isinstance(v, dict) else None) for k, v in d.items()}


def _vector_types(infos: dict, i: int) -> dict:
    """Env i's entries of a vector env's infos as per-env Python values (masks dropped)."""
    out = {}
    for k, v in infos.items():
        if k.startswith("_"):
            continue
        if isinstance(v, dict):
            out[k] = {n: a[i].item() for n, a in v.items() if not n.startswith("_")}
        else:
            out[k] = v[i].copy() if v.ndim > 1 else v[i].item()
    return out


@pytest.mark.parametrize("mode", ["w3", "pid_gains"])
def test_info_keys_and_types_are_the_same_in_every_adapter(mode):
    kw = {"action_mode": mode, "randomize": "default"}
    env = PourEnv(**kw)
    venv = PourVectorEnv(3, **kw)
    sb3 = PourSB3VecEnv(3, **kw)
    sb3.seed(5)
    _, info_reset = env.reset(seed=5)
    _, vinfos = venv.reset(seed=5)
    sb3.reset()
    a = env.action_space.sample() * 0 + 0.1
    _, _, _, _, info = env.step(a)
    _, _, _, _, vinfos_step = venv.step(np.tile(a, (3, 1)))
    sb3.step_async(np.tile(a, (3, 1)))
    _, _, _, sb3_infos = sb3.step_wait()
    expected = {k: t for k, (t, _, _) in INFO.items()}
    if mode == "pid_gains":
        expected.update({k: t for k, (t, _, _) in SUMMARY_INFO.items()})
    assert {k: type(v) for k, v in info.items()} == expected
    assert {k: type(v) for k, v in info_reset.items()} == {k: t for k, (t, _, _) in INFO.items()}
    assert _types(_vector_types(vinfos, 1)) == _types(info_reset)
    assert _types(_vector_types(vinfos_step, 1)) == _types(info)
    sb3_info = {k: v for k, v in sb3_infos[1].items() if k not in ("terminal_observation", "TimeLimit.truncated")}
    assert _types(sb3_info) == _types(info)
    for d in (info["reward_terms"], sb3_info["reward_terms"]):
        assert all(type(v) is float for v in d.values())
    # the same scenario (seed 5 = env 0 of the vector envs) gives the same values
    vinfos0 = PourVectorEnv(1, **kw).reset(seed=5)[1]
    assert _vector_types(vinfos0, 0)["poured_mass"] == info_reset["poured_mass"]


def test_info_table_in_the_docstring_lists_every_key_with_its_type():
    doc = inspect.cleandoc(PourEnv.__doc__)
    section = doc[doc.index("## Info") : doc.index("## Episode End")]
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in section.splitlines() if line.startswith("|")]
    rows = [r for r in rows if r[0] not in ("key",) and not set(r[0]) <= set("-")]
    assert [(r[0], r[1], r[2]) for r in rows] == [
        (k, t.__name__, u) for k, (t, u, _) in {**INFO, **SUMMARY_INFO}.items()
    ]


def test_observation_tables_spaces_and_decoder_come_from_the_one_spec():
    doc = inspect.cleandoc(PourEnv.__doc__)
    section = doc[doc.index("## Observation Space") : doc.index("## Rewards")]
    for name, start in [("measured", 0), ("load_cell", 10), ("full", 11), ("scenario", 0), ("scenario_privileged", 2)]:
        assert observations.table(name, start) in section, name
    for name in observations.W3_LAYOUTS:
        cfg = PourConfig(observation=name)
        entries = observations.LAYOUTS[name]
        np.testing.assert_array_equal(cfg.observation_space.low, np.float32([e.low for e in entries]))
        np.testing.assert_array_equal(cfg.observation_space.high, np.float32([e.high for e in entries]))
        decoded = observations.decode_observation(np.full(len(entries), 2.0, np.float32), name)
        assert list(decoded) == [e.key for e in entries]
        assert [decoded[e.key] for e in entries] == [2.0 * e.scale for e in entries]
    # the compiled writers' indices are the spec's positions
    keys = [e.key for e in observations.LAYOUTS["full"]]
    assert keys.index("q_t") == observations.O_QT and keys.index("level_fraction") == observations.O_LEVEL
    assert len(PourEnv(action_mode="pid_gains").observation_space.low) == len(observations.LAYOUTS["scenario"])


def test_observation_writers_follow_the_spec_entry_by_entry():
    env = PourEnv(observation="full", randomize="default")
    obs, info = env.reset(seed=3)
    for _ in range(20):
        obs, _, terminated, _, info = env.step(np.array([-0.3], np.float32))
        if terminated:
            break
    d = env.decode_observation(obs)
    x, s = env.state, env.scenario
    f32 = lambda v: float(np.float32(v))  # noqa: E731
    assert d["q_t"] == pytest.approx(f32(x[2]), rel=1e-7)
    assert d["dq_l"] == pytest.approx(f32(x[7]), rel=1e-7)
    assert d["poured_fraction"] == pytest.approx(info["poured_mass"] / s.nominal.m_p0, rel=1e-6)
    assert d["level_fraction"] == pytest.approx(info["h_s"] / s.plant.h_s0, rel=1e-6)


def test_sb3_get_attr_and_env_method_act_per_env():
    sb3 = PourSB3VecEnv(3, randomize="default")
    sb3.seed(1)
    sb3.reset()
    scen = sb3.get_attr("scenario")
    assert all(s is not None for s in scen)
    assert len({s.target_mass for s in scen}) == 3  # each env's own scenario
    assert [s.target_mass for s in scen] == list(sb3.venv.core.targets)
    before = sb3.venv.core.X.copy()
    obs, _ = sb3.env_method("reset", indices=[1], seed=99)[0]
    after = sb3.venv.core.X
    np.testing.assert_array_equal(after[[0, 2]], before[[0, 2]])  # the others untouched
    ref_obs, _ = PourEnv(randomize="default").reset(seed=99)
    np.testing.assert_array_equal(obs, ref_obs)
    assert (
        sb3.get_attr("scenario", indices=1)[0].target_mass
        == PourEnv(randomize="default").reset(seed=99)[1]["target_mass"]
    )
    assert sb3.get_attr("frame_skip") == [1, 1, 1]
    sb3.set_attr("note", "x", indices=[2])
    assert sb3.get_attr("note", indices=[2]) == ["x"]
    with pytest.raises(AttributeError, match="frame_skip"):
        sb3.set_attr("frame_skip", 5)


def test_batched_resets_equal_one_at_a_time():
    """The vector env restarts ended envs in one compiled call; it must equal PourEnv resets one by one."""
    n, kw = 40, {"randomize": "default", "frame_skip": 5}
    venv = PourVectorEnv(n, max_episode_steps=30, **kw)
    obs, _ = venv.reset(seed=0)
    singles = [PourEnv(**kw) for _ in range(n)]
    single_obs = [e.reset(seed=i)[0] for i, e in enumerate(singles)]
    np.testing.assert_array_equal(obs, np.array(single_obs))
    rng = np.random.default_rng(0)
    done = np.zeros(n, bool)
    steps = np.zeros(n, int)
    restarted = 0
    for _ in range(80):
        a = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
        obs, r, term, trunc, _ = venv.step(a)
        for i, e in enumerate(singles):
            if done[i]:
                o, _ = e.reset()
                steps[i] = 0
                restarted += 1
            else:
                o, _, t, _, _ = e.step(a[i])
                steps[i] += 1
            np.testing.assert_array_equal(obs[i], o)
        done = term | trunc
    assert restarted > n  # many envs went through batched resets


def test_config_is_validated_frozen_and_shared():
    with pytest.raises(ValueError, match=re.escape("frame_skip = 0: must be an integer in [1, 10000]")):
        PourConfig(frame_skip=0)
    with pytest.raises(ValueError, match="flow_tolerance"):
        PourConfig(flow_tolerance=-1.0)
    cfg = PourConfig(frame_skip=5, randomize="default")
    with pytest.raises(AttributeError):
        cfg.frame_skip = 2
    assert cfg.step_time == 0.05 and cfg.episode_steps == 300
    env, venv = PourEnv(config=cfg), PourVectorEnv(2, config=cfg, w_slosh=20.0)
    assert env.config is cfg and venv.config.w_slosh == 20.0 and venv.config.frame_skip == 5
    assert PourEnv(frame_skip=5, randomize="default").config == cfg
    assert PourCore(cfg, 4).T.shape == (4, len(cfg.task_row))
    with pytest.raises(TypeError):
        PourEnv(frame_skipp=5)


def test_constructor_takes_the_arguments_table_positionally_and_by_name():
    assert PourEnv("pid_gains").config == PourEnv(action_mode="pid_gains").config
    assert PourEnv("w3", "full").config.observation == "full"
    with pytest.raises(TypeError):
        PourEnv("w3", action_mode="w3")  # given twice


def test_an_env_reset_through_sb3_restarts_its_time_limit_and_keeps_its_seed():
    sb3 = PourSB3VecEnv(2, max_episode_steps=5)
    sb3.seed(3)
    sb3.reset()
    assert sb3.get_attr("np_random_seed") == [3, 4]
    zeros = np.zeros((2, 1))
    for _ in range(3):
        sb3.step_async(zeros)
        sb3.step_wait()
    sb3.env_method("reset", indices=[0])
    dones = []
    for _ in range(5):
        sb3.step_async(zeros)
        dones.append(sb3.step_wait()[2].tolist())
    assert dones == [[False, False], [False, True], [False, False], [False, False], [True, False]]


def test_pid_gains_vector_infos_hold_only_the_episodes_of_this_step():
    venv = PourVectorEnv(2, action_mode="pid_gains", randomize="default")
    _, infos = venv.reset(seed=0)
    assert set(infos) == set(INFO) | {"_" + k for k in INFO}  # no summary before a rollout
    a = np.zeros((2, 3))
    _, r, term, _, infos = venv.step(a)
    assert term.all() and infos["_steps"].all() and infos["steps"].min() > 1
    _, r, term, _, infos = venv.step(a)  # the autoreset step: no rollout, no stale summary
    assert not term.any() and np.all(r == 0.0) and "steps" not in infos


def test_every_observation_entry_names_a_known_sensor_and_the_channel_it_reads():
    for entries in observations.LAYOUTS.values():
        for e in entries:
            assert (e.sensor is None) == (e.channel is None), e.key
            if e.sensor is not None:
                assert observations.CHANNELS[e.channel][0] == e.sensor, e.key
            assert e.privileged in (None, observations.LIQUID, observations.PLANT), e.key
    assert set(observations.ROBOT_SENSORS) == set(observations.SENSORS)


def test_config_hashes_by_value():
    assert hash(PourConfig(randomize="default")) == hash(PourConfig(randomize="default"))
    assert {PourConfig(frame_skip=5), PourConfig(frame_skip=5)} == {PourConfig(frame_skip=5)}


@pytest.mark.parametrize("R_scale", [0.9, 1.1])
def test_load_cell_and_target_share_their_unit_when_the_tank_width_is_off(R_scale):
    env = PourEnv(observation="load_cell", randomize={"R_scale": (R_scale, R_scale)})
    obs, info = env.reset(seed=0)
    for _ in range(300):
        obs, _, term, _, info = env.step(np.array([-0.4], np.float32))
        if term:
            break
    s = env.scenario
    assert s.plant.m_p0 != pytest.approx(s.nominal.m_p0)  # the plant holds more (or less) liquid than nominal
    d = env.decode_observation(obs)
    poured = s.plant.poured_mass(env.state[sim.HS])  # from the state
    assert info["poured_mass"] == pytest.approx(poured, rel=1e-12)
    unit = s.nominal.m_p0
    assert d["poured_fraction"] == pytest.approx(poured / unit, rel=1e-6)
    assert d["target_fraction"] == pytest.approx(s.target_mass / unit, rel=1e-6)
    # so their difference is the mass error in one unit
    assert (d["poured_fraction"] - d["target_fraction"]) * unit == pytest.approx(poured - s.target_mass, abs=1e-6)


@pytest.mark.parametrize("frame_skip, episode_time", [(1, 5.0), (1, 15.0), (5, 5.0), (5, 15.0)])
def test_one_truncation_rule_for_every_entry_point(frame_skip, episode_time):
    """gym.make, gym.make_vec and PourSB3VecEnv truncate after episode_time / step_time agent steps."""
    import gymnasium as gym

    kw = {"frame_skip": frame_skip, "episode_time": episode_time}
    expected = round(episode_time / (0.01 * frame_skip))
    hold = np.array([1.0], np.float32)  # w3 = 0.1 rad, tilted back: the pour stops, nothing terminates
    env = gym.make("Pour-v0", **kw)
    env.reset(seed=0)
    n, truncated = 0, False
    while not truncated:
        _, _, terminated, truncated, _ = env.step(hold)
        n += 1
        assert not terminated
    assert n == expected
    venv = gym.make_vec("Pour-v0", num_envs=2, **kw)
    venv.reset(seed=0)
    for k in range(1, expected + 1):
        _, _, terminated, truncated, _ = venv.step(np.tile(hold, (2, 1)))
        assert not terminated.any() and truncated.all() == (k == expected)
    sb3 = PourSB3VecEnv(2, **kw)
    sb3.reset()
    for k in range(1, expected + 1):
        sb3.step_async(np.tile(hold, (2, 1)))
        _, _, dones, infos = sb3.step_wait()
        assert dones.all() == (k == expected)
    assert all(i["TimeLimit.truncated"] for i in infos)


@pytest.mark.parametrize("env_id", ["Pour-v0", "PourGains-v0", "PourRandom-v0", "PourRandomFull-v0"])
def test_registered_variants_carry_their_kwargs_and_pass_both_checkers(env_id):
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env as gym_check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    import pour_env

    env = gym.make(env_id)
    expected = PourConfig(**pour_env.VARIANTS.get(env_id, {}))
    assert env.unwrapped.config == expected
    gym_check_env(env.unwrapped)
    sb3_check_env(gym.make(env_id).unwrapped)
    venv = gym.make_vec(env_id, num_envs=2)
    assert venv.config == expected
    assert gym.make(env_id, frame_skip=2).unwrapped.config.frame_skip == 2  # make's kwargs override


def test_a_longer_limit_never_lengthens_and_a_registered_id_follows_its_timing():
    import gymnasium as gym

    env = gym.make("PourRandom-v0", frame_skip=1)  # 15 s at 10 ms: no registered step count to contradict it
    env.reset(seed=0)
    assert next(k for k in range(1, 2000) if env.step(np.array([1.0], np.float32))[3]) == 1500
    kw = {"frame_skip": 5, "episode_time": 1.0, "max_episode_steps": 40}  # the env's own limit: 20 steps
    hold = np.array([1.0], np.float32)
    env = gym.make("Pour-v0", **kw)
    env.reset(seed=0)
    lengths = [next(k for k in range(1, 100) if env.step(hold)[3])]
    for venv in (gym.make_vec("Pour-v0", num_envs=2, **kw), PourVectorEnv(2, **kw)):
        venv.reset(seed=0)
        lengths.append(next(k for k in range(1, 100) if venv.step(np.tile(hold, (2, 1)))[3].all()))
    sb3 = PourSB3VecEnv(2, **kw)
    sb3.reset()
    lengths.append(next(k for k in range(1, 100) if sb3.step(np.tile(hold, (2, 1)))[2].all()))
    assert lengths == [20, 20, 20, 20]

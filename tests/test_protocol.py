"""The benchmark protocol (docs/BENCHMARK.md): final success, one truncation rule, sensors, paired scenario
draws, registered levels, the evaluation's metrics and confidence intervals."""

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import pour_env
from baselines.policy import IDPIDPolicy
from pour_env import evaluation, observations, scenarios
from pour_env.config import PourConfig
from pour_env.env import PourEnv
from pour_env.params import PAPER
from pour_env.sb3 import PourSB3VecEnv
from pour_env.vector import PourVectorEnv

# 1. Success is final ------------------------------------------------------------------------


def _pid_episode(**kwargs):
    """The paper's PID on one env to the time limit: per step (info, reward terms)."""
    env = PourEnv(terminate_on_success=False, **kwargs)
    pid = IDPIDPolicy.for_env(env)
    obs, info = env.reset(seed=1)
    steps = []
    while True:
        obs, _, term, trunc, info = env.step(pid(obs))
        steps.append(info)
        if term or trunc:
            return env, steps


def test_success_is_the_settled_window_then_the_mass_and_its_credit_is_the_windows_progress():
    env, steps = _pid_episode()
    cfg = env.config
    success = [i["is_success"] for i in steps]
    first = success.index(True)  # the paper's scenario under the paper's PID succeeds (README)
    for k, info in enumerate(steps):
        if info["is_success"]:
            assert info["settled_time"] >= cfg.settle_time - 1e-9
            assert abs(info["poured_mass"] - info["target_mass"]) <= cfg.mass_tolerance
    assert steps[first]["settled_time"] == pytest.approx(cfg.settle_time, abs=cfg.step_time)
    # the settled time counts agent steps without a break: it restarts at zero whenever a condition fails
    times = np.array([i["settled_time"] for i in steps])
    grew = np.diff(times) > 0
    np.testing.assert_allclose(np.diff(times)[grew], cfg.step_time, rtol=1e-9)
    assert np.all(times[1:][~grew] == 0.0)
    # the success term is the settled window's progress (potential-based): its running sum is the credit
    credit = np.cumsum([i["reward_terms"]["success"] for i in steps])
    within = np.array([abs(i["poured_mass"] - i["target_mass"]) <= cfg.mass_tolerance for i in steps])
    expected = within * (cfg.w_band + cfg.w_success * np.minimum(times / cfg.settle_time, 1.0))
    np.testing.assert_allclose(credit, expected, atol=1e-9)
    full = cfg.w_band + cfg.w_success
    assert credit[first] == pytest.approx(full) and credit.max() <= full + 1e-9
    # the old rule (settle_time=0) succeeded at the first step that met the conditions: earlier
    _, instant = _pid_episode(settle_time=0.0)
    first_instant = [i["is_success"] for i in instant].index(True)
    assert first_instant < first
    assert instant[first_instant]["settled_time"] == pytest.approx(cfg.step_time)


def test_the_terminating_env_ends_at_the_first_success_of_the_running_one():
    _, steps = _pid_episode()
    first = [i["is_success"] for i in steps].index(True)
    env = PourEnv()
    pid = IDPIDPolicy.for_env(env)
    obs, _ = env.reset(seed=1)
    for k in range(len(steps)):
        obs, _, term, _, info = env.step(pid(obs))
        if term:
            break
    assert k == first and info["is_success"] and info["status"] == "success"


def test_the_evaluations_success_is_the_terminating_envs():
    """run_episodes runs the whole horizon (20 g over-pour limit, no termination at success) and reads the
    task's success off the trajectory: the same episodes and times as the terminating env's."""
    seeds = list(evaluation.eval_seeds(24))
    batch = evaluation.run_episodes(IDPIDPolicy(), seeds, {"randomize": "default"})
    venv = PourVectorEnv(len(seeds), randomize="default")
    obs, _ = venv.reset(seed=seeds)
    pid, ended = IDPIDPolicy(), np.zeros(len(seeds), bool)
    success, length = np.zeros(len(seeds), bool), np.zeros(len(seeds), int)
    for k in range(1, venv.max_episode_steps + 1):
        obs, _, term, trunc, info = venv.step(pid.predict(obs)[0])
        new = (term | trunc) & ~ended
        success[new], length[new] = info["is_success"][new], k
        ended |= term | trunc
        if ended.all():
            break
    np.testing.assert_array_equal(batch.metrics["success"], success)
    assert 0 < success.sum() < len(seeds)
    cfg = venv.config
    start = batch.metrics["pouring_time_s"][success]  # the settled window's start: settle_time before the end
    np.testing.assert_allclose(start + cfg.settle_time, length[success] * cfg.step_time, atol=1e-9)
    assert np.all(np.isnan(batch.metrics["pouring_time_s"][~success]))


def test_the_default_settle_time_covers_two_periods_of_the_slowest_slosh_mode():
    slowest = math.inf
    for h_s0 in scenarios.HARD_RANGES["h_s0"]:
        for r in scenarios.HARD_RANGES["R_scale"]:
            plant = PAPER.replace(R=PAPER.R * r)
            m_p0 = PAPER.m_p0 * h_s0 / PAPER.h_s0 * r
            lowest = h_s0 * (1 - scenarios.HARD_RANGES["target_mass"][1] / m_p0)  # after the largest target
            slowest = min(slowest, plant.slosh_frequency(lowest))
    assert 2.0 / slowest <= PourConfig().settle_time


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper_pid", "metaheuristic_pid", "cmaes_pid", "ppo_w3", "ppo_w3_measured",
                                  "ppo_pid_gains", "ppo_lqg_residual", "ppo_weighing_residual", pytest.param("ppo_w3_noise", marks=pytest.mark.xfail(
                                      strict=True, reason="27 of its 30 successes are still within the tolerance at the horizon's end "
                                      "(90 %; agents/pretrained/README.md)"))])  # fmt: skip
def test_every_shipped_controllers_successes_end_the_horizon_within_the_tolerance(name):
    """Issue 19's acceptance: 64 scenarios of the training distribution, the controller running on after its
    success to the end of the horizon: at least 97 % of its successes are still within the mass tolerance."""
    from benchmarks import compare

    c = compare.REGISTRY[name]()
    m = evaluation.run_episodes(c.make_policy(), evaluation.eval_seeds(64), {"randomize": "default",
                                                                            **c.env_kwargs}).metrics  # fmt: skip
    won = m["success"] == 1
    assert won.sum() >= 8, name
    final = m["mass_error_kg"][won] <= PourConfig().mass_tolerance
    assert final.mean() >= 0.97, (name, int(won.sum()), int(final.sum()))


# 2. One truncation rule ---------------------------------------------------------------------


@pytest.mark.parametrize("frame_skip", [1, 5])
@pytest.mark.parametrize("episode_time", [5.0, 15.0])
def test_every_entry_point_truncates_after_episode_time(frame_skip, episode_time):
    kw = {"frame_skip": frame_skip, "episode_time": episode_time}
    expected = round(episode_time / (0.01 * frame_skip))
    upright = np.array([1.0], np.float32)  # w3 = 0.1 rad: nothing pours, nothing ends the episode early
    env = gym.make("Pour-v0", **kw)
    env.reset(seed=0)
    lengths = [next(k for k in range(1, 2 * expected) if env.step(upright)[3])]
    venv = gym.make_vec("Pour-v0", num_envs=2, **kw)
    venv.reset(seed=0)
    lengths.append(next(k for k in range(1, 2 * expected) if venv.step(np.tile(upright, (2, 1)))[3].all()))
    sb3 = PourSB3VecEnv(2, **kw)
    sb3.reset()
    lengths.append(next(k for k in range(1, 2 * expected) if sb3.step(np.tile(upright, (2, 1)))[2].all()))
    assert lengths == [expected] * 3


# 3. Sensors -----------------------------------------------------------------------------------


def _run(env, actions, seed=4):
    obs = [env.reset(seed=seed)[0]]
    for a in actions:
        obs.append(env.step(a)[0])
    return np.array(obs, dtype=np.float64)


ACTIONS = np.random.default_rng(0).uniform(0.1, 0.6, (400, 1)).astype(np.float32)
"""w3 between -0.62 and -0.22 rad: pours, but no episode ends within 400 steps (with the mass_tolerance below)."""


def test_sensor_noise_has_its_standard_deviation_per_kind_and_e_t_shares_q_t_s():
    kw = {"observation": "full", "randomize": "default", "terminate_on_success": False, "mass_tolerance": 0.5}
    noise = {"joint_angle": 0.01, "joint_rate": 0.02, "liquid_angle": 0.03, "liquid_rate": 0.04, "level": 0.002,
             "load_cell": 0.005}  # fmt: skip
    clean, noisy = _run(PourEnv(**kw), ACTIONS), _run(PourEnv(sensor_noise=noise, **kw), ACTIONS)
    env = PourEnv(**kw)
    env.reset(seed=4)
    s = env.scenario
    entries = observations.LAYOUTS["full"]
    for j, e in enumerate(entries):
        diff = (noisy[:, j] - clean[:, j]) * e.scale  # physical units (before clipping, which is not reached)
        if e.sensor is None:
            assert np.all(diff == 0.0), e.key
            continue
        per = {"poured_mass": s.nominal.m_p0, "h_s": s.nominal.h_s0}.get(e.channel, 1.0)
        assert np.std(diff * per) == pytest.approx(noise[e.sensor], rel=0.15), e.key
    qt, et = (observations._W3_KEYS.index(k) for k in ("q_t", "e_t"))
    np.testing.assert_allclose((noisy[:, et] - clean[:, et]) * 0.5, -(noisy[:, qt] - clean[:, qt]), atol=1e-6)


def test_sensor_delay_shows_each_kind_its_value_that_many_agent_steps_ago():
    kw = {"observation": "load_cell", "frame_skip": 5, "terminate_on_success": False}
    gentle = ACTIONS[:80]
    clean = _run(PourEnv(**kw), gentle)
    late = _run(PourEnv(sensor_delay={"joint_angle": 15, "load_cell": 10}, **kw), gentle)
    assert clean[-1, observations.O_POURED] > 0.0  # the load cell moved
    entries = observations.LAYOUTS["load_cell"]
    for j, e in enumerate(entries):
        d = {"joint_angle": 3, "load_cell": 2}.get(e.sensor, 0)  # control periods / frame_skip
        expected = np.concatenate([np.repeat(clean[:1, j], d), clean[: len(clean) - d, j]])
        np.testing.assert_array_equal(late[:, j], expected, err_msg=e.key)
    # the vector env's envs see the same as the scalar env's
    venv = PourVectorEnv(1, sensor_delay={"joint_angle": 15, "load_cell": 10}, **kw)
    obs = [venv.reset(seed=4)[0][0]]
    for a in gentle:
        obs.append(venv.step(a[None])[0][0])
    np.testing.assert_array_equal(np.array(obs, dtype=np.float64), late)


def test_sensor_noise_is_reproducible_from_the_seed_and_leaves_the_scenario_draws_alone():
    kw = {"randomize": "default", "sensor_noise": "robot", "sensor_delay": "robot", "observation": "load_cell",
          "terminate_on_success": False, "mass_tolerance": 0.5}  # fmt: skip
    a, b = _run(PourEnv(**kw), ACTIONS[:50]), _run(PourEnv(**kw), ACTIONS[:50])
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, _run(PourEnv(**kw), ACTIONS[:50], seed=5))
    env, plain = PourEnv(**kw), PourEnv(randomize="default")
    for seed in range(3):
        env.reset(seed=seed)
        plain.reset(seed=seed)
        assert env.scenario.values == plain.scenario.values


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"sensor_noise": {"encoder": 0.1}}, "sensor_noise['encoder']"),
        ({"sensor_noise": {"joint_rate": -1.0}}, "sensor_noise['joint_rate']"),
        ({"sensor_noise": "lab"}, "sensor_noise"),
        ({"sensor_delay": -1}, "sensor_delay"),
        ({"sensor_delay": {"load_cell": 2.5}}, "sensor_delay['load_cell']"),
        ({"sensor_delay": {"load_cell": 7}, "frame_skip": 5}, "sensor_delay['load_cell']"),
        ({"settle_time": -1.0}, "settle_time"),
        ({"terminate_on_success": "no"}, "terminate_on_success"),
        ({"observation": "full", "action_mode": "pid_gains"}, "observation"),
        ({"observation": "scenario"}, "observation"),
        ({"action_mode": "pid_gains", "sensor_noise": "robot"}, "sensor_noise"),
    ],
)
def test_bad_protocol_options_raise_one_line_naming_the_field(kwargs, field):
    with pytest.raises(ValueError) as e:
        PourConfig(**kwargs)
    assert str(e.value).startswith(field) and "\n" not in str(e.value)


def test_cost_is_the_slosh_limit_and_the_failures():
    env = PourEnv(randomize="default", q_l_limit=0.005)
    env.reset(seed=2)
    seen = set()
    for _ in range(600):  # tilt far: slosh, then over-pour
        _, _, term, _, info = env.step(np.array([-1.0], np.float32))
        assert info["cost"] == (abs(info["q_l"]) > 0.005) + float(info["overpour"] or info["out_of_domain"])
        seen.add(info["cost"])
        if term:
            break
    assert info["overpour"] and {0.0, 1.0} <= seen | {0.0} and info["cost"] >= 1.0
    venv = PourVectorEnv(3, randomize="default", q_l_limit=0.005)
    venv.reset(seed=2)
    _, _, _, _, infos = venv.step(np.full((3, 1), -1.0))
    np.testing.assert_array_equal(infos["cost"], (np.abs(infos["q_l"]) > 0.005) + infos["overpour"] * 1.0)
    tipped = PourEnv(mass_tolerance=1.0)  # out of the domain: the worst event costs too (its q_l is restored)
    tipped.reset(seed=0, options={"target_mass": 0.05, "dq_t0": 0.0, "dq_l0": 5.0, "R_scale": 0.5, "h_s0": 0.1})
    for _ in range(1500):  # a narrow tank at full tilt (test_fuzz's TIPPED): the level leaves the domain
        _, _, term, _, info = tipped.step(np.array([-1.0], np.float32))
        if term:
            break
    assert info["out_of_domain"] and info["cost"] >= 1.0


# 4. Scenario draws that stay paired ------------------------------------------------------------


@pytest.mark.parametrize("key", scenarios.KEYS)
def test_fixing_one_scenario_key_leaves_every_other_draw_unchanged(key):
    ranges = scenarios.HARD_RANGES
    env = PourEnv(randomize=ranges)
    fixed_value = {"target_mass": 0.3, "h_s0": 0.13, "c_scale": 1.5, "m_t_scale": 0.9, "R_scale": 1.05,
                   "dq_t0": -0.1, "dq_l0": 0.2}[key]  # fmt: skip
    for seed in range(8):
        env.reset(seed=seed)
        drawn = dict(env.scenario.values)
        env.reset(seed=seed, options={key: fixed_value})
        fixed = dict(env.scenario.values)
        assert fixed[key] == fixed_value
        assert {k: v for k, v in fixed.items() if k != key} == {k: v for k, v in drawn.items() if k != key}
    # randomising one more key (the tank width) leaves the default distribution's draws as they were
    a, b = PourEnv(randomize="default"), PourEnv(randomize="hard")
    a.reset(seed=3)
    b.reset(seed=3)
    assert {k: v for k, v in b.scenario.values.items() if k != "R_scale"} == {
        k: v for k, v in a.scenario.values.items() if k != "R_scale"
    }


# 5. Registered levels ---------------------------------------------------------------------------


@pytest.mark.parametrize("env_id", list(pour_env.VARIANTS))
def test_every_registered_level_passes_both_checkers_and_carries_its_kwargs(env_id):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = gym.make(env_id)
    for k, v in pour_env.VARIANTS[env_id].items():
        assert getattr(env.unwrapped.config, k) == PourConfig(**{k: v}).__getattribute__(k), k
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env.unwrapped)
        sb3_checker.check_env(env, warn=True)
    env.close()


# 6. Metrics and intervals ------------------------------------------------------------------------


def test_bootstrap_interval_resamples_runs_then_episodes():
    lo, hi = evaluation.bootstrap_ci(np.full(30, 0.25))
    assert lo == hi == 0.25
    coin = np.tile([0.0, 1.0], 200)  # a success rate of 0.5 over 400 episodes: normal approx. +-0.049
    lo, hi = evaluation.bootstrap_ci(coin)
    assert lo == pytest.approx(0.5 - 1.96 * 0.025, abs=0.01) and hi == pytest.approx(0.5 + 1.96 * 0.025, abs=0.01)
    # two runs (seeds) that disagree completely: resampling the runs spans both; episodes alone would not
    lo, hi = evaluation.bootstrap_ci([np.zeros(50), np.ones(50)])
    assert lo == 0.0 and hi == 1.0
    assert np.isnan(evaluation.bootstrap_ci(np.full(5, np.nan))).all()


def test_paired_differences_pair_episodes_and_judge_each_measure_by_its_better_side():
    rng = np.random.default_rng(0)
    drawn = rng.uniform(0.0, 0.03, 64)  # what each scenario decides: most of max |q_l|
    ref = {
        "success_final": np.r_[np.ones(16), np.zeros(48)],
        "pouring_time_s": np.r_[np.full(16, 9.0), np.full(48, np.nan)],
        "q_l_abs_max": drawn,
        "overpour_kg": np.full(64, 0.003),
    }
    run = {
        "success_final": np.ones(64),
        "pouring_time_s": np.r_[np.full(12, 3.0), np.full(4, np.nan), np.full(48, 3.0)],
        "q_l_abs_max": drawn - 0.0005,  # 0.0005 rad less in every scenario: unpaired intervals overlap
        "overpour_kg": np.full(64, 0.003),
    }
    d = evaluation.paired_differences([run], ref)
    assert d["success_final"]["mean"] == pytest.approx(0.75) and d["success_final"]["better"]
    assert d["pouring_time_s"]["n"] == 12 and d["pouring_time_s"]["mean"] == pytest.approx(-6.0)  # both succeeded
    assert d["pouring_time_s"]["better"]
    assert d["q_l_abs_max"]["ci_high"] == pytest.approx(-0.0005) and d["q_l_abs_max"]["better"]
    ci_run, ci_ref = evaluation.bootstrap_ci(run["q_l_abs_max"]), evaluation.bootstrap_ci(ref["q_l_abs_max"])
    assert ci_run[1] > ci_ref[0]  # unpaired, the two intervals overlap
    assert not d["overpour_kg"]["better"]  # a tie is not better
    worse = {**run, "q_l_abs_max": drawn + 0.0005}
    assert not evaluation.paired_differences([worse], ref)["q_l_abs_max"]["better"]
    assert not evaluation.paired_differences([ref], run)["success_final"]["better"]  # the sign: higher is better
    assert not evaluation.paired_differences([ref], ref)["success_final"]["better"]  # a tie on a higher-is-better one
    for pairs, better in ((9, False), (evaluation.MIN_PAIRS, True)):  # too few pairs are no evidence
        few = {**run, "pouring_time_s": np.r_[np.full(pairs, 3.0), np.full(64 - pairs, np.nan)]}
        d = evaluation.paired_differences([few], ref)["pouring_time_s"]
        assert d["n"] == d["scenarios"] == pairs and d["better"] is better
    # five runs that pair on the same 2 scenarios: 10 pairs, and still no evidence (the scenarios count)
    two = {**run, "pouring_time_s": np.r_[np.full(2, 3.0), np.full(62, np.nan)]}
    d = evaluation.paired_differences([two] * 5, ref)["pouring_time_s"]
    assert d["n"] == 10 and d["scenarios"] == 2 and not d["better"]


def test_bootstrap_over_runs_resamples_the_scenarios_they_share():
    """Five seeds that score alike on the same 64 scenarios carry the evidence of 64 scenarios, not 320: the interval
    over runs is as wide as one run's (resampling each run's episodes on its own would narrow it by sqrt(5))."""
    x = np.random.default_rng(1).uniform(0.0, 0.03, 64)
    lo1, hi1 = evaluation.bootstrap_ci(x)
    lo5, hi5 = evaluation.bootstrap_ci([x] * 5)
    assert (hi5 - lo5) == pytest.approx(hi1 - lo1, rel=0.15)
    with pytest.raises(ValueError, match="as many episodes"):
        evaluation.bootstrap_ci([x, x[:10]])


def test_summarize_counts_only_the_episodes_where_a_metric_is_defined():
    s = evaluation.summarize({"pouring_time_s": np.array([1.0, np.nan, 3.0]), "success": np.array([1.0, 0, 1])})
    assert s["pouring_time_s"]["n"] == 2 and s["pouring_time_s"]["mean"] == 2.0
    assert s["success"]["n"] == 3 and s["success"]["mean"] == pytest.approx(2 / 3)


def test_post_success_metrics_cover_successes_only_and_read_the_trajectory():
    batch = evaluation.run_episodes(IDPIDPolicy(), evaluation.eval_seeds(16), {"randomize": "default"}, record=True)
    m, t, poured = batch.metrics, batch.t, batch.traj["poured_mass"]
    won = m["success"] == 1
    assert 0 < won.sum() < 16
    for k in evaluation.SUCCESS_ONLY:
        assert np.all(np.isfinite(m[k][won])) and np.all(np.isnan(m[k][~won])), k
    settle = PourConfig().settle_time
    for i in np.flatnonzero(won):  # the success step is settle_time after the pour ended (a window of steps)
        k = int(round((m["pouring_time_s"][i] + settle) / (t[1] - t[0])))
        assert m["poured_after_success_kg"][i] == pytest.approx(poured[-1, i] - poured[k, i], abs=1e-12)
    final = np.abs(poured[-1] - batch.traj["target_mass"])
    np.testing.assert_allclose(m["mass_error_kg"], final, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(m["success_not_final"][won], final[won] > PourConfig().mass_tolerance)


def test_run_episodes_options_change_only_the_values_they_give():
    seeds = list(evaluation.eval_seeds(3))
    base = evaluation.run_episodes(IDPIDPolicy(), seeds, {"randomize": "default"}, record=True)
    opts = evaluation.run_episodes(IDPIDPolicy(), seeds, {"randomize": "default"}, options=[{"c_scale": 2.0}] * 3,
                                   record=True)  # fmt: skip
    np.testing.assert_array_equal(opts.traj["target_mass"], base.traj["target_mass"])  # same draws, c changed
    assert not np.array_equal(opts.metrics["control_effort"], base.metrics["control_effort"])


def test_an_envs_noise_depends_on_its_seed_not_on_its_batch():
    kw = {"randomize": "default", "sensor_noise": "robot", "observation": "load_cell"}
    small, large = PourVectorEnv(2, **kw), PourVectorEnv(5, **kw)
    a, _ = small.reset(seed=[7, 8])
    b, _ = large.reset(seed=[7, 8, 9, 10, 11])
    env = PourEnv(**kw)
    c, _ = env.reset(seed=7)
    np.testing.assert_array_equal(a[:2], b[:2])
    np.testing.assert_array_equal(a[0], c)
    for _ in range(20):
        act = np.full((2, 1), 0.3, np.float32)
        a = small.step(act)[0]
        b = large.step(np.full((5, 1), 0.3, np.float32))[0]
        c = env.step(act[0])[0]
        np.testing.assert_array_equal(a[:2], b[:2])
        np.testing.assert_array_equal(a[0], c)


def test_wilson_interval_is_the_textbook_one():
    lo, hi = evaluation.wilson_ci(8, 10)  # Wilson (1927); e.g. Brown, Cai & DasGupta (2001), Table 2 scale
    z = 1.959963984540054
    p, n = 0.8, 10
    centre = (p + z**2 / (2 * n)) / (1 + z**2 / n)
    half = z / (1 + z**2 / n) * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2))
    assert (lo, hi) == pytest.approx((centre - half, centre + half), abs=1e-12)
    lo, hi = evaluation.wilson_ci(32, 32)
    assert hi == 1.0 and lo == pytest.approx(0.8928, abs=1e-4)  # an all-success sample is not certainty
    s = evaluation.summarize({"success": np.ones(32)})
    assert s["success"]["ci_low"] == pytest.approx(lo)


def test_a_controller_may_not_change_the_task():
    with pytest.raises(ValueError, match="settle_time"):
        evaluation.Controller("lenient", IDPIDPolicy, {"settle_time": 0.0, "frame_skip": 1})

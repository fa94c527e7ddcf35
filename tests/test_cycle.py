"""The whole pour (task="cycle", PourCycle-v0): the env's API, its task rule and reward, the classical cycle
controller against the ratchet, and the cycle's tuning and comparison from the command line."""

import json
import math
import pathlib

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import pour_env  # noqa: F401  (registers the ids)
from pour_env import CYCLE_EPISODE_TIME, evaluation, task
from pour_env.config import PourConfig
from pour_env.env import PourEnv
from pour_env.params import PAPER

ROOT = pathlib.Path(__file__).resolve().parents[1]

CYCLE_IDS = ("PourCycle-v0", "PourCycleRandom-v0")


@pytest.mark.parametrize("env_id", CYCLE_IDS)
def test_both_env_checkers_pass(env_id):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    check_env(gym.make(env_id).unwrapped, skip_render_check=True)
    sb3_check_env(gym.make(env_id).unwrapped, warn=True)


@pytest.mark.parametrize("env_id", CYCLE_IDS)
def test_the_cycle_starts_upright_at_rest_below_the_rim(env_id):
    env = gym.make(env_id)
    for seed in range(5):
        _, info = env.reset(seed=seed)
        e = env.unwrapped
        X = e.core.X[0]
        assert X[2] == 0.0 and X[3] == 0.0 and X[6] == 0.0  # q_t, q_l, dq_t
        assert info["poured_mass"] == 0.0 and not info["outflowing"]
        p = e.core.scenarios[0].plant
        assert p.rim_level(info["eta"]) > p.h_s0  # the surface below the rim
    assert env.unwrapped.config.episode_time == CYCLE_EPISODE_TIME


def test_the_cycle_refuses_pid_gains_naming_the_field():
    with pytest.raises(ValueError, match="action_mode = 'pid_gains'.*task='cycle'"):
        PourEnv(task="cycle", action_mode="pid_gains")
    with pytest.raises(ValueError, match="task = 'spill'"):
        PourEnv(task="spill")
    with pytest.raises(ValueError, match="upright_tolerance"):
        PourEnv(task="cycle", upright_tolerance=0.0)


def test_over_pouring_on_the_way_up_fails_the_cycle():
    env = gym.make("PourCycle-v0")
    env.reset(seed=0)
    for _ in range(500):
        *_, term, _, info = env.step(np.array([PourEnv.w3_to_action(-1.2)], dtype=np.float32))
        if term:
            break
    assert info["status"] == "overpour" and info["overpour"]


pytest.importorskip("casadi")
pytest.importorskip("control")

from baselines import cycle, shaping  # noqa: E402
from pour_env.vector import PourVectorEnv  # noqa: E402


def _cycle_run(policy, seeds, **config):
    cfg = PourConfig(task="cycle", episode_time=CYCLE_EPISODE_TIME, **config)
    return evaluation.run_episodes(policy, seeds, cfg, record=True)


def test_the_classical_cycle_succeeds_and_pours_what_the_ratchet_predicts():
    """Acceptance: on the nominal cycle the classical controller succeeds (back upright, settled, within 5 g),
    and the poured mass is the ratchet's prediction from the largest eta reached (eq. (5)), to the difference
    between eta sampled every 10 ms and its peak inside a step."""
    b = _cycle_run(cycle.CyclePID(), [1000])
    m = b.metrics
    assert m["success"][0] == 1.0 and m["success_final"][0] == 1.0
    eta = b.traj["q_l"][:, 0] - b.traj["q_t"][:, 0]
    predicted = PAPER.poured_mass(PAPER.rim_level(np.nanmax(eta)))
    poured = b.traj["poured_mass"][-1, 0]
    assert poured == pytest.approx(predicted, abs=2e-5)
    assert abs(poured - b.traj["target_mass"][0]) <= 0.005
    q_t = b.traj["q_t"][:, 0]
    assert abs(q_t[-1]) <= 0.02 and np.nanmin(q_t) < -0.5  # it tilted to pour and came back
    k = np.nanargmin(q_t)
    assert m["poured_after_max_tilt_kg"][0] == pytest.approx(poured - b.traj["poured_mass"][k, 0])
    j = k + np.flatnonzero(q_t[k:] > q_t[k] + evaluation.RETURN_MARGIN)[0]  # back 0.05 rad: the return
    assert m["poured_during_return_kg"][0] == pytest.approx(poured - b.traj["poured_mass"][j, 0])
    assert m["poured_during_return_kg"][0] <= 1e-6  # the shaped return pours nothing


def _infos(policy, config, steps):
    """The infos of one env of ``config`` under ``policy`` (a model-based PolicyPredictor), seed 0."""
    venv = PourVectorEnv(1, config=config)
    obs, _ = venv.reset(seed=[0])
    policy.begin(venv)
    infos, start = [], np.ones(1, dtype=bool)
    for _ in range(steps):
        action, _ = policy.predict(obs, episode_start=start)
        start[:] = False
        obs, reward, term, trunc, info = venv.step(action)
        terms = {k: float(v[0]) for k, v in info["reward_terms"].items() if not k.startswith("_")}
        assert reward[0] == pytest.approx(sum(terms.values()), abs=1e-12)
        infos.append({**{k: info[k][0] for k in ("poured_mass", "target_mass", "is_success")}, "terms": terms,
                      "q_t": venv.core.X[0, 2]})  # fmt: skip
        if term[0] or trunc[0]:
            break
    return infos


def test_success_needs_the_tank_back_upright_and_the_return_term_pays_for_it():
    """The cycle controller that never turns back (hold_time beyond the episode) pours the target and settles, but
    never succeeds in the cycle; the return term charges w_return |q_t| T from the step the mass is in the band on
    (0 before). The outpouring task's shaped PID, which stays tilted, succeeds there."""
    config = PourConfig(task="cycle", episode_time=10.0, terminate_on_success=False)
    infos = _infos(cycle.CyclePID(hold_time=100.0), config, 1000)
    tol, w, T = config.mass_tolerance, config.w_return, config.step_time
    assert len(infos) == 1000 and not any(i["is_success"] for i in infos)
    assert abs(infos[-1]["poured_mass"] - infos[-1]["target_mass"]) <= tol  # poured, settled, still tilted
    for i in infos:
        reached = i["poured_mass"] >= i["target_mass"] - tol
        assert i["terms"]["return"] == (pytest.approx(-w * abs(i["q_t"]) * T, rel=1e-12) if reached else 0.0)
    pour = _infos(shaping.ShapedPID(), PourConfig(episode_time=10.0, terminate_on_success=False), 1000)
    assert any(i["is_success"] for i in pour) and all(i["terms"]["return"] == 0.0 for i in pour)


def test_the_cycle_reference_visits_its_waypoints_and_waits_for_the_tank():
    """ShapedMoves: the reference ends exactly upright; the return starts only once the tank has arrived at q_dt
    (within ARRIVAL_TOLERANCE, slower than ARRIVAL_RATE) and HOLD_TIME has passed."""
    wp = [np.array([0.0]), np.array([-0.4]), np.array([-0.6]), np.array([0.0])]
    moves = cycle.ShapedMoves("zvd", wp, (1.0, 1.0, 1.0), (0.0, 0.5), (None, (0.002, 0.01)))
    omega, zeta, dt = np.array([15.0]), np.array([0.08]), 0.01
    far, there = (np.array([-0.5]), np.array([0.0])), (np.array([-0.6]), np.array([0.0]))
    r = []
    for k in range(1000):
        moves.tank = far if k < 600 else there  # the tank arrives at 6 s
        r.append(moves.step(dt, omega, zeta)[0])
    r = np.array(r)
    assert r[-1] == 0.0
    assert np.min(r) == pytest.approx(-0.6)
    assert moves.start[2, 0] == pytest.approx(6.0 + 0.5)
    assert np.all(r[(np.arange(1000) * dt) < 6.5 - 1e-9][-300:] == pytest.approx(-0.6))


def test_the_cycle_objective_ranks_a_failing_controller_worse():
    obj = cycle.CycleObjective(n_scenarios=2)
    cost = obj(np.array([cycle.SHAPED_GAINS, (0.0, 0.0, 0.0)]))
    assert cost[0] < 1.0 < cost[1] + 1e-12  # the shaped gains succeed everywhere; no integrator: not within 5 g
    assert np.all(np.isfinite(cost))


@pytest.mark.slow
def test_pour_tune_task_cycle_writes_its_report(pour, tmp_path):
    out = tmp_path / "cycle.json"
    r = pour("tune", "--task", "cycle", "--budget", "4", "--no-progress", "--json", str(out), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    report = json.loads(out.read_text())
    assert report["task"] == "cycle" and len(report["gains"]) == 3 and report["evaluations"] == 4
    assert set(report["scores"]) == {"gains", "paper_gains", "shaped_gains"}
    assert report["cost"] == pytest.approx(report["scores"]["gains"]["cost"])
    bad = pour("tune", "--task", "cycle", "--model", "linear", cwd=tmp_path)
    assert bad.returncode == 2 and "--model" in bad.stderr and "Traceback" not in bad.stderr


@pytest.mark.slow
def test_pour_compare_task_cycle_has_its_own_table_and_figures(pour, tmp_path):
    r = pour(
        "compare", "--task", "cycle", "--quick", "--seeds", "2", "--controllers", "cycle_pid", "paper_pid",
        "--out", str(tmp_path), cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    for name in ("compare.md", "compare.csv", "compare.json", "compare_metrics.png", "compare_cycle_trajectories.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    data = json.loads((tmp_path / "compare.json").read_text())
    assert data["task"] == "cycle" and set(data["scenarios"]) == {"cycle", "cycle_default"}
    rows = data["controllers"]
    assert rows["cycle_pid"]["by_scenario"]["cycle"]["success"]["mean"] == 1.0
    assert rows["paper_pid"]["overall"]["success"]["mean"] == 0.0  # the outpouring controller never returns
    bad = pour("compare", "--task", "cycle", "--scenarios", "paper", cwd=tmp_path)
    assert bad.returncode == 2 and "cycle_default" in bad.stderr
    for args, named in ((["--task", "cycle", "--controllers", "ppo_w3"], "ppo_w3 (pour)"),
                        (["--controllers", "ppo_cycle", "--scenarios", "paper"], "ppo_cycle (cycle)")):  # fmt: skip
        bad = pour("compare", *args, "--out", str(tmp_path / "x"), cwd=tmp_path)
        assert bad.returncode == 2 and named in bad.stderr and "Traceback" not in bad.stderr


def test_the_outpouring_task_is_the_paper_s_whatever_the_cycle_options():
    """upright_tolerance and w_return act only in the cycle: Pour-v0 with other values steps identically."""
    a, b = gym.make("Pour-v0"), gym.make("Pour-v0", upright_tolerance=1e-4, w_return=100.0)
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=3)
    for k in range(300):
        act = np.array([math.sin(0.05 * k)], dtype=np.float32)
        ra, rb = a.step(act), b.step(act)
        assert np.array_equal(ra[0], rb[0]) and ra[1] == rb[1] and ra[2:4] == rb[2:4]
        assert ra[4]["reward_terms"]["return"] == 0.0
        if ra[2] or ra[3]:
            break
    assert task.TERM_NAMES[-1] == "return"


def test_pour_evaluate_scores_a_whole_pour_run_on_its_own_task_and_refuses_to_pool_tasks(pour, tmp_path):
    from agents.evaluate import CYCLE_FAMILY

    out = tmp_path / "e.json"
    r = pour("evaluate", "--model", "agents/pretrained/ppo_cycle", "--episodes", "2", "--json", str(out), cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert json.loads(out.read_text())["family"] == CYCLE_FAMILY
    bad = pour("evaluate", "--model", "agents/pretrained/ppo_cycle", "agents/pretrained/ppo_w3", "--episodes", "1",
               cwd=ROOT)  # fmt: skip
    assert bad.returncode == 2 and "different tasks" in bad.stderr and "Traceback" not in bad.stderr

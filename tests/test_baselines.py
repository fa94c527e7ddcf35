"""The paper's controller as a policy, the tuning objective and the tuners (baselines/)."""

import json
import math
import time

import gymnasium as gym
import numpy as np
import pytest
import scipy.linalg

import pour_env  # noqa: F401  (registers Pour-v0)
from baselines import objective as ob
from baselines import paper
from baselines.metrics import settling_time
from baselines.policy import IDPIDPolicy, load_gains
from baselines.tuners import METHODS, cmaes, de, metaheuristic, tune
from pour_env import linear, sim
from pour_env.control import GAIN_HIGH, GAIN_LOW, PAPER_GAINS, W3_RANGE
from pour_env.env import PourEnv
from pour_env.evaluation import outflow_interruptions
from pour_env.params import PAPER

# IDPIDPolicy ---------------------------------------------------------------------------


def _run_policy(env, policy, n_max=3000):
    obs, _ = env.reset(seed=0)
    states, rewards = [env.unwrapped.state], []
    start = True
    for _ in range(n_max):
        a, _ = policy.predict(obs, episode_start=np.array([start]))
        start = False
        obs, r, term, trunc, info = env.step(a)
        states.append(env.unwrapped.state)
        rewards.append(r)
        if term or trunc:
            break
    return np.array(states), np.array(rewards), info


def test_policy_reproduces_pour_paper_through_the_env():
    """The policy in Pour-v0 follows `pour paper --control-period 0.01` (same sampled PID, 10 ms RK4 steps);
    the only difference is the float32 observation."""
    X, rewards, info = _run_policy(PourEnv(), IDPIDPolicy())
    assert info["status"] == "success" and len(X) > 500
    ref = paper.run(t_end=(len(X) - 1) * 0.01, control_period=0.01).traj.X
    assert ref.shape == X.shape
    np.testing.assert_allclose(X[:, : sim.HS], ref[:, : sim.HS], atol=1e-6)
    np.testing.assert_allclose(X[:, sim.HS], ref[:, sim.HS], atol=1e-9)
    # and it earns what the env's own PID mode earns with the paper's gains
    env = PourEnv(action_mode="pid_gains")
    env.reset(seed=0)
    _, ret, *_ = env.step(PourEnv.gains_to_action(np.array(PAPER_GAINS)))
    assert rewards.sum() == pytest.approx(ret, abs=1e-6)


def test_policy_batched_in_evaluate_policy_equals_single():
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    env = PourEnv(action_mode="pid_gains")
    env.reset(seed=0)
    _, ret, _, _, info = env.step(PourEnv.gains_to_action(np.array(PAPER_GAINS)))
    venv = make_vec_env("Pour-v0", n_envs=2, seed=0)
    returns, lengths = evaluate_policy(IDPIDPolicy(), venv, n_eval_episodes=4, return_episode_rewards=True, warn=False)
    np.testing.assert_allclose(returns, ret, atol=1e-6)
    assert set(lengths) == {info["steps"]}


def test_policy_batch_rows_are_independent_and_match_single_calls():
    rng = np.random.default_rng(1)
    obs = PourEnv().observation_space.sample().astype(np.float64)[None].repeat(3, 0)
    obs[:, 5] = rng.uniform(-0.5, 0.5, 3)  # dq_t
    obs[:, 6] = rng.uniform(-0.4, 0.4, 3)  # e_t / 0.5
    batch = IDPIDPolicy()
    singles = [IDPIDPolicy() for _ in range(3)]
    for k in range(5):
        a, z = batch.predict(obs, episode_start=np.full(3, k == 0))
        for i, p in enumerate(singles):
            ai, zi = p.predict(obs[i], episode_start=np.array([k == 0]))
            assert ai.shape == (1,) and zi.shape == (1,)
            assert a[i, 0] == ai[0] and z[i] == zi[0]
    assert a.shape == (3, 1) and a.dtype == np.float32


def test_policy_law_integrator_and_reset():
    f1, f2, f3 = 1.0, 0.5, 2.0
    p = IDPIDPolicy((f1, f2, f3), step_time=0.02)
    obs = np.zeros(10, dtype=np.float32)
    obs[5], obs[6] = -0.1, 0.2 / 0.5  # dq_t = -0.1 rad/s, e_t = 0.2 rad
    w3_0 = -PAPER.eta_c0 + f1 * 0.2 + f2 * 0.1
    a0, z = p.predict(obs, episode_start=[True])
    assert PourEnv.action_to_w3(a0[0]) == pytest.approx(w3_0, abs=1e-6)
    assert z[0] == pytest.approx(0.02 * 0.2)
    a1, _ = p.predict(obs)  # z advanced: w3 += f3 * T * e
    assert PourEnv.action_to_w3(a1[0]) == pytest.approx(w3_0 + f3 * 0.004, abs=1e-6)
    a2, _ = p.predict(obs, episode_start=[True])  # reset
    assert a2[0] == a0[0]
    a3, _ = p.predict(obs, state=np.array([0.0]))  # explicit state wins
    assert a3[0] == a0[0]
    # w3 is clipped to the env's range
    obs[6] = 10.0
    a, _ = IDPIDPolicy().predict(obs, episode_start=[True])
    assert a[0] == pytest.approx(PourEnv.w3_to_action(W3_RANGE[1]))
    with pytest.raises(ValueError):
        p.predict(np.zeros(7))
    with pytest.raises(ValueError):
        IDPIDPolicy((1.0, 2.0))


def test_policy_for_scenario_uses_the_scenarios_operating_point():
    from pour_env import scenarios

    s = scenarios.build({"h_s0": 0.13})
    assert IDPIDPolicy.for_scenario(s).w3_op == pytest.approx(-s.nominal.eta_c0)
    assert IDPIDPolicy().w3_op == pytest.approx(-PAPER.eta_c0)


# Objective ------------------------------------------------------------------------------


def test_compiled_expm_equals_scipy():
    obj = ob.PourObjective("linear")
    A, B = obj.linear_models(np.array([PAPER_GAINS, (3.0, 0.1, 1.9), (0.0, 0.0, 0.0)]))
    for a, b in zip(A, B):
        M = np.zeros((10, 10))
        M[:9, :9], M[:9, 9] = a, b
        np.testing.assert_allclose(ob._expm(M * 0.01), scipy.linalg.expm(M * 0.01), rtol=0, atol=1e-11)


def test_linearisation_is_affine_in_the_gains():
    obj = ob.PourObjective("linear")
    G = np.array([PAPER_GAINS, (3.1, 0.2, 1.7), (0.4, 3.9, 0.05)])
    A, B = obj.linear_models(G)
    for g, a, b in zip(G, A, B):
        lin = linear.linearize(tuple(g))
        np.testing.assert_allclose(a, lin.A, atol=1e-6 * np.abs(lin.A).max())
        np.testing.assert_allclose(b, lin.B[:, 0], atol=1e-6 * np.abs(lin.B).max())
    np.testing.assert_allclose(
        obj.max_real_eigenvalue(G[:1]), linear.linearize(PAPER_GAINS).eigenvalues.real.max(), rtol=1e-6
    )


def test_nonlinear_metrics_match_the_sampled_trajectory():
    """The online metrics of the batched kernel equal those read off `pour paper --control-period 0.01`."""
    obj = ob.PourObjective("nonlinear")
    r = obj.evaluate(np.array(PAPER_GAINS)).row(0)
    run = paper.run(t_end=obj.horizon, control_period=0.01)
    s = paper.signals(run)
    eta = s["eta"]
    assert r["overshoot"] == pytest.approx(eta.max() - obj.eta_target, abs=1e-12)
    assert r["q_l_abs_max"] == pytest.approx(np.abs(s["q_l"]).max(), abs=1e-12)
    assert r["eta_dot_min"] == pytest.approx(s["eta_dot"].min(), abs=1e-12)
    # one meaning of outflow_interruptions: the kernel's online count is the evaluation's count on the level
    assert r["outflow_interruptions"] == outflow_interruptions(s["h_s"]) == paper.summary(run)["outflow_interruptions"]
    assert r["outflow_interruptions"] == r["broken_stream_restarts"] == 7  # every restart here follows a fall of eta
    # one settling time: the kernel's online one is the one pour paper reads off the recorded signal
    assert r["settling_time"] == pytest.approx(settling_time(s["t"], eta, obj.eta_target), abs=1e-9)
    # the same population evaluated in one call, in any order, gives the same rows
    G = np.array([PAPER_GAINS, (1.3, 0.2, 1.99), PAPER_GAINS])
    sc = obj.evaluate(G)
    assert np.array_equal(sc.metrics[0], sc.metrics[2])
    assert sc.cost[0] == r["cost"]


def test_linear_metrics_match_a_direct_simulation():
    obj = ob.PourObjective("linear")
    g = (0.9, 0.3, 1.4)
    r = obj.evaluate(np.array(g)).row(0)
    lin = linear.linearize(g)
    M = np.zeros((10, 10))
    M[:9, :9], M[:9, 9:] = lin.A, lin.B
    E = scipy.linalg.expm(M * 0.01)
    du = obj.q_dt - lin.u_op
    x = np.zeros(9)
    eta = [PAPER.eta_c0]
    ql = [0.0]
    for _ in range(obj.n_steps):
        x = E[:9, :9] @ x + E[:9, 9] * du
        eta.append(PAPER.eta_c0 + x[3] - x[2])
        ql.append(x[3])
    eta = np.array(eta)
    t = 0.01 * np.arange(len(eta))
    assert r["overshoot"] == pytest.approx(eta.max() - obj.eta_target, abs=1e-9)
    assert r["q_l_abs_max"] == pytest.approx(np.abs(ql).max(), abs=1e-9)
    assert r["settling_time"] == pytest.approx(settling_time(t, eta, obj.eta_target), abs=1e-9)


def test_paper_gains_under_the_objective():
    """Documented in baselines/objective.py: feasible on the linearisation (eta_dot >= 0 from rest, as the
    paper's Fig. 9 claims), infeasible on the hybrid model (outflow stops and resumes 7 times)."""
    lin = ob.paper_scores(ob.PourObjective("linear"))
    assert lin["feasible"] and lin["cost"] == pytest.approx(5.30, abs=0.01)
    assert lin["outflow_interruptions"] == lin["broken_stream_restarts"] == 0
    assert lin["eta_dot_min"] >= -1e-12 and lin["overshoot"] < 0
    nl = ob.paper_scores(ob.PourObjective("nonlinear"))
    assert not nl["feasible"] and nl["cost"] > ob.INFEASIBLE_COST
    assert nl["outflow_interruptions"] == nl["broken_stream_restarts"] == 7 and nl["outflow_eta_dot_min"] < -0.1
    assert nl["overshoot"] < 0 and nl["settling_time"] == pytest.approx(5.73, abs=0.01)
    assert nl["stable"] and nl["q_l_abs_max"] < ob.Q_L_BOUND


def test_infeasible_costs_are_ordered_and_finite():
    obj = ob.PourObjective("linear")
    s = obj.evaluate(np.array([PAPER_GAINS, (-3.0, 0.0, 0.5), (0.0, 0.0, 0.0), (4.0, 0.0, 2.0)]))
    assert np.all(np.isfinite(s.cost))
    assert s.feasible[0] and not s.feasible[1:].any()
    assert s.cost[1] >= ob.INFEASIBLE_COST + ob.UNSTABLE_VIOLATION  # unstable
    assert s.cost[2] >= ob.INFEASIBLE_COST + ob.UNSETTLED_VIOLATION  # f = 0: the tank never moves
    assert np.all(s.cost[1:] > s.cost[0])
    with pytest.raises(ValueError):
        ob.PourObjective("quadratic")
    with pytest.raises(ValueError):
        obj(np.zeros((2, 2)))


def test_target_mass_moves_the_target():
    obj = ob.PourObjective("linear", target_mass=0.5)
    assert obj.eta_target == pytest.approx(-PourEnv.target_tank_angle(0.5))
    assert obj.eta_target > 1.5 * PAPER.eta_c0


# Tuners ---------------------------------------------------------------------------------


DERIVATIVE_FREE = [m for m in METHODS if m != "gradient"]
"""The tuners that only score candidates (the gradient tuner: tests/test_torch.py)."""


@pytest.mark.parametrize("method", DERIVATIVE_FREE)
def test_tuners_beat_the_paper_on_the_linearisation_and_are_deterministic(method):
    obj = ob.PourObjective("linear")
    paper_cost = ob.paper_scores(obj)["cost"]
    a = tune(method, obj, budget=400, seed=3)
    b = tune(method, ob.PourObjective("linear"), budget=400, seed=3)
    assert np.array_equal(a.gains, b.gains) and a.cost == b.cost and a.history == b.history
    assert obj.evaluate(a.gains).feasible[0] and a.cost <= paper_cost
    assert a.cost == pytest.approx(obj.evaluate(a.gains).cost[0])
    assert a.evaluations <= 450 and len(a.history) == a.iterations
    assert np.all(a.gains >= GAIN_LOW) and np.all(a.gains <= GAIN_HIGH)


@pytest.mark.parametrize("method", DERIVATIVE_FREE)
def test_tuners_find_feasible_gains_on_the_hybrid_model(method):
    obj = ob.PourObjective("nonlinear")
    paper_cost = ob.paper_scores(obj)["cost"]
    r = tune(method, obj, budget=300, seed=0)
    s = obj.evaluate(r.gains).row(0)
    assert s["feasible"] and r.cost <= paper_cost and s["settling_time"] < 3.0
    assert r.evaluations <= 300 or method == "de"


def test_tuners_validate_and_show_progress(capsys):
    obj = ob.PourObjective("linear")
    with pytest.raises(ValueError):
        tune("annealing", obj)
    with pytest.raises(ValueError):
        metaheuristic(obj, budget=0)
    r = metaheuristic(obj, budget=40, samples=20, progress=True)
    assert r.evaluations == 40
    assert "metaheuristic" in capsys.readouterr().err
    # any callable on a population works, e.g. a quadratic bowl
    bowl = cmaes(lambda X: ((X - [1.0, 2.0, 0.5]) ** 2).sum(axis=1), budget=600, seed=1)
    np.testing.assert_allclose(bowl.gains, [1.0, 2.0, 0.5], atol=1e-2)
    bowl = de(lambda X: ((X - [1.0, 2.0, 0.5]) ** 2).sum(axis=1), budget=900, seed=1)
    np.testing.assert_allclose(bowl.gains, [1.0, 2.0, 0.5], atol=5e-2)
    with pytest.raises(ValueError, match="nonlinear"):
        tune("gradient", obj)


@pytest.mark.parametrize("method", DERIVATIVE_FREE)
def test_a_time_limit_stops_a_tuner_at_equal_wall_time(method):
    def slow_bowl(X):
        time.sleep(0.01)
        return ((X - 1.0) ** 2).sum(axis=1)

    r = tune(method, slow_bowl, budget=10**9, time_limit=0.2)
    assert 0.2 <= r.wall_time_s < 1.0 and r.rollouts == r.evaluations


# pour tune ------------------------------------------------------------------------------


def test_pour_tune_writes_json_and_gains_for_pour_paper(tmp_path):
    from pour_env.cli import build_parser, main

    js, gf = tmp_path / "t.json", tmp_path / "t.gains"
    assert (
        main(
            [
                "tune",
                "--method",
                "de",
                "--model",
                "linear",
                "--budget",
                "90",
                "--seed",
                "2",
                "--json",
                str(js),
                "--gains-out",
                str(gf),
                "--no-progress",
            ]
        )
        == 0
    )
    rep = json.loads(js.read_text())
    for k in ("gains", "cost", "feasible", "evaluations", "wall_time_s", "paper_gains_cost"):
        assert k in rep
    assert len(rep["gains"]) == 3 and isinstance(rep["feasible"], bool) and rep["evaluations"] == 90
    assert rep["paper_gains_cost"] == pytest.approx(5.30, abs=0.01)
    assert set(rep["rescored"]) == {"linear_scenario_start", "nonlinear"}
    np.testing.assert_array_equal(load_gains(gf), rep["gains"])
    np.testing.assert_array_equal(load_gains(js), rep["gains"])
    np.testing.assert_array_equal(IDPIDPolicy.from_file(js).gains, rep["gains"])
    args = build_parser().parse_args(["paper", "--gains", *gf.read_text().split()])
    np.testing.assert_allclose(args.gains, rep["gains"], rtol=1e-9)
    assert rep["paper_command"].split()[3:] == gf.read_text().split()
    # errors a user can fix: exit status 2
    assert main(["tune", "--target-mass", "5.0", "--no-progress", "--budget", "10"]) == 2


def test_baselines_import_no_torch(run_python):
    code = (
        "import sys, baselines.policy, baselines.objective, baselines.tuners, baselines.tune, baselines.paper; "
        "sys.exit(int('torch' in sys.modules or 'stable_baselines3' in sys.modules))"
    )
    r = run_python("-c", code)
    assert r.returncode == 0, r.stderr


def test_settling_time_is_continuous_in_the_gains():
    """The band crossing is interpolated, so nearby gains give nearby costs (not steps of 10 ms)."""
    obj = ob.PourObjective("linear")
    g = np.array(PAPER_GAINS) + np.linspace(0, 1e-3, 5)[:, None] * [1.0, 0.0, 0.0]
    c = obj(g)
    assert np.all(np.abs(np.diff(c)) < 2e-3) and len(set(c.tolist())) == 5
    assert all(math.isfinite(v) for v in c)


def test_settling_time_of_a_first_order_step():
    """1 - exp(-t / tau) enters the 2 % band for good at tau ln 50; sampled every 10 ms, the crossing is
    interpolated between the samples (the same function scores pour paper's q_t and the objective's eta)."""
    tau = 0.7
    t = np.arange(0.0, 10.0, 0.01)
    y = 1.0 - np.exp(-t / tau)
    assert settling_time(t, y, 1.0) == pytest.approx(tau * math.log(50.0), abs=1e-4)
    assert settling_time(t, -y, -1.0) == settling_time(t, y, 1.0)  # the band is relative to abs(target)
    assert settling_time(t, np.ones_like(t), 1.0) == 0.0  # never outside
    assert settling_time(t, y, 2.0) == math.inf  # still outside at the end
    run = paper.run(t_end=10.0)
    s, sig = paper.summary(run), paper.signals(run)
    assert s["q_t_settling_time"] == settling_time(sig["t"], sig["q_t"], s["q_dt"])


def test_policy_for_env_takes_the_agent_step_and_observation():
    env = gym.make("Pour-v0", frame_skip=2, observation="load_cell")
    p = IDPIDPolicy.for_env(env)
    assert p.step_time == pytest.approx(0.02) and p.observation == "load_cell"
    obs, _ = env.reset(seed=0)
    a, _ = p.predict(obs, episode_start=[True])
    assert env.action_space.contains(a)
    with pytest.raises(ValueError):
        IDPIDPolicy.for_env(gym.make("Pour-v0", action_mode="pid_gains"))


def test_gains_are_shown_as_p_d_and_i(capsys):
    from baselines.policy import GAIN_LABELS, describe_gains
    from benchmarks import compare
    from pour_env.cli import main

    assert describe_gains(PAPER_GAINS) == "f1 (P) 1.8566, f2 (D) 2.4191 s, f3 (I) 0.5634 1/s"
    with pytest.raises(SystemExit):
        main(["paper", "--help"])
    shown = " ".join(capsys.readouterr().out.split())
    assert all(label in shown for label in GAIN_LABELS)
    assert describe_gains(PAPER_GAINS) in compare.REGISTRY["paper_pid"]().description
    assert ob.PourObjective("linear").describe()["gains"] == list(GAIN_LABELS)

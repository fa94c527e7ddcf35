"""PourVectorEnv and the SB3 adapter give the numbers of N PourEnv; PPO trains the same through either."""

import gymnasium as gym
import numpy as np
import pytest

import pour_env  # noqa: F401
from pour_env import task
from pour_env.env import PourEnv
from pour_env.vector import PourVectorEnv


def _scalar_envs(n, **kw):
    return [gym.make("Pour-v0", **kw) for _ in range(n)]


@pytest.mark.parametrize("kw", [dict(randomize="default"), dict(observation="full", frame_skip=3)])
def test_vector_env_equals_n_scalar_envs_through_autoresets(kw):
    n = 5
    venv = gym.make_vec("Pour-v0", num_envs=n, **kw)
    assert isinstance(venv.unwrapped, PourVectorEnv)
    envs = _scalar_envs(n, **kw)
    obs, _ = venv.reset(seed=10)
    np.testing.assert_array_equal(obs, np.array([e.reset(seed=10 + i)[0] for i, e in enumerate(envs)]))
    rng = np.random.default_rng(0)
    needs_reset = [False] * n
    ended = 0
    for _ in range(1600):
        a = rng.uniform(-1.2, 1.2, (n, 1)).astype(np.float32)  # includes out-of-range actions
        obs, rew, term, trunc, infos = venv.step(a)
        for i, e in enumerate(envs):
            if needs_reset[i]:  # NEXT_STEP autoreset
                o, r, te, tr = e.reset()[0], 0.0, False, False
                needs_reset[i] = False
            else:
                o, r, te, tr, info = e.step(a[i])
                needs_reset[i] = te or tr
                ended += te or tr
                assert infos["poured_mass"][i] == info["poured_mass"]
            np.testing.assert_array_equal(obs[i], o)
            assert rew[i] == r and term[i] == te and trunc[i] == tr
    assert ended >= n  # the check crossed episode ends


@pytest.mark.parametrize("n", [3, 40])  # one env at a time, and the SIMD lanes (task.LANES_MIN envs and more)
def test_the_whole_pour_vector_env_equals_scalar_envs_with_the_upright_ceiling(n):
    """The cycle applies w3 above upright as upright in both kernels (one env at a time, the lanes): actions up
    to 1.2 (w3 0.1 rad and beyond, clipped) give the scalar env's numbers."""
    venv = gym.make_vec("PourCycleRandom-v0", num_envs=n)
    envs = [gym.make("PourCycleRandom-v0") for _ in range(n)]
    obs, _ = venv.reset(seed=3)
    np.testing.assert_array_equal(obs, np.array([e.reset(seed=3 + i)[0] for i, e in enumerate(envs)]))
    rng = np.random.default_rng(1)
    done = [False] * n
    for k in range(120):  # 12 s: tilted, then pushed back past upright
        a = (rng.uniform(0.2, 0.5, (n, 1)) if k < 40 else rng.uniform(0.7, 1.2, (n, 1))).astype(np.float32)
        obs, rew, term, trunc, _ = venv.step(a)
        for i, e in enumerate(envs):
            if done[i]:
                continue
            o, r, te, tr, _ = e.step(a[i])
            np.testing.assert_array_equal(obs[i], o)
            assert rew[i] == r and term[i] == te
            done[i] = te or tr
    assert sum(done) <= n // 2  # most ran the whole 12 s
    assert max(e.unwrapped.core.X[0, 2] for e in envs) <= 1e-3  # the ceiling held the tanks at upright, not 0.1 rad


def test_vector_env_truncates_itself_and_rejects_bad_actions():
    venv = PourVectorEnv(3, max_episode_steps=7)
    venv.reset(seed=0)
    for _ in range(6):
        _, _, term, trunc, _ = venv.step(np.zeros((3, 1), np.float32))
        assert not trunc.any()
    _, _, term, trunc, _ = venv.step(np.zeros((3, 1), np.float32))
    assert trunc.all() and not term.any()
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    with pytest.raises(ValueError, match="NaN"):
        venv.step(np.array([[0.0], [np.nan], [0.0]]))
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((2, 1)))


@pytest.mark.parametrize("bad", [True, 0, -3, 2.5, "7"])
def test_vector_env_rejects_a_max_episode_steps_that_is_not_a_count(bad):
    """Issue 18: True was taken as 1 (every episode truncated after one step)."""
    with pytest.raises(ValueError, match="max_episode_steps"):
        PourVectorEnv(2, max_episode_steps=bad)


def test_batched_pid_rollouts_equal_one_by_one():
    gains = np.array([[1.8566, 2.4191, 0.5634], [1.0, 1.5, 0.3], [3.0, 0.5, 2.5], [0.2, 3.9, 0.1]])
    actions = PourEnv.gains_to_action(gains)  # float64: the same gains reach both
    venv = PourVectorEnv(4, action_mode="pid_gains", randomize="default")
    venv.reset(seed=3)
    _, returns, term, _, _ = venv.step(actions)
    assert term.all()
    for i in range(4):
        env = gym.make("Pour-v0", action_mode="pid_gains", randomize="default")
        env.reset(seed=3 + i)
        _, r, term, trunc, info = env.step(actions[i])
        assert r == returns[i] and term and not trunc
        assert info["steps"] == venv.core.summaries[i, task.S_STEPS]


def test_sb3_adapter_equals_make_vec_env():
    from stable_baselines3.common.env_util import make_vec_env

    from pour_env.sb3 import PourSB3VecEnv

    n = 4
    a = PourSB3VecEnv(n, randomize="default", max_episode_steps=1500)
    b = make_vec_env("Pour-v0", n_envs=n, seed=5, env_kwargs=dict(randomize="default"))
    a.seed(5)
    np.testing.assert_array_equal(a.reset(), b.reset())
    rng = np.random.default_rng(1)
    dones = 0
    for _ in range(1600):
        act = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
        oa, ra, da, ia = a.step(act)
        ob, rb, db, ib = b.step(act)
        np.testing.assert_array_equal(oa, ob)
        np.testing.assert_array_equal(ra, rb)
        np.testing.assert_array_equal(da, db)
        for i in np.flatnonzero(da):
            dones += 1
            np.testing.assert_array_equal(ia[i]["terminal_observation"], ib[i]["terminal_observation"])
            assert ia[i]["TimeLimit.truncated"] == ib[i].get("TimeLimit.truncated", False)
    assert dones > 0


def _params(model):
    return np.concatenate([p.detach().numpy().ravel() for p in model.policy.parameters()])


def test_ppo_trains_identically_through_the_adapter_and_make_vec_env():
    torch = pytest.importorskip("torch")
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    from pour_env.sb3 import PourSB3VecEnv

    torch.set_num_threads(1)
    kw = dict(randomize="default", frame_skip=5)
    fast = PourSB3VecEnv(4, max_episode_steps=300, **kw)
    fast.seed(0)
    ref = make_vec_env("Pour-v0", n_envs=4, seed=0, env_kwargs={**kw, "max_episode_steps": 300})
    models = []
    for venv in (fast, ref):
        m = PPO("MlpPolicy", venv, n_steps=256, batch_size=256, n_epochs=2, seed=0, device="cpu")
        m.learn(2048)
        models.append(m)
    np.testing.assert_array_equal(_params(models[0]), _params(models[1]))


def test_a_kernel_reference_made_for_another_function_raises():
    """call_compiled checks the reference's function and signature: a wrong one raises instead of calling with the
    wrong layout, in the threaded kernels too (checked before their prange, whose workers drop errors)."""
    b = PourVectorEnv(1).core
    with pytest.raises(RuntimeError, match="advance_one"):
        task.rollout_pid(b.X, b.K, b.P, b.Pc, b.T, 5, -1.5, 0.1, task.lanes_ref())
    b = PourVectorEnv(64, action_mode="pid_gains").core
    with pytest.raises(RuntimeError, match="advance_one"):
        task.rollout_pid_batch(b.X, b.K, b.P, b.Pc, b.T, 5, -1.5, 0.1, task.lanes_ref(), task.lanes_ref())
    v = PourVectorEnv(64)
    v.reset(seed=0)
    v.core._step_ref = task.advance_ref()
    with pytest.raises(RuntimeError, match="step_w3_range"):
        v.step(np.zeros((64, 1)))


def test_threaded_kernels_equal_the_serial_ones_across_chunk_and_lane_edges():
    """100 envs: 4 lane sets (the last short), one thread chunk each; the threaded step, the threaded
    RK4 advance and the batched PID rollouts must give the serial numbers exactly."""
    from pour_env import lanes, sim
    from pour_env.core import PARALLEL_MIN_ENVS

    n = 100
    assert n >= PARALLEL_MIN_ENVS and n % lanes.LANES
    threaded, serial = (PourVectorEnv(n, randomize="default") for _ in range(2))
    assert threaded.core.parallel
    serial.core.parallel = False
    threaded.reset(seed=11)
    serial.reset(seed=11)
    rng = np.random.default_rng(0)
    for _ in range(40):
        a = rng.uniform(-1, 1, (n, 1))
        r1, t1, _ = threaded.step_raw(a)
        r2, t2, _ = serial.step_raw(a)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(t1, t2)
        np.testing.assert_array_equal(threaded.core.X, serial.core.X)
    b = threaded.core
    w3 = rng.uniform(-1.0, 0.0, n)
    X1, X2 = b.X.copy(), b.X.copy()
    lanes.advance_parallel(X1, w3, sim.HOLD, b.K, b.P, b.Pc, 0.01, 3)
    lanes.advance(X2, w3, sim.HOLD, b.K, b.P, b.Pc, 0.01, 3)
    np.testing.assert_array_equal(X1, X2)
    X0 = b.X.copy()
    batch = task.rollout_pid_batch(X0.copy(), b.K, b.P, b.Pc, b.T, 200, -1.5, 0.1, task.advance_ref(), task.lanes_ref())
    for i in (0, 31, 32, 63, 96, 99):  # lane and chunk edges
        rows = (X0[i : i + 1].copy(), b.K[i : i + 1], b.P[i : i + 1], b.Pc[i : i + 1], b.T[i : i + 1])
        one = task.rollout_pid(*rows, 200, -1.5, 0.1, task.advance_ref())
        np.testing.assert_array_equal(batch[i], one)

"""Residual agents (agents/residual.py): with a zero action the agent is the LQG, including across the resets of
envs that end on their own; a residual run trains, loads and is scored; its config errors are one line."""

import types

import numpy as np
import pytest
import yaml

pytest.importorskip("stable_baselines3")

from agents import residual  # noqa: E402
from agents.evaluate import evaluate_run  # noqa: E402
from agents.train import TrainArgs, train  # noqa: E402
from baselines.lqg import LQGPolicy  # noqa: E402
from pour_env.config import PourConfig  # noqa: E402
from pour_env.sb3 import PourSB3VecEnv  # noqa: E402

CONFIG = dict(randomize="default", frame_skip=5, observation="load_cell", sensor_noise="robot")
"""Short episodes (the default randomisation, 50 ms steps), the observation and the noise of the hard level."""


def _lqg_alone(seed: int, steps: int, config: PourConfig) -> np.ndarray:
    """The actions the LQG takes in one env seeded ``seed`` over ``steps`` steps, designed afresh by ``begin`` at
    each of its episodes (its own, all-envs path)."""
    venv = PourSB3VecEnv(1, config=config)
    venv.seed(seed)
    obs, done, actions = venv.reset(), np.array([True]), []
    for _ in range(steps):
        if done[0]:
            lqg = LQGPolicy(config.observation)
            lqg.begin(types.SimpleNamespace(config=config, scenarios=venv.get_attr("scenario")))
        action, _ = lqg.predict(obs, episode_start=done)
        actions.append(action[0, 0])
        obs, _, done, _ = venv.step(action)
    return np.array(actions)


def test_a_zero_residual_is_the_lqg_bit_for_bit_across_resets():
    """Three envs that end at different steps (and restart the LQG's rows on their next scenarios) take, under a
    zero action, exactly the actions the LQG takes in each env alone, designed afresh at each episode."""
    config = PourConfig(**CONFIG)
    steps, seed = 260, 7
    venv = residual.residual_env(PourSB3VecEnv(3, config=config))
    venv.seed(seed)
    obs = venv.reset()
    assert obs.shape == (3, config.observation_space.shape[0] + len(residual.FEATURES))
    actions, ends = [], [[] for _ in range(3)]
    inner_step = venv.venv.step_async
    venv.venv.step_async = lambda a: (actions.append(np.array(a)[:, 0]), inner_step(a))
    for k in range(steps):
        obs, _, dones, infos = venv.step(np.zeros((3, 1), dtype=np.float32))
        for i in np.flatnonzero(dones):
            ends[i].append(k)
            assert infos[i]["terminal_observation"].shape == obs[i].shape
    assert all(ends) and len({tuple(e) for e in ends}) == 3, ends  # each env restarts, at steps of its own
    actions = np.array(actions)
    for i in range(3):
        np.testing.assert_array_equal(actions[:, i], _lqg_alone(seed + i, steps, config))


def test_the_features_are_the_lqg_estimates_and_the_offset_moves_the_reference():
    """The observation's last entries are the LQG's estimate of q_l, dq_l and the level, scaled; a full action
    shifts the tank reference by OFFSET_RANGE, so the LQG's w3 differs."""
    config = PourConfig(**CONFIG)
    venv = residual.residual_env(PourSB3VecEnv(2, config=config))
    venv.seed(3)
    obs = venv.reset()
    x = venv.base.estimate()
    np.testing.assert_allclose(obs[:, -3] * 0.05, x[:, 3], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(obs[:, -1], 1.0)  # the level estimate starts at the initial level
    for e in residual.FEATURES:
        assert e.key in ("q_l", "dq_l", "level_fraction")
    np.testing.assert_allclose(residual.offsets([[1.0], [-3.0]]), [residual.OFFSET_RANGE, -residual.OFFSET_RANGE])
    import copy

    twin = copy.deepcopy(venv.base)
    w3_zero = twin.act(residual.offsets([[0.0], [0.0]]))
    w3_full = venv.base.act(residual.offsets([[1.0], [1.0]]))
    assert np.all(w3_full > w3_zero)


def _tiny_residual(tmp_path) -> str:
    """The shipped residual config, shrunk to train in seconds."""
    from importlib.resources import files

    data = yaml.safe_load((files("agents") / "hyperparams" / "ppo_residual.yml").read_text())
    data["PourHard-v0"].update(
        n_envs=2, n_steps=64, batch_size=64, n_epochs=1, policy_kwargs={"net_arch": [8], "log_std_init": -4.0}
    )
    path = tmp_path / "ppo_residual.yml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


@pytest.mark.slow
def test_a_residual_run_trains_loads_and_is_scored(tmp_path):
    """pour train with residual: lqg trains; the run loads as the LQG with its correction and is scored; an
    untrained policy (its action near zero) pours like the LQG on the same scenarios."""
    from agents.runs import ppo_controller
    from pour_env import evaluation

    cfg = _tiny_residual(tmp_path)
    args = TrainArgs(config=cfg, env="PourHard-v0", timesteps=256, n_envs=2, out=str(tmp_path), eval_freq=128,
                     eval_episodes=2, checkpoint_freq=128, progress=False)  # fmt: skip
    run = train(args)
    controller = ppo_controller(run)
    assert "correcting the LQG" in controller.description
    r = evaluate_run(run, episodes=4)
    assert r["episodes"] == 4
    seeds, task = range(1000, 1004), dict(CONFIG, randomize="hard")
    lqg = evaluation.run_episodes(LQGPolicy("load_cell"), seeds, task)
    agent = evaluation.run_episodes(controller.make_policy(), seeds, task)
    np.testing.assert_allclose(agent.metrics["mass_error_kg"], lqg.metrics["mass_error_kg"], atol=5e-3)


@pytest.mark.parametrize(
    "entry, message",
    [
        ({"residual": "pid"}, "residual = 'pid' must be one of ['lqg']"),
        ({"residual": "lqg", "env_kwargs": {"action_mode": "pid_gains"}}, "a residual agent sets w3"),
    ],
)
def test_a_bad_residual_is_one_line(pour, tmp_path, entry, message):
    data = {"Pour-v0": {"policy": "MlpPolicy", "n_timesteps": 64, **entry}}
    path = tmp_path / "bad.yml"
    path.write_text(yaml.safe_dump(data))
    r = pour("train", "--config", str(path), "--env", "Pour-v0", "--out", str(tmp_path / "runs"))
    assert r.returncode == 2 and message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr

"""Residual agents (agents/residual.py): with a zero action the agent is the LQG, across the resets of envs that
end on their own; scored, it observes and acts as in training; a residual run trains, loads and is scored; its
config errors are one line."""

import copy
import types

import numpy as np
import pytest
import yaml

pytest.importorskip("stable_baselines3")
pytest.importorskip("control")

from agents import residual  # noqa: E402
from agents.evaluate import evaluate_run  # noqa: E402
from agents.train import TrainArgs, train  # noqa: E402
from baselines.lqg import LQGPolicy  # noqa: E402
from baselines.weighing import WeighingLQG, width_at_rim  # noqa: E402
from pour_env.config import PourConfig  # noqa: E402
from pour_env.observations import LAYOUTS, decode_observation  # noqa: E402
from pour_env.sb3 import PourSB3VecEnv  # noqa: E402

CONFIG = dict(randomize="default", frame_skip=5, observation="load_cell", sensor_noise="robot")
"""Short episodes (the default randomisation, 50 ms steps), the observation and the noise of the hard level."""


FULL = {e.key: e for e in LAYOUTS["full"]}


BASES = {"lqg": lambda config: LQGPolicy(config.observation), "lqg_weighing": lambda config: WeighingLQG()}
"""Each base an agent may correct, built alone as the comparison builds it."""


def _expected_features(lqg, first_q_t: float | None) -> np.ndarray:
    """What the agent should see of a one-env base: its estimated q_l, dq_l and level h_s / h_s0, scaled as the full
    observation scales the measured ones, and (correcting the weighing LQG: ``first_q_t``, the episode's first
    measured tank angle [rad]) the width that the start tilt shows."""
    x, nominal = lqg.estimate()[0], lqg.scenarios[0].nominal
    seen = [
        x[3] / FULL["q_l"].scale,
        x[7] / FULL["dq_l"].scale,
        lqg.reference.h[0] / nominal.h_s0 / FULL["level_fraction"].scale,
    ]
    if first_q_t is not None:
        seen.append(width_at_rim(-first_q_t, nominal))
    return np.array(seen, dtype=np.float32)


def _alone(name: str, seed: int, steps: int, config: PourConfig):
    """One env seeded ``seed`` run ``steps`` steps by the base ``name`` alone, designed afresh by ``begin`` at each
    of its episodes (its all-envs path): its actions, the features after each step and those of each terminal
    observation."""
    venv = PourSB3VecEnv(1, config=config)
    venv.seed(seed)
    obs, done = venv.reset(), np.array([True])
    actions, seen, terminal = [], [], []
    start_tilt = lambda o: float(decode_observation(o.astype(np.float64), config.observation)["q_t"][0])  # noqa: E731
    first = start_tilt(obs) if name == "lqg_weighing" else None
    for _ in range(steps):
        if done[0]:
            lqg = BASES[name](config)
            lqg.begin(types.SimpleNamespace(config=config, scenarios=venv.get_attr("scenario")))
        action, _ = lqg.predict(obs, episode_start=done)
        actions.append(action[0, 0])
        obs, _, done, infos = venv.step(action)
        twin = copy.deepcopy(lqg)  # the features the agent sees now: the base's estimate after this observation
        if done[0]:
            twin.update(twin.measure(infos[0]["terminal_observation"][None]))
            terminal.append(_expected_features(twin, first))
            twin = BASES[name](config)
            twin.begin(types.SimpleNamespace(config=config, scenarios=venv.get_attr("scenario")))
            twin.start(obs)
            first = start_tilt(obs) if name == "lqg_weighing" else None
        twin.update(twin.measure(obs))
        seen.append(_expected_features(twin, first))
    return np.array(actions), np.array(seen), np.array(terminal)


@pytest.mark.parametrize("name", list(BASES))
def test_a_zero_residual_is_its_base_bit_for_bit_across_resets(name):
    """Three envs that end at different steps (and restart the base's rows on their next scenarios) take, under a
    zero action, exactly the actions the base (the LQG, the weighing LQG) takes in each env alone, designed afresh
    at each episode, and observe exactly its estimates (after each step, and in each terminal observation)."""
    config = PourConfig(**CONFIG)
    steps, seed, width = 260, 7, config.observation_space.shape[0]
    venv = residual.residual_env(PourSB3VecEnv(3, config=config), name)
    venv.seed(seed)
    obs = venv.reset()
    assert obs.shape == (3, width + len(residual.base_features(name))) and obs.dtype == np.float32
    assert venv.observation_space.contains(obs[0])
    actions, seen, terminal, ends = [], [], [[] for _ in range(3)], [[] for _ in range(3)]
    inner_step = venv.venv.step_async
    venv.venv.step_async = lambda a: (actions.append(np.array(a)[:, 0]), inner_step(a))
    for k in range(steps):
        obs, _, dones, infos = venv.step(np.zeros((3, 1), dtype=np.float32))
        seen.append(obs[:, width:])
        for i in np.flatnonzero(dones):
            ends[i].append(k)
            terminal[i].append(infos[i]["terminal_observation"][width:])
    assert all(ends) and len({tuple(e) for e in ends}) == 3, ends  # each env restarts, at steps of its own
    actions, seen = np.array(actions), np.array(seen)
    assert np.abs(seen[:, :, 0]).max() * residual.FEATURES[0].scale > 1e-3  # the estimated slosh moves (rad)
    for i in range(3):
        alone = _alone(name, seed + i, steps, config)
        np.testing.assert_array_equal(actions[:, i], alone[0])
        np.testing.assert_array_equal(seen[:, i], alone[1])
        np.testing.assert_array_equal(np.array(terminal[i]), alone[2])


class _FixedAgent:
    """A stand-in for a trained agent: a fixed, non-zero function of what it observes."""

    def __init__(self, width: int):
        self.w = np.random.default_rng(0).normal(size=width) * 0.3
        self.seen = []

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.seen.append(np.array(obs))
        return np.tanh(np.asarray(obs) @ self.w)[:, None].astype(np.float32), state


@pytest.mark.parametrize("name", list(BASES))
def test_the_scored_agent_observes_and_acts_as_in_training(name):
    """ResidualPolicy (pour evaluate, pour compare) and ResidualVecEnv (pour train) give a fixed agent the same
    observations, step for step, over the same scenarios: it is scored on what it was trained on."""
    from pour_env import evaluation

    task = PourConfig(**CONFIG)
    width = task.observation_space.shape[0] + len(residual.base_features(name))
    scored = _FixedAgent(width)
    evaluation.run_episodes(residual.ResidualPolicy(scored, name), [100, 101, 102], task)
    scoring = task.replace(terminate_on_success=False, mass_tolerance=evaluation.EVAL_OVERPOUR_LIMIT)
    venv = residual.residual_env(PourSB3VecEnv(3, config=scoring), name)
    venv.seed(100)
    trained, obs = _FixedAgent(width), venv.reset()
    for _ in range(120):
        action, _ = trained.predict(obs)
        obs, _, dones, _ = venv.step(action)
        assert not dones.any()
    seen = np.array(trained.seen)
    slosh = seen[:, :, task.observation_space.shape[0]]  # the first feature: the estimated q_l
    assert np.abs(slosh).max() > 0.01  # a slosh estimate, not zeros
    np.testing.assert_array_equal(seen, np.array(scored.seen[: len(seen)]))


def _correction(k: int, i: int) -> float:
    """A time-varying action for env i at step k of its episode (0.04 rad at most)."""
    return 0.4 * np.sin(0.1 * k + i)


def test_a_corrected_weighing_lqg_restarts_its_rows_as_a_fresh_one():
    """Under a time-varying correction, three envs that end at different steps (and restart the weighing LQG's rows)
    take exactly the actions of the weighing LQG alone in each env, built afresh at each episode and corrected
    alike (its start, observe, act path)."""
    from pour_env.env import PourEnv

    config, steps, seed = PourConfig(**CONFIG), 260, 7
    venv = residual.residual_env(PourSB3VecEnv(3, config=config), "lqg_weighing")
    venv.seed(seed)
    venv.reset()
    actions, age, ends = [], np.zeros(3, dtype=int), [[] for _ in range(3)]
    inner = venv.venv.step_async
    venv.venv.step_async = lambda a: (actions.append(np.array(a)[:, 0]), inner(a))
    for k in range(steps):
        _, _, dones, _ = venv.step(np.array([[_correction(age[i], i)] for i in range(3)], dtype=np.float32))
        age += 1
        for i in np.flatnonzero(dones):
            ends[i].append(k)
            age[i] = 0
    assert all(ends) and len({tuple(e) for e in ends}) == 3, ends
    for i in range(3):
        alone = PourSB3VecEnv(1, config=config)
        alone.seed(seed + i)
        obs, done, taken = alone.reset(), True, []
        for _ in range(steps):
            if done:
                base, k = WeighingLQG(), 0
                base.begin(types.SimpleNamespace(config=config, scenarios=alone.get_attr("scenario")))
                base.start(obs)
                base.observe(obs)
            a = np.array([[_correction(k, i)]], dtype=np.float32)
            action = PourEnv.w3_to_action(base.act(residual.offsets(a))).astype(np.float32)[:, None]
            taken.append(action[0, 0])
            obs, _, dones, _ = alone.step(action)
            done, k = bool(dones[0]), k + 1
            if not done:
                base.observe(obs)
        np.testing.assert_array_equal(np.array(actions)[:, i], np.array(taken))


def test_the_weighing_lqg_takes_the_corrected_reference_over():
    """At the weighing's first decision the tank reference goes on from where the correction had it: no jump of the
    correction's size (0.05 rad) at the handover."""
    config = PourConfig(randomize="default", frame_skip=5, observation="load_cell", terminate_on_success=False)
    venv = residual.residual_env(PourSB3VecEnv(1, config=config), "lqg_weighing")
    venv.seed(5)
    venv.reset()
    references, inner = [], venv.base.reference.step
    venv.base.reference.step = lambda *a, **kw: (lambda out: (references.append(out[0][0]), out)[1])(inner(*a, **kw))
    handover = None
    for k in range(150):
        venv.step(np.array([[0.5]], dtype=np.float32))
        if handover is None and not venv.base._corrected[0]:
            handover = k
    assert handover is not None and handover > 10
    steps = np.abs(np.diff(references[handover - 3 : handover + 3]))
    assert steps.max() < 0.01, steps


def test_the_weighing_lqg_takes_the_correction_over_at_its_first_decision():
    """After the weighing LQG's first decision (its first weighing or the pour's end), what the agent asks no longer
    moves the tank: two agents that act alike up to then and differently after it get the same w3, to the horizon."""
    config = PourConfig(randomize="default", frame_skip=5, observation="load_cell", terminate_on_success=False)
    runs = []
    for later in (0.3, -0.8):
        venv = residual.residual_env(PourSB3VecEnv(1, config=config), "lqg_weighing")
        venv.seed(5)
        venv.reset()
        w3, done_at = [], None
        inner = venv.venv.step_async
        venv.venv.step_async = lambda a: (w3.append(float(np.array(a)[0, 0])), inner(a))
        for k in range(config.episode_steps - 1):
            if done_at is None and not venv.base._corrected[0]:
                done_at = k
            _, _, dones, _ = venv.step(np.array([[-0.01 if done_at is None else later]], dtype=np.float32))
            assert not dones[0], k  # one episode
        runs.append((np.array(w3), done_at))
    (first, k1), (second, k2) = runs
    assert k1 is not None and k1 == k2 and k1 < 150, (k1, k2)
    np.testing.assert_array_equal(first, second)


def test_a_full_action_shifts_the_tank_reference_by_the_offset_range():
    venv = residual.residual_env(PourSB3VecEnv(2, config=PourConfig(**CONFIG)))
    venv.seed(3)
    venv.reset()
    np.testing.assert_allclose(residual.offsets([[1.0], [-3.0]]), [residual.OFFSET_RANGE, -residual.OFFSET_RANGE])
    twin = copy.deepcopy(venv.base)
    r_zero = twin.reference.step(np.zeros(2))[0]
    r_full = venv.base.reference.step(np.zeros(2), offset=residual.offsets([[1.0], [1.0]]))[0]
    np.testing.assert_allclose(r_full - r_zero, residual.OFFSET_RANGE, rtol=1e-12)


def _tiny_residual(tmp_path) -> str:
    """The shipped residual config, shrunk to train in seconds."""
    from importlib.resources import files

    data = yaml.safe_load((files("agents") / "hyperparams" / "ppo_residual.yml").read_text())
    data["PourRandom-v0"].update(
        n_envs=2, n_steps=64, batch_size=64, n_epochs=1, policy_kwargs={"net_arch": [8], "log_std_init": -5.0}
    )
    path = tmp_path / "ppo_residual.yml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


@pytest.mark.slow
def test_a_residual_run_trains_loads_and_is_scored(tmp_path):
    """pour train with residual: lqg trains; the run loads as the LQG with its correction and is scored; an
    untrained policy (its action near zero) pours like the LQG on the same scenarios; rl-zoo3's export refuses it
    (zoo runs no LQG)."""
    from agents.runs import ppo_controller
    from agents.zoo import export_run
    from pour_env import evaluation
    from pour_env.cli import UserError

    cfg = _tiny_residual(tmp_path)
    args = TrainArgs(config=cfg, env="PourRandom-v0", timesteps=256, n_envs=2, out=str(tmp_path), eval_freq=128,
                     eval_episodes=2, checkpoint_freq=128, progress=False)  # fmt: skip
    run = train(args)
    controller = ppo_controller(run)
    assert "correcting the LQG" in controller.description
    r = evaluate_run(run, episodes=4)
    assert r["episodes"] == 4
    seeds, task = range(1000, 1004), {"randomize": "default", "frame_skip": 5}
    lqg = evaluation.run_episodes(LQGPolicy("measured"), seeds, task)
    agent = evaluation.run_episodes(controller.make_policy(), seeds, task)
    np.testing.assert_allclose(agent.metrics["mass_error_kg"], lqg.metrics["mass_error_kg"], atol=5e-3)
    with pytest.raises(UserError, match="which rl-zoo3 does not run"):
        export_run(run, tmp_path / "zoo")


@pytest.mark.parametrize(
    "entry, message",
    [
        ({"residual": "pid"}, "residual = 'pid' must be one of ['lqg', 'lqg_weighing']"),
        ({"residual": "lqg_weighing"}, "observation = 'measured': residual lqg_weighing weighs with the load cell"),
        ({"residual": "lqg", "env_kwargs": {"action_mode": "pid_gains"}}, "action_mode 'pid_gains', task 'pour'"),
        ({"residual": "lqg", "env_kwargs": {"task": "cycle"}}, "action_mode 'w3', task 'cycle': a residual agent"),
    ],
)
def test_a_bad_residual_is_one_line(pour, tmp_path, entry, message):
    data = {"Pour-v0": {"policy": "MlpPolicy", "n_timesteps": 64, **entry}}
    path = tmp_path / "bad.yml"
    path.write_text(yaml.safe_dump(data))
    r = pour("train", "--config", str(path), "--env", "Pour-v0", "--out", str(tmp_path / "runs"))
    assert r.returncode == 2 and message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_a_weighing_run_without_the_load_cell_is_one_line(pour, tmp_path):
    """A run folder whose config gives the weighing base no load cell is refused when it loads, in one line."""
    import shutil
    from importlib.resources import files

    run = tmp_path / "run"
    shutil.copytree(files("agents") / "pretrained" / "ppo_weighing_residual", run)
    config = yaml.safe_load((run / "config.yml").read_text())
    config["env_kwargs"]["observation"] = "measured"
    (run / "config.yml").write_text(yaml.safe_dump(config))
    r = pour("evaluate", "--model", str(run), "--episodes", "1")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "observation = 'measured': residual lqg_weighing weighs with the load cell" in r.stderr

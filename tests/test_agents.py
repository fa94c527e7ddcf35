"""PPO training (pour train), resuming, determinism, rl-zoo3, and the shipped checkpoints."""

import pathlib

import numpy as np
import pytest
import yaml

pytest.importorskip("torch")

from agents.evaluate import evaluate_run  # noqa: E402
from agents.train import HYPERPARAMS, TrainArgs, config_entry, load_hyperparams, train  # noqa: E402
from pour_env import VARIANTS  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
PRETRAINED = ROOT / "agents" / "pretrained"
W3 = "PourRandomFull-v0"
"""ppo.yml's w3 entry."""


def _args(tmp_path, **kw):
    return TrainArgs(
        **{
            "timesteps": 2048,
            "n_envs": 4,
            "out": str(tmp_path),
            "eval_freq": 1024,
            "eval_episodes": 2,
            "checkpoint_freq": 1024,
            "progress": False,
            **kw,
        }
    )


def _params(run):
    from stable_baselines3 import PPO

    m = PPO.load(str(run / "model.zip"), device="cpu")
    return np.concatenate([p.detach().numpy().ravel() for p in m.policy.parameters()]), m.num_timesteps


@pytest.mark.slow
def test_train_writes_a_run_folder_and_never_overwrites_one(tmp_path):
    a = train(_args(tmp_path))
    b = train(_args(tmp_path))
    assert a != b and a.parent == b.parent == tmp_path
    for name in (
        "model.zip",
        "vecnormalize.npz",
        "config.yml",
        "args.yml",
        "train.yml",
        "evaluations.npz",
        "learning_curve.png",
    ):
        assert (a / name).exists(), name
    assert yaml.safe_load((a / "args.yml").read_text())["seed"] == 0
    assert yaml.safe_load((a / "config.yml").read_text())["env_kwargs"]["frame_skip"] == 5
    # same seed, same budget: the same policy (SB3 on the CPU is deterministic)
    pa, na = _params(a)
    pb, nb = _params(b)
    assert na == nb == 2048
    np.testing.assert_array_equal(pa, pb)
    c = train(_args(tmp_path, seed=1))
    assert not np.array_equal(_params(c)[0], pa)


@pytest.mark.slow
def test_resume_continues_from_the_last_checkpoint(tmp_path):
    run = train(_args(tmp_path))
    resumed = train(_args(tmp_path, resume=str(run), timesteps=4096))
    assert resumed == run
    assert _params(run)[1] == 4096
    assert yaml.safe_load((run / "train.yml").read_text())["timesteps"] == 4096


@pytest.mark.slow
def test_pid_gains_mode_trains(tmp_path):
    run = train(_args(tmp_path, mode="pid_gains", timesteps=256, eval_freq=128, checkpoint_freq=128))
    assert (run / "model.zip").exists()


def test_hyperparameter_file_is_checked(tmp_path):
    env_id, hp = config_entry(HYPERPARAMS, "w3")
    assert env_id == W3 and hp["policy"] == "MlpPolicy" and hp["env_kwargs"]["observation"] == "full"
    bad = tmp_path / "bad.yml"
    bad.write_text("Pour-v0:\n  n_steps: 64\n  learning_rte: 0.1\n")
    with pytest.raises(TypeError, match="learning_rte"):
        load_hyperparams(bad, "Pour-v0")
    bad.write_text("Pour-v0:\n  policy_kwargs: 'dict(net_arch=[8], optimizer_class=th.optim.SGD)'\n")
    with pytest.raises(TypeError, match="never evaluated"):
        load_hyperparams(bad, "Pour-v0")


@pytest.mark.slow  # one 8192-step rollout of the shipped recipe
def test_config_reaches_the_model(tmp_path):
    cfg = tmp_path / "ppo.yml"
    data = yaml.safe_load(HYPERPARAMS.read_text())
    data[W3]["policy_kwargs"]["net_arch"] = {"pi": [7], "vf": [5]}
    cfg.write_text(yaml.safe_dump(data))
    run = train(_args(tmp_path, config=str(cfg), timesteps=512))
    from stable_baselines3 import PPO

    m = PPO.load(str(run / "model.zip"), device="cpu")
    assert m.policy.mlp_extractor.policy_net[0].out_features == 7


def test_frame_stacked_run_acts_as_vecframestack(tmp_path):
    """rl-zoo3's frame_stack: training stacks normalised observations (VecFrameStack over VecNormalize);
    NormalizedPolicy, fed raw observations, must give the same actions, across episode ends."""
    from agents.runs import NormalizedPolicy, read_stats
    from agents.train import make_envs
    from pour_env.observations import LAYOUTS

    cfg = tmp_path / "ppo.yml"
    data = yaml.safe_load(HYPERPARAMS.read_text())
    data[W3]["frame_stack"] = 3
    data[W3]["env_kwargs"]["max_episode_steps"] = 7
    cfg.write_text(yaml.safe_dump(data))
    run = train(_args(tmp_path, config=str(cfg), timesteps=512))
    policy = NormalizedPolicy(run)
    assert policy.frame_stack == 3
    env_kwargs = {**VARIANTS[W3], **data[W3]["env_kwargs"]}
    width = len(LAYOUTS[env_kwargs["observation"]])
    stats = read_stats(run / "vecnormalize.npz", width)
    venv = make_envs("w3", 3, 5, env_kwargs, True, training=False, frame_stack=3, stats=stats)
    assert venv.observation_space.shape == policy.model.observation_space.shape == (3 * width,)
    stacked = venv.reset()
    state, start, ends = None, np.ones(3, dtype=bool), 0
    for _ in range(20):
        expected, _ = policy.model.predict(stacked, deterministic=True)
        actions, state = policy.predict(venv.venv.get_original_obs(), state, start)
        np.testing.assert_array_equal(actions, expected)
        stacked, _, start, _ = venv.step(expected)
        ends += start.sum()
    assert ends >= 3
    raw = venv.venv.get_original_obs()
    batched, batched_state = policy.predict(raw)
    one, one_state = policy.predict(raw[0])  # unbatched, as SB3's predict takes it
    assert one.shape == (1,) and one_state.shape == (1, 3 * width)
    np.testing.assert_array_equal(one_state[0], batched_state[0])
    np.testing.assert_allclose(one, batched[0], rtol=1e-5)  # torch rounds a batch of 1 and of 3 differently
    bad = tmp_path / "bad.yml"
    data[W3]["frame_stack"] = 0
    bad.write_text(yaml.safe_dump(data))
    from pour_env.cli import UserError

    with pytest.raises(UserError, match="frame_stack"):
        train(_args(tmp_path, config=str(bad), timesteps=512))


@pytest.mark.slow
def test_rl_zoo3_trains_with_our_hyperparameters_through_an_evaluation(tmp_path, run_python):
    """The README's rl-zoo3 command on the config's own env id: zoo's evaluation env, built without the config's
    env_kwargs, observes what the training env does because the id carries the observation."""
    pytest.importorskip("rl_zoo3")
    out = run_python(
        "-m", "rl_zoo3.train", "--algo", "ppo", "--env", W3, "--gym-packages", "pour_env", "-conf", str(HYPERPARAMS),
        "-n", "1024", "--eval-freq", "512", "--eval-episodes", "1", "--n-eval-envs", "1", "-f", str(tmp_path),
        "-params", "n_envs:2", "n_steps:512", "batch_size:256",
        timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    (run,) = tmp_path.glob(f"ppo/{W3}_*")
    assert (run / f"{W3}.zip").exists() and (run / "best_model.zip").exists()
    with np.load(run / "evaluations.npz") as e:
        assert len(e["timesteps"]) >= 1


@pytest.mark.slow
def test_rl_zoo3_enjoys_a_shipped_agent(tmp_path, run_python):
    """pour export-zoo writes a shipped agent in zoo's layout; rl_zoo3.enjoy runs it (its statistics applied: the
    shipped w3 agent succeeds)."""
    pytest.importorskip("rl_zoo3")
    from agents.zoo import export_run

    exp = export_run(PRETRAINED / "ppo_w3", tmp_path)
    assert exp == tmp_path / "ppo" / "Pour-v0_1" and export_run(PRETRAINED / "ppo_w3", tmp_path).name == "Pour-v0_2"
    out = run_python(
        "-m", "rl_zoo3.enjoy", "--algo", "ppo", "--env", "Pour-v0", "--gym-packages", "pour_env", "-f", str(tmp_path),
        "--exp-id", "1", "-n", "400", "--no-render", timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    rate = float(out.stdout.split("Success rate:")[1].split("%")[0])
    assert rate > 50.0, out.stdout[-500:]


@pytest.mark.parametrize(
    "name, mode",
    [
        ("ppo_w3", "w3"),
        ("ppo_w3_measured", "w3"),
        ("ppo_pid_gains", "pid_gains"),
        ("ppo_cycle", "w3"),
        ("ppo_w3_noise", "w3"),
        ("ppo_lqg_residual", "w3"),
        ("ppo_weighing_residual", "w3"),
    ],
)
def test_shipped_checkpoint_loads_and_evaluates(name, mode):
    run = PRETRAINED / name
    if not run.exists():
        pytest.fail(f"{run} is not shipped")
    res = evaluate_run(run, episodes=4)
    assert res["mode"] == mode
    assert res["family"]["task" if name == "ppo_cycle" else "randomize"] == (
        "cycle" if name == "ppo_cycle" else "default"
    )
    assert 0.0 <= res["success"]["mean"] <= 1.0 and np.isfinite(res["mass_error_kg"]["mean"])


@pytest.mark.slow
def test_evaluate_summarises_several_runs_next_to_the_paper(tmp_path):
    import argparse
    import json

    from agents import evaluate

    runs = [str(PRETRAINED / "ppo_w3_measured"), str(PRETRAINED / "ppo_pid_gains")]
    out = tmp_path / "e.json"
    args = argparse.Namespace(model=runs, episodes=3, best=False, paper=True, json=str(out), trust_pickle=False)
    assert evaluate.main(args) == 0
    res = json.loads(out.read_text())
    assert [r["run"] for r in res["runs"]] == runs and res["paper"]["episodes"] == 3
    for k in ("success", "q_l_abs_max", "mass_error_kg"):  # defined in every episode: the pooled mean is the
        means = [r[k]["mean"] for r in res["runs"]]  # mean of the runs' means (same episode counts)
        assert res["across_runs"][k]["mean"] == pytest.approx(np.mean(means))
        assert res["across_runs"][k]["run_means_std"] == pytest.approx(np.std(means))
        pooled = np.concatenate([r["episodes_metrics"][k] for r in res["runs"]])
        assert res["across_runs"][k]["n"] == pooled.size == 6
        assert res["across_runs"][k]["ci_low"] <= res["across_runs"][k]["mean"] <= res["across_runs"][k]["ci_high"]
    # the paper's controller is scored on the evaluation seeds of the runs
    from baselines.policy import IDPIDPolicy
    from pour_env import evaluation

    direct = evaluation.run_episodes(IDPIDPolicy(), evaluation.eval_seeds(3), {"randomize": "default"})
    assert res["paper"]["q_l_abs_max"]["mean"] == pytest.approx(direct.metrics["q_l_abs_max"].mean(), rel=1e-12)
    # against the paper: each run's episode i paired with the paper's episode i (the same scenario)
    diffs = res["against_paper"]["differences"]
    paired = [np.subtract(r["episodes_metrics"]["q_l_abs_max"], direct.metrics["q_l_abs_max"]) for r in res["runs"]]
    assert diffs["q_l_abs_max"]["mean"] == pytest.approx(np.mean(paired), rel=1e-9) and diffs["q_l_abs_max"]["n"] == 6
    times = [np.asarray(r["episodes_metrics"]["pouring_time_s"], dtype=float) for r in res["runs"]]  # JSON: NaN null
    times = np.concatenate([t - direct.metrics["pouring_time_s"] for t in times])
    assert diffs["pouring_time_s"]["n"] == np.isfinite(times).sum()  # the pairs where both succeeded
    assert res["against_paper"]["beats"] == all(d["better"] for d in diffs.values())


def test_every_algorithm_has_a_zoo_config_and_zoo_forms_are_read(tmp_path):
    """Each --algo's shipped config (named as rl-zoo3 names the algorithm) loads; zoo's string forms of normalize
    and policy_kwargs are parsed, never evaluated; a refused form is a one-line error naming the key."""
    from agents.algos import ALGOS, check_hyperparams, literal, normalize_kwargs, policy_kwargs
    from agents.train import variant_mode

    for name, algo in ALGOS.items():
        assert algo.config.name == f"{algo.zoo}.yml"
        env_id, hp = config_entry(algo.config, "w3", name)
        assert variant_mode(env_id) == "w3" and hp["policy"] == algo.policy
    assert ALGOS["recurrent_ppo"].zoo == "ppo_lstm"
    hp = {"gamma": 0.9, "normalize": "dict(norm_obs=True, norm_reward=False)"}
    assert normalize_kwargs(hp, "c") == {"norm_obs": True, "norm_reward": False, "gamma": 0.9}
    assert normalize_kwargs({"normalize": {"clip_obs": 5.0}}, "c") == {"clip_obs": 5.0, "gamma": 0.99}
    assert normalize_kwargs({"normalize": False}, "c") is None
    import torch

    pk = policy_kwargs({"policy_kwargs": "dict(net_arch=dict(pi=[8], vf=[8]), activation_fn=nn.Tanh)"}, "c")
    assert pk == {"net_arch": {"pi": [8], "vf": [8]}, "activation_fn": torch.nn.Tanh}
    assert literal("[-1, 2.5, 'x', None]", "c") == [-1, 2.5, "x", None]
    for bad in ("__import__('os').system('true')", "dict(a=open('f'))", "lambda: 0", "[1,"):
        with pytest.raises(TypeError, match="policy_kwargs"):
            check_hyperparams({"policy_kwargs": bad}, "c")
    with pytest.raises(TypeError, match="normalize"):
        check_hyperparams({"normalize": "dict(norm_obs=True, clip=3)"}, "c")
    from agents.train import make_envs

    venv = make_envs("w3", 2, 0, {}, normalize_kwargs({"normalize": "dict(norm_reward=False, clip_obs=3.0)"}, "c"))
    assert venv.norm_obs and not venv.norm_reward and venv.clip_obs == 3.0 and venv.gamma == 0.99
    with pytest.raises(TypeError, match="ent_coef"):
        check_hyperparams({"ent_coef": "auto_x"}, "c", "sac")
    with pytest.raises(TypeError, match="MlpLstmPolicy"):
        check_hyperparams({"policy": "MlpPolicy"}, "c", "recurrent_ppo")


TINY = {  # each algorithm's shipped entry, shrunk so that a few hundred steps train it
    "ppo": {"n_steps": 64, "batch_size": 64, "n_epochs": 2},
    "sac": {
        "learning_starts": 128,
        "batch_size": 64,
        "buffer_size": 4096,
        "policy_kwargs": "dict(net_arch=[16], activation_fn=nn.Tanh)",  # a class: pickled in model.zip, not loaded
    },
    "td3": {"learning_starts": 128, "batch_size": 64, "buffer_size": 4096, "policy_kwargs": "dict(net_arch=[16])"},
    "recurrent_ppo": {"n_steps": 32, "batch_size": 64, "n_epochs": 2},
}


@pytest.mark.slow
@pytest.mark.parametrize("algo", list(TINY))
def test_each_algorithm_trains_loads_and_evaluates(tmp_path, algo):
    """pour train --algo trains a few hundred steps from the algorithm's zoo config; the run folder loads (nothing
    unpickled) and evaluates; only on-policy runs resume."""
    from agents.algos import ALGOS
    from agents.runs import NormalizedPolicy
    from pour_env.cli import UserError

    a = ALGOS[algo]
    data = yaml.safe_load(a.config.read_text())
    env_id = next(iter(data))
    data[env_id].update(TINY[algo])
    cfg = tmp_path / f"{a.zoo}.yml"
    cfg.write_text(yaml.safe_dump(data))
    run = train(_args(tmp_path, algo=algo, config=str(cfg), timesteps=512, eval_freq=256, checkpoint_freq=256))
    assert run.name.startswith(f"{algo}_w3_seed0_") and list((run / "checkpoints").glob(f"{algo}_*_steps.zip"))
    policy = NormalizedPolicy(run)
    assert type(policy.model).__name__ == a.cls and policy.model.num_timesteps >= 512
    if algo == "sac":
        import torch

        assert policy.model.policy.actor.latent_pi[0].out_features == 16
        assert isinstance(policy.model.policy.actor.latent_pi[1], torch.nn.Tanh)
    r = evaluate_run(run, episodes=2)
    assert r["episodes"] == 2 and 0.0 <= r["success_final"]["mean"] <= 1.0
    if a.on_policy:
        assert train(_args(tmp_path, resume=str(run), timesteps=1024)) == run
        assert NormalizedPolicy(run).model.num_timesteps >= 1024
    else:
        with pytest.raises(UserError, match="replay buffer"):
            train(_args(tmp_path, resume=str(run), timesteps=1024))


def test_training_logs_the_task_and_best_loads_its_own_statistics(tmp_path, capfd):
    """TensorBoard gets the domain figures and reward terms; best/ holds the statistics the best model was scored
    with, which --best loads; the progress bar ends at the requested count (not the last rollout's end)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from agents.runs import NormalizedPolicy, read_stats

    cfg = tmp_path / "ppo.yml"
    data = yaml.safe_load(HYPERPARAMS.read_text())
    data[W3].update(n_steps=64, batch_size=64, n_epochs=1)
    data[W3]["env_kwargs"]["episode_time"] = 1.0  # 20 agent steps: episodes end within a rollout
    cfg.write_text(yaml.safe_dump(data))
    run = train(_args(tmp_path, config=str(cfg), timesteps=300, eval_freq=260, n_envs=4, progress=True))
    assert "300/300" in capfd.readouterr().err
    (events,) = (run / "tb").glob("ppo_*/events.out.tfevents.*")
    tags = EventAccumulator(str(events)).Reload().Tags()["scalars"]
    for tag in ("pour/success", "pour/mass_error_g", "pour/max_abs_q_l_rad", "reward/mass", "reward/slosh"):
        assert tag in tags, tags
    best, final = NormalizedPolicy(run, best=True), NormalizedPolicy(run)
    width = final.stats["obs_mean"].shape[0]
    np.testing.assert_array_equal(
        best.stats["obs_mean"], read_stats(run / "best" / "vecnormalize.npz", width)["obs_mean"]
    )
    assert not np.array_equal(best.stats["obs_mean"], final.stats["obs_mean"])  # the final ones moved on after


def test_pour_train_can_hold_blas_to_one_thread():
    """threadpoolctl (the agents extra's floor) finds numpy's BLAS, so pour train's limit of one thread takes effect
    (below 3.5 it finds no scipy-openblas and the limit does nothing)."""
    from threadpoolctl import threadpool_info, threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        blas = [i for i in threadpool_info() if i["user_api"] == "blas"]
    assert blas and all(i["num_threads"] == 1 for i in blas), threadpool_info()

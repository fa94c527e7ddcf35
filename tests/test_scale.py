"""Scale-out on Ray (issue 16): pour sweep's trials, results and --resume, the distributed comparison against the
local one, one RLlib PPO iteration on the batched env; SWEEP.yml's one-line errors (no Ray needed).

The Ray tests start a local Ray with 2 CPUs of their own (``ray_local``) and shut it down; the workers import this
tree (PYTHONPATH) and share the test's numba cache.
"""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest
import yaml

from tests.conftest import TIMEOUT, make_child_env

TINY_SWEEP = {
    "seeds": [0, 1],
    "space": {  # conftest's tiny PPO, and one env argument that must reach the runs
        "n_envs": 2,
        "n_steps": 32,
        "batch_size": 64,
        "n_epochs": 1,
        "policy_kwargs.net_arch": {"pi": [8], "vf": [8]},
        "env_kwargs.w_slosh": 7.5,
    },
    "timesteps": 128,
    "eval_freq": 64,
    "eval_episodes": 2,
    "checkpoint_freq": 64,
    "episodes": 4,
}


ON_RAY = pytest.mark.xdist_group("ray")
"""The tests that start a local Ray: under ``pytest -n N --dist loadgroup`` they run in one worker, one after another."""


@pytest.fixture(scope="module")
def ray_local():
    """A local Ray with 2 CPUs whose workers run this tree; shut down after the module."""
    ray = pytest.importorskip("ray")
    env = {k: make_child_env()[k] for k in ("PYTHONPATH",)}
    if os.environ.get("NUMBA_CACHE_DIR"):
        env["NUMBA_CACHE_DIR"] = os.environ["NUMBA_CACHE_DIR"]
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, runtime_env={"env_vars": env})
    yield ray
    ray.shutdown()


def _write(path, data):
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.slow
@ON_RAY
def test_sweep_of_two_seeds_then_resume_reruns_nothing(pour, tmp_path, ray_local):
    pytest.importorskip("stable_baselines3")
    cfg = _write(tmp_path / "sweep.yml", TINY_SWEEP)
    out = tmp_path / "sw"
    r = pour("sweep", "--config", cfg, "--out", out)
    assert r.returncode == 0, r.stderr
    res = json.loads((out / "sweep.json").read_text())
    trials = res["trials"]
    assert sorted(t["seed"] for t in trials) == [0, 1] and not any("error" in t for t in trials)
    for t in trials:
        assert t["numba_threads"] == 1 and t["cold_start_s"] > 0 and 0 < t["cpu_use"] <= 2.5
        run = pathlib.Path(t["path"]) / "runs"
        (folder,) = run.iterdir()
        config = yaml.safe_load((folder / "config.yml").read_text())
        assert config["env_kwargs"]["w_slosh"] == 7.5 and config["n_timesteps"] == 128  # the sweep reached the run
        assert yaml.safe_load((folder / "args.yml").read_text())["seed"] == t["seed"]
        assert (folder / "model.zip").is_file()
    (config,) = res["configs"]  # one configuration, both seeds
    assert config["seeds"] == [0, 1] and res["best"] == config["config"]
    for k in ("success_final", "mass_error_kg", "q_l_abs_max"):
        m = config[k]
        assert m["n"] == 2 * TINY_SWEEP["episodes"] and m["ci_low"] <= m["mean"] <= m["ci_high"], k
    table = (out / "sweep.md").read_text()
    assert "(best) | 2 |" in table and table.count("| trial_") == 2

    r = pour("sweep", "--out", out, "--resume")
    assert r.returncode == 0, r.stderr
    again = json.loads((out / "sweep.json").read_text())
    assert again["trials"] == trials and again["configs"] == res["configs"]  # a rerun would report other timings
    for t in trials:  # one report per trial (Tune appends a rerun's), one run folder
        assert len((pathlib.Path(t["path"]) / "progress.csv").read_text().splitlines()) == 2
        assert len(list((pathlib.Path(t["path"]) / "runs").iterdir())) == 1


@pytest.mark.slow
@ON_RAY  # its pour sweep starts a local Ray of its own: not beside ray_local
def test_a_stopped_sweep_keeps_its_finished_trial_and_resume_runs_the_other(start_pour, pour, tmp_path):
    """A sweep (its own local Ray, 1 CPU: trials one after another) stopped by Ctrl-C while its second trial
    trains: the first trial's result is kept, the status says a trial did not finish, --resume runs only it."""
    pytest.importorskip("ray")
    pytest.importorskip("stable_baselines3")
    space = {**TINY_SWEEP["space"], "n_timesteps": {"grid": [128, 3200]}}
    sweep = {k: v for k, v in TINY_SWEEP.items() if k != "timesteps"}  # each trial's n_timesteps from the grid
    cfg = _write(tmp_path / "sweep.yml", {**sweep, "seeds": [0], "space": space})
    out = tmp_path / "sw"
    proc = start_pour("sweep", "--config", cfg, "--cpus", 1, "--out", out, cwd=tmp_path)
    deadline = time.monotonic() + TIMEOUT  # the first trial compiles the kernels: minutes on a loaded machine
    while not list(out.glob("trial_*_00000_*/progress.csv")) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.5)
    if proc.poll() is not None or not list(out.glob("trial_*_00000_*/progress.csv")):
        proc.send_signal(signal.SIGINT)  # so that the sweep shuts its Ray down (no-op if it has ended)
        try:
            _, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate(timeout=60)
        pytest.fail(
            f"the sweep ended (exit status {proc.returncode}) or its first trial had not reported in {TIMEOUT} s:\n{err[-3000:]}"
        )
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 1, err[-2000:]
    assert (out / "sweep.json").is_file(), err[-3000:]
    first = json.loads((out / "sweep.json").read_text())["trials"]
    assert "error" not in first[0] and first[1]["error"].startswith("not finished")
    r = pour("sweep", "--out", out, "--resume")
    assert r.returncode == 0, r.stderr
    trials = json.loads((out / "sweep.json").read_text())["trials"]
    assert trials[0] == first[0] and "error" not in trials[1]  # the finished trial as it was, the other done
    assert len((pathlib.Path(trials[0]["path"]) / "progress.csv").read_text().splitlines()) == 2


@pytest.mark.slow
@ON_RAY
def test_a_random_draw_is_the_same_for_every_seed(ray_local, tmp_path):
    """samples x grid: 2 draws of the learning rate x 2 sloshing weights, each configuration with both seeds."""
    from ray import tune

    from benchmarks.sweep import param_space, tune_config

    space = {"learning_rate": {"loguniform": [1e-4, 1e-3]}, "env_kwargs.w_slosh": {"grid": [10.0, 20.0]}}
    spec = {"seeds": [0, 1], "space": space, "samples": 2}
    tuner = tune.Tuner(
        lambda config: tune.report({"lr": config["hp"]["learning_rate"]}),
        param_space=param_space(spec),
        tune_config=tune_config(spec),
        run_config=tune.RunConfig(storage_path=str(tmp_path), verbose=0),
    )
    configs = [r.config for r in tuner.fit()]
    assert len(configs) == 8
    by_config = {}
    for c in configs:
        by_config.setdefault(json.dumps(c["hp"], sort_keys=True), []).append(c["seed"])
    assert len(by_config) == 4 and all(sorted(seeds) == [0, 1] for seeds in by_config.values())
    assert len({c["hp"]["learning_rate"] for c in configs}) == 2


@pytest.mark.slow
@ON_RAY
def test_distributed_compare_gives_the_local_numbers(ray_local):
    from benchmarks import compare
    from pour_env import scenarios

    ctrls = compare.resolve(["paper_pid", "cmaes_pid"])
    suites = [scenarios.SUITE[s] for s in ("paper", "targets", "robot_sensors")]
    local = compare.run(ctrls, suites, seeds=3, progress=False)
    remote = compare.run(ctrls, suites, seeds=3, progress=False, address="auto")
    assert _without_timing(remote) == _without_timing(local)
    assert remote["controllers"]["cmaes_pid"]["by_scenario"]["targets"]["episodes"] == 3


def _without_timing(results: dict) -> str:
    """The results as JSON without compute_ms, a wall-time measurement (present and positive everywhere)."""
    r = json.loads(json.dumps(results, default=repr))
    for c in r["controllers"].values():
        for block in (c["overall"], *c["by_scenario"].values()):
            assert block.pop("compute_ms")["mean"] > 0
    return json.dumps(r, sort_keys=True)


@pytest.mark.slow
@ON_RAY
def test_one_rllib_ppo_iteration_on_the_batched_env(ray_local):
    pytest.importorskip("ray.rllib")
    from ray.rllib.algorithms.ppo import PPOConfig

    from pour_env.rllib import register

    config = (
        PPOConfig()
        .environment(register(), env_config={"randomize": "default", "frame_skip": 5})
        .env_runners(
            num_env_runners=1,
            num_envs_per_env_runner=4,
            gym_env_vectorize_mode="vector_entry_point",
            rollout_fragment_length=64,
        )
        .training(train_batch_size_per_learner=256, minibatch_size=128, num_epochs=1)
        .rl_module(model_config={"fcnet_hiddens": [16]})
    )
    algo = config.build_algo()
    try:
        result = algo.train()
        envs = algo.env_runner_group.foreach_env_runner(
            lambda runner: type(runner.env.unwrapped).__name__, local_env_runner=False
        )
    finally:
        algo.stop()
    assert envs == ["PourVectorEnv"]  # the remote runner built the batched env
    assert result["training_iteration"] == 1 and result["env_runners"]["num_env_steps_sampled_lifetime"] >= 256


def test_the_library_does_not_import_ray():
    code = "import sys, pour_env, pour_env.rllib, pour_env.vector; print('ray' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], env=make_child_env(), capture_output=True, text=True)
    assert out.stdout.strip() == "False", out.stderr


@pytest.mark.slow  # imports Ray and RLlib's env registry
def test_register_refuses_an_unknown_id():
    pytest.importorskip("ray")
    from pour_env.rllib import register

    with pytest.raises(ValueError, match="unknown env id 'Nope-v0'"):
        register(env_id="Nope-v0")


@pytest.mark.parametrize(
    "change, message",
    [
        ({"seed": [0]}, "unknown field(s) ['seed']"),
        ({"seeds": []}, "seeds [] must be a list of distinct integers >= 0"),
        ({"seeds": [0, 0]}, "seeds [0, 0] must be a list of distinct integers >= 0"),
        ({"mode": "torque"}, "mode 'torque' must be one of"),
        ({"cpus_per_trial": 0}, "cpus_per_trial 0 must be an integer >= 1"),
        ({"metric": "reward"}, "metric 'reward' must be one of"),
        ({"space": {"lr": 0.1}}, "unknown hyperparameter(s) ['lr']"),
        ({"space": {"gamma": {"grid": [0.9, 1.5]}}}, "gamma = 1.5 must be a number in [0, 1]"),
        ({"space": {"gamma": {"uniform": [0.9]}}}, "space.gamma: uniform takes [low, high] with low < high"),
        ({"space": {"gamma": {"grid": []}}}, "space.gamma: grid takes a non-empty list"),
        ({"space": {"a.b.c": 1}}, "space.a.b.c: a hyperparameter is a config key"),
        ({"space": {"env_kwargs.frame_skp": {"grid": [5]}}}, "space.env_kwargs.frame_skp: env_kwargs"),
        ({"space": {"env_kwargs.frame_skip": {"choice": [5, 0]}}}, "space.env_kwargs.frame_skip: env_kwargs"),
        ({"config": "missing.yml"}, "missing.yml does not exist"),
    ],
)
def test_bad_sweep_fields_are_one_line_errors(pour, tmp_path, change, message):
    cfg = _write(tmp_path / "bad.yml", {**TINY_SWEEP, **change})
    r = pour("sweep", "--config", cfg, "--out", tmp_path / "sw")
    assert r.returncode == 2 and message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "sw").exists()


def test_sweep_options_are_one_line_errors(pour, tmp_path):
    cfg = _write(tmp_path / "ok.yml", TINY_SWEEP)
    (tmp_path / "sw").mkdir()
    (tmp_path / "sw" / "sweep.yml").write_text("{}")
    (tmp_path / "sw" / "experiment_state-2026-01-01_00-00-00.json").write_text("{}")
    cases = [
        (["--out", tmp_path / "other"], "--config SWEEP.yml is required"),
        (["--config", cfg, "--out", tmp_path / "sw"], "holds a sweep already: --resume it"),
        (["--config", cfg, "--out", tmp_path / "sw", "--resume"], "drop --config"),
        (["--out", tmp_path / "none", "--resume"], "not a sweep folder"),
    ]
    for args, message in cases:
        r = pour("sweep", *args)
        assert r.returncode == 2 and message in r.stderr and len(r.stderr.strip().splitlines()) == 1, (args, r.stderr)


def test_without_ray_the_jobs_say_what_to_install(pour, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    cfg = _write(tmp_path / "ok.yml", TINY_SWEEP)
    for args in (["sweep", "--config", cfg, "--out", tmp_path / "sw"], ["compare", "--quick", "--address", "auto"]):
        r = pour(*args)
        assert r.returncode == 2 and "Ray is not installed: pip install 'pour-env[scale]'" in r.stderr, r.stderr

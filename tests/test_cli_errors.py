"""The ``pour`` CLI on bad input (issue 8, item 3): one clear line on stderr, exit status 2, no traceback.

Every case runs ``pour_env.cli.main`` in-process (conftest's ``pour`` fixture: the exit status,
stdout and stderr captured at the descriptor level; an exception escaping ``main``, a traceback
for a user, fails the test) inside a temporary folder. The last cases run real processes: the
installed ``pour`` console script and ``python -m pour_env.cli``. Two kinds of error:

* problems with the inputs (missing/corrupt files, unknown names, infeasible values):
  ``pour CMD: error: ...``, the only line on stderr;
* malformed command lines, caught by argparse: its usage block, then exactly one
  ``pour CMD: error: ...`` line naming the option (argparse's convention; the usage
  lines are the only other output).

Bugs are kept as strict xfails whose reason says where the fix belongs.
"""

import json
import pathlib
import shutil

import pytest
import yaml


def assert_user_error(r, command: str, *needles: str) -> str:
    """Exit 2, no traceback, exactly one line on stderr: ``pour COMMAND: error: ...`` containing the needles."""
    err = r.stderr
    assert "Traceback" not in err, f"traceback (exit {r.returncode}):\n{err[-3000:]}"
    lines = err.strip().splitlines()
    assert r.returncode == 2, f"exit status {r.returncode}, stderr:\n{err[-3000:]}"
    assert len(lines) == 1, f"{len(lines)} lines on stderr:\n{err[-3000:]}"
    line = lines[0]
    assert line.startswith(f"pour {command}: error: "), line
    for n in needles:
        assert n in line, f"{n!r} not in {line!r}"
    return line


def assert_usage_error(r, command: str | None, *needles: str) -> str:
    """argparse's error: exit 2, no traceback, usage lines and one ``error:`` line naming the problem."""
    err = r.stderr
    assert "Traceback" not in err, err[-3000:]
    assert r.returncode == 2, f"exit status {r.returncode}:\n{err[-3000:]}"
    lines = err.strip().splitlines()
    errors = [ln for ln in lines if ": error: " in ln]
    assert len(errors) == 1 and lines[-1] == errors[0], err
    assert all(ln.startswith("usage: ") or ln.startswith(" ") for ln in lines[:-1]), err
    prefix = f"pour {command}: error: " if command else "pour: error: "
    assert errors[0].startswith(prefix), errors[0]
    for n in needles:
        assert n in errors[0], f"{n!r} not in {errors[0]!r}"
    return errors[0]


# Files ----------------------------------------------------------------------------------


def write_config(path: pathlib.Path, entry, env_id: str = "Pour-v0") -> pathlib.Path:
    path.write_text(yaml.safe_dump({env_id: entry}))
    return path


def copy_run(
    run_dir: pathlib.Path,
    tmp_path: pathlib.Path,
    corrupt: str | None = None,
    content: bytes = b"PK\x03\x04 not a zip, truncated",
) -> pathlib.Path:
    d = tmp_path / "run"
    shutil.copytree(run_dir, d)
    if corrupt:
        (d / corrupt).write_bytes(content)
    return d


# pour train -------------------------------------------------------------------------------


def test_train_missing_config(pour, tmp_path):
    assert_user_error(pour("train", "--config", "nope.yml", cwd=tmp_path), "train", "nope.yml", "does not exist")


@pytest.mark.parametrize("text", ["Pour-v0: [unclosed\n  n_envs: 2\n", "\x00\x01 binary", "a: b: c\n"])
def test_train_corrupt_yaml(pour, tmp_path, text):
    (tmp_path / "bad.yml").write_text(text)
    assert_user_error(pour("train", "--config", "bad.yml", cwd=tmp_path), "train", "bad.yml", "not valid YAML")


def test_train_config_without_the_env_entry(pour, tmp_path, tiny_ppo):
    write_config(tmp_path / "c.yml", tiny_ppo(), env_id="CartPole-v1")
    assert_user_error(pour("train", "--config", "c.yml", cwd=tmp_path), "train", "c.yml", "Pour-v0")


def test_train_names_the_entry_it_cannot_choose_and_the_algorithm_a_config_is_not_for(pour, tmp_path, tiny_ppo):
    from agents.algos import HYPERPARAMS_DIR

    robust = HYPERPARAMS_DIR / "ppo_robust.yml"
    assert_user_error(pour("train", "--config", robust), "train", "PourHard-v0", "PourRandomFull-v0", "--env")
    assert_user_error(pour("train", "--algo", "sac", "--mode", "pid_gains"), "train", "no entry for mode pid_gains")
    write_config(tmp_path / "c.yml", tiny_ppo())
    assert_user_error(pour("train", "--algo", "td3", "--config", "c.yml"), "train", "n_steps", "for td3")
    assert_user_error(pour("train", "--env", "PourGains-v0", "--mode", "w3"), "train", "PourGains-v0 is pid_gains")
    assert_usage_error(pour("train", "--algo", "a2c"), "train", "--algo", "a2c")


def test_train_config_with_unknown_hyperparameter(pour, tmp_path, tiny_ppo):
    write_config(tmp_path / "c.yml", {**tiny_ppo(), "learning_rat": 0.1})
    assert_user_error(pour("train", "--config", "c.yml", cwd=tmp_path), "train", "learning_rat")


def test_train_config_with_unknown_env_argument(pour, tmp_path, tiny_ppo):
    write_config(tmp_path / "c.yml", {**tiny_ppo(), "env_kwargs": {"frame_skipp": 5}})
    assert_user_error(pour("train", "--config", "c.yml", cwd=tmp_path), "train", "frame_skipp")


def test_train_config_entry_that_is_not_a_mapping(pour, tmp_path):
    (tmp_path / "c.yml").write_text("Pour-v0: 5\n")
    assert_user_error(pour("train", "--config", "c.yml", cwd=tmp_path), "train", "c.yml", "Pour-v0")


def test_train_config_with_invalid_env_argument(pour, tmp_path, tiny_ppo):
    write_config(tmp_path / "c.yml", {**tiny_ppo(), "env_kwargs": {"frame_skip": 0}})
    r = pour("train", "--config", "c.yml", "--out", "runs", cwd=tmp_path)
    assert_user_error(r, "train", "frame_skip")
    assert not list((tmp_path / "runs").glob("*")), "a failed start left a run folder behind"


def test_train_negative_n_envs(pour, tmp_path, tiny_ppo):
    write_config(tmp_path / "c.yml", tiny_ppo())
    r = pour("train", "--config", "c.yml", "--n-envs", "-1", "--timesteps", "10", cwd=tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert "--n-envs" in r.stderr.strip().splitlines()[-1] or "num_envs" in r.stderr


def test_train_unknown_mode(pour, tmp_path):
    assert_usage_error(pour("train", "--mode", "w4", cwd=tmp_path), "train", "--mode", "w4")


def test_train_resume_not_a_run_folder(pour, tmp_path):
    assert_user_error(pour("train", "--resume", "nowhere", cwd=tmp_path), "train", "nowhere", "not a run folder")


def test_train_resume_without_checkpoints(pour, tmp_path, tiny_ppo):
    (tmp_path / "r" / "checkpoints").mkdir(parents=True)
    (tmp_path / "r" / "config.yml").write_text(yaml.safe_dump(tiny_ppo()))
    assert_user_error(pour("train", "--resume", "r", cwd=tmp_path), "train", "no checkpoint")


@pytest.mark.parametrize(
    "corrupt", ["checkpoints/ppo_64_steps.zip", "checkpoints/ppo_vecnormalize_64_steps.npz", "config.yml"]
)
def test_train_resume_corrupt_file(pour, run_dir, tmp_path, corrupt):
    d = copy_run(run_dir, tmp_path, corrupt, b"a: [\n" if corrupt.endswith(".yml") else b"PK\x03\x04 truncated")
    r = pour("train", "--resume", d, "--timesteps", "96", "--no-progress", cwd=tmp_path)
    assert_user_error(r, "train", pathlib.Path(corrupt).name)


def test_train_resume_checkpoint_without_its_vecnormalize(pour, run_dir, tmp_path):
    d = copy_run(run_dir, tmp_path)
    (d / "checkpoints" / "ppo_vecnormalize_64_steps.npz").unlink()
    r = pour("train", "--resume", d, "--timesteps", "96", "--no-progress", cwd=tmp_path)
    assert_user_error(r, "train", "vecnormalize")


def test_train_resume_valid_run_continues(pour, run_dir, tmp_path):
    """The fixture's run folder is valid: --resume continues it (so the corrupt-file cases test only the corruption)."""
    d = copy_run(run_dir, tmp_path)
    r = pour("train", "--resume", d, "--timesteps", "96", "--no-progress", "--eval-freq", "100000", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert yaml.safe_load((d / "train.yml").read_text())["timesteps"] >= 96


# pour evaluate ---------------------------------------------------------------------------


def test_evaluate_missing_run_folder(pour, tmp_path):
    assert_user_error(pour("evaluate", "--model", "nowhere", cwd=tmp_path), "evaluate", "nowhere")


def test_evaluate_folder_without_model(pour, tmp_path):
    (tmp_path / "r").mkdir()
    assert_user_error(pour("evaluate", "--model", "r", cwd=tmp_path), "evaluate", "model.zip")


@pytest.mark.parametrize(
    "corrupt",
    [
        "model.zip",
        "vecnormalize.npz",
    ],
)
def test_evaluate_corrupt_checkpoint(pour, run_dir, tmp_path, corrupt):
    d = copy_run(run_dir, tmp_path, corrupt)
    assert_user_error(
        pour("evaluate", "--model", d, "--episodes", "2", cwd=tmp_path), "evaluate", corrupt, "cannot load"
    )


def test_evaluate_corrupt_config(pour, run_dir, tmp_path):
    d = copy_run(run_dir, tmp_path, "config.yml", b"a: [\n")
    assert_user_error(pour("evaluate", "--model", d, "--episodes", "2", cwd=tmp_path), "evaluate", "config.yml")


def test_evaluate_zero_episodes(pour, run_dir, tmp_path):
    assert_user_error(pour("evaluate", "--model", run_dir, "--episodes", "0", cwd=tmp_path), "evaluate", "--episodes")


def test_evaluate_valid_run(pour, run_dir, tmp_path):
    r = pour("evaluate", "--model", run_dir, "--episodes", "2", "--json", "e.json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert json.loads((tmp_path / "e.json").read_text())["episodes"] == 2


# pour compare ------------------------------------------------------------------------------


def test_compare_unknown_controller(pour, tmp_path):
    line = assert_user_error(
        pour("compare", "--controllers", "pid_of_doom", "--quick", cwd=tmp_path), "compare", "pid_of_doom"
    )
    assert "paper_pid" in line  # lists the known names


def test_compare_controller_module_that_does_not_import(pour, tmp_path):
    assert_user_error(
        pour("compare", "--controllers", "no_such_module:make", cwd=tmp_path), "compare", "no_such_module"
    )


def test_compare_controller_factory_that_returns_something_else(pour, tmp_path):
    assert_user_error(
        pour("compare", "--controllers", "os:getcwd", "--scenarios", "paper", cwd=tmp_path), "compare", "os:getcwd"
    )


def test_compare_unknown_scenario(pour, tmp_path):
    assert_user_error(pour("compare", "--scenarios", "moon", cwd=tmp_path), "compare", "moon")


def test_compare_negative_seeds(pour, tmp_path):
    assert_user_error(
        pour("compare", "--seeds", "-1", "--controllers", "paper_pid", cwd=tmp_path), "compare", "--seeds"
    )


def test_compare_zero_seeds(pour, tmp_path):
    r = pour(
        "compare", "--seeds", "0", "--controllers", "paper_pid", "--scenarios", "targets", "--out", "o", cwd=tmp_path
    )
    assert_user_error(r, "compare", "--seeds")


# pour tune -------------------------------------------------------------------------------


def test_tune_infeasible_target(pour, tmp_path):
    assert_user_error(pour("tune", "--target-mass", "100", "--budget", "5", cwd=tmp_path), "tune", "target_mass")


def test_tune_unknown_method(pour, tmp_path):
    assert_usage_error(pour("tune", "--method", "gradient_descent", cwd=tmp_path), "tune", "--method")


def test_tune_zero_budget(pour, tmp_path):
    assert_usage_error(pour("tune", "--budget", "0", cwd=tmp_path), "tune", "--budget")


def test_tune_scenarios_without_the_gradient_tuner(pour, tmp_path):
    r = pour("tune", "--method", "cmaes", "--scenarios", "2", "--budget", "5", cwd=tmp_path)
    assert_user_error(r, "tune", "--scenarios", "gradient")


def test_tune_gradient_on_the_linear_model(pour, tmp_path):
    r = pour("tune", "--method", "gradient", "--model", "linear", "--budget", "8", "--no-progress", cwd=tmp_path)
    assert_user_error(r, "tune", "nonlinear")


# pour paper ------------------------------------------------------------------------------


def test_paper_negative_time(pour, tmp_path):
    assert_usage_error(pour("paper", "--t-end", "-1", cwd=tmp_path), "paper", "--t-end")


def test_paper_non_numeric_gains(pour, tmp_path):
    assert_usage_error(pour("paper", "--gains", "a", "b", "c", cwd=tmp_path), "paper", "--gains")


def test_paper_non_finite_gains(pour, tmp_path):
    assert_usage_error(pour("paper", "--gains", "nan", "1", "1", "--t-end", "0.5", cwd=tmp_path), "paper", "--gains")


@pytest.mark.parametrize("args", [("--gains", "-5", "-5", "-5"), ("--control-period", "1.0")])
def test_paper_never_writes_nan(pour, tmp_path, args):
    r = pour("paper", *args, "--t-end", "5", "--out", "o", cwd=tmp_path)
    if r.returncode == 2:  # refused: as a usage error or a user error, either way one error line, no traceback
        assert "Traceback" not in r.stderr and r.stderr.strip().splitlines()[-1].startswith("pour paper: error: ")
        return
    assert r.returncode == 0, r.stderr[-3000:]

    def reject(token):
        raise ValueError(f"non-finite {token} in paper.json")

    json.loads((tmp_path / "o" / "paper.json").read_text(), parse_constant=reject)


def test_paper_json_is_strict_when_q_t_never_settles(pour, tmp_path):
    """Issue 18: 0.5 s is too short for q_t to settle: the settling time is null (it was Infinity)."""
    assert pour("paper", "--t-end", "0.5", "--out", "o", cwd=tmp_path).returncode == 0

    def reject(token):
        raise ValueError(f"non-standard JSON constant {token} in paper.json")

    s = json.loads((tmp_path / "o" / "paper.json").read_text(), parse_constant=reject)
    assert s["q_t_settling_time"] is None
    assert sorted(p.name[:5] for p in (tmp_path / "o").glob("fig*.png")) == [f"fig{n:02d}" for n in range(3, 13)]


QUICK = {
    "compare": ["--controllers", "paper_pid", "--scenarios", "paper", "--seeds", "1"],
    "tune": ["--budget", "8"],
    "paper": ["--t-end", "0.1"],
}
"""Short runs of the commands that write outputs."""
BLOCKED = [
    ("paper", "--out", "blocker"),
    ("paper", "--json", "blocker/paper.json"),
    ("paper", "--gif", "blocker/paper.gif"),
    ("compare", "--out", "blocker/compare"),
    ("compare", "--json", "blocker/compare.json"),
    ("compare", "--gif", "blocker/compare.gif"),
    ("tune", "--json", "blocker/tune.json"),
    ("tune", "--gains-out", "blocker/tune.gains"),
]


@pytest.mark.parametrize("command, option, target", BLOCKED)
def test_a_blocked_output_path_fails_before_the_run(pour, tmp_path, command, option, target):
    """A file in the way of an output is named before the run writes anything."""
    (tmp_path / "blocker").write_text("a file, not a folder")
    assert_user_error(pour(command, option, target, *QUICK[command], cwd=tmp_path), command, option, "blocker")
    assert [p.name for p in tmp_path.iterdir()] == ["blocker"], "found before the run wrote anything"


@pytest.mark.parametrize(
    "command, option", [("paper", "--json"), ("paper", "--gif"), ("compare", "--json"), ("tune", "--gains-out")]
)
def test_an_output_file_that_is_a_folder_fails_before_the_run(pour, tmp_path, command, option):
    (tmp_path / "a_folder").mkdir()
    r = pour(command, option, "a_folder", *QUICK[command], cwd=tmp_path)
    assert_user_error(r, command, option, "a_folder", "is a folder")
    assert [p.name for p in tmp_path.iterdir()] == ["a_folder"] and not any((tmp_path / "a_folder").iterdir())


@pytest.mark.parametrize("args", [("--t-end", "1e9"), ("--control-period", "1e-12", "--t-end", "0.1")])
def test_paper_absurd_horizon(pour, tmp_path, args):
    r = pour("paper", *args, cwd=tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-2000:]


# The entry point itself --------------------------------------------------------------------


def test_no_subcommand(pour, tmp_path):
    assert_usage_error(pour(cwd=tmp_path), None, "command")


def test_unknown_subcommand(pour, tmp_path):
    assert_usage_error(pour("pur", cwd=tmp_path), None, "pur")


# Real processes: what a user runs --------------------------------------------------------------


@pytest.mark.parametrize(
    "args, command, needle",
    [
        (("compare", "--scenarios", "moon"), "compare", "moon"),
        pytest.param(("pur",), None, "pur", marks=pytest.mark.slow),
    ],
)
def test_console_script_reports_errors_in_one_line(run_pour, tmp_path, args, command, needle):
    """The installed ``pour`` script, in a fresh process: a user error, and argparse's usage error."""
    r = run_pour(*args, cwd=tmp_path, how="script")
    if command is None:
        assert_usage_error(r, command, needle)
    else:
        assert_user_error(r, command, needle)


def test_module_entry_point_reports_user_errors_in_one_line(run_pour, tmp_path):
    assert_user_error(run_pour("paper", "--t-end", "1e9", cwd=tmp_path, how="module"), "paper", "--t-end")


# Issue 18: the error table (each case ended in a traceback, or said nothing useful) --------------------------

CONFIG_CASES = [
    ({"env_kwargs": "abc"}, ["env_kwargs", "mapping"]),
    ({"learning_rate": "lin_abc"}, ["learning_rate", "lin_"]),
    ({"policy": "NotAPolicy"}, ["policy", "MlpPolicy"]),
    ({"batch_size": 0}, ["batch_size", ">= 2"]),
    ({"n_envs": "abc"}, ["n_envs", "[1, 4096]"]),
    ({"gamma": 5.0, "n_epochs": -3}, ["gamma", "[0, 1]", "n_epochs", ">= 1"]),
    ({"policy_kwargs": {"net_arch": "abc"}}, ["PPO refuses"]),
    ({"env_kwargs": {"randomize": {"h_s0": [0.001, 0.169]}}}, ["infeasible together", "h_s0"]),
]


@pytest.mark.parametrize("change, needles", CONFIG_CASES, ids=[next(iter(c)) for c, _ in CONFIG_CASES])
def test_train_config_errors_name_the_field_and_its_range(pour, tmp_path, tiny_ppo, change, needles):
    write_config(tmp_path / "c.yml", {**tiny_ppo(), **change})
    r = pour("train", "--config", "c.yml", "--out", "runs", "--no-progress", cwd=tmp_path)
    assert_user_error(r, "train", *needles)
    assert not list((tmp_path / "runs").glob("*")), "a failed start left a run folder behind"


def test_train_binary_config(pour, tmp_path):
    (tmp_path / "bad.yml").write_bytes(b"\xff\xfe\x00\x01binary\x89PNG")
    assert_user_error(pour("train", "--config", "bad.yml", cwd=tmp_path), "train", "bad.yml", "not valid YAML")


@pytest.mark.parametrize("option, value", [("--eval-freq", "0"), ("--checkpoint-freq", "-1"), ("--seed", "-1")])
def test_train_counts_must_be_positive(pour, tmp_path, option, value):
    """--eval-freq 0 ran 256 evaluations in 64 steps; --checkpoint-freq -1 wrote 512 checkpoints."""
    assert_usage_error(pour("train", option, value, cwd=tmp_path), "train", option)


@pytest.mark.parametrize(
    "option, value", [("--seed", "3"), ("--mode", "pid_gains"), ("--config", "x.yml"), ("--out", "o")]
)
def test_resume_refuses_the_options_it_would_ignore(pour, run_dir, tmp_path, option, value):
    r = pour("train", "--resume", run_dir, option, value, cwd=tmp_path)
    assert_user_error(r, "train", "--resume", option)


def run_with_config(run_dir, tmp_path, **changes) -> pathlib.Path:
    d = copy_run(run_dir, tmp_path)
    hp = yaml.safe_load((d / "config.yml").read_text())
    for k, v in changes.items():
        if k in ("frame_skip", "observation"):
            hp["env_kwargs"][k] = v
        else:
            hp[k] = v
    (d / "config.yml").write_text(yaml.safe_dump(hp))
    return d


@pytest.mark.parametrize(
    "changes, needles",
    [
        ({"frame_skip": 0}, ["config.yml", "frame_skip", "[1, 10000]"]),
        ({"observation": "bogus"}, ["config.yml", "observation", "measured"]),
        ({"frame_stack": 2}, ["model.zip", "observation_space", "frame_stack"]),
    ],
    ids=["frame_skip", "observation", "stacked config, unstacked model"],
)
def test_evaluate_a_run_whose_config_does_not_fit(pour, run_dir, tmp_path, changes, needles):
    d = run_with_config(run_dir, tmp_path, **changes)
    assert_user_error(pour("evaluate", "--model", d, "--episodes", "1", cwd=tmp_path), "evaluate", *needles)


def test_evaluate_a_pid_gains_model_in_a_w3_run(pour, run_dir, tmp_path, tiny_ppo):
    from stable_baselines3 import PPO

    from agents.train import make_envs

    d = copy_run(run_dir, tmp_path)
    hp = tiny_ppo("PourGains-v0")
    env = make_envs("pid_gains", 2, 0, hp["env_kwargs"], normalize=False)
    PPO("MlpPolicy", env, n_steps=8, batch_size=16, device="cpu").save(str(d / "model.zip"))
    assert_user_error(pour("evaluate", "--model", d, "--episodes", "1", cwd=tmp_path), "evaluate", "model.zip", "shape")


@pytest.mark.parametrize("spec, needle", [("json:loads", "factory failed"), ("os:sep", "not a factory")])
def test_compare_a_factory_that_is_not_one(pour, tmp_path, spec, needle):
    assert_user_error(
        pour("compare", "--controllers", spec, "--scenarios", "paper", cwd=tmp_path), "compare", spec, needle
    )


def test_soak_negative_seed(pour, tmp_path):
    assert_user_error(pour("soak", "--seed", "-1", "--steps", "10", cwd=tmp_path), "soak", "--seed", ">= 0")


# pour bench ------------------------------------------------------------------------------


def test_bench_against_a_folder_without_pour_env(pour, tmp_path):
    assert_user_error(pour("bench", "--against", str(tmp_path), cwd=tmp_path), "bench", "--against", "pour_env")


def test_bench_against_zero_pairs(pour, tmp_path):
    assert_usage_error(pour("bench", "--against", str(tmp_path), "--pairs", "0", cwd=tmp_path), "bench", "--pairs")


def test_bench_against_a_tree_whose_pour_env_fails(pour, tmp_path):
    (tmp_path / "broken" / "pour_env").mkdir(parents=True)
    (tmp_path / "broken" / "pour_env" / "__init__.py").write_text("raise ImportError('this tree is broken')\n")
    r = pour("bench", "--against", str(tmp_path / "broken"), "--pairs", "1", cwd=tmp_path)
    assert_user_error(r, "bench", "--against", "this tree is broken")


@pytest.mark.parametrize(
    "args, needle",
    [(("--pairs", "2"), "--against"), (("--no-cold",), "--against"), (("--compile-events", "--quick"), "--quick")],
)
def test_bench_options_that_need_another(pour, tmp_path, args, needle):
    assert_user_error(pour("bench", *args, cwd=tmp_path), "bench", needle)

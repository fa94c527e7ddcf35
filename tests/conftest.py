"""Shared test helpers: headless setup, the tree under test in child processes, the ``pour`` CLI
in-process and as a real process, and tiny PPO hyperparameters.

Fixtures (all built on public APIs only: ``pour_env.cli.main``, the ``pour`` console script,
``python -m pour_env.cli``):

* ``child_env``: the environment for any child process: headless, warnings off, and
  ``PYTHONPATH`` starting with this repository's root, so a child imports the tree under
  test, never whatever ``pour_env`` happens to be installed;
* ``run_python(*args, cwd=None, timeout=...)``: ``python ARGS`` in a child, output captured as text;
* ``pour(*args, cwd=tmp_path)``: ``pour ARGS`` in-process through ``pour_env.cli.main``, stdout and
  stderr captured at the file-descriptor level; returns a :class:`CliResult` shaped like a
  ``subprocess.CompletedProcess`` (``returncode``, ``stdout``, ``stderr``). An exception that
  escapes ``main`` (what a user would see as a traceback) fails the test with its traceback;
* ``run_pour(*args, cwd=None, how="entry"|"module"|"script")``: ``pour ARGS`` in a real process:
  the console script's entry point (``python -c "...main()"``), ``python -m pour_env.cli`` or the
  installed ``pour`` script itself;
* ``start_pour(*args, cwd, sigint=True)``: the same as a ``subprocess.Popen``, for Ctrl-C and kill tests;
* ``tiny_ppo``: PPO hyperparameters that train in seconds (:class:`TinyPPO`).

Most tests of 2 s or more carry ``@pytest.mark.slow``: ``python -m pytest -q -n auto --dist loadgroup -m "not
slow" tests`` is the fast loop, ``python -m pytest -q -n auto --dist loadgroup tests`` runs everything (CI):
pytest-xdist's one worker per core, the tests of one ``xdist_group`` (those that start a local Ray) in one worker.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import pathlib
import shutil
import subprocess
import sys
import sysconfig

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
"""The repository under test: the parent of tests/."""

# Headless, before any test module imports pygame or matplotlib
HEADLESS = {"SDL_VIDEODRIVER": "dummy", "MPLBACKEND": "Agg", "PYGAME_HIDE_SUPPORT_PROMPT": "1"}
os.environ.update(HEADLESS)

import matplotlib  # noqa: E402  (after MPLBACKEND, and in case a plugin imported it first)

matplotlib.use("Agg")

ENTRY = "import sys; from pour_env.cli import main; sys.exit(main())"
"""What the installed ``pour`` console script executes."""
SIGINT_ENTRY = (
    "import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
    "from pour_env.cli import main; sys.exit(main())"
)
"""The same, handling Ctrl-C even when the test runner was started with SIGINT ignored (background jobs)."""
TIMEOUT = 600
"""Seconds a child process may run before the test fails."""

TINY_PPO = {
    "Pour-v0": {
        "n_envs": 2,
        "n_timesteps": 128,
        "policy": "MlpPolicy",
        "normalize": True,
        "n_steps": 32,
        "batch_size": 64,
        "n_epochs": 1,
        "policy_kwargs": {"net_arch": {"pi": [8], "vf": [8]}},
        "env_kwargs": {"action_mode": "w3", "randomize": "default", "frame_skip": 5},
    },
    "PourGains-v0": {
        "n_envs": 2,
        "n_timesteps": 16,
        "policy": "MlpPolicy",
        "normalize": True,
        "n_steps": 8,
        "batch_size": 16,
        "n_epochs": 1,
        "gamma": 0.0,
        "policy_kwargs": {"net_arch": {"pi": [8], "vf": [8]}},
        "env_kwargs": {"action_mode": "pid_gains", "randomize": "default", "episode_time": 3.0},
    },
}


def make_child_env() -> dict:
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
    return {**os.environ, **HEADLESS, "PYTHONWARNINGS": "ignore", "PYTHONPATH": path}


@pytest.fixture(scope="session")
def child_env() -> dict:
    """The environment of every child process: this tree first on PYTHONPATH, headless, warnings off."""
    return make_child_env()


@pytest.fixture(scope="session")
def run_python(child_env):
    """``run_python(*args, cwd=None, timeout=TIMEOUT)``: ``python ARGS`` in a child running this tree."""

    def run(*args, cwd=None, timeout=TIMEOUT) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, *map(str, args)], cwd=cwd, env=child_env, capture_output=True, text=True, timeout=timeout
        )

    return run


def pour_script() -> str:
    """The installed ``pour`` console script (beside this interpreter, else on PATH)."""
    beside = pathlib.Path(sysconfig.get_path("scripts")) / "pour"
    found = str(beside) if beside.exists() else shutil.which("pour")
    if found is None:
        pytest.skip("the pour console script is not installed (pip install -e .)")
    return found


@pytest.fixture(scope="session")
def run_pour(child_env):
    """``run_pour(*args, cwd=None, how="entry")``: ``pour ARGS`` in a real child process.

    how: ``"entry"`` the console script's entry point (``python -c "...main()"``), ``"module"``
    ``python -m pour_env.cli``, ``"script"`` the installed ``pour`` script."""

    def run(*args, cwd=None, how="entry", timeout=TIMEOUT) -> subprocess.CompletedProcess:
        head = {
            "entry": lambda: [sys.executable, "-c", ENTRY],
            "module": lambda: [sys.executable, "-m", "pour_env.cli"],
            "script": lambda: [pour_script()],
        }[how]()
        cmd = [*head, *map(str, args)]
        return subprocess.run(cmd, cwd=cwd, env=child_env, capture_output=True, text=True, timeout=timeout)

    return run


@pytest.fixture(scope="session")
def start_pour(child_env):
    """``start_pour(*args, cwd, sigint=True)``: ``pour ARGS`` started as a ``subprocess.Popen`` (text pipes).

    sigint: the child turns Ctrl-C into KeyboardInterrupt even if this runner ignores SIGINT;
    False runs the console script's plain entry point."""

    def start(*args, cwd, sigint=True) -> subprocess.Popen:
        cmd = [sys.executable, "-c", SIGINT_ENTRY if sigint else ENTRY, *map(str, args)]
        return subprocess.Popen(cmd, cwd=cwd, env=child_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    return start


@dataclasses.dataclass
class CliResult:
    """The outcome of ``pour ARGS`` run in-process, shaped like ``subprocess.CompletedProcess``."""

    args: list[str]
    returncode: int
    stdout: str
    stderr: str


def exit_status(code) -> int:
    """The process exit status ``sys.exit(code)`` gives."""
    if code is None:
        return 0
    return code if isinstance(code, int) else 1


@pytest.fixture
def pour(capfd, monkeypatch, tmp_path):
    """``pour(*args, cwd=None)``: ``pour ARGS`` in-process (``pour_env.cli.main``), in folder cwd
    (default: the test's tmp_path, so default output folders never land in the repository).

    Returns a :class:`CliResult` with main's status (argparse's ``SystemExit`` becomes its status,
    as in a process) and what the call wrote to stdout and stderr, captured at the descriptor level
    so that output bypassing ``sys.stderr`` is seen too. Any other exception propagates and fails the
    test: in a process it would be a traceback."""
    from pour_env.cli import main

    def run(*args, cwd=None) -> CliResult:
        argv = [str(a) for a in args]
        monkeypatch.chdir(tmp_path if cwd is None else cwd)
        capfd.readouterr()  # only this call's output
        try:
            status = main(argv)
        except SystemExit as e:
            status = exit_status(e.code)
        out, err = capfd.readouterr()
        return CliResult(argv, status, out, err)

    return run


class TinyPPO:
    """PPO hyperparameters for ``pour train`` that train in seconds (an rl-zoo3 file's mapping).

    ``tiny_ppo()`` a fresh copy of the ``Pour-v0`` entry (``tiny_ppo("PourGains-v0")`` the other);
    ``tiny_ppo.document()`` a fresh copy of the whole file; ``tiny_ppo.write(path)`` writes it as YAML."""

    def __call__(self, env_id: str = "Pour-v0") -> dict:
        return copy.deepcopy(TINY_PPO[env_id])

    def document(self) -> dict:
        return copy.deepcopy(TINY_PPO)

    def write(self, path, document: dict | None = None) -> pathlib.Path:
        import yaml

        path = pathlib.Path(path)
        path.write_text(yaml.safe_dump(self.document() if document is None else document))
        return path


@pytest.fixture(scope="session")
def tiny_ppo() -> TinyPPO:
    return TinyPPO()


@pytest.fixture(scope="session")
def run_dir(tmp_path_factory, tiny_ppo) -> pathlib.Path:
    """A valid run folder as ``pour train`` writes it (untrained tiny PPO): config.yml, model.zip,
    vecnormalize.npz and one checkpoint, ppo_64_steps.zip with ppo_vecnormalize_64_steps.npz."""
    pytest.importorskip("stable_baselines3")
    import shutil

    import yaml
    from stable_baselines3 import PPO

    from agents.algos import PPO_KEYS
    from agents.runs import save_stats
    from agents.train import make_envs

    hp = tiny_ppo()
    d = tmp_path_factory.mktemp("run")
    env = make_envs("w3", hp["n_envs"], 0, hp["env_kwargs"], normalize=True)
    model = PPO("MlpPolicy", env, device="cpu", seed=0, **{k: v for k, v in hp.items() if k in PPO_KEYS})
    model.num_timesteps = 64
    model.save(str(d / "model.zip"))
    save_stats(env, d / "vecnormalize.npz")
    (d / "config.yml").write_text(yaml.safe_dump(hp))
    (d / "checkpoints").mkdir()
    shutil.copy(d / "model.zip", d / "checkpoints" / "ppo_64_steps.zip")
    shutil.copy(d / "vecnormalize.npz", d / "checkpoints" / "ppo_vecnormalize_64_steps.npz")
    env.close()
    return d

"""Nothing lost (issue 8, item 4): atomic outputs, crash-safe checkpoints, Ctrl-C and --resume.

* pour_env.files: a writer that dies mid-write (exception, Ctrl-C, or a hard kill of the
  process) leaves the old file byte for byte and, unless the process itself is killed,
  no temporary file; the temporary file lives beside the target (same file system).
* Every command's outputs go through write-then-rename: each command runs in-process
  with ``os.replace`` traced, and every file it leaves in its output folder must have
  been renamed into place (TensorBoard's append-only event logs excepted).
* pour train: a crash while a checkpoint is written must not leave a corrupt "latest"
  checkpoint; SIGINT saves a checkpoint that ``--resume`` continues; a hard kill leaves
  periodic checkpoints that ``--resume`` continues; ``--resume`` alone continues a
  pid_gains run.
"""

import json
import os
import pathlib
import signal
import subprocess
import time
import zipfile

import pytest
import yaml

from pour_env import files

OLD = b"the good old file\n" * 100


def temp_files(folder: pathlib.Path) -> list[pathlib.Path]:
    return [p for p in folder.rglob("*") if p.name.endswith(".tmp")]


@pytest.fixture
def old_file(tmp_path) -> pathlib.Path:
    p = tmp_path / "out" / "result.json"
    p.parent.mkdir()
    p.write_bytes(OLD)
    return p


class Crash(Exception):
    pass


# pour_env.files -------------------------------------------------------------------------------


@pytest.mark.parametrize("exc", [Crash, KeyboardInterrupt, MemoryError])
def test_writer_dying_mid_write_keeps_the_old_file(old_file, exc):
    seen = []

    def writer(tmp):
        seen.append(pathlib.Path(tmp))
        with open(tmp, "wb") as f:
            f.write(b"half a fi")
            f.flush()
            raise exc("crash mid-write")

    with pytest.raises(exc):
        files.atomic_write(old_file, writer)
    assert old_file.read_bytes() == OLD
    assert temp_files(old_file.parent) == [] and sorted(old_file.parent.iterdir()) == [old_file]
    assert seen[0].parent == old_file.parent  # same folder, hence same file system: the rename is atomic
    assert seen[0] != old_file


def test_crash_between_write_and_rename_keeps_the_old_file(old_file, monkeypatch):
    def replace(src, dst):
        raise Crash("power cut before the rename")

    monkeypatch.setattr(files.os, "replace", replace)
    with pytest.raises(Crash):
        files.write_text(old_file, "new content")
    assert old_file.read_bytes() == OLD and temp_files(old_file.parent) == []


def test_json_that_cannot_be_serialised_keeps_the_old_file(old_file):
    with pytest.raises(TypeError):
        files.write_json(old_file, {"a": object()})
    assert old_file.read_bytes() == OLD and temp_files(old_file.parent) == []


def test_figure_that_fails_to_render_keeps_the_old_file(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    png = tmp_path / "fig.png"
    png.write_bytes(OLD)
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    real = fig.savefig

    def savefig(target, **kw):
        real(target, **kw)  # a complete PNG in the temporary file ...
        with open(target, "r+b") as f:
            f.truncate(10)  # ... then cut short, as a crash would
        raise Crash("renderer died")

    monkeypatch.setattr(fig, "savefig", savefig)
    with pytest.raises(Crash):
        files.save_figure(fig, png)
    plt.close(fig)
    assert png.read_bytes() == OLD and temp_files(tmp_path) == []


def test_successful_write_replaces_and_has_open_permissions(old_file):
    files.write_json(old_file, {"x": 1})
    assert old_file.read_text() == '{\n  "x": 1\n}\n'
    assert temp_files(old_file.parent) == []
    umask = os.umask(0)
    os.umask(umask)
    assert (old_file.stat().st_mode & 0o777) == (0o666 & ~umask)


def test_hard_kill_mid_write_keeps_the_old_file(old_file, run_python):
    """The process dies (os._exit: no finally, no cleanup) half-way through writing: the target is untouched."""
    code = (
        "import os, sys; from pour_env.files import atomic_write\n"
        "def w(tmp):\n"
        "    f = open(tmp, 'wb'); f.write(b'half'); f.flush(); os._exit(9)\n"
        "atomic_write(sys.argv[1], w)\n"
    )
    r = run_python("-c", code, old_file, timeout=60)
    assert r.returncode == 9
    assert old_file.read_bytes() == OLD
    leftovers = temp_files(old_file.parent)
    assert all(p.name.startswith(".") for p in leftovers)  # at most a hidden temp file, never the target


def test_a_killed_writers_temp_file_is_removed_by_the_next_write(old_file, run_python):
    """Issue 18: a hard kill leaves ``.NAME.PID.XXXX.tmp``; the next write of NAME removes it, while a live
    writer's temp file (this process's pid) and other hidden files stay."""
    code = (
        "import os, sys; from pour_env.files import atomic_write\n"
        "def w(tmp):\n"
        "    f = open(tmp, 'wb'); f.write(b'half'); f.flush(); os._exit(9)\n"
        "atomic_write(sys.argv[1], w)\n"
    )
    assert run_python("-c", code, old_file, timeout=60).returncode == 9
    (stale,) = temp_files(old_file.parent)
    live = old_file.parent / f".{old_file.name}.{os.getpid()}.abcd.tmp"
    live.write_bytes(b"being written")
    dead = subprocess.Popen(["true"])
    dead.wait()
    other = old_file.parent / f".other.json.{dead.pid}.abcd.tmp"  # another target's: left to its next write
    other.write_bytes(b"x")
    files.write_json(old_file, {"x": 1})
    assert not stale.exists() and live.exists() and other.exists()
    assert files.remove_stale(old_file.parent) == [other] and live.exists()  # the folder-wide sweep


def test_json_is_strict(old_file):
    """Issue 18: NaN and inf are written as null, so strict parsers read every output."""
    files.write_json(old_file, {"a": float("inf"), "b": [float("nan"), 1.5], "c": {"d": -float("inf")}})

    def reject(token):
        raise ValueError(token)

    assert json.loads(old_file.read_text(), parse_constant=reject) == {"a": None, "b": [None, 1.5], "c": {"d": None}}


# Every command writes its outputs by rename ---------------------------------------------------


@pytest.fixture
def renames(monkeypatch) -> set:
    """Trace os.replace: the set of destinations renamed into place."""
    done = set()
    real = os.replace

    def replace(src, dst, **kw):
        done.add(pathlib.Path(dst).resolve())
        return real(src, dst, **kw)

    monkeypatch.setattr(os, "replace", replace)
    return done


def not_renamed(folder: pathlib.Path, renamed: set, skip=("tb",)) -> list[str]:
    out = []
    for p in folder.rglob("*"):
        rel = p.relative_to(folder)
        if p.is_file() and rel.parts[0] not in skip and p.resolve() not in renamed:
            out.append(str(rel))
    return sorted(out)


@pytest.mark.slow
def test_pour_paper_writes_every_output_by_rename(tmp_path, renames, pour):
    out = tmp_path / "o"
    assert pour("paper", "--out", out, "--t-end", "0.2").returncode == 0
    assert len(list(out.glob("*.png"))) >= 10 and (out / "paper.json").exists()
    assert not_renamed(tmp_path, renames) == []


def test_pour_tune_writes_every_output_by_rename(tmp_path, renames, pour):
    r = pour(
        "tune",
        "--method",
        "metaheuristic",
        "--budget",
        "20",
        "--json",
        tmp_path / "t.json",
        "--gains-out",
        tmp_path / "t.gains",
        "--no-progress",
    )
    assert r.returncode == 0
    assert not_renamed(tmp_path, renames) == []


def test_pour_compare_writes_every_output_by_rename(tmp_path, renames, pour):
    out = tmp_path / "o"
    assert pour("compare", "--controllers", "paper_pid", "--scenarios", "paper", "--out", out).returncode == 0
    assert {"compare.md", "compare.csv", "compare.json"} <= {p.name for p in out.iterdir()}
    assert not_renamed(tmp_path, renames) == []


def test_pour_bench_writes_its_json_by_rename(tmp_path, renames, monkeypatch, pour):
    import benchmarks.bench as bench

    monkeypatch.setattr(bench, "run", lambda quick=False: {"quick": quick})  # the figures are not the point
    monkeypatch.setattr(bench, "report", lambda res: "")
    assert pour("bench", "--quick", "--json", tmp_path / "b.json").returncode == 0
    assert not_renamed(tmp_path, renames) == []


TRAIN_ARGS = ("--timesteps", "128", "--checkpoint-freq", "64", "--eval-freq", "64", "--no-progress")
"""A tiny finished run: checkpoints every 64 steps, one evaluation, 128 steps."""


@pytest.fixture(scope="module")
def train_run(tmp_path_factory, tiny_ppo) -> pathlib.Path:
    """A tiny finished run (TRAIN_ARGS), trained in-process before the test traces os.replace."""
    pytest.importorskip("stable_baselines3")
    from pour_env.cli import main

    d = tmp_path_factory.mktemp("train")
    cfg = tiny_ppo.write(d / "tiny.yml")
    assert main(["train", "--config", str(cfg), "--out", str(d / "runs"), *TRAIN_ARGS]) == 0
    return next((d / "runs").iterdir())


def test_pour_evaluate_writes_its_json_by_rename(tmp_path, renames, train_run, pour):
    assert pour("evaluate", "--model", train_run, "--episodes", "2", "--json", tmp_path / "e.json").returncode == 0
    assert not_renamed(tmp_path, renames) == []


def test_pour_train_writes_every_output_by_rename(tmp_path, renames, pour, tiny_ppo):
    """SB3's CheckpointCallback and EvalCallback write in place; pour train's own callbacks write by rename
    (checkpoints, evaluations.npz, best/best_model.zip). The lock file is no output."""
    from agents.train import LOCK

    cfg = tiny_ppo.write(tmp_path / "tiny.yml")
    assert pour("train", "--config", cfg, "--out", tmp_path / "runs", *TRAIN_ARGS).returncode == 0
    run = next((tmp_path / "runs").iterdir())
    names = {p.name for p in run.iterdir()}
    assert {"model.zip", "vecnormalize.npz", "train.yml", "config.yml", "args.yml", "evaluations.npz"} <= names
    assert (run / "best" / "best_model.zip").exists()
    assert not_renamed(run, renames, skip=("tb", LOCK)) == []


def test_crash_while_writing_a_checkpoint_leaves_a_loadable_latest_checkpoint(tmp_path, monkeypatch, pour, tiny_ppo):
    from stable_baselines3.common.base_class import BaseAlgorithm

    from agents import train as train_mod

    real = BaseAlgorithm.save
    calls = []

    def save(self, path, *a, **kw):
        calls.append(str(path))
        real(self, path, *a, **kw)
        if len(calls) == 2:  # the second save of the run: cut the file short, then die
            with open(path, "r+b") as f:
                f.truncate(100)
            raise Crash("power cut while writing a checkpoint")

    monkeypatch.setattr(BaseAlgorithm, "save", save)
    cfg = tiny_ppo.write(tmp_path / "tiny.yml")
    with pytest.raises(Crash):
        pour(
            "train",
            "--config",
            cfg,
            "--timesteps",
            "256",
            "--out",
            tmp_path / "runs",
            "--checkpoint-freq",
            "64",
            "--eval-freq",
            "100000",
            "--no-progress",
        )
    run = next((tmp_path / "runs").iterdir())
    assert temp_files(run) == []
    latest = train_mod._latest_checkpoint(run, "ppo")
    assert zipfile.is_zipfile(latest), f"the latest checkpoint {latest.name} is corrupt"


# Ctrl-C, hard kill and --resume: real processes (slow: each starts Python, torch and a training) ----


def _start_training(start_pour, tiny_ppo, tmp_path, *extra, sigint=True) -> subprocess.Popen:
    cfg = tiny_ppo.write(tmp_path / "tiny.yml")
    return start_pour(
        "train",
        "--config",
        cfg,
        "--timesteps",
        "10000000",
        "--out",
        tmp_path / "runs",
        "--eval-freq",
        "10000000",
        "--no-progress",
        *extra,
        cwd=tmp_path,
        sigint=sigint,
    )


def _wait_for_checkpoint(tmp_path, proc, timeout=60.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout and proc.poll() is None:
        if list(tmp_path.glob("runs/*/checkpoints/ppo_*_steps.zip")):
            time.sleep(0.5)
            return
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()[1][-3000:]


def _resume(run_pour, run: pathlib.Path, timesteps: int, tmp_path, *extra) -> subprocess.CompletedProcess:
    return run_pour(
        "train",
        "--resume",
        run,
        "--timesteps",
        timesteps,
        "--no-progress",
        "--eval-freq",
        "10000000",
        *extra,
        cwd=tmp_path,
    )


def _steps(ckpt: pathlib.Path) -> int:
    return int(ckpt.stem.split("_")[1])


@pytest.mark.slow
def test_sigint_saves_a_checkpoint_that_resume_continues(tmp_path, start_pour, run_pour, tiny_ppo):
    proc = _start_training(start_pour, tiny_ppo, tmp_path, "--checkpoint-freq", "256")
    try:
        _wait_for_checkpoint(tmp_path, proc)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err[-3000:]
    assert "Traceback" not in err, err[-3000:]
    run = next((tmp_path / "runs").iterdir())
    assert f"--resume {run.relative_to(tmp_path)}" in out or f"--resume {run}" in out, out
    n = int(out.split("interrupted at ")[1].split()[0])
    ckpt = run / "checkpoints" / f"ppo_{n}_steps.zip"
    assert ckpt.exists() and zipfile.is_zipfile(ckpt)
    assert (run / "checkpoints" / f"ppo_vecnormalize_{n}_steps.npz").exists()
    assert temp_files(run) == []

    r = _resume(run_pour, run, n + 128, tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert yaml.safe_load((run / "train.yml").read_text())["timesteps"] >= n + 128
    assert max(_steps(p) for p in (run / "checkpoints").glob("ppo_*_steps.zip")) >= n + 128
    assert zipfile.is_zipfile(run / "model.zip")


@pytest.mark.slow
def test_hard_kill_leaves_checkpoints_that_resume_continues(tmp_path, start_pour, run_pour, tiny_ppo):
    proc = _start_training(start_pour, tiny_ppo, tmp_path, "--checkpoint-freq", "256", sigint=False)
    try:
        _wait_for_checkpoint(tmp_path, proc)
        time.sleep(1.0)
        proc.kill()  # SIGKILL: no handler runs, nothing is saved on the way out
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    run = next((tmp_path / "runs").iterdir())
    ckpts = sorted((run / "checkpoints").glob("ppo_*_steps.zip"), key=_steps)
    assert ckpts
    n = _steps(ckpts[-1])
    r = _resume(run_pour, run, n + 128, tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]


@pytest.mark.slow
def test_resume_alone_continues_a_pid_gains_run(tmp_path, run_pour, tiny_ppo):
    """Both runs in fresh processes: the resumed one knows only the run folder."""
    cfg = tiny_ppo.write(tmp_path / "tiny.yml")
    r = run_pour(
        "train",
        "--mode",
        "pid_gains",
        "--config",
        cfg,
        "--timesteps",
        "16",
        "--out",
        tmp_path / "runs",
        "--eval-freq",
        "10000000",
        "--no-progress",
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    run = next((tmp_path / "runs").iterdir())
    r = _resume(run_pour, run, 32, tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert yaml.safe_load((run / "train.yml").read_text())["timesteps"] >= 32


# Issue 18: resume keeps the history, a kill mid-write keeps the best model, signals save, one writer -------------


def _tiny_run(pour, tiny_ppo, tmp_path, *extra) -> pathlib.Path:
    cfg = tiny_ppo.write(tmp_path / "tiny.yml")
    args = ("--timesteps", "128", "--checkpoint-freq", "64", "--eval-freq", "64", "--eval-episodes", "2")
    r = pour("train", "--config", cfg, "--out", tmp_path / "runs", *args, "--no-progress", *extra)
    assert r.returncode == 0, r.stderr[-3000:]
    return next((tmp_path / "runs").iterdir())


def _history(run: pathlib.Path) -> dict:
    import numpy as np

    with np.load(run / "evaluations.npz", allow_pickle=False) as h:
        return {k: h[k].copy() for k in h.files}


def test_resume_appends_to_the_evaluation_history_and_keeps_the_best(tmp_path, pour, tiny_ppo):
    """It rewrote evaluations.npz with only the resumed segment's evaluations, and the best model restarted."""
    import numpy as np

    run = _tiny_run(pour, tiny_ppo, tmp_path)
    before, best = _history(run), (run / "best" / "best_model.zip").read_bytes()
    assert before["timesteps"].tolist() == [64, 128]
    r = pour(
        "train", "--resume", run, "--timesteps", "256", "--eval-freq", "64", "--eval-episodes", "2", "--no-progress"
    )
    assert r.returncode == 0, r.stderr[-3000:]
    after = _history(run)
    assert after["timesteps"].tolist() == [64, 128, 192, 256]
    np.testing.assert_array_equal(after["results"][:2], before["results"])
    means = after["results"].mean(axis=1)
    improved = means[2:].max() > means[:2].max()
    assert ((run / "best" / "best_model.zip").read_bytes() == best) == (not improved)


def test_a_crash_while_writing_the_best_model_keeps_the_previous_best(tmp_path, pour, tiny_ppo, monkeypatch):
    """SB3's EvalCallback wrote best_model.zip and evaluations.npz in place: a kill mid-write left a 23 kB
    'not a zip file' and the next --resume died with BadZipFile. Here the write dies half-way; the previous
    best model and history stay loadable, and --resume continues."""
    import numpy as np
    from stable_baselines3.common.base_class import BaseAlgorithm

    from agents.runs import load_model

    run = _tiny_run(pour, tiny_ppo, tmp_path)
    h = _history(run)
    h["results"][:] = -1e9  # so that the resumed segment's first evaluation is a new best, and is written
    with open(run / "evaluations.npz", "wb") as f:
        np.savez(f, **h)
    best, history = (run / "best" / "best_model.zip").read_bytes(), (run / "evaluations.npz").read_bytes()
    real = BaseAlgorithm.save

    def save(self, path, *a, **kw):
        real(self, path, *a, **kw)
        if "best_model" in str(path):
            target = str(path) if str(path).endswith(".zip") else f"{path}.zip"
            with open(target, "r+b") as f:
                f.truncate(23_000 if os.path.getsize(target) > 23_000 else 100)
            raise Crash("killed while writing the best model")

    monkeypatch.setattr(BaseAlgorithm, "save", save)
    with pytest.raises(Crash):
        pour(
            "train", "--resume", run, "--timesteps", "256", "--eval-freq", "64", "--eval-episodes", "2", "--no-progress"
        )
    monkeypatch.setattr(BaseAlgorithm, "save", real)
    assert (run / "best" / "best_model.zip").read_bytes() == best and (run / "evaluations.npz").read_bytes() == history
    model = load_model(run / "best" / "best_model.zip", *_spaces(run))
    assert model.num_timesteps > 0
    assert temp_files(run) == [] and not list(run.glob(".evaluations.*"))
    r = pour(
        "train", "--resume", run, "--timesteps", "256", "--eval-freq", "64", "--eval-episodes", "2", "--no-progress"
    )
    assert r.returncode == 0, r.stderr[-3000:]


def _spaces(run: pathlib.Path):
    from agents.runs import env_config, read_yaml

    cfg = env_config(read_yaml(run / "config.yml")["env_kwargs"], "w3", run)
    return cfg.observation_space, cfg.action_space


def test_a_run_folder_has_one_writer(tmp_path, pour, tiny_ppo):
    """Two concurrent --resume of one run both 'succeeded' and mixed their files: the second is refused."""
    from filelock import FileLock

    from agents.train import LOCK

    run = _tiny_run(pour, tiny_ppo, tmp_path)
    with FileLock(str(run / LOCK)):  # another process would hold it the same way (flock)
        r = pour("train", "--resume", run, "--timesteps", "256", "--no-progress")
    assert r.returncode == 2 and "another pour train" in r.stderr, r.stderr[-3000:]
    assert _history(run)["timesteps"].tolist() == [64, 128]


def test_a_run_that_fails_before_its_first_step_leaves_no_folder(tmp_path, tiny_ppo, monkeypatch):
    from stable_baselines3 import PPO

    from pour_env.cli import main

    def learn(self, *a, **kw):
        raise Crash("died while setting up")

    monkeypatch.setattr(PPO, "learn", learn)
    cfg = tiny_ppo.write(tmp_path / "tiny.yml")
    with pytest.raises(Crash):
        main(["train", "--config", str(cfg), "--out", str(tmp_path / "runs"), "--no-progress"])
    assert list((tmp_path / "runs").iterdir()) == []


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_saves_a_checkpoint_even_in_a_background_job(tmp_path, child_env, run_pour, tiny_ppo, signum):
    """SIGTERM saved nothing since the last periodic checkpoint; SIGINT was ignored in a background job (which
    inherits SIG_IGN, as the child here does). Both save a checkpoint, record the segment's wall time and exit
    128 + signum; --resume continues and adds its own wall time."""
    import sys

    from conftest import ENTRY

    cfg = tiny_ppo.write(tmp_path / "tiny.yml")
    cmd = [sys.executable, "-c", ENTRY, "train", "--config", str(cfg), "--timesteps", "10000000", "--out", "runs",
           "--eval-freq", "10000000", "--checkpoint-freq", "100000000", "--no-progress"]  # fmt: skip
    proc = subprocess.Popen(
        cmd,
        cwd=tmp_path,
        env=child_env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),  # as a shell's background job
    )
    try:
        t0 = time.monotonic()
        while not list(tmp_path.glob("runs/*/tb/*")) and time.monotonic() - t0 < 120 and proc.poll() is None:
            time.sleep(0.2)  # training has started (the periodic checkpoint is far away)
        time.sleep(2.0)
        proc.send_signal(signum)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 128 + signum, err[-3000:]
    assert "Traceback" not in err, err[-3000:]
    n = int(out.split("interrupted at ")[1].split()[0])
    run = next((tmp_path / "runs").iterdir())
    assert zipfile.is_zipfile(run / "checkpoints" / f"ppo_{n}_steps.zip")
    assert (run / "checkpoints" / f"ppo_vecnormalize_{n}_steps.npz").exists()
    first = yaml.safe_load((run / "train.yml").read_text())
    assert first["timesteps"] == n and first["wall_time_s"] > 1.0
    r = _resume(run_pour, run, n + 64, tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert yaml.safe_load((run / "train.yml").read_text())["wall_time_s"] > first["wall_time_s"]

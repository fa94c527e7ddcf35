"""Untrusted run folders (issue 18, items 1-2): loading one runs none of its code, and never scores silently wrong.

Each payload, when unpickled, creates a marker file; every test asserts the marker never appears. The
loaders are reached as a user reaches them: ``pour evaluate`` and ``pour train --resume`` in-process.
"""

import base64
import io
import json
import pathlib
import pickle
import shutil
import zipfile

import numpy as np
import pytest
import yaml

pytest.importorskip("stable_baselines3")


class Payload:
    """Unpickling this creates the file ``marker`` (what arbitrary code in a pickle could do)."""

    def __init__(self, marker: pathlib.Path):
        self.marker = marker

    def __reduce__(self):
        return (pathlib.Path.touch, (pathlib.Path(self.marker),))


def one_error_line(r, command: str, *needles: str) -> str:
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-3000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"pour {command}: error: "), r.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


@pytest.fixture
def run(run_dir, tmp_path) -> pathlib.Path:
    d = tmp_path / "run"
    shutil.copytree(run_dir, d)
    return d


def rewrite_zip(path: pathlib.Path, change) -> None:
    """Rewrite the zip ``path`` with ``change(name, bytes) -> bytes`` applied to each entry (and ``change(None,
    None)``'s {name: bytes} added)."""
    with zipfile.ZipFile(path) as z:
        entries = {n: z.read(n) for n in z.namelist()}
    entries = {n: change(n, b) for n, b in entries.items()} | (change(None, None) or {})
    with zipfile.ZipFile(path, "w") as z:
        for n, b in entries.items():
            z.writestr(n, b)


def serialized(obj) -> dict:
    return {":type:": "<class 'object'>", ":serialized:": base64.b64encode(pickle.dumps(obj)).decode()}


def test_a_payload_in_a_replaced_model_entry_never_runs(pour, run, tmp_path):
    """The spaces, the policy class and the schedules are built by the loader: their pickles are not read."""
    marker = tmp_path / "pwned"

    def change(name, data):
        if name == "data":
            d = json.loads(data)
            for key in ("observation_space", "policy_class", "lr_schedule", "_last_obs"):
                d[key] = serialized(Payload(marker))
            return json.dumps(d).encode()
        return None if name is None else data

    rewrite_zip(run / "model.zip", change)
    r = pour("evaluate", "--model", run, "--episodes", "1", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert not marker.exists()


@pytest.mark.parametrize("where", ["data", "policy.pth"])
def test_a_payload_elsewhere_in_the_model_is_refused_unread(pour, run, tmp_path, where):
    """A pickle under a key the loader does not know is refused (it needs --trust-pickle); a pickle in a
    torch file is refused by torch's weights_only loader. Through evaluate and --resume alike."""
    import torch

    marker = tmp_path / "pwned"

    def change(name, data):
        if name == where == "data":
            return json.dumps({**json.loads(data), "evil": serialized(Payload(marker))}).encode()
        if name == where:
            buf = io.BytesIO()
            torch.save({"weights": Payload(marker)}, buf)
            return buf.getvalue()
        return None if name is None else data

    for path in (run / "model.zip", run / "checkpoints" / "ppo_64_steps.zip"):
        rewrite_zip(path, change)
    line = one_error_line(pour("evaluate", "--model", run, "--episodes", "1", cwd=tmp_path), "evaluate", "model.zip")
    assert ("--trust-pickle" in line) if where == "data" else ("cannot load" in line)
    r = pour("train", "--resume", run, "--timesteps", "96", "--no-progress", cwd=tmp_path)
    one_error_line(r, "train", "ppo_64_steps.zip")
    assert not marker.exists()


def test_a_pickled_vecnormalize_is_refused_unless_trusted(pour, run, tmp_path):
    """The old format's statistics are a pickle: refused with the way out; --trust-pickle reads a genuine one."""
    from stable_baselines3.common.vec_env import VecNormalize

    marker = tmp_path / "pwned"
    (run / "vecnormalize.npz").unlink()
    (run / "vecnormalize.pkl").write_bytes(pickle.dumps(Payload(marker)))
    line = one_error_line(
        pour("evaluate", "--model", run, "--episodes", "1", cwd=tmp_path), "evaluate", "vecnormalize.pkl"
    )
    assert "pour convert-run" in line and "--trust-pickle" in line and "code" in line
    assert not marker.exists()

    from agents.train import make_envs

    hp = yaml.safe_load((run / "config.yml").read_text())
    venv = make_envs("w3", 2, 0, hp["env_kwargs"], normalize=True)
    assert isinstance(venv, VecNormalize)
    venv.save(str(run / "vecnormalize.pkl"))  # a genuine old-format file
    assert pour("evaluate", "--model", run, "--episodes", "1", "--trust-pickle", cwd=tmp_path).returncode == 0


@pytest.mark.parametrize("content", [{"obs_rms": 1}, "another agent's"], ids=["a pickled dict", "another agent"])
def test_a_trusted_pickle_that_is_not_this_runs_statistics_is_one_line(pour, run, tmp_path, content):
    from agents.train import make_envs

    (run / "vecnormalize.npz").unlink()
    if isinstance(content, dict):
        (run / "vecnormalize.pkl").write_bytes(pickle.dumps(content))
    else:  # a pid_gains agent's statistics (5 observations, not 10)
        make_envs("pid_gains", 2, 0, {"episode_time": 3.0}, normalize=True).save(str(run / "vecnormalize.pkl"))
    r = pour("evaluate", "--model", run, "--episodes", "1", "--trust-pickle", cwd=tmp_path)
    one_error_line(r, "evaluate", "vecnormalize.pkl")


def test_convert_run_rewrites_a_trusted_old_folder_in_the_safe_format(pour, run, tmp_path):
    """``pour convert-run RUN``: every statistics pickle becomes an npz (the pickle removed); the folder then
    evaluates, and resumes, without --trust-pickle, with the same actions."""
    from agents.runs import NormalizedPolicy
    from agents.train import make_envs

    hp = yaml.safe_load((run / "config.yml").read_text())
    venv = make_envs("w3", 2, 0, hp["env_kwargs"], normalize=True)
    venv.reset()
    for _ in range(20):
        venv.step(np.full((2, 1), -0.3, np.float32))  # statistics that are not the initial ones
    for p in (run / "vecnormalize.npz", run / "checkpoints" / "ppo_vecnormalize_64_steps.npz"):
        p.unlink()
        venv.save(str(p.with_suffix(".pkl")))
    obs = np.random.default_rng(0).normal(size=(4, 10)).astype(np.float32)
    before = NormalizedPolicy(run, trust_pickle=True).predict(obs)[0]
    r = pour("convert-run", run, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert not list(run.rglob("*.pkl")) and (run / "vecnormalize.npz").exists()
    np.testing.assert_array_equal(NormalizedPolicy(run).predict(obs)[0], before)
    r = pour("train", "--resume", run, "--timesteps", "96", "--no-progress", "--eval-freq", "1000", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]


def test_the_shipped_agents_load_as_trusted_package_data():
    """agents/pretrained/* are the package's own folders (still in the old format until they are retrained):
    they load without --trust-pickle; a copy of one elsewhere does not."""
    from importlib.resources import files

    from agents.runs import NormalizedPolicy, shipped

    root = pathlib.Path(str(files("agents") / "pretrained"))
    for name in ("ppo_w3", "ppo_w3_measured", "ppo_pid_gains"):
        assert shipped(root / name)
        NormalizedPolicy(root / name)
    assert not shipped(root.parent)


def test_shipped_copy_elsewhere_is_not_trusted(tmp_path):
    from importlib.resources import files

    from agents.runs import NormalizedPolicy
    from pour_env.cli import UserError

    src = pathlib.Path(str(files("agents") / "pretrained" / "ppo_w3"))
    dst = tmp_path / "ppo_w3"
    shutil.copytree(src, dst)  # a shipped run turned back into the old format, outside the package
    (dst / "vecnormalize.npz").unlink()
    (dst / "vecnormalize.pkl").write_bytes(pickle.dumps({"obs_rms": None}))
    with pytest.raises(UserError, match="pickle"):
        NormalizedPolicy(dst)


def test_normalize_true_without_statistics_is_refused(pour, run, tmp_path):
    """Issue 18: such a folder evaluated with an unnormalised policy (success 1.0 -> 0.0, exit 0, no word)."""
    (run / "vecnormalize.npz").unlink()
    one_error_line(
        pour("evaluate", "--model", run, "--episodes", "1", cwd=tmp_path), "evaluate", "normalize", "vecnormalize.npz"
    )


def test_a_model_with_nan_weights_is_one_line(pour, run, tmp_path):
    import torch

    def change(name, data):
        if name == "policy.pth":
            state = torch.load(io.BytesIO(data), weights_only=True)
            state[next(iter(state))][...] = float("nan")
            buf = io.BytesIO()
            torch.save(state, buf)
            return buf.getvalue()
        return None if name is None else data

    rewrite_zip(run / "model.zip", change)
    one_error_line(pour("evaluate", "--model", run, "--episodes", "1", cwd=tmp_path), "evaluate", "not all finite")

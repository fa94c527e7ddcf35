"""The package as a wheel installs it (issue 12): shipped data inside, one version, a CLI without the extras.

The wheel is built from a copy of the sources (so no build/ lands in the checkout), unpacked (a
pure-Python wheel's install is its unzip) and imported from there in a fresh process run outside the
source tree: every shipped file the code reads through ``importlib.resources`` has to come from the
wheel, or the process fails.
"""

import importlib.util
import os
import pathlib
import shutil
import subprocess
import sys
import zipfile

import pytest

import pour_env
from pour_env import cli

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("pour_env", "baselines", "agents", "benchmarks")
"""The top-level packages (pyproject's [tool.setuptools.packages.find])."""
DATA_DIRS = ("baselines/tuned", "agents/hyperparams", "agents/pretrained", "benchmarks/sweeps")
"""Folders of shipped data: every file in them belongs in the wheel."""
IGNORE = shutil.ignore_patterns("__pycache__", "*.pyc", "build", "dist", "*.egg-info")
OPTIONAL = (
    "torch",
    "stable_baselines3",
    "sb3_contrib",
    "tensorboard",
    "tqdm",
    "cma",
    "pygame",
    "PIL",
    "rl_zoo3",
    "sympy",
    "casadi",
    "control",
    "ray",
)
"""Modules that only the extras install."""


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return {**env, "SDL_VIDEODRIVER": "dummy", "MPLBACKEND": "Agg", **extra}


def _setuptools_builds() -> bool:
    """Whether the installed setuptools can build the wheel here (>= 77, pyproject's build requirement)."""
    if importlib.util.find_spec("setuptools") is None:
        return False
    import setuptools

    return int(setuptools.__version__.split(".")[0]) >= 77


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> zipfile.ZipFile:
    """The wheel built by pip from a copy of the sources."""
    src = tmp_path_factory.mktemp("src")
    for f in ROOT.iterdir():
        if f.is_file():
            shutil.copy2(f, src)
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, src / pkg, ignore=IGNORE)
    dist = tmp_path_factory.mktemp("dist")
    # with an older setuptools (or none) here, pip fetches pyproject's build requirement into a build env
    isolation = ["--no-build-isolation"] if _setuptools_builds() else []
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", *isolation, "-q", "-w", str(dist), str(src)]
    r = subprocess.run(cmd, cwd=src, env=_env(), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, f"pip wheel failed:\n{r.stdout[-2000:]}\n{r.stderr[-3000:]}"
    (path,) = dist.glob("pour_env-*.whl")
    with zipfile.ZipFile(path) as z:
        yield z


def test_pour_version_prints_the_package_version(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out == f"pour {pour_env.__version__}\n"


@pytest.mark.slow
def test_wheel_metadata_carries_the_one_version_and_the_license(wheel):
    names = wheel.namelist()
    dist_info = f"pour_env-{pour_env.__version__}.dist-info"
    meta = wheel.read(f"{dist_info}/METADATA").decode()
    assert f"\nVersion: {pour_env.__version__}\n" in meta
    assert "\nLicense-Expression: MIT\n" in meta
    assert f"{dist_info}/licenses/LICENSE" in names
    assert "MIT License" in wheel.read(f"{dist_info}/licenses/LICENSE").decode()
    assert "pour = pour_env.cli:main" in wheel.read(f"{dist_info}/entry_points.txt").decode()


@pytest.mark.slow
def test_wheel_ships_every_data_file(wheel):
    names = set(wheel.namelist())
    shipped = sorted(
        f.relative_to(ROOT).as_posix()
        for d in DATA_DIRS
        for f in (ROOT / d).rglob("*")
        if f.is_file() and "__pycache__" not in f.parts
    )
    assert shipped, "no shipped data found in the source tree"
    assert [f for f in shipped if f not in names] == []


READS_SHIPPED_DATA = """
import pathlib, sys
site = pathlib.Path(sys.argv[1])
import agents.train, baselines, benchmarks.compare as compare, pour_env
for mod in (pour_env, baselines, agents.train, compare):
    assert site in pathlib.Path(mod.__file__).parents, f"{mod.__name__} imported from {mod.__file__}, not the wheel"
for d in (compare.TUNED, compare.PRETRAINED, agents.train.HYPERPARAMS):
    assert site in pathlib.Path(str(d)).parents, f"{d} is not in the wheel"
agents.train.config_entry(agents.train.HYPERPARAMS, "w3")
names = [n for n in compare.REGISTRY if sys.argv[2] == "1" or not n.startswith("ppo_")]
controllers = compare.resolve(names)  # reads every tuned JSON and loads every pretrained run
print(" ".join(c.name for c in controllers))
"""


@pytest.mark.slow
def test_installed_wheel_reads_its_shipped_data_outside_the_source_tree(wheel, tmp_path):
    """Every controller of ``pour compare`` (tuned gains, pretrained PPO runs) and the default hyperparameters
    load from the unpacked wheel, in a process whose cwd and sys.path hold no source tree."""
    site = tmp_path / "site"
    wheel.extractall(site)
    work = tmp_path / "work"
    work.mkdir()
    have_sb3 = importlib.util.find_spec("stable_baselines3") is not None
    r = subprocess.run(
        [sys.executable, "-c", READS_SHIPPED_DATA, str(site), str(int(have_sb3))],
        cwd=work,
        env=_env(PYTHONPATH=str(site)),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    from benchmarks.compare import REGISTRY

    expected = [n for n in REGISTRY if have_sb3 or not n.startswith("ppo_")]
    assert r.stdout.split() == expected


BLOCK_EXTRAS = """
import sys
blocked = set(sys.argv[1].split(","))
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in blocked:
            raise ModuleNotFoundError(f"{name} (blocked: an extra, not the core install)", name=name)
sys.meta_path.insert(0, Block())
from pour_env.cli import main
sys.exit(main(sys.argv[2:]))
"""


@pytest.mark.parametrize(
    "args",
    [
        ["--version"],
        pytest.param(["--help"], marks=pytest.mark.slow),
        pytest.param(["compare", "--help"], marks=pytest.mark.slow),
    ],
)
def test_pour_runs_without_the_extras(args, tmp_path):
    """``pour`` imports every subcommand to build its parser: none may need an extra at import time."""
    r = subprocess.run(
        [sys.executable, "-c", BLOCK_EXTRAS, ",".join(OPTIONAL), *args],
        cwd=tmp_path,
        env={**_env(), "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.strip()

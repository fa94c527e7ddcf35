"""Animations of recorded episodes: pour_env.render.write_gif, the state rows run_episodes records for it, and
the command lines that write one (pour paper --gif, pour compare --gif)."""

import numpy as np
import pytest

pytest.importorskip("pygame")
Image = pytest.importorskip("PIL.Image")

from pour_env import CYCLE_EPISODE_TIME, evaluation, sim  # noqa: E402
from pour_env.config import PourConfig  # noqa: E402
from pour_env.params import PAPER, PourParams  # noqa: E402
from pour_env.render import write_gif  # noqa: E402
from pour_env.scenarios import PAPER_TARGET_MASS  # noqa: E402


def frames(path) -> int:
    with Image.open(path) as g:
        assert g.format == "GIF" and g.size == (200, 150)
        return g.n_frames


@pytest.fixture(scope="module")
def cycle_episode():
    """The classical controller's nominal whole pour, recorded (its 20 s episode)."""
    pytest.importorskip("casadi")
    pytest.importorskip("control")
    from baselines.cycle import CyclePID

    return evaluation.run_episodes(CyclePID(), [1000], PourConfig(task="cycle", episode_time=20.0), record=True)


def test_the_recorded_state_rows_are_the_recorded_series(cycle_episode):
    b = cycle_episode
    X = b.traj["state"]
    assert X.shape == (len(b.t), 1, sim.N_STATE)
    np.testing.assert_array_equal(X[:, :, sim.QT], b.traj["q_t"])
    np.testing.assert_array_equal(X[:, :, sim.QL], b.traj["q_l"])
    np.testing.assert_allclose(PAPER.m_p0 * (1 - X[:, 0, sim.HS] / PAPER.h_s0), b.traj["poured_mass"][:, 0])
    assert PourParams(*b.traj["plant"][0]) == PAPER
    # the whole cycle: upright at rest, tilted and pouring, back upright
    eta = X[:, 0, sim.QL] - X[:, 0, sim.QT]
    assert X[0, 0, sim.QT] == 0.0 and eta[0] == 0.0
    assert np.diff(X[:, 0, sim.HS]).min() < 0 and eta.max() > 0.5
    assert abs(X[-1, 0, sim.QT]) < 0.01


def test_no_state_rows_without_record():
    b = evaluation.run_episodes(_Hold(), [0], {"episode_time": 0.1})
    assert b.traj == {}


class _Hold:
    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.zeros((len(obs), 1)), None


def test_write_gif_draws_the_recorded_cycle_one_frame_per_period(cycle_episode, tmp_path):
    b = cycle_episode
    plant, X, target = PourParams(*b.traj["plant"][0]), b.traj["state"][:, 0], b.traj["target_mass"][0]
    assert b.t[-1] == pytest.approx(20.0)
    path = write_gif(plant, b.t, X, target, tmp_path / "cycle.gif", fps=5, size=(200, 150))
    assert path == tmp_path / "cycle.gif" and frames(path) == 101  # 0, 0.2, ..., 20 s
    short = write_gif(plant, b.t, X, target, tmp_path / "short.gif", seconds=2.0, fps=5, size=(200, 150))
    assert frames(short) == 11
    # an episode that ended early (NaN rows, as run_episodes records it) is drawn up to its end
    ended = X.copy()
    ended[501:] = np.nan
    assert frames(write_gif(plant, b.t, ended, target, tmp_path / "ended.gif", fps=5, size=(200, 150))) == 26
    assert not list(tmp_path.glob(".*.tmp"))  # written atomically, nothing left beside


def test_write_gif_refuses_rows_it_cannot_draw(tmp_path):
    t = np.arange(3) * 0.01
    X = np.tile(sim.initial_state(PAPER), (3, 1))
    with pytest.raises(ValueError, match="one state row"):
        write_gif(PAPER, t, X[:2], 0.3, tmp_path / "a.gif")
    with pytest.raises(ValueError, match="not finite"):
        write_gif(PAPER, t, np.full_like(X, np.nan), 0.3, tmp_path / "a.gif")
    with pytest.raises(ValueError, match="fps"):
        write_gif(PAPER, t, X, 0.3, tmp_path / "a.gif", fps=0)
    assert not (tmp_path / "a.gif").exists()
    assert frames(write_gif(PAPER, t, X, 0.3, tmp_path / "b.gif", fps=100, size=(200, 150))) == 3


@pytest.mark.slow
def test_pour_compare_gif_writes_the_first_controllers_cycle(pour, tmp_path, monkeypatch):
    pytest.importorskip("casadi")
    pytest.importorskip("control")
    from pour_env import render

    drawn = []
    real = render.write_gif
    monkeypatch.setattr(render, "write_gif", lambda *a, **k: drawn.append(a) or real(*a, **k))
    gif = tmp_path / "docs" / "cycle_pid.gif"
    r = pour(
        "compare", "--task", "cycle", "--controllers", "cycle_pid", "paper_pid", "--scenarios", "cycle",
        "--out", tmp_path / "out", "--gif", gif,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert str(gif) in r.stdout and (tmp_path / "out" / "compare.md").is_file()
    with Image.open(gif) as g:
        assert g.size == (400, 300) and g.n_frames == round(15 * CYCLE_EPISODE_TIME) + 1  # the whole episode
    # the first controller's episode: cycle_pid's, back upright at the end (paper_pid stays tilted)
    ((plant, t, X, target, _),) = drawn
    assert plant == PAPER and target == pytest.approx(PAPER_TARGET_MASS) and t[-1] == pytest.approx(CYCLE_EPISODE_TIME)
    assert X.shape == (len(t), sim.N_STATE) and X[:, sim.QT].min() < -0.5 and abs(X[-1, sim.QT]) < 0.01


@pytest.mark.parametrize(
    "args",
    [
        ("compare", "--task", "cycle", "--controllers", "cycle_pid", "--scenarios", "cycle_default"),
        ("compare", "--controllers", "paper_pid", "--scenarios", "default", "targets"),
    ],
)
def test_pour_compare_gif_without_a_recorded_family_is_one_line(pour, tmp_path, args):
    r = pour(*args, "--out", tmp_path / "out", "--gif", tmp_path / "x.gif")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "--gif" in lines[0] and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "x.gif").exists() and not (tmp_path / "out").exists()  # refused before running


@pytest.mark.slow
def test_pour_paper_gif_is_the_first_6_s(pour, tmp_path):
    r = pour("paper", "--t-end", "8", "--out", tmp_path / "out", "--gif", tmp_path / "paper.gif")
    assert r.returncode == 0, r.stderr
    with Image.open(tmp_path / "paper.gif") as g:
        assert g.size == (400, 300) and g.n_frames == 91  # 0, 1/15, ..., 6 s

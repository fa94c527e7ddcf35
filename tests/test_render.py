"""Headless tests of the pygame renderer (SDL's dummy video driver, set by conftest.py)."""

import itertools

import numpy as np
import pytest

pytest.importorskip("pygame")

from pour_env.params import PourParams
from pour_env.render import LIQUID, LIQUID_SURFACE, PourRenderer, liquid_polygon
from pour_env.sim import HS, QL, QT, initial_state

P = PourParams()
W, H = 600, 450


@pytest.fixture
def renderer():
    r = PourRenderer(P, "rgb_array", fps=50)
    yield r
    r.close()


def liquid_pixels(frame):
    return int(np.all(frame == np.array(LIQUID, dtype=np.uint8), axis=-1).sum())


def still(qt=0.0, ql=0.0, h_s=None):
    x = initial_state(P)
    x[QT], x[QL] = qt, ql
    x[HS] = P.h_s0 if h_s is None else h_s
    return x


def test_rgb_array_frame(renderer):
    f = renderer.draw(initial_state(P), 0.8, 0.1, True, 0.25)
    assert isinstance(f, np.ndarray)
    assert f.dtype == np.uint8 and f.shape == (H, W, 3)
    assert f.flags["C_CONTIGUOUS"]
    assert len(np.unique(f.reshape(-1, 3), axis=0)) > 10  # not a constant frame
    assert liquid_pixels(f) > 1000


def test_custom_size():
    r = PourRenderer(P, "rgb_array", fps=30, width=320, height=240)
    assert r.draw(still(), 1.0, 0.0, False, 0.0).shape == (240, 320, 3)
    r.close()


def test_frames_change_with_angle_and_level(renderer):
    base = renderer.draw(still(qt=0.0), 0.8, 0.0, False, 0.0)
    tilted = renderer.draw(still(qt=-0.5), 0.8, 0.0, False, 0.0)
    lower = renderer.draw(still(qt=0.0, h_s=0.07), 0.8, 0.0, False, 0.0)
    again = renderer.draw(still(qt=0.0), 0.8, 0.0, False, 0.0)
    assert np.array_equal(base, again)  # deterministic
    assert not np.array_equal(base, tilted)
    assert not np.array_equal(base, lower)
    # the tilt moves pixels in the main view, not only the numbers in the panel
    assert np.any(base[:, : W // 2] != tilted[:, : W // 2])


def test_liquid_is_drawn_by_area(renderer):
    counts = [
        liquid_pixels(renderer.draw(still(qt=-0.3, ql=0.05, h_s=h), 0.8, 0.0, False, 0.0))
        for h in (0.14, 0.10, 0.06, 0.02)
    ]
    assert all(a > b for a, b in itertools.pairwise(counts)), counts
    # roughly proportional to h_s (antialiased edges and the surface line aside)
    assert counts[2] / counts[0] == pytest.approx(0.06 / 0.14, rel=0.2)
    assert liquid_pixels(renderer.draw(still(h_s=0.0), 0.8, 0.0, False, 0.0)) == 0


def test_stream_only_when_outflowing(renderer):
    x = initial_state(P)
    on = liquid_pixels(renderer.draw(x, 0.8, 0.0, True, 0.0))
    off = liquid_pixels(renderer.draw(x, 0.8, 0.0, False, 0.0))
    assert on > off + 50


@pytest.mark.parametrize("eta", [0.0, 0.3, -0.1, -0.4, -0.9, 0.9, 1.3, 1.55])
@pytest.mark.parametrize("h_s", [0.005, 0.05, 0.1, 0.16])
def test_liquid_polygon_area(eta, h_s):
    poly = np.array(liquid_polygon(eta, h_s, P.R, P.h_t))
    x, y = poly[:, 0], poly[:, 1]
    area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    full = P.R * P.h_t
    assert area == pytest.approx(min(P.R * h_s, full), rel=1e-9)
    assert np.all(np.abs(x) <= P.R / 2 + 1e-12) and np.all((y >= -1e-12) & (y <= P.h_t + 1e-12))


def test_surface_at_rim_when_level_is_rim_level():
    eta = 0.6
    poly = liquid_polygon(eta, P.rim_level(eta), P.R, P.h_t)
    assert min(np.hypot(a - P.R / 2, b - P.h_t) for a, b in poly) < 1e-9


def test_human_mode_draw_and_close_twice():
    r = PourRenderer(P, "human", fps=1000)
    for _ in range(2):
        assert r.draw(initial_state(P), 0.8, 0.2, True, 0.1) is None
        r.close()
        r.close()


def test_unknown_render_mode():
    with pytest.raises(ValueError, match="rgb_array"):
        PourRenderer(P, "ansi", fps=50)


def test_missing_pygame_names_the_extra(monkeypatch):
    import sys

    from gymnasium.error import DependencyNotInstalled

    monkeypatch.setitem(sys.modules, "pygame", None)
    with pytest.raises(DependencyNotInstalled, match=r"pour-env\[render\]"):
        PourRenderer(P, "rgb_array", fps=50)


WIDTHS = {"R_scale": (0.8, 1.25)}


def test_vector_render_follows_each_envs_current_plant():
    """Issue 18: after a reset to another tank width, env i's frame is the one a fresh scalar env seeded
    alike draws (the renderers kept the first plant's geometry); before any reset render() says so."""
    from pour_env.env import PourEnv
    from pour_env.vector import PourVectorEnv

    venv = PourVectorEnv(2, render_mode="rgb_array", randomize=WIDTHS)
    with pytest.raises(RuntimeError, match="reset"):
        venv.render()
    venv.reset(seed=0)
    venv.render()
    first = [s.plant.R for s in venv.scenarios]
    venv.reset(seed=3)
    frames = venv.render()
    assert all(abs(s.plant.R - r) > 0.01 for s, r in zip(venv.scenarios, first))  # the widths changed
    for i in range(2):
        env = PourEnv(render_mode="rgb_array", randomize=WIDTHS)
        env.reset(seed=3 + i)
        assert np.array_equal(frames[i], env.render()), f"env {i} drew another plant"
        env.close()
    venv.close()


def test_scalar_render_follows_the_plant_too():
    from pour_env.env import PourEnv

    env, fresh = PourEnv(render_mode="rgb_array", randomize=WIDTHS), PourEnv(render_mode="rgb_array", randomize=WIDTHS)
    env.reset(seed=0)
    env.render()
    first = env.scenario.plant.R
    env.reset(seed=3)
    fresh.reset(seed=3)
    assert abs(env.scenario.plant.R - first) > 1e-3
    assert np.array_equal(env.render(), fresh.render())


def test_envs_pickle_after_render():
    import pickle

    from pour_env.env import PourEnv
    from pour_env.vector import PourVectorEnv

    env = PourEnv(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert np.array_equal(pickle.loads(pickle.dumps(env)).render(), frame)
    venv = PourVectorEnv(2, render_mode="rgb_array")
    venv.reset(seed=0)
    frames = venv.render()
    assert all(np.array_equal(a, b) for a, b in zip(pickle.loads(pickle.dumps(venv)).render(), frames))


SURFACE = np.array(LIQUID_SURFACE, dtype=np.uint8)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_the_surface_is_drawn_at_the_rim_in_every_frame(renderer, sign):
    """While pouring the model holds h_s = rim_level(eta) (to rounding): the free surface runs to the rim corner
    and is drawn in every frame (it vanished where rounding left a sliver of the top edge in the polygon, a
    5th vertex), on the +R/2 rim tilted forward and on the -R/2 rim tilted back past upright."""
    for eta in np.linspace(0.05, 1.2, 47):
        x = still(qt=-sign * eta, h_s=P.rim_level(eta))
        frame = renderer.draw(x, 0.8, 0.0, False, 0.0)
        surface = int(np.all(frame[:, : renderer.main_w] == SURFACE, axis=-1).sum())
        assert surface > 20, (sign * eta, surface)


def test_upright_reads_zero_not_minus_zero(renderer):
    """Back upright, q_t and eta are +-1e-6 rad: the panel reads 0.0 deg in every frame, not -0.0 in some."""
    assert np.array_equal(
        renderer.draw(still(qt=-1e-7, ql=-3e-7), 0.8, 0.0, False, 0.0), renderer.draw(still(), 0.8, 0.0, False, 0.0)
    )

"""Pygame renderer of the pouring system, in the style of Gymnasium's classic-control renderers.

The arm is about 2 m across while the tank is 0.14 m wide, so the main view is
a magnified picture centred on the end effector (the tank's centre of
rotation, CR): the tank, its liquid and the outpouring stream, over a 5 cm grid
fixed in the world (so arm motion shows as the grid sliding). A side panel
holds a scaled-down sketch of the whole arm (the main view's extent marked on
it), a bar gauge of the poured mass against the target, and the numbers.

Geometry (docs/MODEL.md): along the tank's axis (sin q_t, -cos q_t) from the CR,
the pendulum pivot (free surface at the initial level) is at l_t, the bottom
h_s0 further, and the rim h_t above the bottom. The liquid is the part of the
tank below a straight surface at the absolute angle q_l from the horizontal,
placed so that its area is R h_s. The pouring rim is the wall the surface
rises towards (the +R/2 wall for eta = q_l - q_t > 0).

:func:`write_gif` draws recorded state rows (a ``pour paper`` run, or an episode
``pour_env.evaluation.run_episodes(record=True)`` recorded) into an animated GIF.

pygame (and Pillow, for :func:`write_gif`) are imported lazily; install them with
``pip install "pour-env[render]"``.
"""

from __future__ import annotations

import math
import os
import pathlib

import numpy as np
from gymnasium.error import DependencyNotInstalled

from pour_env.files import atomic_write
from pour_env.model import body_points
from pour_env.params import PourParams
from pour_env.sim import HS, QL, QT

RENDER_MODES = ("human", "rgb_array")
OUTFLOW_WINDOW = 0.01
"""write_gif draws the stream when the level fell over the last OUTFLOW_WINDOW [s] of the rows (one control period)."""
GIF_COLOURS = 64
"""Colours of each GIF frame's palette (the frames are quantized: a 20 s episode stays well under 1 MB)."""

# Colours (RGB). LIQUID is used for the liquid and the stream only (tests count its pixels).
BACKGROUND = (250, 250, 248)
GRID = (234, 235, 232)
PANEL = (241, 242, 244)
PANEL_EDGE = (214, 216, 220)
TEXT = (48, 52, 58)
TEXT_DIM = (118, 122, 130)
LINK = (150, 155, 163)
JOINT = (64, 68, 76)
JOINT_HUB = (222, 224, 228)
TANK_WALL = (70, 74, 82)
TANK_INSIDE = (234, 238, 243)
LIQUID = (74, 128, 178)
LIQUID_SURFACE = (40, 88, 138)
GAUGE_BACK = (226, 228, 232)
GAUGE_FILL = (104, 150, 118)
GAUGE_OVER = (204, 140, 60)
GAUGE_TARGET = (60, 64, 70)
VIEW_BOX = (196, 120, 96)


def _clip_halfplane(poly: list[tuple[float, float]], n: tuple[float, float], d: float) -> list[tuple[float, float]]:
    """Sutherland-Hodgman: the part of a convex polygon where n . p <= d."""
    out: list[tuple[float, float]] = []
    m = len(poly)
    for i in range(m):
        p, q = poly[i], poly[(i + 1) % m]
        sp = n[0] * p[0] + n[1] * p[1] - d
        sq = n[0] * q[0] + n[1] * q[1] - d
        if sp <= 0.0:
            out.append(p)
        if (sp < 0.0 < sq) or (sq < 0.0 < sp):
            t = sp / (sp - sq)
            out.append((p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))
    return out


def _area(poly: list[tuple[float, float]]) -> float:
    s = 0.0
    for i in range(len(poly)):
        (x0, y0), (x1, y1) = poly[i], poly[(i + 1) % len(poly)]
        s += x0 * y1 - x1 * y0
    return 0.5 * abs(s)


def liquid_polygon(eta: float, h_s: float, R: float, h_t: float) -> list[tuple[float, float]]:
    """The liquid region in the tank's frame: (a, b) [m], a across the tank, b up from the bottom centre.

    The tank [-R/2, R/2] x [0, h_t] is cut by a straight surface at angle eta
    to the bottom, placed (by bisection on its offset) so that the area is
    R h_s, clipped to the full tank. Empty list when h_s <= 0.
    """
    rect = [(-R / 2, 0.0), (R / 2, 0.0), (R / 2, h_t), (-R / 2, h_t)]
    target = R * h_s
    if target <= 0.0:
        return []
    if target >= R * h_t:
        return rect
    n = (-math.sin(eta), math.cos(eta))  # upward normal of the surface
    proj = [n[0] * a + n[1] * b for a, b in rect]
    lo, hi = min(proj), max(proj)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if _area(_clip_halfplane(rect, n, mid)) < target:
            lo = mid
        else:
            hi = mid
    return _clip_halfplane(rect, n, 0.5 * (lo + hi))


class PourRenderer:
    """Draws state rows of the pouring model with pygame.

    ``render_mode`` "rgb_array": :meth:`draw` returns an (height, width, 3)
    uint8 frame. "human": :meth:`draw` shows the frame in a window, pumps the
    event queue, ticks a clock at ``fps`` and returns None. After
    :meth:`close` (idempotent) a new :meth:`draw` opens a fresh window.
    """

    def __init__(self, params: PourParams, render_mode: str, fps: float, width: int = 600, height: int = 450):
        if render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode = {render_mode!r}: must be one of {list(RENDER_MODES)}")
        try:
            import pygame
            from pygame import gfxdraw
        except ImportError as e:
            raise DependencyNotInstalled(
                'pygame is not installed; rendering needs it: run `pip install "pour-env[render]"`'
            ) from e
        if width < 200 or height < 150:
            raise ValueError(f"frame size {width}x{height}: must be at least 200x150 pixels")
        self._pg, self._gfx = pygame, gfxdraw
        self.render_mode = render_mode
        self.fps = float(fps)
        self.width, self.height = int(width), int(height)
        self.screen = None  # the window surface (human) or the off-screen frame (rgb_array)
        self.clock = None
        self._font = self._font_small = None
        self._line = max(11, round(self.height / 28))  # small text's line height [px]
        try:
            pygame.font.init()
            self._font = pygame.font.Font(None, max(12, round(self.height / 22)))
            self._font_small = pygame.font.Font(None, max(11, round(self.height / 28)))
            self._line = max(self._font_small.get_linesize(), self._font_small.get_height()) + 2
        except (pygame.error, NotImplementedError, ImportError, OSError):  # no font module or font: no text
            self._font = self._font_small = None

        # Layout: main view on the left, panel on the right.
        self.panel_w = max(120, round(0.25 * self.width))
        self.main_w = self.width - self.panel_w
        self.centre = (0.5 * self.main_w, 0.42 * self.height)  # the CR's place on screen
        self.inset_size = round(min(self.panel_w - 20, 0.3 * self.height))
        self.inset_origin = (self.main_w + 10, 10)
        self.params = params

    @property
    def params(self) -> PourParams:
        """The plant drawn; setting it (a new scenario's plant) rescales both views to its tank and arm."""
        return self._params

    @params.setter
    def params(self, p: PourParams) -> None:
        self._params = p
        reach = math.hypot(p.l_t + p.h_s0, p.R / 2)  # farthest tank corner from the CR [m]
        self.scale = 0.5 * min(self.main_w, self.height) / (1.1 * reach)  # [px/m]
        self.inset_scale = 0.5 * self.inset_size / (1.08 * (p.l1 + p.l2))  # the arm sketch fits l1 + l2

    # Coordinate transforms -----------------------------------------------------------

    def _to_main(self, xy, cr) -> tuple[float, float]:
        return (self.centre[0] + self.scale * (xy[0] - cr[0]), self.centre[1] - self.scale * (xy[1] - cr[1]))

    def _to_inset(self, xy) -> tuple[float, float]:
        ox, oy = self.inset_origin
        s = self.inset_size / 2
        return (ox + s + self.inset_scale * xy[0], oy + s - self.inset_scale * xy[1])

    # Primitives ----------------------------------------------------------------------

    def _polygon(self, surf, pts, colour) -> None:
        if len(pts) < 3:
            return
        ipts = [(round(x), round(y)) for x, y in pts]
        self._gfx.filled_polygon(surf, ipts, colour)
        self._gfx.aapolygon(surf, ipts, colour)

    def _circle(self, surf, c, r, colour) -> None:
        x, y, r = round(c[0]), round(c[1]), max(1, round(r))
        self._gfx.filled_circle(surf, x, y, r, colour)
        self._gfx.aacircle(surf, x, y, r, colour)

    def _thick_line(self, surf, p, q, width, colour, caps=True) -> None:
        dx, dy = q[0] - p[0], q[1] - p[1]
        n = math.hypot(dx, dy)
        if n < 1e-9:
            return
        ox, oy = -dy / n * width / 2, dx / n * width / 2
        self._polygon(
            surf,
            [(p[0] + ox, p[1] + oy), (q[0] + ox, q[1] + oy), (q[0] - ox, q[1] - oy), (p[0] - ox, p[1] - oy)],
            colour,
        )
        if caps:
            self._circle(surf, p, width / 2, colour)
            self._circle(surf, q, width / 2, colour)

    def _text(self, surf, s, pos, colour=TEXT, small=False, anchor="topleft") -> None:
        font = self._font_small if small else self._font
        if font is None:
            return
        img = font.render(s, True, colour)
        rect = img.get_rect(**{anchor: (round(pos[0]), round(pos[1]))})
        surf.blit(img, rect)

    # Drawing -------------------------------------------------------------------------

    def draw(
        self, x: np.ndarray, target_mass: float, poured_mass: float, outflowing: bool, time: float
    ) -> np.ndarray | None:
        """Draw state row ``x`` (sim layout); returns the frame for "rgb_array", None for "human"."""
        pg = self._pg
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        if x.shape[0] <= HS:
            raise ValueError(f"x has {x.shape[0]} entries: expected a state row (q1, q2, q_t, q_l, ..., h_s, ...)")
        if self.screen is None:
            if self.render_mode == "human":
                pg.display.init()
                pg.display.set_caption("pour-env")
                self.screen = pg.display.set_mode((self.width, self.height))
            else:
                self.screen = pg.Surface((self.width, self.height))
        if self.clock is None:
            self.clock = pg.time.Clock()

        surf = pg.Surface((self.width, self.height))
        surf.fill(BACKGROUND)
        p = self.params
        qt, ql, h_s = float(x[QT]), float(x[QL]), float(x[HS])
        pts = body_points(x[:4], max(h_s, 1e-9), p)
        cr = pts["rotation_centre"]

        self._draw_grid(surf, cr)
        self._draw_link2(surf, pts["joint2"], cr)
        rim_corner, outward = self._draw_tank(surf, pts, qt, ql, h_s)
        if outflowing and rim_corner is not None:
            self._draw_stream(surf, rim_corner, outward, cr)
        # the wrist (tank motor) on top of everything in the main view
        c = self._to_main(cr, cr)
        self._circle(surf, c, 7, JOINT)
        self._circle(surf, c, 3, JOINT_HUB)
        self._text(surf, f"t = {time:.2f} s", (10, 8))
        if outflowing:
            self._text(surf, "pouring", (10, 8 + self.height / 20), LIQUID_SURFACE, small=True)
        self._draw_panel(surf, x, pts, target_mass, poured_mass, outflowing)

        self.screen.blit(surf, (0, 0))
        if self.render_mode == "human":
            pg.event.pump()
            self.clock.tick(self.fps)
            pg.display.flip()
            return None
        return np.ascontiguousarray(np.transpose(pg.surfarray.array3d(self.screen), axes=(1, 0, 2)), dtype=np.uint8)

    def _draw_grid(self, surf, cr) -> None:
        step = 0.05  # [m]
        half_w = self.main_w / self.scale
        half_h = self.height / self.scale
        for k in range(math.floor((cr[0] - half_w) / step), math.ceil((cr[0] + half_w) / step) + 1):
            sx = self._to_main((k * step, 0.0), cr)[0]
            if 0 <= sx < self.main_w:
                self._pg.draw.line(surf, GRID, (round(sx), 0), (round(sx), self.height - 1))
        for k in range(math.floor((cr[1] - half_h) / step), math.ceil((cr[1] + half_h) / step) + 1):
            sy = self._to_main((0.0, k * step), cr)[1]
            if 0 <= sy < self.height:
                self._pg.draw.line(surf, GRID, (0, round(sy)), (self.main_w - 1, round(sy)))

    def _draw_link2(self, surf, joint2, cr) -> None:
        """The end of link 2 coming into the magnified view (the joint itself is usually off-screen)."""
        d = np.asarray(joint2) - cr
        n = float(np.hypot(*d))
        if n < 1e-9:
            return
        far = cr + d * min(1.0, (self.main_w + self.height) / self.scale / n)
        self._thick_line(surf, self._to_main(cr, cr), self._to_main(far, cr), 12, LINK, caps=False)
        if n * self.scale < self.main_w + self.height:
            self._circle(surf, self._to_main(joint2, cr), 9, JOINT)

    def _draw_tank(self, surf, pts, qt, ql, h_s):
        """Tank, liquid and surface line. Returns the pouring rim corner [m] and the outward direction."""
        p = self.params
        cr = pts["rotation_centre"]
        axis = np.array([math.sin(qt), -math.cos(qt)])  # CR -> bottom
        up = -axis
        across = np.array([math.cos(qt), math.sin(qt)])  # the tank's a-axis (+R/2 wall)
        bottom = pts["pivot"] + p.h_s0 * axis

        def world(a, b):
            return bottom + a * across + b * up

        corners = [world(-p.R / 2, 0.0), world(p.R / 2, 0.0), world(p.R / 2, p.h_t), world(-p.R / 2, p.h_t)]
        scr = [self._to_main(c, cr) for c in corners]
        self._polygon(surf, scr, TANK_INSIDE)

        eta = ql - qt
        local = liquid_polygon(eta, h_s, p.R, p.h_t)
        if local:
            self._polygon(surf, [self._to_main(world(a, b), cr) for a, b in local], LIQUID)
            # the free surface: the polygon's vertices on the cutting line
            n = (-math.sin(eta), math.cos(eta))
            proj = [n[0] * a + n[1] * b for a, b in local]
            top = max(proj)
            on = [v for v, s in zip(local, proj) if top - s < 1e-9]
            if len(on) >= 2:  # also where the surface meets the rim's edge (at the rim, rounding leaves a sliver)
                on.sort(key=lambda v: v[0] * n[1] - v[1] * n[0])
                self._thick_line(
                    surf,
                    self._to_main(world(*on[0]), cr),
                    self._to_main(world(*on[-1]), cr),
                    2.5,
                    LIQUID_SURFACE,
                    caps=False,
                )

        wall = max(3.0, 0.004 * self.scale)
        # walls and bottom thick, the rim (where the tank hangs from the CR) a thin yoke
        for i in range(3):
            self._thick_line(surf, scr[(i + 3) % 4], scr[i], wall, TANK_WALL)
        self._thick_line(surf, scr[1], scr[2], wall, TANK_WALL)
        self._thick_line(surf, scr[2], scr[3], 1.5, TANK_WALL, caps=False)
        self._thick_line(surf, self._to_main(cr, cr), self._to_main(world(0.0, p.h_t), cr), 3, TANK_WALL)

        side = 1.0 if eta >= 0.0 else -1.0
        return world(side * p.R / 2, p.h_t), side * across

    def _draw_stream(self, surf, rim, outward, cr) -> None:
        """A falling jet from the pouring rim: a ballistic arc, thinning as it speeds up."""
        g = self.params.g
        v0 = 0.25 * outward  # [m/s], leaving over the lip along the tank's cross direction
        p0 = rim + 0.004 * outward
        bottom_y = cr[1] - (self.height - self.centre[1]) / self.scale - 0.01
        path, speeds = [], []
        t, dt = 0.0, 0.004
        while t < 1.0:
            pt = p0 + v0 * t + np.array([0.0, -0.5 * g * t * t])
            path.append(self._to_main(pt, cr))
            speeds.append(math.hypot(v0[0], v0[1] - g * t))
            if pt[1] < bottom_y:
                break
            t += dt
        if len(path) < 2:
            return
        w0 = max(3.0, 0.006 * self.scale)
        left, right = [], []
        for i, (pt, sp) in enumerate(zip(path, speeds)):
            q = path[min(i + 1, len(path) - 1)]
            r = path[max(i - 1, 0)]
            dx, dy = q[0] - r[0], q[1] - r[1]
            n = math.hypot(dx, dy) or 1.0
            w = max(1.5, w0 * math.sqrt(speeds[0] / sp))
            ox, oy = -dy / n * w / 2, dx / n * w / 2
            left.append((pt[0] + ox, pt[1] + oy))
            right.append((pt[0] - ox, pt[1] - oy))
        self._polygon(surf, left + right[::-1], LIQUID)

    def _draw_panel(self, surf, x, pts, target, poured, outflowing) -> None:
        pg = self._pg
        x0 = self.main_w
        pg.draw.rect(surf, PANEL, (x0, 0, self.panel_w, self.height))
        pg.draw.line(surf, PANEL_EDGE, (x0, 0), (x0, self.height - 1))

        # Arm sketch
        ox, oy = self.inset_origin
        sz = self.inset_size
        pg.draw.rect(surf, BACKGROUND, (ox, oy, sz, sz))
        pg.draw.rect(surf, PANEL_EDGE, (ox, oy, sz, sz), 1)
        base = self._to_inset((0.0, 0.0))
        pg.draw.line(surf, PANEL_EDGE, (ox + 1, round(base[1]) + 5), (ox + sz - 2, round(base[1]) + 5))
        j2 = self._to_inset(pts["joint2"])
        ee = self._to_inset(pts["rotation_centre"])
        self._thick_line(surf, base, j2, 4, LINK)
        self._thick_line(surf, j2, ee, 4, LINK)
        self._polygon(surf, [(base[0] - 6, base[1] + 5), (base[0] + 6, base[1] + 5), base], JOINT)
        for c in (base, j2):
            self._circle(surf, c, 3.5, JOINT)
        self._circle(surf, self._to_inset(pts["tank_com"]), 2.5, TANK_WALL)
        # the main view's extent
        k = self.inset_scale / self.scale
        vw, vh = self.main_w * k, self.height * k
        vx, vy = ee[0] - self.centre[0] * k, ee[1] - self.centre[1] * k
        pg.draw.rect(surf, VIEW_BOX, (round(vx), round(vy), max(2, round(vw)), max(2, round(vh))), 1)
        self._text(surf, "arm", (ox + 4, oy + 3), TEXT_DIM, small=True)

        # Gauge: poured mass against the target, full scale 1.25 x target
        ls = self._line
        top = oy + sz + 2 * ls + 4
        bottom = self.height - 4 * ls - 6
        gx, gw = x0 + 18, 26
        gh = bottom - top
        if gh > 20:
            full = max(1.25 * target, poured, 1e-9)
            pg.draw.rect(surf, GAUGE_BACK, (gx, top, gw, gh))
            fill = round(gh * min(max(poured, 0.0) / full, 1.0))
            colour = GAUGE_OVER if target > 0 and poured > target else GAUGE_FILL
            if fill > 0:
                pg.draw.rect(surf, colour, (gx, bottom - fill, gw, fill))
            ty = bottom - round(gh * target / full)
            pg.draw.line(surf, GAUGE_TARGET, (gx - 5, ty), (gx + gw + 4, ty), 2)
            pg.draw.rect(surf, PANEL_EDGE, (gx, top, gw, gh), 1)
            self._text(surf, "poured", (x0 + 10, top - ls - 4), TEXT_DIM, small=True)
            tx = gx + gw + 9
            self._text(surf, "target", (tx, ty - 1), TEXT_DIM, small=True, anchor="bottomleft")
            self._text(surf, f"{target:.3f} kg", (tx, ty + 1), TEXT, small=True)
            self._text(surf, f"{poured:.3f} kg", (tx, bottom), TEXT, small=True, anchor="bottomleft")
            if target > 0 and bottom - ty > 4 * ls:
                self._text(
                    surf,
                    f"{100.0 * poured / target:.1f} %",
                    (tx, bottom - ls),
                    TEXT_DIM,
                    small=True,
                    anchor="bottomleft",
                )

        eta = x[QL] - x[QT]
        rows = (  # + 0.0: upright to rounding reads 0.0, never -0.0
            ("q_t", f"{round(math.degrees(x[QT]), 1) + 0.0:.1f} deg"),
            ("eta", f"{round(math.degrees(eta), 1) + 0.0:.1f} deg"),
            ("h_s", f"{1000.0 * x[HS]:.1f} mm"),
        )
        for i, (name, value) in enumerate(rows):
            y = self.height - 3 * ls - 4 + ls * i
            self._text(surf, name, (x0 + 10, y), TEXT_DIM, small=True)
            self._text(surf, value, (self.width - 10, y), TEXT, small=True, anchor="topright")

    def close(self) -> None:
        """Close the window (human mode) and drop the surfaces; safe to call more than once."""
        if self.screen is not None and self.render_mode == "human":
            self._pg.display.quit()
        # pygame.quit() is not called: it would invalidate fonts of other live renderers.
        self.screen = None
        self.clock = None


def write_gif(
    params: PourParams,
    t,
    X,
    target_mass: float,
    path: str | os.PathLike,
    seconds: float | None = None,
    fps: float = 15,
    size: tuple[int, int] = (400, 300),
) -> pathlib.Path:
    """Write an animated GIF of state rows ``X`` (sim layout, one per time in ``t`` [s], increasing) of the
    plant ``params`` pouring towards ``target_mass`` [kg]; returns ``path`` (written atomically).

    Frames are ``fps`` per second from t[0] to the end (or the first ``seconds``), each drawing the first row
    at or after its time at ``size`` = (width, height) pixels, the palette quantized to GIF_COLOURS colours.
    The poured mass is eq. (1) of the row's level; the stream is drawn when the level fell over the last
    OUTFLOW_WINDOW. Rows from the first non-finite one on (an episode that ended early, as
    ``run_episodes(record=True)`` records it) are not drawn. Needs the ``render`` extra (pygame, Pillow).
    """
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    try:
        from PIL import Image
    except ImportError as e:
        raise DependencyNotInstalled(
            'Pillow is not installed; writing a GIF needs it: run `pip install "pour-env[render]"`'
        ) from e
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or X.shape[0] != t.shape[0] or X.shape[1] <= HS:
        raise ValueError(f"X has shape {X.shape}: expected one state row (sim layout) per time, {t.shape[0]} rows")
    if not fps > 0 or (seconds is not None and not seconds >= 0):
        raise ValueError(f"fps = {fps!r}, seconds = {seconds!r}: fps must be > 0 and seconds None or >= 0")
    finite = np.isfinite(X).all(axis=1)
    n = len(t) if finite.all() else int(np.argmin(finite))
    if n == 0:
        raise ValueError("the first state row is not finite: nothing to draw")
    t, X = t[:n], X[:n]
    end = t[-1] if seconds is None else min(t[0] + seconds, t[-1])
    r = PourRenderer(params, "rgb_array", fps, width=size[0], height=size[1])
    frames = []
    for ts in np.arange(t[0], end + 1e-9, 1.0 / fps):
        k = int(np.searchsorted(t, ts))
        x = X[k]
        before = max(int(np.searchsorted(t, t[k] - OUTFLOW_WINDOW + 1e-9, side="right")) - 1, 0)
        flowing = x[HS] < X[before, HS]
        img = r.draw(x, target_mass, params.poured_mass(x[HS]), bool(flowing), float(t[k]))
        frames.append(Image.fromarray(img).quantize(colors=GIF_COLOURS))
    r.close()
    return atomic_write(
        path,
        lambda tmp: frames[0].save(
            tmp, format="GIF", save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0, optimize=True
        ),
    )

"""Headless pygame rendering of the engine state to RGB frames.

No display is opened (and ``SDL_VIDEODRIVER`` is left alone: highway-env renders black
frames with the ``dummy`` driver): everything is drawn on an off-screen
``highway_env.road.graphics.WorldSurface`` and read back with ``pygame.surfarray``.

- ``view="network"``: the whole network fitted into the frame; ``view="intersection"``:
  a square of ``2 * zoom_radius`` metres around one controlled intersection.
- Roads: every lane (internal lanes lighter), control zones (the last
  ``zone_length`` m of each incoming lane of a controlled intersection) tinted.
- Vehicles: HVs blue, RVs orange; a stopped vehicle (speed < 0.1 m/s) is drawn darker
  with a red brake mark. In ``rv`` mode an RV under a Stop command has a red ring, under
  Go a green ring. When the view is zoomed in enough (>= 3 px/m, or
  ``vehicle_graphics="highway_env"``), vehicles are drawn by highway-env's
  ``VehicleGraphics`` (rotated boxes with headlights), else as dots.
- Signals (signalized mode): a coloured mark per junction link at its stop line
  (red / yellow / green, light green for permissive green).
- Overlay: simulated time, junction mode, vehicle counts, the mean waiting per passage
  so far and the mean accumulated waiting of the vehicles queued now.

SUMO coordinates have y up; highway-env's surface has y down: the renderer draws
``(x, -y)`` with headings negated.
"""
from __future__ import annotations

import os

import numpy as np

from ..extras import require

from .geometry import LaneGeometry

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

HV_COLOR = (60, 140, 230)
RV_COLOR = (250, 140, 20)
BACKGROUND = (226, 230, 222)
ROAD = (96, 96, 100)
ROAD_INTERNAL = (128, 128, 132)
ZONE = (150, 120, 170)
TEXT = (20, 20, 20)
SIGNAL_COLORS = {0: (220, 30, 30), 1: (240, 200, 0), 2: (120, 230, 120), 3: (0, 170, 0), 4: (200, 60, 200)}
STOP_RING = (220, 0, 0)
GO_RING = (0, 170, 0)


class _Sprite:
    """What highway-env's VehicleGraphics needs of a vehicle."""

    __slots__ = ("position", "heading", "LENGTH", "WIDTH", "crashed", "color")

    def __init__(self):
        self.position = np.zeros(2)
        self.heading = 0.0
        self.LENGTH = 5.0
        self.WIDTH = 1.8
        self.crashed = False
        self.color = HV_COLOR


def _darken(c, f=0.55):
    return tuple(int(x * f) for x in c)


class NetworkRenderer:
    def __init__(self, graph, inter, width: int = 720, height: int = 720, view: str = "network", intersection=None,
                 zoom_radius: float = 60.0, overlay: bool = True, vehicle_graphics: str = "auto", zone_length: float = 30.0):
        pygame = require("pygame", "rendering")
        WorldSurface = require("highway_env.road.graphics", "rendering").WorldSurface

        self._pg = pygame
        if not pygame.font.get_init():
            pygame.font.init()
        self.graph, self.inter = graph, inter
        self.W, self.H = int(width), int(height)
        self.view = view
        self.overlay = overlay
        self.zone_length = float(zone_length)
        self.geo = LaneGeometry(graph)
        self.focus = None
        if view == "intersection":
            if inter.n == 0:
                raise ValueError("view 'intersection' needs a scenario with controlled intersections")
            self.focus = self._resolve_intersection(intersection)
            cx, cy = graph.junction_xy[inter.junction[self.focus]]
            half_w = half_h = float(zoom_radius)
            if self.W > self.H:
                half_w *= self.W / self.H
            else:
                half_h *= self.H / self.W
        else:
            pts = graph.shape_xy
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            cx, cy = (lo + hi) / 2
            span = np.maximum(hi - lo, 1.0) * 1.04 + 10.0
            half_w, half_h = span[0] / 2, span[1] / 2
        self.scale = min(self.W / (2 * half_w), self.H / (2 * half_h))  # px per m
        self.center = np.array([cx, cy], float)
        if vehicle_graphics == "auto":
            vehicle_graphics = "highway_env" if self.scale >= 3.0 else "simple"
        self.vehicle_graphics = vehicle_graphics
        self.surface = WorldSurface((self.W, self.H), 0, pygame.Surface((self.W, self.H)))
        self.surface.scaling = self.scale
        self.surface.origin = np.array([cx - self.W / (2 * self.scale), -cy - self.H / (2 * self.scale)])
        self._font = pygame.font.Font(None, max(14, int(self.H / 40)))
        self._small = pygame.font.Font(None, max(12, int(self.H / 55)))
        self._background = self._draw_background()
        self._signal_geometry()
        self._sprites: list[_Sprite] = []
        self._mw_cache = (-1, float("nan"), 0)

    # ------------------------------------------------------------------------------------
    def _resolve_intersection(self, value) -> int:
        if value is None:
            return 0
        if isinstance(value, str):
            if value in self.inter.ids:
                return self.inter.ids.index(value)
            if value.isdigit():
                value = int(value)
            else:
                raise ValueError(f"unknown intersection {value!r}; controlled: {list(self.inter.ids)[:20]}")
        if not 0 <= int(value) < self.inter.n:
            raise ValueError(f"intersection index {value} out of range [0, {self.inter.n})")
        return int(value)

    def to_px(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, float).reshape(-1, 2)
        px = (xy[:, 0] - self.center[0]) * self.scale + self.W / 2
        py = self.H / 2 - (xy[:, 1] - self.center[1]) * self.scale
        return np.column_stack([px, py])

    def _draw_background(self):
        pg, g = self._pg, self.graph
        bg = pg.Surface((self.W, self.H))
        bg.fill(BACKGROUND)
        lw = max(1, int(round(self.geo.lane_width * self.scale)))
        px_all = self.to_px(g.shape_xy)
        order = np.argsort(~g.lane_internal, kind="stable")  # internal lanes first, normal lanes on top
        for lane in order.tolist():
            a, b = g.lane_shape_ptr[lane], g.lane_shape_ptr[lane + 1]
            if b - a < 2:
                continue
            pts = px_all[a:b]
            if (pts[:, 0].max() < -50 or pts[:, 0].min() > self.W + 50 or pts[:, 1].max() < -50
                    or pts[:, 1].min() > self.H + 50):
                continue
            color = ROAD_INTERNAL if g.lane_internal[lane] else ROAD
            pg.draw.lines(bg, color, False, pts.tolist(), lw)
        # control zones: the last zone_length m of every lane of each direction's incoming edge
        zw = max(1, int(round(lw * 0.45)))
        for e in self.inter.dir_edge.tolist():
            for lane in g.lanes_of_edge(e).tolist():
                L = g.lane_length[lane]
                s = np.linspace(max(0.0, L - self.zone_length), L, 8)
                xy, _ = self.geo.point(np.full(len(s), lane), s)
                pg.draw.lines(bg, ZONE, False, self.to_px(xy).tolist(), zw)
        if self.view == "network" and self.inter.n:
            for i, j in enumerate(self.inter.junction.tolist()):
                p = self.to_px(g.junction_xy[j])[0]
                pg.draw.circle(bg, (60, 40, 120), p.tolist(), max(3, int(self.H / 120)), 1)
                label = self._small.render(str(i), True, (60, 40, 120))
                bg.blit(label, (p[0] + 5, p[1] - 5))
        return bg

    def _signal_geometry(self) -> None:
        g = self.graph
        links = np.flatnonzero((g.link_tl >= 0) & (g.link_from_lane >= 0))
        self._sig_links = links
        if len(links) == 0:
            self._sig_px = np.zeros((0, 2))
            return
        lanes = g.link_from_lane[links]
        end, heading = self.geo.lane_end(lanes)
        # spread the links of one lane across its width (right-most movement first)
        order = np.lexsort((links, lanes))
        lanes_o = lanes[order]
        start = np.r_[True, lanes_o[1:] != lanes_o[:-1]]
        grp = np.cumsum(start) - 1
        first = np.flatnonzero(start)
        rank_o = np.arange(len(links)) - first[grp]
        count_o = np.diff(np.r_[first, len(links)])[grp]
        rank = np.empty(len(links))
        count = np.empty(len(links))
        rank[order], count[order] = rank_o, count_o
        w = self.geo.lane_width
        off = (rank - (count - 1) / 2) * (w / np.maximum(count, 1)) * 0.8
        normal = np.column_stack([np.sin(heading), -np.cos(heading)])  # to the right of the heading
        back = np.column_stack([np.cos(heading), np.sin(heading)]) * 0.8
        centre = end + normal * off[:, None] - back
        half = (w / np.maximum(count, 1) * 0.4)[:, None] * normal
        self._sig_px = self.to_px(centre)
        self._sig_a, self._sig_b = self.to_px(centre - half), self.to_px(centre + half)
        self._sig_w = max(2, int(round(0.7 * self.scale)))

    # ------------------------------------------------------------------------------------
    def render(self, engine) -> np.ndarray:
        pg = self._pg
        surf = self.surface
        surf.blit(self._background, (0, 0))
        self._draw_vehicles(engine)
        if engine.config.junction_mode == "signal" and len(self._sig_links):
            states = engine.signal_states()[self._sig_links].tolist()
            if self.scale >= 3.0:  # bars across the lane at the stop line, one per link
                for a, b, s in zip(self._sig_a.tolist(), self._sig_b.tolist(), states):
                    c = SIGNAL_COLORS.get(s)
                    if c is not None:
                        pg.draw.line(surf, c, a, b, self._sig_w)
            else:
                for (x, y), s in zip(self._sig_px.tolist(), states):
                    c = SIGNAL_COLORS.get(s)
                    if c is not None:
                        pg.draw.circle(surf, c, (x, y), 2)
        if self.overlay:
            self._draw_overlay(engine)
        arr = pg.surfarray.array3d(surf)
        return np.ascontiguousarray(arr.transpose(1, 0, 2))

    def _draw_vehicles(self, engine) -> None:
        pg = self._pg
        act = engine.active
        if len(act) == 0:
            return
        xy, heading = self.geo.vehicles(engine.lane[act], engine.pos[act], engine.length[act])
        px = self.to_px(xy)
        vis = (px[:, 0] > -20) & (px[:, 0] < self.W + 20) & (px[:, 1] > -20) & (px[:, 1] < self.H + 20)
        act, xy, heading, px = act[vis], xy[vis], heading[vis], px[vis]
        rv = engine.is_rv[act]
        stopped = engine.speed[act] < engine.config.waiting_speed
        cmd = engine.rv_cmd[act] if engine.config.junction_mode == "rv" else np.full(len(act), -1)
        if self.vehicle_graphics == "highway_env":
            VehicleGraphics = require("highway_env.vehicle.graphics", "rendering").VehicleGraphics

            while len(self._sprites) < len(act):
                self._sprites.append(_Sprite())
            lengths = engine.length[act]
            for k in range(len(act)):
                s = self._sprites[k]
                s.position = np.array([xy[k, 0], -xy[k, 1]])
                s.heading = -float(heading[k])
                s.LENGTH = float(lengths[k])
                base = RV_COLOR if rv[k] else HV_COLOR
                s.color = _darken(base) if stopped[k] else base
                VehicleGraphics.display(s, self.surface, offscreen=True)
            ring = max(2, int(round(3.2 * self.scale)))
            rear = px - np.column_stack([np.cos(heading), -np.sin(heading)]) * (0.45 * lengths * self.scale)[:, None]
            for k in np.flatnonzero(stopped).tolist():
                pg.draw.circle(self.surface, (230, 0, 0), rear[k].tolist(), max(2, int(0.6 * self.scale)))
            for k in np.flatnonzero(cmd >= 0).tolist():
                pg.draw.circle(self.surface, STOP_RING if cmd[k] == 0 else GO_RING, px[k].tolist(), ring, 2)
        else:
            r = max(2, int(round(1.6 * self.scale)))
            for k, (x, y) in enumerate(px.tolist()):
                base = RV_COLOR if rv[k] else HV_COLOR
                if stopped[k]:
                    pg.draw.circle(self.surface, _darken(base), (x, y), r)
                    pg.draw.circle(self.surface, (230, 0, 0), (x, y), r, 1)
                else:
                    pg.draw.circle(self.surface, base, (x, y), r)
                if cmd[k] >= 0:
                    pg.draw.circle(self.surface, STOP_RING if cmd[k] == 0 else GO_RING, (x, y), r + 2, 1)

    def _mean_waiting(self, engine) -> tuple[float, int]:
        if self._mw_cache[0] != engine.step_index:
            w = engine.metrics.passages()["waiting"]
            self._mw_cache = (engine.step_index, float(w.mean()) if len(w) else float("nan"), int(len(w)))
        return self._mw_cache[1], self._mw_cache[2]

    def _draw_overlay(self, engine) -> None:
        pg = self._pg
        act = engine.active
        n_rv = int(engine.is_rv[act].sum())
        n_stop = int((engine.speed[act] < engine.config.waiting_speed).sum())
        mw, n_pass = self._mean_waiting(engine)
        s = engine.step_index - 1
        qw = engine.metrics.queue_wait_mean[s] if 0 <= s < len(engine.metrics.queue_wait_mean) else float("nan")
        mode = {"signal": "signalized", "priority": "unsignalized", "rv": "RV control"}[engine.config.junction_mode]
        lines = [
            f"t = {engine.time:7.1f} s   {mode}",
            f"vehicles {len(act)}  RVs {n_rv}  stopped {n_stop}",
            f"mean waiting {mw:5.2f} s/passage ({n_pass})" if np.isfinite(mw) else "mean waiting  -  (no passage yet)",
            f"queued now: {qw:5.1f} s waited on average" if np.isfinite(qw) else "queued now: none",
        ]
        if self.focus is not None:
            lines.insert(1, f"intersection {self.focus}: {self.inter.ids[self.focus][:28]}")
        texts = [self._font.render(t, True, TEXT) for t in lines]
        w = max(t.get_width() for t in texts) + 12
        h = sum(t.get_height() for t in texts) + 12 + self._small.get_height() + 4
        box = pg.Surface((w, h), pg.SRCALPHA)
        box.fill((255, 255, 255, 200))
        self.surface.blit(box, (6, 6))
        y = 12
        for t in texts:
            self.surface.blit(t, (12, y))
            y += t.get_height()
        x = 12
        for label, c in (("HV", HV_COLOR), ("RV", RV_COLOR), ("stopped", _darken(HV_COLOR))):
            pg.draw.rect(self.surface, c, (x, y + 3, 10, 10))
            if label == "stopped":
                pg.draw.rect(self.surface, (230, 0, 0), (x, y + 3, 10, 10), 1)
            t = self._small.render(label, True, TEXT)
            self.surface.blit(t, (x + 13, y + 2))
            x += 13 + t.get_width() + 10

    def close(self) -> None:
        self._sprites.clear()

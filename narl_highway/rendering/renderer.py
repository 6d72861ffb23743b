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
  ``VehicleGraphics`` (rotated boxes with headlights), else as outlined dots of at least
  :data:`MIN_DOT_RADIUS` px (a car is under 2 px long at network scale).
- Network view: controlled intersections ringed and numbered; the numbers are placed
  by :func:`.labels.place_labels` so that none overlaps another or a ring.
- Signals (signalized mode): a coloured mark per junction link at its stop line
  (red / yellow / green, light green for permissive green).
- Overlay (HUD): simulated time, junction mode, vehicle counts, the mean waiting per
  passage so far and the mean accumulated waiting of the vehicles queued now, with a
  legend, in a band across the top of the frame; the map is fitted below it, so the HUD
  never covers the network.

:meth:`NetworkRenderer.render` draws the engine now; :meth:`NetworkRenderer.draw` draws a
:class:`.interpolation.Frame` (vehicle poses between steps, see :mod:`.interpolation`).

SUMO coordinates have y up; highway-env's surface has y down: the renderer draws
``(x, -y)`` with headings negated.
"""
from __future__ import annotations

import os

import numpy as np

from ..extras import require

from .geometry import LaneGeometry
from .interpolation import Frame, Interpolator, Snapshot
from .labels import marker_boxes, place_labels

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
HUD_BACKGROUND = (250, 250, 247)
MARKER = (60, 40, 120)
MIN_DOT_RADIUS = 3  # px: vehicles stay visible at network scale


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
        self.interpolator = Interpolator(graph, self.geo)
        self._font = pygame.font.Font(None, max(14, int(self.H / 36)))
        self._small = pygame.font.Font(None, max(12, int(self.H / 48)))
        # the HUD band: four lines of text (three of figures, one legend) across the top
        self.band = 4 * self._font.get_linesize() + 8 if overlay else 0
        map_h = self.H - self.band
        self.focus = None
        if view == "intersection":
            if inter.n == 0:
                raise ValueError("view 'intersection' needs a scenario with controlled intersections")
            self.focus = self._resolve_intersection(intersection)
            cx, cy = graph.junction_xy[inter.junction[self.focus]]
            half_w = half_h = float(zoom_radius)
            if self.W > map_h:
                half_w *= self.W / map_h
            else:
                half_h *= map_h / self.W
        else:
            pts = graph.shape_xy
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            cx, cy = (lo + hi) / 2
            span = np.maximum(hi - lo, 1.0) * 1.04 + 10.0
            half_w, half_h = span[0] / 2, span[1] / 2
        self.scale = min(self.W / (2 * half_w), map_h / (2 * half_h))  # px per m
        self.center = np.array([cx, cy], float)
        self._center_px = np.array([self.W / 2, self.band + map_h / 2])
        if vehicle_graphics == "auto":
            vehicle_graphics = "highway_env" if self.scale >= 3.0 else "simple"
        self.vehicle_graphics = vehicle_graphics
        self.surface = WorldSurface((self.W, self.H), 0, pygame.Surface((self.W, self.H)))
        self.surface.scaling = self.scale
        # highway-env draws world (x, -y) at ((x - origin_x) * scale, (-y - origin_y) * scale)
        self.surface.origin = np.array([cx - self._center_px[0] / self.scale, -cy - self._center_px[1] / self.scale])
        self.label_boxes: list = []  # network view: the placed label boxes (px), None where dropped
        self.labels_dropped = 0  # labels that fit nowhere (said on the HUD)
        self._labels = None  # network view: the intersection numbers, drawn over the vehicles
        self._background = self._draw_background()
        self._signal_geometry()
        self._sprites: list[_Sprite] = []
        self._fitted: dict = {}
        self._last_snapshot: Snapshot | None = None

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
        px = (xy[:, 0] - self.center[0]) * self.scale + self._center_px[0]
        py = self._center_px[1] - (xy[:, 1] - self.center[1]) * self.scale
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
            self._draw_intersection_labels(bg)
        return bg

    def _draw_intersection_labels(self, bg) -> None:
        """Ring every controlled intersection (on ``bg``) and number it on a layer drawn over the vehicles.

        The numbers never overlap each other or a ring (see :mod:`.labels`) and prefer spots
        off the roads, where they hide no vehicle.
        """
        pg = self._pg
        anchors = self.to_px(self.graph.junction_xy[self.inter.junction])
        r = max(4, int(self.H / 110))
        for p in anchors.tolist():
            pg.draw.circle(bg, MARKER, p, r, 2)
        road = pg.surfarray.array3d(bg).transpose(1, 0, 2)  # (H, W, 3): anything not background is road or marker
        road = np.any(road != np.array(BACKGROUND, np.uint8), axis=2)

        def covered(box):
            x0, y0, x1, y1 = (int(round(v)) for v in box)
            return float(road[max(y0, 0):y1, max(x0, 0):x1].mean()) if x1 > x0 and y1 > y0 else 0.0

        texts = [self._small.render(str(i), True, MARKER) for i in range(self.inter.n)]
        sizes = [(t.get_width() + 4, t.get_height() + 2) for t in texts]
        placed = place_labels(anchors, sizes, bounds=(2, self.band + 2, self.W - 2, self.H - 2),
                              obstacles=marker_boxes(anchors, r + 1), gap=r + 2, cost=covered)
        self.label_boxes = placed.boxes
        self.labels_dropped = len(placed.dropped)
        layer = pg.Surface((self.W, self.H), pg.SRCALPHA)
        for i, box in enumerate(placed.boxes):
            if box is None:
                continue
            x0, y0, x1, y1 = box
            if placed.leader[i]:
                near = np.clip(anchors[i], [x0, y0], [x1, y1])
                pg.draw.line(bg, MARKER, anchors[i].tolist(), near.tolist(), 1)
            pg.draw.rect(layer, (255, 255, 255, 170), (int(x0), int(y0), int(x1 - x0), int(y1 - y0)))
            layer.blit(texts[i], (int(x0) + 2, int(y0) + 1))
        self._labels = layer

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
        """The engine's state now (reads it only)."""
        snap = Snapshot.of(engine)
        last = self._last_snapshot
        if last is not None and snap.step_index == last.step_index + 1:
            self.interpolator.step(last, snap)  # learns the lanes vehicles came by (drawing state only)
        if last is None or snap.step_index != last.step_index:
            self._last_snapshot = snap
        return self.draw(self.interpolator.keyframe(snap))

    def draw(self, frame: Frame, note: str = "") -> np.ndarray:
        """An RGB frame (H x W x 3 uint8) of ``frame``; ``note`` goes on the HUD's first line."""
        pg = self._pg
        surf = self.surface
        surf.blit(self._background, (0, 0))
        self._draw_vehicles(frame)
        if self._labels is not None:
            surf.blit(self._labels, (0, 0))
        snap = frame.hud
        if snap.signals is not None and len(self._sig_links):
            states = snap.signals[self._sig_links].tolist()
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
            self._draw_overlay(frame, note)
        arr = pg.surfarray.array3d(surf)
        return np.ascontiguousarray(arr.transpose(1, 0, 2))

    def _draw_vehicles(self, frame: Frame) -> None:
        pg = self._pg
        if len(frame.xy) == 0:
            return
        px = self.to_px(frame.xy)
        vis = ((px[:, 0] > -20) & (px[:, 0] < self.W + 20) & (px[:, 1] > self.band - 20) & (px[:, 1] < self.H + 20))
        xy, heading, px = frame.xy[vis], frame.heading[vis], px[vis]
        rv, stopped, cmd, lengths = frame.is_rv[vis], frame.stopped[vis], frame.cmd[vis], frame.length[vis]
        if self.vehicle_graphics == "highway_env":
            VehicleGraphics = require("highway_env.vehicle.graphics", "rendering").VehicleGraphics

            while len(self._sprites) < len(xy):
                self._sprites.append(_Sprite())
            for k in range(len(xy)):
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
            r = max(MIN_DOT_RADIUS, int(round(1.6 * self.scale)))
            for k, (x, y) in enumerate(px.tolist()):
                base = RV_COLOR if rv[k] else HV_COLOR
                if stopped[k]:
                    pg.draw.circle(self.surface, _darken(base), (x, y), r)
                    pg.draw.circle(self.surface, (230, 0, 0), (x, y), r, 1)
                else:
                    pg.draw.circle(self.surface, base, (x, y), r)
                    pg.draw.circle(self.surface, _darken(base, 0.4), (x, y), r, 1)  # an outline: visible on grey roads
                if cmd[k] >= 0:
                    pg.draw.circle(self.surface, STOP_RING if cmd[k] == 0 else GO_RING, (x, y), r + 2, 1)

    def _draw_overlay(self, frame: Frame, note: str = "") -> None:
        pg = self._pg
        snap = frame.hud
        n_rv = int(frame.is_rv.sum())
        n_stop = int(frame.stopped.sum())
        mw, n_pass, qw = snap.mean_waiting, snap.passages, snap.queue_waiting
        mode = {"signal": "signalized", "priority": "unsignalized", "rv": "RV control"}[snap.junction_mode]
        first = f"t = {frame.time:7.1f} s   {mode}" + (f"   {note}" if note else "")
        second = f"vehicles {len(frame.xy)}  RVs {n_rv}  stopped {n_stop}"
        if self.focus is not None:
            second += f"   intersection {self.focus}: {self.inter.ids[self.focus][:28]}"
        third = (f"mean waiting {mw:5.2f} s/passage ({n_pass})" if np.isfinite(mw) else "mean waiting  -  (no passage yet)")
        third += f"   queued now: {qw:4.1f} s waited" if np.isfinite(qw) else "   queued now: none"
        pg.draw.rect(self.surface, HUD_BACKGROUND, (0, 0, self.W, self.band))
        pg.draw.line(self.surface, (170, 170, 170), (0, self.band - 1), (self.W, self.band - 1), 1)
        y = 4
        for t in (first, second, third):
            self.surface.blit(self._fit(t, self.W - 16), (8, y))
            y += self._font.get_linesize()
        x = 8
        items = [("HV", HV_COLOR), ("RV", RV_COLOR), ("stopped", _darken(HV_COLOR))]
        if snap.junction_mode == "rv":
            items += [("Stop", STOP_RING), ("Go", GO_RING)]
        box = max(8, self._small.get_height() - 4)
        for label, c in items:
            if label in ("Stop", "Go"):
                pg.draw.circle(self.surface, c, (x + box // 2, y + 2 + box // 2), box // 2, 2)
            else:
                pg.draw.rect(self.surface, c, (x, y + 2, box, box))
                if label == "stopped":
                    pg.draw.rect(self.surface, (230, 0, 0), (x, y + 2, box, box), 1)
            t = self._small.render(label, True, TEXT)
            self.surface.blit(t, (x + box + 3, y + 1))
            x += box + 3 + t.get_width() + 10
        if self.view == "network" and self.inter.n:
            more = f", {self.labels_dropped} unnumbered (no room)" if self.labels_dropped else ""
            t = self._small.render(f"(n) controlled intersection n{more}", True, MARKER)
            self.surface.blit(t, (x + 6, y + 1))

    def _fit(self, text: str, width: int):
        """``text`` rendered, cut short (with '...') to ``width`` px: a long junction id must not run off the frame."""
        key = (text, width)
        if key not in self._fitted:
            if len(self._fitted) > 64:  # the HUD's lines change once per simulated step
                self._fitted.clear()
            out = self._font.render(text, True, TEXT)
            while out.get_width() > width and len(text) > 4:
                text = text[:-4].rstrip() + "..."
                out = self._font.render(text, True, TEXT)
            self._fitted[key] = out
        return self._fitted[key]

    def close(self) -> None:
        self._sprites.clear()

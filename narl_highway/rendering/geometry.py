"""Vehicle positions from lane shapes, vectorized.

Every lane's polyline is precomputed into one flat array of cumulative arc lengths with
a per-lane key offset, so placing ``n`` vehicles is one ``searchsorted`` plus linear
interpolation: no loop over vehicles. The engine's ``pos`` is measured along the lane's
nominal length; it is rescaled to the shape's own length (they differ slightly in SUMO
nets).
"""
from __future__ import annotations

import numpy as np


class LaneGeometry:
    def __init__(self, graph):
        pts = np.asarray(graph.shape_xy, np.float64)
        ptr = np.asarray(graph.lane_shape_ptr, np.int64)
        L = len(ptr) - 1
        counts = np.diff(ptr)
        lane_of = np.repeat(np.arange(L), counts)
        seg = np.zeros(len(pts))
        if len(pts) > 1:
            d = np.hypot(*(pts[1:] - pts[:-1]).T)
            same = lane_of[1:] == lane_of[:-1]
            seg[:-1] = np.where(same, d, 0.0)  # seg[p]: length from point p to p+1 of the same lane
        csum = np.concatenate([[0.0], np.cumsum(seg)[:-1]]) if len(pts) else np.zeros(0)
        cum = csum - csum[ptr[:-1]][lane_of] if len(pts) else csum
        self.pts, self.ptr, self.seg, self.cum = pts, ptr, seg, cum
        self.shape_len = np.where(counts > 0, cum[np.maximum(ptr[1:] - 1, 0)] if len(pts) else 0.0, 0.0)
        self.lane_length = np.asarray(graph.lane_length, np.float64)
        self._big = float(self.shape_len.max(initial=0.0)) + 10.0
        self._key = lane_of * self._big + cum
        self.lane_width = 3.2  # m, SUMO's default (the lane graph does not keep widths)

    def point(self, lane: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points (n, 2) and headings (rad, counter-clockwise from east) at nominal position ``s`` on ``lane``."""
        lane = np.asarray(lane, np.int64)
        if len(lane) == 0:
            return np.zeros((0, 2)), np.zeros(0)
        scale = np.where(self.lane_length[lane] > 0, self.shape_len[lane] / np.maximum(self.lane_length[lane], 1e-9), 0.0)
        ss = np.clip(np.asarray(s, np.float64) * scale, 0.0, self.shape_len[lane])
        idx = np.searchsorted(self._key, lane * self._big + ss, side="right") - 1
        lo = self.ptr[lane]
        hi = np.maximum(self.ptr[lane + 1] - 2, lo)
        idx = np.clip(idx, lo, hi)
        nxt = np.minimum(idx + 1, self.ptr[lane + 1] - 1)
        p0, p1 = self.pts[idx], self.pts[nxt]
        seg = self.seg[idx]
        t = np.where(seg > 0, (ss - self.cum[idx]) / np.maximum(seg, 1e-12), 0.0)[:, None]
        xy = p0 + np.clip(t, 0.0, 1.0) * (p1 - p0)
        heading = np.arctan2(p1[:, 1] - p0[:, 1], p1[:, 0] - p0[:, 0])
        return xy, heading

    def vehicles(self, lane: np.ndarray, pos: np.ndarray, length: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centres (n, 2) and headings of vehicles whose front bumper is at ``pos`` on ``lane``."""
        return self.point(lane, np.maximum(np.asarray(pos) - 0.5 * np.asarray(length), 0.0))

    def lane_end(self, lane: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """End points and headings of lanes (the stop line of a normal lane)."""
        return self.point(lane, self.lane_length[np.asarray(lane, np.int64)])

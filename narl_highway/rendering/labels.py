"""Non-overlapping label placement (greedy, in pixel space), shared by the frame renderer and the map plot.

Each label is tried at 8 positions around its anchor (right, upper right, above, ...), on
rings of growing distance; on the nearest ring with any box that stays inside ``bounds``
and overlaps neither a label placed before it nor an obstacle (the markers themselves, a
HUD band), it takes the one of least ``cost`` (e.g. how much road it would hide; the
first in the order above on ties), avoiding any box nearer another anchor than its own
(it would read as that one's label). Labels are placed most-crowded first, so the ones with the least room choose
first. A label placed beyond the first ring is drawn with a leader line to its anchor; one
that fits nowhere is dropped (the caller says so). Boxes are ``(x0, y0, x1, y1)`` in
pixels, y down or up alike.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# unit directions, the preferred first: right of the anchor, then the diagonals and the rest
_DIRS = np.array([(1, 0), (1, -1), (1, 1), (0, -1), (0, 1), (-1, 0), (-1, -1), (-1, 1)], float)


@dataclass(frozen=True)
class Placement:
    boxes: list  # (x0, y0, x1, y1) per label, or None where dropped
    leader: np.ndarray  # bool per label: placed beyond the first ring (draw a leader line)

    @property
    def dropped(self) -> list[int]:
        return [i for i, b in enumerate(self.boxes) if b is None]


def overlaps(a, b, pad: float = 0.0) -> bool:
    return a[0] < b[2] + pad and b[0] < a[2] + pad and a[1] < b[3] + pad and b[1] < a[3] + pad


def place_labels(anchors, sizes, bounds, obstacles=(), gap: float = 4.0, rings: int = 4, ring_step: float | None = None,
                 pad: float = 1.0, cost=None) -> Placement:
    """Boxes for labels of ``sizes`` (w, h) near ``anchors`` (x, y), none overlapping another or an obstacle."""
    anchors = np.asarray(anchors, float).reshape(-1, 2)
    sizes = np.asarray(sizes, float).reshape(-1, 2)
    n = len(anchors)
    taken = [tuple(map(float, o)) for o in obstacles]
    step = ring_step if ring_step is not None else float(sizes[:, 1].max(initial=10.0))
    # crowding: anchors within a few label heights of each other
    if n:
        d = np.hypot(*(anchors[:, None, :] - anchors[None, :, :]).transpose(2, 0, 1))
        crowd = (d < 4 * step).sum(axis=1)
    else:
        crowd = np.zeros(0)
    order = np.lexsort((np.arange(n), -crowd))
    boxes: list = [None] * n
    leader = np.zeros(n, bool)
    x_lo, y_lo, x_hi, y_hi = map(float, bounds)
    for i in order.tolist():
        (ax, ay), (w, h) = anchors[i], sizes[i]
        for ring in range(rings):
            r = gap + ring * step
            box, best = None, math.inf
            for dx, dy in _DIRS:
                # the box's side (or corner) nearest the anchor sits r away from it
                cx = ax + dx * (r + w / 2)
                cy = ay + dy * (r + h / 2)
                cand = (cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2)
                if cand[0] < x_lo or cand[1] < y_lo or cand[2] > x_hi or cand[3] > y_hi:
                    continue
                if any(overlaps(cand, t, pad) for t in taken):
                    continue
                c = 0.0 if cost is None else float(cost(cand))
                if n > 1:
                    dist = _box_distance(cand, anchors)
                    dist[i] = np.inf
                    if dist.min() < _box_distance(cand, anchors[i:i + 1])[0]:
                        c += 1e9  # ambiguous: only if nothing else fits on this ring
                if c < best:
                    box, best = cand, c
                if c == 0.0:
                    break
            if box is not None:
                boxes[i] = box
                leader[i] = ring > 0
                taken.append(box)
                break
    return Placement(boxes, leader)


def _box_distance(box, points: np.ndarray) -> np.ndarray:
    dx = np.maximum(np.maximum(box[0] - points[:, 0], points[:, 0] - box[2]), 0.0)
    dy = np.maximum(np.maximum(box[1] - points[:, 1], points[:, 1] - box[3]), 0.0)
    return np.hypot(dx, dy)


def marker_boxes(anchors, radius: float) -> list[tuple[float, float, float, float]]:
    """Square boxes around round markers, as obstacles for the labels."""
    return [(x - radius, y - radius, x + radius, y + radius) for x, y in np.asarray(anchors, float).reshape(-1, 2)]

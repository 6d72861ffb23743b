"""The network map (``narl scenario plot``): lanes, and the controlled intersections numbered without overlaps.

The numbers are those of ``narl scenario info`` and of ``narl render --zoom``. They are
placed in pixel space by :func:`.labels.place_labels` (after the axes' layout is final,
so nothing moves afterwards), preferring spots that hide no road; a number that fits
nowhere is left off and the title says how many.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..plots import pyplot, save_png
from .geometry import LaneGeometry
from .labels import marker_boxes, place_labels

MARKER_PT = 8.0  # marker diameter, points
FONT_PT = 9.0


def network_map_figure(scenario, variant: str = "signalized"):
    """(figure, label boxes in px or None where dropped) of the map of ``scenario``."""
    plt = pyplot()
    from matplotlib.collections import LineCollection

    g, inter = scenario.lane_graph(variant), scenario.intersections(variant)
    lanes = np.flatnonzero(~g.lane_internal & g.lane_passenger)
    lo, hi = g.shape_xy.min(axis=0), g.shape_xy.max(axis=0)
    aspect = float(np.clip((hi[0] - lo[0] + 1.0) / (hi[1] - lo[1] + 1.0), 0.5, 2.0))
    fig, ax = plt.subplots(figsize=(max(5.0, 8.5 * aspect), 8.5) if aspect < 1 else (8.5, max(5.0, 8.5 / aspect)), dpi=110)
    ax.add_collection(LineCollection([g.lane_shape(ln) for ln in lanes], colors="0.55", linewidths=0.7))
    xy = g.junction_xy[inter.junction]
    ax.scatter(xy[:, 0], xy[:, 1], s=MARKER_PT ** 2, c="tab:red", edgecolors="white", linewidths=0.8, zorder=3,
               label="controlled intersection (number as in `narl scenario info`)")
    ax.autoscale()
    ax.margins(0.04)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.07), frameon=False, fontsize=FONT_PT)
    fig.canvas.draw()  # the final layout (equal aspect applied): pixel positions are fixed from here on
    ax.set_autoscale_on(False)  # the leader lines must not widen the view
    renderer = fig.canvas.get_renderer()
    to_px = ax.transData
    anchors = to_px.transform(xy) if inter.n else np.zeros((0, 2))
    texts = [ax.text(0, 0, str(i), fontsize=FONT_PT, weight="bold", ha="center", va="center", zorder=5,
                     bbox=dict(boxstyle="square,pad=0.15", fc="white", ec="none", alpha=0.85)) for i in range(inter.n)]
    sizes = []
    for t in texts:
        bb = t.get_window_extent(renderer)
        sizes.append((bb.width + 4, bb.height + 4))  # + the white plate's padding
    # roads as sample points in px (every ~10 m), to keep the numbers off them
    geo = LaneGeometry(g)
    samples = [np.linspace(0, g.lane_length[ln], max(2, int(g.lane_length[ln] / 10) + 1)) for ln in lanes]
    road_xy, _ = geo.point(np.repeat(lanes, [len(s) for s in samples]), np.concatenate(samples) if samples else np.zeros(0))
    road_px = to_px.transform(road_xy) if len(road_xy) else np.zeros((0, 2))

    def covered(box):
        x0, y0, x1, y1 = box
        return int(((road_px[:, 0] > x0) & (road_px[:, 0] < x1) & (road_px[:, 1] > y0) & (road_px[:, 1] < y1)).sum())

    bbox = ax.get_window_extent(renderer)
    r_px = MARKER_PT / 2 * fig.dpi / 72
    placed = place_labels(anchors, sizes, bounds=(bbox.x0 + 2, bbox.y0 + 2, bbox.x1 - 2, bbox.y1 - 2),
                          obstacles=marker_boxes(anchors, r_px + 1), gap=r_px + 2, cost=covered)
    inv = to_px.inverted()
    for i, (t, box) in enumerate(zip(texts, placed.boxes)):
        if box is None:
            t.remove()
            continue
        cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
        t.set_position(inv.transform((cx, cy)))
        if placed.leader[i]:
            near = np.clip(anchors[i], [box[0], box[1]], [box[2], box[3]])
            line = inv.transform(np.array([anchors[i], near]))
            ax.plot(line[:, 0], line[:, 1], color="0.25", linewidth=0.6, zorder=4)
    dropped = len(placed.dropped)
    ax.set_title(f"{scenario.name} ({variant}): {inter.n} controlled intersections"
                 + (f" ({dropped} unnumbered: no room)" if dropped else ""))
    return fig, placed.boxes


def plot_network(scenario, out: str | Path, variant: str = "signalized") -> Path:
    """Write the map of ``scenario`` as a PNG (atomically)."""
    fig, _ = network_map_figure(scenario, variant)
    return save_png(fig, out)

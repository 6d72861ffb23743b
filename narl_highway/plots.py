"""Static plots (matplotlib, headless Agg backend), and the two helpers every plot of the
project uses: :func:`pyplot` and :func:`save_png`."""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from .fileio import atomic_write_bytes


def pyplot():
    """matplotlib.pyplot on the headless Agg backend (imported on first use: slow to import)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_png(fig, path: str | Path, dpi: float | str = "figure") -> Path:
    """Write ``fig`` as a PNG atomically and close it."""
    plt = pyplot()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight", dpi=dpi)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def plot_network(scenario, out: Path, variant: str = "signalized") -> Path:
    plt = pyplot()
    from matplotlib.collections import LineCollection

    g, inter = scenario.lane_graph(variant), scenario.intersections(variant)
    segs = [g.lane_shape(lane) for lane in np.flatnonzero(~g.lane_internal & g.lane_passenger)]
    fig, ax = plt.subplots(figsize=(9, 9), dpi=120)
    ax.add_collection(LineCollection(segs, colors="0.55", linewidths=0.6))
    xy = g.junction_xy[inter.junction]
    ax.scatter(xy[:, 0], xy[:, 1], s=60, c="tab:red", zorder=3, label="controlled intersection")
    for i, (x, y) in enumerate(xy):
        ax.annotate(str(i), (x, y), xytext=(4, 4), textcoords="offset points", fontsize=8, weight="bold")
    ax.autoscale()
    ax.set_aspect("equal")
    ax.set_title(f"{scenario.name} ({variant}): {inter.n} controlled intersections")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="lower right")
    return save_png(fig, out)

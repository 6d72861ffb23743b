"""Static plots (matplotlib, headless Agg backend)."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_network(scenario, out: Path, variant: str = "signalized") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    from .fileio import atomic_write_bytes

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
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(out, buf.getvalue())
    return Path(out)

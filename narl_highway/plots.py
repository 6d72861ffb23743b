"""Static plots (matplotlib, headless Agg backend), and the two helpers every plot of the
project uses: :func:`pyplot` and :func:`save_png`."""
from __future__ import annotations

import io
from pathlib import Path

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

"""Learning curves of training runs side by side, against stored transitions.

    python -m narl_highway.agents.curves runs/single runs/batched8 --labels "B=1,B=8" --out curves.png

Each run's TensorBoard scalars ``by_transitions/episode_*`` (``narl train`` logs every
finished episode against the RV transitions stored so far) are read back with
TensorBoard's own reader and drawn as one line per run, with a rolling mean over
``--window`` episodes: episode waiting per passage and passages, so that runs with
different numbers of copies (``--num-envs``) compare at equal experience, and with fair
accounting beside the waiting. A table of the last window's means is printed.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ..plots import pyplot, save_png

PANELS = (("episode_mean_waiting", "episode waiting per passage (s)"), ("episode_passages", "episode passages"))


def read_curves(run_dir: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """tag -> (transitions, values) of a run's ``by_transitions/`` scalars."""
    from ..extras import require

    require("tensorboard", "reading training curves")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tb = Path(run_dir) / "tb"
    if not tb.is_dir():
        raise FileNotFoundError(f"no TensorBoard folder in {run_dir} (expected {tb}); is it a `narl train` run?")
    acc = EventAccumulator(str(tb), size_guidance={"scalars": 0})
    acc.Reload()
    out = {}
    for tag in acc.Tags()["scalars"]:
        if tag.startswith("by_transitions/"):
            ev = acc.Scalars(tag)
            out[tag.split("/", 1)[1]] = (np.array([e.step for e in ev], float), np.array([e.value for e in ev], float))
    if not out:
        raise ValueError(f"{run_dir} has no by_transitions/ scalars (no finished episode yet, or an older run)")
    return out


def rolling(values: np.ndarray, window: int) -> np.ndarray:
    w = max(1, min(int(window), len(values)))
    c = np.cumsum(np.insert(values, 0, 0.0))
    head = c[1:w] / np.arange(1, w)  # the first points average what there is so far
    return np.concatenate([head, (c[w:] - c[:-w]) / w])


def plot_curves(runs: dict[str, dict], out: str | Path, window: int = 5) -> Path:
    plt = pyplot()
    from matplotlib.ticker import EngFormatter
    fig, axes = plt.subplots(1, len(PANELS), figsize=(11, 4))
    for ax, (key, label) in zip(axes, PANELS):
        for name, curves in runs.items():
            if key in curves:
                x, y = curves[key]
                ax.plot(x, y, alpha=0.25)
                ax.plot(x, rolling(y, window), label=name, color=ax.lines[-1].get_color())
        ax.set_xlabel("RV transitions stored")
        ax.xaxis.set_major_formatter(EngFormatter())  # 200k, not 200000 (labels overlap otherwise)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.suptitle(f"learning curves (faint: each episode; bold: mean of {window})")
    return save_png(fig, out)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", help="narl train run folders")
    p.add_argument("--labels", default=None, help="comma-separated names, one per run (default: folder names)")
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--window", type=int, default=5, help="episodes in the rolling mean")
    a = p.parse_args(argv)
    labels = a.labels.split(",") if a.labels else [Path(r).name for r in a.runs]
    if len(labels) != len(a.runs):
        p.error(f"--labels has {len(labels)} names for {len(a.runs)} runs")
    try:
        runs = {name: read_curves(r) for name, r in zip(labels, a.runs)}
    except (FileNotFoundError, ValueError) as exc:
        p.error(str(exc))
    path = plot_curves(runs, a.out, a.window)
    for name, c in runs.items():
        cells = [f"{name}: {len(c[PANELS[0][0]][0])} episodes to {int(c[PANELS[0][0]][0][-1])} transitions"]
        cells += [f"{k} {np.mean(c[k][1][-a.window:]):.2f}" for k, _ in PANELS if k in c]
        print(", ".join(cells))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

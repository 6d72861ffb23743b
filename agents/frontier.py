"""The frontier of evaluated controllers: waiting against passages and against collisions.

    python -m narl_highway.agents.frontier runs/heldout-light runs/heldout-sumo runs/rv-sweep \\
        --out docs/frontier

Reads results folders of ``narl evaluate``, ``agents.sweep`` and ``agents.tune`` (each
``results.csv`` beside its ``settings.json``; the first folder's scenario, or a partly
signalized version of it made by ``narl scenario keep-signals``, whose methods become
``METHOD@SCENARIO`` points), makes every (method, RV share, zone length) a point, the
mean over its seeds, and draws one figure per backend,
``<out>_<backend>.png``: mean waiting per passage against passages and against hard
collisions. HV-Signalized (the target) and always-Go (the rule to beat) are marked.
Prints the points as a markdown table. No point is better than another on waiting
alone: a controller that lets fewer vehicles through waits less (fair accounting).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ..engine.config import DEFAULT_CONTROL_ZONE_LENGTH
from ..plots import pyplot, save_png
from ..results_folder import folder_settings, read_results_csv
from .evaluate import BASELINES, COLUMNS, LABELS

MARKED = {"hv_signalized": ("*", "black", 180), "always_go": ("s", "tab:red", 70)}


def _parse(r: dict) -> None:
    r["seed"] = int(r["seed"])
    for k in COLUMNS:
        r[k] = float(r[k])
    for k in ("rv_rate", "zone"):
        if k in r:
            r[k] = float(r[k])


#: what must agree between folders for their points to be compared (rv_rate and zone are per point)
SAME = ("duration", "measure_last", "demand_scale", "engine_revision")
SCENARIO_MARK = "@"  # a point of a partly signalized scenario: METHOD@SCENARIO


def read_folder(folder: str | Path) -> list[dict]:
    """The runs of one results folder, each with ``rv_rate`` and ``zone`` (an evaluate
    folder records its RV share in settings.json, and its HV baselines have none; it and a
    tune folder without a zone column ran at the default zone)."""
    folder = Path(folder)
    settings = folder_settings(folder)
    rows = read_results_csv(folder / "results.csv", ("method", "seed", "backend", *COLUMNS), _parse)
    for r in rows:
        if "rv_rate" not in r:
            r["rv_rate"] = 0.0 if r["method"] in BASELINES else float(settings.get("rv_rate", 0.6))
        r.setdefault("zone", float(DEFAULT_CONTROL_ZONE_LENGTH))
    return [{k: r[k] for k in ("method", "seed", "backend", "rv_rate", "zone", *COLUMNS)} for r in rows]


def read_folders(folders) -> list[dict]:
    """The runs of several folders; a run found twice (same method, seed, backend, RV
    share, zone) is kept once, from the first folder. Folders made under other settings
    (another engine revision, window, demand) are refused: their points do not compare."""
    seen, out = set(), []
    first = None
    for f in folders:
        settings = folder_settings(f)
        mine = {k: settings.get(k, 1.0 if k == "demand_scale" else None) for k in SAME}
        scen = settings.get("scenario")
        first = first or (f, mine, scen)
        diff = [k for k in SAME if mine[k] != first[1][k]]
        if diff:
            raise ValueError(f"{f} was made with other settings than {first[0]} ({', '.join(diff)}); "
                             "their points do not compare")
        other = scen != first[2]
        if other and _kept_signals_source(scen) != first[2]:
            raise ValueError(f"{f} was made on scenario {scen!r}, {first[0]} on {first[2]!r}; their points compare "
                             "only where one is a partly signalized version of the other (narl scenario keep-signals)")
        for r in read_folder(f):
            if other:  # the same signalized variant: its HV-Signalized runs are the source's
                if r["method"] == "hv_signalized":
                    continue
                r["method"] = f"{r['method']}{SCENARIO_MARK}{scen}"
            key = (r["method"], r["seed"], r["backend"], r["rv_rate"], r["zone"])
            if key not in seen:
                seen.add(key)
                out.append(r)
    return out


def _scenario_metadata(scenario) -> dict:
    """A results folder's scenario's scenario.json (``{}`` where it cannot be loaded)."""
    from ..scenario import ScenarioError, load_scenario

    try:
        return load_scenario(scenario).metadata
    except (ScenarioError, TypeError):
        return {}


def _kept_signals_source(scenario) -> str | None:
    return _scenario_metadata(scenario).get("keep_signals", {}).get("source")


def _kept_count(scenario) -> int | None:
    return len(_scenario_metadata(scenario).get("kept_signals", [])) or None


def frontier_points(rows: list[dict]) -> list[dict]:
    """One point per (backend, method, RV share, zone): the means over its seeds."""
    groups = sorted({(r["backend"], r["method"], r["rv_rate"], r["zone"]) for r in rows})
    out = []
    for backend, method, rate, zone in groups:
        mine = [r for r in rows if (r["backend"], r["method"], r["rv_rate"], r["zone"]) == (backend, method, rate, zone)]
        out.append({"backend": backend, "method": method, "rv_rate": rate, "zone": zone, "seeds": len(mine),
                    **{k: float(np.mean([r[k] for r in mine])) for k in COLUMNS}})
    return out


def point_label(p: dict, zones: set, most_seeds: int = 0) -> str:
    method, _, scen = p["method"].partition(SCENARIO_MARK)
    name = LABELS.get(method, method.replace("_", " ").capitalize()).replace(" (60% RV)", "")
    if method not in BASELINES:
        name += f" {p['rv_rate']:.0%}"
    if scen:
        n = _kept_count(scen)
        # several partly signalized versions on one plot: their points must not share a name
        name += f", {n} signal{'s' if n != 1 else ''} kept" if n is not None else f", kept signals ({scen})"
    if len(zones) > 1:
        name += f", {p['zone']:g} m"
    if p["seeds"] < most_seeds:  # a mean over fewer seeds than the others: say so on the plot
        name += f" (n={p['seeds']})"
    return name


def points_table(points: list[dict]) -> str:
    lines = ["| backend | point | seeds | waiting s | passages | arrived | ins. queue | TTS veh-h | conflicts | "
             "collisions | forced |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    zones = {p["zone"] for p in points}
    for p in points:
        lines.append(f"| {p['backend']} | {point_label(p, zones)} | {p['seeds']} | {p['mean_waiting']:.2f} | "
                     f"{p['passages']:,.0f} | {p['arrived']:,.0f} | {p['insertion_queue']:,.0f} | "
                     f"{p['total_time_spent_h']:.1f} | {p['conflicts_controlled']:,.0f} | {p['collisions']:.1f} | "
                     f"{p['forced_commits']:,.0f} |")
    return "\n".join(lines) + "\n"


def plot_frontier(points: list[dict], path: str | Path, title: str) -> Path:
    """Waiting against passages and against collisions, every point of one backend; one
    colour per method, its RV shares joined in order (thin line)."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.5))
    zones = {p["zone"] for p in points}
    most = max(p["seeds"] for p in points)
    methods = sorted({p["method"] for p in points})
    from matplotlib.colors import to_hex

    cycle = [c for c in plt.rcParams["axes.prop_cycle"].by_key()["color"] if to_hex(c) != "#d62728"]  # always-Go's
    others = [m for m in methods if m not in MARKED]
    colors = {m: MARKED[m][1] if m in MARKED else cycle[others.index(m) % len(cycle)] for m in methods}
    for ax, (key, label) in zip(axes, (("passages", "passages in window"), ("collisions", "hard collisions per run"))):
        for m in methods:
            for zone in sorted(zones):
                line = sorted((p for p in points if p["method"] == m and p["zone"] == zone), key=lambda p: p["rv_rate"])
                if len(line) > 1:
                    ax.plot([p[key] for p in line], [p["mean_waiting"] for p in line], color=colors[m], lw=0.7,
                            alpha=0.5)
        for p in points:
            marker, _, size = MARKED.get(p["method"], ("o", None, 30))
            ax.scatter([p[key]], [p["mean_waiting"]], marker=marker, color=colors[p["method"]], s=size, zorder=3)
            ax.annotate(point_label(p, zones, most), (p[key], p["mean_waiting"]), fontsize=7, xytext=(3, 3),
                        textcoords="offset points")
        xs = [p[key] for p in points]
        if key == "collisions" and xs and max(xs) > 20 * max(min(xs), 1.0):
            # 100 % always-Go has 10-20x the others' collisions; labelled ticks on both parts
            from matplotlib import ticker

            ax.set_xscale("symlog", linthresh=10)
            ax.xaxis.set_major_locator(ticker.SymmetricalLogLocator(base=10, linthresh=10, subs=(1.0, 2.0, 5.0)))
            ax.xaxis.set_major_formatter(ticker.ScalarFormatter())
        ax.set_xlabel(label)
        ax.set_ylabel("mean waiting per passage (s)")
        ax.grid(alpha=0.3)
    fig.suptitle(title + "\nbetter: lower and to the right (passages), lower and to the left (collisions); "
                 "star HV-Signalized, square always-Go", fontsize=10)
    return save_png(fig, path, dpi=110)


def frontier(folders, out: str | Path) -> dict:
    """Read ``folders``, write ``<out>_<backend>.png`` per backend; returns the points, the
    table and the PNG paths."""
    if not folders:
        raise ValueError("no results folder given")
    points = frontier_points(read_folders(folders))
    if not points:
        raise ValueError(f"no runs in {', '.join(map(str, folders))}")
    out = Path(out)
    pngs = []
    for backend in sorted({p["backend"] for p in points}):
        mine = [p for p in points if p["backend"] == backend]
        n = sorted({p["seeds"] for p in mine})
        seeds = f"{n[0]} seeds" if len(n) == 1 else f"{n[0]}-{n[-1]} seeds per point"
        pngs.append(plot_frontier(mine, out.with_name(f"{out.name}_{backend}.png"), f"{backend}: {seeds}"))
    return {"points": points, "table": points_table(points), "pngs": [str(p) for p in pngs]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m narl_highway.agents.frontier", description=__doc__.split("\n\n")[0])
    p.add_argument("folders", nargs="+", help="results folders of narl evaluate, agents.sweep or agents.tune")
    p.add_argument("--out", default="runs/frontier", help="PNG path prefix: <out>_<backend>.png")
    a = p.parse_args(argv)
    try:
        r = frontier(a.folders, a.out)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(r["table"])
    print("plots " + ", ".join(r["pngs"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())

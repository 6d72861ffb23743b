"""Tune a plug-in controller's constructor parameters on dev seeds, against the baselines.

    python -m narl_highway.agents.tune --controller examples/gap_reservation.py:GapReservation \\
        --grid "threshold=10,20,30;default=go,rules" --first-seed 100 --runs 10

Every combination of the grid is a variant (the class built with those keyword
arguments), run on every seed beside the baselines (``--baselines``), with
``narl evaluate``'s window and columns; optionally at another control-zone length.
Writes ``results.csv`` (resumable; ``settings.json`` refuses other settings),
``tune_<backend>.md`` (the means, and every variant against every baseline paired by
seed) and ``frontier_<backend>.png`` (waiting against passages and against collisions,
every variant and baseline a point). Choose on dev seeds (100-109 in docs/results.md),
report on held-out ones.
"""
from __future__ import annotations

import argparse
import functools
import itertools
import sys
from pathlib import Path

import numpy as np

from ..controllers import Resolved, resolve_controller, run_episode
from ..engine.config import DEFAULT_CONTROL_ZONE_LENGTH
from ..fileio import atomic_write_csv, atomic_write_text
from ..plots import pyplot, save_png
from ..results_folder import check_settings, read_results_csv
from .evaluate import COLUMNS, LABELS
from .paired import comparison_pairs, paired_table

FIELDS = ("method", "seed", "backend", "zone", *COLUMNS)


def parse_grid(text: str) -> list[dict]:
    """``"a=1,2;b=x"`` -> [{a: 1, b: 'x'}, {a: 2, b: 'x'}] (numbers where they parse)."""
    axes = []
    for part in (p.strip() for p in text.split(";")):
        if not part:
            continue
        if "=" not in part:
            raise ValueError(f"--grid takes NAME=V1,V2;NAME2=..., got {part!r}")
        name, values = (x.strip() for x in part.split("=", 1))
        vals = [v.strip() for v in values.split(",") if v.strip()]
        if not name.isidentifier() or not vals:
            raise ValueError(f"--grid: {part!r} needs a parameter name and at least one value")
        axes.append([(name, _value(v)) for v in vals])
    return [dict(c) for c in itertools.product(*axes)] if axes else [{}]


def _value(text: str):
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def variant_label(base: str, kwargs: dict) -> str:
    def part(k, v):
        if isinstance(v, bool):
            return f"_{k}" if v else f"_no{k}"
        return f"_{k}{v:g}" if isinstance(v, (int, float)) else f"_{v}"

    return base + "".join(part(k, v) for k, v in kwargs.items())


def variants(spec: str, grid: list[dict], base: str) -> dict[str, Resolved]:
    res = resolve_controller(spec, name=base)
    if res.factory is None:
        raise ValueError(f"--controller {spec} is not a class: there are no parameters to tune")
    out = {}
    for kw in grid:
        label = variant_label(base, kw)
        try:
            res.factory(**kw)  # a wrong parameter name or value: an error before any run
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{spec} with {kw}: {exc}") from None
        out[label] = Resolved(label, f"{spec}{kw}", "rv", factory=functools.partial(res.factory, **kw), path=res.path)
    return out


def _parse(r: dict) -> None:
    r["seed"] = int(r["seed"])
    for k in ("zone", *COLUMNS):
        r[k] = float(r[k])


def tune(scenario: str, spec: str, grid: list[dict], baselines: list[str], seeds: range, out_dir: str,
         backend: str = "light", zone: float = DEFAULT_CONTROL_ZONE_LENGTH, duration: float = 1500.0,
         measure_last: float = 1000.0, rv_rate: float = 0.6, base: str = "rule", progress: bool = True) -> dict:
    from tqdm import tqdm

    from .evaluate import EvalArgs, plugin_digests

    methods = {b: resolve_controller(b) for b in baselines}
    methods.update(variants(spec, grid, base))
    out = Path(out_dir)
    check_settings(out, {"scenario": scenario, "duration": duration, "measure_last": measure_last, "rv_rate": rv_rate,
                         "checkpoints": plugin_digests(EvalArgs(methods=(base,), plugins={base: spec}))})
    csv_path = out / "results.csv"
    rows = read_results_csv(csv_path, FIELDS, _parse)
    done = {(r["method"], r["seed"], r["backend"], r["zone"]) for r in rows}
    todo = [(m, s) for m in methods for s in seeds if (m, s, backend, float(zone)) not in done]
    for m, s in tqdm(todo, desc="tune", disable=not progress):
        res = methods[m]
        summary = run_episode(scenario, res, backend=backend, seed=s, duration=duration,
                              measure_start=duration - measure_last, rv_rate=rv_rate if res.answers_rvs else 0.0,
                              control_zone_length=zone).metrics
        rows.append({"method": m, "seed": s, "backend": backend, "zone": float(zone),
                     **{k: float(summary[k]) for k in COLUMNS}})
        atomic_write_csv(csv_path, FIELDS, ([r[k] for k in FIELDS] for r in rows))
    # every variant tuned in this folder before (another grid, another plug-in) joins the table and frontier
    rows = [r for r in rows if r["seed"] in seeds and r["backend"] == backend and r["zone"] == float(zone)]
    names = list(methods) + sorted({r["method"] for r in rows} - set(methods))
    text = (f"Scenario `{scenario}`, backend `{backend}`, seeds {seeds.start}-{seeds.stop - 1}, zone {zone:g} m, "
            f"RV share {rv_rate:.0%}; mean per run.\n\n" + means_table(rows, names) + "\n"
            + paired_table(rows, comparison_pairs(names, tuple(baselines)), LABELS))
    tag = f"{backend}" + ("" if zone == DEFAULT_CONTROL_ZONE_LENGTH else f"_zone{zone:g}")
    atomic_write_text(out / f"tune_{tag}.md", text)
    plot = out / f"frontier_{tag}.png"
    plot_frontier(rows, names, baselines, plot, f"{scenario} ({backend}, zone {zone:g} m, seeds {seeds.start}-"
                                                f"{seeds.stop - 1})")
    return {"table": text, "csv": str(csv_path), "plot": str(plot), "rows": rows}


def means_table(rows: list[dict], names: list[str]) -> str:
    from .sweep import SHOWN

    lines = ["| method | " + " | ".join(lbl for _, lbl, _ in SHOWN) + " |", "|---|" + "---|" * len(SHOWN)]
    for m in names:
        mine = [r for r in rows if r["method"] == m]
        if mine:
            lines.append(f"| {LABELS.get(m, m)} | " + " | ".join(fmt.format(np.mean([r[k] for r in mine]))
                                                             for k, _, fmt in SHOWN) + " |")
    return "\n".join(lines) + "\n"


def plot_frontier(rows: list[dict], names: list[str], baselines: list[str], path: Path, title: str) -> None:
    """Waiting against passages and against collisions: every variant and baseline a point."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    for ax, (key, label) in zip(axes, (("passages", "passages in window"), ("collisions", "hard collisions per run"))):
        for m in names:
            mine = [r for r in rows if r["method"] == m]
            if not mine:
                continue
            x, y = np.mean([r[key] for r in mine]), np.mean([r["mean_waiting"] for r in mine])
            base = m in baselines
            ax.scatter([x], [y], marker="s" if base else "o", s=60 if base else 30, color="k" if base else None)
            ax.annotate(LABELS.get(m, m), (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
        ax.set_xlabel(label)
        ax.set_ylabel("mean waiting per passage (s)")
        ax.grid(alpha=0.3)
    fig.suptitle(title + ": better is lower and to the right (passages), lower and to the left (collisions)")
    save_png(fig, path, dpi=110)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m narl_highway.agents.tune", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="colorado_springs")
    p.add_argument("--backend", default="light", choices=("light", "sumo"))
    p.add_argument("--controller", required=True, help="a plug-in class: path/to/file.py:Name or module:Name")
    p.add_argument("--name", default=None, help="the variants' label prefix (default: the class name)")
    p.add_argument("--grid", default="", help='constructor keyword arguments, e.g. "threshold=10,20;default=go"')
    p.add_argument("--baselines", default="hv_signalized,fcfs,always_go")
    p.add_argument("--first-seed", type=int, default=100)
    p.add_argument("--runs", type=int, default=10)
    p.add_argument("--zone-length", type=float, default=DEFAULT_CONTROL_ZONE_LENGTH)
    p.add_argument("--duration", type=float, default=1500.0)
    p.add_argument("--measure-last", type=float, default=1000.0)
    p.add_argument("--rv-rate", type=float, default=0.6)
    p.add_argument("--out-dir", default="runs/tune")
    a = p.parse_args(argv)
    try:
        if a.runs < 1 or a.first_seed < 0:
            raise ValueError(f"--runs must be >= 1 and --first-seed >= 0, got {a.runs} and {a.first_seed}")
        base = a.name or a.controller.rsplit(":", 1)[-1]
        r = tune(a.scenario, a.controller, parse_grid(a.grid), [b for b in a.baselines.split(",") if b.strip()],
                 range(a.first_seed, a.first_seed + a.runs), a.out_dir, backend=a.backend, zone=a.zone_length,
                 duration=a.duration, measure_last=a.measure_last, rv_rate=a.rv_rate, base=base)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(r["table"])
    print(f"results {r['csv']}; frontier {r['plot']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

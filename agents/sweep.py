"""Sweeps of ``narl evaluate``'s protocol over the RV share and the control-zone length.

    python -m narl_highway.agents.sweep --rv-rates 0.2,0.4,0.6,0.8,1.0 --runs 10 \\
        --methods hv_signalized,fcfs,always_go,gap=examples/gap_reservation.py:GapReservation
    python -m narl_highway.agents.sweep --methods hv_signalized,always_go,narl \\
        --checkpoint narl=checkpoints/colorado_narl.pt --rv-rates 0.2,0.4,0.6,0.8,1.0

Every method runs on every seed at every point (RV share x zone length), with the same
window and fair-accounting columns as ``narl evaluate``. An HV baseline has no RVs, so
it runs once per zone length (the RV share does not change its run) and is drawn as a
reference line. The zone length changes what is measured (waiting counts inside the
zone), so every method, the baselines too, is run at every zone length, and rows are
compared within a zone length only. Writes ``results.csv`` (resumable, one run at a
time; ``settings.json`` refuses other settings), ``sweep_<backend>.md`` (the table and
each RV method against the reference, paired by seed) and ``sweep_<backend>.png``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ..controllers import parse_checkpoint_options
from ..engine.config import DEFAULT_CONTROL_ZONE_LENGTH
from ..fileio import atomic_write_csv, atomic_write_text
from ..plots import pyplot, save_png
from ..results_folder import ENGINE_REVISION, check_settings, read_results_csv
from .evaluate import COLUMNS, LABELS, EvalArgs, controller_digests, method_controller, parse_methods
from .paired import by_seed, paired_difference

KEYS = ("method", "seed", "backend", "rv_rate", "zone")
SHOWN = (("mean_waiting", "waiting s", "{:.2f}"), ("passages", "passages", "{:.0f}"), ("arrived", "arrived", "{:.0f}"),
         ("insertion_queue", "ins. queue", "{:.0f}"), ("total_time_spent_h", "TTS veh-h", "{:.1f}"),
         ("conflicts_controlled", "conflicts", "{:.0f}"), ("collisions", "collisions", "{:.1f}"),
         ("forced_commits", "forced", "{:.0f}"))


def _floats(text: str, what: str) -> list[float]:
    try:
        values = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"--{what} takes comma-separated numbers, got {text!r}") from None
    if not values:
        raise ValueError(f"--{what} is empty")
    return values


def points(args: EvalArgs, rv_rates, zones) -> list[tuple[str, float, float, int]]:
    """(method, rv_rate, zone, seed) of every run: an HV baseline at rv_rate 0 once per zone."""
    seeds = range(args.first_seed, args.first_seed + args.runs)
    out = []
    for zone in zones:
        for m in args.methods:
            rates = [0.0] if not method_controller(args, m).answers_rvs else rv_rates
            out += [(m, float(r), float(zone), s) for r in rates for s in seeds]
    return out


def run_point(args: EvalArgs, method: str, rv_rate: float, zone: float, seed: int) -> dict:
    from ..controllers import run_episode

    res = method_controller(args, method)
    summary = run_episode(args.scenario, res, backend=args.backend, seed=seed, duration=args.duration,
                          measure_start=args.duration - args.measure_last, rv_rate=rv_rate,
                          demand_scale=args.demand_scale, control_zone_length=zone).metrics
    return {"method": method, "seed": seed, "backend": args.backend, "rv_rate": rv_rate, "zone": zone,
            **{k: float(summary[k]) for k in COLUMNS}}


def _parse(r: dict) -> None:
    r["seed"] = int(r["seed"])
    for k in ("rv_rate", "zone", *COLUMNS):
        r[k] = float(r[k])


def read_included(folder: str | Path, settings: dict) -> list[dict]:
    """The rows of another sweep folder, or of a ``narl evaluate`` folder (its RV share and
    the default zone), made with the same settings (a sweep split over processes, or the
    runs of a table of record that the sweep need not make again)."""
    import json

    from .frontier import read_folder

    folder = Path(folder)
    path = folder / "settings.json"
    if not path.is_file():
        raise FileNotFoundError(f"--include {folder}: no settings.json there (not a sweep folder)")
    theirs = json.loads(path.read_text())
    diff = [k for k in settings if k != "checkpoints" and theirs.get(k) != settings[k]]
    if diff:
        raise ValueError(f"--include {folder} was made with other settings ({', '.join(diff)})")
    return read_folder(folder)


def sweep(args: EvalArgs, rv_rates, zones, reference: str = "hv_signalized", progress: bool = True,
          include=()) -> dict:
    from tqdm import tqdm

    args.validate()
    for r in rv_rates:
        if not 0 < r <= 1:
            raise ValueError(f"--rv-rates must be in (0, 1], got {r:g}")
    for z in zones:
        if not 0 < z <= 500:
            raise ValueError(f"--zone-lengths must be in (0, 500] m, got {z:g}")
    if reference not in args.methods:
        raise ValueError(f"reference method {reference!r} is not among --methods ({', '.join(args.methods)})")
    out = Path(args.out_dir)
    csv_path = out / "results.csv"
    # rv_rate and zone are per row: one folder takes more of them later (resumable)
    settings = {"scenario": args.scenario, "duration": args.duration, "measure_last": args.measure_last,
                "demand_scale": args.demand_scale, "checkpoints": controller_digests(args)}
    others = [r for f in include for r in read_included(f, {**settings, "engine_revision": ENGINE_REVISION})]
    check_settings(out, settings)
    rows = read_results_csv(csv_path, (*KEYS, *COLUMNS), _parse)
    done = {tuple(r[k] for k in KEYS) for r in rows + others}  # an included run is not made again
    todo = [p for p in points(args, rv_rates, zones) if (p[0], p[3], args.backend, p[1], p[2]) not in done]
    fields = [*KEYS, *COLUMNS]
    for method, rate, zone, seed in tqdm(todo, desc="sweep", disable=not progress):
        rows.append(run_point(args, method, rate, zone, seed))
        atomic_write_csv(csv_path, fields, ([r[k] for k in fields] for r in rows))
    wanted = set(points(args, rv_rates, zones))
    have = {tuple(r[k] for k in KEYS) for r in rows}
    rows = rows + [r for r in others if tuple(r[k] for k in KEYS) not in have]
    wanted |= {(r["method"], r["rv_rate"], r["zone"], r["seed"]) for r in others}
    rows = [r for r in rows if r["backend"] == args.backend and (r["method"], r["rv_rate"], r["zone"], r["seed"]) in wanted]
    table = sweep_table(rows, args, reference)
    atomic_write_text(out / f"sweep_{args.backend}.md", table)
    plot = out / f"sweep_{args.backend}.png"
    plot_sweep(rows, args, reference, plot)
    return {"table": table, "csv": str(csv_path), "plot": str(plot)}


def _label(method: str) -> str:
    """The table label without the evaluate table's fixed RV share (it varies here)."""
    return LABELS.get(method, method).replace(" (60% RV)", "")


def _groups(rows):
    return sorted({(r["method"], r["rv_rate"], r["zone"]) for r in rows},
                  key=lambda g: (g[2], list(LABELS).index(g[0]) if g[0] in LABELS else len(LABELS), g[0], g[1]))


def sweep_table(rows: list[dict], args: EvalArgs, reference: str) -> str:
    n_seeds = len({r["seed"] for r in rows})
    lines = [f"Scenario `{args.scenario}`, backend `{args.backend}`, seeds {args.first_seed}-"
             f"{args.first_seed + args.runs - 1} ({n_seeds} with results) x {args.duration:g} s, waiting over the last "
             f"{args.measure_last:g} s; mean per run. `vs ref` is the method − {_label(reference)} "
             "(same seeds, same zone length) paired by seed: mean [95 % Student-t interval], tie where it holds 0.", "",
             "| method | RV share | zone m | " + " | ".join(lbl for _, lbl, _ in SHOWN)
             + " | waiting vs ref | passages vs ref |", "|---|---|---|" + "---|" * (len(SHOWN) + 2)]
    for m, rate, zone in _groups(rows):
        mine = [r for r in rows if (r["method"], r["rv_rate"], r["zone"]) == (m, rate, zone)]
        ref = [r for r in rows if r["method"] == reference and r["zone"] == zone]
        cells = [_label(m), f"{rate:.0%}", f"{zone:g}"]
        cells += [fmt.format(np.mean([r[k] for r in mine])) for k, _, fmt in SHOWN]
        for k, fmt in (("mean_waiting", "{:+.2f}"), ("passages", "{:+.0f}")):
            cells.append("" if m == reference else paired_difference(by_seed(mine, m, k), by_seed(ref, reference, k))
                         .cell(fmt))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_sweep(rows: list[dict], args: EvalArgs, reference: str, path: Path) -> None:
    """Waiting and passages against the RV share, one line per RV method and zone length;
    the HV baselines as horizontal lines."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for ax, (key, label) in zip(axes, (("mean_waiting", "mean waiting per passage (s)"),
                                       ("passages", "passages in window"))):
        series = sorted({(r["method"], r["zone"]) for r in rows})
        for m, zone in series:
            mine = [r for r in rows if r["method"] == m and r["zone"] == zone]
            rates = sorted({r["rv_rate"] for r in mine})
            mean = [np.mean([r[key] for r in mine if r["rv_rate"] == x]) for x in rates]
            sd = [np.std([r[key] for r in mine if r["rv_rate"] == x]) for x in rates]
            name = _label(m) + ("" if len({r["zone"] for r in rows}) == 1 else f", {zone:g} m")
            if rates == [0.0]:  # an HV baseline: no RVs, the same at every share
                style = "-" if m == reference else ":"
                ax.axhline(mean[0], color="k" if m == reference else "grey", ls=style, label=name)
                continue
            ax.errorbar(rates, mean, yerr=sd, marker="o", capsize=3, label=name)
        ax.set_xlabel("RV share")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{args.scenario} ({args.backend}): RV penetration, mean ± std over seeds")
    save_png(fig, path, dpi=110)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m narl_highway.agents.sweep", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="colorado_springs")
    p.add_argument("--backend", default="light", choices=("light", "sumo"))
    p.add_argument("--methods", default="hv_signalized,fcfs,always_go",
                   help="as narl evaluate --methods (NAME=SPEC for plug-ins)")
    p.add_argument("--rv-rates", default="0.6")
    p.add_argument("--zone-lengths", default=f"{DEFAULT_CONTROL_ZONE_LENGTH:g}")
    p.add_argument("--reference", default="hv_signalized")
    p.add_argument("--runs", type=int, default=10)
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=1500.0)
    p.add_argument("--measure-last", type=float, default=1000.0)
    p.add_argument("--demand-scale", type=float, default=1.0)
    p.add_argument("--out-dir", default="runs/sweep")
    p.add_argument("--checkpoint", action="append", default=[], metavar="METHOD=PATH",
                   help="as narl evaluate --checkpoint: a trained policy for local_rl or narl; repeatable")
    p.add_argument("--include", action="append", default=[],
                   help="another sweep or narl evaluate folder (same settings) whose runs join the table "
                        "and plot and are not made again; repeatable")
    a = p.parse_args(argv)
    try:
        methods, plugins = parse_methods(a.methods)
        args = EvalArgs(scenario=a.scenario, backend=a.backend, methods=methods, plugins=plugins, runs=a.runs,
                        checkpoints=parse_checkpoint_options(a.checkpoint),
                        first_seed=a.first_seed, duration=a.duration, measure_last=a.measure_last,
                        demand_scale=a.demand_scale, out_dir=a.out_dir)
        r = sweep(args, _floats(a.rv_rates, "rv-rates"), _floats(a.zone_lengths, "zone-lengths"), a.reference,
                  include=a.include)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(r["table"])
    print(f"results {r['csv']}; plot {r['plot']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

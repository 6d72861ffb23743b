"""The report of ``narl validate``: ``report.md``, ``waiting.png`` and ``per_intersection.png``.

Written from the rows of the requested points (:mod:`.sweep`) and their statistics
(:mod:`.agreement`). While any point is missing the report is titled INCOMPLETE, lists
the missing points with their errors, and evaluates no target.
"""
from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np

from narl_highway.fileio import atomic_write_text
from narl_highway.plots import pyplot, save_png

from .agreement import (AGREEMENT_METRICS, HV_FACTOR_TARGET, PAIR_CONFIDENCE, SPEARMAN_TARGET, aggregate, agreement,
                        controller_pairs, finite_pairs, pair_summary, ratio, seed_set_reproducibility)
from .sweep import BACKENDS, ValidateArgs, label, missing_points

__all__ = ["LABELS", "write_report", "plot_waiting", "plot_scatter"]

LABELS = {"hv_signalized": "HV-Signalized", "hv_unsignalized": "HV-Unsignalized", "fcfs": "FCFS",
          "always_go": "Always-Go", "local_rl": "Local-RL", "narl": "NARL"}


def _f(v, fmt="{:.2f}") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return fmt.format(v)


def _yes(b: bool) -> str:
    return "**yes**" if b else "**NO**"


def _label_m(m: str) -> str:
    return LABELS.get(m, m)


def write_report(args: ValidateArgs, rows: Sequence[dict]) -> dict:
    """``report.md`` and the two PNGs in ``args.out_dir`` from the rows of the requested
    points; INCOMPLETE (no targets evaluated) while any point is missing."""
    from narl_highway.scenario import load_scenario

    out = Path(args.out_dir)
    points = args.points()
    missing = missing_points(args, rows)
    complete = not missing
    agg = aggregate(rows, args)
    ag = agreement(agg, args.methods, args.scales)
    try:
        inter_ids = list(load_scenario(args.scenario).intersections("signalized").ids)
    except Exception:  # noqa: BLE001 -- the report does not need the ids
        inter_ids = []

    L = _header(args, agg, missing, len(points))
    if complete:
        L += _targets_section(ag)
    L += _agreement_section(args, ag, complete)
    if complete:
        L += _pairs_section(controller_pairs(rows, args), len(args.seeds))
        L += _reproducibility_section(seed_set_reproducibility(rows, args), args.scales)
    L += _per_point_section(args, agg, complete)
    L += _per_intersection_section(agg, ag["points"], inter_ids)
    L += ["", "Plots: `waiting.png` (waiting per controller and scale, both backends), `per_intersection.png` "
          "(per-intersection waiting, light vs SUMO, y = x).", ""]
    report_path = atomic_write_text(out / "report.md", "\n".join(L))
    note = None if complete else f"INCOMPLETE: {len(missing)} of {len(points)} runs missing"
    plots = [plot_waiting(agg, args, out / "waiting.png", note), plot_scatter(ag, agg, args, out / "per_intersection.png", note)]
    return {"complete": complete, "missing": [(label(p), reason) for p, reason in missing], "report": str(report_path),
            "plots": [str(p) for p in plots], "agreement": ag, "aggregate": agg, "text": "\n".join(L)}


def _header(args: ValidateArgs, agg: dict, missing: list, n_points: int) -> list[str]:
    """The title (INCOMPLETE with the missing points), and what was run."""
    versions = sorted({v for cell in agg.values() for d in cell.values() for v in d.get("sumo_version", [])})
    L: list[str] = []
    if not missing:
        L.append(f"# Cross-check light vs SUMO: `{args.scenario}`")
    else:
        L += [f"# INCOMPLETE cross-check light vs SUMO: `{args.scenario}`", "",
              f"**INCOMPLETE: {len(missing)} of {n_points} runs are missing. This is not a validation result; "
              "no target is evaluated.** Rerun the same command to retry the missing points (finished points are "
              "kept).", "", "| missing point (controller, scale, seed, backend) | reason |", "|---|---|"]
        L += [f"| {_label_m(c)}, x{sc:g}, seed {s}, {b} | {reason.replace('|', '/')[:300]} |"
              for (c, sc, s, b), reason in missing]
    L += ["", f"Same departures on both backends per (controller, scale, seed): seeds {', '.join(map(str, args.seeds))}; "
          f"{args.duration:g} s simulated, metrics over the last {args.measure_last:g} s "
          f"(t = {args.measure_start:g}-{args.duration:g} s); RV controllers at {args.rv_rate:.0%} RVs, HV-only "
          f"controllers at 0 %; demand scales {', '.join(f'{s:g}' for s in args.scales)}. "
          f"SUMO {', '.join(versions) or '-'} (libsumo, one spawned process per run). {n_points - len(missing)} runs "
          f"in `{args.out_dir}/results.csv`."]
    for m, p in args.checkpoints.items():
        L.append(f"Policy `{m}`: checkpoint `{p}`, run through the gym environment on each backend, greedy.")
    if args.light_options:
        L.append(light_options_line(args.light_options))
    return L


def light_options_line(options: dict) -> str:
    """The report's line for a light engine run under options other than the defaults."""
    return ("**Light engine options** (not the defaults; SUMO is unchanged): "
            + ", ".join(f"`{k}={v}`" for k, v in sorted(options.items())) + ".")


def _targets_section(ag: dict) -> list[str]:
    t = ag["targets"]
    hvf = ag["hv_factors"]
    worst = max(hvf.items(), key=lambda kv: kv[1]) if hvf else None
    return ["", "## Agreement targets", "", "| target | measured | holds |", "|---|---|---|",
            f"| same controller ranking (waiting) at every scale | "
            f"{', '.join(f'x{sc:g}: ' + ('same' if ok else 'differs') for sc, ok in ag['ranking_same'].items())} "
            f"| {_yes(t['ranking'])} |",
            f"| Spearman of waiting over all (controller, scale) points >= {SPEARMAN_TARGET:g} | "
            f"{_f(ag['spearman']['mean_waiting'], '{:.3f}')} ({len(ag['points'])} points) | {_yes(t['spearman'])} |",
            f"| every HV-only point within a factor {HV_FACTOR_TARGET:g} | "
            + (f"worst {_label_m(worst[0][0])} x{worst[0][1]:g}: factor {_f(worst[1], '{:.2f}')}" if worst else "no HV-only point")
            + f" | {_yes(t['hv_factor'])} |"]


def _agreement_section(args: ValidateArgs, ag: dict, complete: bool) -> list[str]:
    """The agreement table, the pooled ratios and the rankings."""
    L = ["", "## Agreement metrics" + ("" if complete else " (partial data: NOT a result)"), "",
         "| metric | Spearman over points | " + " | ".join(f"Kendall tau x{sc:g}" for sc in args.scales)
         + " | ratio light/SUMO (min-max) |", "|---|---|" + "---|" * len(args.scales) + "---|"]
    for k, name, _ in AGREEMENT_METRICS:
        rs = [ag["ratio"][p][k] for p in ag["points"]]
        rs = [x for x in rs if math.isfinite(x)]
        L.append(f"| {name} | {_f(ag['spearman'][k], '{:.3f}')} | "
                 + " | ".join(_f(ag["kendall"][float(sc)][k], "{:.3f}") for sc in args.scales)
                 + f" | {(f'{min(rs):.2f}-{max(rs):.2f}' if rs else '-')} |")
    L += ["",
          f"- Pearson r of per-intersection waiting (means over seeds, pooled over {len(ag['points'])} points, "
          f"{ag['pearson_per_intersection_n']} intersection values): **{_f(ag['pearson_per_intersection'], '{:.3f}')}**",
          f"- Throughput ratio (arrivals light/SUMO, summed over points): **{_f(ag['throughput_ratio'], '{:.3f}')}**; "
          f"passages light/SUMO: {_f(ag['passages_ratio'], '{:.3f}')}",
          f"- Wall-clock ratio light/SUMO (seconds in the run loop, summed over points): "
          f"**{_f(ag['wall_ratio'], '{:.3f}')}** ({_f(ag['wall_light_s'], '{:.1f}')} s vs "
          f"{_f(ag['wall_sumo_s'], '{:.1f}')} s: the light engine is "
          f"{_f(ratio(ag['wall_sumo_s'], ag['wall_light_s']), '{:.1f}')}x faster)"]
    for sc in args.scales:
        if float(sc) in ag["ranking"]:
            ol, os_ = ag["ranking"][float(sc)]
            L.append(f"- Ranking by waiting at x{sc:g} (best first): light {' < '.join(map(_label_m, ol))}; "
                     f"SUMO {' < '.join(map(_label_m, os_))}")
    return L


def _pairs_section(pairs_by_scale: dict, n_seeds: int) -> list[str]:
    """The report's controller-pairs table and its per-scale summary."""
    conf = f"{PAIR_CONFIDENCE:.0%}"
    L = ["", "## Controller pairs", "",
         f"Waiting difference a - b (s), paired by seed: mean ± half-width of the {conf} t-interval over the "
         f"{n_seeds} seeds. A backend orders the pair only where that interval excludes 0; otherwise the pair is "
         "a tie there, which the ranking target cannot resolve with these seeds.", "",
         "| scale | a / b | light a - b | SUMO a - b | light | SUMO | backends |", "|---|---|---|---|---|---|---|"]
    verdict = {"agree": "agree", "disagree": "**disagree**", "one_sided": "ordered in one only", "tied": "tied in both"}
    summary = []
    for sc, pairs in pairs_by_scale.items():
        groups = pair_summary(pairs)
        kind = {(p["a"], p["b"]): k for k, ps in groups.items() for p in ps}
        for p in pairs:
            cells = [f"{_f(p[b]['mean'], '{:+.2f}')} ± {_f(p[b]['half'])}" for b in BACKENDS]
            L.append(f"| x{sc:g} | {_label_m(p['a'])} / {_label_m(p['b'])} | {cells[0]} | {cells[1]} "
                     f"| {p['light']['order'] or '-'} | {p['sumo']['order'] or '-'} "
                     f"| {verdict.get(kind.get((p['a'], p['b'])), '-')} |")
        names = {k: ", ".join(f"{_label_m(p['a'])}/{_label_m(p['b'])}" for p in ps) for k, ps in groups.items()}
        summary.append(f"- x{sc:g}: {len(groups['agree'])} of {len(groups['agree']) + len(groups['disagree'])} pairs "
                       "ordered in both backends agree"
                       + (f"; disagree: {names['disagree']}" if groups["disagree"] else "")
                       + (f"; ordered in one backend only: {names['one_sided']}" if groups["one_sided"] else "")
                       + (f"; tied in both: {names['tied']}" if groups["tied"] else ""))
    return L + [""] + summary


def _reproducibility_section(rep: dict | None, scales) -> list[str]:
    """The report's seed-set reproducibility table (nothing without enough seeds)."""
    if rep is None:
        return []
    k = rep["size"]
    L = ["", f"## Seed-set reproducibility (sets of {k} of the {rep['seeds']} seeds)", "",
         f"How often the targets' comparison of means over {k} seeds comes out the same from two disjoint sets of "
         f"{k} seeds of one backend, and between the backends on the same set: the noise floor of the ranking and "
         "Spearman targets for a run with that many seeds.", "",
         "| comparison | comparisons | " + " | ".join(f"same ranking x{sc:g}" for sc in scales)
         + f" | same ranking at every scale | Spearman median | Spearman >= {SPEARMAN_TARGET:g} |",
         "|---|---|" + "---|" * len(scales) + "---|---|---|"]
    for key, name in (("sumo", "SUMO, set vs disjoint set"), ("light", "light, set vs disjoint set"),
                      ("light_vs_sumo", "light vs SUMO, same set")):
        d = rep[key]
        L.append(f"| {name} | {d['n']} | " + " | ".join(f"{d['same_ranking'][float(sc)]:.0%}" for sc in scales)
                 + f" | {d['same_ranking_all']:.1%} | {_f(d['spearman_median'], '{:.3f}')} | {d['spearman_target']:.0%} |")
    return L


def _per_point_section(args: ValidateArgs, agg: dict, complete: bool) -> list[str]:
    """One table row per (controller, scale): both backends' means over seeds."""
    L = ["", "## Per (controller, scale)" + ("" if complete else " (partial data)"), "",
         "Means over seeds. W = mean waiting per passage in the window (s, ± std over seeds), TTS = total time "
         "spent (veh-h), arrivals over the whole run, ins. q = vehicles still queued for insertion at the end, "
         "conflicts at the controlled intersections and hard collisions (both computed by the shared engine code "
         "from each backend's positions); "
         "teleports are SUMO's (time-to-teleport is off by default, so 0 unless gridlock handling was enabled).", "",
         "| controller | scale | seeds | W light | W SUMO | W ratio | passages L / S | arrivals L / S | arr. ratio "
         "| TTS L / S | ins. q L / S | conflicts L / S | collisions L / S | max RV hold s L / S | teleports "
         "| wall s L / S |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for m in args.methods:
        for sc in args.scales:
            cell = agg.get((m, float(sc)), {})
            lt, su = cell.get("light", {}), cell.get("sumo", {})

            def g(d, k, fmt="{:.0f}"):
                return _f(d.get(k, math.nan), fmt)

            n = f"{lt.get('n', 0)}/{su.get('n', 0)}"
            L.append(f"| {_label_m(m)} | {sc:g} | {n} | {g(lt, 'mean_waiting', '{:.2f}')} ± {g(lt, 'std_waiting', '{:.2f}')} "
                     f"| {g(su, 'mean_waiting', '{:.2f}')} ± {g(su, 'std_waiting', '{:.2f}')} "
                     f"| {_f(ratio(lt.get('mean_waiting', math.nan), su.get('mean_waiting', math.nan)), '{:.2f}')} "
                     f"| {g(lt, 'passages')} / {g(su, 'passages')} | {g(lt, 'arrived')} / {g(su, 'arrived')} "
                     f"| {_f(ratio(lt.get('arrived', math.nan), su.get('arrived', math.nan)), '{:.2f}')} "
                     f"| {g(lt, 'total_time_spent_h', '{:.1f}')} / {g(su, 'total_time_spent_h', '{:.1f}')} "
                     f"| {g(lt, 'insertion_queue')} / {g(su, 'insertion_queue')} "
                     f"| {g(lt, 'conflicts_controlled')} / {g(su, 'conflicts_controlled')} "
                     f"| {g(lt, 'collisions')} / {g(su, 'collisions')} "
                     f"| {g(lt, 'max_rv_hold')} / {g(su, 'max_rv_hold')} | {g(su, 'teleports')} "
                     f"| {g(lt, 'wall_s', '{:.1f}')} / {g(su, 'wall_s', '{:.1f}')} |")
    return L


def _per_intersection_section(agg: dict, pts, inter_ids: list[str]) -> list[str]:
    """Per intersection: the mean over points of each backend, largest differences first."""
    pi_rows = _per_intersection_rows(agg, pts)
    if not pi_rows:
        return []
    L = ["", "## Per intersection (waiting, mean over points)", "",
         "Mean over the (controller, scale) points of the per-intersection mean waiting; sorted by the absolute "
         "difference. Passages are per run (mean).", "",
         "| # | junction | W light | W SUMO | light - SUMO | passages L / S |", "|---|---|---|---|---|---|"]
    for i, wl, ws, pl, ps in pi_rows:
        name = inter_ids[i][:32] if i < len(inter_ids) else ""
        L.append(f"| {i} | {name} | {_f(wl)} | {_f(ws)} | {_f(wl - ws, '{:+.2f}')} | {_f(pl, '{:.0f}')} / {_f(ps, '{:.0f}')} |")
    return L


def _per_intersection_rows(agg, pts):
    wl, ws, pl, ps = [], [], [], []
    for p in pts:
        a, b = agg[p]["light"], agg[p]["sumo"]
        if a.get("pi_waiting") is None or b.get("pi_waiting") is None or len(a["pi_waiting"]) != len(b["pi_waiting"]):
            continue
        wl.append(a["pi_waiting"]), ws.append(b["pi_waiting"]), pl.append(a["pi_passages"]), ps.append(b["pi_passages"])
    if not wl:
        return []
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mwl, mws = np.nanmean(np.vstack(wl), axis=0), np.nanmean(np.vstack(ws), axis=0)
    mpl, mps = np.mean(np.vstack(pl), axis=0), np.mean(np.vstack(ps), axis=0)
    d = np.abs(np.nan_to_num(mwl - mws, nan=-1.0))
    order = np.argsort(-d, kind="stable")
    return [(int(i), float(mwl[i]), float(mws[i]), float(mpl[i]), float(mps[i])) for i in order]


# ================================================================================ plots
def plot_waiting(agg: dict, args: ValidateArgs, path: Path, note: str | None = None) -> Path:
    """Waiting per controller against the demand scale: light solid, SUMO dashed (± std over seeds)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.8))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, m in enumerate(args.methods):
        for b, style, marker in (("light", "-", "o"), ("sumo", "--", "s")):
            xs = [float(sc) for sc in args.scales if b in agg.get((m, float(sc)), {})]
            ys = [agg[(m, x)][b]["mean_waiting"] for x in xs]
            es = [agg[(m, x)][b]["std_waiting"] for x in xs]
            if xs:
                ax.errorbar(xs, ys, yerr=es, linestyle=style, marker=marker, color=colors[i % len(colors)], capsize=3,
                            label=f"{_label_m(m)} ({'light' if b == 'light' else 'SUMO'})")
    ax.set_xlabel("demand scale")
    ax.set_ylabel("mean waiting per passage (s)")
    ax.set_xticks([float(s) for s in args.scales])
    title = f"{args.scenario}: waiting, light (solid) vs SUMO (dashed)"
    ax.set_title(title + (f"\n{note}" if note else ""), color="red" if note else "black")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    return save_png(fig, path, dpi=110)


def plot_scatter(ag: dict, agg: dict, args: ValidateArgs, path: Path, note: str | None = None) -> Path:
    """Per-intersection waiting, light vs SUMO, one marker per (point, intersection), y = x."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.6, 5.4))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    hi = 1.0
    for i, m in enumerate(args.methods):
        xs, ys = [], []
        for sc in args.scales:
            p = (m, float(sc))
            if p in ag["points"] and agg[p]["light"].get("pi_waiting") is not None and agg[p]["sumo"].get("pi_waiting") is not None:
                a, b = finite_pairs(agg[p]["light"]["pi_waiting"], agg[p]["sumo"]["pi_waiting"])
                xs.append(a), ys.append(b)
        if xs:
            x, y = np.concatenate(xs), np.concatenate(ys)
            if len(x):
                hi = max(hi, float(x.max()), float(y.max()))
            ax.scatter(y, x, s=14, alpha=0.7, color=colors[i % len(colors)], label=_label_m(m))
    ax.plot([0, hi * 1.05], [0, hi * 1.05], "k--", lw=1, label="y = x")
    ax.set_xlim(0, hi * 1.05)
    ax.set_ylim(0, hi * 1.05)
    ax.set_xlabel("SUMO: mean waiting per passage (s)")
    ax.set_ylabel("light: mean waiting per passage (s)")
    title = f"per intersection, Pearson r = {_f(ag['pearson_per_intersection'], '{:.3f}')}"
    ax.set_title(title + (f"\n{note}" if note else ""), color="red" if note else "black")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return save_png(fig, path, dpi=110)

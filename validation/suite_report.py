"""Statistics and report of ``narl validate --suite``: per network and pooled.

Per network (from the ok rows of its requested points, means over seeds per
(controller, scale) point, :func:`.agreement.aggregate`):

- light/SUMO ratios of waiting per passage (geometric mean over the points, and the
  range), and of passages, arrivals, total time spent, conflicts and collisions (ratio
  of the sums over the points; the insertion queue is shown beside them);
- Spearman and Kendall (``scipy.stats``) of waiting over the points; with fewer than
  :data:`MIN_CORRELATION_POINTS` points a correlation is "n/a", never a target met;
- controller pairs: the waiting difference ``a - b`` paired by (scale, seed) (the same
  seed draws the same departures for every controller), with the
  :data:`.agreement.PAIR_CONFIDENCE` t-interval of its mean. SUMO orders a pair where
  that interval excludes 0; the light engine orders it *alike* where its own mean
  difference has the same sign (and the report says whether its interval excludes 0
  too). With fewer than :data:`PAIR_SEEDS_ADVISED` seeds the report says the orderings
  rest on few seeds;
- Pearson r of per-intersection waiting, pooled over the points.

The targets (:data:`TARGETS`) are evaluated network by network and on the pool: met,
missed (by how much), or n/a (and why). The report is INCOMPLETE, with no target, while
any point is missing. Plots: ``networks.png`` (one panel per network, light vs SUMO
waiting per point, 1:1 line) and ``summary.png`` (ratios per network).
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from narl_highway.fileio import atomic_write_text
from narl_highway.plots import pyplot, save_png

from .agreement import PAIR_CONFIDENCE, _paired_difference, aggregate, kendall, ok_runs, pearson, spearman
from .report import _f, _label_m, light_options_line
from .sweep import BACKENDS, HV_ONLY, label, missing_points

__all__ = ["MIN_CORRELATION_POINTS", "PAIR_SEEDS_ADVISED", "TARGETS", "network_stats", "pooled_stats",
           "evaluate_targets", "write_suite_report"]

#: a Spearman or Kendall over fewer points is "n/a" (two points always correlate +-1)
MIN_CORRELATION_POINTS = 5
#: seeds below which the report says that the pair orderings rest on few seeds
PAIR_SEEDS_ADVISED = 6
#: the bands of the targets (light/SUMO)
WAITING_BAND = (0.75, 1.25)
PASSAGES_BAND = (0.90, 1.10)
MAGNITUDE_BAND = (0.1, 10.0)
SPEARMAN_SUITE_TARGET = 0.95
#: key -> what the target says (the report's wording)
TARGETS = {
    "hv_waiting": "HV-only waiting per passage within ±25 % of SUMO (every HV-Signalized and HV-Unsignalized point)",
    "hv_passages": "HV-only passages within ±10 % of SUMO (every HV-only point)",
    "rv_waiting": "FCFS and always-Go waiting per passage within ±25 % of SUMO (every point)",
    "spearman": f"Spearman of waiting over the points >= {SPEARMAN_SUITE_TARGET:g}",
    "pairs": "every controller pair that SUMO orders (95 % paired interval) is ordered alike by the light engine",
    "conflicts": "conflicts within an order of magnitude of SUMO for every controller ((light + 1) / (SUMO + 1) in "
                 "0.1-10, its points summed)",
    "collisions": "collisions within an order of magnitude of SUMO (the same test)",
}
_COUNTS = (("passages", "passages"), ("arrived", "arrivals"), ("total_time_spent_h", "total time spent"),
           ("insertion_queue", "insertion queue"), ("conflicts_controlled", "conflicts"), ("collisions", "collisions"),
           ("wall_s", "seconds in the run loop"))


# ================================================================================ statistics
def _point_table(agg: dict, network: str) -> list[dict]:
    """One dict per (controller, scale) point that both backends ran: the light and SUMO means."""
    out = []
    for (m, sc), cell in agg.items():
        if len(cell) == 2:
            out.append({"network": network, "controller": m, "scale": sc, "light": cell["light"], "sumo": cell["sumo"]})
    return out


def _sum_ratio(points: list[dict], key: str) -> tuple[float, float, float]:
    lt = float(np.nansum([p["light"][key] for p in points])) if points else math.nan
    su = float(np.nansum([p["sumo"][key] for p in points])) if points else math.nan
    return lt, su, (lt / su if su else (math.nan if lt == 0 else math.inf)) if points else math.nan  # 0 / 0: no ratio


def _ratios(points: list[dict], key: str) -> np.ndarray:
    a = np.array([p["light"][key] for p in points], float)
    b = np.array([p["sumo"][key] for p in points], float)
    with np.errstate(all="ignore"):
        r = a / b
    return r[np.isfinite(r) & (r > 0)]


def _correlations(points: list[dict]) -> dict:
    lw = [p["light"]["mean_waiting"] for p in points]
    sw = [p["sumo"]["mean_waiting"] for p in points]
    n = int(np.sum(np.isfinite(lw) & np.isfinite(sw))) if points else 0
    enough = n >= MIN_CORRELATION_POINTS
    return {"n": n, "spearman": spearman(lw, sw) if enough else math.nan,
            "kendall": kendall(lw, sw) if enough else math.nan}


def _pairs(rows: Sequence[dict], args) -> list[dict]:
    """Every controller pair of one network: the waiting difference paired by (scale, seed)."""
    runs = ok_runs(rows, args)["mean_waiting"].astype(float)
    units = [(float(sc), int(s)) for sc in args.scales for s in args.seeds]

    def w(m, b):
        return np.array([runs.get((m, sc, b, s), math.nan) for sc, s in units], float)

    out = []
    ms = list(args.methods)
    for i, a in enumerate(ms):
        for b in ms[i + 1:]:
            d = {bk: _paired_difference(w(a, bk), w(b, bk)) for bk in BACKENDS}
            so, lm = d["sumo"]["order"], d["light"]["mean"]
            ordered = so in ("<", ">")
            alike = ordered and math.isfinite(lm) and ((lm < 0) if so == "<" else (lm > 0))
            out.append({"a": a, "b": b, **d, "sumo_orders": ordered, "alike": bool(alike)})
    return out


def network_stats(rows: Sequence[dict], args) -> dict:
    """The statistics of one network (``args``: its :class:`.sweep.ValidateArgs`)."""
    agg = aggregate(rows, args)
    pts = _point_table(agg, args.scenario)
    st: dict[str, Any] = {"network": args.scenario, "points": pts, "n_points": len(pts)}
    st.update(_summaries(pts))
    st["pairs"] = _pairs(rows, args)
    xs, ys = [], []
    for p in pts:
        a, b = p["light"].get("pi_waiting"), p["sumo"].get("pi_waiting")
        if a is not None and b is not None and len(a) == len(b):
            xs.append(a), ys.append(b)
    st["pi"] = (np.concatenate(xs), np.concatenate(ys)) if xs else (np.zeros(0), np.zeros(0))
    st.update(_pearson(*st["pi"]))
    return st


def _pearson(pl: np.ndarray, ps: np.ndarray) -> dict:
    n = int(np.sum(np.isfinite(pl) & np.isfinite(ps)))
    return {"pearson_per_intersection": pearson(pl, ps) if n >= MIN_CORRELATION_POINTS else math.nan, "pearson_n": n}


def _summaries(pts: list[dict]) -> dict:
    st: dict[str, Any] = {}
    r = _ratios(pts, "mean_waiting")
    st["waiting_ratio"] = float(np.exp(np.mean(np.log(r)))) if len(r) else math.nan  # geometric mean
    st["waiting_range"] = (float(r.min()), float(r.max())) if len(r) else (math.nan, math.nan)
    st["sums"] = {k: _sum_ratio(pts, k) for k, _ in _COUNTS}
    st.update(_correlations(pts))
    return st


def pooled_stats(per_network: list[dict]) -> dict:
    """Every network's points together (the correlations over all of them)."""
    pts = [p for st in per_network for p in st["points"]]
    st = {"network": "pooled", "points": pts, "n_points": len(pts), **_summaries(pts)}
    st["pairs"] = [p for s in per_network for p in s["pairs"]]
    pi = [s["pi"] for s in per_network]
    st.update(_pearson(np.concatenate([a for a, _ in pi]) if pi else np.zeros(0),
                       np.concatenate([b for _, b in pi]) if pi else np.zeros(0)))
    return st


def _band(r: float, band: tuple[float, float]) -> float:
    """How far ``r`` lies outside ``band`` (0 inside)."""
    lo, hi = band
    return max(lo - r, r - hi, 0.0) if math.isfinite(r) else math.inf


def _worst(pts: list[dict], key: str, band) -> dict:
    rs = [(p["light"][key] / p["sumo"][key] if p["sumo"][key] else math.inf, p) for p in pts]
    if not rs:
        return {"status": "n/a", "text": "no point"}
    r, p = max(rs, key=lambda x: _band(x[0], band))
    r_lo, r_hi = min(x[0] for x in rs), max(x[0] for x in rs)
    off = _band(r, band)
    where = f"{_label_m(p['controller'])} x{p['scale']:g}"
    span = f"{r_lo:.2f}" if f"{r_lo:.2f}" == f"{r_hi:.2f}" else f"{r_lo:.2f}-{r_hi:.2f}"
    text = span if off == 0 else f"{_f(r)} at {where} ({_f(off)} outside {band[0]:g}-{band[1]:g})"
    return {"status": "met" if off == 0 else "missed", "text": text, "by": off}


def _magnitude(pts: list[dict], col: str) -> dict:
    """The order-of-magnitude test per controller (its points summed): the worst one decides,
    so that the RV controllers' many conflicts do not hide the HV-only ones' few."""
    by: dict[str, list[float]] = {}
    for p in pts:
        acc = by.setdefault(p["controller"], [0.0, 0.0])
        acc[0] += float(np.nan_to_num(p["light"][col]))
        acc[1] += float(np.nan_to_num(p["sumo"][col]))
    if not by or all(v == [0.0, 0.0] for v in by.values()):
        return {"status": "n/a", "text": "none in either backend" if by else "no point"}

    def off(v):  # add-one: 1 against 0 is not an infinite ratio
        r = (v[0] + 1.0) / (v[1] + 1.0)
        return MAGNITUDE_BAND[0] / r if r < MAGNITUDE_BAND[0] else r / MAGNITUDE_BAND[1] if r > MAGNITUDE_BAND[1] else 1.0

    m, v = max(by.items(), key=lambda kv: off(kv[1]))
    tot = f"{sum(x[0] for x in by.values()):.0f} / {sum(x[1] for x in by.values()):.0f}"
    if off(v) == 1.0:
        return {"status": "met", "text": tot}
    return {"status": "missed", "text": f"{_label_m(m)} {v[0]:.0f} / {v[1]:.0f} ({off(v):.1f}x beyond the band; all {tot})"}


def evaluate_targets(st: dict) -> dict:
    """Each of :data:`TARGETS` for one network's (or the pool's) statistics:
    ``{"status": "met" | "missed" | "n/a", "text": measured / by how much / why}``."""
    pts = st["points"]
    hv = [p for p in pts if p["controller"] in HV_ONLY]
    rv = [p for p in pts if p["controller"] in ("fcfs", "always_go")]
    t = {"hv_waiting": _worst(hv, "mean_waiting", WAITING_BAND), "hv_passages": _worst(hv, "passages", PASSAGES_BAND),
         "rv_waiting": _worst(rv, "mean_waiting", WAITING_BAND)}
    if st["n"] < MIN_CORRELATION_POINTS:
        t["spearman"] = {"status": "n/a", "text": f"{st['n']} points (needs >= {MIN_CORRELATION_POINTS})"}
    else:
        rho = st["spearman"]
        ok = math.isfinite(rho) and rho >= SPEARMAN_SUITE_TARGET
        t["spearman"] = {"status": "met" if ok else "missed",
                         "text": f"{_f(rho, '{:.3f}')}" + ("" if ok else f" ({_f(SPEARMAN_SUITE_TARGET - rho, '{:.3f}')} short)")}
    ordered = [p for p in st["pairs"] if p["sumo_orders"]]
    if not ordered:
        known = [p for p in st["pairs"] if p["sumo"]["order"] is not None]
        t["pairs"] = {"status": "n/a", "text": "SUMO orders no pair" if known else "needs >= 2 (scale, seed) units"}
    else:
        bad = [p for p in ordered if not p["alike"]]
        t["pairs"] = {"status": "met" if not bad else "missed",
                      "text": f"{len(ordered) - len(bad)} of {len(ordered)} alike"
                      + ("" if not bad else "; not: " + ", ".join(f"{_label_m(p['a'])}/{_label_m(p['b'])}" for p in bad[:4]))}
    for key, col in (("conflicts", "conflicts_controlled"), ("collisions", "collisions")):
        t[key] = _magnitude(pts, col)
    return t


# ================================================================================ the report
def write_suite_report(args, rows: Sequence[dict]) -> dict:
    """``report.md``, ``networks.png`` and ``summary.png`` in ``args.out_dir``."""
    out = Path(args.out_dir)
    nets = args.networks()
    missing = [(a.scenario, p, why) for a in nets for p, why in missing_points(a, rows)]
    complete = not missing
    per = [network_stats(rows, a) for a in nets]
    pooled = pooled_stats(per)
    targets = {st["network"]: evaluate_targets(st) for st in [*per, pooled]} if complete else {}
    L = _header(args, missing)
    if complete:
        L += _targets_table(per, pooled, targets)
    L += _network_table(per, pooled, complete)
    L += _pairs_section(per, args)
    L += ["", "Plots: `networks.png` (light vs SUMO waiting per point, one panel per network, 1:1 line) and "
          "`summary.png` (light/SUMO ratios per network).", ""]
    report = atomic_write_text(out / "report.md", "\n".join(L))
    note = None if complete else f"INCOMPLETE: {len(missing)} of {len(args.points())} runs missing"
    plots = [plot_networks(per, out / "networks.png", note), plot_summary(per, out / "summary.png", note)]
    return {"complete": complete, "missing": [(f"{n}: {label(p)}", why) for n, p, why in missing],
            "report": str(report), "plots": [str(p) for p in plots], "networks": per, "pooled": pooled,
            "targets": targets, "text": "\n".join(L)}


def _header(args, missing) -> list[str]:
    b = args.base
    n = len(args.points())
    L = [f"# {'INCOMPLETE ' if missing else ''}Cross-check light vs SUMO over a suite of {len(args.scenarios)} networks", ""]
    if missing:
        L += [f"**INCOMPLETE: {len(missing)} of {n} runs are missing. This is not a validation result; no target is "
              "evaluated.** Rerun the same command to retry the missing points (finished points are kept).", "",
              "| network | missing point (controller, scale, seed, backend) | reason |", "|---|---|---|"]
        L += [f"| {net} | {_label_m(c)}, x{sc:g}, seed {s}, {bk} | {why.replace('|', '/')[:200]} |"
              for net, (c, sc, s, bk), why in missing[:40]]
        if len(missing) > 40:
            L.append(f"| ... | {len(missing) - 40} more | |")
        L.append("")
    L += [f"Networks: {', '.join(f'`{s}`' for s in args.scenarios)}. Controllers: "
          f"{', '.join(map(_label_m, b.methods))} (RV controllers at {b.rv_rate:.0%} RVs). Demand scales "
          f"{', '.join(f'{s:g}' for s in b.scales)}; seeds {', '.join(map(str, b.seeds))}; {b.duration:g} s simulated, "
          f"the last {b.measure_last:g} s measured. Same departures on both backends per (network, controller, scale, "
          f"seed). {n - len(missing)} of {n} runs in `{b.out_dir}/results.csv`."]
    if b.light_options:
        L.append(light_options_line(b.light_options))
    return L


def _status(t: dict) -> str:
    s = t["status"]
    return ("met" if s == "met" else "**missed**" if s == "missed" else "n/a") + f": {t['text']}"


def _targets_table(per, pooled, targets) -> list[str]:
    keys = list(TARGETS)
    L = ["", "## Agreement targets, network by network", "",
         "Each target on each network: met, missed (by how much: the worst point, or the shortfall), or n/a (why). "
         "A correlation over fewer than "
         f"{MIN_CORRELATION_POINTS} points is n/a, never met.", ""]
    L += [f"- **{k}**: {TARGETS[k]}" for k in keys]
    L += ["", "| network | " + " | ".join(keys) + " | met |", "|---|" + "---|" * (len(keys) + 1)]
    for st in [*per, pooled]:
        t = targets[st["network"]]
        met = sum(t[k]["status"] == "met" for k in keys)
        judged = sum(t[k]["status"] != "n/a" for k in keys)
        name = f"`{st['network']}`" if st is not pooled else "**pooled**"
        L.append(f"| {name} | " + " | ".join(_status(t[k]) for k in keys) + f" | {met} of {judged} |")
    return L


def _network_table(per, pooled, complete) -> list[str]:
    L = ["", "## Per network" + ("" if complete else " (partial data: NOT a result)"), "",
         "Light/SUMO. W = waiting per passage, geometric mean of the points' ratios (range); the counts are ratios of "
         "the sums over the points (light / SUMO); conflicts at the controlled intersections and hard collisions by "
         "the shared definition, summed over the points (light / SUMO). Spearman and Kendall of waiting over the "
         f"points, and Pearson of per-intersection waiting pooled over the points (each n/a under {MIN_CORRELATION_POINTS} "
         "values). Light faster: SUMO's seconds in the run loop over the light engine's, summed over the points "
         "(timings on a shared machine are noisy; `narl bench` measures speed).", "",
         "| network | points | W ratio (range) | passages | arrivals | TTS | ins. queue L / S | conflicts L / S "
         "| collisions L / S | Spearman | Kendall | SUMO-ordered pairs alike | Pearson per int. (values) "
         "| light faster |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for st in [*per, pooled]:
        s = st["sums"]
        lo, hi = st["waiting_range"]
        ordered = [p for p in st["pairs"] if p["sumo_orders"]]
        name = f"`{st['network']}`" if st is not pooled else "**pooled**"
        L.append(f"| {name} | {st['n_points']} | {_f(st['waiting_ratio'])} ({_f(lo)}-{_f(hi)}) "
                 f"| {_f(s['passages'][2])} | {_f(s['arrived'][2])} | {_f(s['total_time_spent_h'][2])} "
                 f"| {_f(s['insertion_queue'][0], '{:.0f}')} / {_f(s['insertion_queue'][1], '{:.0f}')} "
                 f"| {_f(s['conflicts_controlled'][0], '{:.0f}')} / {_f(s['conflicts_controlled'][1], '{:.0f}')} "
                 f"| {_f(s['collisions'][0], '{:.0f}')} / {_f(s['collisions'][1], '{:.0f}')} "
                 f"| {_f(st['spearman'], '{:.3f}') if st['n'] >= MIN_CORRELATION_POINTS else 'n/a'} "
                 f"| {_f(st['kendall'], '{:.3f}') if st['n'] >= MIN_CORRELATION_POINTS else 'n/a'} "
                 f"| {sum(p['alike'] for p in ordered)} of {len(ordered)} "
                 f"| {_f(st['pearson_per_intersection'], '{:.3f}') if st['pearson_n'] >= MIN_CORRELATION_POINTS else 'n/a'} "
                 f"({st['pearson_n']}) | {_f(1 / s['wall_s'][2] if s['wall_s'][2] else math.nan, '{:.1f}')}x |")
    L += ["", "Per point (means over seeds): W light / SUMO (s), passages, arrivals, conflicts and collisions light / SUMO.",
          "", "| network | controller | scale | W light | W SUMO | W ratio | passages L / S | arrivals L / S "
          "| TTS L / S | ins. q L / S | conflicts L / S | collisions L / S |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for st in per:
        for p in st["points"]:
            lt, su = p["light"], p["sumo"]

            def two(k, fmt="{:.0f}"):
                return f"{_f(lt[k], fmt)} / {_f(su[k], fmt)}"
            L.append(f"| `{st['network']}` | {_label_m(p['controller'])} | {p['scale']:g} | {_f(lt['mean_waiting'])} "
                     f"| {_f(su['mean_waiting'])} | {_f(lt['mean_waiting'] / su['mean_waiting'] if su['mean_waiting'] else math.nan)} "
                     f"| {two('passages')} | {two('arrived')} | {two('total_time_spent_h', '{:.1f}')} "
                     f"| {two('insertion_queue')} | {two('conflicts_controlled')} | {two('collisions')} |")
    return L


def _pairs_section(per, args) -> list[str]:
    n_seeds = len(args.base.seeds)
    units = n_seeds * len(args.base.scales)
    L = ["", "## Controller pairs", "",
         f"Waiting difference a - b (s), paired by (scale, seed) over {units} units: mean ± half-width of the "
         f"{PAIR_CONFIDENCE:.0%} t-interval. SUMO orders a pair where its interval excludes 0; the light engine orders "
         "it alike where its mean difference has the same sign (light's own interval in brackets: ordered or tie)."]
    if n_seeds < PAIR_SEEDS_ADVISED:
        L.append(f"**{n_seeds} seed(s) (fewer than {PAIR_SEEDS_ADVISED}): the orderings pair the demand scales and rest "
                 f"on few units; rerun with --seeds 0,1,2,3,4,5 for orderings to be trusted.**")
    L += ["", "| network | a / b | light a - b | SUMO a - b | SUMO orders | light alike |", "|---|---|---|---|---|---|"]
    for st in per:
        for p in st["pairs"]:
            cells = [f"{_f(p[b]['mean'], '{:+.2f}')} ± {_f(p[b]['half'])}" for b in BACKENDS]
            so = p["sumo"]["order"]
            L.append(f"| `{st['network']}` | {_label_m(p['a'])} / {_label_m(p['b'])} | {cells[0]} | {cells[1]} "
                     f"| {so or 'n/a'} | {('yes' if p['alike'] else '**no**') if p['sumo_orders'] else '-'} "
                     f"({p['light']['order'] or 'n/a'}) |")
    return L


# ================================================================================ plots
def plot_networks(per: list[dict], path: Path, note: str | None = None) -> Path:
    """One panel per network: light vs SUMO waiting per point, a marker per controller, 1:1 line."""
    plt = pyplot()
    n = max(1, len(per))
    cols = min(4, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.4 * cols, 3.3 * rows), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    methods = list(dict.fromkeys(p["controller"] for st in per for p in st["points"]))
    for ax, st in zip(axes.flat, per):
        hi = 1.0
        for i, m in enumerate(methods):
            pts = [p for p in st["points"] if p["controller"] == m]
            x = np.array([p["sumo"]["mean_waiting"] for p in pts], float)
            y = np.array([p["light"]["mean_waiting"] for p in pts], float)
            ok = np.isfinite(x) & np.isfinite(y)
            if ok.any():
                hi = max(hi, float(x[ok].max()), float(y[ok].max()))
                ax.scatter(x[ok], y[ok], s=22, color=colors[i % len(colors)], label=_label_m(m))
        ax.plot([0, hi * 1.1], [0, hi * 1.1], "k--", lw=0.8)
        ax.set_xlim(0, hi * 1.1)
        ax.set_ylim(0, hi * 1.1)
        rho = _f(st["spearman"], "{:.2f}") if st["n"] >= MIN_CORRELATION_POINTS else "n/a"
        ax.set_title(f"{st['network']} (Spearman {rho})", fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(per):]:
        ax.axis("off")
    fig.supxlabel("SUMO: waiting per passage (s)", fontsize=9)
    fig.supylabel("light: waiting per passage (s)", fontsize=9)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="upper center", ncol=len(labels), fontsize=8, bbox_to_anchor=(0.5, 1.0))
    if note:
        fig.text(0.01, 0.99, note, color="red", va="top", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    return save_png(fig, path, dpi=100)


def plot_summary(per: list[dict], path: Path, note: str | None = None) -> Path:
    """Light/SUMO ratios per network (log scale): waiting, passages, arrivals, conflicts, collisions."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 0.45 * max(4, len(per)) + 1.4))
    series = [("waiting", lambda st: st["waiting_ratio"]), ("passages", lambda st: st["sums"]["passages"][2]),
              ("arrivals", lambda st: st["sums"]["arrived"][2]),
              ("conflicts", lambda st: st["sums"]["conflicts_controlled"][2]),
              ("collisions", lambda st: st["sums"]["collisions"][2])]
    ys = np.arange(len(per))
    markers = "os^Dv"
    for k, (name, get) in enumerate(series):
        v = np.array([get(st) for st in per], float)
        v = np.where(np.isfinite(v) & (v > 0), v, np.nan)
        ax.scatter(np.clip(v, 1e-3, 1e3), ys + (k - 2) * 0.12, marker=markers[k], s=30, label=name)
    ax.axvspan(*WAITING_BAND, color="green", alpha=0.12, label="±25 %")
    ax.axvline(1.0, color="k", lw=0.8)
    ax.set_xscale("log")
    from matplotlib.ticker import FuncFormatter

    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.xaxis.set_minor_formatter(FuncFormatter(lambda v, _: f"{v:g}" if v in (0.5, 0.75, 1.25, 2, 5) else ""))
    ax.set_yticks(ys)
    ax.set_yticklabels([st["network"] for st in per], fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("light / SUMO (log scale; zero or infinite ratios are not drawn)")
    ax.set_title("light vs SUMO per network" + (f"\n{note}" if note else ""), color="red" if note else "black")
    ax.grid(alpha=0.3, axis="x")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    return save_png(fig, path, dpi=110)

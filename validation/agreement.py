"""Statistics of ``narl validate``: do the two backends agree?

From the ok rows of the requested points (:mod:`.sweep`): per (controller, scale) means
over seeds (:func:`aggregate`); on those, Spearman correlation of light vs SUMO over all
points (waiting, and the fair-accounting figures: passages, arrivals, total time spent),
Kendall tau of the controller ranking at each scale, the ratio light/SUMO per point, the
Pearson r of per-intersection waiting pooled over points, the throughput ratio
(arrivals light/SUMO) and the wall-clock ratio of the two backends (:func:`agreement`).
Agreement targets: the same controller ranking at every scale, Spearman >= 0.9 on
waiting, and every HV-only point within a factor 1.5. Beside the ranking target,
:func:`controller_pairs` says which pairs of controllers each backend can order at all
with the seeds run (a paired t-interval of their waiting difference that excludes 0), so
that a flipped near-tie is told apart from a disagreement, and
:func:`seed_set_reproducibility` measures the noise floor of the targets.
"""
from __future__ import annotations

import math
import warnings
from typing import Any, Iterable, Sequence

import numpy as np
import pandas as pd

from .sweep import BACKENDS, COLUMNS, HV_ONLY, METRIC_COLUMNS, ValidateArgs, row_key

__all__ = ["SPEARMAN_TARGET", "HV_FACTOR_TARGET", "AGREEMENT_METRICS", "PAIR_CONFIDENCE", "SEED_SET_SIZE",
           "ok_runs", "seed_waiting", "aggregate", "agreement", "controller_pairs", "pair_summary", "disjoint_set_pairs",
           "seed_set_reproducibility", "spearman", "kendall", "pearson", "ratio", "finite_pairs"]

#: Agreement targets (docs/fidelity.md).
SPEARMAN_TARGET = 0.9
HV_FACTOR_TARGET = 1.5
#: Metrics compared between the backends in the agreement table: key, label, format.
AGREEMENT_METRICS = (("mean_waiting", "waiting per passage (s)", "{:.2f}"), ("passages", "passages", "{:.0f}"),
                     ("arrived", "arrivals", "{:.0f}"), ("total_time_spent_h", "total time spent (veh-h)", "{:.1f}"))
#: Two-sided confidence level of the paired seed differences in :func:`controller_pairs`.
PAIR_CONFIDENCE = 0.95
#: Seeds per set in :func:`seed_set_reproducibility`: the full run's count.
SEED_SET_SIZE = 3

_INDEX = ("controller", "scale", "backend", "seed")
_MEAN_COLUMNS = list(METRIC_COLUMNS + ("wall_s", "wall_total_s"))


# ================================================================================ correlations
def finite_pairs(a, b) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.asarray(a, float), np.asarray(b, float)
    ok = np.isfinite(a) & np.isfinite(b)
    return a[ok], b[ok]


def _correlation(test, a: Iterable[float], b: Iterable[float]) -> float:
    """``test(a, b).statistic`` on the finite pairs; NaN where it is undefined (fewer than
    two pairs, or a constant side)."""
    a, b = finite_pairs(list(a), list(b))
    if len(a) < 2 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return math.nan
    return float(test(a, b).statistic)


def spearman(a: Iterable[float], b: Iterable[float]) -> float:
    """Spearman rank correlation of paired values (non-finite pairs dropped); NaN if undefined."""
    from scipy import stats

    return _correlation(stats.spearmanr, a, b)


def kendall(a: Iterable[float], b: Iterable[float]) -> float:
    """Kendall tau (tau-b) of two rankings given as scores; 1 = the same order."""
    from scipy import stats

    return _correlation(stats.kendalltau, a, b)


def pearson(a: Iterable[float], b: Iterable[float]) -> float:
    from scipy import stats

    return _correlation(stats.pearsonr, a, b)


def ratio(a: float, b: float) -> float:
    return a / b if (math.isfinite(a) and math.isfinite(b) and b != 0) else math.nan


def _factor(r: float) -> float:
    return max(r, 1.0 / r) if (math.isfinite(r) and r > 0) else math.inf


# ================================================================================ the runs as a table
def ok_runs(rows: Sequence[dict], args: ValidateArgs) -> pd.DataFrame:
    """The ok rows of the requested points (the last one of each), indexed by
    ``(controller, scale, backend, seed)`` in the order of ``args`` (methods, scales,
    backends, then seeds)."""
    by_key = {row_key(r): r for r in rows if r["status"] == "ok"}
    found = [((m, float(sc), b, int(s)), by_key[k]) for m in args.methods for sc in args.scales for b in BACKENDS
             for s in args.seeds if (k := args.key(m, sc, s, b)) in by_key]
    index = pd.MultiIndex.from_tuples([i for i, _ in found], names=_INDEX)
    return pd.DataFrame.from_records([r for _, r in found], index=index, columns=list(COLUMNS))


def seed_waiting(runs: pd.DataFrame, args: ValidateArgs) -> np.ndarray:
    """Waiting of every ``[method, scale, backend, seed]`` of ``args`` from :func:`ok_runs`;
    NaN where the run is missing or failed."""
    shape = (len(args.methods), len(args.scales), len(BACKENDS), len(args.seeds))
    grid = pd.MultiIndex.from_product([list(args.methods), [float(s) for s in args.scales], list(BACKENDS),
                                       [int(s) for s in args.seeds]], names=_INDEX)
    return runs["mean_waiting"].reindex(grid).to_numpy(float).reshape(shape)


def _vec(text: str) -> np.ndarray:
    return np.array(text.split(), float) if text else np.zeros(0)


def _seed_means(runs: pd.DataFrame) -> dict[str, Any]:
    """One (controller, scale, backend)'s runs: ``n``, every metric's mean over the seeds
    (NaN where no seed has a finite value), ``std_waiting``, per-intersection means
    (``pi_waiting``, ``pi_passages``) and the SUMO versions."""
    values = runs[_MEAN_COLUMNS].astype(float)
    means = values.mean().where(np.isfinite(values).any(), math.nan)  # NaN-skipping, like np.nanmean
    d: dict[str, Any] = {"n": len(runs), **means.to_dict()}
    w = values["mean_waiting"]
    d["std_waiting"] = float(w.std(ddof=0)) if np.isfinite(w).any() else math.nan
    pw = [_vec(x) for x in runs["per_intersection_waiting"]]
    pp = [_vec(x) for x in runs["per_intersection_passages"]]
    if pw and len({len(x) for x in pw}) == 1 and len(pw[0]):
        with np.errstate(all="ignore"):
            stack = np.vstack(pw)
            n_fin = np.isfinite(stack).sum(axis=0)
            d["pi_waiting"] = np.where(n_fin > 0, np.nansum(stack, axis=0) / np.maximum(n_fin, 1), np.nan)
            d["pi_passages"] = np.vstack(pp).mean(axis=0)
    d["sumo_version"] = sorted({v for v in runs["sumo_version"] if isinstance(v, str) and v})
    return d


def aggregate(rows: Sequence[dict], args: ValidateArgs) -> dict:
    """Per (controller, scale): ``{backend: {metric: mean over seeds, ...}}`` from the ok rows
    of the requested points; also ``n`` (seeds), ``std_waiting``, per-intersection means
    (``pi_waiting``, ``pi_passages``) and wall times."""
    cells = dict(iter(ok_runs(rows, args).groupby(level=["controller", "scale", "backend"], sort=False)))
    return {(m, float(sc)): {b: _seed_means(cells[(m, float(sc), b)]) for b in BACKENDS if (m, float(sc), b) in cells}
            for m in args.methods for sc in args.scales}


# ================================================================================ agreement and targets
def agreement(agg: dict, methods: Sequence[str], scales: Sequence[float]) -> dict:
    """The agreement metrics and the targets (same ranking, Spearman, HV-only factor) from
    :func:`aggregate`'s output (points that lack a backend are left out)."""
    pts = [(m, float(sc)) for m in methods for sc in scales if len(agg.get((m, float(sc)), {})) == 2]
    res: dict[str, Any] = {"points": pts}

    def col(metric, backend, subset=pts):
        return np.array([agg[p][backend][metric] for p in subset], float)

    res["spearman"] = {k: spearman(col(k, "light"), col(k, "sumo")) for k, _, _ in AGREEMENT_METRICS}
    res["ratio"] = {p: {k: ratio(agg[p]["light"][k], agg[p]["sumo"][k]) for k, _, _ in AGREEMENT_METRICS} for p in pts}
    kt, rank_ok, ranks = {}, {}, {}
    for sc in scales:
        sub = [(m, float(sc)) for m in methods if (m, float(sc)) in pts]
        kt[float(sc)] = {k: kendall(col(k, "light", sub), col(k, "sumo", sub)) for k, _, _ in AGREEMENT_METRICS}
        lw, sw = col("mean_waiting", "light", sub), col("mean_waiting", "sumo", sub)
        order_l = [sub[i][0] for i in np.argsort(lw, kind="stable")]
        order_s = [sub[i][0] for i in np.argsort(sw, kind="stable")]
        ranks[float(sc)] = (order_l, order_s)
        rank_ok[float(sc)] = len(sub) >= 2 and order_l == order_s and bool(np.isfinite(lw).all() and np.isfinite(sw).all())
    res["kendall"] = kt
    res["ranking"] = ranks
    res["ranking_same"] = rank_ok
    # per-intersection waiting, pooled over points
    xs, ys = [], []
    for p in pts:
        a, b = agg[p]["light"].get("pi_waiting"), agg[p]["sumo"].get("pi_waiting")
        if a is not None and b is not None and len(a) == len(b):
            xs.append(a)
            ys.append(b)
    res["pi_light"] = np.concatenate(xs) if xs else np.zeros(0)
    res["pi_sumo"] = np.concatenate(ys) if ys else np.zeros(0)
    res["pearson_per_intersection"] = pearson(res["pi_light"], res["pi_sumo"])
    res["pearson_per_intersection_n"] = int(np.sum(np.isfinite(res["pi_light"]) & np.isfinite(res["pi_sumo"])))
    al, asu = col("arrived", "light").sum(), col("arrived", "sumo").sum()
    res["throughput_ratio"] = ratio(float(al), float(asu))
    res["passages_ratio"] = ratio(float(col("passages", "light").sum()), float(col("passages", "sumo").sum()))
    wl, ws = col("wall_s", "light"), col("wall_s", "sumo")
    res["wall_light_s"], res["wall_sumo_s"] = float(np.nansum(wl)), float(np.nansum(ws))
    res["wall_ratio"] = ratio(res["wall_light_s"], res["wall_sumo_s"])  # light / SUMO
    hv = [p for p in pts if p[0] in HV_ONLY]
    res["hv_factors"] = {p: _factor(res["ratio"][p]["mean_waiting"]) for p in hv}
    res["targets"] = {
        "ranking": bool(rank_ok) and all(rank_ok.values()),
        "spearman": bool(res["spearman"]["mean_waiting"] >= SPEARMAN_TARGET),
        "hv_factor": bool(hv) and all(f <= HV_FACTOR_TARGET for f in res["hv_factors"].values()),
    }
    return res


# ================================================================================ controller pairs
def _paired_difference(wa: np.ndarray, wb: np.ndarray) -> dict:
    """The waiting difference ``wa - wb`` paired by seed: ``n``, ``mean``, ``half`` (the
    half-width of its :data:`PAIR_CONFIDENCE` t-interval) and ``order``."""
    from scipy.stats import ttest_rel

    d = wa - wb
    if not np.isfinite(d).all():
        return {"n": 0, "mean": math.nan, "half": math.nan, "order": None}  # a missing run voids it
    if len(d) < 2:
        return {"n": len(d), "mean": float(d.mean()) if len(d) else math.nan, "half": math.nan, "order": None}
    with warnings.catch_warnings():  # equal differences in every seed: a zero-width interval, not an error
        warnings.simplefilter("ignore", RuntimeWarning)
        ci = ttest_rel(wa, wb).confidence_interval(PAIR_CONFIDENCE)
    low, high = float(ci.low), float(ci.high)
    order = "<" if high < 0 else ">" if low > 0 else "tie"
    return {"n": len(d), "mean": float(d.mean()), "half": (high - low) / 2, "order": order}


def controller_pairs(rows: Sequence[dict], args: ValidateArgs) -> dict:
    """Per scale, for every pair of controllers ``(a, b)``: the paired difference of their
    waiting, ``a - b``, per backend over the seeds (the same seed draws the same departures
    for every controller, so a seed is a pair), as ``{"n", "mean", "half"}`` with ``half``
    the half-width of the :data:`PAIR_CONFIDENCE` t-interval (``scipy.stats.ttest_rel``),
    and ``"order"``: ``"<"`` or ``">"`` when that interval excludes 0, ``"tie"`` when it
    does not (a near-tie that the ranking target cannot resolve with these seeds), ``None``
    with fewer than 2 seeds or a missing run (a missing seed voids the pair rather than
    shrinking it). A diagnostic beside the ranking target, not a replacement for it."""
    w = seed_waiting(ok_runs(rows, args), args)  # [method, scale, backend, seed]
    ms = list(args.methods)
    return {float(sc): [{"a": a, "b": b, **{bk: _paired_difference(w[i, j, bi], w[i + 1 + k, j, bi])
                                            for bi, bk in enumerate(BACKENDS)}}
                        for i, a in enumerate(ms) for k, b in enumerate(ms[i + 1:])]
            for j, sc in enumerate(args.scales)}


def pair_summary(pairs: Sequence[dict]) -> dict:
    """Split one scale's :func:`controller_pairs` into ``agree`` and ``disagree`` (ordered
    in both backends), ``one_sided`` (ordered in one backend, tied in the other) and
    ``tied`` (tied in both); pairs without an order in a backend are left out."""
    out: dict[str, list] = {"agree": [], "disagree": [], "one_sided": [], "tied": []}
    for p in pairs:
        ol, os_ = p["light"]["order"], p["sumo"]["order"]
        if ol is None or os_ is None:
            continue
        if ol == "tie" and os_ == "tie":
            out["tied"].append(p)
        elif "tie" in (ol, os_):
            out["one_sided"].append(p)
        else:
            out["agree" if ol == os_ else "disagree"].append(p)
    return out


# ================================================================================ seed-set reproducibility
def disjoint_set_pairs(n: int, size: int, max_pairs: int) -> list[tuple[tuple[int, ...], tuple[int, ...]]]:
    """Pairs of disjoint ``size``-subsets of ``range(n)`` (each a sorted tuple): all of
    them, each unordered pair once, if there are at most ``max_pairs``; otherwise
    ``max_pairs`` drawn with replacement by a generator seeded with 0 (the same every call)."""
    from itertools import combinations

    n_pairs = math.comb(n, size) * math.comb(n - size, size) // 2
    if n_pairs <= max_pairs:
        sets = list(combinations(range(n), size))
        return [(a, b) for i, a in enumerate(sets) for b in sets[i + 1:] if not set(a) & set(b)]
    rng = np.random.default_rng(0)
    return [(tuple(sorted(p[:size].tolist())), tuple(sorted(p[size:2 * size].tolist())))
            for p in (rng.permutation(n) for _ in range(max_pairs))]


def seed_set_reproducibility(rows: Sequence[dict], args: ValidateArgs, size: int = SEED_SET_SIZE,
                             max_pairs: int = 5000) -> dict | None:
    """The noise floor of the ranking and Spearman targets: how often the comparison that
    they make on means over ``size`` seeds comes out the same from two *disjoint* sets of
    ``size`` seeds of one backend (``"sumo"``, ``"light"``), and between the backends on
    the same set (``"light_vs_sumo"``). Each entry: ``same_ranking`` (fraction of pairs of
    sets per scale), ``same_ranking_all`` (at every scale), ``spearman_median``,
    ``spearman_target`` (fraction >= :data:`SPEARMAN_TARGET`) and ``n`` (comparisons: the
    pairs of :func:`disjoint_set_pairs`; for ``"light_vs_sumo"`` every set that occurs in
    them). None unless there
    are at least ``2 size`` seeds and every point has all of them."""
    seeds = list(args.seeds)
    if size < 1 or len(seeds) < 2 * size:
        return None
    pts = [(m, float(sc)) for m in args.methods for sc in args.scales]
    # [backend, point, seed], points in the order of pts
    w = seed_waiting(ok_runs(rows, args), args).transpose(2, 0, 1, 3).reshape(len(BACKENDS), len(pts), len(seeds))
    if not np.isfinite(w).all():
        return None
    pairs = disjoint_set_pairs(len(seeds), size, max_pairs)
    scale_of = np.array([sc for _, sc in pts])

    def ranks(v: np.ndarray) -> dict:
        return {float(sc): tuple(np.argsort(v[scale_of == float(sc)], kind="stable")) for sc in args.scales}

    def summary(comparisons: list[tuple[np.ndarray, np.ndarray]]) -> dict:
        same = [{sc: ra[sc] == rb[sc] for sc in ra} for ra, rb in ((ranks(a), ranks(b)) for a, b in comparisons)]
        rho = np.array([spearman(a, b) for a, b in comparisons])
        return {"same_ranking": {float(sc): float(np.mean([x[float(sc)] for x in same])) for sc in args.scales},
                "same_ranking_all": float(np.mean([all(x.values()) for x in same])),
                "spearman_median": float(np.nanmedian(rho)),
                "spearman_target": float(np.mean(rho >= SPEARMAN_TARGET)), "n": len(comparisons)}

    def mean(bi: int, subset) -> np.ndarray:
        return w[bi][:, list(subset)].mean(axis=1)

    return {"size": size, "seeds": len(seeds),
            "sumo": summary([(mean(1, a), mean(1, b)) for a, b in pairs]),
            "light": summary([(mean(0, a), mean(0, b)) for a, b in pairs]),
            "light_vs_sumo": summary([(mean(0, a), mean(1, a)) for a in sorted({p for ab in pairs for p in ab})])}

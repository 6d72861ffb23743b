"""Paired comparisons of two methods run on the same seeds.

Two methods run with the same seed see the same departures, so the per-seed difference
removes the demand's own variation: the comparison is the mean of the paired differences
with a 95 % Student-t interval over them (``scipy.stats.t.interval``, n - 1 degrees of
freedom, scale the standard error of the differences). A difference whose interval
contains 0 is a **tie**: the seeds cannot order the two methods on that figure. Fewer
than :data:`MIN_SEEDS` seeds are reported but flagged: three seeds could not order the
methods of the results table.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

MIN_SEEDS = 10  # fewer: the table says so beside every interval
CONFIDENCE = 0.95
#: the fair-accounting figures compared, with their table labels
PAIRED_KEYS = (("mean_waiting", "waiting s"), ("passages", "passages"), ("arrived", "arrivals"),
               ("insertion_queue", "ins. queue"), ("total_time_spent_h", "TTS veh-h"),
               ("conflicts_controlled", "conflicts"), ("collisions", "collisions"))


@dataclass(frozen=True)
class PairedDiff:
    """``a - b`` over the seeds both have: mean and its interval; ``tie`` when 0 is inside."""

    n: int
    mean: float
    low: float
    high: float

    @property
    def tie(self) -> bool:
        return not (self.low > 0 or self.high < 0)  # nan bounds (n < 2): a tie, nothing is shown

    @property
    def enough(self) -> bool:
        return self.n >= MIN_SEEDS

    def cell(self, fmt: str = "{:+.2f}") -> str:
        """``-1.44 [-2.37, -0.51]``, ``tie`` appended when the interval contains 0."""
        if self.n == 0:
            return "-"
        if not math.isfinite(self.low):
            return f"{fmt.format(self.mean)} (n={self.n}: no interval)"
        text = f"{fmt.format(self.mean)} [{fmt.format(self.low)}, {fmt.format(self.high)}]"
        return text + (" tie" if self.tie else "")


def paired_difference(a: dict, b: dict, confidence: float = CONFIDENCE) -> PairedDiff:
    """``a - b`` paired by key (seed -> value): the mean difference over the seeds both
    have, with the Student-t interval of that mean. Seeds only one side has are left out."""
    seeds = sorted(set(a) & set(b))
    d = np.array([float(a[s]) - float(b[s]) for s in seeds], float)
    d = d[np.isfinite(d)]
    n = len(d)
    if n == 0:
        return PairedDiff(0, math.nan, math.nan, math.nan)
    mean = float(d.mean())
    if n < 2:
        return PairedDiff(n, mean, math.nan, math.nan)
    sem = float(stats.sem(d))
    if sem == 0.0:  # every seed gave the same difference: the interval is that point
        return PairedDiff(n, mean, mean, mean)
    low, high = stats.t.interval(confidence, n - 1, loc=mean, scale=sem)
    return PairedDiff(n, mean, float(low), float(high))


def by_seed(rows: list[dict], method: str, key: str) -> dict[int, float]:
    return {int(r["seed"]): float(r[key]) for r in rows if r["method"] == method}


def comparison_pairs(methods: list[str], baselines: tuple[str, ...]) -> list[tuple[str, str]]:
    """Every method against every baseline present (each unordered pair once; a baseline
    against an earlier-listed baseline)."""
    present = [b for b in baselines if b in methods]
    pairs = []
    for a in methods:
        for b in present:
            if a == b or (a in present and present.index(a) < present.index(b)):
                continue
            pairs.append((a, b))
    return pairs


def paired_rows(rows: list[dict], pairs: list[tuple[str, str]]) -> list[dict]:
    """One dict per pair: ``a``, ``b``, ``n`` and a :class:`PairedDiff` per key of PAIRED_KEYS."""
    out = []
    for a, b in pairs:
        diffs = {k: paired_difference(by_seed(rows, a, k), by_seed(rows, b, k)) for k, _ in PAIRED_KEYS}
        out.append({"a": a, "b": b, "n": diffs["mean_waiting"].n, **diffs})
    return out


def paired_table(rows: list[dict], pairs: list[tuple[str, str]], labels: dict | None = None) -> str:
    """Markdown: "paired differences", one row per pair (A - B), one column per figure."""
    labels = labels or {}
    lines = ["Paired differences (method A − method B, the same seeds): mean over seeds "
             f"[{CONFIDENCE:.0%} Student-t interval of the mean paired difference, scipy.stats.t]; "
             "**tie** where the interval contains 0.", "",
             "| A − B | seeds | " + " | ".join(lbl for _, lbl in PAIRED_KEYS) + " |",
             "|---|---|" + "---|" * len(PAIRED_KEYS)]
    few = False
    for p in paired_rows(rows, pairs):
        few |= 0 < p["n"] < MIN_SEEDS
        cells = [f"{labels.get(p['a'], p['a'])} − {labels.get(p['b'], p['b'])}", str(p["n"])]
        for k, _ in PAIRED_KEYS:
            cells.append(p[k].cell("{:+.2f}" if k == "mean_waiting" else "{:+.1f}"))
        lines.append("| " + " | ".join(cells) + " |")
    if few:
        lines += ["", f"Fewer than {MIN_SEEDS} seeds: too few to order methods (run with --runs {MIN_SEEDS} or more)."]
    return "\n".join(lines) + "\n"


def paired_csv_rows(rows: list[dict], pairs: list[tuple[str, str]]):
    """Flat rows (a, b, metric, n, mean, low, high, tie) for ``paired_<backend>.csv``."""
    for p in paired_rows(rows, pairs):
        for k, _ in PAIRED_KEYS:
            d = p[k]
            yield [p["a"], p["b"], k, d.n, d.mean, d.low, d.high, int(d.tie)]

"""Paired statistics of narl evaluate: on synthetic numbers, a known difference is found
and a difference within the noise is called a tie."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from narl_highway.agents.evaluate import EvalArgs, paired_section
from narl_highway.agents.paired import (MIN_SEEDS, PAIRED_KEYS, comparison_pairs, paired_difference, paired_rows,
                                        paired_table)

KEYS = [k for k, _ in PAIRED_KEYS]


def _rows(method, values_by_seed, **fixed):
    return [{"method": method, "seed": s, **{k: fixed.get(k, 0.0) for k in KEYS}, "mean_waiting": v}
            for s, v in values_by_seed.items()]


def test_a_known_paired_difference_is_found_with_the_t_interval():
    rng = np.random.default_rng(0)
    base = rng.normal(20.0, 3.0, 12)  # seeds vary a lot ...
    noise = rng.normal(0.0, 0.2, 12)  # ... the paired difference only a little
    a = {s: base[s] - 1.5 + noise[s] for s in range(12)}
    b = {s: base[s] for s in range(12)}
    d = paired_difference(a, b)
    assert d.n == 12 and not d.tie
    assert d.low < -1.5 < d.high and d.high < 0
    diffs = np.array([a[s] - b[s] for s in range(12)])
    low, high = stats.t.interval(0.95, 11, loc=diffs.mean(), scale=stats.sem(diffs))
    assert (d.low, d.high) == pytest.approx((low, high))
    assert "tie" not in d.cell()
    # unpaired, the seeds' spread (3 s) would hide the 1.5 s: pairing is what finds it
    assert stats.ttest_ind(list(a.values()), list(b.values())).pvalue > 0.05


def test_a_difference_within_the_noise_is_a_tie():
    rng = np.random.default_rng(1)
    a = {s: 20.0 + rng.normal(0, 1.0) for s in range(10)}
    b = {s: 20.0 + rng.normal(0, 1.0) for s in range(10)}
    d = paired_difference(a, b)
    assert d.low < 0 < d.high and d.tie
    assert d.cell().endswith(" tie")


def test_only_common_seeds_are_paired_and_degenerate_cases_are_clear():
    d = paired_difference({0: 1.0, 1: 2.0, 5: 9.0}, {0: 0.0, 1: 1.0, 7: 0.0})
    assert d.n == 2 and d.mean == 1.0 and (d.low, d.high) == (1.0, 1.0) and not d.tie  # a constant difference
    one = paired_difference({0: 1.0}, {0: 0.0})
    assert one.n == 1 and math.isnan(one.low) and one.tie and "no interval" in one.cell()
    assert paired_difference({}, {0: 1.0}).cell() == "-"


def test_pairs_are_every_method_against_each_baseline_once():
    methods = ["hv_signalized", "fcfs", "always_go", "gap"]
    pairs = comparison_pairs(methods, ("hv_signalized", "hv_unsignalized", "fcfs", "always_go"))
    assert pairs == [("fcfs", "hv_signalized"), ("always_go", "hv_signalized"), ("always_go", "fcfs"),
                     ("gap", "hv_signalized"), ("gap", "fcfs"), ("gap", "always_go")]


def test_the_paired_table_names_ties_and_too_few_seeds():
    seeds = range(MIN_SEEDS)
    rows = (_rows("hv_signalized", {s: 20.0 + s for s in seeds}, passages=100.0)
            + _rows("gap", {s: 18.0 + s + 0.1 * (-1) ** s for s in seeds}, passages=100.0))
    (p,) = paired_rows(rows, [("gap", "hv_signalized")])
    assert not p["mean_waiting"].tie and p["mean_waiting"].mean == pytest.approx(-2.0)
    assert p["passages"].tie and p["passages"].mean == 0.0  # identical figures: a tie at 0
    table = paired_table(rows, [("gap", "hv_signalized")], {"hv_signalized": "HV-Signalized"})
    assert "| gap − HV-Signalized | 10 | −" not in table  # numbers keep an ASCII sign
    assert "gap − HV-Signalized | 10 | -2.00 [" in table and "too few" not in table
    few = [r for r in rows if r["seed"] < 3]
    assert "too few to order methods" in paired_table(few, [("gap", "hv_signalized")])


def test_evaluate_report_has_the_paired_section():
    args = EvalArgs(scenario="grid-1x1", methods=("hv_signalized", "always_go"), runs=10)
    rows = (_rows("hv_signalized", {s: 20.0 for s in range(10)})
            + _rows("always_go", {s: 19.0 + 0.01 * s for s in range(10)}))
    text = paired_section(rows, args)
    assert "Paired differences" in text and "Always-Go (60% RV) − HV-Signalized | 10 |" in text

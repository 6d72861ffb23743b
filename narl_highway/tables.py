"""The fair-accounting metrics table that ``narl simulate`` prints, for scripts too.

    from narl_highway.tables import metrics_table
    rich.console.Console().print(metrics_table([("mine", summary), ("always Go", other)], "grid-1x1"))

``summary`` is ``engine.metrics.summary()`` (or ``run_episode(...).metrics``).
"""
from __future__ import annotations

import math

from rich.table import Table

#: (summary key, label, format) of each row, waiting beside everything fair accounting needs
METRIC_ROWS = [
    ("mean_waiting", "mean waiting per passage (s)", "{:.2f}"), ("queue_waiting", "queue waiting, Wang et al. (s)", "{:.1f}"),
    ("passages", "passages in window", "{}"), ("departures", "departures", "{}"), ("inserted", "inserted", "{}"),
    ("arrived", "arrived", "{}"), ("active", "still in network", "{}"), ("insertion_queue", "queued for insertion", "{}"),
    ("total_time_spent_h", "total time spent (veh-h)", "{:.1f}"), ("mean_travel_time", "mean travel time (s)", "{:.1f}"),
    ("conflicts_controlled", "conflicts (controlled)", "{}"), ("conflicts", "conflicts (all junctions)", "{}"),
    ("collisions", "hard collisions", "{}"), ("forced_commits", "forced commits", "{}"),
    ("merge_overlaps", "merge overlaps (rare)", "{}"),
    ("max_rv_hold", "longest RV hold (s)", "{:.0f}"), ("rv_share_spread", "RV share spread (std)", "{:.3f}"),
]


def metrics_table(rows: list[tuple[str, dict]], title: str) -> Table:
    """Metrics as rows, runs as columns (reads well in an 80-column terminal)."""
    t = Table(title=title)
    t.add_column("metric")
    for name, _ in rows:
        t.add_column(name, justify="right")
    for key, label, fmt in METRIC_ROWS:
        cells = []
        for _, s in rows:
            v = s[key]
            cells.append("-" if isinstance(v, float) and math.isnan(v) else fmt.format(v))
        t.add_row(label, *cells)
    return t

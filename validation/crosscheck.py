"""``narl validate``: replay the same demand on both backends and report whether they agree.

For every (controller, demand scale, seed) the same realized departure list (one seed
draws it: :func:`narl_highway.simulation.make_departures`) runs once on the lightweight
engine and once on libsumo, with the same step length, duration and measurement window
(docs/semantics.md, docs/fidelity.md).

- Controllers: ``hv_signalized`` (all HVs, signals), ``hv_unsignalized`` (all HVs,
  priority rules on the traffic-lights-discarded net), ``fcfs`` and ``always_go`` (rule
  RVs at ``rv_rate``), and any trained checkpoint (``checkpoints={"narl": PATH}``), which
  runs through the gym environment (``backend="light"`` / ``"sumo"``) exactly as
  :mod:`narl_highway.agents.evaluate` does, greedy.
- Light runs are made in this process; every SUMO run is a fresh *spawned* process
  (:func:`.isolation.run_isolated_many`; libsumo holds one simulation per process). A run
  that raises, crashes or times out is recorded as ``failed`` for its point, with the
  error; the other points go on.
- Results are written to ``<out_dir>/results.csv`` after every run (atomically). A rerun
  with the same settings skips the points that are done and retries the failed ones. A
  row belongs to a run's settings through its scenario, duration, measurement window,
  RV rate and checkpoint path, so different settings can share a folder without mixing.
- The report (``report.md``, ``waiting.png``, ``per_intersection.png``) is written from
  the rows of the requested points. If any point is missing it is titled INCOMPLETE,
  lists the missing points with their errors, and evaluates no target.

The work is split by concern: :mod:`.sweep` (settings, one run, the run loop, the
results CSV), :mod:`.agreement` (the statistics and the targets) and :mod:`.report`
(``report.md`` and the plots). This module runs them in order and re-exports their
public names.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable

from narl_highway.results_folder import check_settings, checkpoint_digests, plugin_digests

from .agreement import (aggregate, agreement, controller_pairs, disjoint_set_pairs, kendall, pair_summary, pearson,
                        seed_set_reproducibility, spearman)
from .report import LABELS, write_report
from .sweep import (HV_ONLY, KEY_COLUMNS, METRIC_COLUMNS, QUICK, RULE_CONTROLLERS, ValidateArgs, adopt_sumo_rows,
                    preflight, read_rows, resolve_args, row_key, run_missing, run_point, write_rows)

__all__ = ["ValidateArgs", "QUICK", "RULE_CONTROLLERS", "HV_ONLY", "LABELS", "KEY_COLUMNS", "METRIC_COLUMNS",
           "resolve_args", "preflight", "run_point", "run_validation", "aggregate", "agreement", "controller_pairs",
           "pair_summary", "disjoint_set_pairs", "seed_set_reproducibility", "spearman", "kendall", "pearson",
           "write_report", "read_rows", "write_rows", "row_key"]


def run_validation(args: ValidateArgs, progress: bool = True, runner: Callable | None = None,
                   check: bool = True, executor: str = "process", retries: int = 0, address: str | None = None) -> dict:
    """Run the missing points, then write the report. Returns ``executed`` (runs made by
    this call), ``failed`` (labels and errors of this call's failures), ``finished_before``
    (points already done before this call), ``complete``,
    ``missing`` and the paths (``csv``, ``report``, ``plots``) and ``agreement``.

    ``runner`` replaces :func:`run_point` (tests); ``check=False`` skips :func:`preflight`;
    ``executor``, ``retries`` and ``address``: where the SUMO runs go and how often a failed
    one is made again (:func:`.sweep.run_jobs`)."""
    if check:
        preflight(args)
    else:
        args.validate()
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "results.csv"
    # scenario, duration, window, RV rate and checkpoint path are in each row's key
    # plug-ins are keyed by name in the rows: their files' digests guard against an edit in between
    check_settings(out, {"checkpoints": {**checkpoint_digests(args.checkpoints), **plugin_digests(args.plugins)},
                         "light_options": dict(args.light_options)}, defaults={"light_options": {}})
    rows = read_rows(csv_path)
    if args.sumo_rows_from and adopt_sumo_rows([args], rows, args.sumo_rows_from):
        write_rows(csv_path, rows)
    ok_before = {row_key(r) for r in rows if r["status"] == "ok"}
    finished_before = sum(args.key(*p) in ok_before for p in args.points())  # failed ones are retried
    executed, failed = run_missing(args, rows, csv_path, runner or run_point, progress, executor=executor,
                                   retries=retries, address=address)
    report = write_report(args, rows)
    report.update(executed=executed, failed=failed, finished_before=finished_before, csv=str(csv_path))
    return report

"""``narl validate --suite``: the cross-check over a suite of networks, in one results folder.

The suite (:func:`suite_networks`) is what ``narl scenario list`` offers that can be run
here: Colorado, the built-in grids (:data:`GRIDS`), the shipped real networks
(``scenarios/suite/``) and the generated ones (built at first use). Each network is a
:class:`.sweep.ValidateArgs` with the suite's seeds, scales, controllers and window; all
of them share one ``results.csv`` (its ``scenario`` column tells the networks apart, and
every row's key holds the settings its numbers depend on), so the folder resumes as the
single-network one does: a rerun skips the points that are done and retries the failed
ones. The SUMO runs of every network go to one executor (:mod:`.executors`: the local
process pool, or Ray), so a cluster sees the whole suite at once.

The statistics and the report are in :mod:`.suite_report`.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

from narl_highway.results_folder import check_settings, checkpoint_digests

from .sweep import RULE_CONTROLLERS, ValidateArgs, adopt_sumo_rows, read_rows, run_jobs, run_point, todo_points, write_rows

__all__ = ["GRIDS", "SUITE_FULL", "SUITE_QUICK", "SuiteArgs", "suite_networks", "resolve_suite_args", "run_suite"]

#: the built-in grids in the suite (``grid-RxC`` is generated at first use)
GRIDS = ("grid-2x2", "grid-3x3")


def suite_networks() -> tuple[str, ...]:
    """Colorado, :data:`GRIDS`, the shipped real networks, then the generated ones."""
    from narl_highway.scenarios.suite import GENERATED, committed_names

    return ("colorado_springs", *GRIDS, *committed_names(), *GENERATED)


#: The suite as the issue measures it: every network, 2 demand scales, the 4 rule
#: controllers, 1,000 s with the last 700 s measured; 6 seeds, enough for the paired
#: intervals of the controller pairs to order a pair at all.
SUITE_FULL = dict(scenarios=None, seeds=(0, 1, 2, 3, 4, 5), scales=(0.75, 1.0), controllers=tuple(RULE_CONTROLLERS),
                  duration=1000.0, measure_last=700.0, out_dir="runs/validate-suite")
#: ``--suite --quick`` for CI: 3 small shipped networks (nothing to generate), 1 scale,
#: 2 controllers, 300 s.
SUITE_QUICK = dict(scenarios=("grid-2x2", "cologne1", "ingolstadt1"), seeds=(0,), scales=(1.0,),
                   controllers=("hv_signalized", "fcfs"), duration=300.0, measure_last=200.0,
                   out_dir="runs/validate-suite-quick")


@dataclass
class SuiteArgs:
    """The suite's settings: ``base`` holds everything but the network (its ``scenario``
    is ignored); :meth:`network` gives one network's :class:`ValidateArgs`."""

    scenarios: tuple[str, ...]
    base: ValidateArgs = field(default_factory=ValidateArgs)

    @property
    def out_dir(self) -> str:
        return self.base.out_dir

    def network(self, name: str) -> ValidateArgs:
        return replace(self.base, scenario=name)

    def networks(self) -> list[ValidateArgs]:
        return [self.network(n) for n in self.scenarios]

    def validate(self) -> None:
        if not self.scenarios:
            raise ValueError("no networks in the suite")
        if len(set(self.scenarios)) != len(self.scenarios):
            raise ValueError(f"networks listed twice: {', '.join(self.scenarios)}")
        self.base.validate()

    def points(self) -> list[tuple[str, tuple]]:
        return [(a.scenario, p) for a in self.networks() for p in a.points()]


def resolve_suite_args(quick: bool = False, scenarios=None, **given: Any) -> SuiteArgs:
    """Suite arguments from :data:`SUITE_FULL` (or :data:`SUITE_QUICK`), overridden by every
    given value that is not None (the :func:`.sweep.resolve_args` names; ``scenarios`` a
    sequence of network names, default the whole suite)."""
    from .sweep import resolve_args

    preset = dict(SUITE_QUICK if quick else SUITE_FULL)
    names = scenarios if scenarios is not None else (preset.pop("scenarios") or suite_networks())
    preset.pop("scenarios", None)
    preset.update({k: v for k, v in given.items() if v is not None})
    base = resolve_args(False, **{**preset, "scenario": "-"})
    return SuiteArgs(tuple(str(n) for n in names), base)


def preflight_suite(args: SuiteArgs) -> str:
    """:func:`.sweep.preflight` for every network (each loads, validates and fits the
    checkpoints); returns the SUMO version."""
    from .sweep import preflight

    args.validate()
    version = ""
    for a in args.networks():
        version = preflight(a)
    return version


def run_suite(args: SuiteArgs, progress: bool = True, runner: Callable | None = None, check: bool = True,
              executor: str = "process", retries: int = 0, address: str | None = None) -> dict:
    """Run the suite's missing points (every network, one executor), then write the suite
    report. Returns what :func:`.suite_report.write_suite_report` returns, plus
    ``executed``, ``failed``, ``finished_before`` and ``csv``."""
    from .suite_report import write_suite_report

    if check:
        preflight_suite(args)
    else:
        args.validate()
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "results.csv"
    check_settings(out, {"checkpoints": checkpoint_digests(args.base.checkpoints),
                         "light_options": dict(args.base.light_options)}, defaults={"light_options": {}})
    rows = read_rows(csv_path)
    if args.base.sumo_rows_from and adopt_sumo_rows(args.networks(), rows, args.base.sumo_rows_from):
        write_rows(csv_path, rows)
    jobs = [(a, p) for a in args.networks() for p in todo_points(a, rows)]
    finished_before = len(args.points()) - len(jobs)
    executed, failed = run_jobs(jobs, rows, csv_path, runner or run_point, progress, executor=executor,
                                retries=retries, address=address)
    report = write_suite_report(args, rows)
    report.update(executed=executed, failed=failed, finished_before=finished_before, csv=str(csv_path))
    return report

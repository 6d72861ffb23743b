"""The runs of ``narl validate``: its settings, one run, the run loop and the results CSV.

A *point* is ``(controller, scale, seed, backend)``; :class:`ValidateArgs` lists the
requested ones and gives each its row key (the point plus the settings its numbers
depend on: scenario, duration, measurement window, RV rate, checkpoint path or plug-in
spec), so
different settings can share a results folder without mixing. :func:`run_point` makes
one run (module-level, so that it runs in a spawned process for SUMO);
:func:`run_missing` runs the requested points that have no ok row and rewrites the CSV
after every run. Statistics are in :mod:`.agreement`, the report in :mod:`.report`.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from narl_highway.controllers import junction_mode
from narl_highway.engine.config import EngineConfig
from narl_highway.fileio import atomic_write_csv
from narl_highway.results_folder import (ENGINE_REVISION, SUMO_BACKEND_REVISION, folder_settings, read_results_csv,
                                         same_backend_revision)

__all__ = ["ValidateArgs", "QUICK", "FULL", "RULE_CONTROLLERS", "HV_ONLY", "BACKENDS", "KEY_COLUMNS",
           "METRIC_COLUMNS", "COLUMNS", "resolve_args", "check_light_options", "parse_light_options",
           "adopt_sumo_rows", "preflight", "run_point", "run_missing", "missing_points", "label", "row_key",
           "read_rows", "write_rows", "run_jobs", "todo_points"]

#: controller -> (junction mode, uses the RV rate, rule controller name or None), from the
#: one name -> mode mapping (narl_highway.controllers.junction_mode)
RULE_CONTROLLERS = {name: (junction_mode(name), junction_mode(name) == "rv", name if junction_mode(name) == "rv" else None)
                    for name in ("hv_signalized", "hv_unsignalized", "fcfs", "always_go")}
HV_ONLY = ("hv_signalized", "hv_unsignalized")
BACKENDS = ("light", "sumo")

#: The reduced variant for CI (``--quick``): same code path, small grid, short runs.
QUICK = dict(scenario="grid-2x2", seeds=(0,), scales=(0.5, 1.0), controllers=("hv_signalized", "fcfs"),
             duration=300.0, measure_last=200.0, out_dir="runs/validate-quick")
FULL = dict(scenario="colorado_springs", seeds=(0, 1, 2), scales=(0.5, 0.75, 1.0, 1.25),
            controllers=tuple(RULE_CONTROLLERS), duration=1500.0, measure_last=1000.0, out_dir="runs/validate")

# -- CSV layout ----------------------------------------------------------------------------
KEY_COLUMNS = ("scenario", "duration", "measure_last", "rv_rate", "controller", "checkpoint", "scale", "seed", "backend")
METRIC_COLUMNS = ("mean_waiting", "mean_waiting_hv", "mean_waiting_rv", "queue_waiting", "passages", "departures",
                  "inserted", "arrived", "arrived_in_window", "insertion_queue", "total_time_spent_h",
                  "vehicle_hours_in_network", "insertion_delay_h", "mean_travel_time", "conflicts",
                  "conflicts_controlled", "rv_conflicts", "collisions", "forced_commits", "max_rv_hold",
                  "rv_share_spread", "vehicle_updates", "teleports", "sumo_collisions", "stop_refusals")
RUN_COLUMNS = ("status", "error", "sumo_version", "wall_s", "wall_total_s", "finished_at")
ARRAY_COLUMNS = ("per_intersection_waiting", "per_intersection_passages")
COLUMNS = KEY_COLUMNS + RUN_COLUMNS + METRIC_COLUMNS + ARRAY_COLUMNS
_FLOAT_KEYS = ("duration", "measure_last", "rv_rate", "scale")
_FLOAT_COLUMNS = set(METRIC_COLUMNS) | {"wall_s", "wall_total_s"}


@dataclass
class ValidateArgs:
    scenario: str = FULL["scenario"]
    seeds: tuple[int, ...] = FULL["seeds"]
    scales: tuple[float, ...] = FULL["scales"]
    controllers: tuple[str, ...] = FULL["controllers"]
    checkpoints: dict[str, str] = field(default_factory=dict)  # method name -> checkpoint path (a controller each)
    plugins: dict[str, str] = field(default_factory=dict)  # method name -> controller spec (a controller each)
    duration: float = FULL["duration"]  # s simulated per run
    measure_last: float = FULL["measure_last"]  # s at the end of each run where the metrics are measured
    rv_rate: float = 0.6  # RV share for the RV controllers (HV-only controllers: 0)
    out_dir: str = FULL["out_dir"]
    workers: int = 1  # SUMO processes at a time
    timeout: float | None = 3600.0  # s per SUMO run, then it is killed and recorded as failed
    device: str = "cpu"  # torch device for checkpoint policies
    #: engine config fields for the light backend only (a right-of-way rule judged against
    #: SUMO's rows, e.g. ``{"foe_visibility": 4.5}``); recorded in settings.json, so a
    #: folder never mixes light rows made under different rules
    light_options: dict[str, Any] = field(default_factory=dict)
    #: a results folder whose ok SUMO rows for the requested points are copied in before
    #: any run (SUMO's rows do not depend on ``light_options``); "" for none
    sumo_rows_from: str = ""

    @property
    def methods(self) -> tuple[str, ...]:
        """The controllers, then the checkpoint policies, then the plug-ins (in the order given)."""
        return (tuple(self.controllers) + tuple(m for m in self.checkpoints if m not in self.controllers)
                + tuple(m for m in self.plugins if m not in self.controllers and m not in self.checkpoints))

    @property
    def measure_start(self) -> float:
        return float(self.duration) - float(self.measure_last)

    def validate(self) -> None:
        for c in self.controllers:
            if c not in RULE_CONTROLLERS:
                hint = " (trained policies are passed as --checkpoint METHOD=PATH)" if c in ("narl", "local_rl") else ""
                raise ValueError(f"unknown controller {c!r}; known: {', '.join(RULE_CONTROLLERS)}{hint}")
        for m, p in self.checkpoints.items():
            if m in RULE_CONTROLLERS:
                raise ValueError(f"checkpoint name {m!r} is a rule controller's; name the policy otherwise (e.g. narl)")
            if not m or "," in m:
                raise ValueError(f"bad checkpoint name {m!r}")
            if not Path(p).is_file():
                raise FileNotFoundError(f"checkpoint for {m!r} not found: {p}")
        for m, spec in self.plugins.items():
            if m in RULE_CONTROLLERS or m in self.checkpoints or not m or "," in m:
                raise ValueError(f"plug-in name {m!r} is taken or empty; name it otherwise")
            from narl_highway.controllers import resolve_controller

            resolve_controller(spec, name=m, device=self.device)  # a clear error before any run
        if not self.methods:
            raise ValueError("no controllers to validate")
        if len(set(self.controllers)) != len(self.controllers):
            raise ValueError(f"controllers listed twice: {self.controllers}")
        if not self.seeds:
            raise ValueError("no seeds")
        if any(int(s) < 0 for s in self.seeds) or len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"seeds must be distinct non-negative integers, got {self.seeds}")
        if not self.scales:
            raise ValueError("no demand scales")
        if any(not (math.isfinite(s) and s > 0) for s in self.scales) or len(set(self.scales)) != len(self.scales):
            raise ValueError(f"demand scales must be distinct positive numbers, got {self.scales}")
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"duration must be a positive number of seconds, got {self.duration!r}")
        if not (0 < self.measure_last <= self.duration):
            raise ValueError(f"measure_last must be in (0, duration = {self.duration:g}], got {self.measure_last!r}")
        if not (0.0 <= self.rv_rate <= 1.0):
            raise ValueError(f"rv_rate must be in [0, 1], got {self.rv_rate!r}")
        if int(self.workers) < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers!r}")
        if self.timeout is not None and not (self.timeout > 0):
            raise ValueError(f"timeout must be a positive number of seconds, got {self.timeout!r}")
        check_light_options(self.light_options)
        if self.sumo_rows_from and not (Path(self.sumo_rows_from) / "results.csv").is_file():
            raise FileNotFoundError(f"no results.csv to take SUMO rows from in {self.sumo_rows_from}")

    def points(self) -> list[tuple[str, float, int, str]]:
        """Every requested (controller, scale, seed, backend)."""
        return [(m, float(sc), int(s), b) for m in self.methods for sc in self.scales for s in self.seeds for b in BACKENDS]

    def key(self, controller: str, scale: float, seed: int, backend: str) -> tuple:
        return (self.scenario, float(self.duration), float(self.measure_last), float(self.rv_rate), controller,
                self.checkpoints.get(controller, "") or self.plugins.get(controller, ""), float(scale), int(seed), backend)


#: engine fields a validation sets itself or that define what both backends measure (the
#: run's mode, window, step, vehicle types, insertion speed, the zone and waiting speed of
#: the waiting figure, the conflict definition), so not light options
_RUN_OWNED = ("junction_mode", "step_length", "measure_start", "measure_end", "hv", "rv", "depart_speed",
              "control_zone_length", "waiting_speed", "conflict_timing")


def check_light_options(options: dict) -> None:
    """A clear error for light options that are not engine config fields, are set by the
    validation itself, or have values the engine refuses."""
    known = {f.name for f in fields(EngineConfig)} - set(_RUN_OWNED)
    for k in options:
        if k in _RUN_OWNED:
            raise ValueError(f"light option {k!r} is set by the validation itself (both backends must share it)")
        if k not in known:
            raise ValueError(f"unknown light option {k!r}; engine options: {', '.join(sorted(known))}")
    replace(EngineConfig(), **options).validate()


def parse_light_options(items: Sequence[str]) -> dict[str, Any]:
    """``["foe_visibility=4.5", "lane_change=pass_standing"]`` -> a dict: numbers as
    floats, ``true``/``false`` as booleans, the rest as text."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key, text = key.strip(), text.strip()
        if not sep or not key or not text:
            raise ValueError(f"a light option is KEY=VALUE, got {item!r}")
        if key in out:
            raise ValueError(f"light option {key!r} given twice")
        if text.lower() in ("true", "false"):
            out[key] = text.lower() == "true"
        else:
            try:
                out[key] = float(text)
            except ValueError:
                out[key] = text
    ints = {f.name for f in fields(EngineConfig) if type(f.default) is int}
    for k, v in out.items():  # a count given as 8 is the int the engine expects
        if k in ints and isinstance(v, float) and v.is_integer():
            out[k] = int(v)
    check_light_options(out)
    return out


def adopt_sumo_rows(networks: Sequence[ValidateArgs], rows: list[dict], source: str | Path) -> int:
    """Copy the ok SUMO rows of ``source``'s results for the requested points of
    ``networks`` (one :class:`ValidateArgs` per network) into ``rows`` where ``rows`` has
    none ok; returns how many. ``source`` must have been made with this SUMO backend (on a
    revision since it last changed: :func:`~narl_highway.results_folder.same_backend_revision`)."""
    source = Path(source)
    rev = folder_settings(source).get("engine_revision")
    if not same_backend_revision(rev, "sumo"):
        raise ValueError(f"{source} was made on engine revision {rev}, this is {ENGINE_REVISION} (its SUMO backend "
                         f"since revision {SUMO_BACKEND_REVISION}): its SUMO rows are not this backend's")
    wanted = {a.key(*p) for a in networks for p in a.points() if p[3] == "sumo"}
    index = {row_key(r): i for i, r in enumerate(rows)}
    n = 0
    for r in read_rows(source / "results.csv"):
        k = row_key(r)
        if r["backend"] != "sumo" or r["status"] != "ok" or k not in wanted:
            continue
        if k in index:
            if rows[index[k]]["status"] == "ok":
                continue
            rows[index[k]] = r
        else:
            index[k] = len(rows)
            rows.append(r)
        n += 1
    return n


def resolve_args(quick: bool = False, **given: Any) -> ValidateArgs:
    """Arguments from the full defaults (or ``QUICK``), overridden by every given value that is not None."""
    base = dict(QUICK if quick else FULL)
    base.update({k: v for k, v in given.items() if v is not None})
    for k in ("seeds", "scales", "controllers"):
        base[k] = tuple(base[k])
    base["seeds"] = tuple(int(s) for s in base["seeds"])
    base["scales"] = tuple(float(s) for s in base["scales"])
    for k in ("checkpoints", "plugins", "light_options"):
        if k in base:
            base[k] = dict(base[k])
    return ValidateArgs(**base)


def label(point) -> str:
    c, sc, s, b = point
    return f"{c} x{sc:g} seed {s} {b}"


# ================================================================================ one run
def _flat(summary: dict) -> dict:
    out = {k: float(summary[k]) if summary.get(k) is not None else math.nan for k in METRIC_COLUMNS if k in summary}
    out["per_intersection_waiting"] = " ".join(f"{x:.3f}" for x in np.asarray(summary["per_intersection_waiting"], float))
    out["per_intersection_passages"] = " ".join(str(int(x)) for x in np.asarray(summary["per_intersection_passages"]))
    out["sumo_version"] = str(summary.get("sumo_version") or "")
    return out


def run_point(scenario: str, controller: str, backend: str, seed: int, scale: float, duration: float,
              measure_start: float, rv_rate: float, checkpoint: str | None = None, device: str = "cpu",
              plugin: str | None = None, light_options: dict | None = None) -> dict:
    """One run; returns the flat metrics (``METRIC_COLUMNS``, per-intersection arrays as
    text), ``sumo_version`` and ``wall_s`` (seconds in the run loop) / ``wall_total_s``
    (build + run + close). ``controller`` is a built-in name, run by the checkpoint or
    plug-in spec when one is given; ``light_options`` are engine config fields for a light
    run (:attr:`ValidateArgs.light_options`). Module-level, so it runs in a spawned process
    for SUMO."""
    from narl_highway.controllers import resolve_controller, run_episode

    t_total = time.perf_counter()
    res = resolve_controller(checkpoint or plugin or controller, name=controller, device=device)
    if res.is_checkpoint:
        import torch

        torch.set_num_threads(1)
    ep = run_episode(scenario, res, backend=backend, seed=seed, duration=duration, measure_start=measure_start,
                     rv_rate=rv_rate if res.answers_rvs else 0.0, demand_scale=scale, device=device,
                     **((light_options or {}) if backend == "light" else {}))
    out = _flat(ep.metrics)
    out["wall_s"] = ep.wall_s
    out["wall_total_s"] = time.perf_counter() - t_total
    return out


# ================================================================================ preflight
def preflight(args: ValidateArgs) -> str:
    """Check everything that can be checked before any work; returns the SUMO version.

    Raises ``ValueError``/``FileNotFoundError`` for bad arguments, an unknown scenario
    (``ScenarioError``) or a checkpoint that does not fit the scenario (its observation
    layout), and :class:`.sumo_runtime.SumoUnavailableError` when SUMO is missing or broken.
    """
    from narl_highway.scenario import load_scenario

    from .sumo_runtime import check_sumo

    args.validate()
    version = check_sumo()
    sc = load_scenario(args.scenario)
    sc.validate()
    if args.checkpoints:
        from narl_highway.agents.policy import PolicyController

        for path in args.checkpoints.values():
            PolicyController(path, device=args.device).check_scenario(sc)
    return version


# ================================================================================ the run loop
def _point_kwargs(args: ValidateArgs, controller: str, scale: float, seed: int, backend: str) -> dict:
    return dict(scenario=args.scenario, controller=controller, backend=backend, seed=int(seed), scale=float(scale),
                duration=float(args.duration), measure_start=args.measure_start, rv_rate=float(args.rv_rate),
                checkpoint=args.checkpoints.get(controller) or None, device=args.device,
                plugin=args.plugins.get(controller) or None,
                **({"light_options": dict(args.light_options)} if backend == "light" and args.light_options else {}))


def run_missing(args: ValidateArgs, rows: list[dict], csv_path: str | Path, runner: Callable = run_point,
                progress: bool = True, executor: str = "process", retries: int = 0,
                address: str | None = None) -> tuple[int, list[tuple[str, str]]]:
    """Run the requested points of ``args`` that have no ok row in ``rows``
    (:func:`run_jobs`). Returns the runs made and the (label, error) of the failed ones."""
    return run_jobs([(args, p) for p in todo_points(args, rows)], rows, csv_path, runner, progress,
                    executor=executor, retries=retries, address=address)


def todo_points(args: ValidateArgs, rows: Sequence[dict]) -> list[tuple]:
    """The requested points of ``args`` without an ok row."""
    ok = {row_key(r) for r in rows if r["status"] == "ok"}
    return [p for p in args.points() if args.key(*p) not in ok]


def run_jobs(jobs: Sequence[tuple[ValidateArgs, tuple]], rows: list[dict], csv_path: str | Path,
             runner: Callable = run_point, progress: bool = True, executor: str = "process", retries: int = 0,
             address: str | None = None) -> tuple[int, list[tuple[str, str]]]:
    """Run ``jobs`` (``(args, point)`` pairs; the args of one job give its settings, so
    one call can run the points of several scenarios): light runs in this process, SUMO
    runs each in a fresh spawned process through ``executor`` (:mod:`.executors`:
    ``"process"``, ``args.workers`` at a time, or ``"ray"``). Each result (ok, or failed
    with its error) replaces its point's row in ``rows`` or is appended, and ``csv_path``
    is rewritten after every run (an interruption loses at most the runs in flight). A
    failed run is recorded, then made again up to ``retries`` more times in this call.
    Returns the runs made (attempts) and the (label, error) of the runs still failed."""
    from tqdm import tqdm

    from .executors import execute

    index = {row_key(r): i for i, r in enumerate(rows)}
    last_error: dict[tuple, tuple[str, str]] = {}
    made = 0
    several = len({a.scenario for a, _ in jobs}) > 1

    def _job_label(a: ValidateArgs, point) -> str:
        return f"{a.scenario}: {label(point)}" if several else label(point)

    def record(a: ValidateArgs, point, value: dict | None, error: str, wall_total: float | None = None) -> None:
        row = {k: v for k, v in zip(KEY_COLUMNS, a.key(*point))}
        row.update({k: math.nan for k in METRIC_COLUMNS}, per_intersection_waiting="", per_intersection_passages="",
                   sumo_version="", wall_s=math.nan, wall_total_s=math.nan)
        if value is not None:
            row.update(value)
            if wall_total is not None:
                row["wall_total_s"] = wall_total  # the SUMO process, start-up included
        row["status"] = "ok" if value is not None else "failed"
        row["error"] = "" if value is not None else " ".join(error.split())[:500]
        row["finished_at"] = time.strftime("%Y-%m-%dT%H:%M:%S")
        k = row_key(row)
        if k in index:
            rows[index[k]] = row
        else:
            index[k] = len(rows)
            rows.append(row)
        write_rows(csv_path, rows)
        if value is None:
            last_error[k] = (_job_label(a, point), row["error"])
        else:
            last_error.pop(k, None)

    todo = list(jobs)
    with tqdm(total=len(todo), desc="validate", unit="run", disable=not progress) as bar:
        for attempt in range(int(retries) + 1):
            if not todo:
                break
            if attempt:
                bar.total += len(todo)
                bar.refresh()
            failed_now: list[tuple[ValidateArgs, tuple]] = []
            light = [j for j in todo if j[1][3] == "light"]
            sumo = [j for j in todo if j[1][3] == "sumo"]
            if light and runner is run_point and attempt == 0:
                for a in {a.scenario: a for a, _ in light}.values():
                    _warm_up(a)
            for a, p in light:
                bar.set_postfix_str(_job_label(a, p))
                try:
                    record(a, p, runner(**_point_kwargs(a, *p)), "")
                except Exception as exc:  # noqa: BLE001 -- recorded for the point; the others go on
                    record(a, p, None, f"{type(exc).__name__}: {exc}")
                    failed_now.append((a, p))
                made += 1
                bar.update(1)
            if sumo:
                a0 = sumo[0][0]
                labels = [_job_label(a, p) for a, p in sumo]
                for i, res in execute(runner, [_point_kwargs(a, *p) for a, p in sumo], labels, executor=executor,
                                      workers=int(a0.workers), timeout=a0.timeout, address=address):
                    a, p = sumo[i]
                    bar.set_postfix_str(f"done: {labels[i]}")
                    if res.ok:
                        record(a, p, res.value, "", wall_total=res.wall_s)
                    else:
                        record(a, p, None, res.error.summary if res.error is not None else "unknown failure")
                        failed_now.append((a, p))
                    made += 1
                    bar.update(1)
            todo = failed_now
    return made, list(last_error.values())


def _warm_up(args: ValidateArgs) -> None:
    """A short untimed light run per junction mode, so that compilation and first-call
    caches do not count in the first timed run's wall time."""
    from narl_highway.engine.controllers import make_controller
    from narl_highway.simulation import make_engine

    modes = {RULE_CONTROLLERS[m] for m in args.controllers} | ({RULE_CONTROLLERS["always_go"]} if args.plugins else set())
    for mode, uses_rv, rule in modes:
        try:
            eng = make_engine(args.scenario, duration=min(30.0, float(args.duration)), seed=0,
                              rv_rate=float(args.rv_rate) if uses_rv else 0.0, junction_mode=mode, measure_start=0.0)
            eng.run(make_controller(rule) if rule else None)
        except Exception:  # noqa: BLE001 -- the timed run reports the error for its point
            pass


def missing_points(args: ValidateArgs, rows: Sequence[dict]) -> list[tuple[tuple, str]]:
    """The requested points without an ok row, each with why (``not run`` or its error)."""
    by_key = {row_key(r): r for r in rows}
    missing = []
    for p in args.points():
        r = by_key.get(args.key(*p))
        if r is None or r["status"] != "ok":
            missing.append((p, "not run" if r is None else f"failed: {r['error']}"))
    return missing


# ================================================================================ the results CSV
def row_key(r: dict) -> tuple:
    """A row's :meth:`ValidateArgs.key`."""
    return (str(r["scenario"]), float(r["duration"]), float(r["measure_last"]), float(r["rv_rate"]),
            str(r["controller"]), str(r["checkpoint"] or ""), float(r["scale"]), int(r["seed"]), str(r["backend"]))


def _parse_row(r: dict) -> None:
    for k in _FLOAT_KEYS:
        r[k] = float(r[k])
    r["seed"] = int(r["seed"])
    for k in _FLOAT_COLUMNS:
        v = r.get(k, "")
        r[k] = float(v) if v not in ("", None) else math.nan
    for k in COLUMNS:
        r.setdefault(k, "")


def read_rows(path: str | Path) -> list[dict]:
    """The rows of ``results.csv``; a cut last line is dropped with a warning (its run is
    made again), a corrupt file is an error naming it (:func:`read_results_csv`)."""
    return read_results_csv(path, KEY_COLUMNS + ("status",), _parse_row)


def _cell(v) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return ""
        if v.is_integer() and abs(v) < 1e15:
            return str(int(v))
        return repr(v)  # round-trips exactly
    return str(v)


def write_rows(path: str | Path, rows: Sequence[dict]) -> None:
    atomic_write_csv(path, COLUMNS, ([_cell(r.get(k, "")) for k in COLUMNS] for r in rows))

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

Agreement metrics (on the per (controller, scale) means over seeds; :func:`agreement`):
Spearman correlation of light vs SUMO over all points (waiting, and the fair-accounting
figures: passages, arrivals, total time spent), Kendall tau of the controller ranking at
each scale, the ratio light/SUMO per point, the Pearson r of per-intersection waiting
pooled over points, the throughput ratio (arrivals light/SUMO) and the wall-clock ratio
of the two backends (seconds in ``run`` only: the SUMO figure includes mirroring SUMO's
state into the shared arrays, not the process start). Targets (docs/fidelity.md): the same
controller ranking at every scale, Spearman >= 0.9 on waiting, and every HV-only point
within a factor 1.5. Beside the ranking target, :func:`controller_pairs` says which pairs
of controllers each backend can order at all with the seeds run (a paired t-interval of
their waiting difference that excludes 0), so that a flipped near-tie is told apart from
a disagreement.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from narl_highway.fileio import atomic_write_csv, atomic_write_text
from narl_highway.plots import pyplot, save_png
from narl_highway.results_folder import check_settings, checkpoint_digests, read_results_csv

__all__ = ["ValidateArgs", "QUICK", "RULE_CONTROLLERS", "HV_ONLY", "LABELS", "resolve_args", "preflight",
           "run_point", "run_validation", "aggregate", "agreement", "controller_pairs", "pair_summary",
           "disjoint_set_pairs", "seed_set_reproducibility", "spearman", "kendall", "pearson", "write_report",
           "read_rows", "write_rows"]

#: controller -> (junction mode, uses the RV rate, rule controller name or None)
RULE_CONTROLLERS = {
    "hv_signalized": ("signal", False, None),
    "hv_unsignalized": ("priority", False, None),
    "fcfs": ("rv", True, "fcfs"),
    "always_go": ("rv", True, "always_go"),
}
HV_ONLY = ("hv_signalized", "hv_unsignalized")
LABELS = {"hv_signalized": "HV-Signalized", "hv_unsignalized": "HV-Unsignalized", "fcfs": "FCFS",
          "always_go": "Always-Go", "local_rl": "Local-RL", "narl": "NARL"}
BACKENDS = ("light", "sumo")

#: The reduced variant for CI (``--quick``): same code path, small grid, short runs.
QUICK = dict(scenario="grid-2x2", seeds=(0,), scales=(0.5, 1.0), controllers=("hv_signalized", "fcfs"),
             duration=300.0, measure_last=200.0, out_dir="runs/validate-quick")
FULL = dict(scenario="colorado_springs", seeds=(0, 1, 2), scales=(0.5, 0.75, 1.0, 1.25),
            controllers=tuple(RULE_CONTROLLERS), duration=1500.0, measure_last=1000.0, out_dir="runs/validate")

#: Agreement targets (docs/fidelity.md).
SPEARMAN_TARGET = 0.9
HV_FACTOR_TARGET = 1.5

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
#: Metrics compared between the backends in the agreement table: key, label, format.
AGREEMENT_METRICS = (("mean_waiting", "waiting per passage (s)", "{:.2f}"), ("passages", "passages", "{:.0f}"),
                     ("arrived", "arrivals", "{:.0f}"), ("total_time_spent_h", "total time spent (veh-h)", "{:.1f}"))


@dataclass
class ValidateArgs:
    scenario: str = FULL["scenario"]
    seeds: tuple[int, ...] = FULL["seeds"]
    scales: tuple[float, ...] = FULL["scales"]
    controllers: tuple[str, ...] = FULL["controllers"]
    checkpoints: dict[str, str] = field(default_factory=dict)  # method name -> checkpoint path (a controller each)
    duration: float = FULL["duration"]  # s simulated per run
    measure_last: float = FULL["measure_last"]  # s at the end of each run where the metrics are measured
    rv_rate: float = 0.6  # RV share for the RV controllers (HV-only controllers: 0)
    out_dir: str = FULL["out_dir"]
    workers: int = 1  # SUMO processes at a time
    timeout: float | None = 3600.0  # s per SUMO run, then it is killed and recorded as failed
    device: str = "cpu"  # torch device for checkpoint policies

    @property
    def methods(self) -> tuple[str, ...]:
        """The controllers, then the checkpoint policies (in the order given)."""
        return tuple(self.controllers) + tuple(m for m in self.checkpoints if m not in self.controllers)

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

    def points(self) -> list[tuple[str, float, int, str]]:
        """Every requested (controller, scale, seed, backend)."""
        return [(m, float(sc), int(s), b) for m in self.methods for sc in self.scales for s in self.seeds for b in BACKENDS]

    def key(self, controller: str, scale: float, seed: int, backend: str) -> tuple:
        return (self.scenario, float(self.duration), float(self.measure_last), float(self.rv_rate), controller,
                self.checkpoints.get(controller, ""), float(scale), int(seed), backend)


def resolve_args(quick: bool = False, **given: Any) -> ValidateArgs:
    """Arguments from the full defaults (or ``QUICK``), overridden by every given value that is not None."""
    base = dict(QUICK if quick else FULL)
    base.update({k: v for k, v in given.items() if v is not None})
    for k in ("seeds", "scales", "controllers"):
        base[k] = tuple(base[k])
    base["seeds"] = tuple(int(s) for s in base["seeds"])
    base["scales"] = tuple(float(s) for s in base["scales"])
    if "checkpoints" in base:
        base["checkpoints"] = dict(base["checkpoints"])
    return ValidateArgs(**base)


# ================================================================================ one run
def _flat(summary: dict) -> dict:
    out = {k: float(summary[k]) if summary.get(k) is not None else math.nan for k in METRIC_COLUMNS if k in summary}
    out["per_intersection_waiting"] = " ".join(f"{x:.3f}" for x in np.asarray(summary["per_intersection_waiting"], float))
    out["per_intersection_passages"] = " ".join(str(int(x)) for x in np.asarray(summary["per_intersection_passages"]))
    out["sumo_version"] = str(summary.get("sumo_version") or "")
    return out


def run_point(scenario: str, controller: str, backend: str, seed: int, scale: float, duration: float,
              measure_start: float, rv_rate: float, checkpoint: str | None = None, device: str = "cpu") -> dict:
    """One run; returns the flat metrics (``METRIC_COLUMNS``, per-intersection arrays as
    text), ``sumo_version`` and ``wall_s`` (seconds in the run loop) / ``wall_total_s``
    (build + run + close). Module-level, so it runs in a spawned process for SUMO."""
    t_total = time.perf_counter()
    if checkpoint:
        summary, wall = _run_policy(scenario, checkpoint, backend, seed, scale, duration, measure_start, rv_rate, device)
    else:
        summary, wall = _run_rule(scenario, controller, backend, seed, scale, duration, measure_start, rv_rate)
    out = _flat(summary)
    out["wall_s"] = wall
    out["wall_total_s"] = time.perf_counter() - t_total
    return out


def _run_rule(scenario, controller, backend, seed, scale, duration, measure_start, rv_rate):
    from narl_highway.engine.controllers import make_controller

    mode, uses_rv, rule = RULE_CONTROLLERS[controller]
    kw = dict(duration=duration, seed=seed, rv_rate=rv_rate if uses_rv else 0.0, demand_scale=scale,
              junction_mode=mode, measure_start=measure_start)
    if backend == "sumo":
        from .sumo_backend import make_sumo_engine

        eng = make_sumo_engine(scenario, **kw)
    else:
        from narl_highway.simulation import make_engine

        eng = make_engine(scenario, **kw)
    try:
        t0 = time.perf_counter()
        eng.run(make_controller(rule) if rule else None)
        wall = time.perf_counter() - t0
        summary = eng.metrics.summary()
    finally:
        if hasattr(eng, "close"):
            eng.close()
    return summary, wall


def _policy_env(scenario: str, policy, backend: str, seed: int, scale: float, duration: float, measure_start: float,
                rv_rate: float):
    from narl_highway.agents.train import TrainArgs, make_env

    meta = policy.metadata
    kind = meta.get("policy") or {"NARL": "narl", "LocalRL": "local"}.get(meta.get("obs_type"), "narl")
    return make_env(TrainArgs(scenario=scenario, backend=backend, policy=kind, rv_rate=rv_rate, duration=duration,
                              seed=seed, env={"warmup": measure_start, "demand_scale": scale}))


def _run_policy(scenario, checkpoint, backend, seed, scale, duration, measure_start, rv_rate, device):
    import torch

    from narl_highway.agents.evaluate import PolicyController

    torch.set_num_threads(1)
    policy = PolicyController(checkpoint, device=device)
    env = _policy_env(scenario, policy, backend, seed, scale, duration, measure_start, rv_rate)
    try:
        policy.check_env(env)
        t0 = time.perf_counter()
        obs, info = env.reset(seed=seed)
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy.act_batch(obs, info))
            done = terminated or truncated
        wall = time.perf_counter() - t0
        summary = info["metrics"]
    finally:
        env.close()
    return summary, wall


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
        from narl_highway.agents.evaluate import PolicyController

        for m, path in args.checkpoints.items():
            policy = PolicyController(path, device=args.device)
            env = _policy_env(args.scenario, policy, "light", int(args.seeds[0]), float(args.scales[0]),
                              float(args.duration), args.measure_start, float(args.rv_rate))
            try:
                policy.check_env(env)
            finally:
                env.close()
    return version


# ================================================================================ driver
def _point_kwargs(args: ValidateArgs, controller: str, scale: float, seed: int, backend: str) -> dict:
    return dict(scenario=args.scenario, controller=controller, backend=backend, seed=int(seed), scale=float(scale),
                duration=float(args.duration), measure_start=args.measure_start, rv_rate=float(args.rv_rate),
                checkpoint=args.checkpoints.get(controller) or None, device=args.device)


def _label(point) -> str:
    c, sc, s, b = point
    return f"{c} x{sc:g} seed {s} {b}"


def run_validation(args: ValidateArgs, progress: bool = True, runner: Callable | None = None,
                   check: bool = True) -> dict:
    """Run the missing points, then write the report. Returns ``executed`` (runs made by
    this call), ``failed`` (labels and errors of this call's failures), ``finished_before``
    (points already done before this call), ``complete``,
    ``missing`` and the paths (``csv``, ``report``, ``plots``) and ``agreement``.

    ``runner`` replaces :func:`run_point` (tests); ``check=False`` skips :func:`preflight`."""
    from tqdm import tqdm

    from .isolation import run_isolated_many

    if check:
        preflight(args)
    else:
        args.validate()
    runner = runner or run_point
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "results.csv"
    # scenario, duration, window, RV rate and checkpoint path are in each row's key
    check_settings(out, {"checkpoints": checkpoint_digests(args.checkpoints)})
    rows = read_rows(csv_path)
    index = {_row_key(r): i for i, r in enumerate(rows)}
    points = args.points()
    todo = [p for p in points if not (args.key(*p) in index and rows[index[args.key(*p)]]["status"] == "ok")]
    finished_before = len(points) - len(todo)  # ok before this call; failed ones are retried in todo
    executed, failed = 0, []

    def record(point, value: dict | None, error: str, wall_total: float | None = None) -> None:
        nonlocal executed
        executed += 1
        c, sc, s, b = point
        row = {k: v for k, v in zip(KEY_COLUMNS, args.key(c, sc, s, b))}
        row.update({k: math.nan for k in METRIC_COLUMNS}, per_intersection_waiting="", per_intersection_passages="",
                   sumo_version="", wall_s=math.nan, wall_total_s=math.nan)
        if value is not None:
            row.update(value)
            if wall_total is not None:
                row["wall_total_s"] = wall_total  # the SUMO process, start-up included
        row["status"] = "ok" if value is not None else "failed"
        row["error"] = "" if value is not None else " ".join(error.split())[:500]
        row["finished_at"] = time.strftime("%Y-%m-%dT%H:%M:%S")
        k = _row_key(row)
        if k in index:
            rows[index[k]] = row
        else:
            index[k] = len(rows)
            rows.append(row)
        write_rows(csv_path, rows)  # after every run: an interruption loses at most the runs in flight
        if value is None:
            failed.append((_label(point), row["error"]))

    light = [p for p in todo if p[3] == "light"]
    sumo = [p for p in todo if p[3] == "sumo"]
    if light and runner is run_point:
        _warm_up(args)
    with tqdm(total=len(todo), desc="validate", unit="run", disable=not progress) as bar:
        for p in light:
            bar.set_postfix_str(_label(p))
            try:
                value = runner(**_point_kwargs(args, *p))
                record(p, value, "")
            except Exception as exc:  # noqa: BLE001 -- recorded for the point; the others go on
                record(p, None, f"{type(exc).__name__}: {exc}")
            bar.update(1)
        w = int(args.workers)
        for i in range(0, len(sumo), w):
            batch = sumo[i:i + w]
            bar.set_postfix_str(", ".join(_label(p) for p in batch))
            results = run_isolated_many(runner, [_point_kwargs(args, *p) for p in batch], max_workers=w,
                                        timeout=args.timeout, labels=[_label(p) for p in batch])
            for p, res in zip(batch, results):
                if res.ok:
                    record(p, res.value, "", wall_total=res.wall_s)
                else:
                    record(p, None, res.error.summary if res.error is not None else "unknown failure")
                bar.update(1)
    report = write_report(args, rows)
    report.update(executed=executed, failed=failed, finished_before=finished_before, csv=str(csv_path))
    return report


def _warm_up(args: ValidateArgs) -> None:
    """A short untimed light run per junction mode, so that compilation and first-call
    caches do not count in the first timed run's wall time."""
    from narl_highway.engine.controllers import make_controller
    from narl_highway.simulation import make_engine

    for mode, uses_rv, rule in {RULE_CONTROLLERS[m] for m in args.controllers}:
        try:
            eng = make_engine(args.scenario, duration=min(30.0, float(args.duration)), seed=0,
                              rv_rate=float(args.rv_rate) if uses_rv else 0.0, junction_mode=mode, measure_start=0.0)
            eng.run(make_controller(rule) if rule else None)
        except Exception:  # noqa: BLE001 -- the timed run reports the error for its point
            pass


def _row_key(r: dict) -> tuple:
    return (str(r["scenario"]), float(r["duration"]), float(r["measure_last"]), float(r["rv_rate"]),
            str(r["controller"]), str(r["checkpoint"] or ""), float(r["scale"]), int(r["seed"]), str(r["backend"]))


# ================================================================================ files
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


# ================================================================================ metrics
def _finite_pairs(a, b) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.asarray(a, float), np.asarray(b, float)
    ok = np.isfinite(a) & np.isfinite(b)
    return a[ok], b[ok]


def spearman(a: Iterable[float], b: Iterable[float]) -> float:
    """Spearman rank correlation of paired values (non-finite pairs dropped); NaN if undefined."""
    from scipy import stats

    a, b = _finite_pairs(list(a), list(b))
    if len(a) < 2 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return math.nan
    return float(stats.spearmanr(a, b).statistic)


def kendall(a: Iterable[float], b: Iterable[float]) -> float:
    """Kendall tau (tau-b) of two rankings given as scores; 1 = the same order."""
    from scipy import stats

    a, b = _finite_pairs(list(a), list(b))
    if len(a) < 2 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return math.nan
    return float(stats.kendalltau(a, b).statistic)


def pearson(a: Iterable[float], b: Iterable[float]) -> float:
    from scipy import stats

    a, b = _finite_pairs(list(a), list(b))
    if len(a) < 2 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return math.nan
    return float(stats.pearsonr(a, b).statistic)


def _ratio(a: float, b: float) -> float:
    return a / b if (math.isfinite(a) and math.isfinite(b) and b != 0) else math.nan


def _vec(text: str) -> np.ndarray:
    return np.array(text.split(), float) if text else np.zeros(0)


def _ok_rows_by_key(rows: Sequence[dict]) -> dict:
    return {_row_key(r): r for r in rows if r["status"] == "ok"}


def _seed_waiting(by_key: dict, args: ValidateArgs, method: str, scale: float, backend: str) -> np.ndarray:
    """Waiting of one (controller, scale, backend) in each of ``args.seeds``; NaN where the
    run is missing or failed."""
    rs = [by_key.get(args.key(method, scale, s, backend)) for s in args.seeds]
    return np.array([r["mean_waiting"] if r is not None else math.nan for r in rs], float)


def aggregate(rows: Sequence[dict], args: ValidateArgs) -> dict:
    """Per (controller, scale): ``{backend: {metric: mean over seeds, ...}}`` from the ok rows
    of the requested points; also ``n`` (seeds), ``std_waiting``, per-intersection means
    (``pi_waiting``, ``pi_passages``) and wall times."""
    by_key = _ok_rows_by_key(rows)
    out: dict = {}
    for m in args.methods:
        for sc in args.scales:
            cell = {}
            for b in BACKENDS:
                rs = [by_key[k] for s in args.seeds if (k := args.key(m, sc, s, b)) in by_key]
                if not rs:
                    continue
                d: dict[str, Any] = {"n": len(rs)}
                for k in METRIC_COLUMNS + ("wall_s", "wall_total_s"):
                    v = np.array([r[k] for r in rs], float)
                    d[k] = float(np.nanmean(v)) if np.isfinite(v).any() else math.nan
                w = np.array([r["mean_waiting"] for r in rs], float)
                d["std_waiting"] = float(np.nanstd(w)) if np.isfinite(w).any() else math.nan
                pw = [_vec(r["per_intersection_waiting"]) for r in rs]
                pp = [_vec(r["per_intersection_passages"]) for r in rs]
                if pw and len({len(x) for x in pw}) == 1 and len(pw[0]):
                    with np.errstate(all="ignore"):
                        stack = np.vstack(pw)
                        n_fin = np.isfinite(stack).sum(axis=0)
                        d["pi_waiting"] = np.where(n_fin > 0, np.nansum(stack, axis=0) / np.maximum(n_fin, 1), np.nan)
                        d["pi_passages"] = np.vstack(pp).mean(axis=0)
                d["sumo_version"] = sorted({r["sumo_version"] for r in rs if r["sumo_version"]})
                cell[b] = d
            out[(m, float(sc))] = cell
    return out


def agreement(agg: dict, methods: Sequence[str], scales: Sequence[float]) -> dict:
    """The agreement metrics and the agreement targets from :func:`aggregate`'s output
    (points that lack a backend are left out)."""
    pts = [(m, float(sc)) for m in methods for sc in scales if len(agg.get((m, float(sc)), {})) == 2]
    res: dict[str, Any] = {"points": pts}

    def col(metric, backend, subset=pts):
        return np.array([agg[p][backend][metric] for p in subset], float)

    res["spearman"] = {k: spearman(col(k, "light"), col(k, "sumo")) for k, _, _ in AGREEMENT_METRICS}
    res["ratio"] = {p: {k: _ratio(agg[p]["light"][k], agg[p]["sumo"][k]) for k, _, _ in AGREEMENT_METRICS} for p in pts}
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
    res["throughput_ratio"] = _ratio(float(al), float(asu))
    res["passages_ratio"] = _ratio(float(col("passages", "light").sum()), float(col("passages", "sumo").sum()))
    wl, ws = col("wall_s", "light"), col("wall_s", "sumo")
    res["wall_light_s"], res["wall_sumo_s"] = float(np.nansum(wl)), float(np.nansum(ws))
    res["wall_ratio"] = _ratio(res["wall_light_s"], res["wall_sumo_s"])  # light / SUMO
    hv = [p for p in pts if p[0] in HV_ONLY]
    res["hv_factors"] = {p: _factor(res["ratio"][p]["mean_waiting"]) for p in hv}
    res["targets"] = {
        "ranking": bool(rank_ok) and all(rank_ok.values()),
        "spearman": bool(res["spearman"]["mean_waiting"] >= SPEARMAN_TARGET),
        "hv_factor": bool(hv) and all(f <= HV_FACTOR_TARGET for f in res["hv_factors"].values()),
    }
    return res


#: Two-sided confidence level of the paired seed differences in :func:`controller_pairs`.
PAIR_CONFIDENCE = 0.95


def controller_pairs(rows: Sequence[dict], args: ValidateArgs) -> dict:
    """Per scale, for every pair of controllers ``(a, b)``: the paired difference of their
    waiting, ``a - b``, per backend over the seeds (the same seed draws the same departures
    for every controller, so a seed is a pair), as ``{"n", "mean", "half"}`` with ``half``
    the half-width of the :data:`PAIR_CONFIDENCE` t-interval, and ``"order"``: ``"<"`` or
    ``">"`` when that interval excludes 0, ``"tie"`` when it does not (a near-tie that the
    ranking target cannot resolve with these seeds), ``None`` with fewer than 2 seeds or a
    missing run. A diagnostic beside the ranking target, not a replacement for it.

    Written here rather than with ``scipy.stats.ttest_rel`` because the report needs the
    interval, not a p-value, and a missing seed must void the pair rather than shrink it."""
    from scipy.stats import t as student_t

    by_key = _ok_rows_by_key(rows)

    def diff(a: str, b: str, sc: float, backend: str) -> dict:
        d = _seed_waiting(by_key, args, a, sc, backend) - _seed_waiting(by_key, args, b, sc, backend)
        if not np.isfinite(d).all():
            return {"n": 0, "mean": math.nan, "half": math.nan, "order": None}  # a missing run voids it
        if len(d) < 2:
            return {"n": len(d), "mean": float(d.mean()) if len(d) else math.nan, "half": math.nan, "order": None}
        half = float(student_t.ppf(0.5 + PAIR_CONFIDENCE / 2, len(d) - 1) * d.std(ddof=1) / math.sqrt(len(d)))
        m = float(d.mean())
        order = "<" if m + half < 0 else ">" if m - half > 0 else "tie"
        return {"n": len(d), "mean": m, "half": half, "order": order}

    ms = list(args.methods)
    return {float(sc): [{"a": a, "b": b, **{bk: diff(a, b, float(sc), bk) for bk in BACKENDS}}
                        for i, a in enumerate(ms) for b in ms[i + 1:]] for sc in args.scales}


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


#: Seeds per set in :func:`seed_set_reproducibility`: the full run's count.
SEED_SET_SIZE = 3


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
    by_key = _ok_rows_by_key(rows)
    pts = [(m, float(sc)) for m in args.methods for sc in args.scales]
    w = np.array([[_seed_waiting(by_key, args, m, sc, b) for m, sc in pts] for b in BACKENDS])  # [backend, point, seed]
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


def _factor(r: float) -> float:
    return max(r, 1.0 / r) if (math.isfinite(r) and r > 0) else math.inf


# ================================================================================ report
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
    by_key = {_row_key(r): r for r in rows}
    points = args.points()
    missing = []
    for p in points:
        r = by_key.get(args.key(*p))
        if r is None or r["status"] != "ok":
            missing.append((p, "not run" if r is None else f"failed: {r['error']}"))
    complete = not missing
    agg = aggregate(rows, args)
    ag = agreement(agg, args.methods, args.scales)
    try:
        inter_ids = list(load_scenario(args.scenario).intersections("signalized").ids)
    except Exception:  # noqa: BLE001 -- the report does not need the ids
        inter_ids = []
    versions = sorted({v for cell in agg.values() for d in cell.values() for v in d.get("sumo_version", [])})
    n_runs = len(points) - len(missing)

    L: list[str] = []
    if complete:
        L.append(f"# Cross-check light vs SUMO: `{args.scenario}`")
    else:
        L += [f"# INCOMPLETE cross-check light vs SUMO: `{args.scenario}`", "",
              f"**INCOMPLETE: {len(missing)} of {len(points)} runs are missing. This is not a validation result; "
              "no target is evaluated.** Rerun the same command to retry the missing points (finished points are "
              "kept).", "", "| missing point (controller, scale, seed, backend) | reason |", "|---|---|"]
        L += [f"| {_label_m(c)}, x{sc:g}, seed {s}, {b} | {reason.replace('|', '/')[:300]} |"
              for (c, sc, s, b), reason in missing]
    L += ["", f"Same departures on both backends per (controller, scale, seed): seeds {', '.join(map(str, args.seeds))}; "
          f"{args.duration:g} s simulated, metrics over the last {args.measure_last:g} s "
          f"(t = {args.measure_start:g}-{args.duration:g} s); RV controllers at {args.rv_rate:.0%} RVs, HV-only "
          f"controllers at 0 %; demand scales {', '.join(f'{s:g}' for s in args.scales)}. "
          f"SUMO {', '.join(versions) or '-'} (libsumo, one spawned process per run). {n_runs} runs "
          f"in `{args.out_dir}/results.csv`."]
    for m, p in args.checkpoints.items():
        L.append(f"Policy `{m}`: checkpoint `{p}`, run through the gym environment on each backend, greedy.")

    if complete:
        t = ag["targets"]
        hvf = ag["hv_factors"]
        worst = max(hvf.items(), key=lambda kv: kv[1]) if hvf else None
        L += ["", "## Targets (issue 5)", "", "| target | measured | holds |", "|---|---|---|",
              f"| same controller ranking (waiting) at every scale | "
              f"{', '.join(f'x{sc:g}: ' + ('same' if ok else 'differs') for sc, ok in ag['ranking_same'].items())} "
              f"| {_yes(t['ranking'])} |",
              f"| Spearman of waiting over all (controller, scale) points >= {SPEARMAN_TARGET:g} | "
              f"{_f(ag['spearman']['mean_waiting'], '{:.3f}')} ({len(ag['points'])} points) | {_yes(t['spearman'])} |",
              f"| every HV-only point within a factor {HV_FACTOR_TARGET:g} | "
              + (f"worst {_label_m(worst[0][0])} x{worst[0][1]:g}: factor {_f(worst[1], '{:.2f}')}" if worst else "no HV-only point")
              + f" | {_yes(t['hv_factor'])} |"]
    L += ["", "## Agreement metrics" + ("" if complete else " (partial data: NOT a result)"), "",
          "| metric | Spearman over points | " + " | ".join(f"Kendall tau x{sc:g}" for sc in args.scales)
          + " | ratio light/SUMO (min-max) |", "|---|---|" + "---|" * len(args.scales) + "---|"]
    for k, label, _ in AGREEMENT_METRICS:
        rs = [ag["ratio"][p][k] for p in ag["points"]]
        rs = [x for x in rs if math.isfinite(x)]
        L.append(f"| {label} | {_f(ag['spearman'][k], '{:.3f}')} | "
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
          f"{_f(_ratio(ag['wall_sumo_s'], ag['wall_light_s']), '{:.1f}')}x faster)"]
    for sc in args.scales:
        if float(sc) in ag["ranking"]:
            ol, os_ = ag["ranking"][float(sc)]
            L.append(f"- Ranking by waiting at x{sc:g} (best first): light {' < '.join(map(_label_m, ol))}; "
                     f"SUMO {' < '.join(map(_label_m, os_))}")
    if complete:
        L += _pairs_section(controller_pairs(rows, args), len(args.seeds))
        L += _reproducibility_section(seed_set_reproducibility(rows, args), args.scales)

    L += ["", "## Per (controller, scale)" + ("" if complete else " (partial data)"), "",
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
                     f"| {_f(_ratio(lt.get('mean_waiting', math.nan), su.get('mean_waiting', math.nan)), '{:.2f}')} "
                     f"| {g(lt, 'passages')} / {g(su, 'passages')} | {g(lt, 'arrived')} / {g(su, 'arrived')} "
                     f"| {_f(_ratio(lt.get('arrived', math.nan), su.get('arrived', math.nan)), '{:.2f}')} "
                     f"| {g(lt, 'total_time_spent_h', '{:.1f}')} / {g(su, 'total_time_spent_h', '{:.1f}')} "
                     f"| {g(lt, 'insertion_queue')} / {g(su, 'insertion_queue')} "
                     f"| {g(lt, 'conflicts_controlled')} / {g(su, 'conflicts_controlled')} "
                     f"| {g(lt, 'collisions')} / {g(su, 'collisions')} "
                     f"| {g(lt, 'max_rv_hold')} / {g(su, 'max_rv_hold')} | {g(su, 'teleports')} "
                     f"| {g(lt, 'wall_s', '{:.1f}')} / {g(su, 'wall_s', '{:.1f}')} |")

    # per-intersection: mean over points of each backend, largest differences first
    pi_rows = _per_intersection_rows(agg, ag["points"])
    if pi_rows:
        L += ["", "## Per intersection (waiting, mean over points)", "",
              "Mean over the (controller, scale) points of the per-intersection mean waiting; sorted by the absolute "
              "difference. Passages are per run (mean).", "",
              "| # | junction | W light | W SUMO | light - SUMO | passages L / S |", "|---|---|---|---|---|---|"]
        for i, wl, ws, pl, ps in pi_rows:
            name = inter_ids[i][:32] if i < len(inter_ids) else ""
            L.append(f"| {i} | {name} | {_f(wl)} | {_f(ws)} | {_f(wl - ws, '{:+.2f}')} | {_f(pl, '{:.0f}')} / {_f(ps, '{:.0f}')} |")
    L += ["", "Plots: `waiting.png` (waiting per controller and scale, both backends), `per_intersection.png` "
          "(per-intersection waiting, light vs SUMO, y = x).", ""]
    report_path = atomic_write_text(out / "report.md", "\n".join(L))
    note = None if complete else f"INCOMPLETE: {len(missing)} of {len(points)} runs missing"
    plots = [plot_waiting(agg, args, out / "waiting.png", note), plot_scatter(ag, agg, args, out / "per_intersection.png", note)]
    return {"complete": complete, "missing": [(_label(p), reason) for p, reason in missing], "report": str(report_path),
            "plots": [str(p) for p in plots], "agreement": ag, "aggregate": agg, "text": "\n".join(L)}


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
    for key, label in (("sumo", "SUMO, set vs disjoint set"), ("light", "light, set vs disjoint set"),
                       ("light_vs_sumo", "light vs SUMO, same set")):
        d = rep[key]
        L.append(f"| {label} | {d['n']} | " + " | ".join(f"{d['same_ranking'][float(sc)]:.0%}" for sc in scales)
                 + f" | {d['same_ranking_all']:.1%} | {_f(d['spearman_median'], '{:.3f}')} | {d['spearman_target']:.0%} |")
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
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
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
                a, b = _finite_pairs(agg[p]["light"]["pi_waiting"], agg[p]["sumo"]["pi_waiting"])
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

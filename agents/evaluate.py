"""The paper's evaluation protocol: every method, 3 runs x 1,500 s, waiting measured over
the last 1,000 s, 60 % RVs; a results table (mean +- std and % reduction against each
baseline) beside the fair-accounting figures, and PNG plots.

Methods: ``hv_signalized`` and ``hv_unsignalized`` (all HVs), ``fcfs`` and ``always_go``
(rule-based RVs), ``local_rl`` and ``narl`` (trained checkpoints, greedy with the noisy
layers' mean weights), and plug-ins: a method ``NAME=SPEC`` is a row named ``NAME`` run by
the controller ``SPEC`` (``module:attr``, ``path/to/file.py:Name``, ``checkpoint.pt``, a
built-in name; :mod:`narl_highway.controllers`), with the same seeds, window, RV rate and
columns as every other row. Results are appended to ``results.csv`` one run at a time (written
atomically), so an interrupted evaluation resumes where it stopped. ``settings.json``
beside it records what the results depend on (scenario, duration, window, RV rate,
demand scale, the checkpoints' sha256, the engine's junction-rule revision): resuming
with other settings is an error naming them, never a table mixing two runs.

Below the table, "paired differences": every method against each baseline run
(HV-Signalized, HV-Unsignalized, FCFS, always-Go), per seed, with a 95 % Student-t
interval of the mean difference and ties named (:mod:`narl_highway.agents.paired`;
also ``paired_<backend>.csv``). Orderings need ``--runs 10`` or more: the table says so
when there are fewer.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..fileio import atomic_write_csv, atomic_write_text
from ..plots import pyplot, save_png
from ..results_folder import check_settings, checkpoint_digests, read_results_csv
from ..results_folder import plugin_digests as _plugin_digests
from .paired import comparison_pairs, paired_csv_rows, paired_table

BASELINES = ("hv_signalized", "hv_unsignalized")
RULES = ("fcfs", "always_go")
COMPARED_BASELINES = (*BASELINES, *RULES)  # the paired table: every method against each of these
POLICY_METHODS = {"local_rl": "local", "narl": "narl"}
LABELS = {"hv_signalized": "HV-Signalized", "hv_unsignalized": "HV-Unsignalized", "fcfs": "FCFS (60% RV)",
          "always_go": "Always-Go (60% RV)", "local_rl": "Local-RL", "narl": "NARL"}
PAPER = {"hv_signalized": 10.60, "hv_unsignalized": 22.33, "local_rl": 3.52, "narl": 2.14}
COLUMNS = ("mean_waiting", "queue_waiting", "passages", "arrived", "insertion_queue", "total_time_spent_h",
           "conflicts_controlled", "collisions", "forced_commits", "max_rv_hold", "rv_share_spread")


class RunsFailedError(RuntimeError):
    """Some runs of an evaluation failed (the others are written; the same command retries them)."""


@dataclass
class EvalArgs:
    scenario: str = "colorado_springs"
    backend: str = "light"
    methods: tuple[str, ...] = ("hv_signalized", "hv_unsignalized", "fcfs", "local_rl", "narl")
    checkpoints: dict[str, str] = field(default_factory=dict)  # method -> checkpoint path
    plugins: dict[str, str] = field(default_factory=dict)  # method name -> controller spec (a row each)
    runs: int = 3
    first_seed: int = 0  # runs use seeds first_seed .. first_seed + runs - 1 (other seeds: held-out checks)
    duration: float = 1500.0  # s
    measure_last: float = 1000.0  # s at the end of each run where waiting is measured
    rv_rate: float = 0.6
    demand_scale: float = 1.0  # multiplies every route rate of the scenario's demand (same departures for every method)
    out_dir: str = "runs/evaluate"
    device: str = "auto"
    # another results folder (e.g. the source scenario of a partly signalized one): every
    # method here is also paired, seed by seed, with each baseline run there
    compare_with: str | None = None
    # runs at a time: 1 runs them in this process; more spawns one process per run (the
    # only safe way for libsumo, which holds one simulation per process)
    workers: int = 1

    def validate(self) -> None:
        known = set(BASELINES) | set(RULES) | set(POLICY_METHODS)
        for m, p in self.checkpoints.items():
            # a typo (nral=PATH) or a method left out of --methods would be ignored without a word
            if m not in POLICY_METHODS:
                raise ValueError(f"--checkpoint names unknown method {m!r}; checkpoints are for "
                                 f"{', '.join(sorted(POLICY_METHODS))}")
            if m not in self.methods:
                raise ValueError(f"--checkpoint {m}=... is given but method {m!r} is not run (methods: "
                                 f"{', '.join(self.methods)}); add it to --methods or drop the checkpoint")
            if not Path(p).exists():
                raise FileNotFoundError(f"checkpoint for {m!r} not found: {p}")
        for m, spec in self.plugins.items():
            if m in known:
                raise ValueError(f"plug-in name {m!r} is a built-in method's; name it otherwise ({m}2={spec})")
            if m not in self.methods:
                raise ValueError(f"plug-in {m}={spec} is given but method {m!r} is not run (methods: "
                                 f"{', '.join(self.methods)})")
            method_controller(self, m)  # a spec that does not resolve: a clear error before any run
        if len(set(self.methods)) != len(self.methods):
            raise ValueError(f"methods listed twice: {', '.join(self.methods)}")
        for m in self.methods:
            if m not in known and m not in self.plugins:
                raise ValueError(f"unknown method {m!r}; known: {sorted(known)}, or NAME=SPEC for a plug-in "
                                 "controller (module:attr, path/to/file.py:Name, checkpoint.pt)")
            if m in POLICY_METHODS and m not in self.checkpoints:
                raise ValueError(f"method {m!r} needs a checkpoint (--checkpoint {m}=PATH)")
        if not (isinstance(self.workers, int) and self.workers >= 1):
            raise ValueError(f"workers must be an integer >= 1, got {self.workers!r}")
        if int(self.runs) < 1 or int(self.first_seed) < 0:
            raise ValueError(f"runs must be >= 1 and first_seed >= 0, got runs={self.runs!r}, first_seed={self.first_seed!r}")
        if not (isinstance(self.duration, (int, float)) and math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"duration must be a finite number of seconds > 0, got {self.duration!r}")
        if not (0 < self.measure_last <= self.duration):
            raise ValueError(f"measure_last must be in (0, duration], got {self.measure_last!r}")
        if not (isinstance(self.rv_rate, (int, float)) and 0 <= self.rv_rate <= 1):
            raise ValueError(f"rv_rate must be a number in [0, 1], got {self.rv_rate!r}")
        if not (isinstance(self.demand_scale, (int, float)) and math.isfinite(self.demand_scale) and self.demand_scale > 0):
            raise ValueError(f"demand_scale must be a finite number > 0, got {self.demand_scale!r}")
        if self.backend not in ("light", "sumo"):
            raise ValueError(f"backend must be 'light' or 'sumo', got {self.backend!r}")
        from ..scenario import load_scenario
        from ..simulation import check_run_size

        # before any run or file: a duration the engine would round, or a run too big for memory
        check_run_size(load_scenario(self.scenario), self.duration, demand_scale=self.demand_scale)


def parse_methods(text: str) -> tuple[tuple[str, ...], dict[str, str]]:
    """``--methods``: see :func:`narl_highway.controllers.parse_named_specs`."""
    from ..controllers import parse_named_specs

    return parse_named_specs(text, "--methods")


def method_controller(args: EvalArgs, method: str):
    """The resolved controller of ``method`` (:func:`narl_highway.controllers.resolve_controller`)."""
    from ..controllers import resolve_controller

    if method in args.plugins:
        return resolve_controller(args.plugins[method], name=method, device=args.device)
    if method in POLICY_METHODS:
        return resolve_controller(str(args.checkpoints[method]), name=method, device=args.device)
    return resolve_controller(method)


def plugin_digests(args: EvalArgs) -> dict[str, str]:
    """method -> spec and sha256 of each plug-in run (:func:`results_folder.plugin_digests`)."""
    return _plugin_digests({m: spec for m, spec in args.plugins.items() if m in args.methods})


def controller_digests(args: EvalArgs) -> dict[str, str]:
    """The sha256 of every checkpoint and plug-in run: what ``settings.json`` pins, so that
    a folder does not resume with another policy under the same name."""
    return {**checkpoint_digests({m: p for m, p in args.checkpoints.items() if m in args.methods}),
            **plugin_digests(args)}


def run_one(args: EvalArgs, method: str, seed: int) -> dict:
    """One run of one method; returns the flat metrics row (plus per-intersection arrays)."""
    from ..controllers import run_episode

    res = method_controller(args, method)
    summary = run_episode(args.scenario, res, backend=args.backend, seed=seed, duration=args.duration,
                          measure_start=args.duration - args.measure_last,
                          rv_rate=args.rv_rate if res.answers_rvs else 0.0, demand_scale=args.demand_scale,
                          device=args.device).metrics
    row = {"method": method, "seed": seed, "backend": args.backend}
    for key in COLUMNS:
        row[key] = float(summary[key])
    row["per_intersection_waiting"] = " ".join(f"{x:.3f}" for x in summary["per_intersection_waiting"])
    row["per_intersection_rv_share"] = " ".join(f"{x:.4f}" for x in summary["per_intersection_rv_share"])
    return row


def evaluate(args: EvalArgs, progress: bool = True) -> dict:
    from tqdm import tqdm

    args.validate()
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "results.csv"
    check_settings(out, {"scenario": args.scenario, "duration": args.duration, "measure_last": args.measure_last,
                         "rv_rate": args.rv_rate, "demand_scale": args.demand_scale,
                         "checkpoints": controller_digests(args)})
    rows = read_rows(csv_path)
    done = {(r["method"], int(r["seed"]), r["backend"]) for r in rows}
    seeds = range(args.first_seed, args.first_seed + args.runs)
    todo = [(m, s) for m in args.methods for s in seeds if (m, s, args.backend) not in done]
    order = {key: i for i, key in enumerate(todo)}
    before, made, failed = rows, [], []
    with tqdm(total=len(todo), desc="evaluate", disable=not progress) as bar:
        for (method, seed), row, error in _made_runs(args, todo):
            if row is None:
                failed.append(f"{method} seed {seed}: {error}")
            else:
                # the new rows in the serial order, whatever order parallel runs end in: same file
                made = sorted(made + [row], key=lambda r: order[r["method"], int(r["seed"])])
                rows = before + made
                write_rows(csv_path, rows)  # after every run: an interruption loses at most the runs under way
            bar.update()
    if failed:
        raise RunsFailedError(f"{len(failed)} of {len(todo)} runs failed (the {len(todo) - len(failed)} others are in "
                           f"{csv_path}; the same command makes the failed ones again): " + "; ".join(failed))
    rows = [r for r in rows if r["backend"] == args.backend and r["method"] in args.methods and int(r["seed"]) in seeds]
    notes = training_seed_notes(args)
    other, other_pairs, other_labels = compared_rows(args, rows)
    table = results_table(rows, args) + "".join(f"\n**Not held out.** {n}\n" for n in notes) \
        + "\n" + paired_section(rows, args)
    if other_pairs:
        table += (f"\nAgainst `{other_labels['scenario']}` ({args.compare_with}), the same seeds and settings:\n\n"
                  + paired_table(rows + other, other_pairs, {**LABELS, **other_labels}))
    atomic_write_text(out / f"results_{args.backend}.md", table)
    atomic_write_csv(out / f"paired_{args.backend}.csv", ("a", "b", "metric", "n", "mean", "low", "high", "tie"),
                     paired_csv_rows(rows + other, comparison_pairs(list(args.methods), COMPARED_BASELINES)
                                     + other_pairs))
    plot_per_intersection(rows, out / f"per_intersection_{args.backend}.png")
    plot_rv_distribution(rows, out / f"rv_distribution_{args.backend}.png")
    return {"table": table, "csv": str(csv_path), "out_dir": str(out), "notes": notes}


def _made_runs(args: EvalArgs, todo: list[tuple[str, int]]):
    """``((method, seed), row, None)`` for each run of ``todo`` as it ends, or ``(.., None,
    error)`` for one that failed: in this process one after another (``workers`` 1), else in
    a spawned process each, ``workers`` at a time (:mod:`narl_highway.validation.executors`)."""
    if args.workers == 1:
        for method, seed in todo:
            yield (method, seed), run_one(args, method, seed), None
        return
    from ..validation.executors import execute

    threads = max(1, (os.cpu_count() or 1) // args.workers)
    kws = [{"args": args, "method": m, "seed": s, "threads": threads} for m, s in todo]
    for i, res in execute(_run_one_in_process, kws, [f"{m} seed {s}" for m, s in todo], workers=args.workers):
        yield todo[i], (res.value if res.ok else None), (None if res.ok else res.error)


def _run_one_in_process(args: EvalArgs, method: str, seed: int, threads: int) -> dict:
    """:func:`run_one` in a worker process: a policy's torch gets its share of the cores
    (``workers`` processes each taking all of them would slow every run down)."""
    if method in POLICY_METHODS or args.plugins.get(method, "").endswith(".pt"):
        import torch

        torch.set_num_threads(threads)
    return run_one(args, method, seed)


def compared_rows(args: EvalArgs, rows: list[dict]) -> tuple[list[dict], list[tuple[str, str]], dict]:
    """The baseline rows of ``args.compare_with`` on this backend and these seeds, renamed
    ``METHOD@SCENARIO``; the pairs (each method here, each baseline there) and labels.
    That folder must have been made with the same settings but the scenario (and
    checkpoints): an error naming the difference otherwise."""
    if not args.compare_with:
        return [], [], {}
    from ..results_folder import ENGINE_REVISION, folder_settings, same_backend_revision

    there = Path(args.compare_with)
    try:
        theirs = folder_settings(there)
    except FileNotFoundError as exc:
        raise ValueError(f"--compare-with {exc}") from None
    mine = {"duration": args.duration, "measure_last": args.measure_last, "rv_rate": args.rv_rate,
            "demand_scale": args.demand_scale}
    diff = [k for k, v in mine.items() if theirs.get(k) != v]
    if not same_backend_revision(theirs.get("engine_revision"), args.backend):
        diff.append(f"engine revision {theirs.get('engine_revision')}, this is {ENGINE_REVISION}")
    if diff:
        raise ValueError(f"--compare-with {there}: made with other settings ({', '.join(diff)}); "
                         "paired differences need the same duration, window, RV rate, demand and engine revision")
    scen = str(theirs.get("scenario", there.name))
    seeds = {int(r["seed"]) for r in rows}
    other = [dict(r, method=f"{r['method']}@{scen}") for r in read_rows(there / "results.csv")
             if r["backend"] == args.backend and r["method"] in COMPARED_BASELINES and int(r["seed"]) in seeds]
    present = [m for m in COMPARED_BASELINES if any(r["method"] == f"{m}@{scen}" for r in other)]
    if not present:
        raise ValueError(f"--compare-with {there}: no baseline rows ({', '.join(COMPARED_BASELINES)}) for backend "
                         f"{args.backend!r} on seeds {min(seeds)}-{max(seeds)}")
    methods = [m for m in args.methods if any(r["method"] == m for r in rows)]
    pairs = [(m, f"{b}@{scen}") for m in methods for b in present]
    labels = {f"{b}@{scen}": f"{LABELS.get(b, b)} on {scen}" for b in present}
    return other, pairs, {**labels, "scenario": scen}


def training_seed_notes(args: EvalArgs) -> list[str]:
    """One sentence per checkpoint run whose training episodes used some of this
    evaluation's seeds (or that does not record which it used): those rows measure the
    policy on departures it was trained on, not held-out ones."""
    seeds = set(range(args.first_seed, args.first_seed + args.runs))
    notes = []
    for method in args.methods:
        if method not in POLICY_METHODS and method not in args.plugins:
            continue
        res = method_controller(args, method)
        if not res.is_checkpoint:
            continue
        span = res.controller.metadata.get("training_seeds")
        label = LABELS.get(method, method)
        if span is None:
            notes.append(f"{label}: checkpoint {res.path} does not record its training seeds (it was trained "
                         f"before checkpoints recorded them; its episodes were seeded from {res.controller.agent.seed} "
                         f"on), so seeds {min(seeds)}-{max(seeds)} are not shown to be held out.")
            continue
        shared = sorted(seeds & set(range(int(span[0]), int(span[1]) + 1)))
        if shared:
            notes.append(f"{label}: checkpoint {res.path} was trained on episode seeds {span[0]}-{span[1]}; "
                         f"{len(shared)} of this evaluation's seeds ({shared[0]}-{shared[-1]}) are among them.")
    return notes


# -- files ------------------------------------------------------------------------------
def _parse_row(r: dict) -> None:
    int(r["seed"])
    for key in COLUMNS:
        r[key] = float(r[key])


def read_rows(path: Path) -> list[dict]:
    """The rows of ``results.csv``; a cut last line is dropped with a warning (its run is
    made again), a corrupt file is an error naming it (:func:`read_results_csv`)."""
    return read_results_csv(path, ("method", "seed", "backend", *COLUMNS), _parse_row)


def write_rows(path: Path, rows: list[dict]) -> None:
    fields = ["method", "seed", "backend", *COLUMNS, "per_intersection_waiting", "per_intersection_rv_share"]
    atomic_write_csv(path, fields, ([r[k] for k in fields] for r in rows))


# -- table and plots --------------------------------------------------------------------
def _stats(rows, method, key):
    v = np.array([r[key] for r in rows if r["method"] == method], float)
    return (float(np.nanmean(v)), float(np.nanstd(v))) if len(v) else (math.nan, math.nan)


def results_table(rows: list[dict], args: EvalArgs) -> str:
    methods = [m for m in args.methods if any(r["method"] == m for r in rows)]
    lines = [f"Scenario `{args.scenario}`, backend `{args.backend}`, {args.runs} runs (seeds "
             f"{args.first_seed}-{args.first_seed + args.runs - 1}) x {args.duration:g} s, "
             f"waiting over the last {args.measure_last:g} s, RV rate {args.rv_rate:.0%} for RV methods"
             + (f", demand x{args.demand_scale:g}." if args.demand_scale != 1.0 else "."), "",
             "| method | waiting s (mean ± std) | paper s | vs HV-Signalized | vs HV-Unsignalized | vs Local-RL "
             "| passages | arrived | ins. queue | TTS veh-h | conflicts | collisions | forced | max hold s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    ref = {m: _stats(rows, m, "mean_waiting")[0] for m in ("hv_signalized", "hv_unsignalized", "local_rl")}

    def red(x, base):
        return "-" if not (math.isfinite(x) and math.isfinite(base) and base > 0) else f"{100 * (x - base) / base:+.1f} %"

    for m in methods:
        w, sd = _stats(rows, m, "mean_waiting")
        cells = [LABELS.get(m, m), f"{w:.2f} ± {sd:.2f}", f"{PAPER[m]:.2f}" if m in PAPER else "-",
                 red(w, ref["hv_signalized"]), red(w, ref["hv_unsignalized"]), red(w, ref["local_rl"])]
        for key, fmt in (("passages", "{:.0f}"), ("arrived", "{:.0f}"), ("insertion_queue", "{:.0f}"),
                         ("total_time_spent_h", "{:.1f}"), ("conflicts_controlled", "{:.0f}"), ("collisions", "{:.0f}"),
                         ("forced_commits", "{:.0f}"), ("max_rv_hold", "{:.0f}")):
            cells.append(fmt.format(_stats(rows, m, key)[0]))
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Fair accounting: a method whose waiting is lower but with fewer passages or arrivals, a longer "
              "insertion queue or more total time spent has let fewer vehicles through; it is not an improvement."]
    return "\n".join(lines) + "\n"


def paired_section(rows: list[dict], args: EvalArgs) -> str:
    """The "paired differences" table: every method against each baseline run
    (:mod:`narl_highway.agents.paired`)."""
    methods = [m for m in args.methods if any(r["method"] == m for r in rows)]
    pairs = comparison_pairs(methods, COMPARED_BASELINES)
    return paired_table(rows, pairs, LABELS) if pairs else ""


def _per_int(rows, method, key):
    arr = [np.array(r[key].split(), float) for r in rows if r["method"] == method and r[key]]
    return np.nanmean(np.vstack(arr), axis=0) if arr else None


def _order(method: str) -> tuple:
    """Built-in methods in the table's order, then plug-ins by name."""
    return (list(LABELS).index(method), "") if method in LABELS else (len(LABELS), method)


def plot_per_intersection(rows: list[dict], path: Path) -> None:
    plt = pyplot()
    methods = sorted({r["method"] for r in rows}, key=_order)
    data = {m: _per_int(rows, m, "per_intersection_waiting") for m in methods}
    data = {m: d for m, d in data.items() if d is not None}
    if not data:
        return
    n = len(next(iter(data.values())))
    fig, ax = plt.subplots(figsize=(max(8, n * 0.7), 4.5))
    width = 0.8 / len(data)
    for i, (m, d) in enumerate(data.items()):
        ax.bar(np.arange(n) + i * width, d, width, label=LABELS.get(m, m))
    ax.set_xticks(np.arange(n) + 0.4 - width / 2, [str(i) for i in range(n)])
    ax.set_xlabel("controlled intersection")
    ax.set_ylabel("mean waiting per passage (s)")
    ax.set_title("Waiting per intersection (mean over runs)")
    ax.legend(fontsize=8)
    save_png(fig, path, dpi=110)


def plot_rv_distribution(rows: list[dict], path: Path) -> None:
    plt = pyplot()
    methods = [m for m in sorted({r["method"] for r in rows}, key=_order) if m not in BASELINES]
    data = {m: _per_int(rows, m, "per_intersection_rv_share") for m in methods}
    data = {m: d for m, d in data.items() if d is not None and np.isfinite(d).any()}
    if not data:
        return
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for m, d in data.items():
        ax.plot(np.arange(len(d)), d, marker="o", label=f"{LABELS.get(m, m)} (spread {np.nanstd(d):.3f})")
    ax.set_xticks(np.arange(len(next(iter(data.values())))))
    ax.set_xlabel("controlled intersection")
    ax.set_ylabel("RV share in control zones")
    ax.set_title("RV distribution across intersections (time-averaged)")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8)
    save_png(fig, path, dpi=110)

"""Which signals to keep: a greedy rule run on seeds the user will not report.

    narl scenario keep-signals SOURCE --at auto --controller fcfs --seeds 100,101,102 --out DIR

The rule, in three passes and an optional fourth (in the light engine unless ``--backend sumo`` is given; the
controller at the scenario's RV share and at ``--demand-scale``):

1. **Where the RVs wait more.** Run HV-Signalized and the controller on SOURCE (every
   controlled intersection unsignalized). Keep the signal at every intersection whose
   waiting per passage (pooled over the seeds) is higher under the controller.
2. **Add until nothing is lost.** Build that partly signalized scenario and run the
   controller on it. Until it *holds the signals' throughput* (below), also keep the
   signal at the unsignalized intersection whose passages fall furthest below the
   signals' (its deficit), and run again.
3. **Drop what is not needed.** Try removing each kept signal, the last added first;
   a removal stays if the controller still holds the signals' throughput and waits less.
4. **Safety** (``--safety``, off by default). Try removing each signal still kept, the
   last added first; a removal stays if the controller still holds the signals'
   throughput, still waits less than the signals, and collides at most
   :data:`SAFETY_CUT` times as often (a signal whose plan makes collisions, such as
   Colorado's intersection 16 with its two foe streams on green at once, goes).

*Holds the signals' throughput*: over the seeds, passages at least 98 % of the signals',
no more total time spent, and an insertion queue no longer than the signals' by more
than 10 % plus 5 vehicles (``TOLERANCE``: three seeds' means move by about that much;
without a tolerance the rule keeps signals to win back a dozen passages on a network
where the RVs wait a tenth of the signals' time). ``--strict`` drops the tolerance
(passages at least, queue at most the signals'): for when the queue itself is a target.

Each step is one run per seed (light: seconds each; SUMO: a fresh spawned process per
run, ``workers`` at a time, as ``narl validate`` runs them); the trace (every set tried
with its figures and why) is returned, and written into scenario.json by ``keep-signals``.

Why greedy and by hand, not a search library: the objective is one simulation per seed
and set, the sets are nested (a signal once kept stays kept), and each step has one
natural candidate (the largest deficit); a general optimizer would cost far more runs.
"""
from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

TOLERANCE = {"passages": 0.98, "queue": (1.10, 5.0)}  # passages >= 0.98 x; queue <= 1.10 x + 5
#: ``strict``: the signals' figures themselves (what a target "no fewer passages, no longer
#: queue" asks), for many seeds or a backend whose queue the default lets grow
STRICT = {"passages": 1.0, "queue": (1.0, 0.0)}
#: ``safety``: a kept signal goes if the controller then collides at most this many times
#: as often (pooled over the seeds), with the throughput held and waiting below the signals'
#: (a quarter fewer collisions: more than three seeds' means move by, so not noise)
SAFETY_CUT = 0.75
DURATION_S = 1500.0  # the length of `narl evaluate`'s runs
FIGURES = ("mean_waiting", "passages", "arrived", "insertion_queue", "total_time_spent_h", "collisions")


def _one_run(scenario: str, controller: str, seed: int, measure_start: float, backend: str,
             demand_scale: float, duration: float) -> dict:
    """One run's metrics (module level: it is what a spawned worker process calls)."""
    from narl_highway.controllers import run_episode

    return run_episode(scenario, controller, backend=backend, seed=seed, duration=duration,
                       measure_start=measure_start, demand_scale=demand_scale).metrics


def _runs(scenario: str, controller: str, seeds: Sequence[int], measure_start: float, backend: str = "light",
          demand_scale: float = 1.0, workers: int = 1, duration: float = DURATION_S) -> dict:
    kws = [dict(scenario=str(scenario), controller=controller, seed=int(s), measure_start=measure_start,
                backend=backend, demand_scale=demand_scale, duration=duration) for s in seeds]
    if backend == "light" and workers <= 1:
        ms = [_one_run(**kw) for kw in kws]
    else:  # libsumo holds one simulation per process: each run in its own spawned process
        from narl_highway.validation.isolation import run_isolated_many

        ms = [r.unwrap() for r in run_isolated_many(_one_run, kws, max_workers=max(1, int(workers)),
                                                    labels=[f"{controller} seed {kw['seed']}" for kw in kws])]
    n = np.sum([m["per_intersection_passages"] for m in ms], axis=0).astype(float)
    wait = np.sum([np.nan_to_num(np.asarray(m["per_intersection_waiting"], float)) * np.asarray(m["per_intersection_passages"])
                   for m in ms], axis=0)
    out = {k: float(np.mean([m[k] for m in ms])) for k in FIGURES}
    out["per_intersection_passages"] = (n / len(ms)).tolist()
    out["per_intersection_waiting"] = np.where(n > 0, wait / np.maximum(n, 1), 0.0).tolist()
    return out


def choose_kept_signals(source: str | Path, controller: str = "fcfs", seeds: Sequence[int] = (100, 101, 102),
                        measure_start: float | None = None, backend: str = "light", demand_scale: float = 1.0,
                        workers: int = 1, duration: float = DURATION_S, strict: bool = False,
                        safety: bool = False, log: Callable[[str], None] = lambda s: None) -> dict:
    """The greedy rule of the module doc on ``source``, judged in ``backend`` at
    ``demand_scale`` (``workers`` runs at a time; ``strict``: no tolerance, :data:`STRICT`;
    ``safety``: pass 4); returns ``{"kept": [indexes], "trace": [...], "signals": figures, "rule": text, ...}``."""
    from narl_highway.scenario import load_scenario

    from .keep_signals import keep_signals

    scen = load_scenario(source)
    if measure_start is None:
        measure_start = float(scen.defaults.get("warmup", 500.0))
    if backend not in ("light", "sumo"):
        raise ValueError(f"backend must be 'light' or 'sumo', got {backend!r}")
    if not demand_scale > 0:
        raise ValueError(f"demand scale must be > 0, got {demand_scale!r}")
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("the rule needs at least one seed")
    opts = dict(backend=backend, demand_scale=float(demand_scale), workers=workers, duration=float(duration))
    ref = _runs(source, "hv_signalized", seeds, measure_start, **opts)
    plain = _runs(source, controller, seeds, measure_start, **opts)
    ref_w, ref_n = np.array(ref["per_intersection_waiting"]), np.array(ref["per_intersection_passages"])
    kept = sorted(int(i) for i in np.flatnonzero(np.array(plain["per_intersection_waiting"]) > ref_w))
    trace = [{"kept": [], **{k: plain[k] for k in FIGURES}, "why": "the controller with every signal removed"}]
    log(f"signals: {_fmt(ref)}; {controller}, no signal kept: {_fmt(plain)}")

    tol = STRICT if strict else TOLERANCE
    q = tol["queue"]

    def holds(f: dict) -> bool:
        return (f["passages"] >= tol["passages"] * ref["passages"]
                and f["total_time_spent_h"] <= ref["total_time_spent_h"]
                and f["insertion_queue"] <= ref["insertion_queue"] * q[0] + q[1])

    with tempfile.TemporaryDirectory(prefix="narl-choose-") as tmp:
        measured: dict[tuple[int, ...], dict] = {}

        def run(kept_set: list[int], why: str) -> dict:
            key = tuple(kept_set)
            if key in measured:  # e.g. pass 3 dropping the signal pass 2 added last: no second run
                got, why = measured[key], why + " (measured before)"
            else:
                folder = Path(tmp) / f"keep{len(trace)}"
                keep_signals(source, [str(i) for i in kept_set], folder)
                got = measured[key] = _runs(str(folder), controller, seeds, measure_start, **opts)
            trace.append({"kept": list(kept_set), **{k: got[k] for k in FIGURES}, "holds": holds(got), "why": why})
            log(f"kept {kept_set}: {_fmt(got)}{' (holds)' if holds(got) else ''}: {why}")
            return got

        added = list(kept)
        got = run(kept, f"pass 1: waiting per passage above the signals' at {kept}") if kept else plain
        while not holds(got):
            deficit = ref_n - np.array(got["per_intersection_passages"])
            deficit[kept] = -np.inf
            best = int(np.argmax(deficit))
            if not np.isfinite(deficit[best]) or deficit[best] <= 0:
                break
            kept = sorted(kept + [best])
            added.append(best)
            got = run(kept, f"pass 2: largest passage deficit against the signals at {best} ({deficit[best]:.0f} per run)")
        def drop_each(label: str, better: Callable[[dict, dict], bool]) -> None:
            """Try removing each signal still kept, the last added first; a removal stays if
            the controller still holds the throughput and ``better(trial, current)``."""
            nonlocal kept, got
            for i in reversed(added):
                if i not in kept:
                    continue
                trial = [k for k in kept if k != i]
                t = run(trial, f"{label}: without {i}") if trial else plain
                if holds(t) and better(t, got):
                    kept, got = trial, t

        if holds(got):
            drop_each("pass 3", lambda t, cur: t["mean_waiting"] < cur["mean_waiting"])
            if safety:
                drop_each("pass 4 (safety)", lambda t, cur: t["mean_waiting"] < ref["mean_waiting"]
                          and t["collisions"] <= SAFETY_CUT * cur["collisions"])
    criterion = (f"passages >= {tol['passages']:g} x, total time <=, insertion queue <= {q[0]:g} x"
                 + (f" + {q[1]:g}" if q[1] else ""))
    where = f"{backend} engine" if backend == "light" else "SUMO"
    where += f", demand x{demand_scale:g}" if demand_scale != 1.0 else ""
    rule = (f"{controller} on seeds {','.join(map(str, seeds))} ({where}): keep where its waiting per passage exceeds the "
            f"signals', add the largest passage deficit until it holds the signals' throughput ({criterion}), then drop "
            "each kept signal whose removal keeps that and lowers waiting")
    if safety:
        rule += (f", then each whose removal keeps that, waiting below the signals' and at most {SAFETY_CUT:g} x the "
                 "collisions")
    return {"kept": kept, "holds": holds(got), "trace": trace, "signals": {k: ref[k] for k in FIGURES},
            "rule": rule, "criterion": criterion, "controller": controller, "seeds": seeds, "backend": backend,
            "demand_scale": float(demand_scale), "strict": bool(strict), "safety": bool(safety)}


def _fmt(f: dict) -> str:
    return (f"{f['mean_waiting']:.2f} s, {f['passages']:.0f} passages, queue {f['insertion_queue']:.0f}, "
            f"{f['total_time_spent_h']:.1f} veh-h")

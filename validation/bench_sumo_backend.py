"""Stepping speed of :class:`.sumo_backend.SumoEngine` against a plain libsumo replay.

Both run the same Colorado departures (HVs only, signalized net), the same vehicle types
(IDM ``stepping`` = step length, as the backend writes them), the same step length and
seed, each in its own spawned process, alternating, ``repeats`` times; the figures are
vehicle-updates per second of stepping (SUMO's step plus, for the backend, reading and
mirroring every vehicle and the shared metrics). Timings are printed, never asserted;
the machine is shared, so only the ratio measured side by side means anything.

Command line::

    python -m narl_highway.validation.bench_sumo_backend --duration 300 --repeats 3
"""
from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import asdict
from typing import Any, Sequence

from narl_highway.scenario import load_scenario
from narl_highway.semantics import HUMAN, ROBOT
from narl_highway.simulation import make_departures

from .isolation import run_isolated
from .replay import replay_departures
from .sumo_backend import SumoVehicleType, run_sumo_summary

__all__ = ["bench_backend_vs_replay", "main"]


def _replay(scenario_name: str, duration: float, step_length: float, seed: int) -> dict[str, Any]:
    sc = load_scenario(scenario_name)
    dep = make_departures(sc, duration, seed=seed)
    hv = SumoVehicleType(**asdict(HUMAN), stepping=step_length)
    rv = SumoVehicleType(**asdict(ROBOT), stepping=step_length)
    r = replay_departures(sc.net_path("signalized"), dep, step_length=step_length, duration=duration, seed=seed,
                          hv_type=hv, rv_type=rv)
    return {"vehicle_updates": r["vehicle_updates"], "wall_s": r["wall_s"], "inserted": r["inserted"],
            "arrived": r["arrived"], "sumo_version": r["sumo_version"]}


def _backend(scenario_name: str, duration: float, step_length: float, seed: int) -> dict[str, Any]:
    s = run_sumo_summary(scenario_name, None, duration=duration, seed=seed, junction_mode="signal",
                         step_length=step_length, measure_start=0.0)
    st = s["stepping"]
    return {"vehicle_updates": s["vehicle_updates"], "wall_s": st["run_wall_s"], "step_wall_s": st["step_wall_s"],
            "mirror_wall_s": st["mirror_wall_s"], "inserted": s["inserted"], "arrived": s["arrived"],
            "sumo_version": s["sumo_version"]}


def _light(scenario_name: str, duration: float, step_length: float, seed: int) -> dict[str, Any]:
    from narl_highway.simulation import make_engine

    eng = make_engine(scenario_name, duration=duration, seed=seed, junction_mode="signal", step_length=step_length,
                      measure_start=0.0)
    t0 = time.perf_counter()
    eng.run()
    wall = time.perf_counter() - t0
    s = eng.metrics.summary()
    return {"vehicle_updates": s["vehicle_updates"], "wall_s": wall, "inserted": s["inserted"], "arrived": s["arrived"]}


def bench_backend_vs_replay(scenario: str = "colorado_springs", duration: float = 300.0, step_length: float = 1.0,
                            seed: int = 0, repeats: int = 3, light: bool = True, timeout: float = 600.0) -> dict[str, Any]:
    """Median (and best) vehicle-updates/s of the plain replay, the SUMO backend (and the lightweight
    engine), each run in a spawned process, alternating; plus the per-run figures."""
    runs: dict[str, list[dict]] = {"replay": [], "sumo_engine": []}
    if light:
        runs["light_engine"] = []
    fns = {"replay": _replay, "sumo_engine": _backend, "light_engine": _light}
    kw = dict(scenario_name=scenario, duration=duration, step_length=step_length, seed=seed)
    for _ in range(repeats):
        for name in runs:
            runs[name].append(run_isolated(fns[name], kw, timeout=timeout, label=name))
    out: dict[str, Any] = {"scenario": scenario, "duration": duration, "step_length": step_length, "seed": seed,
                           "repeats": repeats, "runs": runs}
    for name, rs in runs.items():
        ups = [r["vehicle_updates"] / r["wall_s"] for r in rs]
        out[f"{name}_updates_per_s"] = statistics.median(ups)
        out[f"{name}_best_updates_per_s"] = max(ups)  # least disturbed by other load
        out[f"{name}_vehicle_updates"] = rs[0]["vehicle_updates"]
    out["sumo_version"] = runs["replay"][0]["sumo_version"]
    out["backend_over_replay"] = out["sumo_engine_updates_per_s"] / out["replay_updates_per_s"]
    out["backend_over_replay_best"] = out["sumo_engine_best_updates_per_s"] / out["replay_best_updates_per_s"]
    if light:
        out["light_over_backend"] = out["light_engine_updates_per_s"] / out["sumo_engine_updates_per_s"]
    return out


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="colorado_springs")
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--step-length", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-light", action="store_true", help="skip the lightweight engine")
    args = ap.parse_args(argv)
    r = bench_backend_vs_replay(args.scenario, args.duration, args.step_length, args.seed, args.repeats,
                                light=not args.no_light)
    print(f"SUMO {r['sumo_version']}, {r['scenario']}, {r['duration']:g} s at {r['step_length']:g} s, seed {r['seed']}, "
          f"median of {r['repeats']} (spawned processes, alternating)")
    for name in ("replay", "sumo_engine", "light_engine"):
        if f"{name}_updates_per_s" in r:
            print(f"  {name:13s} median {r[f'{name}_updates_per_s']:8.0f}, best {r[f'{name}_best_updates_per_s']:8.0f} "
                  f"veh-updates/s ({r[f'{name}_vehicle_updates']} updates)")
    print(f"  SumoEngine / plain replay = {r['backend_over_replay']:.2f} (median), {r['backend_over_replay_best']:.2f} (best)")
    if "light_over_backend" in r:
        print(f"  light engine / SumoEngine = {r['light_over_backend']:.2f}")
    for rr in r["runs"]["sumo_engine"]:
        print(f"  SumoEngine run: SUMO step {rr['step_wall_s']:.2f} s, mirror {rr['mirror_wall_s']:.2f} s, "
              f"total {rr['wall_s']:.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

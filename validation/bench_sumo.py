"""SUMO stepping benchmark on the Colorado Springs demand (HV only, 1,500 s).

:func:`bench_sumo_colorado` reads a demand table (CSV, see
:meth:`narl_highway.demand.DemandTable.read_csv`) and a net, generates one seeded list
of departures (HVs only), replays it in a spawned libsumo process and returns the replay
statistics (:func:`.replay.replay_departures`): vehicle-updates per second, wall time,
inserted / arrived / still queued, teleports and collisions.

Inputs, when not given: the shipped scenario files ``scenarios/colorado_springs/``
(``signalized.net.xml.gz``, ``demand.csv``).

Command line (timings are printed, never asserted; compare them only side by side)::

    python -m narl_highway.validation.bench_sumo --step-length 1.0 0.5
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from narl_highway.demand import DemandTable, generate_departures, read_sumo_route_counts

from .replay import replay_departures, replay_departures_isolated

__all__ = ["demand_table_from_sumo_routes", "colorado_inputs", "bench_sumo_colorado", "main"]

REPO_ROOT = Path(__file__).resolve().parents[1]


def _scenario_dir() -> Path:
    try:
        import narl_highway.scenarios as scenarios_pkg

        return Path(scenarios_pkg.__file__).resolve().parent / "colorado_springs"
    except ImportError:
        return REPO_ROOT / "scenarios" / "colorado_springs"


def demand_table_from_sumo_routes(route_path: str | os.PathLike, horizon_s: float) -> DemandTable:
    """Demand table of a routed SUMO file: one row per distinct edge list (first-seen
    order, ids ``r000``...), rate = number of vehicles on it / ``horizon_s``.

    Vehicles with an inline ``<route edges=...>`` and vehicles naming a top-level
    ``<route id=...>`` are both understood.
    """
    if not (math.isfinite(horizon_s) and horizon_s > 0):
        raise ValueError(f"horizon_s must be a positive number of seconds, got {horizon_s!r}")
    counts, _, _ = read_sumo_route_counts(route_path)
    if not counts:
        raise ValueError(f"{route_path}: no vehicles found")
    width = max(3, len(str(len(counts) - 1)))
    ids = tuple(f"r{i:0{width}d}" for i in range(len(counts)))
    return DemandTable(ids, tuple(counts), np.array([c / horizon_s for c in counts.values()]))


def colorado_inputs(work_dir: str | os.PathLike | None = None) -> tuple[Path, Path, str]:
    """``(net_path, demand_csv, source)`` for the Colorado benchmark: the shipped scenario
    files (``work_dir`` is accepted for compatibility and unused)."""
    scen = _scenario_dir()
    net, csv = scen / "signalized.net.xml.gz", scen / "demand.csv"
    if not (net.is_file() and csv.is_file()):
        raise FileNotFoundError(f"no Colorado inputs: {net} and {csv} must both exist (the installed scenario)")
    return net, csv, "scenario"


def bench_sumo_colorado(
    step_length: float = 1.0, net_path: str | os.PathLike | None = None, demand_csv: str | os.PathLike | None = None,
    duration: float = 1500.0, seed: int = 0, sumo_seed: int | None = None, time_to_teleport: float = -1.0,
    isolated: bool = True, timeout: float | None = None, use_traci: bool = False,
) -> dict[str, Any]:
    """Replay ``duration`` s of Colorado demand, HVs only, at ``step_length``; return the stats.

    ``net_path`` and ``demand_csv`` default to :func:`colorado_inputs`. ``seed`` seeds
    the departure generator, ``sumo_seed`` (default: ``seed``) SUMO. ``isolated`` runs
    SUMO in a spawned process (the default; required if this process already holds a
    libsumo simulation). The result is :func:`.replay.replay_departures`'s dict plus
    ``demand_csv``, ``demand_source``, ``demand_rate_veh_per_h`` and ``demand_routes``.
    """
    tmp = None
    source = "given"
    if net_path is None or demand_csv is None:
        tmp = tempfile.TemporaryDirectory(prefix="narl-bench-")
        d_net, d_csv, source = colorado_inputs(tmp.name)
        net_path = d_net if net_path is None else net_path
        demand_csv = d_csv if demand_csv is None else demand_csv
    try:
        demand = DemandTable.read_csv(demand_csv)
        departures = generate_departures(demand, duration=duration, seed=seed, rv_rate=0.0)
        kwargs = dict(step_length=step_length, duration=duration, seed=seed if sumo_seed is None else sumo_seed,
                      record_every=0, use_traci=use_traci, time_to_teleport=time_to_teleport)
        if isolated:
            stats = replay_departures_isolated(net_path, departures, timeout=timeout, **kwargs)
        else:
            stats = replay_departures(net_path, departures, **kwargs)
    finally:
        if tmp is not None:
            tmp.cleanup()
    stats.update(demand_csv=str(demand_csv), demand_source=source, demand_rate_veh_per_h=demand.total_rate * 3600.0,
                 demand_routes=len(demand.route_ids))
    return stats


_FIELDS = ("step_length", "startup_s", "wall_s", "vehicle_updates", "updates_per_s", "max_in_network", "departures",
           "inserted", "arrived", "still_in_network", "still_queued_for_insertion", "not_yet_due", "teleports",
           "collisions", "collision_events")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--step-length", type=float, nargs="+", default=[1.0, 0.5], help="step lengths to run (s)")
    ap.add_argument("--net", help="net file (default: scenario, else reference)")
    ap.add_argument("--demand", help="demand CSV (default: scenario, else derived from the reference routes)")
    ap.add_argument("--duration", type=float, default=1500.0, help="simulated seconds")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--time-to-teleport", type=float, default=-1.0, help="SUMO --time-to-teleport (<= 0: never)")
    ap.add_argument("--timeout", type=float, default=None, help="per run, s")
    ap.add_argument("--json", help="also write all results to this JSON file")
    args = ap.parse_args(argv)
    results = []
    for step in args.step_length:
        r = bench_sumo_colorado(step, net_path=args.net, demand_csv=args.demand, duration=args.duration, seed=args.seed,
                                time_to_teleport=args.time_to_teleport, timeout=args.timeout)
        results.append(r)
        print(f"SUMO {r['sumo_version']} ({r['backend']}), net {r['net_path']}, demand {r['demand_source']} "
              f"({r['demand_rate_veh_per_h']:.0f} veh/h), {r['duration']:g} s, seed {r['seed']}, "
              f"time-to-teleport {r['time_to_teleport']:g}")
        print("  " + ", ".join(f"{k}={r[k]:.4g}" if isinstance(r[k], float) else f"{k}={r[k]}" for k in _FIELDS))
        if r["collisions"]:
            print(f"  collisions by type {r['collisions_by_type']}, by lane {r['collisions_by_lane']}")
        sys.stdout.flush()
    if args.json:
        with open(args.json, "w") as fh:
            json.dump([{k: v for k, v in r.items() if k != "trajectories"} for r in results], fh, indent=2, default=str)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

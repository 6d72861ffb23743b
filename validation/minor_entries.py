"""Entries at yielding lines, measured alike in both backends.

``python -m narl_highway.validation.minor_entries colorado_springs --controller hv_unsignalized
--scale 0.75 --seeds 0 --at 16`` runs the light engine and SUMO on the same departures (and
the light engine again under each ``--variant`` of engine options given) and prints one table
row per run: how the HVs that leave a yielding line enter, and whether the next one in line
follows.

:class:`MinorEntries` is a progress callback that reads the engine's arrays after every
step (the SUMO backend mirrors SUMO's vehicles into the same arrays, so one definition
serves both) and changes nothing. For every HV that enters a controlled junction on a link
that yields to some foe, from the front of its lane within 15 m of the line (a *leader*),
it records, as of the step before it entered:

- the arrival of the nearest priority foe: distance / speed of the vehicles faster than
  1 m/s within 200 m of a foe link's line, on its incoming lane or the lane before it,
  whose route takes that link;
- how long the leader had stood (< 0.1 m/s without a break);
- whether a vehicle on a link it yields to was inside the junction short of their crossing
  point, moving or standing (< 1 m/s);

and for the next HV on that lane, if it is within 15 m of the line (its *follower*): the
nearest priority foe's arrival one step after the entry, and whether it entered within
``FOLLOW_WINDOW_S``. Why written by hand: SUMO's own outputs have no such per-decision view
in both backends at once; the definition is the project's.
"""
from __future__ import annotations

import argparse
import collections
from dataclasses import dataclass

import numpy as np

from ..engine.core import ACTIVE

#: a follower that enters within this many seconds of its leader entered "followed"
FOLLOW_WINDOW_S = 3.0
#: leaders and followers are vehicles within this many metres of their line
LINE_REACH_M = 15.0
#: foes farther from their line than this are not counted (the engine's approach horizon)
FOE_HORIZON_M = 200.0


@dataclass(frozen=True)
class Entry:
    """One leader's entry (see the module doc)."""

    intersection: int  # controlled intersection index
    time: float  # s, the step it was found inside
    foe_arrival: float  # s, nearest priority foe's arrival the step before (inf: none)
    stood: float  # s the leader had stood
    inside_moving: int  # vehicles on links it yields to, inside short of the crossing, >= 1 m/s
    inside_standing: int  # the same, < 1 m/s
    has_follower: bool
    follower_foe_arrival: float  # s, one step after the entry (inf: none; nan: no follower)
    followed: bool  # the follower entered within FOLLOW_WINDOW_S


class MinorEntries:
    """Progress callback recording every leader's :class:`Entry` (``self.entries``)."""

    def __init__(self):
        self.entries: list[Entry] = []
        self._ready = False
        self._fronts: dict[int, tuple] = {}  # vehicle -> (lane, link, foe arrival, stood, moving, standing)
        self._pending: dict[int, dict] = {}  # follower -> its leader's entry so far

    def _setup(self, eng) -> None:
        g = eng.graph
        # per controlled yielding link: (foe link, crossing distance along the foe) it yields to
        self._yields_to = collections.defaultdict(list)
        for lk in range(g.n_links):
            if eng._link_ctrl[lk] < 0:
                continue
            for r in range(g.foe_ptr[lk], g.foe_ptr[lk + 1]):
                if g.foe_yield[r]:
                    self._yields_to[lk].append((int(g.foe_link[r]), float(g.foe_cross_other[r])))
        self._stood = np.zeros(len(eng.state))
        self._ready = True

    @staticmethod
    def _links(eng, veh: np.ndarray, lanes: np.ndarray, ahead: int = 1) -> np.ndarray:
        """The link each vehicle ``veh`` takes from ``lanes`` onto the ``ahead``-th edge of its
        route from its current one; -1 where none (route end, or no junction link)."""
        g = eng.graph
        k = eng.k[veh] + ahead
        has = k < eng.route_len[veh]
        edges = np.where(has, eng.routes.edges[eng.route_base[veh] + np.where(has, k, 0)], -1)
        row = g.connection(lanes, edges)
        return np.where(row >= 0, g.conn_link[np.maximum(row, 0)], -1)

    def _foe_arrivals(self, eng, veh: np.ndarray, link: np.ndarray) -> np.ndarray:
        """Per link, the earliest arrival (s) of a vehicle faster than 1 m/s at its line
        (``veh`` on normal lanes, ``link`` the one each takes next)."""
        g = eng.graph
        arrival = np.full(g.n_links, np.inf)
        quick = eng.speed[veh] > 1.0
        fast, lk = veh[quick], link[quick]
        ln = eng.lane[fast]
        v = eng.speed[fast]
        on = lk >= 0
        fast, ln, v, lk = fast[on], ln[on], v[on], lk[on]
        d = g.lane_length[ln] - eng.pos[fast]
        near = d < FOE_HORIZON_M
        np.minimum.at(arrival, lk[near], d[near] / v[near])
        nl = g.link_to_lane[lk]  # and the link after it, one junction on
        lk2 = self._links(eng, fast, nl, ahead=2)
        d2 = d + g.link_length[lk] + g.lane_length[nl]
        near = (lk2 >= 0) & (d2 < FOE_HORIZON_M)
        np.minimum.at(arrival, lk2[near], d2[near] / v[near])
        return arrival

    def __call__(self, eng) -> None:
        if not self._ready:
            self._setup(eng)
        g = eng.graph
        n = len(eng.state)
        if len(self._stood) < n:
            self._stood = np.r_[self._stood, np.zeros(n - len(self._stood))]
        active = eng.state == ACTIVE
        act = np.flatnonzero(active & (eng.lane >= 0))
        lane = eng.lane[act]
        internal = g.lane_internal[lane]
        normal, ln = act[~internal], lane[~internal]
        next_link = np.full(n, -1)  # per vehicle on a normal lane, the link it takes next
        next_link[normal] = self._links(eng, normal, ln)
        arrival = self._foe_arrivals(eng, normal, next_link[normal])
        nearest = lambda lk: min((float(arrival[f]) for f, _ in self._yields_to[lk]), default=np.inf)  # noqa: E731
        # followers waiting on their leader's entry
        for f, rec in list(self._pending.items()):
            gone = eng.state[f] != ACTIVE or eng.lane[f] != rec["lane"]
            if gone or eng.time - rec["time"] > FOLLOW_WINDOW_S:
                self.entries.append(Entry(rec["inter"], rec["time"], rec["foe_arrival"], rec["stood"], rec["moving"],
                                          rec["standing"], True, rec["f_arrival"],
                                          bool(gone and eng.time - rec["time"] <= FOLLOW_WINDOW_S)))
                del self._pending[f]
            elif np.isnan(rec["f_arrival"]):
                rec["f_arrival"] = nearest(rec["link"])
        # last step's fronts that are now inside (or gone): entries
        measuring = eng.time > eng.config.measure_start
        for x, (l_, lk, eta, stood, moving, standing) in self._fronts.items():
            if eng.state[x] == ACTIVE and (eng.lane[x] == l_ or not g.lane_internal[max(eng.lane[x], 0)]):
                continue
            if not measuring:
                continue
            on = normal[ln == l_]
            rec = dict(inter=int(eng._link_ctrl[lk]), time=float(eng.time), foe_arrival=eta, stood=stood, moving=moving,
                       standing=standing, lane=l_, link=lk, f_arrival=np.nan)
            fol = int(on[np.argmax(eng.pos[on])]) if len(on) else -1
            if (fol < 0 or eng.is_rv[fol] or fol in self._pending or g.lane_length[l_] - eng.pos[fol] > LINE_REACH_M
                    or next_link[fol] != lk):
                self.entries.append(Entry(rec["inter"], rec["time"], eta, stood, moving, standing, False, np.nan, False))
            else:
                self._pending[fol] = rec
        self._stood = np.where(active & (eng.speed < 0.1), self._stood + eng.dt, 0.0)
        # this step's fronts of yielding lanes, with what their entry would be judged by
        self._fronts = {}
        if len(normal) == 0:
            return
        order = np.lexsort((eng.pos[normal], ln))
        last = np.r_[ln[order][1:] != ln[order][:-1], True]
        inside = act[internal]
        inside_on = collections.defaultdict(list)  # link -> (rear along it, speed)
        for o in inside.tolist():
            lo = int(eng.lane[o])
            inside_on[int(g.lane_link[lo])].append((g.lane_link_offset[lo] + eng.pos[o] - eng.length[o], eng.speed[o]))
        for x in normal[order][last].tolist():
            l_ = int(eng.lane[x])
            lk = int(next_link[x])
            if lk not in self._yields_to or eng.is_rv[x] or g.lane_length[l_] - eng.pos[x] > LINE_REACH_M:
                continue
            moving = standing = 0
            for f, cross in self._yields_to[lk]:
                for rear, v in inside_on.get(f, ()):
                    if rear < cross:
                        moving += v >= 1.0
                        standing += v < 1.0
            self._fronts[x] = (l_, lk, nearest(lk), float(self._stood[x]), moving, standing)


def summarize(entries: list[Entry], at: set[int] | None = None) -> dict:
    """Shares over the leaders (at the intersections ``at``, or all): with a follower, how
    often it followed; the leaders' foe arrivals (< 4 s, 4-8 s, >= 8 s or none), median time
    stood, the share that stood at all and how long those stood on average, and how often
    they entered with a foe inside short of the crossing."""
    e = [x for x in entries if at is None or x.intersection in at]
    fol = [x for x in e if x.has_follower]
    arr = np.array([x.foe_arrival for x in e]) if e else np.zeros(0)
    share = lambda m: float(np.mean(m)) if len(m) else float("nan")  # noqa: E731
    return {
        "leaders": len(e),
        "with_follower": len(fol),
        "followed": share([x.followed for x in fol]),
        "follower_sees_foe_4s": share([x.follower_foe_arrival < 4.0 for x in fol]),
        "leader_gap_lt4": share(arr < 4.0),
        "leader_gap_4_8": share((arr >= 4.0) & (arr < 8.0)),
        "leader_gap_ge8": share(arr >= 8.0),
        "leader_stood_median": float(np.median([x.stood for x in e])) if e else float("nan"),
        "leader_stood": share([x.stood > 0 for x in e]),
        "leader_stood_mean": float(np.mean([x.stood for x in e if x.stood > 0])) if any(x.stood > 0 for x in e)
        else float("nan"),
        "inside_moving": share([x.inside_moving > 0 for x in e]),
        "inside_standing": share([x.inside_standing > 0 for x in e]),
    }


def measure(scenario: str, controller: str, backend: str, seed: int, scale: float, duration: float,
            measure_start: float, **options) -> tuple[list[Entry], dict]:
    """One run with the observer: (entries, the run's metrics)."""
    from ..controllers import run_episode

    obs = MinorEntries()
    ep = run_episode(scenario, controller, backend=backend, seed=seed, duration=duration, measure_start=measure_start,
                     demand_scale=scale, progress=obs, **options)
    return obs.entries, ep.metrics


def _variant(text: str) -> dict:
    """``KEY=VALUE,KEY=VALUE`` -> engine options, parsed and checked as ``narl validate
    --light-option`` does."""
    from .sweep import parse_light_options

    try:
        return parse_light_options(text.split(","))
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"--variant {text!r}: {e}") from None


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario")
    ap.add_argument("--controller", default="hv_unsignalized")
    ap.add_argument("--scale", type=float, default=1.0, help="demand scale")
    ap.add_argument("--seeds", default="0", help="comma-separated")
    ap.add_argument("--duration", type=float, default=1500.0, help="s")
    ap.add_argument("--measure-start", type=float, default=500.0, help="s")
    ap.add_argument("--at", default="", help="comma-separated intersection indices (default: all)")
    ap.add_argument("--variant", action="append", default=[], type=_variant, metavar="KEY=VALUE[,KEY=VALUE...]",
                    help="engine options of one more light-engine row (repeatable)")
    ap.add_argument("--no-sumo", action="store_true", help="light engine only")
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",") if s]
    at = {int(s) for s in args.at.split(",") if s} or None
    rows = [("light", "light", {})] + [("light " + ",".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                                                            for k, v in opts.items()), "light", opts)
                                       for opts in args.variant]
    if not args.no_sumo:
        rows.append(("sumo", "sumo", {}))
    cols = ("leaders", "with_follower", "followed", "follower_sees_foe_4s", "leader_gap_lt4", "leader_gap_4_8",
            "leader_gap_ge8", "leader_stood_median", "leader_stood", "leader_stood_mean", "inside_moving",
            "inside_standing")
    print("| run | waiting s | passages | " + " | ".join(cols) + " |")
    print("|" + "---|" * (len(cols) + 3))
    for name, backend, opts in rows:
        entries, waits, passes = [], [], 0
        for seed in seeds:
            e, m = measure(args.scenario, args.controller, backend, seed, args.scale, args.duration,
                           args.measure_start, **opts)
            entries += e
            waits.append(m["mean_waiting"])
            passes += m["passages"]
        s = summarize(entries, at)
        cells = []
        for c in cols:
            v = s[c]
            if isinstance(v, int):
                cells.append(str(v))
            elif not np.isfinite(v):
                cells.append("n/a")
            else:
                cells.append(f"{v:.1f}" if c in ("leader_stood_median", "leader_stood_mean") else f"{v:.0%}")
        print(f"| {name} | {np.mean(waits):.2f} | {passes:,} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()

"""A platoon rule for RVs: at each intersection one direction is served at a time, and
it keeps the right of way while its RVs keep arriving, up to ``max_green`` s; then (or
when it has no RV waiting) the direction whose RV has waited longest takes over. Every
RV of the served direction is told Go, so RVs close behind each other cross as a platoon;
the others stop. With ``safe=True`` a served RV is held (Stop) while a vehicle drives
towards the junction, within ``horizon`` m of its line, on an approach that the RV's
link must yield to (right-of-way rules): a Go would cut in front of it.

It keeps state between calls (the served direction and since when), so it is a class:
``narl simulate`` makes a fresh instance for each run. Written against the public
controller protocol (:mod:`narl_highway.controllers`):

    narl simulate grid-2x2 --controller examples/platoon.py:Platoon --duration 300
    python examples/platoon.py [SCENARIO] [DURATION_S]
"""

import numpy as np

from narl_highway.semantics import GO, STOP


class Platoon:
    name = "platoon"

    def __init__(self, max_green: float = 20.0, safe: bool = False, horizon: float = 30.0):
        self.max_green = float(max_green)
        if not self.max_green > 0:
            raise ValueError(f"max_green must be > 0 s, got {max_green!r}")
        self.safe, self.horizon = bool(safe), float(horizon)
        self.served = None  # per intersection: the direction served, -1 none
        self.since = None  # per intersection: s at which it began to be served

    def __call__(self, engine):
        if self.served is None or len(self.served) != engine.inter.n:
            self.served = np.full(engine.inter.n, -1)
            self.since = np.zeros(engine.inter.n)
        req = engine.decision_requests()
        veh, inter, direction = req["vehicle"], req["intersection"], req["direction"]
        # the served direction keeps the right of way while it has an RV waiting, up to max_green
        has_served = np.zeros(engine.inter.n, bool)
        has_served[inter[direction == self.served[inter]]] = True
        keep = has_served & (engine.time - self.since < self.max_green)
        # elsewhere: the direction whose RV has waited longest (another one when its time is up)
        wait = engine.zone_wait[veh] - 1e9 * (direction == self.served[inter])  # time up: let another go first
        order = np.lexsort((-wait, inter))
        first = np.r_[True, inter[order][1:] != inter[order][:-1]]
        change = np.zeros(engine.inter.n, bool)
        change[inter] = True
        change &= ~keep
        pick = np.full(engine.inter.n, -1)
        pick[inter[order][first]] = direction[order][first]
        switched = change & (pick != self.served)
        self.since[switched] = engine.time
        self.served[change] = pick[change]
        green = direction == self.served[inter]
        if self.safe:
            green &= ~self._foe_driving_in(engine, veh)
        return veh, np.where(green, GO, STOP).astype(np.int8)

    def _foe_driving_in(self, engine, veh):
        """Per RV: does a vehicle drive towards its junction on an approach that its link must
        yield to (the net's right-of-way response bits)? Then a Go would cut in front of it."""
        g, r = engine.graph, engine.routes
        if getattr(self, "_pair_link", None) is None:  # per controlled link: its priority foes' approaches
            links, dirs = [], []
            for link in np.unique(r.xing_link):
                lo, hi = g.foe_ptr[link], g.foe_ptr[link + 1]
                foes = g.foe_link[lo:hi][g.foe_yield[lo:hi]]
                d = np.unique(engine.inter.edge_dir[g.lane_edge[g.link_from_lane[foes]]])
                d = d[d >= 0]
                links += [link] * len(d)
                dirs += d.tolist()
            self._pair_link, self._pair_dir = np.array(links, np.int64), np.array(dirs, np.int64)
        zone = engine.zone_members()
        zone = zone[(engine.xing[zone] < engine.xing_end[zone]) & (engine.speed[zone] > 1.0)]
        zone = zone[engine._line_distance(zone) <= self.horizon]  # within horizon m of its line
        moving = np.zeros(len(engine.inter.dir_edge), bool)
        moving[r.xing_dir[engine.xing[zone]]] = True
        unsafe = np.zeros(g.n_links, bool)
        unsafe[self._pair_link[moving[self._pair_dir]]] = True
        return unsafe[r.xing_link[engine.xing[veh]]]


class SafePlatoon(Platoon):
    """The platoon rule with the right-of-way guard (``safe=True``), as tuned on dev seeds
    100-102 on Colorado (docs/results.md, "Rule-based controllers against the signals")."""

    name = "safe_platoon"

    def __init__(self, max_green: float = 20.0, horizon: float = 30.0):
        super().__init__(max_green, safe=True, horizon=horizon)


if __name__ == "__main__":
    from narl_highway.controllers import example_main

    example_main(Platoon())

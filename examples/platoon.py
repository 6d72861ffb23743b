"""A platoon rule for RVs: at each intersection one direction is served at a time, and
it keeps the right of way while its RVs keep arriving, up to ``max_green`` s; then (or
when it has no RV waiting) the direction whose RV has waited longest takes over. Every
RV of the served direction is told Go, so RVs close behind each other cross as a platoon;
the others stop.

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

    def __init__(self, max_green: float = 20.0):
        self.max_green = float(max_green)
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
        return veh, np.where(direction == self.served[inter], GO, STOP).astype(np.int8)


if __name__ == "__main__":
    from narl_highway.controllers import example_main

    example_main(Platoon())

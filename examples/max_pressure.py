"""A max-pressure rule for RVs: at each intersection, the direction with the highest
pressure goes, every other awaiting RV stops.

The pressure of a direction is the number of vehicles (HVs and RVs) in its control zone
minus the mean number of vehicles on the roads its awaiting RVs would enter (a full exit
lowers it, so the rule does not feed a queue that cannot drain); ties go to the longest
wait. Written against the public controller protocol (:mod:`narl_highway.controllers`):

    narl simulate grid-2x2 --controller examples/max_pressure.py:MaxPressure --duration 300
    python examples/max_pressure.py [SCENARIO] [DURATION_S]
"""

import numpy as np

from narl_highway.semantics import GO, STOP


class MaxPressure:
    name = "max_pressure"

    def __call__(self, engine):
        req = engine.decision_requests()
        veh, inter, direction = req["vehicle"], req["intersection"], req["direction"]
        g, n_dir = engine.graph, len(engine.inter.dir_edge)
        # upstream: vehicles in a control zone, counted on the direction of their approach edge
        zone = engine.zone_members()
        zdir = engine.inter.edge_dir[g.lane_edge[engine.lane[zone]]]
        upstream = np.bincount(zdir[zdir >= 0], minlength=n_dir).astype(float)
        # downstream: vehicles on the edge each awaiting RV's link leads to
        act = engine.active
        on_edge = np.bincount(g.lane_edge[engine.lane[act]], minlength=g.n_edges)
        out_edge = g.lane_edge[g.link_to_lane[engine.routes.xing_link[engine.xing[veh]]]]
        down_sum = np.bincount(direction, weights=on_edge[out_edge], minlength=n_dir)
        down_n = np.bincount(direction, minlength=n_dir)
        pressure = upstream - down_sum / np.maximum(down_n, 1)
        # per intersection, the awaiting direction of highest pressure (then longest wait)
        wait = engine.zone_wait[veh]
        order = np.lexsort((-wait, -pressure[direction], inter))
        first = np.r_[True, inter[order][1:] != inter[order][:-1]]
        winner = np.full(engine.inter.n, -1)
        winner[inter[order][first]] = direction[order][first]
        return veh, np.where(direction == winner[inter], GO, STOP).astype(np.int8)


if __name__ == "__main__":
    from narl_highway.controllers import example_main

    example_main(MaxPressure())

"""A hand-written RV controller: at each intersection, the direction whose RV has waited
longest goes; every other awaiting RV stops.

    python examples/longest_wait_first.py [SCENARIO] [DURATION_S]
"""
import sys

import numpy as np

from narl_highway.semantics import GO, STOP
from narl_highway.simulation import make_engine


def longest_wait_first(engine):
    req = engine.decision_requests()  # the RVs in a control zone that await a decision
    veh, inter, direction = req["vehicle"], req["intersection"], req["direction"]
    wait = engine.zone_wait[veh]  # s each has waited in its current control zone
    order = np.lexsort((-wait, inter))  # by intersection, longest wait first
    first = np.r_[True, inter[order][1:] != inter[order][:-1]]
    winner = np.full(engine.inter.n, -1)
    winner[inter[order][first]] = direction[order][first]
    return veh, np.where(direction == winner[inter], GO, STOP)


if __name__ == "__main__":
    scenario = sys.argv[1] if len(sys.argv) > 1 else "colorado_springs"
    duration = float(sys.argv[2]) if len(sys.argv) > 2 else 1500.0
    engine = make_engine(scenario, duration=duration, seed=0, rv_rate=0.6, junction_mode="rv",
                         measure_start=duration / 3)
    engine.run(longest_wait_first)
    s = engine.metrics.summary()
    print(f"{scenario}: mean waiting {s['mean_waiting']:.2f} s over {s['passages']} passages, "
          f"{s['arrived']} arrived, {s['insertion_queue']} queued for insertion, "
          f"{s['conflicts_controlled']} conflicts, {s['forced_commits']} forced commits")

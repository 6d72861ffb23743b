"""A gap-reservation rule for RVs: Go, unless a vehicle that has waited long must yield
to the RV's path; then the RV Stops to give it a gap.

Without signals the HVs of a minor road wait for a gap in the major road's stream, and
at rush hour none comes: the minor road starves, its queue spills back, and the network
lets fewer vehicles through than under signals. Signals cure that by cutting
the stream. Here the RVs do it only when needed: a vehicle (HV or RV) in a control zone is
*starved* when it has waited ``threshold`` s or more; then every RV about to take a
link that the starved vehicle's link must yield to (the net's right-of-way response
bits: its foes with priority) is told Stop, if it can still halt at comfortable
deceleration (one that cannot is told Go: a Stop it cannot obey would only be a forced
commit). The stopped RV leaves the gap the starved vehicle waits for; RVs that do not
cross its path go on. A held RV waits too, and once it has waited ``threshold`` s it is
released: the rule cannot hold an approach for ever. Every other RV is told Go
(``default="go"``), or left to drive like an HV by the right-of-way rules
(``default="rules"``: answered only to Stop, and Go once released).

Written against the public controller protocol (:mod:`narl_highway.controllers`):

    narl simulate grid-2x2 --controller examples/gap_reservation.py:GapReservation --duration 300
    python examples/gap_reservation.py [SCENARIO] [DURATION_S]
"""

import numpy as np

from narl_highway.semantics import GO, STOP


class GapReservation:
    name = "gap_reservation"
    #: the screening default (seed 100; docs/results.md, "Rule-based controllers against the signals")
    THRESHOLD = 20.0

    def __init__(self, threshold: float | None = None, default: str = "go", comfort_decel: float = 4.5):
        if default not in ("go", "rules"):
            raise ValueError(f"default must be 'go' or 'rules', got {default!r}")
        self.threshold = float(self.THRESHOLD if threshold is None else threshold)
        self.default, self.comfort_decel = default, float(comfort_decel)

    def __call__(self, engine):
        req = engine.decision_requests()
        veh = req["vehicle"]
        g, r = engine.graph, engine.routes
        # starved: vehicles (HVs and RVs) in a control zone that have waited threshold s or more
        zone = engine.zone_members()
        starved = zone[engine.zone_wait[zone] >= self.threshold]
        starved = starved[engine.xing[starved] < engine.xing_end[starved]]
        # the links a starved vehicle must yield to: an RV about to take one of them stops
        blocking = np.zeros(len(g.link_junction), bool)
        for link in np.unique(r.xing_link[engine.xing[starved]]):
            lo, hi = g.foe_ptr[link], g.foe_ptr[link + 1]
            blocking[g.foe_link[lo:hi][g.foe_yield[lo:hi]]] = True
        rv_link = r.xing_link[engine.xing[veh]]
        # an RV that is starved itself, or cannot halt at comfortable deceleration, is not held
        can_stop = req["distance"] >= req["speed"] ** 2 / (2 * self.comfort_decel) + 1.0
        stop = blocking[rv_link] & can_stop & (engine.zone_wait[veh] < self.threshold)
        if self.default == "go":
            return veh, np.where(stop, STOP, GO).astype(np.int8)
        # rules: Stop as above; Go only for a held RV that is no longer held
        release = ~stop & (req["command"] == STOP)
        pick = stop | release
        return veh[pick], np.where(stop[pick], STOP, GO).astype(np.int8)


class GapReservationRules(GapReservation):
    """The variant that leaves unheld RVs to the right-of-way rules (``default="rules"``)."""

    name = "gap_reservation_rules"

    def __init__(self, threshold: float | None = None):
        super().__init__(threshold, default="rules")


if __name__ == "__main__":
    from narl_highway.controllers import example_main

    example_main(GapReservation())

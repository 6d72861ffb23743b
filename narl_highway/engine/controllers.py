"""Non-learned RV controllers for ``rv`` mode.

A controller is a callable ``controller(engine) -> (vehicles, actions)`` answering the
engine's current decision requests, batched (no loop over vehicles).
"""
from __future__ import annotations

import numpy as np

from ..semantics import GO, STOP


class AlwaysGo:
    """Every RV in a control zone is told Go: it proceeds without yielding."""

    name = "always_go"

    def __call__(self, engine):
        req = engine.decision_requests()
        return req["vehicle"], np.full(len(req["vehicle"]), GO, np.int8)


class FirstComeFirstServed:
    """Go only when no vehicle on a foe link of the RV's movement is inside the junction."""

    name = "fcfs"

    def __call__(self, engine):
        req = engine.decision_requests()
        occupied = engine.link_occupancy() > 0
        g = engine.graph
        link = engine.routes.xing_link[engine.xing[req["vehicle"]]]
        from .idm import csr_expand

        owner, rows = csr_expand(g.foe_ptr, link)
        busy = np.zeros(len(link), bool)
        np.logical_or.at(busy, owner, occupied[g.foe_link[rows]])
        return req["vehicle"], np.where(busy, STOP, GO).astype(np.int8)


CONTROLLERS = {"always_go": AlwaysGo, "fcfs": FirstComeFirstServed}


def make_controller(name: str):
    try:
        return CONTROLLERS[name]()
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; known: {sorted(CONTROLLERS)}") from None

"""Non-learned RV controllers for ``rv`` mode.

A controller is a callable ``controller(engine) -> (vehicles, actions)`` answering the
engine's current decision requests, batched (no loop over vehicles).
"""
from __future__ import annotations

import numpy as np

from ..semantics import GO, STOP
from .idm import csr_expand


class AlwaysGo:
    """Every RV in a control zone is told Go: it proceeds without yielding."""

    name = "always_go"

    def __call__(self, engine):
        req = engine.decision_requests()
        return req["vehicle"], np.full(len(req["vehicle"]), GO, np.int8)


class FirstComeFirstServed:
    """Go only when no vehicle on a foe link is inside the junction or already granted Go.

    Among requests on foe links in the same step, the one nearest its stop line goes
    first (ties: lower vehicle id); the others are told Stop.
    """

    name = "fcfs"

    def __call__(self, engine):
        g = engine.graph
        req = engine.decision_requests()
        veh, dist = req["vehicle"], req["distance"]
        link = engine.routes.xing_link[engine.xing[veh]]
        busy_link = engine.link_occupancy() > 0
        # an RV granted Go that is first in its lane reserves its link until it enters
        act = engine.active
        lane_front = np.full(g.n_lanes, -np.inf)
        np.maximum.at(lane_front, engine.lane[act], engine.pos[act])
        granted = act[(engine.rv_cmd[act] == GO) & (engine.xing[act] < engine.xing_end[act])]
        granted = granted[engine.pos[granted] >= lane_front[engine.lane[granted]]]
        busy_link[engine.routes.xing_link[engine.xing[granted]]] = True
        owner, rows = csr_expand(g.foe_ptr, link)
        foe = g.foe_link[rows]
        busy = np.zeros(len(veh), bool)
        np.logical_or.at(busy, owner, busy_link[foe])
        # only the RV nearest the line in each lane is decided; RVs queued behind it go
        # with it when they take the same link, else wait (a grant behind a held vehicle
        # would reserve a link it cannot reach)
        lane = engine.lane[veh]
        key = dist + 1e-6 * veh
        head_key = np.full(g.n_lanes, np.inf)
        np.minimum.at(head_key, lane, key)
        head = key == head_key[lane]
        cand = head & ~busy
        best = np.full(g.n_links, np.inf)
        np.minimum.at(best, link[cand], key[cand])
        loses = cand[owner] & (best[foe] < key[owner])
        lose = np.zeros(len(veh), bool)
        np.logical_or.at(lose, owner, loses)
        head_go = np.zeros(g.n_lanes, bool)
        head_link = np.full(g.n_lanes, -1)
        head_go[lane[head]] = (cand & ~lose)[head]
        head_link[lane[head]] = link[head]
        go = head_go[lane] & (head_link[lane] == link)
        return veh, np.where(go, GO, STOP).astype(np.int8)


CONTROLLERS = {"always_go": AlwaysGo, "fcfs": FirstComeFirstServed}


def shield_actions(engine, vehicles: np.ndarray, actions: np.ndarray, guard) -> np.ndarray:
    """``actions`` (Stop/Go) for the awaiting ``vehicles`` with each Go kept only where the
    controller ``guard`` answers Go for that vehicle too; the others become Stop (a Stop
    is always safe). ``guard`` reads the engine only (FCFS: what it reserved is the
    engine's ``rv_cmd``), so a vetoed Go leaves no state behind."""
    vehicles = np.asarray(vehicles, np.int64)
    actions = np.asarray(actions, np.int8)
    if len(vehicles) == 0:
        return actions
    g_veh, g_act = guard(engine)
    allowed = np.zeros(int(max(vehicles.max(), g_veh.max() if len(g_veh) else 0)) + 1, bool)
    allowed[np.asarray(g_veh, np.int64)[np.asarray(g_act) == GO]] = True
    return np.where((actions == GO) & allowed[vehicles], GO, STOP).astype(np.int8)


def make_controller(name: str):
    try:
        return CONTROLLERS[name]()
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; known: {sorted(CONTROLLERS)}") from None

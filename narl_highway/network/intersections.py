"""Controlled intersections: their incoming directions, movements, and downstream links.

A *direction* is one incoming normal edge of a controlled junction; directions are
ordered counter-clockwise by the angle of the approach (from the junction centre to the
end of the incoming edge), starting from east. Movements are the connection ``dir`` codes
of the links leaving that edge.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .lanegraph import DIR_NAMES, LaneGraph
from .netxml import NetworkError

MAX_DOWNSTREAM_HOPS = 30  # junctions walked along a road looking for the next controlled one
MAX_DOWNSTREAM_DISTANCE = 5000.0  # m


@dataclass(eq=False)
class Intersections:
    ids: tuple[str, ...]  # junction ids of the controlled intersections [I]
    junction: np.ndarray  # int32 [I] junction index in the lane graph
    dir_ptr: np.ndarray  # int32 [I+1] CSR into dir_*
    dir_edge: np.ndarray  # int32 [D] incoming edge
    dir_angle: np.ndarray  # float64 [D] approach angle (rad, from east, counter-clockwise)
    dir_movements: np.ndarray  # int8 [D, len(DIR_NAMES)] 1 where the direction has that movement
    edge_dir: np.ndarray  # int32 [E] global direction index of an incoming edge, -1 otherwise
    junction_ctrl: np.ndarray  # int32 [J] controlled-intersection index of each junction, -1 otherwise
    out_ptr: np.ndarray  # int32 [I+1] CSR into out_*
    out_edge: np.ndarray  # int32 [O] outgoing edge
    out_downstream: np.ndarray  # int32 [O] next controlled intersection along the road, -1 if none
    out_distance: np.ndarray  # float64 [O] m from the junction to that one's stop line
    # bool [I]: the intersection keeps its traffic light in this variant (a partly signalized
    # scenario's ``kept_signals``): its signals run in every junction mode and RVs are not
    # asked there; all False for a plain unsignalized variant
    kept_signal: np.ndarray

    @property
    def n(self) -> int:
        return len(self.ids)

    @property
    def max_directions(self) -> int:
        return int(np.diff(self.dir_ptr).max()) if self.n else 0

    def directions(self, i: int) -> np.ndarray:
        return np.arange(self.dir_ptr[i], self.dir_ptr[i + 1])

    def movements(self, d: int) -> list[str]:
        return [DIR_NAMES[k] for k in np.flatnonzero(self.dir_movements[d])]


def build_intersections(graph: LaneGraph, controlled_ids: list[str] | tuple[str, ...],
                        kept_signals: list[str] | tuple[str, ...] = ()) -> Intersections:
    """The controlled intersections ``controlled_ids`` of ``graph``; ``kept_signals`` (a
    subset) keep their traffic lights when RVs run (each must have one in ``graph``)."""
    jidx = graph.junction_index()
    missing = [c for c in controlled_ids if c not in jidx]
    if missing:
        raise NetworkError(f"{graph.source}: controlled intersections not in the net: {missing}")
    stray = [c for c in kept_signals if c not in controlled_ids]
    if stray:
        raise NetworkError(f"{graph.source}: kept signals must be controlled intersections; not controlled: {stray}")
    kept = set(kept_signals)
    signalled = set(graph.link_junction[graph.link_tl >= 0].tolist())
    dark = [c for c in kept_signals if jidx[c] not in signalled]
    if dark:
        raise NetworkError(f"{graph.source}: kept signals without a traffic light in the net: {dark}")
    E = graph.n_edges
    junction_ctrl = np.full(len(graph.junction_ids), -1, np.int32)
    junction = np.array([jidx[c] for c in controlled_ids], np.int32)
    junction_ctrl[junction] = np.arange(len(junction), dtype=np.int32)
    normal = ~graph.edge_internal
    # which edges carry passenger traffic
    edge_pass = np.zeros(E, bool)
    np.logical_or.at(edge_pass, graph.lane_edge, graph.lane_passenger)
    dir_ptr, dir_edge, dir_angle, dir_mov = [0], [], [], []
    edge_dir = np.full(E, -1, np.int32)
    link_edge_from = np.where(graph.link_from_lane >= 0, graph.lane_edge[np.maximum(graph.link_from_lane, 0)], -1)
    for i, j in enumerate(junction):
        cx, cy = graph.junction_xy[j]
        inc = np.flatnonzero(normal & edge_pass & (graph.edge_to == j))
        links = np.arange(graph.junction_link_ptr[j], graph.junction_link_ptr[j + 1])
        angles = []
        for e in inc:
            pts = graph.lane_shape(graph.lanes_of_edge(e)[0])
            ex, ey = pts[-1]
            angles.append(float(np.arctan2(ey - cy, ex - cx)) % (2 * np.pi))
        for e, a in sorted(zip(inc.tolist(), angles), key=lambda t: t[1]):
            mov = np.zeros(len(DIR_NAMES), np.int8)
            for k in links[link_edge_from[links] == e]:
                mov[graph.link_dir[k]] = 1
            if not mov.any():
                continue  # an incoming edge with no link from a passenger lane
            edge_dir[e] = len(dir_edge)
            dir_edge.append(e)
            dir_angle.append(a)
            dir_mov.append(mov)
        dir_ptr.append(len(dir_edge))

    # downstream: from each outgoing edge, follow the road (straight on, or the only way)
    out_ptr, out_edge, out_down, out_dist = [0], [], [], []
    for i, j in enumerate(junction):
        for e in np.flatnonzero(normal & edge_pass & (graph.edge_from == j)).tolist():
            down, dist = _follow_road(graph, e, junction_ctrl, edge_pass)
            out_edge.append(e)
            out_down.append(down)
            out_dist.append(dist)
        out_ptr.append(len(out_edge))
    return Intersections(
        ids=tuple(controlled_ids), junction=junction, dir_ptr=np.array(dir_ptr, np.int32),
        dir_edge=np.array(dir_edge, np.int32), dir_angle=np.array(dir_angle),
        dir_movements=np.array(dir_mov, np.int8).reshape(-1, len(DIR_NAMES)), edge_dir=edge_dir,
        junction_ctrl=junction_ctrl, out_ptr=np.array(out_ptr, np.int32), out_edge=np.array(out_edge, np.int32),
        out_downstream=np.array(out_down, np.int32), out_distance=np.array(out_dist),
        kept_signal=np.array([c in kept for c in controlled_ids], bool),
    )


def _follow_road(graph: LaneGraph, edge: int, junction_ctrl: np.ndarray, edge_pass: np.ndarray) -> tuple[int, float]:
    dist = 0.0
    for _ in range(MAX_DOWNSTREAM_HOPS):
        dist += float(graph.lane_length[graph.lanes_of_edge(edge)[0]])
        j = int(graph.edge_to[edge])
        if j >= 0 and junction_ctrl[j] >= 0:
            return int(junction_ctrl[j]), dist
        if dist > MAX_DOWNSTREAM_DISTANCE or j < 0:
            break
        links = np.arange(graph.junction_link_ptr[j], graph.junction_link_ptr[j + 1])
        links = links[(graph.link_from_lane[links] >= 0)]
        links = links[graph.lane_edge[graph.link_from_lane[links]] == edge]
        nexts = graph.lane_edge[graph.link_to_lane[links]]
        nexts = np.unique(nexts[edge_pass[nexts]])
        straight = np.unique(graph.lane_edge[graph.link_to_lane[links[graph.link_dir[links] == 0]]])
        if len(straight) == 1:
            edge = int(straight[0])
        elif len(nexts) == 1:
            edge = int(nexts[0])
        else:
            break
        dist += float(graph.link_length[links[0]]) if len(links) else 0.0
    return -1, 0.0

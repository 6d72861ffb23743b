"""Routes compiled against a lane graph: edge indices and the controlled crossings on each.

Route coordinate = distance from the start of a route's first edge, counting each
edge's length and the junction link taken to the next edge. A vehicle's distance to its
next controlled stop line is ``crossing_line - route_coordinate``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .intersections import Intersections
from .lanegraph import LaneGraph


class RouteError(ValueError):
    """A route through an edge that does not exist, or two edges with no connection."""


@dataclass(eq=False)
class CompiledRoutes:
    edge_ptr: np.ndarray  # int32 [R+1] CSR into edges
    edges: np.ndarray  # int32 route edges (flat)
    edge_start: np.ndarray  # float64 route coordinate where each flat route edge starts
    edge_len: np.ndarray  # float64 length of each flat route edge
    xing_ptr: np.ndarray  # int32 [R+1] CSR into xing_*
    xing_ctrl: np.ndarray  # int32 controlled intersection crossed
    xing_step: np.ndarray  # int32 route index k of the incoming edge
    xing_dir: np.ndarray  # int32 global direction index (Intersections.dir_*)
    xing_line: np.ndarray  # float64 route coordinate of the stop line
    xing_movement: np.ndarray  # int8 movement (DIR_CODES) through the intersection
    xing_link: np.ndarray  # int32 a link of that movement (from the edge's first connecting lane)

    @property
    def n_routes(self) -> int:
        return len(self.edge_ptr) - 1


def compile_routes(graph: LaneGraph, inter: Intersections, routes, route_ids=None) -> CompiledRoutes:
    eidx = graph.edge_index()
    route_ids = route_ids or [str(i) for i in range(len(routes))]
    edge_ptr, flat, starts, lens = [0], [], [], []
    xptr, xctrl, xstep, xdir, xline, xmov, xlink = [0], [], [], [], [], [], []
    for rid, route in zip(route_ids, routes):
        idx = []
        for e in route:
            if e not in eidx or graph.edge_internal[eidx[e]]:
                raise RouteError(f"route {rid!r}: edge {e!r} does not exist in {graph.source}")
            idx.append(eidx[e])
        pos = 0.0
        for k, e in enumerate(idx):
            lanes = graph.lanes_of_edge(e)
            lanes = lanes[graph.lane_passenger[lanes]]
            if len(lanes) == 0:
                raise RouteError(f"route {rid!r}: edge {route[k]!r} has no lane for passenger cars")
            length = float(graph.lane_length[lanes].max())
            starts.append(pos)
            lens.append(length)
            pos += length
            if k + 1 < len(idx):
                c = graph.connection(lanes, np.full(len(lanes), idx[k + 1]))
                c = c[c >= 0]
                if len(c) == 0:
                    raise RouteError(f"route {rid!r}: no connection from edge {route[k]!r} to {route[k + 1]!r}")
                link = int(graph.conn_link[c[0]])
                j = int(graph.link_junction[link])
                ci = int(inter.junction_ctrl[j])
                if ci >= 0:
                    xctrl.append(ci)
                    xstep.append(k)
                    xdir.append(int(inter.edge_dir[e]))
                    xline.append(pos)
                    xmov.append(int(graph.link_dir[link]))
                    xlink.append(link)
                pos += float(graph.link_length[link])
        flat.extend(idx)
        edge_ptr.append(len(flat))
        xptr.append(len(xctrl))
    i32 = lambda v: np.array(v, np.int32)  # noqa: E731
    return CompiledRoutes(
        edge_ptr=i32(edge_ptr), edges=i32(flat), edge_start=np.array(starts), edge_len=np.array(lens),
        xing_ptr=i32(xptr), xing_ctrl=i32(xctrl), xing_step=i32(xstep), xing_dir=i32(xdir),
        xing_line=np.array(xline), xing_movement=np.array(xmov, np.int8), xing_link=i32(xlink),
    )

"""The compiled lane graph: a SUMO net as flat numpy arrays.

Everything the engine needs at run time is here as arrays (structure of arrays, CSR
tables for variable-length lists); ids are kept as string arrays only for loading routes
and reporting. Compiling Colorado takes about a second; the result is cached on disk,
keyed by the net file's sha256 and :data:`COMPILER_VERSION`, and reloads in milliseconds.

Link = one entry of a junction's ``<request>`` table = one connection through the
junction (its internal lanes in order). Global link ids index every per-link array.
"""
from __future__ import annotations

import dataclasses
import hashlib
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..fileio import atomic_write_bytes
from .netxml import NetworkError, RawNet, read_net

COMPILER_VERSION = 5

#: connection ``dir`` codes
DIR_CODES = {"s": 0, "l": 1, "r": 2, "t": 3, "L": 4, "R": 5}
DIR_NAMES = ("straight", "left", "right", "uturn", "partial_left", "partial_right")

#: signal codes (from the tlLogic state characters)
SIG_RED, SIG_YELLOW, SIG_GREEN_MINOR, SIG_GREEN_MAJOR, SIG_STOP, SIG_OFF = 0, 1, 2, 3, 4, 5
_SIGNAL_CHARS = {"r": SIG_RED, "u": SIG_RED, "y": SIG_YELLOW, "Y": SIG_YELLOW, "g": SIG_GREEN_MINOR,
                 "G": SIG_GREEN_MAJOR, "s": SIG_STOP, "o": SIG_OFF, "O": SIG_OFF}


@dataclass(eq=False)
class LaneGraph:
    source: str
    net_sha256: str
    # edges -----------------------------------------------------------------------------
    edge_ids: np.ndarray  # str [E]
    edge_internal: np.ndarray  # bool [E]
    edge_from: np.ndarray  # int32 [E] junction index, -1 for internal edges
    edge_to: np.ndarray  # int32 [E]
    edge_lane_ptr: np.ndarray  # int32 [E+1] CSR into edge_lanes
    edge_lanes: np.ndarray  # int32 lanes of each edge, by lane index (0 = rightmost)
    # lanes -----------------------------------------------------------------------------
    lane_ids: np.ndarray  # str [L]
    lane_edge: np.ndarray  # int32 [L]
    lane_length: np.ndarray  # float64 [L] m
    lane_speed: np.ndarray  # float64 [L] m/s speed limit
    lane_internal: np.ndarray  # bool [L]
    lane_passenger: np.ndarray  # bool [L] passenger cars allowed
    lane_shape_ptr: np.ndarray  # int32 [L+1] CSR into shape_xy
    shape_xy: np.ndarray  # float64 [P, 2] m
    lane_next: np.ndarray  # int32 [L] internal lanes: the lane that follows (internal or normal); -1 otherwise
    lane_link: np.ndarray  # int32 [L] internal lanes: their link; -1 otherwise
    lane_link_offset: np.ndarray  # float64 [L] distance from the link's start to this lane's start
    # connections from normal lanes, sorted by key = from_lane * E + to_edge (a key repeats where a lane forks)
    conn_key: np.ndarray  # int64 [C]
    conn_from_lane: np.ndarray  # int32 [C]
    conn_to_edge: np.ndarray  # int32 [C]
    conn_to_lane: np.ndarray  # int32 [C]
    conn_link: np.ndarray  # int32 [C]
    # links -----------------------------------------------------------------------------
    link_junction: np.ndarray  # int32 [K]
    link_local: np.ndarray  # int32 [K] request index inside its junction
    link_from_lane: np.ndarray  # int32 [K]
    link_to_lane: np.ndarray  # int32 [K]
    link_first_lane: np.ndarray  # int32 [K] first internal lane (the connection's via)
    link_length: np.ndarray  # float64 [K] m along all its internal lanes
    link_dir: np.ndarray  # int8 [K] DIR_CODES
    link_tl: np.ndarray  # int32 [K] traffic light program, -1 if none
    link_tl_index: np.ndarray  # int32 [K] index in that program's state string
    link_priority: np.ndarray  # int8 [K] SUMO's link state has priority (upper case: 'M', 'O', ...): 1; no ('m', '=', 's', ...): 0; not given: -1
    # foe pairs: for link i, rows foe_ptr[i]:foe_ptr[i+1] -----------------------------------
    foe_ptr: np.ndarray  # int32 [K+1]
    foe_link: np.ndarray  # int32 [F] the foe link j
    foe_yield: np.ndarray  # bool [F] True if i must yield to j (response bit)
    foe_cross_self: np.ndarray  # float64 [F] distance along i to where the paths of i and j cross
    foe_cross_other: np.ndarray  # float64 [F] distance along j to that point
    foe_reverse: np.ndarray  # int32 [F] row of the pair (j, i)
    # junctions -------------------------------------------------------------------------
    junction_ids: np.ndarray  # str [J]
    junction_type: np.ndarray  # str [J]
    junction_xy: np.ndarray  # float64 [J, 2]
    junction_link_ptr: np.ndarray  # int32 [J+1] links of junction j are ptr[j]:ptr[j+1]
    # traffic lights --------------------------------------------------------------------
    tl_ids: np.ndarray  # str [T]
    tl_offset: np.ndarray  # float64 [T] s
    tl_phase_ptr: np.ndarray  # int32 [T+1] CSR into phase_*
    phase_duration: np.ndarray  # float64 [Ph] s
    phase_signal: np.ndarray  # int8 [Ph, S] signal code per state index (S = longest state)

    # ------------------------------------------------------------------------------------
    @property
    def n_lanes(self) -> int:
        return int(self.lane_ids.shape[0])

    @property
    def n_edges(self) -> int:
        return int(self.edge_ids.shape[0])

    @property
    def n_links(self) -> int:
        return int(self.link_junction.shape[0])

    def edge_index(self) -> dict[str, int]:
        return {e: i for i, e in enumerate(self.edge_ids.tolist())}

    def junction_index(self) -> dict[str, int]:
        return {j: i for i, j in enumerate(self.junction_ids.tolist())}

    def lane_shape(self, lane: int) -> np.ndarray:
        return self.shape_xy[self.lane_shape_ptr[lane] : self.lane_shape_ptr[lane + 1]]

    def lanes_of_edge(self, edge: int) -> np.ndarray:
        return self.edge_lanes[self.edge_lane_ptr[edge] : self.edge_lane_ptr[edge + 1]]

    def connection(self, from_lane: np.ndarray, to_edge: np.ndarray) -> np.ndarray:
        """Vectorized lookup of a connection row for (lane, next edge); -1 where none. Where a
        lane forks into two lanes of that edge this is the first row (rightmost target
        lane); the engine picks among a fork's rows with ``kernels.route_connection``."""
        key = np.asarray(from_lane, dtype=np.int64) * self.n_edges + np.asarray(to_edge, dtype=np.int64)
        pos = np.searchsorted(self.conn_key, key)
        pos = np.minimum(pos, len(self.conn_key) - 1)
        ok = (self.conn_key[pos] == key) & (np.asarray(to_edge) >= 0)
        return np.where(ok, pos, -1)

    def edges_connected(self, from_edge: int, to_edge: int) -> bool:
        lanes = self.lanes_of_edge(from_edge)
        return bool(np.any(self.connection(lanes, np.full(len(lanes), to_edge)) >= 0))

    # persistence -----------------------------------------------------------------------
    def to_bytes(self) -> bytes:
        buf = io.BytesIO()
        arrays = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        arrays["source"] = np.array(self.source)
        arrays["net_sha256"] = np.array(self.net_sha256)
        arrays["compiler_version"] = np.array(COMPILER_VERSION)
        np.savez(buf, **arrays)
        return buf.getvalue()

    @classmethod
    def from_file(cls, path: Path) -> "LaneGraph":
        with np.load(path, allow_pickle=False) as data:
            if int(data["compiler_version"]) != COMPILER_VERSION:
                raise ValueError("stale cache")
            kw = {f.name: data[f.name] for f in dataclasses.fields(cls)}
        kw["source"] = str(kw["source"])
        kw["net_sha256"] = str(kw["net_sha256"])
        return cls(**kw)


# ----------------------------------------------------------------------------------------
def default_cache_dir() -> Path:
    return Path.home() / ".cache" / "narl_highway" / "lanegraph"


def load_lane_graph(path: str | Path, cache_dir: str | Path | None = None, use_cache: bool = True) -> LaneGraph:
    """Compile ``path`` into a :class:`LaneGraph`, through the on-disk cache.

    Only a successful compile is cached (written atomically), so a failed load leaves
    nothing behind.
    """
    path = Path(path)
    if not path.exists():
        raise NetworkError(f"network file not found: {path}")
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    cache_file = Path(cache_dir or default_cache_dir()) / f"{digest[:32]}-v{COMPILER_VERSION}.npz"
    if use_cache and cache_file.exists():
        try:
            return LaneGraph.from_file(cache_file)
        except Exception:  # a stale or damaged cache entry is rebuilt, never trusted
            pass
    graph = compile_lane_graph(read_net(path), digest)
    if use_cache:
        try:
            atomic_write_bytes(cache_file, graph.to_bytes())
        except OSError:
            pass  # a read-only home only costs the cache
    return graph


def compile_lane_graph(net: RawNet, digest: str = "") -> LaneGraph:
    src = str(net.path)
    # junctions (SUMO's "internal" junctions are waiting points inside a junction, not junctions)
    junctions = [j for j in net.junctions.values() if j.type != "internal"]
    j_index = {j.id: i for i, j in enumerate(junctions)}
    # edges and lanes
    edges = list(net.edges.values())
    e_index = {e.id: i for i, e in enumerate(edges)}
    lane_ids, lane_edge, lane_len, lane_speed, lane_int, lane_pass, shape_ptr, shape = [], [], [], [], [], [], [0], []
    edge_lane_ptr, edge_lanes = [0], []
    l_index: dict[str, int] = {}
    for ei, e in enumerate(edges):
        for ln in sorted(e.lanes, key=lambda x: x.index):
            li = len(lane_ids)
            l_index[ln.id] = li
            lane_ids.append(ln.id)
            lane_edge.append(ei)
            lane_len.append(max(ln.length, 0.1))
            lane_speed.append(ln.speed)
            lane_int.append(e.internal)
            lane_pass.append(ln.allows_passenger)
            pts = ln.shape if len(ln.shape) >= 2 else [(0.0, 0.0), (ln.length, 0.0)]
            shape.extend(pts)
            shape_ptr.append(len(shape))
            edge_lanes.append(li)
        edge_lane_ptr.append(len(edge_lanes))
    L, E = len(lane_ids), len(edges)
    for e in edges:
        for node in (e.from_node, e.to_node):
            if not e.internal and node not in j_index:
                raise NetworkError(f"{src}: edge {e.id!r} refers to missing junction {node!r}")

    # links: request index i of junction j <-> j.int_lanes[i]
    link_of_via: dict[str, int] = {}
    link_junction, link_local = [], []
    junction_link_ptr = [0]
    for ji, j in enumerate(junctions):
        if j.requests and len(j.requests) != len(j.int_lanes):
            raise NetworkError(f"{src}: junction {j.id!r} has {len(j.requests)} requests but {len(j.int_lanes)} internal lanes")
        for k, via in enumerate(j.int_lanes):
            link_of_via[via] = len(link_junction)
            link_junction.append(ji)
            link_local.append(k)
        junction_link_ptr.append(len(link_junction))
    K = len(link_junction)
    link_from_lane = np.full(K, -1, np.int32)
    link_to_lane = np.full(K, -1, np.int32)
    link_first = np.full(K, -1, np.int32)
    link_dir = np.zeros(K, np.int8)
    link_tl = np.full(K, -1, np.int32)
    link_tl_index = np.full(K, -1, np.int32)
    link_priority = np.full(K, -1, np.int8)
    lane_next = np.full(L, -1, np.int32)

    tl_list = list(net.tl_logics.values())
    tl_index = {t.id: i for i, t in enumerate(tl_list)}
    conns = []
    resolved = []
    for c in net.connections:
        fe, te = net.edges.get(c.from_edge), net.edges.get(c.to_edge)
        if fe is None or te is None:
            continue  # connections of pedestrian areas etc.
        from_lane = l_index.get(f"{c.from_edge}_{c.from_lane}")
        to_lane = l_index.get(f"{c.to_edge}_{c.to_lane}")
        if from_lane is None or to_lane is None or (c.via and c.via not in l_index):
            raise NetworkError(f"{src}: connection {c.from_edge}_{c.from_lane} -> {c.to_edge}_{c.to_lane} names a missing lane")
        if fe.internal:
            lane_next[from_lane] = l_index[c.via] if c.via else to_lane
        else:
            resolved.append((c, fe, from_lane, to_lane))
    for c, fe, from_lane, to_lane in resolved:
        if not c.via:
            raise NetworkError(
                f"{src}: connection {c.from_edge}_{c.from_lane} -> {c.to_edge} has no internal lane; "
                "rebuild the net with internal links (netconvert without --no-internal-links)"
            )
        # the request table lists one lane of the connection's internal chain (for
        # connections split by an internal junction, the last one): find it
        link, lane = None, l_index[c.via]
        for _ in range(16):
            if lane < 0 or not lane_int[lane]:
                break
            link = link_of_via.get(lane_ids[lane])
            if link is not None:
                break
            lane = int(lane_next[lane])
        if link is None:
            raise NetworkError(f"{src}: connection via {c.via!r} is not listed in any junction's intLanes")
        link_from_lane[link], link_to_lane[link], link_first[link] = from_lane, to_lane, l_index[c.via]
        link_dir[link] = DIR_CODES.get(c.dir, 0)
        if c.state:  # SUMO's MSLink::havePriority: an upper-case state
            link_priority[link] = 1 if "A" <= c.state[0] <= "Z" else 0
        if c.tl is not None and c.tl in tl_index and c.link_index is not None:
            link_tl[link], link_tl_index[link] = tl_index[c.tl], c.link_index
        if lane_pass[from_lane] and lane_pass[to_lane]:
            conns.append((from_lane * E + e_index[c.to_edge], from_lane, e_index[c.to_edge], to_lane, link))
    # sorted by (lane, to_edge): a lane's connections to one edge (a lane that forks into
    # two lanes of the next edge) are adjacent, rightmost target lane first
    conns.sort()
    conn = np.array(conns, dtype=np.int64).reshape(-1, 5)

    # walk each link's internal lanes: lane -> link, offset; total length
    lane_len_a = np.array(lane_len)
    lane_link = np.full(L, -1, np.int32)
    lane_link_offset = np.zeros(L)
    link_length = np.zeros(K)
    link_paths: list[np.ndarray] = [np.zeros((0, 2))] * K
    for k in range(K):
        lane, off, pts = int(link_first[k]), 0.0, []
        if lane < 0:
            continue  # a request without a connection from a passenger lane (e.g. a crossing)
        guard = 0
        while lane >= 0 and lane_int[lane] and guard < 16:
            lane_link[lane], lane_link_offset[lane] = k, off
            off += lane_len_a[lane]
            pts.append(np.array(shape[shape_ptr[lane] : shape_ptr[lane + 1]]))
            lane = int(lane_next[lane])
            guard += 1
        link_length[k] = off
        link_paths[k] = np.concatenate(pts) if pts else np.zeros((0, 2))

    # foe pairs with crossing points
    foe_rows = []  # (i, j, yield, cross_i, cross_j)
    for ji, j in enumerate(junctions):
        n = len(j.requests)
        base = junction_link_ptr[ji]
        for i, (resp, foes) in enumerate(j.requests):
            if len(foes) != n or len(resp) != n:
                raise NetworkError(f"{src}: junction {j.id!r} request {i} has bitstrings of the wrong length")
            for b in range(n):
                if foes[n - 1 - b] == "1" and b != i:
                    ci, cj = _crossing(link_paths[base + i], link_paths[base + b], link_length[base + i], link_length[base + b])
                    foe_rows.append((base + i, base + b, resp[n - 1 - b] == "1", ci, cj))
    foe_rows.sort(key=lambda r: (r[0], r[1]))
    foe_link = np.array([r[1] for r in foe_rows], np.int32)
    foe_src = np.array([r[0] for r in foe_rows], np.int32)
    foe_ptr = np.zeros(K + 1, np.int32)
    np.add.at(foe_ptr, foe_src + 1, 1)
    foe_ptr = np.cumsum(foe_ptr).astype(np.int32)
    pair_row = {(r[0], r[1]): n for n, r in enumerate(foe_rows)}
    foe_reverse = np.array([pair_row.get((r[1], r[0]), -1) for r in foe_rows], np.int32)

    # traffic lights
    tl_phase_ptr, durations, states = [0], [], []
    for t in tl_list:
        for p in t.phases:
            durations.append(p.duration)
            states.append(p.state)
        tl_phase_ptr.append(len(durations))
    width = max((len(s) for s in states), default=1)
    phase_signal = np.full((len(states), width), SIG_RED, np.int8)
    for r, s in enumerate(states):
        for c, ch in enumerate(s):
            if ch not in _SIGNAL_CHARS:
                raise NetworkError(f"{src}: unknown signal state {ch!r} in a tlLogic")
            phase_signal[r, c] = _SIGNAL_CHARS[ch]

    return LaneGraph(
        source=src, net_sha256=digest,
        edge_ids=np.array([e.id for e in edges]), edge_internal=np.array([e.internal for e in edges], bool),
        edge_from=np.array([j_index.get(e.from_node, -1) if not e.internal else -1 for e in edges], np.int32),
        edge_to=np.array([j_index.get(e.to_node, -1) if not e.internal else -1 for e in edges], np.int32),
        edge_lane_ptr=np.array(edge_lane_ptr, np.int32), edge_lanes=np.array(edge_lanes, np.int32),
        lane_ids=np.array(lane_ids), lane_edge=np.array(lane_edge, np.int32), lane_length=lane_len_a,
        lane_speed=np.array(lane_speed), lane_internal=np.array(lane_int, bool), lane_passenger=np.array(lane_pass, bool),
        lane_shape_ptr=np.array(shape_ptr, np.int32), shape_xy=np.array(shape, dtype=np.float64).reshape(-1, 2),
        lane_next=lane_next, lane_link=lane_link, lane_link_offset=lane_link_offset,
        conn_key=conn[:, 0].copy(), conn_from_lane=conn[:, 1].astype(np.int32), conn_to_edge=conn[:, 2].astype(np.int32),
        conn_to_lane=conn[:, 3].astype(np.int32), conn_link=conn[:, 4].astype(np.int32),
        link_junction=np.array(link_junction, np.int32), link_local=np.array(link_local, np.int32),
        link_from_lane=link_from_lane, link_to_lane=link_to_lane, link_first_lane=link_first, link_length=link_length,
        link_dir=link_dir, link_tl=link_tl, link_tl_index=link_tl_index, link_priority=link_priority,
        foe_ptr=foe_ptr, foe_link=foe_link, foe_yield=np.array([r[2] for r in foe_rows], bool),
        foe_cross_self=np.array([r[3] for r in foe_rows]), foe_cross_other=np.array([r[4] for r in foe_rows]),
        foe_reverse=foe_reverse,
        junction_ids=np.array([j.id for j in junctions]), junction_type=np.array([j.type for j in junctions]),
        junction_xy=np.array([(j.x, j.y) for j in junctions], dtype=np.float64).reshape(-1, 2),
        junction_link_ptr=np.array(junction_link_ptr, np.int32),
        tl_ids=np.array([t.id for t in tl_list] or [""])[: len(tl_list)],
        tl_offset=np.array([t.offset for t in tl_list], dtype=np.float64),
        tl_phase_ptr=np.array(tl_phase_ptr, np.int32), phase_duration=np.array(durations, dtype=np.float64),
        phase_signal=phase_signal,
    )


def _arclength(p: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))]) if len(p) else np.zeros(0)


def _densify(p: np.ndarray, step: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    s = _arclength(p)
    if len(p) < 2 or s[-1] <= 0:
        return (p[:1] if len(p) else np.zeros((1, 2))), np.zeros(1)
    t = np.linspace(0.0, s[-1], max(2, int(math.ceil(s[-1] / step)) + 1))
    return np.column_stack([np.interp(t, s, p[:, 0]), np.interp(t, s, p[:, 1])]), t


def _crossing(pa: np.ndarray, pb: np.ndarray, len_a: float, len_b: float) -> tuple[float, float]:
    """Distances along path a and path b to the point where they cross (closest approach).

    Merging paths meet at their ends; crossing paths at their intersection. Distances are
    rescaled from shape length to the lanes' nominal length.
    """
    if len(pa) < 2 or len(pb) < 2:
        return len_a, len_b
    qa, ta = _densify(pa)
    qb, tb = _densify(pb)
    d = np.hypot(qa[:, None, 0] - qb[None, :, 0], qa[:, None, 1] - qb[None, :, 1])
    ia, ib = np.unravel_index(int(np.argmin(d)), d.shape)
    sa = ta[ia] / ta[-1] * len_a if ta[-1] > 0 else len_a
    sb = tb[ib] / tb[-1] * len_b if tb[-1] > 0 else len_b
    return float(sa), float(sb)

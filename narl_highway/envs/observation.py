"""Observations: per-direction summaries of controlled intersections, batched per RV.

**Direction summary** (one row of 3 numbers per incoming direction ``d`` of a controlled
intersection, computed once per decision step from the engine's arrays; every number is
normalized to [0, 1]):

- ``q_d`` queue length: vehicles waiting (speed < ``waiting_speed``, 0.1 m/s) in ``d``'s
  control zone, divided by the zone capacity of ``d`` (the most vehicles the zone can
  hold at standstill spacing, HV length + min gap = 7.5 m: the sum over the zone's lane
  segments of ``length / 7.5 + 1``, including upstream lanes where the incoming edge is
  shorter than the zone; 5 for one 30 m lane), or by
  ``observation.queue_scale`` vehicles when that is set; clipped to 1;
- ``w_d`` average waiting: mean over the vehicles in ``d``'s control zone of the seconds
  each has waited in that zone so far (the engine's ``zone_wait``; moving vehicles count
  with what they waited), divided by ``observation.wait_scale`` (s), clipped to 1;
  0 when the zone is empty;
- ``o_d`` junction occupancy: the fraction of ``d``'s junction links (one per lane and
  movement) with a vehicle inside the junction now.

A vehicle is in ``d``'s control zone when its next controlled crossing is through ``d``
and it is on a normal lane at most ``control_zone_length`` m (along its route) before
that crossing's stop line: the same definition the metrics use.

**RV observation** (one row per RV, fixed size per scenario): with ``D`` = the largest
number of directions of any controlled intersection of the scenario,

- ``LocalRL``: the ``D`` direction summaries of the RV's intersection, rotated so the
  RV's own direction comes first and the others follow in counter-clockwise order,
  zero-padded to ``D`` rows: ``3 * D`` numbers ``[q_own, w_own, o_own, q_next_ccw, ...]``;
- ``NARL``: the LocalRL block followed by the same block for the downstream controlled
  intersection on the RV's route (the crossing after its current one), rotated so the
  direction through which the RV will arrive there comes first; zeros when the route
  crosses no further controlled intersection: ``6 * D`` numbers.

Also per intersection: the RV share of the vehicles in its control zones now (``p``),
used by R_neighbor.

One class per observation type (as in highway-env): :class:`NarlObservation` and
:class:`LocalObservation`, each with ``space(max_rvs)`` and ``observe(engine, snapshot,
vehicles)``, on the direction summaries of :class:`ObservationBuilder`;
:func:`observation_factory` makes one from its name (``config["observation"]["type"]``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from gymnasium import spaces

N_FEATURES = 3  # q, w, o
FEATURE_NAMES = ("queue", "waiting", "occupancy")


@dataclass
class Snapshot:
    """Per-direction and per-intersection state at one instant (see the module doc)."""

    features: np.ndarray  # float32 [D_total, 3] normalized q, w, o
    queue: np.ndarray  # int [D_total] waiting vehicles
    count: np.ndarray  # int [D_total] vehicles in the zone
    mean_wait: np.ndarray  # float [D_total] s
    rv_share: np.ndarray  # float [I] RV share in the intersection's zones, NaN when empty
    zone_vehicles: int
    time: float


def zone_capacity(graph, inter, zone_length: float, spacing: float, max_depth: int = 6) -> np.ndarray:
    """Upper bound on the vehicles (front bumpers) inside each direction's control zone.

    Sum over the lane segments of the zone of ``length / spacing + 1``; walks upstream
    from the direction's incoming edge when it is shorter than the zone, through the
    connections of uncontrolled junctions (every lane of an upstream edge counts).
    """
    E = graph.n_edges
    lanes_per_edge = np.diff(graph.edge_lane_ptr)
    edge_len = np.zeros(E)
    for e in range(E):  # setup only
        ln = graph.lanes_of_edge(e)
        edge_len[e] = float(graph.lane_length[ln].max()) if len(ln) else 0.0
    # upstream edges: from connection tables
    from_edge = graph.lane_edge[graph.conn_from_lane]
    ups: dict[int, list[tuple[int, float]]] = {}
    for fe, te, link in zip(from_edge.tolist(), graph.conn_to_edge.tolist(), graph.conn_link.tolist()):
        lst = ups.setdefault(te, [])
        if all(u != fe for u, _ in lst):
            lst.append((fe, float(graph.link_length[link])))
    controlled_junction = np.zeros(len(graph.junction_ids), bool)
    controlled_junction[inter.junction] = True

    def fronts(e: int, rem: float, depth: int) -> float:
        # a lane segment of length m holds at most m / spacing + 1 front bumpers
        take = min(edge_len[e], rem)
        n = lanes_per_edge[e] * (take / spacing + 1.0)
        j = graph.edge_from[e]
        if rem > edge_len[e] and depth < max_depth and j >= 0 and not controlled_junction[j]:
            for u, link_len in ups.get(e, []):
                left = rem - edge_len[e] - link_len
                if left > 0:
                    n += fronts(u, left, depth + 1)
        return n

    return np.array([fronts(int(e), zone_length, 0) for e in inter.dir_edge.tolist()], dtype=np.float64)


class Crossing(NamedTuple):
    """One controlled crossing of each of ``n`` vehicles (``valid`` False: none)."""

    valid: np.ndarray  # bool [n]
    intersection: np.ndarray  # int64 [n], -1 where not valid
    direction: np.ndarray  # int64 [n] global direction index, -1 where not valid


class ObservationBuilder:
    """The direction summaries of one compiled scenario variant, which every observation
    type is built from: zone capacities, :meth:`snapshot` and rotated :meth:`block` rows.
    A type (a subclass) names its blocks and implements :meth:`observe`."""

    name = ""  # the type's name in config["observation"]["type"]
    blocks: tuple[str, ...] = ()  # the blocks of a row, in order (see describe())
    neighbor_weight = 0.0  # weight of R_neighbor when config reward.alpha is None

    def __init__(self, graph, inter, routes, zone_length: float = 30.0, waiting_speed: float = 0.1,
                 wait_scale: float = 60.0, queue_scale: float | None = None, hv_spacing: float = 7.5,
                 rv_spacing: float = 7.5):
        self.graph, self.inter, self.routes = graph, inter, routes
        self.zone_length = float(zone_length)
        self.waiting_speed = float(waiting_speed)
        self.wait_scale = float(wait_scale)
        self.n_dirs_total = len(inter.dir_edge)
        self.max_dirs = max(1, inter.max_directions)
        self.block_dim = self.max_dirs * N_FEATURES
        self.obs_dim = self.block_dim * len(self.blocks)
        self.capacity = zone_capacity(graph, inter, zone_length, hv_spacing)
        self.queue_norm = np.full(self.n_dirs_total, float(queue_scale)) if queue_scale else np.maximum(self.capacity, 1.0)
        self.rv_capacity = zone_capacity(graph, inter, zone_length, rv_spacing)
        # direction of each junction link (links leaving a direction's incoming edge)
        g = graph
        fl = g.link_from_lane
        link_dir = np.full(g.n_links, -1, np.int32)
        ok = fl >= 0
        link_dir[ok] = inter.edge_dir[g.lane_edge[fl[ok]]]
        # only links of the controlled junction itself (the edge's to-junction)
        ctrl_j = np.full(len(g.junction_ids), -1, np.int32)
        ctrl_j[inter.junction] = np.arange(inter.n, dtype=np.int32)
        dir_inter = np.repeat(np.arange(inter.n, dtype=np.int32), np.diff(inter.dir_ptr))
        valid = link_dir >= 0
        valid[valid] &= ctrl_j[g.link_junction[valid]] == dir_inter[link_dir[valid]]
        link_dir[~valid] = -1
        self.link_dir = link_dir
        self.dir_links = np.maximum(np.bincount(link_dir[link_dir >= 0], minlength=self.n_dirs_total), 1)
        self.dir_inter = dir_inter

    @property
    def max_rvs_bound(self) -> int:
        """An upper bound on RVs that can await a decision at once (standstill packing of every zone)."""
        return max(1, int(np.ceil(self.rv_capacity.sum())))

    def space(self, max_rvs: int) -> spaces.Box:
        """The env's observation space: ``max_rvs`` rows of ``obs_dim`` numbers in [0, 1]."""
        return spaces.Box(0.0, 1.0, shape=(max_rvs, self.obs_dim), dtype=np.float32)

    def observe(self, engine, snap: "Snapshot", vehicles: np.ndarray) -> dict[str, np.ndarray]:
        """Observation rows of ``vehicles`` w.r.t. their next controlled crossing, plus reward inputs.

        Vehicles with no controlled crossing left (or no longer in the network) get zero
        rows. Returns ``obs`` [n, obs_dim] float32, ``intersection``, ``direction``,
        ``passage`` (crossing index along the route), ``w_own`` (normalized waiting of the
        own direction), ``w_other_max`` (the largest normalized waiting of the other
        directions of that intersection, 0 if none), ``down_intersection`` (-1 if none)
        and ``p_down`` (RV share there, NaN if none or empty).
        """
        raise NotImplementedError(f"{type(self).__name__} is no observation type; use observation_factory()")

    def rows(self, engine, snap: "Snapshot", vehicles: np.ndarray) -> dict[str, np.ndarray]:
        """:meth:`observe` (its earlier name)."""
        return self.observe(engine, snap, vehicles)

    # ------------------------------------------------------------------------------------
    def zone_members(self, engine) -> tuple[np.ndarray, np.ndarray]:
        """Active vehicles inside a control zone and their global direction index."""
        zv = engine.zone_members()
        return zv, self.routes.xing_dir[engine.xing[zv]].astype(np.int32)

    def snapshot(self, engine) -> Snapshot:
        D, I = self.n_dirs_total, self.inter.n
        zv, dirs = self.zone_members(engine)
        waiting = engine.speed[zv] < self.waiting_speed
        count = np.bincount(dirs, minlength=D)
        queue = np.bincount(dirs[waiting], minlength=D)
        wsum = np.bincount(dirs, weights=engine.zone_wait[zv], minlength=D)
        mean_wait = np.where(count > 0, wsum / np.maximum(count, 1), 0.0)
        occupied = engine.link_occupancy() > 0
        ol = self.link_dir[occupied]
        occ = np.bincount(ol[ol >= 0], minlength=D) / self.dir_links
        feats = np.empty((D, 3), np.float32)
        feats[:, 0] = np.clip(queue / self.queue_norm, 0.0, 1.0)
        feats[:, 1] = np.clip(mean_wait / self.wait_scale, 0.0, 1.0)
        feats[:, 2] = np.clip(occ, 0.0, 1.0)
        inter_of = self.dir_inter[dirs]
        tot = np.bincount(inter_of, minlength=I)
        rvs = np.bincount(inter_of, weights=engine.is_rv[zv], minlength=I)
        with np.errstate(invalid="ignore", divide="ignore"):
            share = np.where(tot > 0, rvs / np.maximum(tot, 1), np.nan)
        return Snapshot(feats, queue, count, mean_wait, share, int(len(zv)), float(engine.time))

    def block(self, snap: Snapshot, inter_idx: np.ndarray, own_dir: np.ndarray) -> np.ndarray:
        """[n, 3*D] direction summaries of ``inter_idx``, rotated so ``own_dir`` (global) comes first."""
        n = len(inter_idx)
        out = np.zeros((n, self.max_dirs, N_FEATURES), np.float32)
        if n == 0:
            return out.reshape(0, self.block_dim)
        ptr = self.inter.dir_ptr
        start = ptr[inter_idx]
        nd = ptr[inter_idx + 1] - start
        local = own_dir - start
        k = np.arange(self.max_dirs)
        valid = k[None, :] < nd[:, None]
        src = start[:, None] + (local[:, None] + k[None, :]) % np.maximum(nd[:, None], 1)
        src = np.where(valid, src, 0)
        out[:] = snap.features[src]
        out[~valid] = 0.0
        return out.reshape(n, self.block_dim)

    def crossing_block(self, snap: Snapshot, crossing: Crossing) -> np.ndarray:
        """[n, 3*D] :meth:`block` of each vehicle's ``crossing``; zeros where it has none."""
        out = np.zeros((len(crossing.valid), self.block_dim), np.float32)
        i = np.flatnonzero(crossing.valid)
        if len(i):
            out[i] = self.block(snap, crossing.intersection[i], crossing.direction[i])
        return out

    def crossings(self, engine, vehicles: np.ndarray) -> tuple[Crossing, Crossing]:
        """The next controlled crossing of each vehicle, and the one after it (downstream)."""
        v = np.asarray(vehicles, np.int64)
        r = self.routes
        x = engine.xing[v]
        has = (engine.state[v] == 1) & (x < engine.xing_end[v])
        xi = np.where(has, x, 0)
        inter_idx = np.where(has, r.xing_ctrl[xi] if len(r.xing_ctrl) else -1, -1).astype(np.int64)
        own = np.where(has, r.xing_dir[xi] if len(r.xing_dir) else -1, -1).astype(np.int64)
        x2 = x + 1
        has2 = has & (x2 < engine.xing_end[v])
        x2i = np.where(has2, x2, 0)
        down = np.where(has2, r.xing_ctrl[x2i] if len(r.xing_ctrl) else -1, -1).astype(np.int64)
        down_dir = np.where(has2, r.xing_dir[x2i] if len(r.xing_dir) else -1, -1).astype(np.int64)
        return Crossing(has, inter_idx, own), Crossing(has2, down, down_dir)

    def _rows(self, engine, snap: Snapshot, vehicles: np.ndarray, here: Crossing, down: Crossing,
              obs: np.ndarray) -> dict[str, np.ndarray]:
        """:meth:`observe`'s result around the rows ``obs`` (local block first)."""
        v = np.asarray(vehicles, np.int64)
        n = len(v)
        own = here.direction
        w_own = np.where(here.valid, snap.features[np.maximum(own, 0), 1] if self.n_dirs_total else 0.0, 0.0)
        p_down = np.where(down.valid, snap.rv_share[np.maximum(down.intersection, 0)] if self.inter.n else np.nan, np.nan)
        # the local block holds every direction of the intersection, own first; padding is 0
        w_other = obs[:, N_FEATURES + 1: self.block_dim: N_FEATURES]
        w_other_max = w_other.max(axis=1) if w_other.shape[1] else np.zeros(n, np.float32)
        passage = engine.xing[v] - self.routes.xing_ptr[engine.route[v]]
        return {"obs": obs, "intersection": here.intersection.astype(np.int32), "direction": own.astype(np.int32),
                "passage": passage.astype(np.int32), "w_own": w_own.astype(np.float64),
                "w_other_max": w_other_max.astype(np.float64),
                "down_intersection": down.intersection.astype(np.int32), "p_down": p_down.astype(np.float64)}

    def describe(self) -> list[str]:
        """Names of the observation entries, in order (for docs and debugging)."""
        names = []
        for b in self.blocks:
            for k in range(self.max_dirs):
                d = "own" if k == 0 else f"ccw{k}"
                names += [f"{b}.{d}.{f}" for f in FEATURE_NAMES]
        return names


class LocalObservation(ObservationBuilder):
    """``LocalRL``: the direction summaries of the RV's own intersection (Wang et al.)."""

    name = "LocalRL"
    blocks = ("local",)
    neighbor_weight = 0.0  # the single-intersection baseline has no neighbor term

    def observe(self, engine, snap: Snapshot, vehicles: np.ndarray) -> dict[str, np.ndarray]:
        here, down = self.crossings(engine, vehicles)
        return self._rows(engine, snap, vehicles, here, down, self.crossing_block(snap, here))


class NarlObservation(ObservationBuilder):
    """``NARL``: the local block, then the same block of the downstream controlled intersection."""

    name = "NARL"
    blocks = ("local", "downstream")
    neighbor_weight = 1.0

    def observe(self, engine, snap: Snapshot, vehicles: np.ndarray) -> dict[str, np.ndarray]:
        here, down = self.crossings(engine, vehicles)
        obs = np.hstack([self.crossing_block(snap, here), self.crossing_block(snap, down)])
        return self._rows(engine, snap, vehicles, here, down, obs)


#: observation type name -> class
OBSERVATIONS: dict[str, type[ObservationBuilder]] = {c.name: c for c in (NarlObservation, LocalObservation)}


def observation_factory(obs_type: str, graph, inter, routes, **kwargs) -> ObservationBuilder:
    """The observation type named ``obs_type`` (a key of :data:`OBSERVATIONS`) on a compiled
    scenario variant; ``kwargs`` as :class:`ObservationBuilder`."""
    if obs_type not in OBSERVATIONS:
        raise ValueError(f"unknown observation type {obs_type!r}; known: {', '.join(OBSERVATIONS)}")
    return OBSERVATIONS[obs_type](graph, inter, routes, **kwargs)

"""What a frame shows, read off the engine, and vehicle poses between two engine steps.

A :class:`Snapshot` copies what a frame shows of the engine after a step (vehicles,
signals, the figures of the HUD); nothing is written to the engine, so rendering cannot
change a run. :class:`Interpolator` turns two consecutive snapshots into vehicle poses at
any fraction ``f`` in [0, 1) of the step between them (:meth:`Interpolator.step`, then
:meth:`StepTracks.frame`):

- The engine moves a vehicle at one speed over a step (``pos1 = pos0 + v1 * dt``, the
  rest carried into the next lanes), so its front advances *linearly in distance along
  its path*: interpolating that distance is the engine's own kinematics, not an estimate.
- A vehicle that moved to a neighbouring lane of its edge (the engine's lane change, at
  the same position) is drawn on its new lane, shifted back to where it was on the old
  one, the shift fading as for an entry onto another lane (below).
- Any other vehicle that changed lane in the step went along
  one junction link: its lane, the link's internal lanes, a lane of the next edge. That
  chain is found by a short search over lane successors (cached) and the front is
  interpolated along it, so a turning vehicle follows the curve of the junction instead
  of cutting the corner. Were no chain of at most :data:`MAX_HOPS` lanes to join the two
  lanes (not seen on the built-in nets), the vehicle snaps to its new place at half the
  step.
- A vehicle is drawn centred half its length behind its front *along the lanes it came
  by* (the last :data:`HISTORY` lanes are remembered: internal lanes can be shorter than
  half a car), so one crossing a lane boundary is drawn across it rather than held at
  the new lane's start.
- Entering an edge, the engine puts a vehicle on the lane it picks, which need not be the
  one its junction lane leads to (up to three lanes aside on Colorado): drawn there at
  once, it would jump sideways by up to 10 m. It is drawn instead as changing lanes: from
  where its junction lane ends, the sideways shift fading linearly over
  :data:`BLEND_PER_M` m driven per m of shift (at least :data:`BLEND_MIN` m), across
  later lanes too when the edge is short.
- A vehicle inserted in the step drives in from its insertion point (front one length
  into its first lane); one that arrived keeps its speed to the end of its last lane and
  is gone at the next step.
- Speed ("stopped") and RV command are those the engine moved a vehicle with (the step's
  end; the start for one that arrived); signals and the HUD figures are the step's start:
  they change once per simulated step.

The lanes behind each vehicle and the shifts still fading are the interpolator's own drawing state;
the engine is only read.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAX_HOPS = 8  # lanes on a link's chain (internal lanes can be 0.1 m long, several per link)
BLEND_PER_M = 8.0  # m driven per m of sideways shift, drawing a vehicle that entered another lane than its junction's
BLEND_MIN = 10.0  # m
HISTORY = 3  # lanes remembered behind each vehicle


@dataclass(frozen=True)
class Snapshot:
    time: float
    step_index: int
    junction_mode: str
    waiting_speed: float
    ids: np.ndarray  # int64 [n] active vehicles (slots), ascending
    lane: np.ndarray
    pos: np.ndarray  # m, front bumper along the lane
    speed: np.ndarray
    length: np.ndarray
    is_rv: np.ndarray
    rv_cmd: np.ndarray
    signals: np.ndarray | None  # signal code of every link (signal mode), else None
    mean_waiting: float  # s per passage so far (nan before the first)
    passages: int
    queue_waiting: float  # s, mean accumulated waiting of the vehicles queued now (nan: none)

    @classmethod
    def of(cls, engine) -> "Snapshot":
        act = np.asarray(engine.active, np.int64)
        w = engine.metrics.passages()["waiting"]
        s = engine.step_index - 1
        qw = engine.metrics.queue_wait_mean
        mode = engine.config.junction_mode
        return cls(
            time=float(engine.time), step_index=int(engine.step_index), junction_mode=mode,
            waiting_speed=float(engine.config.waiting_speed), ids=act, lane=engine.lane[act].astype(np.int64),
            pos=engine.pos[act].copy(), speed=engine.speed[act].copy(), length=engine.length[act].copy(),
            is_rv=engine.is_rv[act].copy(),
            rv_cmd=engine.rv_cmd[act].copy() if mode == "rv" else np.full(len(act), -1, np.int8),
            signals=engine.signal_states() if mode == "signal" else None,
            mean_waiting=float(w.mean()) if len(w) else float("nan"), passages=int(len(w)),
            queue_waiting=float(qw[s]) if 0 <= s < len(qw) else float("nan"))


@dataclass(frozen=True)
class Frame:
    """Everything drawn in one frame: vehicle poses (world coordinates) and the HUD."""

    time: float
    ids: np.ndarray  # vehicle slots
    xy: np.ndarray  # (n, 2) vehicle centres, m
    lane: np.ndarray  # the lane of each centre
    heading: np.ndarray  # rad, counter-clockwise from east
    length: np.ndarray
    is_rv: np.ndarray
    stopped: np.ndarray
    cmd: np.ndarray  # -1 none, 0 Stop, 1 Go
    hud: Snapshot  # counts, signals and waiting figures


class StepTracks:
    """The vehicles of one step, each on a padded row of lanes (its track), front distance d0 -> d1 along it.

    Sideways shifts: ``carry`` (n, 2) m at the centre's start ``c_ref``, fading to zero over
    ``carry_left`` m, plus one per lane boundary the centre crosses in the step
    (``ev_shift`` (n, width, 2) at ``starts``, fading over ``ev_blend`` m).
    """

    def __init__(self, geo, before: Snapshot, after: Snapshot, ids, lanes, starts, total, d0, d1, length, is_rv,
                 stopped, cmd, carry, carry_left, ev_shift, ev_blend):
        self.geo, self.before, self.after, self.ids = geo, before, after, ids
        self.lanes, self.starts, self.total = lanes, starts, total
        self.d0, self.d1 = d0, d1
        self.length, self.is_rv, self.stopped, self.cmd = length, is_rv, stopped, cmd
        self.c_ref = self.centre(0.0)
        self.carry, self.carry_left = carry, carry_left
        # only boundaries ahead of the start count: those behind are in the carried shift
        self.ev_shift = np.where((starts > self.c_ref[:, None])[:, :, None], ev_shift, 0.0)
        self.ev_blend = ev_blend
        self.snap_rows = np.zeros(0, np.int64)  # rows drawn at their before pose until f = 0.5
        self.snap_pose = (np.zeros((0, 2)), np.zeros(0))

    def front(self, f: float) -> np.ndarray:
        """Front distance along each track at fraction ``f`` of the step."""
        return self.d0 + float(f) * (self.d1 - self.d0)

    def centre(self, f: float) -> np.ndarray:
        return np.clip(self.front(f) - 0.5 * self.length, 0.0, self.total)

    def shift(self, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(sideways shift (n, 2), m left to fade) at centre distances ``c``."""
        go = c - self.c_ref
        w0 = np.clip(1.0 - go / np.maximum(self.carry_left, 1e-9), 0.0, 1.0)
        left = np.where(w0 > 0, self.carry_left - go, 0.0)
        out = self.carry * w0[:, None]
        past = c[:, None] - self.starts  # m beyond each boundary (negative: not reached)
        w = np.where(past >= 0, np.clip(1.0 - past / self.ev_blend, 0.0, 1.0), 0.0)
        w = np.where(np.hypot(self.ev_shift[..., 0], self.ev_shift[..., 1]) > 0, w, 0.0)
        out = out + (self.ev_shift * w[:, :, None]).sum(axis=1)
        left = np.maximum(left, np.where(w > 0, self.ev_blend - past, 0.0).max(axis=1, initial=0.0))
        return out, left

    def frame(self, f: float) -> Frame:
        if not 0.0 <= f < 1.0:
            raise ValueError(f"fraction of the step must be in [0, 1), got {f!r}")
        c = self.centre(f)
        n = len(c)
        col = (self.starts <= c[:, None]).sum(axis=1) - 1  # the last lane starting at or before the centre
        row = np.arange(n)
        lane = self.lanes[row, col]
        s = c - self.starts[row, col]
        if n:
            xy, heading = self.geo.point(lane, s)
            xy = xy + self.shift(c)[0]
        else:
            xy, heading = np.zeros((0, 2)), np.zeros(0)
        if f < 0.5 and len(self.snap_rows):
            xy[self.snap_rows], heading[self.snap_rows] = self.snap_pose
        return Frame(time=self.before.time + f * (self.after.time - self.before.time), ids=self.ids, xy=xy, lane=lane,
                     heading=heading, length=self.length, is_rv=self.is_rv, stopped=self.stopped, cmd=self.cmd,
                     hud=self.before)


class Interpolator:
    """Vehicle poses between consecutive snapshots (see the module doc)."""

    def __init__(self, graph, geo):
        self.graph, self.geo = graph, geo
        g = graph
        self.lane_length = np.asarray(g.lane_length, np.float64)

        # lane successors: an internal lane's next lane, a normal lane's links (their first internal
        # lane); where that is a normal lane, every lane of its edge (the engine picks the lane on entry)
        def entered(lane: int) -> list[int]:
            if g.lane_internal[lane]:
                return [lane]
            return [int(x) for x in g.lanes_of_edge(int(g.lane_edge[lane]))]

        succ: list[list[int]] = [[] for _ in range(g.n_lanes)]
        for ln in np.flatnonzero(g.lane_internal & (g.lane_next >= 0)).tolist():
            succ[ln] = entered(int(g.lane_next[ln]))
        first = np.where(g.link_first_lane >= 0, g.link_first_lane, g.link_to_lane)
        for a, b in zip(g.link_from_lane.tolist(), first.tolist()):
            if a >= 0 and b >= 0:
                succ[a] += [x for x in entered(b) if x not in succ[a]]
        self._succ = succ
        self._start_xy, _ = geo.point(np.arange(g.n_lanes), np.zeros(g.n_lanes))
        self._paths: dict[tuple[int, int], tuple[int, ...] | None] = {}
        # drawing state per vehicle slot: the lanes behind it (oldest first, -1 padded on the left),
        # the sideways shift still fading (and over how many m)
        self._hist = np.full((0, HISTORY), -1, np.int64)
        self._carry = np.zeros((0, 2))
        self._carry_left = np.zeros(0)

    # ------------------------------------------------------------------------------------
    def path(self, a: int, b: int) -> tuple[int, ...] | None:
        """Shortest lane chain a -> ... -> b along successors (at most MAX_HOPS lanes), or None."""
        key = (a, b)
        if key not in self._paths:
            found = None
            frontier = [(a,)]
            for _ in range(MAX_HOPS - 1):
                nxt = []
                for p in frontier:
                    for c in self._succ[p[-1]]:
                        if c == b:
                            found = p + (c,)
                            break
                        nxt.append(p + (c,))
                    if found:
                        break
                if found or not nxt:
                    break
                frontier = nxt
            self._paths[key] = found
        return self._paths[key]

    def entry_shift(self, pred: np.ndarray, lane: np.ndarray) -> np.ndarray:
        """Sideways shift (n, 2) m where a vehicle enters ``lane`` from ``pred`` (-1: none): from the lane's
        start back to where ``pred`` leads (another lane of the edge), zero where ``pred`` leads to ``lane``."""
        g = self.graph
        p = np.maximum(pred, 0)
        y = np.where((pred >= 0) & g.lane_internal[p], g.lane_next[p], -1)
        has = (y >= 0) & (y != lane) & (pred != lane)
        return np.where(has[..., None], self._start_xy[np.maximum(y, 0)] - self._start_xy[lane], 0.0)

    def _grow(self, ids: np.ndarray) -> None:
        need = int(ids.max()) + 1 if len(ids) else 0
        if need > len(self._hist):
            k = need - len(self._hist)
            self._hist = np.concatenate([self._hist, np.full((k, HISTORY), -1, np.int64)])
            self._carry = np.concatenate([self._carry, np.zeros((k, 2))])
            self._carry_left = np.concatenate([self._carry_left, np.zeros(k)])

    def keyframe(self, snap: Snapshot) -> Frame:
        """The snapshot on its own (f = 0 of a step with no motion)."""
        return self.step(snap, snap, remember=False).frame(0.0)

    def step(self, before: Snapshot, after: Snapshot, remember: bool = True) -> StepTracks:
        """Tracks of every vehicle drawn between ``before`` and ``after`` (consecutive steps)."""
        L = self.lane_length
        dt = after.time - before.time
        self._grow(np.concatenate([before.ids, after.ids]))
        common, ib, ia = np.intersect1d(before.ids, after.ids, assume_unique=True, return_indices=True)
        gone = np.flatnonzero(~np.isin(before.ids, after.ids, assume_unique=True))
        new = np.flatnonzero(~np.isin(after.ids, before.ids, assume_unique=True))
        lane0, lane1 = before.lane[ib], after.lane[ia]
        p0, p1 = before.pos[ib], after.pos[ia]
        # most vehicles stay on their lane (or moved to a neighbouring lane of their edge, drawn
        # on the new lane with a sideways shift): a track of the lanes behind it and its lane
        g = self.graph
        side = ((lane0 != lane1) & (g.lane_edge[lane0] == g.lane_edge[lane1]) & ~g.lane_internal[lane0]
                & ~g.lane_internal[lane1])
        stay = (lane0 == lane1) | side
        moved = np.flatnonzero(~stay)
        ids = np.concatenate([common[stay], after.ids[new], before.ids[gone], common[moved]]).astype(np.int64)
        lane = np.concatenate([lane1[stay], after.lane[new], before.lane[gone]])
        n_simple = len(lane)
        hist = self._hist[ids[:n_simple]]
        hist[int(stay.sum()):int(stay.sum()) + len(new)] = -1  # inserted now: nothing behind
        off = np.where(hist >= 0, L[np.maximum(hist, 0)], 0.0).sum(axis=1)
        lnew, pnew, vnew = after.length[new], after.pos[new], after.speed[new]
        lg, pg, vg = before.lane[gone], before.pos[gone], before.speed[gone]
        # inserted: from the insertion point (front one length in) to where it is now;
        # arrived: on to the end of its last lane at its speed
        d0 = np.concatenate([p0[stay], np.maximum(pnew - vnew * dt, np.minimum(pnew, lnew)), pg]) + off
        d1 = np.concatenate([p1[stay], pnew, np.minimum(pg + vg * dt, L[lg])]) + off
        # the rest changed lane: along the chain of lanes joining the two
        rows: list[list[int]] = []
        c0, c1 = [], []
        new_hist = np.full((len(moved), HISTORY), -1, np.int64)
        snap_rows: list[int] = []
        for r, (k, h) in enumerate(zip(moved.tolist(), self._hist[common[moved]].tolist())):
            a, b = int(lane0[k]), int(lane1[k])
            chain = self.path(a, b)
            if chain is None:  # snap: before pose for f < 0.5, after pose from f = 0.5
                rows.append([b])
                c0.append(p1[k])
                c1.append(p1[k])
                snap_rows.append(r)
                continue
            head = [x for x in h if x >= 0]
            o = float(L[head].sum()) if head else 0.0
            rows.append(head + list(chain))
            c0.append(o + p0[k])
            c1.append(o + float(L[list(chain[:-1])].sum()) + p1[k])
            behind = (head + list(chain[:-1]))[-HISTORY:]
            new_hist[r, HISTORY - len(behind):] = behind
        width = max([HISTORY + 1] + [len(r) for r in rows])
        n = n_simple + len(rows)
        lanes = np.zeros((n, width), np.int64)
        starts = np.full((n, width), np.inf)
        total = np.zeros(n)
        # simple rows: the -1 padding becomes zero-length copies of the first real lane (never picked:
        # a later column starts at the same distance)
        real = hist >= 0
        first_real = np.where(real.any(axis=1), hist[np.arange(n_simple), real.argmax(axis=1)], lane)
        lanes[:n_simple, :HISTORY] = np.where(hist >= 0, hist, first_real[:, None])
        lanes[:n_simple, HISTORY] = lane
        seg = np.where(hist >= 0, L[np.maximum(hist, 0)], 0.0)
        starts[:n_simple, :HISTORY + 1] = np.concatenate([np.zeros((n_simple, 1)), np.cumsum(seg, axis=1)], axis=1)
        total[:n_simple] = off + L[lane]
        for r, row in enumerate(rows):
            i = n_simple + r
            cum = np.concatenate([[0.0], np.cumsum(L[row])])
            lanes[i, :len(row)] = row
            starts[i, :len(row)] = cum[:-1]
            total[i] = cum[-1]
        # sideways shifts where the track enters a lane its previous one does not lead to
        ev_shift = np.zeros((n, width, 2))
        valid = np.isfinite(starts[:, 1:])
        ev_shift[:, 1:] = np.where(valid[..., None], self.entry_shift(np.where(valid, lanes[:, :-1], -1), lanes[:, 1:]),
                                   0.0)
        ev_blend = np.maximum(BLEND_MIN, BLEND_PER_M * np.hypot(ev_shift[..., 0], ev_shift[..., 1]))
        carry, carry_left = self._carry[ids].copy(), self._carry_left[ids].copy()
        # rows of the lane changers among the simple rows whose centre is on the edge already
        # (one still behind its start is drawn on the junction lane that led to the old lane,
        # and shifted at the boundary like any entry onto another lane)
        k_all = np.flatnonzero(stay)
        c0_all = p0[k_all] - 0.5 * before.length[ib[k_all]]
        sv = np.flatnonzero(side[stay] & (c0_all > 0.0))
        if len(sv):
            k, c0_side = k_all[sv], c0_all[sv]
            xy_old, _ = self.geo.point(lane0[k], np.minimum(c0_side, L[lane0[k]]))
            xy_new, _ = self.geo.point(lane1[k], np.minimum(c0_side, L[lane1[k]]))
            carry[sv] += xy_old - xy_new
            carry_left[sv] = np.maximum(carry_left[sv], np.maximum(
                BLEND_MIN, BLEND_PER_M * np.hypot(*(xy_old - xy_new).T)))
        carry[n_simple - len(gone) - len(new):n_simple - len(gone)] = 0.0  # inserted now
        carry_left[n_simple - len(gone) - len(new):n_simple - len(gone)] = 0.0
        ia_s, ia_m = ia[stay], ia[moved]
        ws = after.waiting_speed
        tracks = StepTracks(
            self.geo, before, after, ids, lanes, starts, total, np.concatenate([d0, c0]), np.concatenate([d1, c1]),
            length=np.concatenate([after.length[ia_s], lnew, before.length[gone], after.length[ia_m]]),
            is_rv=np.concatenate([after.is_rv[ia_s], after.is_rv[new], before.is_rv[gone], after.is_rv[ia_m]]),
            stopped=np.concatenate([after.speed[ia_s], vnew, vg, after.speed[ia_m]]) < ws,
            cmd=np.concatenate([after.rv_cmd[ia_s], after.rv_cmd[new], before.rv_cmd[gone], after.rv_cmd[ia_m]]),
            carry=carry, carry_left=carry_left, ev_shift=ev_shift, ev_blend=ev_blend)
        if snap_rows:
            k = moved[snap_rows]
            tracks.snap_rows = n_simple + np.asarray(snap_rows)
            tracks.snap_pose = self.geo.vehicles(lane0[k], p0[k], before.length[ib[k]])
            tracks.carry[tracks.snap_rows] = 0.0
            tracks.ev_shift[tracks.snap_rows] = 0.0
        if remember:
            self._hist[common[moved]] = new_hist
            # the shift still fading at the step's end carries into the next step
            end_shift, end_left = tracks.shift(np.clip(tracks.d1 - 0.5 * tracks.length, 0.0, tracks.total))
            self._carry[ids], self._carry_left[ids] = end_shift, end_left
        return tracks

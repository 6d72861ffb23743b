"""Metrics: waiting per passage and the fair-accounting set (docs/semantics.md).

Definitions (shared with the SUMO backend, which feeds the same recorder from SUMO's
positions and speeds):

- waiting: speed < ``waiting_speed`` inside a control zone (the last
  ``control_zone_length`` m, measured along the route, before a controlled stop line);
- passage: one vehicle through one controlled intersection; its waiting is the seconds
  it waited in that zone; it *occurs* when the vehicle enters the junction, and the
  headline is the mean over passages occurring inside the measurement window;
- queue waiting (Wang et al.): at each step of the window, the mean accumulated zone
  waiting of the vehicles currently waiting; averaged over the window's steps;
- total time spent: vehicle-hours in the network plus insertion delay (departure to
  insertion, and to the end of the run for vehicles never inserted).
"""
from __future__ import annotations

import warnings

import numpy as np

from ..semantics import STOP


class MetricsRecorder:
    def __init__(self, engine):
        self.e = engine
        n_i = engine.inter.n
        n_j = len(engine.graph.junction_ids)
        steps = engine.n_steps
        self.zone_count = np.zeros((steps, n_i), np.int32)  # vehicles in control zones
        self.zone_rv = np.zeros((steps, n_i), np.int32)  # RVs among them
        self.zone_waiting = np.zeros((steps, n_i), np.int32)  # waiting vehicles (queue length)
        self.queue_wait_mean = np.full(steps, np.nan)  # Wang et al.: mean accumulated waiting of waiting vehicles
        self.active_count = np.zeros(steps, np.int32)
        self.conflicts_per_junction = np.zeros(n_j, np.int64)
        self.rv_conflicts = 0
        self.forced_commits = 0
        # vehicles that, leaving a junction, would have overlapped the vehicle ahead (placed
        # behind it, or held inside): the engine's merge leaders prevent it but for a rare
        # case (a late exit-lane switch, about 1 in 24 Colorado runs since revision 11:
        # docs/fidelity.md), counted so that it can never grow silently
        self.merge_overlaps = 0
        self.merge_overlap_vehicles = np.zeros(0, np.int64)  # those of the last step
        self.collisions = 0
        self.collisions_per_junction = np.zeros(n_j, np.int64)
        self.vehicle_updates = 0
        self._collision_prev = np.zeros(len(engine.graph.foe_link), bool)
        self._passages: list[tuple[np.ndarray, ...]] = []
        self.max_hold = 0.0

    # -- called by the engine -----------------------------------------------------------
    def record_step(self, act: np.ndarray, zone: np.ndarray) -> None:
        """Record the step just made: ``act`` the active vehicles, ``zone`` those of them in
        a control zone (:meth:`Engine.zone_members`). Reads the engine; changes nothing."""
        e = self.e
        s = e.step_index - 1
        self.vehicle_updates += int(len(act))
        self.active_count[s] = len(act)
        if len(act) == 0:
            return
        zv = zone
        waiting = e.speed[zv] < e.config.waiting_speed
        wv = zv[waiting]
        held = wv[e.is_rv[wv] & (e.rv_cmd[wv] == STOP)]
        if len(held):
            self.max_hold = max(self.max_hold, float(e.hold[held].max()))
        ctrl = e.routes.xing_ctrl[e.xing[zv]] if len(zv) else np.zeros(0, np.int32)
        n_i = e.inter.n
        self.zone_count[s] = np.bincount(ctrl, minlength=n_i)
        self.zone_rv[s] = np.bincount(ctrl, weights=e.is_rv[zv], minlength=n_i)
        self.zone_waiting[s] = np.bincount(ctrl[waiting], minlength=n_i)
        if len(wv):
            self.queue_wait_mean[s] = float(e.zone_wait[wv].mean())
        coll = e.collisions_now()
        new = coll & ~self._collision_prev
        self._collision_prev = coll
        if new.any():
            rows = np.flatnonzero(new)
            src = np.searchsorted(e.graph.foe_ptr, rows, side="right") - 1
            pair_first = src < e.graph.foe_link[rows]  # count each pair once
            j = e.graph.link_junction[src[pair_first]]
            self.collisions += int(pair_first.sum())
            np.add.at(self.collisions_per_junction, j, 1)

    def record_merge_overlaps(self, veh: np.ndarray) -> None:
        self.merge_overlaps += int(len(veh))
        self.merge_overlap_vehicles = veh

    def record_conflicts(self, junction: np.ndarray, conflict: np.ndarray, rv_caused: np.ndarray) -> None:
        np.add.at(self.conflicts_per_junction, junction[conflict], 1)
        self.rv_conflicts += int(rv_caused.sum())

    def record_passages(self, veh, xing, wait, hold) -> None:
        e = self.e
        self._passages.append((veh.copy(), e.routes.xing_ctrl[xing], e.routes.xing_dir[xing], wait.copy(),
                               np.full(len(veh), e.time + e.dt), e.is_rv[veh].copy(), hold.copy()))

    # -- results ------------------------------------------------------------------------
    def passages(self) -> dict[str, np.ndarray]:
        if not self._passages:
            z = np.zeros(0)
            return {"vehicle": z.astype(np.int64), "intersection": z.astype(np.int32), "direction": z.astype(np.int32),
                    "waiting": z, "time": z, "is_rv": z.astype(bool), "hold": z}
        cols = list(zip(*self._passages))
        names = ("vehicle", "intersection", "direction", "waiting", "time", "is_rv", "hold")
        return {k: np.concatenate(c) for k, c in zip(names, cols)}

    def window(self) -> tuple[float, float]:
        c = self.e.config
        end = c.measure_end if c.measure_end is not None else self.e.duration
        return float(min(c.measure_start, end)), float(end)

    def summary(self) -> dict:
        """The fair-accounting figures of the run so far (see the module docstring)."""
        with warnings.catch_warnings():  # intersections without traffic give NaN, on purpose
            warnings.simplefilter("ignore", RuntimeWarning)
            return self._summary()

    def _summary(self) -> dict:
        e = self.e
        t0, t1 = self.window()
        p = self.passages()
        inwin = (p["time"] > t0) & (p["time"] <= t1 + 1e-9)
        steps = slice(int(round(t0 / e.dt)), min(e.step_index, int(round(t1 / e.dt))))
        n_i = e.inter.n
        per_int_wait = np.full(n_i, np.nan)
        per_int_n = np.bincount(p["intersection"][inwin], minlength=n_i)
        sums = np.bincount(p["intersection"][inwin], weights=p["waiting"][inwin], minlength=n_i)
        per_int_wait[per_int_n > 0] = sums[per_int_n > 0] / per_int_n[per_int_n > 0]
        zc = self.zone_count[steps].astype(float)
        with np.errstate(invalid="ignore", divide="ignore"):
            share = np.where(zc > 0, self.zone_rv[steps] / np.maximum(zc, 1), np.nan)
        rv_share = np.nanmean(share, axis=0) if share.size and np.isfinite(share).any() else np.full(n_i, np.nan)
        inserted = np.isfinite(e.insert_time)
        departed = e.depart_time <= e.time + 1e-9
        arrived = e.state == 2
        delay_inserted = float(np.sum(e.insert_time[inserted] - e.depart_time[inserted]))
        queued = departed & ~inserted
        delay_queued = float(np.sum(e.time - e.depart_time[queued]))
        veh_seconds = float(self.active_count[: e.step_index].sum()) * e.dt
        travel = e.arrive_time[arrived] - e.depart_time[arrived]
        qw = self.queue_wait_mean[steps]
        rv_hold_max = self.max_hold
        return {
            "time": e.time,
            "window": (t0, t1),
            "mean_waiting": float(p["waiting"][inwin].mean()) if inwin.any() else float("nan"),
            "mean_waiting_rv": float(p["waiting"][inwin & p["is_rv"]].mean()) if (inwin & p["is_rv"]).any() else float("nan"),
            "mean_waiting_hv": float(p["waiting"][inwin & ~p["is_rv"]].mean()) if (inwin & ~p["is_rv"]).any() else float("nan"),
            "queue_waiting": float(np.nanmean(qw)) if np.isfinite(qw).any() else 0.0,
            "passages": int(inwin.sum()),
            "departures": int(departed.sum()),
            "inserted": int(inserted.sum()),
            "arrived": int(arrived.sum()),
            "arrived_in_window": int(((e.arrive_time > t0) & (e.arrive_time <= t1 + 1e-9)).sum()),
            "active": int((e.state == 1).sum()),
            "insertion_queue": int(queued.sum()),
            "total_time_spent_h": (veh_seconds + delay_inserted + delay_queued) / 3600.0,
            "vehicle_hours_in_network": veh_seconds / 3600.0,
            "insertion_delay_h": (delay_inserted + delay_queued) / 3600.0,
            "mean_travel_time": float(travel.mean()) if len(travel) else float("nan"),
            "conflicts": int(self.conflicts_per_junction.sum()),
            "conflicts_controlled": int(self.conflicts_per_junction[e.inter.junction].sum()) if n_i else 0,
            "rv_conflicts": int(self.rv_conflicts),
            "forced_commits": int(self.forced_commits),
            "merge_overlaps": int(self.merge_overlaps),
            "collisions": int(self.collisions),
            "max_rv_hold": float(max(rv_hold_max, float(e.hold[e.is_rv & (e.state == 1)].max(initial=0.0)))),
            "vehicle_updates": int(self.vehicle_updates),
            "per_intersection_waiting": per_int_wait,
            "per_intersection_passages": per_int_n,
            "per_intersection_rv_share": rv_share,
            "rv_share_spread": float(np.nanstd(rv_share)) if np.isfinite(rv_share).any() else float("nan"),
        }

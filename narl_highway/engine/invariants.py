"""Physics invariants of the light engine, checked after a step (``EngineConfig.check_invariants``).

The tests run every built-in scenario and controller with these checks on, so that a
physics defect (a vehicle passing through another, a jump, a lost vehicle) fails a test
instead of moving every figure silently. Checks, each naming the step, the vehicle and
the lane in its error:

- every vehicle is in exactly one state (pending, active, arrived), never goes back, and
  its other fields agree (an active vehicle has a lane and an insertion time; an arrived
  one has an arrival time and no lane; a pending one neither);
- positions and speeds of active vehicles are finite, speeds >= 0, positions within
  their lane (0 <= pos <= lane length);
- no two vehicles on one lane are closer than zero gap (front of the follower behind the
  rear of its leader);
- no vehicle decelerates by more than its emergency deceleration in one step, except
  where a counted event explains it: a forced commit, a collision at its junction, or a
  merge-overlap event (:attr:`MetricsRecorder.merge_overlaps`).

Measurement only: nothing here changes the simulation's state.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: m of numerical slack for gaps and positions; m/s² for decelerations
_TOL = 1e-6


class InvariantViolation(AssertionError):
    """A physics invariant of the engine does not hold after a step."""


@dataclass(frozen=True)
class StepSnapshot:
    """What the checks compare a step's result with: the state before it."""

    state: np.ndarray
    speed: np.ndarray
    collisions_per_junction: np.ndarray

    @classmethod
    def take(cls, engine) -> "StepSnapshot":
        return cls(engine.state.copy(), engine.speed.copy(), engine.metrics.collisions_per_junction.copy())


def check_step(engine, before: StepSnapshot) -> None:
    """Raise :class:`InvariantViolation` if the step that ``engine`` just made broke one."""
    e, g = engine, engine.graph
    where = f"step {e.step_index} (t = {e.time:g} s)"

    def fail(what: str, v: int) -> None:
        lane = g.lane_ids[e.lane[v]] if e.lane[v] >= 0 else "-"
        raise InvariantViolation(f"{where}: vehicle {v} on lane {lane!s}: {what}")

    state = e.state
    bad = np.flatnonzero(~np.isin(state, (0, 1, 2)) | (state < before.state))
    if len(bad):
        fail(f"state {int(state[bad[0]])} after {int(before.state[bad[0]])}", int(bad[0]))
    act = np.flatnonzero(state == 1)
    checks = (
        ((state == 1) != (e.lane >= 0), "has a lane exactly when active"),
        ((state == 0) != np.isnan(e.insert_time), "has an insertion time exactly when inserted"),
        ((state == 2) != np.isfinite(e.arrive_time), "has an arrival time exactly when arrived"),
    )
    for wrong, what in checks:
        if wrong.any():
            v = int(np.flatnonzero(wrong)[0])
            fail(f"state {int(state[v])}, but the vehicle must be one that {what}", v)
    if len(act) == 0:
        return
    pos, speed, lane = e.pos[act], e.speed[act], e.lane[act]
    bad = ~np.isfinite(pos) | ~np.isfinite(speed) | (speed < 0)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        fail(f"position {pos[i]!r} m, speed {speed[i]!r} m/s (must be finite, speed >= 0)", int(act[i]))
    bad = (pos < -_TOL) | (pos > g.lane_length[lane] + _TOL)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        fail(f"position {pos[i]:.3f} m outside the lane (length {g.lane_length[lane[i]]:.3f} m)", int(act[i]))
    order = np.lexsort((pos, lane))
    s = act[order]
    same = e.lane[s[1:]] == e.lane[s[:-1]]
    gap = e.pos[s[1:]] - e.length[s[1:]] - e.pos[s[:-1]]
    bad = same & (gap < -_TOL)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        fail(f"overlaps the vehicle ahead, {int(s[i + 1])}, by {-gap[i]:.3f} m", int(s[i]))
    was = act[before.state[act] == 1]
    decel = (before.speed[was] - e.speed[was]) / e.dt
    hard = decel > e.emergency[was] + _TOL
    if hard.any():
        excused = np.zeros(len(e.state), bool)
        excused[e.forced_now] = True
        excused[e.metrics.merge_overlap_vehicles] = True
        hit = np.flatnonzero(e.metrics.collisions_per_junction > before.collisions_per_junction)
        if len(hit):
            inside = act[g.lane_internal[lane]]
            excused[inside[np.isin(g.link_junction[g.lane_link[e.lane[inside]]], hit)]] = True
        unexplained = hard & ~excused[was]
        if unexplained.any():
            i = int(np.flatnonzero(unexplained)[0])
            v = int(was[i])
            fail(f"decelerated {decel[i]:.2f} m/s² ({before.speed[v]:.2f} -> {e.speed[v]:.2f} m/s), above its "
                 f"emergency deceleration {e.emergency[v]:g} m/s², with no forced commit, collision or merge event "
                 "to explain it", v)

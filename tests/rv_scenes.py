"""RV command scenes run the same way on both backends (the engine and SumoEngine)."""
from __future__ import annotations

import numpy as np
import pytest

from narl_highway.engine.core import EngineError


def stop_all(eng, keep_going=()) -> None:
    """One step with Stop for every RV awaiting a decision (Go for those in ``keep_going``)."""
    v = eng.decision_requests()["vehicle"]
    eng.step(v, np.isin(v, keep_going).astype(np.int8))


def hold_first_rv_at_line(eng) -> int | None:
    """Stop every awaiting RV until one stands still within 1 m of its line; its slot."""
    while not eng.done:
        v = eng.decision_requests()["vehicle"]
        stop_all(eng)
        stopped = v[(eng.speed[v] < 0.1) & (eng._line_distance(v) < 1.0)] if len(v) else []
        if len(stopped):
            return int(stopped[0])
    return None


def release(eng, held: int, limit: int = 40) -> None:
    """Go for ``held`` (Stop for the others) until it no longer awaits a decision."""
    for _ in range(limit):
        if held not in eng.decision_requests()["vehicle"]:
            return
        stop_all(eng, keep_going=(held,))


def assert_bad_commands_leave_state_untouched(eng) -> None:
    """Each malformed command is a clear EngineError, and the run state is unchanged."""
    while len(eng.decision_requests()["vehicle"]) == 0:
        eng.step()
    before = (eng.pos.copy(), eng.rv_cmd.copy(), eng.time)
    not_waiting = int(np.setdiff1d(np.arange(len(eng.pos)), eng.decision_requests()["vehicle"])[0])
    with pytest.raises(EngineError, match="not awaiting"):
        eng.step([not_waiting], [1])
    with pytest.raises(EngineError, match="0 \\(Stop\\) or 1"):
        eng.step(eng.decision_requests()["vehicle"][:1], [5])
    v = eng.decision_requests()["vehicle"][:1]
    with pytest.raises(EngineError, match="more than one"):
        eng.step(np.r_[v, v], [1, 1])
    with pytest.raises(EngineError, match="actions"):
        eng.step(v, [1, 1])
    assert np.array_equal(before[0], eng.pos) and np.array_equal(before[1], eng.rv_cmd) and before[2] == eng.time

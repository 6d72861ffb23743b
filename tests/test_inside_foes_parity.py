"""Side-road entries with a priority foe already inside a large junction, light engine
against SUMO, on the suite network where the two differ most (ingolstadt7's cluster
junction: single internal lanes of 93-100 m, no internal junctions; docs/fidelity.md, "Why
FCFS and always-Go wait twice SUMO's on ingolstadt7").

The same departures run in both backends (always-Go, 1x, seed 0, 300-1,000 s). Both let
about as many vehicles into the side road's two links; SUMO lets most of them in while a
foe they yield to is inside, short of its crossing point (it meets them inside, or they
are gone when it gets there), the light engine's default (``inside_foes="hold_link"``)
hardly ever. The second test is a strict expected failure: it documents the difference
and fails loudly the day the default agrees."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("libsumo")

from narl_highway.controllers import run_episode  # noqa: E402
from narl_highway.engine.core import ACTIVE  # noqa: E402

JUNCTION = ":cluster_306484187_"  # its internal lanes' ids: :JUNCTION-ID_EDGE_LANE
SIDE_ROAD_EDGE = "10"  # the side road's internal edge (two lanes, one link each)


class _Entries:
    """Per entry into the side road's links: was a foe it yields to inside, its rear short
    of the crossing point? Reads the engine only."""

    def __init__(self):
        self.entries = 0
        self.with_foe_inside = 0
        self._prev: dict[int, int] = {}
        self._links: set[int] | None = None

    def __call__(self, eng):
        g = eng.graph
        if self._links is None:
            self._links = {int(g.lane_link[ln]) for ln in np.flatnonzero(g.lane_internal)
                           if g.lane_ids[ln].startswith(JUNCTION) and g.lane_ids[ln].rsplit("_", 2)[-2] == SIDE_ROAD_EDGE}
            assert len(self._links) == 2, self._links
        act = np.flatnonzero((eng.state == ACTIVE) & (eng.lane >= 0))
        inside = act[g.lane_internal[eng.lane[act]]]
        link_of = dict(zip(inside.tolist(), g.lane_link[eng.lane[inside]].tolist()))
        if eng.time > 300:
            for x, lk in link_of.items():
                if lk not in self._links or self._prev.get(x) == lk:
                    continue
                self.entries += 1
                for r in range(g.foe_ptr[lk], g.foe_ptr[lk + 1]):
                    if not g.foe_yield[r]:
                        continue
                    f, cross = int(g.foe_link[r]), float(g.foe_cross_other[r])
                    if any(fl == f and g.lane_link_offset[eng.lane[y]] + eng.pos[y] - eng.length[y] < cross
                           for y, fl in link_of.items() if y != x):
                        self.with_foe_inside += 1
                        break
        self._prev = link_of


@pytest.fixture(scope="module")
def entries():
    out = {}
    for backend in ("light", "sumo"):
        e = _Entries()
        run_episode("ingolstadt7", "always_go", backend=backend, seed=0, duration=1000.0, measure_start=300.0,
                    progress=e)
        out[backend] = e
    return out


def test_the_side_road_gets_in_about_as_often_and_sumo_lets_it_in_past_foes(entries):
    light, sumo = entries["light"].entries, entries["sumo"].entries
    assert sumo >= 15 and abs(light - sumo) <= 0.35 * sumo, (light, sumo)
    # the fact the next test stands on: in SUMO most entries have a foe inside
    assert entries["sumo"].with_foe_inside > 0.5 * sumo


@pytest.mark.xfail(strict=True, reason="the light engine holds the side road at its line while a foe is anywhere "
                                       "on its 100 m link (inside_foes='hold_link'); SUMO does not")
def test_it_enters_with_a_foe_inside_as_often_as_in_sumo(entries):
    light, sumo = entries["light"], entries["sumo"]
    share_light = light.with_foe_inside / max(light.entries, 1)
    share_sumo = sumo.with_foe_inside / max(sumo.entries, 1)
    assert share_light >= 0.5 * share_sumo, (share_light, share_sumo)

"""The batched engine (engine/batch.py): B copies in one state, each identical to the
digit to a single run with the same departures (per-step vehicle state and metrics)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from narl_highway.engine.batch import BatchEngine, tile_network
from narl_highway.engine.config import EngineConfig
from narl_highway.engine.core import Engine
from narl_highway.scenario import load_scenario
from narl_highway.simulation import make_departures


def _scenario(name):
    try:
        return load_scenario(name)
    except Exception as exc:  # noqa: BLE001 - grid scenarios need SUMO's netgenerate once
        pytest.skip(f"scenario {name} unavailable: {type(exc).__name__}: {exc}")


def _actions(engine, local_ids, copy=0):
    """A fixed pseudo-random Stop/Go per (copy, RV, step): the same in a single and a batched run."""
    return ((local_ids * 7 + engine.step_index * 3 + copy * 5) % 5 < 3).astype(np.int8)


def _compare(name, mode, duration, seeds, rv_rates, scales, **config):
    sc = _scenario(name)
    cfg = EngineConfig(junction_mode=mode, measure_start=duration / 4, **config)
    v = cfg.net_variant
    g, inter, routes = sc.lane_graph(v), sc.intersections(v), sc.routes(v)
    deps = [make_departures(sc, duration, s, r, d) for s, r, d in zip(seeds, rv_rates, scales)]
    batch = BatchEngine(tile_network(g, inter, routes, len(deps)), deps, cfg, duration)
    singles = [Engine(g, inter, routes, d, cfg, duration) for d in deps]
    while not batch.done:
        if mode == "rv":
            req = batch.decision_requests()["vehicle"]
            copy, local = batch.local(req)
            # requests come in slot order, so copy by copy
            batch.step(req, np.concatenate([_actions(batch, local[copy == b], b) for b in range(len(deps))]))
            for b, s in enumerate(singles):
                r = s.decision_requests()["vehicle"]
                s.step(r, _actions(s, r, b))
        else:
            batch.step()
            for s in singles:
                s.step()
        for b, s in enumerate(singles):
            if mode == "rv":
                got, want = batch.copy_requests(b), s.decision_requests()
                assert all(np.array_equal(got[k], want[k]) and got[k].dtype == want[k].dtype for k in want), b
            st = batch.copy_state(b)
            for key in ("state", "lane", "pos", "speed", "k", "zone_wait", "rv_cmd"):
                assert np.array_equal(st[key], getattr(s, key)), (b, batch.step_index, key)
    for b, s in enumerate(singles):
        got, want = batch.metrics.summary(b), s.metrics.summary()
        assert got.keys() == want.keys()
        for key in want:
            assert np.array_equal(np.asarray(got[key]), np.asarray(want[key]), equal_nan=True), (b, key)
    return [s.metrics.summary() for s in singles]


def test_grid_signals_without_rvs_identical_per_copy():
    out = _compare("grid-2x2", "signal", 400.0, [0, 1, 2], [0.0] * 3, [1.0, 1.3, 0.7])
    assert all(m["passages"] > 0 for m in out)
    assert len({m["passages"] for m in out}) == 3  # the copies really differ


def test_grid_rvs_identical_per_copy():
    out = _compare("grid-2x2", "rv", 400.0, [5, 6, 7, 8], [0.6, 0.3, 1.0, 0.0], [1.0, 1.5, 1.0, 0.8])
    assert all(m["passages"] > 0 for m in out) and sum(m["conflicts"] for m in out) > 0
    assert sum(m["collisions"] for m in out) > 0  # the sparse collision rows are exercised


def test_grid_junction_leaders_identical_per_copy():
    # inside_foes="follow" reads the junction entry times (a per-vehicle array) and the
    # foes inside, foe_visibility the links' yield duties: all per copy
    out = _compare("grid-2x2", "rv", 300.0, [5, 6], [0.6, 0.0], [1.0, 1.3], inside_foes="follow",
                   leave_speed="follow", foe_visibility=4.5)
    assert all(m["passages"] > 0 for m in out)


def test_grid_lane_changes_identical_per_copy():
    # lane_change="pass_standing" looks at each lane's neighbours on its edge, and
    # held_rv_approach="none" at each RV's command and line: per copy
    out = _compare("grid-2x2", "rv", 300.0, [5, 6], [0.6, 0.0], [1.0, 1.3], foe_visibility=4.5,
                   lane_change="pass_standing", held_rv_approach="none")
    assert all(m["passages"] > 0 for m in out)


def test_grid_non_dyadic_step_identical_per_copy():
    # 0.2 s is no binary fraction: zone clocks are inexact and their per-copy means take the np.mean path
    _compare("grid-2x2", "signal", 60.0, [0, 1], [0.5, 0.5], [2.0, 2.0], step_length=0.2)


def test_colorado_short_signals_identical_per_copy():
    _compare("colorado_springs", "signal", 150.0, [0, 1], [0.0, 0.0], [1.0, 1.2])


def test_colorado_short_rvs_identical_per_copy():
    out = _compare("colorado_springs", "rv", 150.0, [3, 4], [0.6, 0.4], [1.0, 1.0])
    assert all(m["passages"] > 0 for m in out)


def test_kept_signals_identical_per_copy():
    # a partly signalized scenario: the kept lights run and RVs are not asked there, per copy
    out = _compare("colorado_springs_kept_signals", "rv", 150.0, [3, 4], [0.6, 0.4], [1.0, 1.2])
    assert all(m["passages"] > 0 for m in out)


def test_summary_leaves_the_simulation_unchanged():
    sc = _scenario("grid-2x2")
    cfg = EngineConfig(junction_mode="signal", measure_start=0.0)
    g, inter, routes = sc.lane_graph("signalized"), sc.intersections("signalized"), sc.routes("signalized")
    deps = [make_departures(sc, 120.0, s) for s in (0, 1)]
    a = BatchEngine(tile_network(g, inter, routes, 2), deps, cfg, 120.0)
    b = BatchEngine(tile_network(g, inter, routes, 2), deps, cfg, 120.0)
    while not a.done:
        a.step()
        b.step()
        if a.step_index % 10 == 0:
            a.metrics.summary()
    assert np.array_equal(a.pos, b.pos) and np.array_equal(a.speed, b.speed)
    for got, want in zip(a.metrics.summary(), b.metrics.summary()):
        assert all(np.array_equal(np.asarray(got[k]), np.asarray(want[k]), equal_nan=True) for k in want)


def test_tiled_network_offsets_and_unknown_fields():
    sc = _scenario("grid-2x2")
    g, inter, routes = sc.lane_graph("signalized"), sc.intersections("signalized"), sc.routes("signalized")
    net = tile_network(g, inter, routes, 3)
    G = net.graph
    assert G.n_lanes == 3 * g.n_lanes and G.n_links == 3 * g.n_links and net.inter.n == 3 * inter.n
    assert np.all(np.diff(G.conn_key) >= 0)  # still sorted: kernels search it
    assert np.array_equal(G.lane_next[2 * g.n_lanes:], np.where(g.lane_next >= 0, g.lane_next + 2 * g.n_lanes, -1))
    assert np.array_equal(G.foe_ptr[: len(g.foe_ptr)], g.foe_ptr)
    assert G.foe_ptr[-1] == 3 * g.foe_ptr[-1]
    # a table field without a tiling rule is refused, not copied unchanged
    Extra = dataclasses.make_dataclass("Extra", [("edge_ptr", np.ndarray), ("new_thing", np.ndarray)])
    with pytest.raises(TypeError, match="new_thing"):
        from narl_highway.engine.batch import _ROUTE_FIELDS, _tile_table

        _tile_table(Extra(routes.edge_ptr, np.zeros(1)), _ROUTE_FIELDS, 2, net.counts, str)
    with pytest.raises(ValueError, match="n_copies"):
        tile_network(g, inter, routes, 0)

"""Scenario loading, lane-graph compilation, demand generation, and their bad inputs."""
from __future__ import annotations

import gzip
import shutil

import numpy as np
import pytest

import nets
from narl_highway.demand import DemandTable, generate_departures
from narl_highway.network.lanegraph import load_lane_graph
from narl_highway.network.netxml import NetworkError
from narl_highway.network.routes import RouteError, compile_routes
from narl_highway.scenario import Scenario, ScenarioError, load_scenario


@pytest.fixture(scope="module")
def colorado():
    sc = load_scenario("colorado_springs")
    sc.validate()
    return sc


def test_colorado_compiles_with_18_controlled_intersections(colorado):
    for variant in ("signalized", "unsignalized"):
        inter = colorado.intersections(variant)
        assert inter.n == 18
        for i in range(inter.n):
            dirs = inter.directions(i)
            assert len(dirs) >= 3
            assert all(inter.dir_movements[d].any() for d in dirs)
            assert (np.diff(inter.dir_angle[dirs]) > 0).all()  # ordered by angle
        assert (colorado.lane_graph(variant).link_tl >= 0).any() == (variant == "signalized")


def test_every_colorado_route_is_connected_link_by_link(colorado):
    g = colorado.lane_graph("signalized")
    eidx = g.edge_index()
    assert len(colorado.demand.routes) == 144
    assert colorado.demand.total_rate == pytest.approx(3.333, abs=0.01)
    for route in colorado.demand.routes:
        for a, b in zip(route[:-1], route[1:]):
            assert g.edges_connected(eidx[a], eidx[b]), (a, b)
    r = colorado.routes("signalized")
    assert r.n_routes == 144 and (np.diff(r.xing_ptr) >= 0).all()


def test_foes_and_response_match_sumolib(colorado):
    import sumolib

    path = colorado.net_path("signalized")
    g = colorado.lane_graph("signalized")
    net = sumolib.net.readNet(str(path), withInternal=True)
    jidx = g.junction_index()
    checked = 0
    for jid in colorado.controlled:
        node = net.getNode(jid)
        j = jidx[jid]
        base = g.junction_link_ptr[j]
        n = g.junction_link_ptr[j + 1] - base
        for i in range(n):
            rows = slice(g.foe_ptr[base + i], g.foe_ptr[base + i + 1])
            ours_foes = set((g.foe_link[rows] - base).tolist())
            ours_resp = set((g.foe_link[rows][g.foe_yield[rows]] - base).tolist())
            theirs_foes = {k for k in range(n) if k != i and node.areFoes(i, k)}
            # sumolib keeps each request's response bitstring (highest link index first)
            resp = node._prohibits[i]
            theirs_resp = {k for k in range(n) if k != i and resp[n - 1 - k] == "1"}
            assert ours_foes == theirs_foes, (jid, i)
            assert ours_resp == theirs_resp & theirs_foes, (jid, i)
            checked += 1
    assert checked > 100


def test_lane_graph_cache_reloads_identically(colorado, tmp_path):
    path = colorado.net_path("signalized")
    a = load_lane_graph(path, cache_dir=tmp_path)
    b = load_lane_graph(path, cache_dir=tmp_path)
    assert list(tmp_path.glob("*.npz"))
    for name in ("lane_length", "foe_link", "foe_cross_self", "conn_key", "phase_signal"):
        assert np.array_equal(getattr(a, name), getattr(b, name))


def test_demand_generator_reproduces_rates_and_is_deterministic(colorado):
    d = generate_departures(colorado.demand, duration=20000.0, seed=5, rv_rate=0.6)
    counts = np.bincount(d.route, minlength=144)
    expected = colorado.demand.rates * 20000.0
    z = (counts - expected) / np.sqrt(np.maximum(expected, 1))
    assert np.abs(z).max() < 5
    assert d.is_rv.mean() == pytest.approx(0.6, abs=0.01)
    assert (np.diff(d.time) >= 0).all()
    e = generate_departures(colorado.demand, duration=20000.0, seed=5, rv_rate=0.6)
    assert np.array_equal(d.time, e.time) and np.array_equal(d.route, e.route) and np.array_equal(d.is_rv, e.is_rv)
    f = generate_departures(colorado.demand, duration=20000.0, seed=6, rv_rate=0.6)
    assert not np.array_equal(d.time[:100], f.time[:100])


def test_exported_route_file_loads_in_libsumo_and_every_vehicle_departs(colorado, tmp_path):
    from narl_highway.validation.replay import replay_departures_isolated

    d = generate_departures(colorado.demand, duration=60.0, seed=1, rv_rate=0.5)
    r = replay_departures_isolated(colorado.net_path("signalized"), d, step_length=1.0, duration=400.0)
    assert r["inserted"] == len(d)


@pytest.mark.parametrize("bad", [-1.0, 1.7, float("nan")])
def test_bad_rv_rate(colorado, bad):
    with pytest.raises(ValueError, match="rv_rate"):
        generate_departures(colorado.demand, duration=100.0, rv_rate=bad)


@pytest.mark.parametrize("bad", [0.0, -5.0])
def test_bad_duration(colorado, bad):
    with pytest.raises(ValueError, match="duration"):
        generate_departures(colorado.demand, duration=bad)


def test_negative_rates_rejected(tmp_path):
    with pytest.raises(ValueError, match="rate"):
        DemandTable(("a",), (("e1",),), np.array([-0.1]))
    p = tmp_path / "d.csv"
    p.write_text("route_id,rate_veh_per_s,edges\nr0,-2,e1 e2\n")
    with pytest.raises(ValueError, match=r"d.csv:2.*negative"):
        DemandTable.read_csv(p)


def test_unknown_scenario_lists_known_ones():
    with pytest.raises(ScenarioError, match="colorado_springs"):
        load_scenario("atlantis")


def test_corrupt_and_foreign_net_files(tmp_path):
    src = nets.straight_road(tmp_path, segments=2)
    truncated = tmp_path / "truncated.net.xml"
    truncated.write_text(src.read_text()[: len(src.read_text()) // 2])
    with pytest.raises(NetworkError, match="truncated.net.xml.*corrupt"):
        load_lane_graph(truncated, cache_dir=tmp_path / "cache")
    assert not list((tmp_path / "cache").glob("*.npz")) if (tmp_path / "cache").exists() else True
    foreign = tmp_path / "routes.xml"
    foreign.write_text("<routes><vehicle id='x' depart='0'/></routes>")
    with pytest.raises(NetworkError, match="not a SUMO network"):
        load_lane_graph(foreign, cache_dir=tmp_path / "cache")
    bad_gz = tmp_path / "bad.net.xml.gz"
    bad_gz.write_bytes(b"not gzip at all")
    with pytest.raises(NetworkError, match="bad.net.xml.gz"):
        load_lane_graph(bad_gz, cache_dir=tmp_path / "cache")
    with pytest.raises(NetworkError, match="not found"):
        load_lane_graph(tmp_path / "missing.net.xml")


def test_routes_through_missing_or_unconnected_edges(tmp_path):
    net = nets.straight_road(tmp_path, segments=3)
    g = load_lane_graph(net, cache_dir=tmp_path / "c")
    sc = Scenario.from_net(net, nets.single_route_demand([["A0B0", "B0C0"]]))
    inter = sc.intersections()
    with pytest.raises(RouteError, match="'r7'.*'nowhere' does not exist"):
        compile_routes(g, inter, [("A0B0", "nowhere")], ["r7"])
    with pytest.raises(RouteError, match="no connection from edge 'A0B0' to 'C0D0'"):
        compile_routes(g, inter, [("A0B0", "C0D0")], ["r8"])


def test_grids_compile_and_validate():
    for name in ("grid-1x1", "grid-3x3", "grid-4x2"):
        sc = load_scenario(name)
        sc.validate()
        r, c = map(int, name[5:].split("x"))
        assert sc.intersections("signalized").n == r * c
        assert sc.intersections("unsignalized").n == r * c
        assert sc.routes().n_routes == len(sc.demand.routes) > 0

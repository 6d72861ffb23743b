"""Scenario data: the shipped Colorado Springs folder and the grid builder (fast, < 60 s)."""
from __future__ import annotations

import gzip
import json
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

sumolib = pytest.importorskip("sumolib")

from narl_highway.demand import DemandTable  # noqa: E402
from narl_highway.scenarios import BUILTIN_DIR, builtin_scenario_dir, ensure_grid  # noqa: E402
from narl_highway.scenarios._tools import sumo_tool  # noqa: E402

COLORADO = BUILTIN_DIR / "colorado_springs"
REQUIRED_KEYS = ("name", "description", "signalized_net", "unsignalized_net", "demand", "controlled",
                 "provenance", "license", "attribution", "defaults")


def _have(tool: str) -> bool:
    try:
        sumo_tool(tool)
        return True
    except FileNotFoundError:
        return False


needs_netgenerate = pytest.mark.skipif(not _have("netgenerate"), reason="SUMO netgenerate not installed")


def _meta(folder: Path) -> dict:
    return json.loads((folder / "scenario.json").read_text(encoding="utf-8"))


def _disconnected(net, demand: DemandTable) -> list[str]:
    bad = []
    for rid, edges in zip(demand.route_ids, demand.routes):
        for e in edges:
            if not net.hasEdge(e):
                bad.append(f"{rid}: missing edge {e}")
        for a, b in zip(edges, edges[1:]):
            if net.hasEdge(a) and net.hasEdge(b) and net.getEdge(b) not in net.getEdge(a).getOutgoing():
                bad.append(f"{rid}: {a} -> {b} not connected")
    return bad


# --------------------------------------------------------------------------------------
# Colorado Springs
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def colorado():
    if not (COLORADO / "scenario.json").is_file():
        pytest.fail("scenarios/colorado_springs is not built: run python -m narl_highway.scenarios.build_colorado "
                    "--source <reference data>")
    meta = _meta(COLORADO)
    sig = sumolib.net.readNet(str(COLORADO / meta["signalized_net"]))
    uns = sumolib.net.readNet(str(COLORADO / meta["unsignalized_net"]))
    return meta, sig, uns, DemandTable.read_csv(COLORADO / meta["demand"])


def test_colorado_metadata(colorado):
    meta, *_ = colorado
    for key in REQUIRED_KEYS:
        assert key in meta, key
    assert meta["name"] == "colorado_springs"
    assert builtin_scenario_dir("colorado_springs") == COLORADO
    assert builtin_scenario_dir("no_such_scenario") is None
    assert meta["defaults"] == {"duration": 1500, "warmup": 500, "rv_rate": 0.6, "step_length": 1.0}
    assert "OpenStreetMap contributors" in meta["attribution"] and "ODbL" in meta["attribution"]
    assert "ODbL" in meta["license"]
    assert {"colorado.net.xml", "colorado_1000s_3333v.rou.xml"} <= set(meta["provenance"]["sources"])
    for src in meta["provenance"]["sources"].values():
        assert len(src["sha256"]) == 64
    assert any("--tls.discard-loaded true" in c for c in meta["provenance"]["commands"])
    assert "1." in meta["provenance"]["sumo_version"]
    readme = (COLORADO / "README.md").read_text(encoding="utf-8")
    assert "OpenStreetMap" in readme and "17" in readme and "J0" in readme


def test_colorado_demand(colorado):
    meta, _, _, demand = colorado
    assert len(demand.routes) == 144
    assert demand.route_ids[0] == "r000" and demand.route_ids[-1] == "r143"
    assert demand.total_rate == pytest.approx(3.333, abs=0.01)  # 3,334 vehicles / 1000 s
    assert len({r[0] for r in demand.routes}) == 12
    assert len(set(demand.routes)) == 144


def test_colorado_routes_connected_in_both_variants(colorado):
    _, sig, uns, demand = colorado
    assert _disconnected(sig, demand) == []
    assert _disconnected(uns, demand) == []


def test_colorado_controlled_junctions(colorado):
    meta, sig, uns, _ = colorado
    controlled = meta["controlled"]
    assert len(controlled) == len(set(controlled)) == 18
    mapping = meta.get("unsignalized_junction_ids", {})
    for j in controlled:
        assert sig.hasNode(j) and sig.getNode(j).getType() == "traffic_light", j
        uj = mapping.get(j, j)
        assert uns.hasNode(uj), uj
        assert uns.getNode(uj).getType() != "traffic_light", uj
    assert sorted(n.getID() for n in sig.getNodes() if n.getType() == "traffic_light") == sorted(controlled)
    assert not uns.getTrafficLights()
    assert {n.getID() for n in sig.getNodes()} == {n.getID() for n in uns.getNodes()}


def test_colorado_signals_are_pretimed(colorado):
    meta, *_ = colorado
    with gzip.open(COLORADO / meta["signalized_net"], "rb") as fh:
        root = ET.parse(fh).getroot()
    logics = root.findall("tlLogic")
    assert len(logics) == 18
    assert {t.get("type") for t in logics} == {"static"}
    for t in logics:
        for ph in t.findall("phase"):
            assert ph.get("minDur") is None and ph.get("maxDur") is None
    j0 = next(t for t in logics if t.get("id") == "J0")
    assert [p.get("duration") for p in j0.findall("phase")] == ["29", "5", "6", "5", "29", "5", "6", "5"]


# --------------------------------------------------------------------------------------
# Grids
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def grids(tmp_path_factory):
    from narl_highway.scenarios.grid import build_grid

    if not _have("netgenerate"):
        pytest.skip("SUMO netgenerate not installed")
    base = tmp_path_factory.mktemp("grids")
    return {rc: build_grid(rc[0], rc[1], base / f"grid-{rc[0]}x{rc[1]}") for rc in ((1, 1), (3, 3), (5, 4))}


@pytest.mark.parametrize("rows,cols", [(1, 1), (3, 3), (5, 4)])
def test_grid_builds(grids, rows, cols):
    folder = grids[(rows, cols)]
    meta = _meta(folder)
    for key in REQUIRED_KEYS:
        assert key in meta, key
    assert meta["grid"]["rows"] == rows and meta["grid"]["cols"] == cols
    controlled = meta["controlled"]
    assert len(controlled) == len(set(controlled)) == rows * cols
    sig = sumolib.net.readNet(str(folder / meta["signalized_net"]))
    uns = sumolib.net.readNet(str(folder / meta["unsignalized_net"]))
    assert {n.getID() for n in sig.getNodes()} == {n.getID() for n in uns.getNodes()}
    assert {e.getID() for e in sig.getEdges()} == {e.getID() for e in uns.getEdges()}
    for j in controlled:
        assert sig.getNode(j).getType() == "traffic_light"
        assert uns.getNode(j).getType() == "priority"
        # four-way: an incoming and an outgoing edge on every side (fringe edges at the boundary)
        assert len(sig.getNode(j).getIncoming()) == 4 and len(sig.getNode(j).getOutgoing()) == 4
    non_controlled = [n for n in sig.getNodes() if n.getID() not in set(controlled)]
    assert len(non_controlled) == 2 * (rows + cols)
    assert all(n.getType() != "traffic_light" for n in non_controlled)
    demand = DemandTable.read_csv(folder / meta["demand"])
    assert _disconnected(sig, demand) == []
    assert _disconnected(uns, demand) == []
    # every fringe origin sends traffic, at the documented rate
    n_origins = 2 * (rows + cols)
    assert len({r[0] for r in demand.routes}) == n_origins
    assert demand.total_rate == pytest.approx(n_origins * meta["grid"]["parameters"]["rate_per_origin"])
    assert all(len(r) >= 2 for r in demand.routes)


def test_grid_1x1_is_one_four_way_intersection(grids):
    meta = _meta(grids[(1, 1)])
    demand = DemandTable.read_csv(grids[(1, 1)] / "demand.csv")
    assert meta["controlled"] == ["A0"]
    assert len(demand.routes) == 12  # 4 approaches x (straight, left, right)


@needs_netgenerate
def test_grid_build_is_deterministic(grids, tmp_path):
    from narl_highway.scenarios.grid import build_grid

    again = build_grid(3, 3, tmp_path / "again")
    first = grids[(3, 3)]
    for name in ("demand.csv", "signalized.net.xml.gz", "unsignalized.net.xml.gz"):
        assert (again / name).read_bytes() == (first / name).read_bytes(), name
    # rebuilding in place replaces the folder atomically and leaves no temporary folders behind
    build_grid(3, 3, again)
    assert (again / "demand.csv").read_bytes() == (first / "demand.csv").read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["again"]


@pytest.mark.parametrize("rows,cols", [(0, 3), (3, 0), (-1, 1), (65, 1), (1, 65), (2.5, 2), ("3", 3), (True, 2)])
def test_grid_invalid_sizes(tmp_path, rows, cols):
    from narl_highway.scenarios.grid import build_grid

    with pytest.raises(ValueError):
        build_grid(rows, cols, tmp_path / "bad")
    with pytest.raises(ValueError):
        ensure_grid(rows, cols, cache_dir=tmp_path)
    assert not (tmp_path / "bad").exists()


def test_grid_refuses_to_replace_a_foreign_folder(tmp_path):
    from narl_highway.scenarios.grid import build_grid

    if not _have("netgenerate"):
        pytest.skip("SUMO netgenerate not installed")
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    with pytest.raises(FileExistsError):
        build_grid(1, 1, foreign)
    assert (foreign / "notes.txt").read_text() == "keep me"


@needs_netgenerate
def test_ensure_grid_caches(tmp_path):
    folder = ensure_grid(2, 2, cache_dir=tmp_path)
    assert folder == tmp_path / "grid-2x2"
    stamp = (folder / "scenario.json").stat().st_mtime_ns
    os.utime(folder / "scenario.json", ns=(stamp, stamp))
    assert ensure_grid(2, 2, cache_dir=tmp_path) == folder
    assert (folder / "scenario.json").stat().st_mtime_ns == stamp  # reused, not rebuilt
    assert _meta(folder)["name"] == "grid-2x2"
    (folder / "demand.csv").unlink()  # an incomplete cache entry is rebuilt
    assert (ensure_grid(2, 2, cache_dir=tmp_path) / "demand.csv").is_file()

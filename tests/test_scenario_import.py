"""`narl scenario import`: SUMO nets and route files as users have them -> a scenario folder."""
from __future__ import annotations

import gzip
import hashlib
import json
import os
import stat
import subprocess
from pathlib import Path

import pytest
from typer.testing import CliRunner

pytest.importorskip("sumolib")

import nets  # noqa: E402
from narl_highway.cli import app  # noqa: E402
from narl_highway.demand import DemandTable  # noqa: E402
from narl_highway.scenario import load_scenario  # noqa: E402

runner = CliRunner()


# --------------------------------------------------------------------------------------
# Small nets
# --------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def cross_net(tmp_path_factory) -> Path:
    """A 4-way cross (junction B1, arms 200 m) with an actuated signal at B1."""
    tmp = tmp_path_factory.mktemp("crossnet")
    out = tmp / "cross.net.xml"
    subprocess.run([nets._tool("netgenerate"), "--grid", "--grid.number", "3", "--grid.length", "200",
                    "--no-turnarounds", "true", "--tls.set", "B1", "--tls.default-type", "actuated", "-o", str(out)],
                   check=True, capture_output=True)
    return out


@pytest.fixture(scope="module")
def midblock_net(tmp_path_factory) -> Path:
    """A signalized cross C (arms W, N, S) whose east arm runs on through a signal M over
    the straight two-way road (a mid-block crossing) to E."""
    tmp = tmp_path_factory.mktemp("midblock")
    nodes = {"W": (-200, 0, "priority"), "C": (0, 0, "traffic_light"), "N": (0, 200, "priority"),
             "S": (0, -200, "priority"), "M": (200, 0, "traffic_light"), "E": (400, 0, "priority")}
    pairs = [("W", "C"), ("N", "C"), ("S", "C"), ("C", "M"), ("M", "E")]
    (tmp / "m.nod.xml").write_text("<nodes>" + "".join(f'<node id="{n}" x="{x}" y="{y}" type="{t}"/>'
                                                       for n, (x, y, t) in nodes.items()) + "</nodes>")
    (tmp / "m.edg.xml").write_text("<edges>" + "".join(
        f'<edge id="{a}{b}" from="{a}" to="{b}" numLanes="1" speed="13.89"/>'
        f'<edge id="{b}{a}" from="{b}" to="{a}" numLanes="1" speed="13.89"/>' for a, b in pairs) + "</edges>")
    out = tmp / "midblock.net.xml"
    subprocess.run([nets._tool("netconvert"), "--node-files", str(tmp / "m.nod.xml"), "--edge-files",
                    str(tmp / "m.edg.xml"), "--no-turnarounds", "true", "-o", str(out)], check=True, capture_output=True)
    return out


def _routes(tmp: Path, body: str, name: str = "r.rou.xml") -> Path:
    p = tmp / name
    p.write_text(f'<?xml version="1.0" encoding="UTF-8"?>\n<routes>\n{body}\n</routes>\n')
    return p


def _import(*args) -> "object":
    return runner.invoke(app, ["scenario", "import", *map(str, args)])


def _ok(*args) -> tuple[dict, DemandTable]:
    r = _import(*args)
    assert r.exit_code == 0, r.output
    out = Path(args[list(map(str, args)).index("--out") + 1])
    meta = json.loads((out / "scenario.json").read_text())
    return meta, DemandTable.read_csv(out / "demand.csv")


def _rates(demand: DemandTable) -> dict:
    return {r: pytest.approx(x) for r, x in zip(demand.routes, demand.rates.tolist())}


def _error(r, *fragments: str) -> str:
    assert r.exit_code == 2, r.output
    text = " ".join(r.output.split())  # rich wraps long lines at the terminal width
    assert text.startswith("error:"), r.output
    for f in fragments:
        assert f in text, r.output
    return text


# --------------------------------------------------------------------------------------
# Route-file forms
# --------------------------------------------------------------------------------------

WE, SN, EW = ("A1B1", "B1C1"), ("B0B1", "B1B2"), ("C1B1", "B1A1")


def test_vehicles_inline_and_named_routes_collapse(cross_net, tmp_path):
    rou = _routes(tmp_path, """
  <vType id="car"/>
  <route id="we" edges="A1B1 B1C1"/>
  <vehicle id="0" depart="0" route="we"/>
  <vehicle id="1" depart="25"><route edges="A1B1 B1C1"/></vehicle>
  <vehicle id="2" depart="50" type="car"><route edges="B0B1 B1B2"/></vehicle>
  <vehicle id="3" depart="75" route="we"/>""")
    meta, demand = _ok(cross_net, rou, "--out", tmp_path / "sc")
    # 4 departures 25 s apart: the span is 0 .. 75 + 25 = 100 s
    assert meta["demand_summary"]["period_s"] == pytest.approx(100.0)
    assert meta["demand_summary"]["period_from"] == "the departure span"
    assert demand.route_ids == ("r000", "r001")  # first appearance order, same edge lists collapsed
    assert _rates(demand) == {WE: 0.03, SN: 0.01}
    assert meta["controlled"] == ["B1"]


def test_flows_of_every_rate_form(cross_net, tmp_path):
    rou = _routes(tmp_path, """
  <route id="we" edges="A1B1 B1C1"/>
  <flow id="h" begin="0" end="1000" vehsPerHour="360" route="we"/>
  <flow id="p" begin="0" end="1000" period="20"><route edges="B0B1 B1B2"/></flow>
  <flow id="q" begin="500" end="1000" probability="0.1"><route edges="C1B1 B1A1"/></flow>
  <flow id="n" begin="0" end="1000" number="50"><route edges="B2B1 B1B0"/></flow>
  <flow id="x" begin="0" number="10" vehsPerHour="72"><route edges="A1B1 B1B2"/></flow>""")
    meta, demand = _ok(cross_net, rou, "--out", tmp_path / "sc")
    assert meta["demand_summary"]["period_s"] == pytest.approx(1000.0)
    assert _rates(demand) == {WE: 0.1, SN: 0.05, EW: 0.05, ("B2B1", "B1B0"): 0.05, ("A1B1", "B1B2"): 0.01}
    assert meta["demand_summary"]["elements"] == {"flow": 5}


def test_trips_and_flows_from_to_are_routed(cross_net, tmp_path):
    rou = _routes(tmp_path, """
  <trip id="t0" depart="0" from="A1B1" to="B1C1"/>
  <trip id="t1" depart="10" from="A0B0" to="B2C2"/>
  <flow id="f" begin="0" end="20" vehsPerHour="360" from="C1B1" to="B1A1"/>""")
    meta, demand = _ok(cross_net, rou, "--out", tmp_path / "sc", "--period", "100")
    assert meta["demand_summary"]["routed_with_sumolib"] == 3
    assert meta["demand_summary"]["period_from"] == "--period"
    assert demand.routes[0] == WE and demand.routes[2] == EW
    long = demand.routes[1]  # a fastest path from A0B0 to B2C2: 4 edges on the 3 x 3 grid
    assert long[0] == "A0B0" and long[-1] == "B2C2" and len(long) == 4
    assert demand.rates.tolist() == pytest.approx([0.01, 0.01, 0.02])


def test_route_distribution_and_gz_inputs(cross_net, tmp_path):
    net_gz = tmp_path / "cross.net.xml.gz"
    net_gz.write_bytes(gzip.compress(cross_net.read_bytes()))
    rou = _routes(tmp_path, """
  <routeDistribution id="d">
    <route id="a" edges="A1B1 B1C1" probability="3"/>
    <route id="b" edges="B0B1 B1B2" probability="1"/>
  </routeDistribution>
  <flow id="f" begin="0" end="100" vehsPerHour="360" route="d"/>""")
    rou_gz = tmp_path / "r.rou.xml.gz"
    rou_gz.write_bytes(gzip.compress(rou.read_bytes()))
    meta, demand = _ok(net_gz, rou_gz, "--out", tmp_path / "sc")
    assert _rates(demand) == {WE: 0.075, SN: 0.025}
    assert "cross.net.xml.gz" in meta["provenance"]["sources"]


def test_routes_in_several_files(cross_net, tmp_path):
    a = _routes(tmp_path, '<route id="we" edges="A1B1 B1C1"/>', "a.rou.xml")
    b = _routes(tmp_path, '<flow id="f" begin="0" end="100" period="10" route="we"/>', "b.rou.xml")
    meta, demand = _ok(cross_net, a, b, "--out", tmp_path / "sc")
    assert _rates(demand) == {WE: 0.1}
    assert set(meta["provenance"]["sources"]) == {"cross.net.xml", "a.rou.xml", "b.rou.xml"}


# --------------------------------------------------------------------------------------
# The folder: variants, checks, provenance, permissions, --force
# --------------------------------------------------------------------------------------


def test_folder_variants_provenance_and_modes(cross_net, tmp_path):
    rou = _routes(tmp_path, '<flow id="f" begin="0" end="100" vehsPerHour="360" from="A1B1" to="B1C1"/>')
    out = tmp_path / "sc"
    old = os.umask(0o022)
    try:
        meta, _ = _ok(cross_net, rou, "--out", out, "--licence", "CC0-1.0")
    finally:
        os.umask(old)
    sc = load_scenario(out)
    sc.validate()
    assert sc.lane_graph("signalized").tl_ids.tolist() and not sc.lane_graph("unsignalized").tl_ids.tolist()
    sig = gzip.decompress((out / "signalized.net.xml.gz").read_bytes()).decode()
    assert 'type="static"' in sig and 'type="actuated"' not in sig and "minDur" not in sig
    assert "generated on" not in sig  # time stamp removed: reproducible bytes
    prov = meta["provenance"]
    assert prov["sources"]["cross.net.xml"]["sha256"] == hashlib.sha256(cross_net.read_bytes()).hexdigest()
    assert prov["sources"]["r.rou.xml"]["sha256"] == hashlib.sha256(rou.read_bytes()).hexdigest()
    assert prov["command"].startswith("narl scenario import") and "--licence" in prov["command"]
    assert "1." in prov["tools"]["sumo"] and prov["tools"]["sumolib"]
    assert meta["license"] == "CC0-1.0"
    assert meta["checks"]["routes_connected_in_both_variants"] is True
    assert meta["checks"]["programs_made_static"] == 1
    for name in ("scenario.json", "demand.csv", "signalized.net.xml.gz", "unsignalized.net.xml.gz"):
        assert stat.S_IMODE((out / name).stat().st_mode) == 0o644, name
    assert stat.S_IMODE(out.stat().st_mode) == 0o755
    # same inputs, same bytes
    again = tmp_path / "again"
    _ok(cross_net, rou, "--out", again, "--licence", "CC0-1.0")
    for name in ("demand.csv", "signalized.net.xml.gz", "unsignalized.net.xml.gz"):
        assert (again / name).read_bytes() == (out / name).read_bytes(), name


def test_demand_csv_is_written_with_ordinary_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        nets.single_route_demand([["a", "b"]]).write_csv(tmp_path / "d.csv")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "d.csv").stat().st_mode) == 0o644


def test_existing_folder_refused_without_force(cross_net, tmp_path):
    out = tmp_path / "sc"
    rou = _routes(tmp_path, '<flow id="f" begin="0" end="100" period="10" from="A1B1" to="B1C1"/>')
    _ok(cross_net, rou, "--out", out)
    before = (out / "demand.csv").read_bytes()
    rou2 = _routes(tmp_path, '<flow id="f" begin="0" end="100" period="5" from="A1B1" to="B1C1"/>', "r2.rou.xml")
    _error(_import(cross_net, rou2, "--out", out), str(out), "--force")
    assert (out / "demand.csv").read_bytes() == before  # untouched
    _, demand = _ok(cross_net, rou2, "--out", out, "--force")
    assert demand.rates.tolist() == pytest.approx([0.2])
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary folder left


def test_simulate_runs_on_an_imported_folder(cross_net, tmp_path):
    rou = _routes(tmp_path, """
  <flow id="a" begin="0" end="300" vehsPerHour="300" from="A1B1" to="B1C1"/>
  <flow id="b" begin="0" end="300" vehsPerHour="300" from="B0B1" to="B1B2"/>""")
    out = tmp_path / "sc"
    _ok(cross_net, rou, "--out", out)
    for ctrl in ("hv_unsignalized", "fcfs"):
        r = runner.invoke(app, ["simulate", str(out), "--controller", ctrl, "--duration", "200", "--warmup", "50"])
        assert r.exit_code == 0, r.output
        assert "mean waiting per passage" in r.output


def test_signal_with_pedestrian_crossings(tmp_path):
    """netconvert keeps a default program at a signalized junction with crossings despite
    --tls.discard-loaded: the twin is rebuilt from plain XML without it; persons are skipped."""
    net = tmp_path / "ped.net.xml"
    subprocess.run([nets._tool("netgenerate"), "--grid", "--grid.number", "3", "--grid.length", "200",
                    "--no-turnarounds", "true", "--tls.set", "B1", "--sidewalks.guess", "true", "--crossings.guess", "true",
                    "-o", str(net)], check=True, capture_output=True)
    rou = _routes(tmp_path, """
  <flow id="f" begin="0" end="100" period="10" from="A1B1" to="B1C1"/>
  <person id="p" depart="0"><walk edges="A1B1 B1C1"/></person>""")
    out = tmp_path / "sc"
    meta, _ = _ok(net, rou, "--out", out)
    assert meta["controlled"] == ["B1"] and meta["demand_summary"]["ignored"] == {"person": 1}
    assert meta["checks"]["unsignalized_junction_types"] == {"B1": "priority"}
    sc = load_scenario(out)
    assert not sc.lane_graph("unsignalized").tl_ids.tolist()
    r = runner.invoke(app, ["simulate", str(out), "--controller", "fcfs", "--duration", "100", "--warmup", "20"])
    assert r.exit_code == 0, r.output


# --------------------------------------------------------------------------------------
# Controlled intersections
# --------------------------------------------------------------------------------------


def _midblock_routes(tmp: Path) -> Path:
    return _routes(tmp, """
  <flow id="we" begin="0" end="600" vehsPerHour="300" from="WC" to="ME"/>
  <flow id="ns" begin="0" end="600" vehsPerHour="300" from="NC" to="CS"/>""")


def test_default_controlled_leaves_out_a_mid_block_signal(midblock_net, tmp_path):
    out = tmp_path / "sc"
    meta, _ = _ok(midblock_net, _midblock_routes(tmp_path), "--out", out)
    assert meta["controlled"] == ["C"]
    assert list(meta["controlled_selection"]["left_out"]) == ["M"]
    assert "mid-block" in meta["controlled_selection"]["left_out"]["M"]
    r = runner.invoke(app, ["scenario", "info", str(out)])
    assert r.exit_code == 0, r.output
    text = " ".join(r.output.split())
    assert "left out of control: 1 signalized junctions: M (" in text


def test_controlled_given_ids_and_keywords(midblock_net, tmp_path):
    rou = _midblock_routes(tmp_path)
    meta, _ = _ok(midblock_net, rou, "--out", tmp_path / "a", "--controlled", "C,M")
    assert meta["controlled"] == ["C", "M"] and meta["controlled_selection"]["left_out"] == {}
    meta, _ = _ok(midblock_net, rou, "--out", tmp_path / "b", "--controlled", "all-signals")
    assert meta["controlled"] == ["C", "M"]
    meta, _ = _ok(midblock_net, rou, "--out", tmp_path / "c", "--controlled", "all-priority")
    assert meta["controlled"] == ["C"]  # the only junction where streams cross
    load_scenario(tmp_path / "a").validate()


def test_all_priority_on_a_net_without_signals(tmp_path):
    net = nets.cross(tmp_path, tls=False)
    rou = _routes(tmp_path, '<flow id="f" begin="0" end="100" period="10" from="A1B1" to="B1C1"/>')
    _error(_import(net, rou, "--out", tmp_path / "a"), "no intersection to control", "--controlled")
    meta, _ = _ok(net, rou, "--out", tmp_path / "b", "--controlled", "all-priority")
    # the 4-way B1 and the four T junctions on the sides of the 3 x 3 grid; not the corners,
    # where (without U-turns) the two directions of the bend do not meet
    assert sorted(meta["controlled"]) == ["A1", "B0", "B1", "B2", "C1"]
    assert meta["controlled_selection"]["signalized_junctions"] == 0


# --------------------------------------------------------------------------------------
# Errors: one line, naming the file and the element
# --------------------------------------------------------------------------------------


def test_error_net_not_sumo(cross_net, tmp_path):
    rou = _routes(tmp_path, '<flow id="f" begin="0" end="100" period="10" from="A1B1" to="B1C1"/>')
    _error(_import(rou, rou, "--out", tmp_path / "a"), "r.rou.xml", "not a SUMO network", "<routes>")
    junk = tmp_path / "junk.net.xml"
    junk.write_text("not xml at all")
    _error(_import(junk, rou, "--out", tmp_path / "a"), "junk.net.xml", "not a SUMO network")
    assert not (tmp_path / "a").exists()


def test_error_route_over_missing_edge(cross_net, tmp_path):
    rou = _routes(tmp_path, '<vehicle id="v7" depart="0"><route edges="A1B1 nowhere"/></vehicle>')
    _error(_import(cross_net, rou, "--out", tmp_path / "a"), "r.rou.xml", "<vehicle id='v7'>", "'nowhere'",
           "not in the net")
    rou = _routes(tmp_path, '<trip id="t" depart="0" from="A1B1" to="gone"/>', "t.rou.xml")
    _error(_import(cross_net, rou, "--out", tmp_path / "a"), "t.rou.xml", "<trip id='t'>", "'gone'")
    assert not (tmp_path / "a").exists()


def test_error_flow_with_no_rate(cross_net, tmp_path):
    rou = _routes(tmp_path, '<flow id="f9" begin="0" end="100" from="A1B1" to="B1C1"/>')
    _error(_import(cross_net, rou, "--out", tmp_path / "a"), "r.rou.xml", "<flow id='f9'>", "no rate")


def test_error_empty_demand(cross_net, tmp_path):
    rou = _routes(tmp_path, '<vType id="car"/>')
    _error(_import(cross_net, rou, "--out", tmp_path / "a"), "r.rou.xml", "empty demand")
    _error(_import(cross_net, "--out", tmp_path / "a"), "no route file")


def test_error_unknown_junction_id(cross_net, tmp_path):
    rou = _routes(tmp_path, '<flow id="f" begin="0" end="100" period="10" from="A1B1" to="B1C1"/>')
    _error(_import(cross_net, rou, "--out", tmp_path / "a", "--controlled", "B1,Z9"), "cross.net.xml", "'Z9'",
           "not in the net")


def test_error_undefined_route_id_and_unknown_period(cross_net, tmp_path):
    rou = _routes(tmp_path, '<vehicle id="v" depart="0" route="ghost"/>')
    _error(_import(cross_net, rou, "--out", tmp_path / "a"), "<vehicle id='v'>", "'ghost'", "not defined")
    rou = _routes(tmp_path, '<vehicle id="v" depart="3"><route edges="A1B1 B1C1"/></vehicle>', "one.rou.xml")
    _error(_import(cross_net, rou, "--out", tmp_path / "a"), "--period")
    _, demand = _ok(cross_net, rou, "--out", tmp_path / "b", "--period", "10")
    assert demand.rates.tolist() == pytest.approx([0.1])


def test_error_flow_without_end_unless_period(cross_net, tmp_path):
    rou = _routes(tmp_path, '<flow id="open" begin="0" vehsPerHour="360" from="A1B1" to="B1C1"/>')
    _error(_import(cross_net, rou, "--out", tmp_path / "a"), "<flow id='open'>", "neither end nor number", "--period")
    _, demand = _ok(cross_net, rou, "--out", tmp_path / "b", "--period", "500")  # the flow runs to the period's end
    assert demand.rates.tolist() == pytest.approx([0.1])

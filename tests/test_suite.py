"""The scenario suite : the shipped real networks load, validate and run
with the engine's invariants checked; a generated one builds and runs; `narl scenario list`
lists them all."""
from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from narl_highway.cli import app
from narl_highway.controllers import run_episode
from narl_highway.scenario import load_scenario, read_scenario_folder
from narl_highway.scenarios import suite

SHIPPED = suite.committed_names()


def test_suite_ships_at_least_four_real_networks_with_their_licence():
    assert len(SHIPPED) >= 4
    for name in SHIPPED:
        entry = suite.REAL[name]
        assert entry["committed"], f"{name} is shipped but its licence entry says it may not be"
        meta = json.loads((suite.SUITE_DIR / name / "scenario.json").read_text())
        assert meta["license"] == entry["licence"]
        assert meta["provenance"]["origin"]["files"] == entry["files"]  # sha256 of each source file
        assert (suite.SUITE_DIR / name / "LICENSE").is_file()
    # CC BY-NC-ND: no adaptation may be shared, so none is shipped
    assert not {n for n, e in suite.REAL.items() if "NoDerivatives" in e["licence"] or "nc-nd" in e["licence"]} & set(SHIPPED)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_suite_scenario_loads_by_name_and_validates(name):
    sc = load_scenario(name)
    assert sc.folder == suite.SUITE_DIR / name
    sc.validate()  # both variants compile, every route connected, every controlled id present
    assert sc.controlled and sc.demand.total_rate > 0
    assert len(sc.lane_graph("unsignalized").tl_ids) == 0  # the unsignalized twin has no signal


@pytest.mark.parametrize("controller", ["fcfs", "hv_signalized"])
@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_suite_scenario_runs_with_invariants_checked(name, controller):
    ep = run_episode(read_scenario_folder(suite.SUITE_DIR / name), controller, duration=120.0, seed=0,
                     check_invariants=True)
    assert ep.metrics["departures"] > 0


def test_generated_network_builds_imports_and_runs(tmp_path):
    folder = suite.ensure_generated("grid-3x3-rbl", cache_dir=tmp_path)
    assert folder == tmp_path / "grid-3x3-rbl"
    meta = json.loads((folder / "scenario.json").read_text())
    assert meta["suite"]["recipe"] == suite.GENERATED["grid-3x3-rbl"]
    assert meta["controlled_selection"]["rule"].startswith("all-priority")
    sc = read_scenario_folder(folder)
    sc.validate()
    assert len(sc.controlled) == 9  # every grid junction is right-before-left, none signalized
    assert suite.ensure_generated("grid-3x3-rbl", cache_dir=tmp_path) == folder  # cached: not rebuilt
    ep = run_episode(sc, "fcfs", duration=120.0, seed=0)
    assert ep.metrics["departures"] > 0
    # same recipe and seed: the same demand
    again = suite.build_generated("grid-3x3-rbl", tmp_path / "again")
    assert (again / "demand.csv").read_bytes() == (folder / "demand.csv").read_bytes()


def test_scenario_list_lists_every_scenario(monkeypatch):
    from rich.console import Console

    import narl_highway.cli as cli

    # the CLI's console takes its width when first imported: a wide one keeps each cell on one line
    monkeypatch.setattr(cli, "console", Console(width=250))
    res = CliRunner().invoke(app, ["scenario", "list"])
    assert res.exit_code == 0, res.output
    for name in ["colorado_springs", "grid-RxC", *suite.REAL, *suite.GENERATED]:
        assert name in res.output
    assert "GPL-3.0" in res.output and "CC-BY-NC-SA-3.0" in res.output and "not shipped" in res.output

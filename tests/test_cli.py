"""The `narl` command line end to end on small inputs."""
from __future__ import annotations

from typer.testing import CliRunner

from narl_highway.cli import app

runner = CliRunner()


def test_scenario_info_colorado():
    r = runner.invoke(app, ["scenario", "info", "colorado_springs"])
    assert r.exit_code == 0, r.output
    assert "controlled intersections" in r.output and "18" in r.output


def test_scenario_plot_writes_png(tmp_path):
    out = tmp_path / "map.png"
    r = runner.invoke(app, ["scenario", "plot", "grid-2x2", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_simulate_prints_metrics_table():
    r = runner.invoke(app, ["simulate", "grid-2x2", "--controller", "fcfs", "--duration", "200", "--warmup", "50"])
    assert r.exit_code == 0, r.output
    assert "mean waiting per passage" in r.output and "total time spent" in r.output


def test_unknown_scenario_and_controller_fail_cleanly():
    r = runner.invoke(app, ["scenario", "info", "atlantis"])
    assert r.exit_code == 2 and "unknown scenario" in r.output
    r = runner.invoke(app, ["simulate", "grid-1x1", "--controller", "psychic", "--duration", "10"])
    assert r.exit_code == 2 and "unknown controller" in r.output
    r = runner.invoke(app, ["simulate", "grid-1x1", "--controller", "fcfs", "--rv-rate", "1.7", "--duration", "10"])
    assert r.exit_code == 2 and "rv_rate" in r.output

"""The frontier figure from results folders, and a sweep that takes an evaluate folder's runs."""
from __future__ import annotations

from pathlib import Path

import pytest

from narl_highway.agents.evaluate import EvalArgs, evaluate
from narl_highway.agents.frontier import frontier, read_folder, read_folders
from narl_highway.agents.frontier import main as frontier_main
from narl_highway.agents.sweep import sweep


def _args(out_dir, **kw):
    return EvalArgs(**{**dict(scenario="grid-1x1", methods=("hv_signalized", "always_go"), runs=1, duration=120.0,
                              measure_last=80.0, out_dir=str(out_dir)), **kw})


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    base = tmp_path_factory.mktemp("frontier")
    evaluate(_args(base / "eval", rv_rate=0.5), progress=False)
    sweep(_args(base / "sweep"), [1.0], [30.0], progress=False, include=[str(base / "eval")])
    return base


def test_read_folder_gives_every_run_its_rv_share_and_zone(folders):
    rows = read_folder(folders / "eval")
    assert {(r["method"], r["rv_rate"], r["zone"]) for r in rows} == {("hv_signalized", 0.0, 30.0),
                                                                      ("always_go", 0.5, 30.0)}
    both = read_folders([folders / "eval", folders / "sweep"])
    assert sorted((r["method"], r["rv_rate"]) for r in both) == [("always_go", 0.5), ("always_go", 1.0),
                                                                 ("hv_signalized", 0.0)]


def test_a_sweep_does_not_make_again_the_runs_of_an_included_evaluate_folder(folders):
    own = (folders / "sweep" / "results.csv").read_text().strip().splitlines()[1:]
    assert [line.split(",")[0] for line in own] == ["always_go"]  # HV-Signalized came from the evaluate folder
    table = (folders / "sweep" / "sweep_light.md").read_text()
    assert "| HV-Signalized | 0% | 30 |" in table and "| 50% | 30 |" in table and "| 100% | 30 |" in table


def test_frontier_writes_one_png_per_backend_and_a_table(folders, tmp_path):
    r = frontier([folders / "eval", folders / "sweep"], tmp_path / "docs" / "frontier")
    assert r["pngs"] == [str(tmp_path / "docs" / "frontier_light.png")]
    assert Path(r["pngs"][0]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| light | HV-Signalized | 1 |" in r["table"] and "| light | Always-Go 100% | 1 |" in r["table"]
    assert len(r["points"]) == 3


def test_frontier_command_line_errors_are_one_line(tmp_path, capsys):
    assert frontier_main([str(tmp_path / "nowhere"), "--out", str(tmp_path / "f")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "no settings.json" in err
    assert not list(tmp_path.glob("f_*.png"))


def test_folders_of_another_engine_revision_or_window_are_refused(folders, tmp_path):
    import json
    import shutil

    other = tmp_path / "old"
    shutil.copytree(folders / "eval", other)
    settings = json.loads((other / "settings.json").read_text())
    (other / "settings.json").write_text(json.dumps({**settings, "engine_revision": settings["engine_revision"] - 1}))
    with pytest.raises(ValueError, match="other settings .*engine_revision"):
        read_folders([folders / "eval", other])

"""The RV-share / zone-length sweep and the plug-in tuner: small runs on grid-1x1."""
from __future__ import annotations

from pathlib import Path

import pytest

from narl_highway.agents.evaluate import EvalArgs
from narl_highway.agents.sweep import main as sweep_main
from narl_highway.agents.sweep import points, sweep
from narl_highway.agents.tune import parse_grid, tune, variant_label

GAP = str(Path(__file__).resolve().parents[1] / "examples" / "gap_reservation.py") + ":GapReservation"


def _args(tmp_path, **kw):
    return EvalArgs(**{**dict(scenario="grid-1x1", methods=("hv_signalized", "always_go"), runs=2, duration=120.0,
                              measure_last=80.0, out_dir=str(tmp_path / "sweep")), **kw})


def test_an_hv_baseline_runs_once_per_zone_and_rv_methods_at_every_share(tmp_path):
    pts = points(_args(tmp_path), [0.2, 1.0], [30.0, 60.0])
    assert sorted(p for p in pts if p[0] == "hv_signalized") == [("hv_signalized", 0.0, z, s)
                                                                 for z in (30.0, 60.0) for s in (0, 1)]
    assert len([p for p in pts if p[0] == "always_go"]) == 2 * 2 * 2


def test_sweep_writes_table_and_plot_resumes_and_refuses_other_settings(tmp_path):
    args = _args(tmp_path)
    r = sweep(args, [0.5, 1.0], [30.0], progress=False)
    assert "Always-Go" in r["table"] and "| 100% | 30 |" in r["table"] and Path(r["plot"]).exists()
    before = Path(r["csv"]).read_text()
    assert len(before.strip().splitlines()) == 1 + 2 + 4
    sweep(args, [0.5, 1.0], [30.0], progress=False)  # resumed: nothing to run again
    assert Path(r["csv"]).read_text() == before
    args.duration = 100.0
    with pytest.raises(ValueError, match="other settings"):
        sweep(args, [0.5], [30.0], progress=False)
    assert Path(r["csv"]).read_text() == before


def test_sweep_is_deterministic_and_the_zone_length_reaches_the_engine(tmp_path):
    a = sweep(_args(tmp_path, methods=("fcfs",), runs=1, out_dir=str(tmp_path / "a")), [0.6], [30.0, 80.0],
              reference="fcfs", progress=False)
    b = sweep(_args(tmp_path, methods=("fcfs",), runs=1, out_dir=str(tmp_path / "b")), [0.6], [30.0, 80.0],
              reference="fcfs", progress=False)
    assert Path(a["csv"]).read_text() == Path(b["csv"]).read_text()
    rows = Path(a["csv"]).read_text().strip().splitlines()[1:]
    assert rows[0].split(",")[5:] != rows[1].split(",")[5:]  # another zone length, other figures


def test_sweep_command_line_errors_are_one_line(tmp_path, capsys):
    assert sweep_main(["--scenario", "grid-1x1", "--rv-rates", "0.5,x", "--out-dir", str(tmp_path / "s")]) == 1
    assert "error: --rv-rates takes comma-separated numbers" in capsys.readouterr().err
    assert sweep_main(["--scenario", "grid-1x1", "--rv-rates", "1.5", "--out-dir", str(tmp_path / "s")]) == 1
    assert "error: --rv-rates must be in (0, 1]" in capsys.readouterr().err
    assert not (tmp_path / "s" / "results.csv").exists()


def test_parse_grid_and_labels():
    assert parse_grid("threshold=10,20;default=go") == [{"threshold": 10, "default": "go"},
                                                        {"threshold": 20, "default": "go"}]
    assert parse_grid("") == [{}]
    assert parse_grid("safe=true,False") == [{"safe": True}, {"safe": False}]
    assert variant_label("p", {"max_green": 20, "safe": True}) == "p_max_green20_safe"
    assert variant_label("gap", {"threshold": 12.5, "default": "rules"}) == "gap_threshold12.5_rules"
    with pytest.raises(ValueError, match="NAME=V1"):
        parse_grid("threshold")


def test_tune_runs_every_variant_beside_the_baselines(tmp_path):
    r = tune("grid-1x1", GAP, parse_grid("threshold=5,30"), ["always_go"], range(100, 102), str(tmp_path / "t"),
             duration=120.0, measure_last=80.0, base="gap", progress=False)
    methods = sorted({row["method"] for row in r["rows"]})
    assert methods == ["always_go", "gap_threshold30", "gap_threshold5"]
    assert "gap_threshold5 − Always-Go (60% RV) | 2 |" in r["table"] and Path(r["plot"]).exists()
    with pytest.raises(ValueError, match="unexpected keyword|threshol"):
        tune("grid-1x1", GAP, parse_grid("threshol=5"), ["always_go"], range(100, 101), str(tmp_path / "u"),
             duration=120.0, measure_last=80.0, base="gap", progress=False)


def test_a_sweep_split_over_folders_is_reported_together(tmp_path):
    a = sweep(_args(tmp_path, methods=("hv_signalized", "always_go"), runs=1, out_dir=str(tmp_path / "a")), [0.5],
              [30.0], progress=False)
    b = sweep(_args(tmp_path, methods=("hv_signalized", "always_go"), runs=1, out_dir=str(tmp_path / "b")), [1.0],
              [30.0], progress=False, include=[str(tmp_path / "a")])
    assert "| 50% | 30 |" in b["table"] and "| 100% | 30 |" in b["table"]
    assert b["table"].count("HV-Signalized |") == 1  # the reference run both made is one row
    with pytest.raises(ValueError, match="other settings"):
        sweep(_args(tmp_path, methods=("always_go",), runs=1, duration=100.0, out_dir=str(tmp_path / "c")),
              [1.0], [30.0], reference="always_go", progress=False, include=[str(tmp_path / "a")])


def test_sweep_runs_a_trained_policy_given_by_checkpoint_and_pins_its_digest(tmp_path, one_torch_thread):
    from narl_highway.agents.config import RainbowConfig
    from narl_highway.agents.rainbow import RainbowAgent
    from narl_highway.agents.train import TrainArgs, checkpoint_metadata, make_env

    targs = TrainArgs(scenario="grid-1x1", policy="narl", duration=120.0, env={"warmup": 30.0})
    env = make_env(targs)
    agent = RainbowAgent(env.obs_dim, 2, RainbowConfig(hidden_sizes=(32, 32, 32), device="cpu"), seed=0)
    ckpt = agent.save(tmp_path / "narl.pt", metadata=checkpoint_metadata(env, targs))
    env.close()
    out = tmp_path / "s"
    common = ["--scenario", "grid-1x1", "--methods", "hv_signalized,narl", "--rv-rates", "0.5,1.0", "--runs", "1",
              "--duration", "120", "--measure-last", "80", "--out-dir", str(out)]
    assert sweep_main([*common, "--checkpoint", f"narl={ckpt}"]) == 0
    rows = (out / "results.csv").read_text().strip().splitlines()[1:]
    assert sorted(r.split(",")[0] for r in rows) == ["hv_signalized", "narl", "narl"]
    assert "NARL" in (out / "sweep_light.md").read_text()
    # another checkpoint under the same name does not resume into the same folder
    agent2 = RainbowAgent(env.obs_dim, 2, RainbowConfig(hidden_sizes=(32, 32, 32), device="cpu"), seed=1)
    other = agent2.save(tmp_path / "other.pt", metadata=checkpoint_metadata(env, targs))
    assert sweep_main([*common, "--checkpoint", f"narl={other}"]) == 1
    assert sweep_main([*common, "--checkpoint", "narl"]) == 1  # not METHOD=PATH
    assert sweep_main([*common[:-2], "--out-dir", str(tmp_path / "t")]) == 1  # narl without a checkpoint
    assert not (tmp_path / "t" / "results.csv").exists()

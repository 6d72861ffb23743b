"""Partly signalized scenarios (`narl scenario keep-signals`): signals kept at some
controlled intersections run in every junction mode, RVs are asked only at the others,
and the measurement stays the source's."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

pytest.importorskip("sumolib")

from narl_highway.cli import app  # noqa: E402
from narl_highway.controllers import run_episode  # noqa: E402
from narl_highway.engine.controllers import FirstComeFirstServed  # noqa: E402
from narl_highway.network.lanegraph import SIG_OFF  # noqa: E402
from narl_highway.scenario import ScenarioError, load_scenario  # noqa: E402
from narl_highway.scenarios.keep_signals import KeepSignalsError, keep_signals  # noqa: E402
from narl_highway.simulation import make_engine  # noqa: E402

runner = CliRunner()
KEPT = 0  # grid-2x2's intersection 0 keeps its light


@pytest.fixture(scope="module")
def kept(tmp_path_factory):
    out = tmp_path_factory.mktemp("kept") / "grid-2x2-keep0"
    keep_signals("grid-2x2", str(KEPT), out)
    return out


def _links_of(engine, i):
    ctrl = engine.inter.junction_ctrl[engine.graph.link_junction]
    return np.flatnonzero(ctrl == i)


def test_signals_run_only_at_the_kept_intersection_and_rvs_are_asked_only_at_the_others(kept):
    eng = make_engine(str(kept), duration=600.0, seed=3, rv_rate=0.6, junction_mode="rv", check_invariants=True)
    ref = make_engine("grid-2x2", duration=600.0, seed=3, junction_mode="signal")
    assert eng.inter.kept_signal.tolist() == [True, False, False, False]
    kept_links = _links_of(eng, KEPT)
    other_links = np.flatnonzero((eng.inter.junction_ctrl[eng.graph.link_junction] >= 0)
                                 & ~np.isin(np.arange(eng.graph.n_links), kept_links))
    ctrl, asked, reds = FirstComeFirstServed(), np.zeros(4, int), 0
    while not eng.done:
        sig = eng.signal_states()
        # the kept light runs the source's program, in step with the signalized variant's
        assert np.array_equal(sig[kept_links], ref.signal_states()[kept_links])
        assert (sig[other_links] == SIG_OFF).all()
        reds += int((sig[kept_links] == 0).any())
        req = eng.decision_requests()
        np.add.at(asked, req["intersection"], 1)
        eng.step(*ctrl(eng)) if len(req["vehicle"]) else eng.step()  # invariants checked every step
        ref.step()
    assert reds > 0
    assert asked[KEPT] == 0 and (asked[1:] > 0).all()
    m = eng.metrics.summary()
    assert m["per_intersection_passages"][KEPT] > 0  # still measured there
    assert m["forced_commits"] >= 0 and m["passages"] > 0


def test_the_signalized_variant_and_so_the_signals_row_are_the_sources(kept):
    a = run_episode(str(kept), "hv_signalized", seed=1, duration=500.0).metrics
    b = run_episode("grid-2x2", "hv_signalized", seed=1, duration=500.0).metrics
    assert {k: a[k] for k in ("mean_waiting", "passages", "arrived", "collisions")} == \
           {k: b[k] for k in ("mean_waiting", "passages", "arrived", "collisions")}
    # without RVs the kept light still runs: HV-Unsignalized differs from the source's
    c = run_episode(str(kept), "hv_unsignalized", seed=1, duration=500.0).metrics
    d = run_episode("grid-2x2", "hv_unsignalized", seed=1, duration=500.0).metrics
    assert c["mean_waiting"] != d["mean_waiting"]


def test_the_builder_records_what_it_kept_and_checked(kept):
    meta = json.loads((kept / "scenario.json").read_text())
    src = load_scenario("grid-2x2")
    assert meta["kept_signals"] == [src.controlled[KEPT]]
    assert meta["controlled"] == list(src.controlled)
    ks = meta["keep_signals"]
    assert ks["kept_intersections"] == [KEPT] and ks["checks"]["junctions_unsignalized"] == len(src.controlled) - 1
    assert (kept / "signalized.net.xml.gz").read_bytes() == src.net_path("signalized").read_bytes()
    assert "signals kept at intersections 0 (indexes" in (kept / "README.md").read_text()


def test_a_second_build_is_byte_identical(kept, tmp_path):
    again = tmp_path / "again"
    keep_signals("grid-2x2", str(KEPT), again)
    for name in ("signalized.net.xml.gz", "unsignalized.net.xml.gz", "demand.csv"):
        assert (again / name).read_bytes() == (kept / name).read_bytes()


@pytest.mark.parametrize("at, message", [("9", "neither a controlled junction id nor an intersection index 0..3"),
                                         ("", "names no intersection"), ("nope", "'nope' is neither")])
def test_bad_intersections_are_refused_by_name(tmp_path, at, message):
    with pytest.raises(KeepSignalsError, match=message):
        keep_signals("grid-2x2", at, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_an_existing_folder_is_not_replaced_without_force(kept, tmp_path):
    out = tmp_path / "k"
    shutil.copytree(kept, out)
    before = (out / "scenario.json").read_bytes()
    with pytest.raises(KeepSignalsError, match="exists: give --force"):
        keep_signals("grid-2x2", "1", out)
    assert (out / "scenario.json").read_bytes() == before
    keep_signals("grid-2x2", "1", out, force=True)
    assert json.loads((out / "scenario.json").read_text())["keep_signals"]["kept_intersections"] == [1]


def test_a_scenario_json_that_keeps_a_light_the_net_does_not_have_is_refused(tmp_path):
    src = load_scenario("grid-2x2")
    out = tmp_path / "plain"
    shutil.copytree(src.folder, out)
    meta = json.loads((out / "scenario.json").read_text())
    meta["kept_signals"] = [src.controlled[2]]  # the plain unsignalized net has no light there
    (out / "scenario.json").write_text(json.dumps(meta))
    with pytest.raises(ScenarioError, match=r"kept signals without a traffic light in the net: \['" + src.controlled[2]):
        make_engine(str(out), duration=10.0, junction_mode="rv", rv_rate=0.5)
    meta["kept_signals"] = ["not_a_junction"]
    (out / "scenario.json").write_text(json.dumps(meta))
    with pytest.raises(ScenarioError, match="must be controlled intersections; not controlled: \\['not_a_junction'\\]"):
        make_engine(str(out), duration=10.0, junction_mode="rv", rv_rate=0.5)
    meta["kept_signals"] = "B1"
    (out / "scenario.json").write_text(json.dumps(meta))
    with pytest.raises(ScenarioError, match="'kept_signals' must be a list of controlled junction ids"):
        load_scenario(str(out))


def test_a_kept_signal_scenario_cannot_be_the_source_of_another(kept, tmp_path):
    with pytest.raises(KeepSignalsError, match="keeps signals already"):
        keep_signals(str(kept), "1", tmp_path / "x")


def test_the_cli_writes_the_folder_and_info_says_what_is_kept(tmp_path):
    out = tmp_path / "cli"
    r = runner.invoke(app, ["scenario", "keep-signals", "grid-2x2", "--at", "0,3", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "signals kept at intersections 0, 3 of 4" in " ".join(r.output.split())
    r = runner.invoke(app, ["scenario", "info", str(out)])
    assert r.exit_code == 0 and "intersections 0, 3 keep their signals" in " ".join(r.output.split())
    r = runner.invoke(app, ["scenario", "keep-signals", "grid-2x2", "--at", "7", "--out", str(tmp_path / "bad")])
    assert r.exit_code == 2 and "intersection index 0..3" in " ".join(r.output.split())
    r = runner.invoke(app, ["scenario", "keep-signals", "grid-2x2", "--at", "0", "--safety", "--out", str(tmp_path / "s")])
    assert r.exit_code == 2 and "give them with --at auto" in " ".join(r.output.split())
    assert not (tmp_path / "s").exists()


def test_sumo_runs_the_kept_light_and_asks_rvs_only_at_the_others(kept):
    pytest.importorskip("libsumo")
    eng = make_engine(str(kept), duration=300.0, seed=2, rv_rate=0.6, junction_mode="rv", backend="sumo",
                      measure_start=0.0)
    try:
        ctrl, asked = FirstComeFirstServed(), np.zeros(4, int)
        while not eng.done:
            req = eng.decision_requests()
            np.add.at(asked, req["intersection"], 1)
            eng.step(*ctrl(eng)) if len(req["vehicle"]) else eng.step()
        m = eng.metrics.summary()
    finally:
        eng.close()
    assert asked[KEPT] == 0 and asked[1:].sum() > 0
    assert m["per_intersection_passages"][KEPT] > 0


def test_evaluate_pairs_the_kept_scenario_with_the_sources_folder_seed_by_seed(kept, tmp_path):
    from narl_highway.agents.evaluate import EvalArgs, evaluate, read_rows

    common = dict(runs=2, duration=300.0, measure_last=200.0)
    src = EvalArgs(scenario="grid-2x2", methods=("hv_signalized", "always_go"), out_dir=str(tmp_path / "src"), **common)
    evaluate(src, progress=False)
    here = EvalArgs(scenario=str(kept), methods=("fcfs",), out_dir=str(tmp_path / "kept"),
                    compare_with=str(tmp_path / "src"), **common)
    table = evaluate(here, progress=False)["table"]
    assert "Against `grid-2x2`" in table and "FCFS (60% RV) − Always-Go (60% RV) on grid-2x2 | 2 |" in table
    # the pairs are this folder's fcfs minus that folder's rows, seed by seed
    mine = {r["seed"]: r["mean_waiting"] for r in read_rows(tmp_path / "kept" / "results.csv")}
    theirs = {r["seed"]: r["mean_waiting"] for r in read_rows(tmp_path / "src" / "results.csv")
              if r["method"] == "hv_signalized"}
    want = sum(mine[s] - theirs[s] for s in mine) / len(mine)
    import csv

    got = [r for r in csv.DictReader(open(tmp_path / "kept" / "paired_light.csv"))
           if r["b"] == "hv_signalized@grid-2x2" and r["metric"] == "mean_waiting"]
    assert len(got) == 1 and abs(float(got[0]["mean"]) - want) < 1e-9
    # the frontier takes both folders: the kept scenario's points are named so
    from narl_highway.agents.frontier import frontier

    fr = frontier([tmp_path / "src", tmp_path / "kept"], tmp_path / "fr")
    assert "FCFS 60%, 1 signal kept" in fr["table"] and "Always-Go 60%" in fr["table"]
    # two partly signalized versions on one plot: each point named by its set's size
    keep_signals("grid-2x2", "0,1", tmp_path / "keep01")
    evaluate(EvalArgs(scenario=str(tmp_path / "keep01"), methods=("fcfs",), out_dir=str(tmp_path / "kept01"),
                      **common), progress=False)
    fr = frontier([tmp_path / "src", tmp_path / "kept", tmp_path / "kept01"], tmp_path / "fr3")
    assert "FCFS 60%, 1 signal kept" in fr["table"] and "FCFS 60%, 2 signals kept" in fr["table"]
    unrelated = EvalArgs(scenario="grid-1x1", methods=("hv_signalized",), out_dir=str(tmp_path / "g11"), **common)
    evaluate(unrelated, progress=False)
    with pytest.raises(ValueError, match="partly signalized version"):
        frontier([tmp_path / "src", tmp_path / "g11"], tmp_path / "fr2")
    other = EvalArgs(scenario=str(kept), methods=("fcfs",), out_dir=str(tmp_path / "kept2"),
                     compare_with=str(tmp_path / "src"), **{**common, "duration": 400.0})
    with pytest.raises(ValueError, match=r"made with other settings \(duration\)"):
        evaluate(other, progress=False)
    with pytest.raises(ValueError, match="no settings.json there"):
        evaluate(EvalArgs(scenario=str(kept), methods=("fcfs",), out_dir=str(tmp_path / "k3"),
                          compare_with=str(tmp_path), **common), progress=False)
    # light rows of another engine revision are not this engine's (SUMO rows since the SUMO
    # backend last changed would be: results_folder.same_backend_revision)
    import json

    settings = json.loads((tmp_path / "src" / "settings.json").read_text())
    settings["engine_revision"] -= 1
    (tmp_path / "src" / "settings.json").write_text(json.dumps(settings))
    with pytest.raises(ValueError, match=r"other settings \(engine revision"):
        evaluate(EvalArgs(scenario=str(kept), methods=("fcfs",), out_dir=str(tmp_path / "k4"),
                          compare_with=str(tmp_path / "src"), **common), progress=False)


def test_the_automatic_rule_keeps_a_saturated_junction_and_records_its_trace(tmp_path, monkeypatch):
    """The greedy rule on a stand-in for the simulations (its figures per kept set are
    given), so that the test checks the rule, not the traffic."""
    from narl_highway.scenarios import choose_signals as cs

    n, seen, queue_of_two = 4, [], [10.0]
    def fake(scenario, controller, seeds, measure_start, **opts):
        seen.append(opts)
        kept = json.loads((Path(scenario) / "scenario.json").read_text()).get("kept_signals", []) \
            if isinstance(scenario, str) and Path(scenario).is_dir() else []
        src = load_scenario("grid-2x2")
        idx = sorted(src.controlled.index(j) for j in kept)
        if controller == "hv_signalized":
            return dict(mean_waiting=20.0, passages=1000.0, arrived=300.0, insertion_queue=10.0, total_time_spent_h=50.0,
                        collisions=1.0, per_intersection_passages=[250.0] * n, per_intersection_waiting=[20.0] * n)
        # intersection 1 starves without its signal; keeping it alone still loses passages at 2
        waits = [5.0, 30.0, 10.0, 5.0]
        passes = {(): [250, 150, 200, 250], (1,): [250, 250, 220, 250], (1, 2): [250, 250, 250, 260],
                  (2,): [250, 150, 250, 250]}[tuple(idx)]
        return dict(mean_waiting=15.0 + len(idx), passages=float(sum(passes)), arrived=300.0,
                    insertion_queue=queue_of_two[0] if len(idx) == 2 else 50.0, total_time_spent_h=45.0, collisions=1.0,
                    per_intersection_passages=[float(p) for p in passes], per_intersection_waiting=waits)

    monkeypatch.setattr(cs, "_runs", fake)
    got = cs.choose_kept_signals("grid-2x2", "fcfs", (100,), demand_scale=1.5)
    assert got["kept"] == [1, 2] and got["holds"]
    assert all(o == {"backend": "light", "demand_scale": 1.5, "workers": 1, "duration": 1500.0} for o in seen)
    assert "demand x1.5" in got["rule"] and got["demand_scale"] == 1.5
    # pass 1 keeps 1 (its waiting), pass 2 adds 2 (its deficit), pass 3 tries without each
    assert [t["kept"] for t in got["trace"]] == [[], [1], [1, 2], [1], [2]]
    assert "largest passage deficit against the signals at 2" in got["trace"][2]["why"]
    assert got["trace"][3]["holds"] is False and got["trace"][4]["why"] == "pass 3: without 1"
    # pass 3's first trial is pass 1's set: taken from the first measurement, not run again
    assert got["trace"][3]["why"].endswith("(measured before)") and len(seen) == 2 + 3
    # a queue 2 longer than the signals' is within the tolerance; --strict does not take it
    queue_of_two[0] = 12.0
    assert cs.choose_kept_signals("grid-2x2", "fcfs", (100,))["holds"]
    strict = cs.choose_kept_signals("grid-2x2", "fcfs", (100,), strict=True)
    assert strict["kept"] == [1, 2] and not strict["holds"] and strict["strict"]
    assert "insertion queue <= 1 x)" in strict["rule"] and strict["criterion"].startswith("passages >= 1 x")


def test_the_safety_pass_drops_a_signal_that_makes_collisions_if_waiting_stays_below_the_signals(monkeypatch):
    """Pass 4 (``safety``) on a stand-in for the simulations: signal 2 is needed for nothing
    but waiting, and the kept set collides 4 times as often with it; without it the
    controller still holds the throughput and waits less than the signals."""
    from narl_highway.scenarios import choose_signals as cs

    n, waiting_without_2 = 4, [19.0]
    def fake(scenario, controller, seeds, measure_start, **opts):
        kept = json.loads((Path(scenario) / "scenario.json").read_text()).get("kept_signals", []) \
            if isinstance(scenario, str) and Path(scenario).is_dir() else []
        src = load_scenario("grid-2x2")
        idx = tuple(sorted(src.controlled.index(j) for j in kept))
        if controller == "hv_signalized":
            return dict(mean_waiting=20.0, passages=1000.0, arrived=300.0, insertion_queue=10.0, total_time_spent_h=50.0,
                        collisions=2.0, per_intersection_passages=[250.0] * n, per_intersection_waiting=[20.0] * n)
        waits = [5.0, 30.0, 25.0, 5.0]  # pass 1 keeps 1 and 2
        passes = {(): [250, 150, 200, 250], (1,): [250, 250, 250, 250], (2,): [250, 150, 250, 250],
                  (1, 2): [250, 250, 250, 250]}[idx]
        wait = {(): 15.0, (1,): waiting_without_2[0], (2,): 16.0, (1, 2): 17.0}[idx]
        return dict(mean_waiting=wait, passages=float(sum(passes)), arrived=300.0, insertion_queue=10.0,
                    total_time_spent_h=45.0, collisions={(1, 2): 4.0}.get(idx, 1.0),
                    per_intersection_passages=[float(p) for p in passes], per_intersection_waiting=waits)

    monkeypatch.setattr(cs, "_runs", fake)
    plain = cs.choose_kept_signals("grid-2x2", "fcfs", (100,))
    assert plain["kept"] == [1, 2] and not plain["safety"]  # pass 3: without 2 it waits more
    safe = cs.choose_kept_signals("grid-2x2", "fcfs", (100,), safety=True)
    assert safe["kept"] == [1] and safe["holds"] and safe["safety"] and "collisions" in safe["rule"]
    assert safe["trace"][-1]["why"].startswith("pass 4 (safety): without 2")
    # not if the controller would then wait more than the signals
    waiting_without_2[0] = 21.0
    assert cs.choose_kept_signals("grid-2x2", "fcfs", (100,), safety=True)["kept"] == [1, 2]


def test_the_rule_runs_pooled_over_seeds_in_either_backend_at_the_demand_given():
    """``_runs`` (the rule's one measurement): the light figures pooled over seeds equal the
    runs' own; a SUMO run (in a spawned process) gives the same figures' kinds; a higher
    demand scale inserts more vehicles; bad options are refused by name."""
    from narl_highway.controllers import run_episode
    from narl_highway.scenarios import choose_signals as cs

    one = dict(duration=300.0, measure_start=100.0)
    a, b = (run_episode("grid-2x2", "fcfs", seed=s, **one).metrics for s in (100, 101))
    got = cs._runs("grid-2x2", "fcfs", (100, 101), 100.0, duration=300.0)
    assert got["passages"] == (a["passages"] + b["passages"]) / 2
    assert got["insertion_queue"] == (a["insertion_queue"] + b["insertion_queue"]) / 2
    assert got["per_intersection_passages"] == [(x + y) / 2 for x, y in zip(a["per_intersection_passages"],
                                                                            b["per_intersection_passages"])]
    more = cs._runs("grid-2x2", "fcfs", (100, 101), 100.0, duration=300.0, demand_scale=2.0, workers=2)
    assert more["passages"] > got["passages"]
    if _has_libsumo():
        sumo = cs._runs("grid-2x2", "fcfs", (100,), 100.0, backend="sumo", duration=300.0)
        assert set(sumo) == set(got) and sumo["passages"] > 0.8 * a["passages"]
    with pytest.raises(ValueError, match="backend must be 'light' or 'sumo'"):
        cs.choose_kept_signals("grid-2x2", "fcfs", (100,), backend="carla")
    with pytest.raises(ValueError, match="demand scale must be > 0"):
        cs.choose_kept_signals("grid-2x2", "fcfs", (100,), demand_scale=0)
    with pytest.raises(ValueError, match="at least one seed"):
        cs.choose_kept_signals("grid-2x2", "fcfs", ())


def _has_libsumo() -> bool:
    import importlib.util

    return importlib.util.find_spec("libsumo") is not None


def test_auto_that_keeps_nothing_says_so_and_writes_nothing(tmp_path, monkeypatch):
    from narl_highway.scenarios import choose_signals as cs

    asked = []
    monkeypatch.setattr(cs, "choose_kept_signals",
                        lambda *a, **k: asked.append(k) or {"kept": [], "rule": "the rule", "trace": []})
    out = tmp_path / "auto"
    r = runner.invoke(app, ["scenario", "keep-signals", "grid-2x2", "--at", "auto", "--out", str(out),
                            "--backend", "sumo", "--demand-scale", "1.5", "--workers", "2"])
    assert r.exit_code == 2 and "keeps no signal" in " ".join(r.output.split())
    assert not out.exists()
    assert {k: asked[0][k] for k in ("backend", "demand_scale", "workers", "strict")} == {
        "backend": "sumo", "demand_scale": 1.5, "workers": 2, "strict": False}
    r = runner.invoke(app, ["scenario", "keep-signals", "grid-2x2", "--at", "auto", "--out", str(out), "--workers", "0"])
    assert r.exit_code == 2 and "--workers must be >= 1" in " ".join(r.output.split())
    sig = dict(mean_waiting=9.0, passages=100.0, insertion_queue=1.0, total_time_spent_h=5.0)
    monkeypatch.setattr(cs, "choose_kept_signals", lambda *a, **k: {
        "kept": [1], "holds": False, "rule": "the rule", "criterion": "passages >= 1 x", "signals": sig,
        "trace": [{"kept": [1], **sig, "passages": 80.0, "holds": False, "why": "pass 1"}]})
    r = runner.invoke(app, ["scenario", "keep-signals", "grid-2x2", "--at", "auto", "--out", str(out)])
    text = " ".join(r.output.split())
    assert r.exit_code == 0 and "does not hold the signals' throughput (passages >= 1 x)" in text
    assert "signals kept at intersections 1" in text
    assert "| 1 | 9.00 | 80 |" in (out / "README.md").read_text()
    r = runner.invoke(app, ["scenario", "keep-signals", "grid-2x2", "--at", "auto", "--seeds", "1,x", "--out", str(tmp_path / "other")])
    assert r.exit_code == 2 and "--seeds must be comma-separated integers" in " ".join(r.output.split())


def test_the_builder_check_refuses_a_net_whose_edges_or_connections_are_not_the_sources(kept):
    from narl_highway.scenarios._tools import read_net_tables
    from narl_highway.scenarios.keep_signals import _check

    src = load_scenario("grid-2x2")
    sig, uns = src.net_path("signalized"), src.net_path("unsignalized")
    tables = [read_net_tables(p) for p in (sig, uns, kept / "unsignalized.net.xml.gz")]
    kept_ids, dropped = [src.controlled[KEPT]], list(src.controlled[1:])
    assert _check(*tables, kept_ids, dropped, "here", sig, kept / "unsignalized.net.xml.gz")["junctions_unsignalized"] == 3
    other = load_scenario("grid-3x3").net_path("signalized")
    with pytest.raises(KeepSignalsError, match="edge ids differ from the signalized source's"):
        _check(*tables, kept_ids, dropped, "here", sig, other)

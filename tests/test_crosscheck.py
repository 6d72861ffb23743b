"""``narl validate`` (validation/crosscheck.py): the quick variant end to end, resume, a failed
SUMO point, bad input, and the agreement metrics on hand-made numbers."""
from __future__ import annotations

import math
import os

import numpy as np
import pytest

pytest.importorskip("libsumo")

from typer.testing import CliRunner  # noqa: E402

from narl_highway.cli import app  # noqa: E402
from narl_highway.validation import crosscheck as cc  # noqa: E402
from narl_highway.validation.sumo_runtime import SumoUnavailableError  # noqa: E402

AGREEMENT_WORDS = ("Spearman", "Kendall tau", "ratio light/SUMO", "Pearson r of per-intersection waiting",
                   "Throughput ratio", "Wall-clock ratio")


def failing_sumo_runner(**kw):
    """run_point, except that SUMO at scale 0.5 raises and SUMO at scale 1.0 kills its process."""
    if kw["backend"] == "sumo" and kw["scale"] == 0.5:
        raise RuntimeError("injected SUMO failure")
    if kw["backend"] == "sumo" and kw["scale"] == 1.0:
        os._exit(7)  # a crash: no answer, no traceback
    return cc.run_point(**kw)


def test_quick_end_to_end_then_resume_runs_nothing(tmp_path):
    out = tmp_path / "v"
    args = cc.resolve_args(quick=True, out_dir=str(out))
    assert args.scenario == "grid-2x2" and args.duration == 300.0 and args.measure_last == 200.0
    r = cc.run_validation(args, progress=False)
    assert r["executed"] == 8 and r["failed"] == [] and r["complete"]
    for name in ("results.csv", "report.md", "waiting.png", "per_intersection.png"):
        assert (out / name).stat().st_size > 0
    text = (out / "report.md").read_text()
    assert "INCOMPLETE" not in text and "## Agreement targets" in text
    for word in AGREEMENT_WORDS:
        assert word in text, word
    rows = cc.read_rows(out / "results.csv")
    assert len(rows) == 8 and all(row["status"] == "ok" for row in rows)
    assert {(row["controller"], row["scale"], row["backend"]) for row in rows} == {
        (c, s, b) for c in ("hv_signalized", "fcfs") for s in (0.5, 1.0) for b in ("light", "sumo")}
    for row in rows:
        assert row["passages"] > 0 and math.isfinite(row["mean_waiting"]) and row["wall_s"] > 0
        assert len(row["per_intersection_waiting"].split()) == 4
        if row["backend"] == "sumo":
            assert row["sumo_version"].startswith("1.") and row["teleports"] >= 0
    ag = r["agreement"]
    assert len(ag["points"]) == 4 and -1 <= ag["spearman"]["mean_waiting"] <= 1
    assert ag["throughput_ratio"] > 0 and ag["wall_ratio"] > 0
    before = (out / "results.csv").read_bytes()
    again = cc.run_validation(args, progress=False)
    assert again["executed"] == 0 and again["complete"]
    assert (out / "results.csv").read_bytes() == before
    # results of another engine revision are never resumed into the table
    import json
    settings = json.loads((out / "settings.json").read_text())
    (out / "settings.json").write_text(json.dumps({**settings, "engine_revision": 1}))
    with pytest.raises(ValueError, match="other settings.*engine_revision"):
        cc.run_validation(args, progress=False)
    (out / "settings.json").write_text(json.dumps(settings))
    assert (out / "results.csv").read_bytes() == before
    # the CLI on the same folder: resumes, runs nothing, reports the metrics
    res = CliRunner().invoke(app, ["validate", "--quick", "--out-dir", str(out)])
    assert res.exit_code == 0, res.output
    assert "0 runs made now" in res.output and "Spearman" in res.output
    assert (out / "results.csv").read_bytes() == before


def test_failed_sumo_points_give_an_incomplete_report_then_are_retried(tmp_path):
    out = tmp_path / "v"
    args = cc.resolve_args(quick=True, controllers=["fcfs"], out_dir=str(out))
    r = cc.run_validation(args, progress=False, runner=failing_sumo_runner)
    assert r["executed"] == 4 and not r["complete"]
    assert {label for label, _ in r["failed"]} == {"fcfs x0.5 seed 0 sumo", "fcfs x1 seed 0 sumo"}
    text = (out / "report.md").read_text()
    assert text.startswith("# INCOMPLETE") and "2 of 4 runs are missing" in text
    assert "FCFS, x0.5, seed 0, sumo" in text and "injected SUMO failure" in text
    assert "FCFS, x1, seed 0, sumo" in text and "exited with code 7" in text
    assert "## Agreement targets" not in text  # no verdict on partial data
    rows = cc.read_rows(out / "results.csv")
    assert sorted(row["status"] for row in rows) == ["failed", "failed", "ok", "ok"]
    assert (out / "waiting.png").exists()
    # a rerun retries only the failed points
    r2 = cc.run_validation(args, progress=False)
    assert r2["executed"] == 2 and r2["complete"]
    assert not (out / "report.md").read_text().startswith("# INCOMPLETE")
    assert len(cc.read_rows(out / "results.csv")) == 4


def test_cli_reports_incomplete_as_an_error(tmp_path, monkeypatch):
    out = tmp_path / "v"
    args = cc.resolve_args(quick=True, controllers=["fcfs"], scales=[0.5], out_dir=str(out))
    cc.run_validation(args, progress=False, runner=failing_sumo_runner)
    # the light point is done; the SUMO point is retried by the CLI and fails again
    monkeypatch.setattr(cc, "run_point", failing_sumo_runner)
    res = CliRunner().invoke(app, ["validate", "--quick", "--controllers", "fcfs", "--scales", "0.5",
                                   "--out-dir", str(out)])
    assert res.exit_code == 2
    assert "INCOMPLETE" in res.output and "injected SUMO failure" in res.output


def test_sumo_missing_is_a_clear_error_before_any_work(tmp_path, monkeypatch):
    from narl_highway.validation import sumo_runtime

    def broken(*a, **k):
        raise SumoUnavailableError("libsumo cannot be imported (test)")

    monkeypatch.setattr(sumo_runtime, "check_sumo", broken)
    res = CliRunner().invoke(app, ["validate", "--quick", "--out-dir", str(tmp_path / "v")])
    assert res.exit_code == 2
    assert "SUMO" in res.output and "libsumo cannot be imported" in res.output
    assert not (tmp_path / "v").exists()
    with pytest.raises(SumoUnavailableError):
        cc.run_validation(cc.resolve_args(quick=True, out_dir=str(tmp_path / "w")), progress=False)
    assert not (tmp_path / "w").exists()


def test_bad_arguments_are_clear_errors(tmp_path):
    run = CliRunner().invoke
    res = run(app, ["validate", "--quick", "--controllers", "fcfs,magic", "--out-dir", str(tmp_path / "v")])
    assert res.exit_code == 2 and "unknown controller 'magic'" in res.output
    res = run(app, ["validate", "--quick", "--scales", "0.5,big", "--out-dir", str(tmp_path / "v")])
    assert res.exit_code == 2 and "--scales" in res.output
    res = run(app, ["validate", "--quick", "--checkpoint", "narl", "--out-dir", str(tmp_path / "v")])
    assert res.exit_code == 2 and "METHOD=PATH" in res.output
    res = run(app, ["validate", "--quick", "--checkpoint", f"narl={tmp_path / 'none.pt'}", "--out-dir", str(tmp_path / "v")])
    assert res.exit_code == 2 and "not found" in res.output
    res = run(app, ["validate", "--quick", "--scenario", "nowhere", "--out-dir", str(tmp_path / "v")])
    assert res.exit_code == 2 and "unknown scenario" in res.output
    assert not (tmp_path / "v").exists()
    with pytest.raises(ValueError, match="measure_last"):
        cc.resolve_args(quick=True, measure_last=400.0).validate()


def test_checkpoint_for_another_scenario_is_refused_and_a_fitting_one_runs(tmp_path, one_torch_thread):
    from narl_highway.agents.config import RainbowConfig
    from narl_highway.agents.rainbow import RainbowAgent
    from narl_highway.agents.train import TrainArgs, checkpoint_metadata, make_env

    # an untrained policy saved as train() saves it (its observation layout and scenario in the metadata)
    targs = TrainArgs(scenario="grid-1x1", policy="narl", duration=120.0, env={"warmup": 30.0})
    env = make_env(targs)
    agent = RainbowAgent(env.obs_dim, 2, RainbowConfig(hidden_sizes=(32, 32, 32), device="cpu"), seed=0)
    agent.save(tmp_path / "narl" / "checkpoint.pt", metadata=checkpoint_metadata(env, targs))
    env.close()
    ckpt = str(tmp_path / "narl" / "checkpoint.pt")
    res = CliRunner().invoke(app, ["validate", "--quick", "--checkpoint", f"narl={ckpt}", "--out-dir", str(tmp_path / "v")])
    assert res.exit_code == 2 and "trained with" in res.output and "grid-1x1" in res.output
    assert not (tmp_path / "v").exists()
    # on its own scenario the policy runs on both backends (SUMO through the env in a spawned process)
    args = cc.resolve_args(quick=True, scenario="grid-1x1", controllers=[], scales=[1.0], checkpoints={"narl": ckpt},
                           duration=120.0, measure_last=90.0, out_dir=str(tmp_path / "p"))
    r = cc.run_validation(args, progress=False)
    assert r["executed"] == 2 and r["complete"], r["failed"]
    rows = cc.read_rows(tmp_path / "p" / "results.csv")
    assert {row["controller"] for row in rows} == {"narl"} and all(row["checkpoint"] == ckpt for row in rows)
    assert "NARL" in (tmp_path / "p" / "report.md").read_text()


# -- agreement metrics on hand-made numbers -----------------------------------------------------
def test_rank_correlations_known_values():
    assert cc.spearman([1, 2, 3, 4], [1, 3, 2, 4]) == pytest.approx(0.8)  # 1 - 6 * 2 / (4 * 15)
    assert cc.spearman([1, 2, 3, 4, 5], [5, 6, 7, 8, 7]) == pytest.approx(0.8207826816681233)  # scipy's docs
    assert cc.spearman([1, 2, 3], [30, 20, 10]) == pytest.approx(-1.0)
    assert cc.kendall([1, 2, 3], [1, 3, 2]) == pytest.approx(1 / 3)  # 2 concordant, 1 discordant pair
    assert cc.kendall([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    assert cc.pearson([1, 2, 3], [2, 4, 6]) == pytest.approx(1.0)
    # non-finite pairs are dropped; undefined correlations are NaN, not an exception
    assert cc.spearman([1, 2, np.nan, 3], [1, 2, 5, 3]) == pytest.approx(1.0)
    assert math.isnan(cc.spearman([1], [1])) and math.isnan(cc.kendall([1, 1], [1, 2]))


def _cell(light_w, sumo_w, light_arr=100.0, sumo_arr=100.0, pi_l=(1.0, 2.0), pi_s=(1.0, 2.0)):
    def d(w, arr, pi, wall):
        return {"n": 1, "mean_waiting": w, "std_waiting": 0.0, "passages": 10 * arr, "arrived": arr,
                "total_time_spent_h": w, "wall_s": wall, "pi_waiting": np.array(pi), "pi_passages": np.ones(len(pi))}
    return {"light": d(light_w, light_arr, pi_l, 1.0), "sumo": d(sumo_w, sumo_arr, pi_s, 10.0)}


def test_agreement_metrics_and_targets_on_hand_made_points():
    methods, scales = ("hv_signalized", "fcfs", "always_go"), (0.5, 1.0)
    agg = {("hv_signalized", 0.5): _cell(10, 9), ("fcfs", 0.5): _cell(5, 6), ("always_go", 0.5): _cell(20, 18),
           ("hv_signalized", 1.0): _cell(15, 12, light_arr=50), ("fcfs", 1.0): _cell(8, 9), ("always_go", 1.0): _cell(30, 25)}
    ag = cc.agreement(agg, methods, scales)
    light = [10, 5, 20, 15, 8, 30]
    sumo = [9, 6, 18, 12, 9, 25]
    from scipy import stats

    assert ag["spearman"]["mean_waiting"] == pytest.approx(stats.spearmanr(light, sumo).statistic)
    assert ag["kendall"][0.5]["mean_waiting"] == pytest.approx(1.0)
    assert ag["ranking_same"] == {0.5: True, 1.0: True} and ag["targets"]["ranking"]
    assert ag["ratio"][("hv_signalized", 1.0)]["mean_waiting"] == pytest.approx(1.25)
    assert ag["throughput_ratio"] == pytest.approx(550 / 600)
    assert ag["wall_ratio"] == pytest.approx(0.1)
    assert ag["pearson_per_intersection"] == pytest.approx(1.0)
    assert ag["targets"]["spearman"] and ag["targets"]["hv_factor"]
    # an HV-only point off by more than 1.5x, and a swapped ranking at one scale
    agg[("hv_signalized", 1.0)] = _cell(15, 9.5)
    agg[("fcfs", 1.0)] = _cell(8, 28)
    ag = cc.agreement(agg, methods, scales)
    assert ag["hv_factors"][("hv_signalized", 1.0)] == pytest.approx(15 / 9.5)
    assert not ag["targets"]["hv_factor"]
    assert ag["ranking_same"] == {0.5: True, 1.0: False} and not ag["targets"]["ranking"]
    assert ag["kendall"][1.0]["mean_waiting"] == pytest.approx(-1 / 3)


def test_csv_round_trip_keeps_keys_and_numbers(tmp_path):
    args = cc.resolve_args(quick=True)
    row = {k: v for k, v in zip(cc.KEY_COLUMNS, args.key("fcfs", 0.5, 0, "sumo"))}
    row.update({k: 0.1 * i for i, k in enumerate(cc.METRIC_COLUMNS)}, status="ok", error="", sumo_version="1.28.0",
               wall_s=1.25, wall_total_s=2.5, finished_at="now", per_intersection_waiting="1.0 nan",
               per_intersection_passages="3 0")
    row["mean_waiting"] = math.nan
    cc.write_rows(tmp_path / "r.csv", [row])
    back = cc.read_rows(tmp_path / "r.csv")[0]
    assert cc.row_key(back) == args.key("fcfs", 0.5, 0, "sumo")
    assert math.isnan(back["mean_waiting"]) and back["passages"] == row["passages"]


def test_controller_pairs_separate_near_ties_from_disagreement():
    args = cc.resolve_args(quick=True, seeds=(0, 1, 2), scales=(1.0,),
                           controllers=("hv_signalized", "fcfs", "always_go"))
    waits = {  # (controller, backend): waiting per seed
        ("hv_signalized", "light"): (20, 21, 22), ("hv_signalized", "sumo"): (19, 19.5, 20),
        ("fcfs", "light"): (10, 12, 11), ("fcfs", "sumo"): (13, 11, 12),
        ("always_go", "light"): (11, 13, 12.5), ("always_go", "sumo"): (12, 12, 12.3),
    }
    rows = []
    for (c, b), ws in waits.items():
        for seed, w in zip(args.seeds, ws):
            row = dict(zip(cc.KEY_COLUMNS, args.key(c, 1.0, seed, b)))
            row.update(status="ok", mean_waiting=float(w))
            rows.append(row)
    pairs = {(p["a"], p["b"]): p for p in cc.controller_pairs(rows, args)[1.0]}
    # FCFS - always-Go in the light engine: -1, -1, -1.5 s per seed; t(0.975, 2) = 4.3027
    p = pairs[("fcfs", "always_go")]
    d = np.array([-1.0, -1.0, -1.5])
    assert p["light"]["n"] == 3 and p["light"]["mean"] == pytest.approx(d.mean())
    assert p["light"]["half"] == pytest.approx(4.302653 * d.std(ddof=1) / np.sqrt(3), rel=1e-5)
    assert p["light"]["order"] == "<"  # -1.17 +- 0.72: ordered
    assert p["sumo"]["order"] == "tie"  # +1, -1, -0.3: the interval holds 0
    assert pairs[("hv_signalized", "fcfs")]["light"]["order"] == ">"
    assert pairs[("hv_signalized", "fcfs")]["sumo"]["order"] == ">"
    g = cc.pair_summary(list(pairs.values()))
    assert {(q["a"], q["b"]) for q in g["agree"]} == {("hv_signalized", "fcfs"), ("hv_signalized", "always_go")}
    assert [(q["a"], q["b"]) for q in g["one_sided"]] == [("fcfs", "always_go")]
    assert g["disagree"] == [] and g["tied"] == []
    # the backends ordering a pair opposite ways is a disagreement
    flipped = [dict(r, mean_waiting=5.0) if (r["controller"] == "hv_signalized" and r["backend"] == "sumo") else r
               for r in rows]
    g = cc.pair_summary(cc.controller_pairs(flipped, args)[1.0])
    assert ("hv_signalized", "fcfs") in {(q["a"], q["b"]) for q in g["disagree"]}
    # a missing run voids the pair in that backend rather than shrinking it to fewer seeds
    rows = [r for r in rows if not (r["controller"] == "fcfs" and r["backend"] == "sumo" and r["seed"] == 1)]
    p = {(q["a"], q["b"]): q for q in cc.controller_pairs(rows, args)[1.0]}[("fcfs", "always_go")]
    assert p["sumo"]["order"] is None and p["light"]["order"] == "<"
    assert all(q is not p for ps in cc.pair_summary([p]).values() for q in ps)


def test_seed_set_reproducibility_measures_the_noise_floor_of_the_targets():
    seeds = tuple(range(6))
    args = cc.resolve_args(quick=True, seeds=seeds, scales=(0.5, 1.0), controllers=("hv_signalized", "fcfs"))
    # x0.5: FCFS 5 s faster in every seed of both backends; x1: a tie that flips with the seed in SUMO
    noise = {0: (0.4, -0.4, 0.3, -0.3, 0.2, -0.2), 1: (-0.4, 0.4, -0.3, 0.3, -0.2, 0.2)}
    rows = []
    for b in ("light", "sumo"):
        for c, base in (("hv_signalized", 20.0), ("fcfs", 15.0)):
            for s in seeds:
                for sc in (0.5, 1.0):
                    w = base if sc == 0.5 else 18.0 + (noise[c == "fcfs"][s] if b == "sumo" else (c == "fcfs") * -1.0)
                    row = dict(zip(cc.KEY_COLUMNS, args.key(c, sc, s, b)))
                    row.update(status="ok", mean_waiting=float(w))
                    rows.append(row)
    rep = cc.seed_set_reproducibility(rows, args)
    assert rep["size"] == 3 and rep["sumo"]["n"] == rep["light"]["n"] == 10  # C(6,3) = 20 sets, 10 disjoint pairs
    assert rep["light"]["same_ranking"] == {0.5: 1.0, 1.0: 1.0}
    assert rep["sumo"]["same_ranking"][0.5] == 1.0
    # SUMO at x1: HV-Signalized - FCFS is 0.8, -0.8, 0.6, -0.6, 0.4, -0.4 by seed; a set of three
    # seeds orders the pair by the sign of its sum, and a disjoint set has the opposite sum
    assert rep["sumo"]["same_ranking"][1.0] == 0.0 and rep["sumo"]["same_ranking_all"] == 0.0
    assert rep["light_vs_sumo"]["n"] == 20 and rep["light_vs_sumo"]["same_ranking"][1.0] == 0.5
    # too few seeds, or a missing run: no estimate rather than one from fewer seeds
    assert cc.seed_set_reproducibility(rows, cc.resolve_args(quick=True, seeds=seeds[:5], scales=(0.5, 1.0),
                                                             controllers=("hv_signalized", "fcfs"))) is None
    assert cc.seed_set_reproducibility(rows[1:], args) is None


def test_disjoint_set_pairs_enumerate_or_draw_the_same_every_call():
    every = cc.disjoint_set_pairs(6, 3, max_pairs=100)
    assert len(every) == 10 == len(set(every))  # C(6,3) / 2: each set with its complement, once
    drawn = cc.disjoint_set_pairs(10, 3, max_pairs=7)  # 2,100 pairs exist: 7 drawn
    assert drawn == cc.disjoint_set_pairs(10, 3, max_pairs=7) and len(drawn) == 7
    for a, b in every + drawn:
        assert len(a) == len(b) == 3 and not set(a) & set(b) and list(a) == sorted(a)


def test_controller_pairs_with_the_same_difference_in_every_seed_is_ordered():
    # a zero-width interval (scipy warns of precision loss there): ordered, half-width 0
    args = cc.resolve_args(quick=True, seeds=(0, 1, 2), scales=(1.0,), controllers=("hv_signalized", "fcfs"))
    rows = []
    for c, base in (("hv_signalized", 20.0), ("fcfs", 19.0)):
        for b in ("light", "sumo"):
            for seed in args.seeds:
                row = dict(zip(cc.KEY_COLUMNS, args.key(c, 1.0, seed, b)))
                row.update(status="ok", mean_waiting=base + seed)
                rows.append(row)
    (p,) = cc.controller_pairs(rows, args)[1.0]
    for b in ("light", "sumo"):
        assert p[b] == {"n": 3, "mean": 1.0, "half": 0.0, "order": ">"}


def test_light_options_change_only_the_light_rows_and_sumo_rows_are_reused(tmp_path):
    # a right-of-way rule is judged against SUMO rows made once: the folder made with
    # --light-option takes the base folder's SUMO rows (no SUMO run), its light rows are the
    # rule's, the report names the rule, and the folder refuses to resume under another one
    base = tmp_path / "base"
    small = dict(quick=True, controllers=["hv_unsignalized"], scales=[1.0])
    cc.run_validation(cc.resolve_args(out_dir=str(base), **small), progress=False)
    calls = []

    def counting(**kw):
        calls.append((kw["backend"], kw.get("light_options")))
        return cc.run_point(**kw)

    rule = {"foe_visibility": 9.0}
    args = cc.resolve_args(out_dir=str(tmp_path / "fv"), light_options=rule, sumo_rows_from=str(base), **small)
    r = cc.run_validation(args, progress=False, runner=counting)
    assert r["complete"] and calls == [("light", rule)]
    old = {row["backend"]: row for row in cc.read_rows(base / "results.csv")}
    new = {row["backend"]: row for row in cc.read_rows(tmp_path / "fv" / "results.csv")}
    assert new["sumo"]["mean_waiting"] == old["sumo"]["mean_waiting"]
    assert new["sumo"]["passages"] == old["sumo"]["passages"]
    assert new["light"]["mean_waiting"] != old["light"]["mean_waiting"]  # the rule moved the light run
    assert "`foe_visibility=9.0`" in (tmp_path / "fv" / "report.md").read_text()
    assert "Light engine options" not in (base / "report.md").read_text()
    with pytest.raises(ValueError, match="light_options"):
        cc.run_validation(cc.resolve_args(out_dir=str(tmp_path / "fv"), **small), progress=False)
    # a folder from before the setting existed resumes under the defaults
    import json

    settings = json.loads((base / "settings.json").read_text())
    del settings["light_options"]
    (base / "settings.json").write_text(json.dumps(settings))
    assert cc.run_validation(cc.resolve_args(out_dir=str(base), **small), progress=False)["executed"] == 0
    # SUMO rows made since the SUMO backend last changed are this backend's, even on an
    # older engine revision (one that changed the light engine only); older ones are not
    from narl_highway.results_folder import ENGINE_REVISION, SUMO_BACKEND_REVISION, same_backend_revision

    assert same_backend_revision(SUMO_BACKEND_REVISION, "sumo") and same_backend_revision(ENGINE_REVISION, "light")
    assert not same_backend_revision(SUMO_BACKEND_REVISION - 1, "sumo")
    assert ENGINE_REVISION == SUMO_BACKEND_REVISION or not same_backend_revision(SUMO_BACKEND_REVISION, "light")
    settings["engine_revision"] = SUMO_BACKEND_REVISION
    (base / "settings.json").write_text(json.dumps(settings))
    r = cc.run_validation(cc.resolve_args(out_dir=str(tmp_path / "older"), sumo_rows_from=str(base), **small),
                          progress=False)
    assert r["complete"] and {row["backend"]: row for row in cc.read_rows(tmp_path / "older" / "results.csv")}[
        "sumo"]["mean_waiting"] == old["sumo"]["mean_waiting"]
    settings["engine_revision"] = -1
    (base / "settings.json").write_text(json.dumps(settings))
    with pytest.raises(ValueError, match="engine revision"):
        cc.run_validation(cc.resolve_args(out_dir=str(tmp_path / "other"), sumo_rows_from=str(base), **small),
                          progress=False)


@pytest.mark.parametrize("option, message", [
    ("gap=1", "unknown light option 'gap'"),
    ("junction_mode=rv", "set by the validation itself"),
    ("waiting_speed=1", "set by the validation itself"),
    ("foe_visibility=far", "foe_visibility must be"),
    ("foe_visibility", "KEY=VALUE"),
])
def test_bad_light_options_are_clear_errors_before_any_run(tmp_path, option, message):
    res = CliRunner().invoke(app, ["validate", "--quick", "--out-dir", str(tmp_path / "v"), "--light-option", option])
    assert res.exit_code != 0 and message in res.output
    assert not (tmp_path / "v" / "results.csv").exists()

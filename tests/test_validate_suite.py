"""``narl validate --suite`` (validation/suite.py, suite_report.py): the quick suite end to
end through the CLI and its resume, the targets' verdicts on hand-made numbers (a
correlation over few points is n/a, never met), and the process pool and a local Ray
giving the same rows."""
from __future__ import annotations

import math

import pytest

pytest.importorskip("libsumo")

from typer.testing import CliRunner  # noqa: E402

from narl_highway.cli import app  # noqa: E402
from narl_highway.validation import suite as vs  # noqa: E402
from narl_highway.validation import suite_report as sr  # noqa: E402
from narl_highway.validation.sweep import METRIC_COLUMNS, read_rows  # noqa: E402


def test_suite_quick_end_to_end_through_the_cli_then_resume(tmp_path):
    out = tmp_path / "s"
    res = CliRunner().invoke(app, ["validate", "--suite", "--quick", "--out-dir", str(out)])
    assert res.exit_code == 0, res.output
    rows = read_rows(out / "results.csv")
    nets = set(vs.SUITE_QUICK["scenarios"])
    # 3 networks x 2 controllers x 1 scale x 1 seed x 2 backends, one CSV with a scenario column
    assert len(rows) == 12 and all(r["status"] == "ok" for r in rows)
    assert {r["scenario"] for r in rows} == nets
    assert {(r["controller"], r["backend"]) for r in rows} == {(c, b) for c in ("hv_signalized", "fcfs")
                                                              for b in ("light", "sumo")}
    text = (out / "report.md").read_text()
    assert "INCOMPLETE" not in text and "## Agreement targets, network by network" in text
    assert "issue" not in text.lower()  # the targets are named for what they say
    for name in nets:
        assert f"`{name}`" in text
    # 2 points per network: no correlation is reported as met
    assert "n/a: 2 points (needs >= 5)" in text
    for name in ("networks.png", "summary.png"):
        assert (out / name).stat().st_size > 0
    before = (out / "results.csv").read_bytes()
    again = CliRunner().invoke(app, ["validate", "--suite", "--quick", "--out-dir", str(out)])
    assert again.exit_code == 0, again.output
    assert "0 runs made now (12 finished before)" in again.output
    assert (out / "results.csv").read_bytes() == before


def _point(net, controller, scale, lw, sw, lp=100.0, sp=100.0, lc=0.0, sc=0.0):
    def side(w, p, c):
        return {"mean_waiting": w, "passages": p, "arrived": p, "total_time_spent_h": 1.0, "insertion_queue": 0.0,
                "conflicts_controlled": c, "collisions": 0.0, "wall_s": 1.0}
    return {"network": net, "controller": controller, "scale": scale, "light": side(lw, lp, lc), "sumo": side(sw, sp, sc)}


def _stats(points, pairs=()):
    st = {"network": "x", "points": points, "n_points": len(points), "pairs": list(pairs)}
    st.update(sr._summaries(points))
    return st


def test_targets_met_missed_by_how_much_and_na():
    pts = [_point("x", "hv_signalized", 1.0, 10.0, 10.0), _point("x", "hv_unsignalized", 1.0, 4.9, 10.0, lc=2, sc=300)]
    t = sr.evaluate_targets(_stats(pts))
    assert t["hv_waiting"]["status"] == "missed"
    assert "0.49" in t["hv_waiting"]["text"] and "0.26 outside 0.75-1.25" in t["hv_waiting"]["text"]
    assert t["hv_passages"]["status"] == "met"
    assert t["rv_waiting"]["status"] == "n/a"  # no FCFS / always-Go point
    # a Spearman over 2 points (always +-1) is never a target met
    assert t["spearman"]["status"] == "n/a" and "2 points" in t["spearman"]["text"]
    assert t["pairs"]["status"] == "n/a"
    assert t["conflicts"]["status"] == "missed"
    assert t["conflicts"]["text"] == "HV-Unsignalized 2 / 300 (10.0x beyond the band; all 2 / 300)"
    assert t["collisions"]["status"] == "n/a"  # none in either backend
    pts[0]["light"]["collisions"] = 1.0  # 1 against 0: the same order of magnitude (add-one)
    assert sr.evaluate_targets(_stats(pts))["collisions"] == {"status": "met", "text": "1 / 0"}


def test_spearman_target_over_enough_points():
    pts = [_point("x", "fcfs", s, w, w * 1.1) for s, w in zip((0.5, 0.75, 1.0, 1.25, 1.5), (1, 2, 3, 4, 5))]
    t = sr.evaluate_targets(_stats(pts))
    assert t["spearman"]["status"] == "met" and t["spearman"]["text"] == "1.000"
    assert t["rv_waiting"]["status"] == "met"
    pts[0], pts[1] = _point("x", "fcfs", 0.5, 1, 2.2), _point("x", "fcfs", 0.75, 2, 1.1)  # one swap in 5
    t = sr.evaluate_targets(_stats(pts))
    assert t["spearman"]["status"] == "missed" and "(0.050 short)" in t["spearman"]["text"]


def test_pairs_ordered_by_sumo_and_whether_light_orders_them_alike():
    d = {"n": 6, "half": 0.5}
    alike = {"a": "fcfs", "b": "always_go", "sumo": {**d, "mean": -3.0, "order": "<"},
             "light": {**d, "mean": -0.2, "order": "tie"}, "sumo_orders": True, "alike": True}
    flipped = {"a": "fcfs", "b": "hv_signalized", "sumo": {**d, "mean": 2.0, "order": ">"},
               "light": {**d, "mean": -1.0, "order": "<"}, "sumo_orders": True, "alike": False}
    t = sr.evaluate_targets(_stats([_point("x", "fcfs", 1.0, 1, 1)], [alike, flipped]))
    assert t["pairs"]["status"] == "missed" and t["pairs"]["text"].startswith("1 of 2 alike")


def test_pairs_are_paired_by_scale_and_seed():
    args = vs.resolve_suite_args(quick=True, scenarios=["grid-2x2"], seeds=[0, 1, 2], scales=[0.5, 1.0],
                                 controllers=["fcfs", "always_go"]).network("grid-2x2")
    rows = []
    for m, base in (("fcfs", 10.0), ("always_go", 20.0)):
        for sc in (0.5, 1.0):
            for s in (0, 1, 2):
                for b, shift in (("light", 0.0), ("sumo", 1.0)):
                    row = dict(zip(("scenario", "duration", "measure_last", "rv_rate", "controller", "checkpoint",
                                    "scale", "seed", "backend"), args.key(m, sc, s, b)))
                    row.update({k: math.nan for k in METRIC_COLUMNS}, status="ok", error="", sumo_version="",
                               wall_s=1.0, wall_total_s=1.0, per_intersection_waiting="", per_intersection_passages="",
                               finished_at="")
                    row["mean_waiting"] = base + sc + 0.1 * s + shift
                    rows.append(row)
    (p,) = sr._pairs(rows, args)
    assert p["sumo"]["n"] == 6 and p["sumo"]["mean"] == pytest.approx(-10.0) and p["sumo"]["order"] == "<"
    assert p["alike"]


def test_unknown_network_and_bad_executor_are_clear_errors(tmp_path):
    res = CliRunner().invoke(app, ["validate", "--suite", "--quick", "--scenario", "grid-2x2,nowhere",
                                   "--out-dir", str(tmp_path / "s")])
    assert res.exit_code == 2 and "nowhere" in res.output
    res = CliRunner().invoke(app, ["validate", "--suite", "--quick", "--executor", "dask",
                                   "--out-dir", str(tmp_path / "s")])
    assert res.exit_code == 2 and "unknown executor 'dask'" in res.output
    res = CliRunner().invoke(app, ["validate", "--quick", "--address", "ray://x:1", "--out-dir", str(tmp_path / "s")])
    assert res.exit_code == 2 and "--address is for --executor ray" in res.output
    assert not (tmp_path / "s").exists()


def test_ray_not_installed_is_an_error_naming_the_extra(tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # unimportable
    res = CliRunner().invoke(app, ["validate", "--suite", "--quick", "--executor", "ray", "--out-dir", str(tmp_path / "s")])
    assert res.exit_code == 2
    assert 'needs ray, which is not installed: pip install "narl_highway[ray]"' in " ".join(res.output.split())
    assert not (tmp_path / "s").exists()


def _metrics(rows):
    keep = ("scenario", "controller", "scale", "seed", "backend", "status", *METRIC_COLUMNS,
            "per_intersection_waiting", "per_intersection_passages")
    return sorted((tuple(str(r[k]) for k in keep) for r in rows))


def test_ray_executor_gives_the_process_pools_rows(tmp_path):
    ray = pytest.importorskip("ray")
    # a 2-point sweep (2 controllers, 1 scale, 1 seed) on both backends
    args = vs.resolve_suite_args(quick=True, scenarios=["cologne1"], controllers=["hv_signalized", "fcfs"],
                                 duration=120.0, measure_last=100.0, out_dir=str(tmp_path / "pool"))
    pool = vs.run_suite(args, progress=False)
    assert pool["complete"]
    ray.init(num_cpus=1, include_dashboard=False)
    try:
        args.base.out_dir = str(tmp_path / "ray")
        got = vs.run_suite(args, progress=False, executor="ray")
    finally:
        ray.shutdown()
    assert got["complete"] and got["executed"] == 4
    a, b = read_rows(tmp_path / "pool" / "results.csv"), read_rows(tmp_path / "ray" / "results.csv")
    assert len(a) == 4 and _metrics(a) == _metrics(b)


def flaky_sumo_runner(**kw):
    """run_point, except that a SUMO run fails while the file named by $NARL_TEST_FLAKY does
    not exist yet (it creates it: the first SUMO run fails, in its spawned process)."""
    import os
    from pathlib import Path

    from narl_highway.validation.sweep import run_point

    flag = Path(os.environ["NARL_TEST_FLAKY"])
    if kw["backend"] == "sumo" and not flag.exists():
        flag.write_text("failed once")
        raise RuntimeError("injected first failure")
    return run_point(**kw)


def test_failed_runs_are_recorded_and_retried(tmp_path, monkeypatch):
    monkeypatch.setenv("NARL_TEST_FLAKY", str(tmp_path / "flag"))
    args = vs.resolve_suite_args(quick=True, scenarios=["cologne1"], controllers=["fcfs"], duration=60.0,
                                 measure_last=50.0, out_dir=str(tmp_path / "r"))
    r = vs.run_suite(args, progress=False, runner=flaky_sumo_runner, retries=1)
    assert r["complete"] and r["failed"] == [] and r["executed"] == 3  # light, SUMO failed, SUMO again
    rows = read_rows(tmp_path / "r" / "results.csv")
    assert len(rows) == 2 and all(x["status"] == "ok" for x in rows)
    # without retries the failure is recorded and reported
    monkeypatch.setenv("NARL_TEST_FLAKY", str(tmp_path / "flag2"))
    args.base.out_dir = str(tmp_path / "r2")
    r = vs.run_suite(args, progress=False, runner=flaky_sumo_runner)
    assert not r["complete"] and [lab for lab, _ in r["failed"]] == ["fcfs x1 seed 0 sumo"]
    assert "injected first failure" in r["failed"][0][1]


def test_suite_light_options_take_the_sumo_rows_of_another_folder(tmp_path):
    # the suite judged under a rule: every network's SUMO rows come from the base folder
    # (the runner would fail on any SUMO point: it is a closure, which a spawned process
    # cannot receive), only the light runs are made, and the report names the rule
    small = dict(scenarios=("grid-2x2", "cologne1"), controllers=("hv_unsignalized",))
    base = vs.resolve_suite_args(True, out_dir=str(tmp_path / "base"), **small)
    vs.run_suite(base, progress=False)
    made = []

    def light_only(**kw):
        from narl_highway.validation.sweep import run_point

        made.append((kw["scenario"], kw["backend"], kw.get("light_options")))
        return run_point(**kw)

    rule = {"inside_foes": "follow"}
    args = vs.resolve_suite_args(True, out_dir=str(tmp_path / "fv"), light_options=rule,
                                 sumo_rows_from=str(tmp_path / "base"), **small)
    r = vs.run_suite(args, progress=False, runner=light_only)
    assert r["complete"] and sorted(made) == [("cologne1", "light", rule), ("grid-2x2", "light", rule)]
    old = {(x["scenario"], x["backend"]): x for x in read_rows(tmp_path / "base" / "results.csv")}
    new = {(x["scenario"], x["backend"]): x for x in read_rows(tmp_path / "fv" / "results.csv")}
    assert all(new[k]["mean_waiting"] == old[k]["mean_waiting"] for k in old if k[1] == "sumo")
    assert "`inside_foes=follow`" in (tmp_path / "fv" / "report.md").read_text()

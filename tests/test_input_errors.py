"""Bad input gets a one-line ``error:`` naming the problem: a mistyped
scenario.json, a run too big for memory, a checkpoint for no method, a damaged results
folder, non-finite options, a duration that is not a whole number of steps, an empty
demand, RV rates for HV baselines, and validate's count of the runs finished before."""
from __future__ import annotations

import json
import math
import shutil
import warnings

import numpy as np
import pytest
from typer.testing import CliRunner

from narl_highway import cli
from narl_highway.cli import app
from narl_highway.demand import MAX_DEPARTURES, DemandTable, generate_departures
from narl_highway.results_folder import IncompleteRowWarning, check_settings
from narl_highway.scenario import ScenarioError, load_scenario
from narl_highway.validation.crosscheck import run_point as _run_point

runner = CliRunner()


@pytest.fixture(autouse=True)
def wide_console(monkeypatch):
    """Messages with long temporary paths on one line (rich wraps at 80 columns otherwise)."""
    monkeypatch.setattr(cli.console, "width", 1000)


def invoke(*args: str):
    return runner.invoke(app, [str(a) for a in args])


def failed_cleanly(r, *words: str) -> bool:
    """Exit 2 with an ``error:`` line holding every word, and no traceback."""
    return (r.exit_code == 2 and "error:" in r.output and all(w in r.output for w in words)
            and "Traceback" not in r.output and not isinstance(r.exception, (TypeError, MemoryError)))


@pytest.fixture
def grid_copy(tmp_path):
    """A copy of the grid-1x1 scenario folder that a test may break."""
    src = load_scenario("grid-1x1")
    src.validate()  # its nets are compiled and cached under the original folder's name
    dst = tmp_path / "mine"
    shutil.copytree(src.folder, dst)
    return dst


def edit_json(folder, **changes):
    path = folder / "scenario.json"
    meta = json.loads(path.read_text())
    meta.update(changes)
    path.write_text(json.dumps(meta))
    return path


# -- scenario.json ------------------------------------------------------------------------
@pytest.mark.parametrize("key, value", [("controlled", 5), ("signalized_net", 42), ("controlled", "A0"),
                                        ("controlled", ["A0", 3]), ("demand", None), ("defaults", [])])
def test_scenario_json_with_wrong_types_names_the_key_and_file(grid_copy, key, value):
    path = edit_json(grid_copy, **{key: value})
    with pytest.raises(ScenarioError, match=f"scenario.json: key '{key}' must be"):
        load_scenario(grid_copy).validate()
    r = invoke("scenario", "info", grid_copy)
    assert failed_cleanly(r, str(path), f"'{key}'"), r.output


def test_scenario_json_that_is_not_an_object(grid_copy):
    (grid_copy / "scenario.json").write_text("[1, 2]")
    with pytest.raises(ScenarioError, match="scenario.json: expected a JSON object"):
        load_scenario(grid_copy)


def test_missing_controlled_id_names_this_scenarios_own_files(grid_copy):
    path = edit_json(grid_copy, controlled=["A0", "nowhere"])
    with pytest.raises(ScenarioError) as exc:
        load_scenario(grid_copy).validate()
    msg = str(exc.value)
    # the compiled net comes from the cache of the original grid folder (same content): the
    # message must still name this folder's scenario.json and net
    assert str(path) in msg and str(grid_copy / "signalized.net.xml.gz") in msg and "'nowhere'" in msg
    assert str(load_scenario("grid-1x1").folder) not in msg


def test_a_route_error_names_this_scenarios_own_net(grid_copy):
    demand = grid_copy / "demand.csv"
    demand.write_text(demand.read_text() + "bad,0.1,nowhere\n")
    with pytest.raises(Exception, match="does not exist in " + str(grid_copy)):
        load_scenario(grid_copy).validate()


# -- run size -----------------------------------------------------------------------------
def test_departures_beyond_the_limit_are_refused_before_any_allocation():
    demand = DemandTable(("r",), (("e",),), np.array([1.0]))
    with pytest.raises(ValueError, match="MAX_DEPARTURES"):
        generate_departures(demand, duration=2.0 * MAX_DEPARTURES)
    with pytest.raises(ValueError, match=r"about 1e\+07 departures .*GB"):
        generate_departures(demand, duration=1000.0, demand_scale=1e4)
    assert len(generate_departures(demand, duration=100.0, demand_scale=10)) > 0  # a big but sane run


@pytest.mark.parametrize("args, word", [(("--duration", "1e12"), "MAX_STEP_RECORD_BYTES"),
                                        (("--duration", "1000", "--demand-scale", "1e6"), "MAX_DEPARTURES")])
def test_simulate_too_big_for_memory_is_a_clear_error(args, word):
    r = invoke("simulate", "grid-1x1", "--controller", "fcfs", *args)
    assert failed_cleanly(r, word), r.output


# -- checkpoints for no method -------------------------------------------------------------
def test_evaluate_refuses_a_checkpoint_for_an_unknown_or_unrun_method(tmp_path):
    ckpt = tmp_path / "x.pt"
    ckpt.write_bytes(b"not read: refused before")
    common = ("evaluate", "--scenario", "grid-1x1", "--methods", "hv_signalized", "--runs", "1", "--duration", "60",
              "--measure-last", "30", "--out-dir", tmp_path / "eval")
    r = invoke(*common, "--checkpoint", f"nral={ckpt}")
    assert failed_cleanly(r, "'nral'", "local_rl, narl"), r.output
    r = invoke(*common, "--checkpoint", f"narl={ckpt}")
    assert failed_cleanly(r, "'narl' is not run", "hv_signalized"), r.output
    assert not (tmp_path / "eval").exists()
    # with the default methods the typo is named, not the method it left without a checkpoint
    from narl_highway.agents.evaluate import EvalArgs

    with pytest.raises(ValueError, match="unknown method 'nral'"):
        EvalArgs(checkpoints={"nral": str(ckpt), "local_rl": str(ckpt)}).validate()


# -- damaged results folders ---------------------------------------------------------------
def _small_eval(tmp_path, **kw):
    from narl_highway.agents.evaluate import EvalArgs

    return EvalArgs(**{**dict(scenario="grid-1x1", methods=("hv_signalized",), runs=2, duration=60.0, measure_last=30.0,
                              out_dir=str(tmp_path / "eval")), **kw})


def test_evaluate_drops_a_cut_last_row_with_a_warning_and_runs_it_again(tmp_path):
    from narl_highway.agents.evaluate import evaluate

    args = _small_eval(tmp_path)
    evaluate(args, progress=False)
    csv = tmp_path / "eval" / "results.csv"
    whole = csv.read_text()
    csv.write_text(whole[:len(whole) - 40])  # the last row cut in the middle
    with pytest.warns(IncompleteRowWarning, match="results.csv: line 3 is incomplete"):
        evaluate(args, progress=False)
    assert csv.read_text() == whole  # made again, identically (same seed)
    # the CLI says so in one line
    csv.write_text(whole[:len(whole) - 40])
    r = invoke("evaluate", "--scenario", "grid-1x1", "--methods", "hv_signalized", "--runs", "2", "--duration", "60",
               "--measure-last", "30", "--out-dir", tmp_path / "eval")
    assert r.exit_code == 0, r.output
    assert "warning:" in r.output and "line 3 is incomplete" in r.output
    assert csv.read_text() == whole


def test_evaluate_corrupt_results_or_settings_name_the_file(tmp_path):
    from narl_highway.agents.evaluate import evaluate

    args = _small_eval(tmp_path)
    evaluate(args, progress=False)
    csv, settings = tmp_path / "eval" / "results.csv", tmp_path / "eval" / "settings.json"
    whole = csv.read_text()
    lines = whole.splitlines(keepends=True)
    csv.write_text(lines[0] + lines[1].replace(",", ";", 5) + lines[2])  # a damaged middle row
    with pytest.raises(ValueError, match=f"{csv}: line 2 "):
        evaluate(args, progress=False)
    csv.write_text(lines[0] + lines[1].replace("hv_signalized,0", "hv_signalized,zero") + lines[2])
    with pytest.raises(ValueError, match=f"{csv}: line 2 does not parse"):
        evaluate(args, progress=False)
    csv.write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match=f"{csv}: not a results file"):
        evaluate(args, progress=False)
    csv.write_text(whole)
    settings.write_text("")
    with pytest.raises(ValueError, match=f"{settings} is not valid JSON"):
        evaluate(args, progress=False)
    r = invoke("evaluate", "--scenario", "grid-1x1", "--methods", "hv_signalized", "--runs", "2", "--duration", "60",
               "--measure-last", "30", "--out-dir", tmp_path / "eval")
    assert failed_cleanly(r, str(settings), "not valid JSON"), r.output
    assert csv.read_text() == whole and settings.read_text() == ""  # nothing touched


def test_settings_json_of_another_shape_is_named(tmp_path):
    (tmp_path / "settings.json").write_text("[]")
    with pytest.raises(ValueError, match="settings.json should hold a JSON object"):
        check_settings(tmp_path, {"a": 1})


def test_validate_rows_cut_or_corrupt(tmp_path):
    from narl_highway.validation import crosscheck as cc

    rows = [dict(scenario="grid-1x1", duration=60.0, measure_last=30.0, rv_rate=0.6, controller="fcfs", checkpoint="",
                 scale=s, seed=0, backend="light", status="ok", mean_waiting=1.5) for s in (0.5, 1.0)]
    path = tmp_path / "results.csv"
    cc.write_rows(path, rows)
    whole = path.read_text()
    assert [r["scale"] for r in cc.read_rows(path)] == [0.5, 1.0]
    path.write_text(whole[:-30])
    with pytest.warns(IncompleteRowWarning, match="line 3 is incomplete"):
        assert [r["scale"] for r in cc.read_rows(path)] == [0.5]
    path.write_text(whole.replace("0.5", "half"))
    with pytest.raises(ValueError, match=f"{path}: line 2 does not parse"):
        cc.read_rows(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a whole file: no warning
        path.write_text(whole)
        assert len(cc.read_rows(path)) == 2


# -- option values --------------------------------------------------------------------------
@pytest.mark.parametrize("option, value", [("--warmup", "nan"), ("--warmup", "-5"), ("--warmup", "inf"),
                                           ("--zone", "nan"), ("--demand-scale", "nan"), ("--step-length", "-1"),
                                           ("--duration", "nan"), ("--rv-rate", "nan")])
def test_simulate_refuses_non_finite_or_negative_numbers(option, value):
    r = invoke("simulate", "grid-1x1", "--controller", "fcfs", "--duration", "20", option, value)
    assert failed_cleanly(r, option), r.output


def test_evaluate_and_validate_refuse_non_finite_numbers(tmp_path):
    r = invoke("evaluate", "--scenario", "grid-1x1", "--methods", "hv_signalized", "--runs", "1", "--duration", "60",
               "--measure-last", "30", "--rv-rate", "nan", "--out-dir", tmp_path / "eval")
    assert failed_cleanly(r, "--rv-rate"), r.output
    r = invoke("validate", "--quick", "--duration", "nan", "--out-dir", tmp_path / "v")
    assert failed_cleanly(r, "--duration"), r.output
    assert not (tmp_path / "eval").exists() and not (tmp_path / "v").exists()


@pytest.mark.parametrize("duration, step, word", [("10.5", "1", "not a multiple of the step length 1 s"),
                                                  ("0.5", "1", "shorter than one step"),
                                                  ("10", "0.3", "not a multiple")])
def test_duration_that_is_not_a_whole_number_of_steps_is_refused(duration, step, word):
    r = invoke("simulate", "grid-1x1", "--controller", "fcfs", "--duration", duration, "--step-length", step)
    assert failed_cleanly(r, word), r.output


def test_durations_that_are_whole_numbers_of_steps_run():
    from narl_highway.simulation import check_run_length

    assert check_run_length(1500.0, 0.1) == 15000  # 1500 / 0.1 is 15000.000000000002 in floats
    assert check_run_length(0.3, 0.1) == 3
    r = invoke("simulate", "grid-1x1", "--controller", "fcfs", "--duration", "12", "--step-length", "0.4")
    assert r.exit_code == 0, r.output


def test_evaluate_and_validate_refuse_a_fractional_duration_before_any_run(tmp_path):
    r = invoke("evaluate", "--scenario", "grid-1x1", "--methods", "hv_signalized", "--runs", "1", "--duration", "60.5",
               "--measure-last", "30", "--out-dir", tmp_path / "eval")
    assert failed_cleanly(r, "not a multiple"), r.output
    r = invoke("validate", "--quick", "--duration", "60.5", "--measure-last", "30", "--out-dir", tmp_path / "v")
    assert failed_cleanly(r, "not a multiple"), r.output
    assert not (tmp_path / "eval").exists() and not (tmp_path / "v").exists()


@pytest.mark.parametrize("text, word", [("route_id,rate_veh_per_s,edges\n", "no routes"),
                                        ("route_id,rate_veh_per_s,edges\nr0,0,A0B0\n", "rate 0")])
def test_a_demand_without_vehicles_is_refused_naming_the_file(grid_copy, text, word):
    demand = grid_copy / "demand.csv"
    demand.write_text(text)
    with pytest.raises(ValueError, match=f"{demand}: .*{word}"):
        load_scenario(grid_copy)
    r = invoke("simulate", grid_copy, "--controller", "fcfs", "--duration", "20")
    assert failed_cleanly(r, str(demand), word), r.output


@pytest.mark.parametrize("controller", ["hv_signalized", "hv_unsignalized"])
def test_rv_rate_for_an_hv_baseline_is_refused(controller):
    r = invoke("simulate", "grid-1x1", "--controller", controller, "--duration", "20", "--rv-rate", "0.5")
    assert failed_cleanly(r, "--rv-rate", "never get a command"), r.output
    r = invoke("simulate", "grid-1x1", "--controller", controller, "--duration", "20", "--rv-rate", "0")
    assert r.exit_code == 0, r.output  # 0 is what it runs with anyway


# -- validate's counts -----------------------------------------------------------------------
def sumo_fails(**kw):
    """run_point, except that every SUMO run fails."""
    if kw["backend"] == "sumo":
        raise RuntimeError("injected SUMO failure")
    return _run_point(**kw)


def test_validate_counts_runs_finished_before_apart_from_failures(tmp_path, monkeypatch):
    from narl_highway.validation import crosscheck as cc
    from narl_highway.validation import sumo_runtime

    monkeypatch.setattr(sumo_runtime, "check_sumo", lambda: "1.test")  # SUMO is never started here
    monkeypatch.setattr(cc, "run_point", sumo_fails)
    cmd = ("validate", "--scenario", "grid-1x1", "--controllers", "hv_signalized", "--scales", "0.5", "--seeds", "0",
           "--duration", "60", "--measure-last", "30", "--out-dir", tmp_path / "v")
    r = invoke(*cmd)  # light ok, SUMO failed: nothing was finished before
    assert r.exit_code == 2 and "2 runs made now (0 finished before), 1 failed now" in r.output, r.output
    r = invoke(*cmd)  # the light run is kept, the SUMO run is retried and fails again
    assert r.exit_code == 2 and "1 runs made now (1 finished before), 1 failed now" in r.output, r.output
    assert math.isfinite(cc.read_rows(tmp_path / "v" / "results.csv")[0]["mean_waiting"])


def test_atomically_written_files_get_ordinary_permissions(tmp_path):
    # mkstemp makes its temporary file 0600; a results table or demand.csv must come out
    # as a plain open() would make it (0666 less the umask)
    import os
    import stat

    from narl_highway.fileio import atomic_write_text

    old = os.umask(0o022)
    try:
        p = atomic_write_text(tmp_path / "out.csv", "a,b\n")
    finally:
        os.umask(old)
    assert stat.S_IMODE(p.stat().st_mode) == 0o644

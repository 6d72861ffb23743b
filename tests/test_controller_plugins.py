"""Controllers as plug-ins: the spec resolver, the checked protocol, one run path
(``run_episode``) that gives the built-in controllers' results unchanged, and plug-ins
in ``narl simulate``, ``narl render`` and as rows of ``narl evaluate``."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from narl_highway import cli
from narl_highway.cli import app
from narl_highway.controllers import ControllerError, junction_mode, resolve_controller, run_episode

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


@pytest.fixture(autouse=True)
def wide_console(monkeypatch):
    """Messages with long temporary paths on one line (rich wraps at 80 columns otherwise)."""
    monkeypatch.setattr(cli.console, "width", 1000)


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def failed_cleanly(r, *words):
    return r.exit_code == 2 and "error:" in r.output and all(w in r.output for w in words) and "Traceback" not in r.output


def write_plugin(tmp_path, body: str, name: str = "plugin.py") -> Path:
    p = tmp_path / name
    p.write_text("import numpy as np\nfrom narl_highway.semantics import GO, STOP\n\n" + body)
    return p


# -- resolver ----------------------------------------------------------------------------
@pytest.mark.parametrize("name, mode, rate", [("hv_signalized", "signal", 0.0), ("hv_unsignalized", "priority", 0.0),
                                              ("fcfs", "rv", 0.6), ("always_go", "rv", 0.6)])
def test_builtin_names_resolve_to_their_junction_mode(name, mode, rate):
    r = resolve_controller(name)
    assert (r.name, r.mode, r.default_rv_rate) == (name, mode, rate)
    assert junction_mode(name) == mode
    assert (r.fresh() is None) == (mode != "rv")


def test_module_attr_and_file_specs_resolve(tmp_path):
    r = resolve_controller("narl_highway.engine.controllers:AlwaysGo")
    assert r.mode == "rv" and r.name == "AlwaysGo" and callable(r.fresh())
    p = write_plugin(tmp_path, "def go(engine):\n    r = engine.decision_requests()\n"
                               "    return r['vehicle'], np.full(len(r['vehicle']), GO)\n")
    r = resolve_controller(f"{p}:go", name="mine")
    assert r.name == "mine" and r.path == p


def test_a_class_is_instantiated_once_per_run(tmp_path):
    p = write_plugin(tmp_path, "class C:\n    made = 0\n    def __init__(self):\n        C.made += 1\n"
                               "    def __call__(self, engine):\n        r = engine.decision_requests()\n"
                               "        return r['vehicle'], np.full(len(r['vehicle']), GO)\n")
    r = resolve_controller(f"{p}:C")
    a, b = r.fresh(), r.fresh()
    assert a.controller is not b.controller and a.controller.made == 2


@pytest.mark.parametrize("spec_tail, body, words", [
    ("missing.py:X", None, ("controller file not found", "missing.py")),
    ("plugin.py:nope", "def go(engine):\n    pass\n", ("no attribute 'nope'", "callables defined there: go")),
    ("plugin.py:VALUE", "VALUE = 3\n", ("not callable",)),
    ("plugin.py:Needs", "class Needs:\n    def __init__(self, k):\n        pass\n", ("no arguments",)),
    ("plugin.py:x", "raise RuntimeError('boom')\nx = 1\n", ("loading", "boom")),
    ("model.pt", None, ("checkpoint not found",)),
])
def test_bad_specs_are_clear_errors(tmp_path, spec_tail, body, words):
    if body is not None:
        write_plugin(tmp_path, body)
    spec = str(tmp_path / spec_tail)
    with pytest.raises((ControllerError, FileNotFoundError)) as e:
        resolve_controller(spec)
    assert all(w in str(e.value) for w in words), str(e.value)
    r = invoke("simulate", "grid-1x1", "--controller", spec, "--duration", "60")
    assert failed_cleanly(r, words[0]), r.output


@pytest.mark.parametrize("spec", ["nosuchthing", "no_such_module_xyz:attr", "narl_highway.semantics:nothing"])
def test_unknown_names_and_modules_are_clear_errors(spec):
    with pytest.raises(ControllerError):
        resolve_controller(spec)
    assert failed_cleanly(invoke("simulate", "grid-1x1", "--controller", spec, "--duration", "60"))


@pytest.mark.parametrize("ret, words", [
    ("r['vehicle']", "must return a tuple (vehicles, actions)"),
    ("(r['vehicle'], np.ones(len(r['vehicle']) + 1, int))", "of one length"),
    ("(r['vehicle'], np.full(len(r['vehicle']), 2))", "actions are 0 (Stop) or 1 (Go)"),
    ("(r['vehicle'] + 100000, np.ones(len(r['vehicle']), int))", "do not await a decision"),
    ("(np.r_[r['vehicle'], r['vehicle']], np.ones(2 * len(r['vehicle']), int))", "more than one command"),
])
def test_a_wrong_return_is_an_error_naming_the_controller(tmp_path, ret, words):
    p = write_plugin(tmp_path, f"def bad(engine):\n    r = engine.decision_requests()\n    return {ret}\n")
    with pytest.raises(ControllerError, match=re.escape(words)) as e:
        run_episode("grid-1x1", resolve_controller(f"{p}:bad"), duration=120.0)
    assert "controller 'bad' at t = " in str(e.value)
    r = invoke("simulate", "grid-1x1", "--controller", f"{p}:bad", "--duration", "120")
    assert failed_cleanly(r, "controller 'bad'"), r.output


@pytest.mark.parametrize("name, obs_type", [("colorado_narl", "NARL"), ("colorado_local_rl", "LocalRL")])
def test_a_checkpoint_runs_by_the_engine_as_through_the_env_to_the_digit(name, obs_type):
    """A checkpoint is a controller of the one protocol: run by the engine (what simulate,
    render, evaluate and validate do) it gives the env loop's results (what training sees)."""
    from narl_highway.agents.train import TrainArgs, make_env

    ckpt = ROOT / "checkpoints" / f"{name}.pt"
    r = resolve_controller(str(ckpt), device="cpu")
    assert r.is_checkpoint and r.mode == "rv" and r.name == name and r.fresh() is not None
    policy = r.controller
    assert policy.observation["type"] == obs_type
    got = run_episode("colorado_springs", r, seed=4, duration=300.0, measure_start=100.0).metrics
    env = make_env(TrainArgs(scenario="colorado_springs", policy="narl" if obs_type == "NARL" else "local",
                             rv_rate=0.6, duration=300.0, seed=4, env={"warmup": 100.0}))
    obs, info = env.reset(seed=4)
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy.act_batch(obs, info))
        done = terminated or truncated
    want = info["metrics"]
    assert want["passages"] > 100 and got["rv_conflicts"] >= 0
    for k in want:
        np.testing.assert_array_equal(np.asarray(got[k]), np.asarray(want[k]), err_msg=k)


def test_a_checkpoint_on_another_scenario_is_refused_before_any_run():
    r = resolve_controller(str(ROOT / "checkpoints" / "colorado_narl.pt"), device="cpu")
    with pytest.raises(ValueError, match="other controlled intersections"):
        run_episode("grid-2x2", r, duration=60.0)
    res = invoke("simulate", "grid-2x2", "--controller", str(ROOT / "checkpoints" / "colorado_narl.pt"),
                 "--duration", "60")
    assert failed_cleanly(res, "other controlled intersections"), res.output


def test_old_junction_mode_and_controller_spellings_name_the_one_name():
    from narl_highway.envs.base import NarlEnv
    from narl_highway.envs.config import ConfigError

    with pytest.raises(ConfigError, match="'signalized' is now spelled 'signal'"):
        NarlEnv({"scenario": "grid-1x1", "junction_mode": "signalized", "duration": 60.0, "warmup": 0.0})
    with pytest.raises(ControllerError, match="did you mean 'hv_unsignalized'"):
        resolve_controller("unsignalized")


# -- one run path ----------------------------------------------------------------------
@pytest.mark.parametrize("name", ["hv_signalized", "hv_unsignalized", "fcfs", "always_go"])
def test_run_episode_gives_the_engine_run_results_unchanged(name):
    from narl_highway.engine.controllers import make_controller
    from narl_highway.simulation import make_engine

    mode = {"hv_signalized": "signal", "hv_unsignalized": "priority"}.get(name, "rv")
    rv = 0.6 if mode == "rv" else 0.0
    eng = make_engine("grid-2x2", duration=300.0, seed=3, rv_rate=rv, junction_mode=mode, measure_start=100.0)
    eng.run(make_controller(name) if mode == "rv" else None)
    want = eng.metrics.summary()
    got = run_episode("grid-2x2", name, seed=3, duration=300.0, measure_start=100.0).metrics
    assert got.keys() == want.keys()
    for k in want:
        np.testing.assert_array_equal(np.asarray(got[k]), np.asarray(want[k]), err_msg=k)


def test_run_episode_takes_a_plain_callable_and_counts_steps():
    seen = []
    ep = run_episode("grid-1x1", resolve_controller("fcfs"), duration=60.0, progress=lambda e: seen.append(e.step_index))
    assert seen == list(range(1, 61)) and ep.rv_rate == 0.6 and ep.mode == "rv"
    calls = []

    def always(engine):
        calls.append(engine.time)
        r = engine.decision_requests()
        return r["vehicle"], np.ones(len(r["vehicle"]), np.int8)

    ep = run_episode("grid-1x1", always, duration=120.0)
    assert calls and ep.metrics["passages"] > 0


# -- the commands ----------------------------------------------------------------------
def test_simulate_names_the_plugin_in_its_table():
    r = invoke("simulate", "grid-1x1", "--controller", f"{ROOT / 'examples' / 'platoon.py'}:Platoon", "--duration", "120",
               "--warmup", "0")
    assert r.exit_code == 0, r.output
    assert "Platoon" in r.output and "RV 60%" in r.output


def test_simulate_refuses_rv_rate_for_a_baseline():
    r = invoke("simulate", "grid-1x1", "--controller", "hv_signalized", "--rv-rate", "0.5", "--duration", "60")
    assert failed_cleanly(r, "--rv-rate")


def test_evaluate_parse_methods():
    from narl_highway.agents.evaluate import parse_methods

    assert parse_methods("hv_signalized, fcfs,mp=examples/max_pressure.py:MaxPressure,pkg.mod:Rule,x/y.pt") == (
        ("hv_signalized", "fcfs", "mp", "Rule", "y"),
        {"mp": "examples/max_pressure.py:MaxPressure", "Rule": "pkg.mod:Rule", "y": "x/y.pt"})
    with pytest.raises(ValueError, match="NAME=SPEC"):
        parse_methods("=x.py:A")
    with pytest.raises(ValueError, match="twice"):
        parse_methods("a=x.py:A,a=y.py:B")


def test_a_plugin_is_a_row_of_the_evaluate_table(tmp_path):
    out = tmp_path / "ev"
    spec = f"{ROOT / 'examples' / 'longest_wait_first.py'}:longest_wait_first"
    r = invoke("evaluate", "--scenario", "grid-1x1", "--methods", f"hv_signalized,lwf={spec}", "--runs", "2",
               "--duration", "120", "--measure-last", "60", "--out-dir", out)
    assert r.exit_code == 0, r.output
    table = (out / "results_light.md").read_text()
    row = next(line for line in table.splitlines() if line.startswith("| lwf |"))
    assert row.count("|") == table.splitlines()[2].count("|")  # every column of the other rows
    csv = (out / "results.csv").read_text().splitlines()
    assert sum(line.startswith("lwf,") for line in csv) == 2  # both seeds
    # the same row as the same controller run directly, on the same seed and window
    from narl_highway.controllers import run_episode as run
    want = run("grid-1x1", spec, seed=0, duration=120.0, measure_start=60.0).metrics["mean_waiting"]
    got = float(next(line for line in csv if line.startswith("lwf,0,")).split(",")[3])
    assert got == pytest.approx(want, rel=0, abs=0)
    # an edited plug-in does not resume into the same table
    copy = tmp_path / "lwf.py"
    copy.write_text((ROOT / "examples" / "longest_wait_first.py").read_text())
    args = ("evaluate", "--scenario", "grid-1x1", "--runs", "1", "--duration", "120", "--measure-last", "60",
            "--out-dir", tmp_path / "ev2", "--methods", f"w={copy}:longest_wait_first")
    assert invoke(*args).exit_code == 0
    copy.write_text(copy.read_text() + "\n# edited\n")
    assert failed_cleanly(invoke(*args), "checkpoint w")


@pytest.mark.parametrize("methods, words", [
    ("fcfs=examples/platoon.py:Platoon", "built-in method's"),
    ("bogus", "NAME=SPEC"),
    ("a=missing.py:X", "controller file not found"),
    ("fcfs,fcfs", "listed twice"),
])
def test_evaluate_refuses_bad_plugins_before_any_run(tmp_path, methods, words):
    r = invoke("evaluate", "--scenario", "grid-1x1", "--methods", methods, "--runs", "1", "--duration", "60",
               "--measure-last", "30", "--out-dir", tmp_path / "ev")
    assert failed_cleanly(r, words), r.output
    assert not (tmp_path / "ev" / "results.csv").exists()


def test_render_takes_a_plugin_spec(tmp_path):
    pytest.importorskip("imageio")
    out = tmp_path / "v.gif"
    r = invoke("render", "grid-1x1", "--controller", f"{ROOT / 'examples' / 'max_pressure.py'}:MaxPressure",
               "--duration", "5", "--out", out, "--size", "96x96")
    assert r.exit_code == 0, r.output
    assert out.is_file() and out.stat().st_size > 0
    r = invoke("render", "grid-1x1", "--controller", "nosuch.py:X", "--duration", "5", "--out", tmp_path / "w.gif")
    assert failed_cleanly(r, "controller file not found") and not (tmp_path / "w.gif").exists()


def test_validate_runs_a_plugin_on_both_backends(tmp_path):
    pytest.importorskip("libsumo")
    from narl_highway.validation.sweep import read_rows

    out = tmp_path / "val"
    spec = f"{ROOT / 'examples' / 'max_pressure.py'}:MaxPressure"
    r = invoke("validate", "--quick", "--scales", "1.0", "--controllers", f"mp={spec}", "--out-dir", out)
    assert r.exit_code == 0, r.output
    rows = read_rows(out / "results.csv")
    assert sorted((x["controller"], x["backend"], x["status"]) for x in rows) == [("mp", "light", "ok"), ("mp", "sumo", "ok")]
    assert all(x["checkpoint"] == spec for x in rows)  # the spec is in the row key
    light = next(x for x in rows if x["backend"] == "light")
    assert light["mean_waiting"] == run_episode("grid-2x2", spec, seed=0, duration=300.0,
                                                measure_start=100.0).metrics["mean_waiting"]
    bad = invoke("validate", "--quick", "--controllers", "fcfs=x.py:A", "--out-dir", tmp_path / "v2")
    assert failed_cleanly(bad, "taken"), bad.output

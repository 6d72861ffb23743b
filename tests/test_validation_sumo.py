"""Low-level libsumo layer: process isolation, SUMO command line, replay accounting.

Fast (a tiny netgenerate grid, a couple of simulated minutes); never asserts on timings.
"""
from __future__ import annotations

import ctypes
import functools
import os
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from narl_highway.demand import DemandTable, generate_departures

libsumo = pytest.importorskip("libsumo")

from narl_highway.validation.isolation import SumoRunError, invoke, run_isolated, run_isolated_many  # noqa: E402
from narl_highway.validation.replay import replay_departures, replay_departures_isolated  # noqa: E402
from narl_highway.validation.sumo_runtime import check_sumo, find_sumo_binary, sumo_command  # noqa: E402

# 2 x 2 grid, 150 m blocks: nodes A0 A1 B0 B1, edges A0B0, B0B1, B1A1, A1B1, ...
ROUTES = {
    "east_north": ("A0B0", "B0B1"),  # turns left at B0
    "west_south": ("B1A1", "A1A0"),
    "east_south": ("A1B1", "B1B0"),  # crosses nothing, shares B1 with west_south
}


@pytest.fixture(scope="module")
def grid_net(tmp_path_factory) -> Path:
    try:
        netgenerate = find_sumo_binary("netgenerate")
    except Exception as exc:  # noqa: BLE001
        pytest.skip(f"netgenerate not available: {exc}")
    out = tmp_path_factory.mktemp("grid") / "grid.net.xml"
    subprocess.run([netgenerate, "--grid", "--grid.x-number", "2", "--grid.y-number", "2", "--grid.length", "150",
                    "--no-turnarounds", "true", "--seed", "0", "-o", str(out)],
                   check=True, capture_output=True, timeout=60)
    return out


@pytest.fixture(scope="module")
def departures():
    # 0.8 veh/s on one single-lane route is more than its insertion capacity from standstill,
    # so some vehicles stay queued for insertion: the conservation check is not vacuous.
    table = DemandTable(tuple(ROUTES), tuple(ROUTES.values()), np.array([0.8, 0.3, 0.3]))
    return generate_departures(table, duration=120.0, seed=3, rv_rate=0.5)


# ---------------------------------------------------------------------------- runtime
def test_check_sumo_reports_version():
    version = check_sumo()
    assert version.split(".")[0].isdigit() and version.count(".") >= 2


def test_sumo_command_has_explicit_options(grid_net, tmp_path):
    routes = tmp_path / "r.rou.xml"
    routes.write_text("<routes/>")
    cmd = sumo_command(grid_net, routes, step_length=0.5, seed=7, extra=["--threads", "1"])

    def value(flag):
        return cmd[cmd.index(flag) + 1]

    assert value("--seed") == "7" and value("--step-length") == "0.5"
    assert value("--collision.action") == "warn" and value("--collision.check-junctions") == "true"
    assert value("--time-to-teleport") == "-1" and value("--no-step-log") == "true"
    assert "--no-warnings" in cmd and cmd[-2:] == ["--threads", "1"]
    assert "--no-warnings" not in sumo_command(grid_net, routes, no_warnings=False)
    assert value("--net-file") == str(grid_net)


def test_missing_net_file_names_the_file(tmp_path, departures):
    missing = tmp_path / "no_such_dir" / "missing.net.xml"
    with pytest.raises(FileNotFoundError, match="missing.net.xml"):
        sumo_command(missing, None)
    with pytest.raises(FileNotFoundError, match="missing.net.xml"):
        replay_departures_isolated(missing, departures)
    # Inside the child the same check surfaces through the isolation error.
    with pytest.raises(SumoRunError, match="missing.net.xml") as info:
        run_isolated(replay_departures, {"net_path": str(missing), "departures": departures})
    assert info.value.kind == "exception" and info.value.exc_type == "FileNotFoundError"


# ----------------------------------------------------------------------------- replay
def test_replay_conservation(grid_net, departures):
    r = replay_departures_isolated(grid_net, departures, step_length=1.0, timeout=120)
    assert r["sumo_version"] == check_sumo()
    assert r["steps"] == 120 and r["end_time"] == pytest.approx(120.0)
    assert r["departures"] == len(departures)
    assert r["inserted"] > 0 and r["arrived"] > 0
    assert r["still_queued_for_insertion"] > 0  # the demand exceeds what can be inserted
    # Per-step SUMO counters, summed, must balance.
    assert r["inserted"] == r["arrived"] + r["still_in_network"]
    assert r["departures"] == r["inserted"] + r["still_queued_for_insertion"] + r["not_yet_due"]
    assert r["unaccounted"] == 0 and r["in_teleport"] == 0
    assert r["teleports"] == 0 and r["collisions"] == 0
    assert r["vehicle_updates"] > 0 and r["wall_s"] > 0 and r["startup_s"] > 0
    assert r["trajectories"] is None


def test_replay_half_step_still_balances(grid_net, departures):
    r = replay_departures_isolated(grid_net, departures, step_length=0.5, duration=60.0, timeout=120)
    assert r["steps"] == 120 and r["end_time"] == pytest.approx(60.0)
    assert r["inserted"] == r["arrived"] + r["still_in_network"]
    assert r["departures"] == r["inserted"] + r["still_queued_for_insertion"] + r["not_yet_due"]
    assert r["not_yet_due"] == int(np.count_nonzero(departures.time > 59.5 + 1e-6))


def test_same_seed_same_trajectories(grid_net, departures):
    kw = dict(net_path=str(grid_net), departures=departures, duration=90.0, seed=11, record_every=1)
    a, b = run_isolated_many(replay_departures, [kw, kw], max_workers=2, timeout=120)
    ta, tb = a.unwrap()["trajectories"], b.unwrap()["trajectories"]
    assert len(ta["time"]) == 90 and ta["offsets"][-1] == len(ta["speed"]) > 0
    assert a.value["vehicle_updates"] == len(ta["speed"])  # one row per vehicle per recorded step
    for key in ("time", "offsets", "vehicle_id", "vehicle_index", "lane_id", "lane_position", "speed"):
        np.testing.assert_array_equal(ta[key], tb[key], err_msg=key)
    assert (ta["vehicle_index"] >= 0).all()
    assert {v.split("_")[0] for v in ta["vehicle_id"].tolist()} == {"hv", "rv"}
    k = 30  # rows of one step are ordered by departure index
    rows = ta["vehicle_index"][ta["offsets"][k]:ta["offsets"][k + 1]]
    assert (np.diff(rows) > 0).all()


@pytest.mark.skipif(shutil.which("sumo") is None and not os.environ.get("SUMO_HOME"), reason="no sumo binary")
def test_traci_matches_libsumo(grid_net, departures):
    kw = dict(net_path=str(grid_net), departures=departures, duration=40.0, seed=5, record_every=5)
    lib, tra = run_isolated_many(replay_departures, [kw, dict(kw, use_traci=True)], max_workers=2, timeout=120)
    a, b = lib.unwrap(), tra.unwrap()
    assert b["backend"] == "traci" and a["backend"] == "libsumo"
    for key in ("inserted", "arrived", "still_in_network", "still_queued_for_insertion", "vehicle_updates"):
        assert a[key] == b[key], key
    np.testing.assert_array_equal(a["trajectories"]["vehicle_id"], b["trajectories"]["vehicle_id"])
    np.testing.assert_allclose(a["trajectories"]["lane_position"], b["trajectories"]["lane_position"])


# -------------------------------------------------------------------------- isolation
# Child functions are stdlib callables (partials pickle by reference), so the spawned
# children never need to import this test module.
RAISES = functools.partial(int, "boom-42")  # ValueError: invalid literal for int() ...: 'boom-42'
EXITS_3 = functools.partial(os._exit, 3)
SEGFAULTS = functools.partial(ctypes.string_at, 0)
SLEEPS = functools.partial(time.sleep, 60)


def test_isolated_returns_value():
    assert run_isolated(functools.partial(divmod, 17, 5)) == (3, 2)
    assert run_isolated(dict, {"a": 1}) == {"a": 1}


def test_isolated_reports_child_exception():
    with pytest.raises(SumoRunError, match="boom-42") as info:
        run_isolated(RAISES)
    err = info.value
    assert err.kind == "exception" and err.exc_type == "ValueError"
    assert "boom-42" in err.exc_message and "Traceback" in err.child_traceback


def test_isolated_os_exit_is_a_failure_not_a_hang():
    t0 = time.monotonic()
    with pytest.raises(SumoRunError, match="code 3") as info:
        run_isolated(EXITS_3, timeout=60)
    assert info.value.kind == "crash" and info.value.exitcode == 3
    assert time.monotonic() - t0 < 30


def test_isolated_timeout_kills_the_child():
    t0 = time.monotonic()
    with pytest.raises(SumoRunError, match="timed out") as info:
        run_isolated(SLEEPS, timeout=1.0)
    assert info.value.kind == "timeout"
    assert time.monotonic() - t0 < 30


def test_isolated_many_keeps_going_after_failures():
    jobs = [RAISES, EXITS_3, SEGFAULTS, functools.partial(divmod, 9, 4), SLEEPS]
    # One function for all slots: each kwargs names the callable to run.
    results = run_isolated_many(invoke, [{"target": f} for f in jobs], max_workers=3, timeout=5.0)
    assert [r.index for r in results] == list(range(len(jobs)))
    kinds = [None if r.ok else r.error.kind for r in results]
    assert kinds == ["exception", "crash", "crash", None, "timeout"]
    assert results[1].error.exitcode == 3
    assert results[2].error.exitcode < 0 and results[2].error.signal_name == "SIGSEGV"
    assert results[3].value == (2, 1)
    with pytest.raises(SumoRunError):
        results[0].unwrap()


def test_unpicklable_argument_fails_in_the_parent():
    with pytest.raises(SumoRunError, match="pickled") as info:
        run_isolated(dict, {"f": lambda: None})  # lambdas cannot be pickled
    assert info.value.kind == "start"

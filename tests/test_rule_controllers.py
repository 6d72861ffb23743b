"""The rule-based plug-ins of examples/ keep the promises their docs make, on a small grid."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from narl_highway.semantics import GO, STOP
from narl_highway.simulation import make_engine

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load(name):
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run(controller, watch, scenario="grid-2x2", duration=300.0):
    eng = make_engine(scenario, duration=duration, seed=3, rv_rate=0.6, junction_mode="rv", measure_start=100.0)

    def wrapped(engine):
        veh, act = controller(engine)
        watch(engine, np.asarray(veh), np.asarray(act))
        return veh, act

    eng.run(wrapped)
    return eng.metrics.summary()


def test_safe_platoon_never_sends_an_rv_in_front_of_a_priority_foe():
    platoon = _load("platoon")
    ctrl = platoon.SafePlatoon()
    seen = {"go": 0, "held": 0}

    def watch(engine, veh, act):
        req = engine.decision_requests()
        assert np.array_equal(req["vehicle"], veh)  # every awaiting RV is answered
        danger = ctrl._foe_driving_in(engine, veh)
        served = req["direction"] == ctrl.served[req["intersection"]]
        assert not (danger & (act == GO)).any()  # Go only where no foe with priority drives in
        seen["go"] += int((act == GO).sum())
        seen["held"] += int((served & danger).sum())  # served, but held by the guard

    s = _run(ctrl, watch)
    assert seen["go"] > 0 and seen["held"] > 0 and s["passages"] > 0
    with pytest.raises(ValueError, match="max_green"):
        platoon.Platoon(max_green=0)


def test_plain_platoon_is_unchanged_by_the_guard_option():
    platoon = _load("platoon")
    a = _run(platoon.Platoon(), lambda *a: None, duration=200.0)
    b = _run(platoon.Platoon(safe=False), lambda *a: None, duration=200.0)
    assert a["mean_waiting"] == b["mean_waiting"] and a["passages"] == b["passages"]


@pytest.mark.parametrize("default", ["go", "rules"])
def test_gap_reservation_stops_only_for_a_starved_vehicle_and_only_rvs_that_can_halt(default):
    gap = _load("gap_reservation")
    ctrl = gap.GapReservation(threshold=5.0, default=default)
    seen = {"stop": 0}

    def watch(engine, veh, act):
        req = engine.decision_requests()
        order = np.argsort(req["vehicle"])
        idx = order[np.searchsorted(req["vehicle"][order], veh)]
        stop = act == STOP
        if stop.any():
            zone = engine.zone_members()
            assert (engine.zone_wait[zone] >= ctrl.threshold).any()  # someone is starved
            d, v = req["distance"][idx][stop], req["speed"][idx][stop]
            assert (d >= v ** 2 / (2 * ctrl.comfort_decel)).all()  # each can halt comfortably
            assert (engine.zone_wait[veh[stop]] < ctrl.threshold).all()  # none is starved itself
        if default == "go":
            assert len(veh) == len(req["vehicle"])
        seen["stop"] += int(stop.sum())

    s = _run(ctrl, watch)
    assert seen["stop"] > 0 and s["passages"] > 0
    with pytest.raises(ValueError, match="default"):
        gap.GapReservation(default="maybe")


def test_the_fcfs_shield_keeps_a_go_only_where_fcfs_grants_it_and_every_stop():
    """shield_actions (the env's action_shield='fcfs'): whatever the policy answers, a Go
    survives only where FCFS answers Go for that RV, and a Stop stays a Stop."""
    from narl_highway.engine.controllers import FirstComeFirstServed, shield_actions

    fcfs = FirstComeFirstServed()
    rng = np.random.default_rng(0)
    seen = {"vetoed": 0, "kept": 0}

    def shielded_random(engine):
        req = engine.decision_requests()
        veh = req["vehicle"]
        want = rng.integers(0, 2, len(veh)).astype(np.int8)
        out = shield_actions(engine, veh, want, fcfs)
        f_veh, f_act = fcfs(engine)
        granted = dict(zip(f_veh.tolist(), f_act.tolist()))
        for v, w, o in zip(veh.tolist(), want.tolist(), out.tolist()):
            assert o == (GO if (w == GO and granted[v] == GO) else STOP)
            seen["vetoed"] += w == GO and o == STOP
            seen["kept"] += o == GO
        return veh, out

    eng = make_engine("grid-2x2", duration=300.0, seed=3, rv_rate=0.6, junction_mode="rv", measure_start=100.0)
    eng.run(shielded_random)
    assert seen["vetoed"] > 50 and seen["kept"] > 50, seen
    assert len(shield_actions(eng, np.zeros(0, np.int64), np.zeros(0, np.int8), fcfs)) == 0

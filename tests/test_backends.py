"""Backends by name (narl_highway.backends): the registry, its use by the env and
make_engine, one movement hook per step, and a core that imports no validation code."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from narl_highway import backends
from narl_highway.engine.core import Engine
from narl_highway.envs import NO_ACTION, NarlEnv
from narl_highway.simulation import make_engine


class CountingEngine(Engine):
    """The light engine with its movement counted: the one hook another backend replaces."""

    def _move(self) -> None:
        self.moves = getattr(self, "moves", 0) + 1
        super()._move()


def counting(scenario, variant, departures, config, duration, seed=0):
    return CountingEngine(scenario.lane_graph(variant), scenario.intersections(variant), scenario.routes(variant),
                          departures, config, duration=duration)


@pytest.fixture
def counting_backend():
    backends.register_backend("counting", counting)
    yield "counting"
    backends._BACKENDS.pop("counting")


def test_a_registered_backend_serves_the_env_and_make_engine(cross, counting_backend):
    eng = make_engine(cross, duration=60.0, seed=1, backend=counting_backend, junction_mode="signal")
    eng.run()
    light = make_engine(cross, duration=60.0, seed=1, junction_mode="signal")
    light.run()
    assert type(eng) is CountingEngine and eng.moves == eng.n_steps == 60
    a, b = eng.metrics.summary(), light.metrics.summary()
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k], equal_nan=True) for k in a if k != "window")
    env = NarlEnv({"scenario": cross, "backend": counting_backend, "duration": 30.0, "warmup": 0.0})
    obs, info = env.reset(seed=0)
    truncated = False
    while not truncated:
        obs, _, _, truncated, info = env.step(np.where(info["action_mask"], 1, NO_ACTION))
    assert type(env.engine) is CountingEngine and env.engine.moves == 30


def test_unknown_backends_are_clear_errors(cross):
    from narl_highway.envs import ConfigError

    with pytest.raises(ValueError, match="unknown backend 'carla'; known: light, sumo"):
        make_engine(cross, duration=10.0, backend="carla")
    with pytest.raises(ConfigError, match="config key 'backend' must be one of"):
        NarlEnv({"scenario": cross, "backend": "carla", "duration": 10.0, "warmup": 0.0})


def test_the_core_imports_no_validation_code():
    code = ("import sys, narl_highway.envs, narl_highway.simulation, narl_highway.backends, narl_highway.cli; "
            "print(sorted(m for m in sys.modules if 'validation' in m or m.split('.')[0] in ('libsumo', 'traci')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"

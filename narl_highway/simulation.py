"""Assemble a run: scenario + departures + engine configuration."""
from __future__ import annotations

from dataclasses import replace

from .backends import create_engine
from .demand import Departures, generate_departures
from .engine.config import EngineConfig
from .engine.core import Engine
from .scenario import Scenario, load_scenario


def make_departures(scenario: Scenario, duration: float = 1500.0, seed: int = 0, rv_rate: float = 0.0,
                    demand_scale: float = 1.0) -> Departures:
    return generate_departures(scenario.demand, duration=duration, seed=seed, rv_rate=rv_rate, demand_scale=demand_scale)


def prepare_run(scenario: Scenario | str, departures: Departures | None = None, config: EngineConfig | None = None,
                duration: float = 1500.0, seed: int = 0, rv_rate: float = 0.0, demand_scale: float = 1.0,
                **overrides) -> tuple[Scenario, Departures, EngineConfig, str]:
    """(scenario, departures, validated config, net variant) for one run; shared by both backends."""
    if isinstance(scenario, str):
        scenario = load_scenario(scenario)
    config = replace(config or EngineConfig(), **overrides)
    config.validate()
    if departures is None:
        departures = make_departures(scenario, duration, seed, rv_rate, demand_scale)
    return scenario, departures, config, config.net_variant


def make_engine(scenario: Scenario | str, departures: Departures | None = None, config: EngineConfig | None = None,
                duration: float = 1500.0, seed: int = 0, rv_rate: float = 0.0, demand_scale: float = 1.0, *,
                backend: str = "light", **overrides) -> Engine:
    """An engine of ``backend`` (:mod:`narl_highway.backends`) on the network variant that
    matches the junction mode (signal -> signalized); ``seed`` draws the departures (and
    is SUMO's seed)."""
    scenario, departures, config, v = prepare_run(scenario, departures, config, duration, seed, rv_rate, demand_scale,
                                                  **overrides)
    return create_engine(backend, scenario, v, departures, config, departures.duration, seed)

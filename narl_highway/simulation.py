"""Assemble a run: scenario + departures + engine configuration."""
from __future__ import annotations

from dataclasses import replace

from .demand import Departures, generate_departures
from .engine.config import EngineConfig
from .engine.core import Engine
from .scenario import Scenario, load_scenario


def make_departures(scenario: Scenario, duration: float = 1500.0, seed: int = 0, rv_rate: float = 0.0,
                    demand_scale: float = 1.0) -> Departures:
    return generate_departures(scenario.demand, duration=duration, seed=seed, rv_rate=rv_rate, demand_scale=demand_scale)


def make_engine(scenario: Scenario | str, departures: Departures | None = None, config: EngineConfig | None = None,
                duration: float = 1500.0, seed: int = 0, rv_rate: float = 0.0, demand_scale: float = 1.0, **overrides) -> Engine:
    """An engine on the network variant that matches the junction mode (signal -> signalized)."""
    if isinstance(scenario, str):
        scenario = load_scenario(scenario)
    config = replace(config or EngineConfig(), **overrides)
    config.validate()
    if departures is None:
        departures = make_departures(scenario, duration, seed, rv_rate, demand_scale)
    v = config.net_variant
    return Engine(scenario.lane_graph(v), scenario.intersections(v), scenario.routes(v), departures, config,
                  duration=departures.duration)

"""Assemble a run: scenario + departures + engine configuration."""
from __future__ import annotations

import math
from dataclasses import replace

from .backends import create_engine
from .demand import Departures, check_departure_count, generate_departures
from .engine.config import EngineConfig
from .engine.core import Engine
from .scenario import Scenario, load_scenario

#: Most bytes the per-step records of one run may take (the metrics keep, for every step, a
#: row of 12 bytes per controlled intersection plus 12): 2 GB is about 9 million steps (100
#: days at 1 s) on Colorado Springs; a run that long is a typo (``--duration 1e12``), refused
#: up front rather than a MemoryError.
MAX_STEP_RECORD_BYTES = 2_000_000_000


def step_record_bytes(n_steps: int, n_intersections: int) -> int:
    return int(n_steps) * (12 * int(n_intersections) + 12)


def check_run_length(duration: float, step_length: float, n_intersections: int = 0) -> int:
    """The number of steps of a run of ``duration`` s, refusing a duration that is not a
    whole number of steps (the engine would round it without a word) or whose per-step
    records exceed :data:`MAX_STEP_RECORD_BYTES`."""
    duration, step_length = float(duration), float(step_length)
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a finite number of seconds > 0, got {duration!r}")
    if not (math.isfinite(step_length) and step_length > 0):
        raise ValueError(f"step length must be a finite number of seconds > 0, got {step_length!r}")
    steps = duration / step_length
    n = round(steps)
    if n < 1:
        raise ValueError(f"duration {duration:g} s is shorter than one step ({step_length:g} s)")
    if abs(steps - n) > 1e-9 * steps:  # relative: 1500 / 0.1 is 15000.000000000002
        raise ValueError(f"duration {duration:g} s is not a multiple of the step length {step_length:g} s "
                         f"({steps:.6g} steps); use e.g. {n * step_length:g} s")
    need = step_record_bytes(n, n_intersections)
    if need > MAX_STEP_RECORD_BYTES:
        raise ValueError(f"duration {duration:g} s at step {step_length:g} s is {n:,.4g} steps, whose per-step metrics "
                         f"would take ~{need / 1e9:,.3g} GB; the limit is {MAX_STEP_RECORD_BYTES / 1e9:g} GB "
                         "(narl_highway.simulation.MAX_STEP_RECORD_BYTES): shorten the duration")
    return n


def check_run_size(scenario: Scenario, duration: float, step_length: float = 1.0, demand_scale: float = 1.0) -> None:
    """Refuse up front a run that the engine would round (duration not a whole number of
    steps) or that would not fit in memory (steps, departures); see :func:`check_run_length`
    and :func:`narl_highway.demand.check_departure_count`."""
    check_run_length(duration, step_length, len(scenario.controlled))
    check_departure_count(scenario.demand, duration, demand_scale)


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
    check_run_length(departures.duration if departures is not None else duration, config.step_length,
                     len(scenario.controlled))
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

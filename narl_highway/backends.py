"""Simulation backends, chosen by name: ``light`` (the vectorized engine) and ``sumo``
(libsumo moves the vehicles: :mod:`narl_highway.validation.sumo_backend`).

A backend is a factory ``(scenario, variant, departures, config, duration, seed,
**options) -> engine`` for one run on the compiled network ``variant`` of a scenario.
Every engine has the interface of :class:`narl_highway.engine.core.Engine` (``step``,
``run``, ``decision_requests``, ``metrics``, ``last_entries``, ...) and a ``close()``
when it holds resources. A backend outside the core is registered by a dotted path
(``"package.module:function"``) that is imported on first use, so importing the core
never imports the validation layer (or libsumo).
"""
from __future__ import annotations

import importlib
from typing import Callable

__all__ = ["register_backend", "backend_names", "get_backend", "create_engine"]


def _light(scenario, variant: str, departures, config, duration: float, seed: int = 0):
    from .engine.core import Engine

    return Engine(scenario.lane_graph(variant), scenario.intersections(variant), scenario.routes(variant), departures,
                  config, duration=duration)


#: name -> factory, or the dotted path of one (imported on first use)
_BACKENDS: dict[str, Callable | str] = {
    "light": _light,
    "sumo": "narl_highway.validation.sumo_backend:sumo_engine",
}


def register_backend(name: str, factory: Callable | str) -> None:
    """Add (or replace) the backend ``name``: a factory, or its dotted path ``module:function``."""
    _BACKENDS[name] = factory


def backend_names() -> tuple[str, ...]:
    return tuple(_BACKENDS)


def get_backend(name: str) -> Callable:
    """The factory of backend ``name`` (importing its module on first use)."""
    if name not in _BACKENDS:
        raise ValueError(f"unknown backend {name!r}; known: {', '.join(_BACKENDS)}")
    factory = _BACKENDS[name]
    if isinstance(factory, str):
        module, _, attr = factory.partition(":")
        factory = _BACKENDS[name] = getattr(importlib.import_module(module), attr)
    return factory


def create_engine(name: str, scenario, variant: str, departures, config, duration: float, seed: int = 0, **options):
    """An engine of backend ``name`` for one run (see the module doc)."""
    return get_backend(name)(scenario, variant, departures, config, duration, seed, **options)

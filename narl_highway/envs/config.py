"""Environment configuration: highway-env style nested dicts, deep-merged and validated.

``NarlEnv.default_config()`` returns the full dict (units in its comments). A user passes
a (partial, possibly nested) override dict; :func:`merge_config` copies the defaults and
applies the overrides recursively:

- a key that does not exist in the defaults is an error that names it (``reward.alfa``);
- a nested dict given partially keeps the other defaults of that level;
- a dict given where the default is a scalar (or the reverse) is an error;
- ``FREEFORM`` keys (``engine``) take any sub-keys; they are checked later against the
  engine's own configuration fields.

:func:`validate_config` then checks every value (types, ranges, consistency) and raises
:class:`ConfigError` with the key path in the message.
"""
from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path

from ..backends import backend_names
from ..semantics import JUNCTION_MODES
from .observation import OBSERVATIONS

#: keys whose value is a dict with free sub-keys (validated elsewhere)
FREEFORM = frozenset({"engine"})

OBSERVATION_TYPES = tuple(OBSERVATIONS)
#: spellings of earlier versions, refused with the one name (semantics.JUNCTION_MODES)
_OLD_MODE_NAMES = {"signalized": "signal", "unsignalized": "priority"}
RENDER_VIEWS = ("network", "intersection")
WARMUP_CONTROLLERS = (None, "always_go", "fcfs")
#: None: the agents' actions as given; "fcfs": a Go is kept only where FCFS would grant it
ACTION_SHIELDS = (None, "fcfs")
LOCAL_WAITING = ("own", "net")
#: engine config fields the env sets from its own top-level keys
ENGINE_KEYS_OWNED = frozenset({"step_length", "junction_mode", "control_zone_length", "measure_start"})


class ConfigError(ValueError):
    """An unknown configuration key or an invalid value; the message names the key."""


def merge_config(defaults: dict, overrides: dict | None, path: str = "") -> dict:
    """Deep copy of ``defaults`` with ``overrides`` applied recursively (see module doc)."""
    out = copy.deepcopy(defaults)
    if overrides is None:
        return out
    if not isinstance(overrides, dict):
        raise ConfigError(f"config{' ' + path.rstrip('.') if path else ''} must be a dict, got {type(overrides).__name__}")
    for key, value in overrides.items():
        name = f"{path}{key}"
        if key not in defaults:
            known = ", ".join(sorted(map(str, defaults)))
            raise ConfigError(f"unknown config key {name!r}; known keys{' of ' + path.rstrip('.') if path else ''}: {known}")
        base = defaults[key]
        if key in FREEFORM and not path:
            if not isinstance(value, dict):
                raise ConfigError(f"config key {name!r} must be a dict, got {type(value).__name__}")
            merged = copy.deepcopy(base)
            merged.update(copy.deepcopy(value))
            out[key] = merged
        elif isinstance(base, dict):
            if not isinstance(value, dict):
                raise ConfigError(f"config key {name!r} is a section; pass a dict, got {value!r}")
            out[key] = merge_config(base, value, name + ".")
        else:
            if isinstance(value, dict):
                raise ConfigError(f"config key {name!r} is not a section; got a dict {value!r}")
            out[key] = value if _is_scenario_like(value) else copy.deepcopy(value)
    return out


def _is_scenario_like(value) -> bool:
    return hasattr(value, "lane_graph") and hasattr(value, "demand")


# ----------------------------------------------------------------------------------------
def _num(cfg: dict, key: str, low: float | None = None, high: float | None = None, low_open=False, high_open=False,
         integer=False, allow_none=False):
    value = cfg
    for part in key.split("."):
        value = value[part]
    if value is None and allow_none:
        return None
    ok_type = isinstance(value, (int, float)) and not isinstance(value, bool)
    if integer:
        ok_type = isinstance(value, int) and not isinstance(value, bool)
    if not ok_type or not math.isfinite(value):
        raise ConfigError(f"config key {key!r} must be a finite {'integer' if integer else 'number'}, got {value!r}")
    if low is not None and (value < low or (low_open and value == low)):
        raise ConfigError(f"config key {key!r} must be {'>' if low_open else '>='} {low:g}, got {value!r}")
    if high is not None and (value > high or (high_open and value == high)):
        raise ConfigError(f"config key {key!r} must be {'<' if high_open else '<='} {high:g}, got {value!r}")
    return value


def validate_config(cfg: dict) -> None:
    """Check every value of a merged config; raise :class:`ConfigError` naming the key."""
    sc = cfg["scenario"]
    if not (sc is None or isinstance(sc, (str, Path)) or _is_scenario_like(sc)):
        raise ConfigError(f"config key 'scenario' must be a scenario name, a folder path or a Scenario, got {sc!r}")
    if cfg["backend"] not in backend_names():
        raise ConfigError(f"config key 'backend' must be one of {backend_names()}, got {cfg['backend']!r}")
    mode = cfg["junction_mode"]
    if mode not in JUNCTION_MODES:
        hint = f" ({mode!r} is now spelled {_OLD_MODE_NAMES[mode]!r})" if mode in _OLD_MODE_NAMES else ""
        raise ConfigError(f"config key 'junction_mode' must be one of {JUNCTION_MODES}{hint}, got {mode!r}")
    _num(cfg, "rv_rate", 0.0, 1.0)
    _num(cfg, "demand_scale", 0.0, low_open=True)
    _num(cfg, "duration", 0.0, low_open=True)
    _num(cfg, "warmup", 0.0)
    if cfg["warmup"] >= cfg["duration"]:
        raise ConfigError(f"config key 'warmup' ({cfg['warmup']} s) must be shorter than 'duration' ({cfg['duration']} s)")
    _num(cfg, "step_length", 0.0, 5.0, low_open=True)
    _num(cfg, "decision_interval", 0.0, low_open=True)
    ratio = cfg["decision_interval"] / cfg["step_length"]
    if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
        raise ConfigError(f"config key 'decision_interval' ({cfg['decision_interval']} s) must be a positive multiple "
                          f"of 'step_length' ({cfg['step_length']} s)")
    _num(cfg, "control_zone_length", 0.0, 500.0, low_open=True)
    _num(cfg, "seed", 0, integer=True)
    _num(cfg, "max_rvs", 1, integer=True, allow_none=True)
    if not isinstance(cfg["skip_idle"], bool):
        raise ConfigError(f"config key 'skip_idle' must be a bool, got {cfg['skip_idle']!r}")
    if cfg["warmup_controller"] not in WARMUP_CONTROLLERS:
        raise ConfigError(f"config key 'warmup_controller' must be one of {WARMUP_CONTROLLERS}, got {cfg['warmup_controller']!r}")
    if cfg["action_shield"] not in ACTION_SHIELDS:
        raise ConfigError(f"config key 'action_shield' must be one of {ACTION_SHIELDS}, got {cfg['action_shield']!r}")
    obs = cfg["observation"]
    if obs["type"] not in OBSERVATION_TYPES:
        raise ConfigError(f"config key 'observation.type' must be one of {OBSERVATION_TYPES}, got {obs['type']!r}")
    _num(cfg, "observation.wait_scale", 0.0, low_open=True)
    _num(cfg, "observation.queue_scale", 0.0, low_open=True, allow_none=True)
    _num(cfg, "reward.alpha", 0.0, allow_none=True)
    _num(cfg, "reward.p_target", 0.0, 1.0, allow_none=True)
    _num(cfg, "reward.p_empty", 0.0, 1.0, allow_none=True)
    _num(cfg, "reward.conflict_penalty", 0.0)
    if cfg["reward"]["local_waiting"] not in LOCAL_WAITING:
        raise ConfigError(f"config key 'reward.local_waiting' must be one of {LOCAL_WAITING}, "
                          f"got {cfg['reward']['local_waiting']!r}")
    r = cfg["render"]
    if r["view"] not in RENDER_VIEWS:
        raise ConfigError(f"config key 'render.view' must be one of {RENDER_VIEWS}, got {r['view']!r}")
    if r["intersection"] is not None and not isinstance(r["intersection"], (int, str)):
        raise ConfigError(f"config key 'render.intersection' must be an index, a junction id or None, got {r['intersection']!r}")
    _num(cfg, "render.width", 64, 4096, integer=True)
    _num(cfg, "render.height", 64, 4096, integer=True)
    _num(cfg, "render.zoom_radius", 5.0)
    for key in ("substep_frames", "overlay"):
        if not isinstance(r[key], bool):
            raise ConfigError(f"config key 'render.{key}' must be a bool, got {r[key]!r}")
    if r["vehicle_graphics"] not in ("auto", "highway_env", "simple"):
        raise ConfigError(f"config key 'render.vehicle_graphics' must be 'auto', 'highway_env' or 'simple', "
                          f"got {r['vehicle_graphics']!r}")
    engine_overrides(cfg)  # checks the free-form engine section


def engine_overrides(cfg: dict) -> dict:
    """The ``engine`` section as EngineConfig keyword overrides (vehicle types as VehicleType)."""
    from ..engine.config import EngineConfig
    from ..semantics import VehicleType

    fields = {f.name for f in dataclasses.fields(EngineConfig)}
    out = {}
    for key, value in cfg["engine"].items():
        if key in ENGINE_KEYS_OWNED:
            raise ConfigError(f"config key 'engine.{key}' is set by the top-level key "
                              f"{'warmup' if key == 'measure_start' else key!r}; set it there")
        if key not in fields:
            raise ConfigError(f"unknown config key 'engine.{key}'; known: {', '.join(sorted(fields - ENGINE_KEYS_OWNED))}")
        if key in ("hv", "rv") and isinstance(value, dict):
            vt_fields = {f.name for f in dataclasses.fields(VehicleType)}
            bad = sorted(set(value) - vt_fields)
            if bad:
                raise ConfigError(f"unknown config key 'engine.{key}.{bad[0]}'; known: {', '.join(sorted(vt_fields))}")
            base = getattr(EngineConfig(), key)
            value = dataclasses.replace(base, **value)
        out[key] = value
    return out

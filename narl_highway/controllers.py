"""The controller protocol, the ``--controller`` spec resolver, and the one run path.

**The protocol.** A controller answers the RVs that await a decision. It is a callable

    controller(engine) -> (vehicles, actions)

called by the engine at every step where RVs await a decision (``rv`` junction mode
only). Inputs, all read-only for a controller:

- ``engine.decision_requests()``: the awaiting RVs as arrays of one length: ``vehicle``
  (slot ids), ``intersection`` (controlled-intersection index), ``direction`` (global
  direction index), ``movement``, ``distance`` (m to the stop line), ``speed``, current
  ``command`` (-1 none);
- the engine's state views: ``engine.time``, ``engine.dt``, ``engine.active``,
  ``engine.lane``, ``engine.pos``, ``engine.speed``, ``engine.zone_wait`` (s waited in the
  current control zone), ``engine.rv_cmd``, ``engine.inter`` (the controlled
  intersections: ``n``, directions), ``engine.graph`` (lanes and links),
  ``engine.link_occupancy()``.

Output: ``vehicles`` (ids, a subset of the requests, each at most once) and ``actions``
of the same length, Stop (0) or Go (1) (:mod:`narl_highway.semantics`). A request left
unanswered keeps its current command (Stop until told Go); a command holds until the RV
enters its junction. A controller never writes engine state.

Everything that answers RVs follows it: the rule-based controllers
(:mod:`narl_highway.engine.controllers`), every plug-in, and a trained checkpoint
(:class:`narl_highway.agents.policy.PolicyController` builds the awaiting RVs'
observation rows from the engine's views, as the env does, and answers with the
policy's greedy action; the same results as through the env, to the digit).

**Specs** (:func:`resolve_controller`), as ``--controller`` takes them:

- a built-in name: ``hv_signalized`` and ``hv_unsignalized`` (the HV baselines:
  pre-timed signals, right-of-way rules; no RVs by default), ``always_go``, ``fcfs``;
- ``module:attr``: ``attr`` imported from the importable module ``module``;
- ``path/to/file.py:Name``: ``Name`` loaded from that file (importlib);
- ``path/to/checkpoint.pt``: a trained policy.

An attribute that is a class is instantiated with no arguments, once per run (so a
controller that keeps state, such as a platoon rule, starts each run fresh; it may size
its state from the engine on its first call). What it returns is checked at every call,
with an error naming the controller.
"""
from __future__ import annotations

import importlib
import importlib.util
import inspect
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np

from .semantics import GO, STOP

#: controller name -> engine junction mode; every other controller answers RVs (``rv``).
#: The one place a controller name is mapped to a junction mode.
BASELINE_MODES = {"hv_signalized": "signal", "hv_unsignalized": "priority"}
RULE_NAMES = ("always_go", "fcfs")
BUILTIN_NAMES = (*BASELINE_MODES, *RULE_NAMES)
DEFAULT_RV_RATE = 0.6


class ControllerError(ValueError):
    """A controller spec that does not resolve, or a controller that broke the protocol."""


def junction_mode(name: str) -> str:
    """The engine junction mode a controller named ``name`` runs in: the HV baselines'
    own (signal, priority), else ``rv``."""
    return BASELINE_MODES.get(name, "rv")


@dataclass
class Resolved:
    """A resolved controller spec: what a run needs to know about its controller."""

    name: str  # for tables and progress bars
    spec: str
    mode: str  # engine junction mode: signal | priority | rv
    controller: Optional[Callable] = None  # protocol callable (rv mode), None for an HV baseline
    factory: Optional[Callable] = None  # makes a fresh controller for each run (classes)
    path: Optional[Path] = None  # the file a plug-in or checkpoint came from

    @property
    def answers_rvs(self) -> bool:
        return self.mode == "rv"

    @property
    def is_checkpoint(self) -> bool:
        return self.path is not None and self.path.suffix == ".pt"

    @property
    def default_rv_rate(self) -> float:
        return DEFAULT_RV_RATE if self.answers_rvs else 0.0

    def fresh(self) -> Optional[Callable]:
        """The protocol callable for one run, checked (None for the HV baselines)."""
        if not self.answers_rvs:
            return None
        ctrl = self.factory() if self.factory is not None else self.controller
        if not callable(ctrl):
            raise ControllerError(f"controller {self.name!r} ({self.spec}): {type(ctrl).__name__} instance is not "
                                  "callable; a controller is a callable controller(engine) -> (vehicles, actions)")
        return CheckedController(ctrl, self.name)


class CheckedController:
    """Wraps a protocol callable: what it returns is checked, errors name the controller."""

    def __init__(self, controller: Callable, name: str):
        self.controller, self.name = controller, name

    def __call__(self, engine):
        out = self.controller(engine)
        where = f"controller {self.name!r} at t = {engine.time:g} s"
        if not (isinstance(out, tuple) and len(out) == 2):
            raise ControllerError(f"{where} returned {type(out).__name__}"
                                  f"{'' if not isinstance(out, (tuple, list)) else f' of length {len(out)}'}; "
                                  "it must return a tuple (vehicles, actions)")
        veh, act = np.asarray(out[0]), np.asarray(out[1])
        if veh.ndim != 1 or act.ndim != 1 or len(veh) != len(act):
            raise ControllerError(f"{where} returned vehicles of shape {veh.shape} and actions of shape {act.shape}; "
                                  "both must be 1-D arrays of one length")
        if len(veh):
            if not np.issubdtype(veh.dtype, np.integer):
                raise ControllerError(f"{where} returned vehicles of dtype {veh.dtype}; they are integer ids")
            bad = ~np.isin(act, (STOP, GO))
            if bad.any():
                raise ControllerError(f"{where} returned actions {np.unique(act[bad])[:5].tolist()}; "
                                      "actions are 0 (Stop) or 1 (Go)")
            asked = engine.decision_requests()["vehicle"]
            stray = ~np.isin(veh, asked)
            if stray.any():
                raise ControllerError(f"{where} answered vehicles {veh[stray][:10].tolist()} that do not await a "
                                      "decision (answer only engine.decision_requests()['vehicle'])")
            if len(np.unique(veh)) != len(veh):
                raise ControllerError(f"{where} gave a vehicle more than one command")
        return out


def _load_file(path: Path):
    name = f"narl_plugin_{abs(hash(str(path.resolve())))}"
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ControllerError(f"cannot load {path} as a Python file")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses and pickling look the module up by name
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        del sys.modules[name]
        raise ControllerError(f"loading {path} failed: {type(exc).__name__}: {exc}") from exc
    return module


def resolve_controller(spec: str, name: str | None = None, device: str = "auto") -> Resolved:
    """A controller from a spec (see the module doc); ``name`` labels it (default: the
    built-in name, the attribute name or the checkpoint's file stem). Raises
    :class:`ControllerError` (a ValueError) or FileNotFoundError with a clear message."""
    if not isinstance(spec, str) or not spec.strip():
        raise ControllerError(f"controller spec must be a non-empty string, got {spec!r}")
    spec = spec.strip()
    if spec in BASELINE_MODES:
        return Resolved(name or spec, spec, BASELINE_MODES[spec])
    if spec in RULE_NAMES:
        from .engine.controllers import CONTROLLERS

        return Resolved(name or spec, spec, "rv", factory=CONTROLLERS[spec])
    if spec.endswith(".pt"):
        path = Path(spec)
        if not path.is_file():
            raise FileNotFoundError(f"checkpoint not found: {spec}")
        from .agents.policy import PolicyController

        return Resolved(name or path.stem, spec, "rv", controller=PolicyController(path, device=device), path=path)
    if ":" not in spec:
        import difflib

        close = difflib.get_close_matches(spec, list(BUILTIN_NAMES), n=1, cutoff=0.6)
        hint = f"did you mean {close[0]!r}? " if close else ""
        raise ControllerError(f"unknown controller {spec!r}; {hint}give a built-in name ({', '.join(BUILTIN_NAMES)}), "
                              "module:attr, path/to/file.py:Name or a checkpoint.pt")
    where, attr = spec.rsplit(":", 1)
    if not where or not attr:
        raise ControllerError(f"controller spec {spec!r}: give module:attr or path/to/file.py:Name")
    path = None
    if where.endswith(".py") or "/" in where or "\\" in where:
        path = Path(where)
        if not path.is_file():
            raise FileNotFoundError(f"controller file not found: {where} (in {spec!r})")
        module = _load_file(path)
    else:
        try:
            module = importlib.import_module(where)
        except ImportError as exc:
            raise ControllerError(f"cannot import module {where!r} for controller {spec!r}: {exc}") from exc
    try:
        obj = getattr(module, attr)
    except AttributeError:
        public = sorted(k for k, v in vars(module).items() if not k.startswith("_") and callable(v)
                        and getattr(v, "__module__", None) == module.__name__)
        raise ControllerError(f"{where} has no attribute {attr!r} (controller {spec!r}); "
                              f"callables defined there: {', '.join(public) or 'none'}") from None
    label = name or attr
    if inspect.isclass(obj):
        try:
            inspect.signature(obj).bind()
        except TypeError as exc:
            raise ControllerError(f"controller class {attr} ({spec!r}) must be constructible with no arguments: "
                                  f"{exc}") from None
        except ValueError:  # no signature to inspect (a builtin): try it at run time
            pass
        return Resolved(label, spec, "rv", factory=obj, path=path)
    if not callable(obj):
        raise ControllerError(f"{spec!r} is of type {type(obj).__name__}, not callable; a controller is a callable "
                              "controller(engine) -> (vehicles, actions) or a class making one")
    return Resolved(label, spec, "rv", controller=obj, path=path)


def parse_named_specs(text: str, option: str = "--methods") -> tuple[tuple[str, ...], dict[str, str]]:
    """A comma-separated list of method names and plug-ins ``NAME=SPEC`` (``narl evaluate
    --methods``, ``narl validate --controllers``); a bare spec
    (``file.py:Name``, ``module:attr``, ``x.pt``) is named by its attribute or file stem.
    Returns (methods in order, plug-in name -> spec)."""
    methods, plugins = [], {}
    for item in (x.strip() for x in text.split(",")):
        if not item:
            continue
        if "=" in item:
            name, spec = (x.strip() for x in item.split("=", 1))
            if not name or not spec:
                raise ValueError(f"{option} takes NAME=SPEC for a plug-in, got {item!r}")
        elif ":" in item or item.endswith(".pt"):
            name, spec = (item.rsplit(":", 1)[1] if ":" in item else Path(item).stem), item
        else:
            methods.append(item)
            continue
        if name in plugins:
            raise ValueError(f"plug-in name {name!r} given twice in {option}")
        methods.append(name)
        plugins[name] = spec
    return tuple(methods), plugins


def parse_checkpoint_options(items, option: str = "--checkpoint") -> dict[str, str]:
    """Repeated ``METHOD=PATH`` options (``narl evaluate/validate --checkpoint``,
    ``agents.sweep --checkpoint``) as method -> checkpoint path."""
    out = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name.strip() or not path:
            raise ValueError(f"{option} takes METHOD=PATH, got {item!r}")
        out[name.strip()] = path
    return out


@dataclass
class Episode:
    """The result of :func:`run_episode`."""

    metrics: dict  # engine.metrics.summary()
    wall_s: float  # seconds in the run loop (not building the engine)
    rv_rate: float
    mode: str


def _as_resolved(controller, device: str) -> Resolved:
    if isinstance(controller, Resolved):
        return controller
    if isinstance(controller, str):
        return resolve_controller(controller, device=device)
    if controller is None:
        return Resolved("hv_signalized", "hv_signalized", "signal")
    if callable(controller):
        return Resolved(getattr(controller, "name", getattr(controller, "__name__", type(controller).__name__)),
                        "<callable>", "rv", controller=controller)
    raise ControllerError(f"controller must be a spec or a callable controller(engine) -> (vehicles, actions), got "
                          f"{type(controller).__name__}")


def run_episode(scenario, controller, backend: str = "light", seed: int = 0, *, duration: float = 1500.0,
                measure_start: float = 0.0, rv_rate: float | None = None, demand_scale: float = 1.0,
                progress: Callable | None = None, on_start: Callable | None = None, device: str = "auto",
                **overrides) -> Episode:
    """One run of ``controller`` (a spec, :class:`Resolved` or protocol callable) on
    ``scenario`` with ``backend``; ``seed`` draws the departures. ``rv_rate`` defaults to
    0.6 for controllers that answer RVs and 0 for the HV baselines. ``overrides`` are
    engine config fields (``step_length``, ``control_zone_length``, ``check_invariants``);
    ``on_start(engine)`` is called once before the first step and ``progress(engine)``
    after every step (both read the engine, never write it). The one run path of ``narl
    simulate``, ``evaluate``, ``validate`` and (step by step) ``render``.
    """
    res = _as_resolved(controller, device)
    rv = res.default_rv_rate if rv_rate is None else float(rv_rate)
    from .simulation import make_engine

    ctrl = res.fresh()
    eng = make_engine(scenario, duration=duration, seed=seed, rv_rate=rv, demand_scale=demand_scale, backend=backend,
                      junction_mode=res.mode, measure_start=measure_start, **overrides)
    try:
        check = getattr(res.controller, "check_engine", None)
        if check is not None:  # e.g. a checkpoint trained on another scenario: an error before any step
            check(eng, f"scenario {scenario if isinstance(scenario, str) else scenario.name!r}")
        if on_start is not None:
            on_start(eng)
        t0 = time.perf_counter()
        eng.run(ctrl, progress=progress)
        wall = time.perf_counter() - t0
        summary = eng.metrics.summary()
    finally:
        if hasattr(eng, "close"):
            eng.close()
    return Episode(summary, wall, rv, res.mode)


def example_main(controller, argv: Sequence[str] | None = None) -> dict:
    """``python examples/FILE.py [SCENARIO] [DURATION_S]``: one run of ``controller``
    (seed 0, measured over the last two thirds; default Colorado Springs, 1,500 s), its
    fair-accounting summary printed on one line. Returns the metrics."""
    argv = sys.argv[1:] if argv is None else list(argv)
    scenario = argv[0] if argv else "colorado_springs"
    duration = float(argv[1]) if len(argv) > 1 else 1500.0
    s = run_episode(scenario, controller, seed=0, duration=duration, measure_start=duration / 3).metrics
    print(f"{scenario}: mean waiting {s['mean_waiting']:.2f} s over {s['passages']} passages, "
          f"{s['arrived']} arrived, {s['insertion_queue']} queued for insertion, "
          f"{s['conflicts_controlled']} conflicts, {s['forced_commits']} forced commits")
    return s

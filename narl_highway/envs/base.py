"""NarlEnv: the batched multi-agent gymnasium environment shared by every scenario family.

One environment step is one **decision step**: every RV awaiting a decision (in a control
zone, not yet in the junction) gets a row of the observation array, and one action array
answers all of them, so one forward pass of a shared policy serves every RV.

Arrays (``N = max_rvs``, ``F = obs_dim``):

- ``obs``: float32 ``[N, F]``; row ``j`` is the observation of RV ``info["rv_ids"][j]``
  (see :mod:`narl_highway.envs.observation`); padding rows are zeros.
- ``info["action_mask"]``: bool ``[N]``, True exactly for the rows holding an RV that
  awaits a decision now; ``info["rv_ids"]``: int64 ``[N]``, the RV's engine slot id
  (stable from departure to arrival), -1 for padding. Rows are in increasing RV id.
- ``step(actions)``: int ``[N]``, one entry per row: 0 = Stop, 1 = Go. The awaiting rows
  are always the first ``n = info["action_mask"].sum()`` rows, so a policy can evaluate
  ``obs[:n]`` only.

**Action contract.** ``action_space`` is ``MultiDiscrete([2] * N)`` (0 Stop, 1 Go per row)
and ``step`` accepts every element of it: the entries of rows with ``action_mask`` True
are the decisions of their RVs; the entries of the other rows are ignored (so
``action_space.sample()`` is always a valid action, and gymnasium's ``check_env`` passes).
Rows outside the mask may also hold -1 (:data:`NO_ACTION`, not in the space): the
padding convention of earlier versions, still accepted there and ignored. Rejected with
a ``ValueError`` naming the problem: a wrong shape, non-integer values, any value other
than 0/1 (and -1 outside the mask), -1 for an awaiting RV (it needs a Stop or a Go).

Between decision steps the env advances the engine ``decision_interval / step_length``
sub-steps; commands hold until the RV is decided again or enters its junction. RVs that
reach a control zone during the sub-steps drive by the normal rules (as HVs) until the
next decision step. In ``rv`` mode with ``skip_idle`` (default), when no RV awaits a
decision the env keeps simulating in ``decision_interval`` chunks until one does or the
episode ends, so every returned observation (before the end) has at least one row
(when the episode has RVs at all). With ``warmup_controller`` set, a rule-based
controller answers the RVs until ``warmup`` and the first observation comes after it.
Should more than ``max_rvs`` RVs await at once (the default ``max_rvs`` is a geometric
upper bound, so this needs a small explicit value), the ``max_rvs`` nearest their stop
lines get rows, the others keep their last command (none: normal rules), counted in
``info["overflow"]``.

**Per-RV transitions** (what a replay buffer stores). Each Stop/Go given to an RV at
decision step ``t`` opens a transition ``(rv, obs_row, action)``. It is *closed*, and
reported in ``info["transitions"]`` of the first later step at which one of these holds:

1. the RV entered the junction of that intersection: ``terminated=True`` (its episode
   at this intersection ended); R_conflict is known now; ``next_obs`` is its
   observation w.r.t. its next controlled crossing (zeros if none);
2. the RV has a row again (it awaits another decision): ``terminated=False``,
   ``next_obs`` = that row;
3. the episode hit its time limit: ``truncated=True``, ``next_obs`` = its current
   observation (bootstrap from it).

Otherwise it stays open: an RV that can no longer stop (a forced commit) and has not yet
reached the junction has no row and no closed transition at that step. Rewards:
``reward = R_local + R_conflict + alpha * R_neighbor`` (:mod:`narl_highway.envs.rewards`),
with R_local and R_neighbor evaluated at the decision, R_conflict at the entry. Each
decision is closed exactly once, so the scalar step reward (the sum of the rewards of
the transitions closed at that step) sums, over an episode, to the total reward of all
decisions. ``info["transitions"]`` is a :class:`Transitions` (arrays of equal length,
sorted by RV id; a NamedTuple, so vector envs keep it as one object; its ``env_index``
is 0 here, the copy in :mod:`narl_highway.envs.vector`);
``info["rv_terminated"]`` is its subset with ``terminated=True``.

Per-slot views for logging: ``info["rewards"]`` float32 ``[N]`` and
``info["reward_components"]`` (``R_local``, ``R_conflict``, ``R_neighbor`` unweighted) are
aligned with the rows of the actions *just applied* (``info["prev_rv_ids"]``): the
reward of that row's transition if it closed at this step, 0 and
``info["reward_pending"][j] = True`` if it is still open (it then arrives later, in
``info["transitions"]``).

``terminated`` (episode level) is False (the network never empties before the end of
the demand); ``truncated`` is True at ``duration`` (the time limit), with
``info["metrics"]`` = the engine's summary (headline waiting over the measurement
window ``[warmup, duration]``, per-intersection waiting and RV share, conflicts,
throughput, fair-accounting figures).
"""
from __future__ import annotations

import warnings
from typing import NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ..backends import create_engine
from ..engine.controllers import make_controller, shield_actions
from ..semantics import GO, STOP
from .config import ConfigError, engine_overrides, merge_config, validate_config
from .observation import observation_factory
from .rewards import NarlReward

NO_ACTION = -1


def reset_open_transitions(env, n: int) -> None:
    """The per-RV bookkeeping of open transitions for ``n`` vehicle slots, empty (the
    single env and the vector env keep the same arrays; see "Per-RV transitions")."""
    env._req_cache = (-1, None)
    env._open = np.zeros(n, bool)
    env._open_obs = np.zeros((n, env.obs_dim), np.float32)
    env._open_action = np.zeros(n, np.int8)
    env._open_rl = np.zeros(n)
    env._open_rn = np.zeros(n)
    env._open_time = np.zeros(n)
    env._open_step = np.full(n, -1, np.int64)
    env._open_inter = np.full(n, -1, np.int32)
    env._open_passage = np.zeros(n, np.int32)
    env._entered = np.zeros(n, bool)
    env._ent_conflict = np.zeros(n, bool)
    env._ent_forced = np.zeros(n, bool)


def advance_recording_entries(env, commands) -> None:
    """One engine sub-step of ``env`` (the single env or the vector env: the same per-RV
    bookkeeping arrays), then the junction entries of RVs whose open transition is at that
    intersection are recorded (they close it, with R_conflict)."""
    e = env.engine
    if env._warm_ctrl is not None and env._rv_mode and e.time < env.config["warmup"]:
        e.step(*env._warm_ctrl(e))
    elif commands is not None:
        e.step(*commands)
    else:
        e.step()
    ent = e.last_entries
    v = ent["vehicle"]
    if len(v):
        m = env._open[v] & ~env._entered[v] & (ent["intersection"] == env._open_inter[v])
        if m.any():
            vv = v[m]
            env._entered[vv] = True
            env._ent_conflict[vv] = ent["conflict"][m]
            env._ent_forced[vv] = ent["forced"][m]


class Transitions(NamedTuple):
    """Closed per-RV transitions of one env step (all arrays of length ``n``)."""

    rv_id: np.ndarray  # int64 engine slot id of the RV
    intersection: np.ndarray  # int32 controlled intersection of the decision
    passage: np.ndarray  # int32 index of that crossing along the RV's route (0 = first)
    obs: np.ndarray  # float32 [n, obs_dim] observation row at the decision
    action: np.ndarray  # int8 0 Stop / 1 Go
    reward: np.ndarray  # float32 R_local + R_conflict + alpha * R_neighbor
    r_local: np.ndarray  # float32
    r_conflict: np.ndarray  # float32
    r_neighbor: np.ndarray  # float32 unweighted
    next_obs: np.ndarray  # float32 [n, obs_dim]
    terminated: np.ndarray  # bool: entered the junction
    truncated: np.ndarray  # bool: time limit
    conflict: np.ndarray  # bool: the junction entry was a conflict
    forced: np.ndarray  # bool: entered under a Stop it could not obey
    decision_time: np.ndarray  # float64 s, simulated time of the decision
    elapsed: np.ndarray  # float64 s from the decision to the closing step
    decision_step: np.ndarray  # int64 env step index of the decision
    env_index: np.ndarray  # int64 copy index in a vector env (0 in a single env)

    @property
    def n(self) -> int:
        return int(self.rv_id.shape[0])

    @property
    def done(self) -> np.ndarray:
        return self.terminated | self.truncated

    def select(self, mask) -> "Transitions":
        return Transitions(*(f[mask] for f in self))

    @classmethod
    def empty(cls, obs_dim: int) -> "Transitions":
        z = lambda dt: np.zeros(0, dt)  # noqa: E731
        o = np.zeros((0, obs_dim), np.float32)
        return cls(z(np.int64), z(np.int32), z(np.int32), o, z(np.int8), z(np.float32), z(np.float32), z(np.float32),
                   z(np.float32), o.copy(), z(bool), z(bool), z(bool), z(bool), z(np.float64), z(np.float64), z(np.int64),
                   z(np.int64))


def resolve_scenario(value, variant: str | None = None):
    """A Scenario object as it is; a built-in name, ``grid-RxC`` or a folder path: this
    env's own copy of the scenario loaded (and compiled for ``variant``) once per process
    (:func:`narl_highway.scenario.shared_scenario`)."""
    if hasattr(value, "lane_graph") and hasattr(value, "demand"):
        return value
    from ..scenario import shared_scenario

    return shared_scenario(value, variant)


class NarlEnv(gym.Env):
    """Batched multi-agent Stop/Go control of RVs at controlled intersections (see module doc)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 1}

    def __init__(self, config: dict | None = None, render_mode: str | None = None):
        super().__init__()
        self.config = merge_config(self.default_config(), config)
        validate_config(self.config)
        self._validate_config()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self._configure()
        self.define_spaces()
        self.engine = None
        self._renderer = None
        self._frames: list[np.ndarray] = []
        self._done = False

    # ==================================================================================
    @classmethod
    def default_config(cls) -> dict:
        """All settings, with units. Override any subset (nested dicts merge)."""
        return {
            "scenario": None,  # scenario name ('colorado_springs', 'grid-3x3'), folder path, or Scenario object
            "backend": "light",  # 'light' (the vectorized engine) | 'sumo' (libsumo; narl_highway.backends)
            "junction_mode": "rv",  # 'signal' (pre-timed signals) | 'priority' (right-of-way rules) | 'rv' (RVs decide Stop/Go)
            "rv_rate": 0.6,  # share of RVs among departures, [0, 1]
            "demand_scale": 1.0,  # multiplies every route rate of the scenario's demand
            "duration": 1500.0,  # s simulated per episode (time limit -> truncated)
            "warmup": 500.0,  # s: start of the measurement window of the episode metrics
            "warmup_controller": None,  # None: agents decide from t = 0; 'always_go' | 'fcfs': answer RVs during warm-up
            # None: the agents' actions as given | 'fcfs': a Go is kept only where FCFS would
            # grant it, else Stop; the action carried out is the one the transition records
            "action_shield": None,
            "step_length": 1.0,  # s per engine sub-step
            "decision_interval": 1.0,  # s between decision steps (a multiple of step_length)
            "control_zone_length": 30.0,  # m before each controlled stop line where RVs decide
            "skip_idle": True,  # rv mode: simulate on while no RV awaits a decision
            "seed": 0,  # seed of the first reset() without a seed (departures are drawn per episode)
            "max_rvs": None,  # rows of the observation array; None = geometric bound of the scenario
            "observation": {
                "type": "NARL",  # 'NARL' (local + downstream block) | 'LocalRL' (local block only)
                "wait_scale": 60.0,  # s: average waiting is divided by this, then clipped to 1
                "queue_scale": None,  # vehicles: queue length divisor; None = each direction's zone capacity
            },
            "reward": {
                "alpha": None,  # weight of R_neighbor; None = 1.0 for NARL, 0.0 for LocalRL
                "p_target": None,  # target RV share at the downstream intersection; None = rv_rate
                "p_empty": None,  # p_current when the downstream zones are empty; None = p_target (no reward)
                "conflict_penalty": 1.0,  # R_conflict = -conflict_penalty for a conflicting entry
                # R_local: 'own' = +w_own on Go, -w_own on Stop (the paper); 'net' = a Go also
                # costs the waiting of the most-waiting other direction (see rewards.py)
                "local_waiting": "own",
            },
            "engine": {},  # further EngineConfig fields (gap_acceptance, hv={...}, rv={...}, ...)
            "render": {
                "view": "network",  # 'network' (whole net) | 'intersection' (zoom)
                "intersection": None,  # zoom target: controlled-intersection index or junction id (None = 0)
                "zoom_radius": 60.0,  # m shown around the zoomed intersection (half the width)
                "width": 720,  # px
                "height": 720,  # px
                "substep_frames": True,  # with render_mode='rgb_array': keep a frame per engine sub-step
                "overlay": True,  # text overlay: simulated time, mean waiting, counts
                "vehicle_graphics": "auto",  # 'highway_env' (VehicleGraphics), 'simple' (dots), 'auto' (by zoom)
            },
        }

    def _validate_config(self) -> None:
        """Hook: family-specific config checks (raise ConfigError)."""

    def _scenario_source(self):
        """Hook: what to load as the scenario (default: config['scenario'])."""
        if self.config["scenario"] is None:
            raise ConfigError("config key 'scenario' is not set")
        return self.config["scenario"]

    def _configure(self) -> None:
        from ..engine.config import EngineConfig

        c = self.config
        self.junction_mode = c["junction_mode"]
        self._rv_mode = self.junction_mode == "rv"
        try:
            self._engine_config = EngineConfig(step_length=float(c["step_length"]), junction_mode=self.junction_mode,
                                               control_zone_length=float(c["control_zone_length"]),
                                               measure_start=float(c["warmup"]), **engine_overrides(c))
            self._engine_config.validate()
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"config key 'engine': {exc}") from None
        variant = self._engine_config.net_variant
        self.scenario = resolve_scenario(self._scenario_source(), variant)
        self.graph = self.scenario.lane_graph(variant)
        self.inter = self.scenario.intersections(variant)
        self.routes = self.scenario.routes(variant)
        if self._rv_mode and self.inter.n == 0:
            raise ConfigError(f"junction_mode 'rv' needs controlled intersections; scenario {self.scenario.name!r} has none")
        self.builder = self.make_builder(self.graph, self.inter, self.routes)
        self.obs_dim = self.builder.obs_dim
        self.max_rvs = int(c["max_rvs"]) if c["max_rvs"] is not None else self.builder.max_rvs_bound
        self.n_substeps = int(round(c["decision_interval"] / c["step_length"]))
        self.reward_fn = NarlReward.from_config(c["reward"], c["rv_rate"], default_alpha=self.builder.neighbor_weight)
        self._warm_ctrl = None
        if c["warmup_controller"] is not None:
            self._warm_ctrl = make_controller(c["warmup_controller"])
        self._shield = make_controller(c["action_shield"]) if c["action_shield"] is not None else None
        self.metadata = dict(self.metadata, render_fps=max(1, int(round(1.0 / c["step_length"]))))

    def make_builder(self, graph, inter, routes):
        """This env's observation type (config ``observation``) on a compiled network (its
        own, or the tiled copies of a vector env: :mod:`narl_highway.envs.vector`)."""
        ec = self._engine_config
        o = self.config["observation"]
        return observation_factory(o["type"], graph, inter, routes, zone_length=ec.control_zone_length,
                                   waiting_speed=ec.waiting_speed, wait_scale=o["wait_scale"],
                                   queue_scale=o["queue_scale"], hv_spacing=ec.hv.length + ec.hv.min_gap,
                                   rv_spacing=ec.rv.length + ec.rv.min_gap)

    @property
    def alpha(self) -> float:
        """Weight of R_neighbor (config ``reward.alpha``, or the observation type's default)."""
        return self.reward_fn.alpha

    @property
    def p_target(self) -> float:
        return self.reward_fn.p_target

    def define_spaces(self) -> None:
        self.observation_space = self.builder.space(self.max_rvs)
        # {0, 1} per row, every element accepted (padding rows ignored): see "Action contract"
        self.action_space = spaces.MultiDiscrete(np.full(self.max_rvs, 2))

    # ==================================================================================
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is None and self._np_random is None:
            seed = int(self.config["seed"])
        super().reset(seed=seed)
        self.episode_seed = int(seed) if seed is not None else int(self.np_random.integers(2**31 - 1))
        # options: {"departures": Departures} replays a given departure list; other keys are ignored
        departures = (options or {}).get("departures")
        self._frames = []
        self._reset(departures)
        self._substeps_last = self._skip_idle()
        obs = self._observe()
        closed = Transitions.empty(self.obs_dim)
        info = self._info(closed, np.full(self.max_rvs, NO_ACTION, np.int64), np.zeros(self.max_rvs, np.float32),
                          np.zeros((3, self.max_rvs), np.float32), np.zeros(self.max_rvs, bool), self._substeps_last)
        return obs, info

    def _reset(self, departures=None) -> None:
        """Hook: build the engine and the per-episode state."""
        from ..simulation import make_departures

        c = self.config
        if departures is None:
            departures = make_departures(self.scenario, float(c["duration"]), self.episode_seed, float(c["rv_rate"]),
                                         float(c["demand_scale"]))
        if self.engine is not None and hasattr(self.engine, "close"):
            self.engine.close()  # libsumo runs one simulation per process: the previous episode's first
        self.engine = create_engine(c["backend"], self.scenario, self._engine_config.net_variant, departures,
                                    self._engine_config, float(c["duration"]), self.episode_seed)
        n = len(departures)
        self._has_rvs = bool(self.engine.is_rv.any())  # without RVs there is nothing to skip to
        reset_open_transitions(self, n)
        self._open_slot = np.full(n, -1, np.int32)
        self._slot_rv = np.full(self.max_rvs, -1, np.int64)
        self._n_slots = 0
        self._slot_rows: dict[str, np.ndarray] = {}
        self._decision_step = 0
        self._substeps_last = 0
        self._n_awaiting = 0
        self._overflow = 0
        self._done = False

    # ==================================================================================
    def step(self, action):
        if self.engine is None:
            raise RuntimeError("call reset() before step()")
        if self._done:
            raise RuntimeError("the episode is over (time limit reached); call reset()")
        act = self._check_action(action)
        n = self._n_slots
        veh = self._slot_rv[:n].copy()
        a = act[:n].astype(np.int8)
        if self._shield is not None:
            a = shield_actions(self.engine, veh, a, self._shield)
        decided = self._decision_rewards(a)
        self._open[veh] = True
        self._open_obs[veh] = self._slot_rows["obs"]
        self._open_action[veh] = a
        self._open_rl[veh] = decided["R_local"]
        self._open_rn[veh] = decided["R_neighbor"]
        self._open_time[veh] = self.engine.time
        self._open_step[veh] = self._decision_step
        self._open_slot[veh] = np.arange(n, dtype=np.int32)
        self._open_inter[veh] = self._slot_rows["intersection"]
        self._open_passage[veh] = self._slot_rows["passage"]
        prev_ids = self._slot_rv.copy()
        step_id = self._decision_step
        self._frames = []
        self._sim((veh, a))
        self._decision_step += 1
        truncated = self._is_truncated()
        obs = self._observe()
        closed = self._close_transitions(truncated)
        self._done = truncated
        # per-slot views aligned with the rows of the actions just applied
        rewards = np.zeros(self.max_rvs, np.float32)
        comps = np.zeros((3, self.max_rvs), np.float32)
        pending = np.zeros(self.max_rvs, bool)
        now = closed.decision_step == step_id
        slots = self._open_slot[closed.rv_id[now]]
        rewards[slots] = closed.reward[now]
        comps[0, slots], comps[1, slots], comps[2, slots] = closed.r_local[now], closed.r_conflict[now], closed.r_neighbor[now]
        still = veh[self._open[veh]]
        pending[self._open_slot[still]] = True
        info = self._info(closed, prev_ids, rewards, comps, pending, self._substeps_last)
        if truncated:
            with warnings.catch_warnings():  # all-NaN columns (an intersection without traffic) are expected
                warnings.simplefilter("ignore", RuntimeWarning)
                info["metrics"] = self.engine.metrics.summary()
        reward = self._reward(closed)
        return obs, reward, bool(self._is_terminated()), bool(truncated), info

    # -- hooks ---------------------------------------------------------------------------
    def _decision_rewards(self, actions: np.ndarray) -> dict[str, np.ndarray]:
        """Hook: ``R_local`` and ``R_neighbor`` of the current rows' decisions, by name."""
        return self.reward_fn.decision(actions, self._slot_rows)

    def _reward(self, closed: Transitions) -> float:
        """Hook: the scalar step reward = sum of the rewards of the transitions closed now."""
        return float(np.sum(closed.reward, dtype=np.float64))

    def _is_terminated(self) -> bool:
        """Hook: episode-level termination (never: the demand runs to the time limit)."""
        return False

    def _is_truncated(self) -> bool:
        return bool(self.engine.done)

    # ==================================================================================
    def _check_action(self, action) -> np.ndarray:
        a = np.asarray(action)
        if a.shape != (self.max_rvs,):
            raise ValueError(f"actions must have shape ({self.max_rvs},) (one per observation row), got {a.shape}")
        if a.dtype.kind not in "iub":
            if not (a.dtype.kind == "f" and np.all(np.isfinite(a)) and np.all(a == np.round(a))):
                raise ValueError(f"actions must be integers (0 Stop, 1 Go; rows without an awaiting RV are ignored), "
                                 f"got dtype {a.dtype}")
        mask = np.zeros(self.max_rvs, bool)
        mask[: self._n_slots] = True
        # outside the space: anything but 0/1, except NO_ACTION in a row no RV awaits (ignored);
        # compared before the cast, so a huge float or unsigned value cannot wrap onto -1, 0 or 1
        bad = (a != STOP) & (a != GO) & (mask | (a != NO_ACTION))
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            if mask[j]:
                raise ValueError(f"action {int(a[j])} for row {j} (RV {int(self._slot_rv[j])}): an awaiting RV needs 0 "
                                 f"(Stop) or 1 (Go)")
            raise ValueError(f"action {int(a[j])} for row {j}, outside the action space: actions are 0 (Stop) or 1 (Go) "
                             f"(rows that hold no awaiting RV are ignored; -1, NO_ACTION, is accepted there too)")
        return a.astype(np.int64)

    def _sim(self, commands) -> None:
        """Advance one decision interval (holding commands), then skip idle time (see module doc)."""
        e = self.engine
        steps = 0
        for _ in range(self.n_substeps):
            if e.done:
                break
            self._substep(commands)
            commands = None
            steps += 1
        self._substeps_last = steps + self._skip_idle()

    def _skip_idle(self) -> int:
        """rv mode: keep simulating while the warm-up controller runs or (skip_idle) no RV awaits."""
        e = self.engine
        steps = 0
        while not e.done and self._rv_mode and self._has_rvs:
            in_warm = self._warm_ctrl is not None and e.time < self.config["warmup"]
            if not in_warm and (not self.config["skip_idle"] or len(self._requests()["vehicle"])):
                break
            for _ in range(self.n_substeps):
                if e.done:
                    break
                self._substep(None)
                steps += 1
        return steps

    def _substep(self, commands) -> None:
        advance_recording_entries(self, commands)
        if self.render_mode == "rgb_array" and self.config["render"]["substep_frames"]:
            self._frames.append(self._render_frame())

    def _requests(self) -> dict:
        """The engine's decision requests now (computed once per engine step)."""
        e = self.engine
        if self._req_cache[0] != e.step_index:
            self._req_cache = (e.step_index, e.decision_requests())
        return self._req_cache[1]

    def _observe(self) -> np.ndarray:
        e = self.engine
        self._snap = self.builder.snapshot(e)
        if self._rv_mode and not (self._warm_ctrl is not None and e.time < self.config["warmup"]):
            req = self._requests()
            veh, dist = req["vehicle"], req["distance"]
        else:
            veh, dist = np.zeros(0, np.int64), np.zeros(0)
        self._n_awaiting = len(veh)
        self._overflow = max(0, len(veh) - self.max_rvs)
        if self._overflow:
            veh = veh[np.lexsort((veh, dist))[: self.max_rvs]]
        veh = np.sort(veh)
        n = len(veh)
        rows = self.builder.observe(e, self._snap, veh)
        self._slot_rows = rows
        self._slot_rv = np.full(self.max_rvs, -1, np.int64)
        self._slot_rv[:n] = veh
        self._n_slots = n
        obs = np.zeros((self.max_rvs, self.obs_dim), np.float32)
        obs[:n] = rows["obs"]
        return obs

    def observe_vehicles(self, vehicles) -> dict[str, np.ndarray]:
        """Observation rows (and reward inputs) of any vehicles now, w.r.t. their next controlled crossing."""
        return self.builder.observe(self.engine, self._snap, np.asarray(vehicles, np.int64))

    def _close_transitions(self, truncated: bool) -> Transitions:
        open_ids = np.flatnonzero(self._open)
        if len(open_ids) == 0:
            return Transitions.empty(self.obs_dim)
        term = self._entered[open_ids]
        slot_of = np.full(len(self._open), -1, np.int64)
        slot_of[self._slot_rv[: self._n_slots]] = np.arange(self._n_slots)
        has_row = slot_of[open_ids] >= 0
        trunc = np.full(len(open_ids), bool(truncated)) & ~term
        close = term | has_row | trunc
        c = open_ids[close]
        if len(c) == 0:
            return Transitions.empty(self.obs_dim)
        term_c, trunc_c, row_c = term[close], trunc[close], has_row[close]
        next_obs = np.zeros((len(c), self.obs_dim), np.float32)
        if row_c.any():
            next_obs[row_c] = self._slot_rows["obs"][slot_of[c[row_c]]]
        if (~row_c).any():
            next_obs[~row_c] = self.builder.observe(self.engine, self._snap, c[~row_c])["obs"]
        conflict = term_c & self._ent_conflict[c]
        comps = {"R_local": self._open_rl[c], "R_neighbor": self._open_rn[c], **self.reward_fn.entry(conflict)}
        reward = self.reward_fn.total(comps)
        r_local, r_conf, r_nb = comps["R_local"], comps["R_conflict"], comps["R_neighbor"]
        out = Transitions(
            rv_id=c.astype(np.int64), intersection=self._open_inter[c].copy(), passage=self._open_passage[c].copy(),
            obs=self._open_obs[c].copy(), action=self._open_action[c].copy(), reward=reward.astype(np.float32),
            r_local=r_local.astype(np.float32), r_conflict=r_conf.astype(np.float32), r_neighbor=r_nb.astype(np.float32),
            next_obs=next_obs, terminated=term_c.copy(), truncated=trunc_c.copy(), conflict=conflict,
            forced=term_c & self._ent_forced[c], decision_time=self._open_time[c].copy(),
            elapsed=self.engine.time - self._open_time[c], decision_step=self._open_step[c].copy(),
            env_index=np.zeros(len(c), np.int64),
        )
        self._open[c] = False
        self._entered[c] = False
        self._ent_conflict[c] = False
        self._ent_forced[c] = False
        return out

    def _info(self, closed: Transitions, prev_ids, rewards, comps, pending, substeps) -> dict:
        n = self._n_slots
        mask = np.zeros(self.max_rvs, bool)
        mask[:n] = True
        inter = np.full(self.max_rvs, -1, np.int32)
        inter[:n] = self._slot_rows["intersection"]
        return {
            "action_mask": mask,
            "rv_ids": self._slot_rv.copy(),
            "intersection": inter,
            "time": float(self.engine.time),
            "decision_step": int(self._decision_step),
            "sub_steps": int(substeps),
            "n_awaiting": int(self._n_awaiting),
            "overflow": int(self._overflow),
            "prev_rv_ids": np.asarray(prev_ids, np.int64).copy(),
            "rewards": rewards,
            "reward_components": {"R_local": comps[0], "R_conflict": comps[1], "R_neighbor": comps[2]},
            "reward_pending": pending,
            "transitions": closed,
            "rv_terminated": closed.select(closed.terminated),
        }

    # ==================================================================================
    @property
    def render_frames(self) -> list[np.ndarray]:
        """Frames (H x W x 3 uint8) of every engine sub-step of the last reset()/step() call.

        Filled only with ``render_mode='rgb_array'`` and ``render.substep_frames``.
        """
        return list(self._frames)

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; create the env with render_mode='rgb_array'")
            return None
        if self.engine is None:
            raise RuntimeError("call reset() before render()")
        return self._render_frame()

    def _render_frame(self) -> np.ndarray:
        if self._renderer is None:
            from ..rendering.renderer import NetworkRenderer

            r = self.config["render"]
            self._renderer = NetworkRenderer(self.graph, self.inter, width=r["width"], height=r["height"], view=r["view"],
                                             intersection=r["intersection"], zoom_radius=r["zoom_radius"],
                                             overlay=r["overlay"], vehicle_graphics=r["vehicle_graphics"],
                                             zone_length=self._engine_config.control_zone_length)
        return self._renderer.render(self.engine)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self.engine is not None and hasattr(self.engine, "close"):  # the SUMO backend holds libsumo
            self.engine.close()

"""NarlVectorEnv: B copies of a NARL env in ONE batched engine, as a gymnasium ``VectorEnv``.

::

    venv = gym.make_vec("narl-grid-v0", num_envs=B, vectorization_mode="vector_entry_point",
                        config={...}, demand_scales=[...], rv_rates=[...])

``config`` is the single env's (:meth:`NarlEnv.default_config`); ``demand_scales`` and
``rv_rates`` (optional, one per copy) override its ``demand_scale`` and ``rv_rate`` per
copy (the reward's ``p_target`` defaults to each copy's own RV rate). Only the ``light``
backend (the copies are one :class:`narl_highway.engine.batch.BatchEngine`).

**Rows are ragged**, not ``[B, max_rvs, F]``: one row per RV awaiting a decision, over all
copies, ordered by (copy, RV id); ``M`` varies from step to step and may be 0.

- ``reset(seed=s)``: copy ``i`` gets episode seed ``s + i`` (or ``seed=[s0, s1, ...]``;
  ``None`` on the first reset: ``config["seed"] + i``); its departures are those of a
  single env reset with that seed and that copy's demand scale and RV rate.
  ``options={"departures": [Departures, ...]}`` replays given departure lists.
- ``obs``: float32 ``[M, F]``; ``info["env_index"]`` int64 ``[M]`` (copy of each row),
  ``info["rv_ids"]`` int64 ``[M]`` (the RV's engine slot id within its copy: the id a
  single env with the same seed gives it), ``info["intersection"]`` int32 ``[M]``;
  ``info["n_awaiting"]``, ``info["overflow"]`` int64 ``[B]``; ``info["time"]``,
  ``info["decision_step"]``, ``info["sub_steps"]``.
- ``step(actions)``: integer ``[M]`` aligned with the rows of the previous ``obs``, 0 Stop
  / 1 Go. A wrong length, non-integers or any other value are refused with a
  ``ValueError`` naming the problem (there are no padding rows, so no -1).
- ``rewards``: float32 ``[B]``, per copy the sum of the rewards of its transitions closed
  at this step; ``terminations`` (always False) and ``truncations`` bool ``[B]``: all
  copies reach the time limit together.
- ``info["transitions"]``: a :class:`narl_highway.envs.base.Transitions` over all copies,
  sorted by (``env_index``, ``rv_id``), with per-copy semantics exactly as the single
  env's (module doc of :mod:`narl_highway.envs.base`); ``info["rv_terminated"]`` its
  ``terminated`` subset.

**Lockstep.** One vector step is one decision step of every copy: the engine advances
``decision_interval`` for all copies at once, and (``skip_idle``) idle time is skipped
only while *no* copy has an awaiting RV. A copy with no row at a step simply drives on,
as a single env does while it skips idle time, so every copy's simulation, rows and
metrics are those of a single env with the same seed and the same actions; its
transitions too, except that one closed by a junction entry is reported at the first
*vector* step after the entry, which a single env that skipped idle time may reach
later (then ``elapsed`` and ``next_obs`` differ, and ``decision_step`` counts vector
steps; with ``skip_idle=False`` both step every decision interval and agree entirely).

**Autoreset: SAME_STEP** (``metadata["autoreset_mode"]``). At the step where
``truncations`` are all True, ``info["metrics"]`` is the list of the B ended episodes'
summaries (each the single env's ``info["metrics"]``), ``info["transitions"]`` holds
their last closed transitions (``truncated`` True, bootstrapping from ``next_obs``),
and the returned ``obs``/``env_index``/``rv_ids`` are the first decision step of the
next episodes. Seeds continue the sequence of ``reset(seed=s)``: the k-th episode
(k = 0 at reset) of copy i has seed ``s + k * B + i`` (``s_i + k * B`` for a list), as
in :class:`~narl_highway.envs.vector_sync.SyncNarlVectorEnv`, so a run resumed with
``reset(seed=s + k * B)`` continues it exactly; ``reset()`` without a seed starts the
next episodes of the sequence. ``episode_seeds`` holds the seeds of the running episodes.

**Spaces.** ``single_observation_space`` is the space of ONE row, ``Box(0, 1, (F,))``,
and ``single_action_space`` that of one row's action, ``Discrete(2)``: with ragged
rows a row, not a copy, is the unit. ``observation_space`` and ``action_space`` are
``Sequence(..., stack=True)`` of them: a stacked variable-length array (``M`` is known
only at run time, so ``action_space.sample()`` draws its own length; sample
``rng.integers(0, 2, len(obs))`` instead).

**PettingZoo**: the per-copy parallel API is the existing
:class:`narl_highway.envs.parallel.NarlParallelEnv` on a single env (one copy).
"""
from __future__ import annotations

import warnings

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from ..engine.batch import BatchEngine, tile_network
from ..engine.controllers import shield_actions
from ..semantics import GO, STOP
from .base import NarlEnv, Transitions, advance_recording_entries, reset_open_transitions
from .config import ConfigError, merge_config, validate_config
from .rewards import decision_components



class NarlVectorEnv(VectorEnv):
    """B copies of a NARL env family in one batched engine (see the module doc)."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, env_class: type[NarlEnv], num_envs: int = 1, config: dict | None = None,
                 demand_scales=None, rv_rates=None, render_mode: str | None = None):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if render_mode is not None:
            raise ValueError("the vector env does not render; render one copy with a single env (gym.make)")
        B = self.num_envs = int(num_envs)
        t = self.template = env_class(config=config)  # the config, scenario and observation type of one copy
        c = self.config = t.config
        if c["backend"] != "light":
            raise ConfigError(f"the vector env runs the light engine only (config backend {c['backend']!r}); "
                              "use gym.make_vec(..., vectorization_mode='sync') for another backend")
        self.demand_scales = self._per_copy("demand_scales", demand_scales, c["demand_scale"])
        self.rv_rates = self._per_copy("rv_rates", rv_rates, c["rv_rate"])
        for b in range(B):  # each copy's settings as a single env would check them
            validate_config(merge_config(c, {"rv_rate": float(self.rv_rates[b]),
                                             "demand_scale": float(self.demand_scales[b])}))
        self.network = tile_network(t.graph, t.inter, t.routes, B)
        self.builder = t.make_builder(self.network.graph, self.network.inter, self.network.routes)
        self.obs_dim = t.obs_dim
        self.reward_fn = t.reward_fn
        rw = c["reward"]
        self.p_targets = (np.full(B, float(rw["p_target"])) if rw["p_target"] is not None
                          else np.asarray(self.rv_rates, np.float64))
        self.max_rvs = int(c["max_rvs"]) if c["max_rvs"] is not None else None  # per copy; None: no cap
        self.single_observation_space = spaces.Box(0.0, 1.0, shape=(self.obs_dim,), dtype=np.float32)
        self.single_action_space = spaces.Discrete(2)
        self.observation_space = spaces.Sequence(self.single_observation_space, stack=True)
        self.action_space = spaces.Sequence(self.single_action_space, stack=True)
        self.render_mode = None
        self.engine: BatchEngine | None = None
        self.episode_seeds = np.zeros(B, np.int64)
        self._seed_base: np.ndarray | None = None  # copy i's seed of episode 0 (see "Autoreset")
        self._episode = 0

    def _per_copy(self, name, values, default) -> np.ndarray:
        if values is None:
            return np.full(self.num_envs, float(default))
        try:
            arr = np.asarray(values, np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise ConfigError(f"{name} must be a list of {self.num_envs} numbers, got {values!r}") from None
        if len(arr) != self.num_envs:
            raise ConfigError(f"{name} must have one value per copy ({self.num_envs}), got {len(arr)}")
        return arr

    # ==================================================================================
    def reset(self, *, seed=None, options: dict | None = None):
        B = self.num_envs
        if seed is not None:
            if np.ndim(seed) == 0:
                base = int(seed) + np.arange(B, dtype=np.int64)
            else:
                base = np.asarray(seed, np.int64).reshape(-1)
                if len(base) != B:
                    raise ValueError(f"seed must be an int or a list of {B} ints (one per copy), got {len(base)}")
            self._seed_base, self._episode = base, 0
        elif self._seed_base is None:
            self._seed_base, self._episode = int(self.config["seed"]) + np.arange(B, dtype=np.int64), 0
        else:
            self._episode += 1  # no seed: the next episodes of the sequence
        seeds = self._seed_base + self._episode * B
        departures = (options or {}).get("departures")
        if departures is not None and len(departures) != B:
            raise ValueError(f"options['departures'] must hold one Departures per copy ({B}), got {len(departures)}")
        self._start(np.asarray(seeds, np.int64), departures)
        return self._observe(), self._info(Transitions.empty(self.obs_dim))

    def _start(self, seeds: np.ndarray, departures=None) -> None:
        """A new episode of every copy: the batched engine and the per-RV bookkeeping."""
        from ..simulation import make_departures

        c, t = self.config, self.template
        self.episode_seeds = seeds.copy()
        if departures is None:
            departures = [make_departures(t.scenario, float(c["duration"]), int(s), float(r), float(d))
                          for s, r, d in zip(seeds, self.rv_rates, self.demand_scales)]
        e = self.engine = BatchEngine(self.network, list(departures), t._engine_config, float(c["duration"]))
        n = len(e.state)
        self._has_rvs = bool(e.is_rv.any())
        reset_open_transitions(self, n)
        self._decision_step = 0
        self._substeps_last = self._skip_idle()

    # ==================================================================================
    def step(self, actions):
        if self.engine is None:
            raise RuntimeError("call reset() before step()")
        a = self._check_actions(actions)
        veh, rows, e = self._row_veh, self._rows, self.engine
        if self.template._shield is not None:
            a = shield_actions(e, veh, a, self.template._shield)
        decided = self._decision_rewards(a, rows)
        self._open[veh] = True
        self._open_obs[veh] = rows["obs"]
        self._open_action[veh] = a
        self._open_rl[veh] = decided[0]
        self._open_rn[veh] = decided[1]
        self._open_time[veh] = e.time
        self._open_step[veh] = self._decision_step
        self._open_inter[veh] = rows["intersection"]
        self._open_passage[veh] = rows["passage"]
        self._sim((veh, a))
        self._decision_step += 1
        truncated = bool(e.done)
        obs = self._observe()
        closed = self._close_transitions(truncated)
        rewards = np.bincount(closed.env_index, weights=closed.reward.astype(np.float64),
                              minlength=self.num_envs).astype(np.float32)
        B = self.num_envs
        metrics = None
        if truncated:  # SAME_STEP autoreset: the next episodes' first decision step
            with warnings.catch_warnings():  # all-NaN columns (an intersection without traffic) are expected
                warnings.simplefilter("ignore", RuntimeWarning)
                metrics = e.metrics.summary()
            self._episode += 1
            self._start(self._seed_base + self._episode * B)
            obs = self._observe()
        info = self._info(closed)
        if metrics is not None:
            info["metrics"] = metrics
        return obs, rewards, np.zeros(B, bool), np.full(B, truncated), info

    def _check_actions(self, actions) -> np.ndarray:
        m = len(self._row_veh)
        a = np.asarray(actions)
        if a.shape != (m,):
            raise ValueError(f"actions must have shape ({m},), one per observation row of the last step "
                             f"(rows over all copies), got {a.shape}")
        if a.dtype.kind not in "iub":
            if not (a.dtype.kind == "f" and np.all(np.isfinite(a)) and np.all(a == np.round(a))):
                raise ValueError(f"actions must be integers 0 (Stop) or 1 (Go), got dtype {a.dtype}")
        bad = (a != STOP) & (a != GO)
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            raise ValueError(f"action {a[j]!r} for row {j} (env {int(self._row_env[j])}, RV {int(self._row_rv[j])}): "
                             "actions are 0 (Stop) or 1 (Go)")
        return a.astype(np.int8)

    def _decision_rewards(self, a: np.ndarray, rows: dict) -> tuple[np.ndarray, np.ndarray]:
        """R_local and R_neighbor of the rows' decisions (each copy's own p_target)."""
        r = self.reward_fn
        cost = rows["w_other_max"] if r.local_waiting == "net" else None
        p_target = self.p_targets[self._row_env]
        return decision_components(a, rows["w_own"], rows["p_down"], rows["down_intersection"] >= 0, p_target,
                                   r.p_empty, w_go_cost=cost)

    # -- the single env's stepping, on the batched engine --------------------------------
    _sim = NarlEnv._sim
    _skip_idle = NarlEnv._skip_idle
    _requests = NarlEnv._requests

    @property
    def n_substeps(self) -> int:
        return self.template.n_substeps

    @property
    def _rv_mode(self) -> bool:
        return self.template._rv_mode

    @property
    def _warm_ctrl(self):
        return self.template._warm_ctrl

    def _substep(self, commands) -> None:
        advance_recording_entries(self, commands)

    def _observe(self) -> np.ndarray:
        e = self.engine
        self._snap = self.builder.snapshot(e)
        if self._rv_mode and not (self._warm_ctrl is not None and e.time < self.config["warmup"]):
            req = self._requests()
            veh, dist = req["vehicle"], req["distance"]
        else:
            veh, dist = np.zeros(0, np.int64), np.zeros(0)
        B = self.num_envs
        copy = e.vehicle_copy[veh]
        self._n_awaiting = np.bincount(copy, minlength=B)
        self._overflow = np.zeros(B, np.int64)
        if self.max_rvs is not None and (self._n_awaiting > self.max_rvs).any():
            # per copy, as a single env: the max_rvs nearest their stop lines
            order = np.lexsort((veh, dist, copy))
            first = np.searchsorted(copy[order], np.arange(B))
            rank = np.arange(len(order)) - first[copy[order]]
            veh = veh[order[rank < self.max_rvs]]
            self._overflow = np.maximum(self._n_awaiting - self.max_rvs, 0)
        veh = np.sort(veh)
        self._rows = self.builder.observe(e, self._snap, veh)
        self._row_veh = veh
        self._row_env, self._row_rv = e.local(veh)
        return self._rows["obs"]

    def _close_transitions(self, truncated: bool) -> Transitions:
        e = self.engine
        open_ids = np.flatnonzero(self._open)
        if len(open_ids) == 0:
            return Transitions.empty(self.obs_dim)
        term = self._entered[open_ids]
        rv = self._row_veh  # sorted: a search, not a map over every slot of every copy
        at = np.minimum(np.searchsorted(rv, open_ids), max(len(rv) - 1, 0))
        has_row = (rv[at] == open_ids) if len(rv) else np.zeros(len(open_ids), bool)
        trunc = np.full(len(open_ids), bool(truncated)) & ~term
        close = term | has_row | trunc
        c = open_ids[close]
        if len(c) == 0:
            return Transitions.empty(self.obs_dim)
        term_c, trunc_c, row_c = term[close], trunc[close], has_row[close]
        next_obs = np.zeros((len(c), self.obs_dim), np.float32)
        if row_c.any():
            next_obs[row_c] = self._rows["obs"][at[close][row_c]]
        if (~row_c).any():
            next_obs[~row_c] = self.builder.observe(e, self._snap, c[~row_c])["obs"]
        conflict = term_c & self._ent_conflict[c]
        comps = {"R_local": self._open_rl[c], "R_neighbor": self._open_rn[c], **self.reward_fn.entry(conflict)}
        reward = self.reward_fn.total(comps)
        env, rv = e.local(c)
        out = Transitions(
            rv_id=rv, intersection=(self._open_inter[c] - env * self.network.counts["inter"]).astype(np.int32),
            passage=self._open_passage[c].copy(), obs=self._open_obs[c].copy(), action=self._open_action[c].copy(),
            reward=reward.astype(np.float32), r_local=comps["R_local"].astype(np.float32),
            r_conflict=comps["R_conflict"].astype(np.float32), r_neighbor=comps["R_neighbor"].astype(np.float32),
            next_obs=next_obs, terminated=term_c.copy(), truncated=trunc_c.copy(), conflict=conflict,
            forced=term_c & self._ent_forced[c], decision_time=self._open_time[c].copy(),
            elapsed=e.time - self._open_time[c], decision_step=self._open_step[c].copy(), env_index=env)
        self._open[c] = False
        self._entered[c] = False
        self._ent_conflict[c] = False
        self._ent_forced[c] = False
        return out

    def _info(self, closed: Transitions) -> dict:
        e = self.engine
        inter = self._rows["intersection"] - self._row_env * self.network.counts["inter"]
        return {
            "env_index": self._row_env.copy(),
            "rv_ids": self._row_rv.copy(),
            "intersection": inter.astype(np.int32),
            "time": float(e.time),
            "decision_step": int(self._decision_step),
            "sub_steps": int(self._substeps_last),
            "n_awaiting": self._n_awaiting.astype(np.int64),
            "overflow": self._overflow.astype(np.int64),
            "transitions": closed,
            "rv_terminated": closed.select(closed.terminated),
        }

    def close(self, **kwargs) -> None:
        self.engine = None
        self.closed = True


def colorado_vec(num_envs: int = 1, **kwargs) -> NarlVectorEnv:
    """``narl-colorado-v0``'s vector entry point."""
    from .colorado import ColoradoEnv

    return NarlVectorEnv(ColoradoEnv, num_envs, **kwargs)


def grid_vec(num_envs: int = 1, **kwargs) -> NarlVectorEnv:
    """``narl-grid-v0``'s vector entry point."""
    from .grid import GridEnv

    return NarlVectorEnv(GridEnv, num_envs, **kwargs)


def single_vec(num_envs: int = 1, **kwargs) -> NarlVectorEnv:
    """``narl-single-v0``'s vector entry point."""
    from .single import SingleIntersectionEnv

    return NarlVectorEnv(SingleIntersectionEnv, num_envs, **kwargs)

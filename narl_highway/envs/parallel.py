"""PettingZoo ``ParallelEnv`` adapter of the batched environment.

Agents are per-RV decision episodes: ``"rv{id}_{k}"`` = RV ``id`` (engine slot id, as in
``info["rv_ids"]``) on its way through the ``k``-th controlled crossing of its route.
PettingZoo forbids reviving an agent, and an RV passes several controlled intersections,
so the crossing index is part of the name; :func:`parse_agent` splits it.

- An agent appears when its RV first awaits a decision at that crossing, and leaves
  (``terminated``) when the RV enters that junction; at the time limit every live agent
  is ``truncated``.
- While alive but not awaiting a decision (it can no longer stop and is rolling into the
  junction), its action is ignored: ``infos[agent]["awaiting"]`` is False and
  ``infos[agent]["action_mask"]`` is ``[0, 0]``.
- Rewards are those of the batched env's per-RV transitions: an agent receives the
  reward of its decision at the step where that transition closes (so the rewards an
  agent receives sum to the rewards of its decisions); 0 otherwise.
- Observations: the batched row (same layout), or for an agent in transit its current
  observation; for a terminated agent the transition's ``next_obs``.
- ``possible_agents`` are the agents the episode has generated or may still generate:
  from ``reset`` every crossing of every RV of the episode's departures; when the episode
  ends (time limit, or a reset with nothing to decide) no further agent can appear, and
  it becomes the agents generated in the episode. So once ``agents`` is empty, every
  possible agent has terminated or been truncated, as PettingZoo's contract asks (an RV
  still upstream of a crossing at the time limit never becomes that crossing's agent).
"""
from __future__ import annotations

import functools

import numpy as np
from gymnasium import spaces
from ..extras import require

ParallelEnv = require("pettingzoo.utils.env", "NarlParallelEnv").ParallelEnv

from .base import NO_ACTION, NarlEnv
from .config import ConfigError


def agent_name(rv_id: int, passage: int) -> str:
    return f"rv{int(rv_id)}_{int(passage)}"


def parse_agent(name: str) -> tuple[int, int]:
    """``"rv17_2"`` -> (17, 2)."""
    rv, k = name[2:].split("_")
    return int(rv), int(k)


class NarlParallelEnv(ParallelEnv):
    metadata = {"name": "narl_parallel_v0", "render_modes": ["rgb_array"], "is_parallelizable": True}

    def __init__(self, env: NarlEnv | None = None, config: dict | None = None, render_mode: str | None = None):
        self.env = env if env is not None else NarlEnv(config, render_mode)
        if not self.env.config["skip_idle"]:
            # PettingZoo ends an episode when no agent is live; an idle decision step would end it early
            raise ConfigError("NarlParallelEnv needs config key 'skip_idle' = True (PettingZoo treats a step "
                              "without live agents as the end of the episode)")
        self.render_mode = self.env.render_mode
        self._obs_space = spaces.Box(0.0, 1.0, shape=(self.env.obs_dim,), dtype=np.float32)
        self._act_space = spaces.Discrete(2)
        self.agents: list[str] = []
        self.possible_agents: list[str] = []
        self._generated: set[str] = set()  # agents that have been live in this episode
        self._info_last: dict = {}
        self.reset()  # defines possible_agents (they depend on the episode's departures)

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent):
        return self._obs_space

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent):
        return self._act_space

    # ------------------------------------------------------------------------------------
    def _possible(self) -> list[str]:
        e = self.env.engine
        rv = np.flatnonzero(e.is_rv)
        n_x = e.xing_end[rv] - self.env.routes.xing_ptr[e.route[rv]]
        return [agent_name(v, k) for v, n in zip(rv.tolist(), n_x.tolist()) for k in range(n)]

    def _rows(self, info) -> dict[str, tuple[int, np.ndarray]]:
        """Awaiting agents now: name -> (row index, observation row)."""
        n = int(info["action_mask"].sum())
        ids = info["rv_ids"][:n]
        passage = self.env._slot_rows["passage"]
        return {agent_name(v, k): j for j, (v, k) in enumerate(zip(ids.tolist(), passage.tolist()))}

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.possible_agents = self._possible()
        rows = self._rows(info)
        self._obs_last, self._info_last, self._row_of = obs, info, rows
        self.agents = sorted(rows, key=parse_agent)
        self._generated = set(self.agents)
        if not self.agents:  # nothing to decide in this episode: it is over at once
            self.possible_agents = []
        return ({a: obs[j].copy() for a, j in rows.items()},
                {a: self._agent_info(a, True, info) for a in self.agents})

    def _agent_info(self, agent: str, awaiting: bool, info: dict) -> dict:
        rv, k = parse_agent(agent)
        return {"rv_id": rv, "passage": k, "awaiting": awaiting, "time": info["time"],
                "action_mask": np.array([1, 1] if awaiting else [0, 0], np.int8)}

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("no live agents: the episode is over; call reset()")
        unknown = set(actions) - set(self.agents)
        if unknown:
            raise ValueError(f"actions for agents that are not live: {sorted(unknown)[:5]}")
        batch = np.full(self.env.max_rvs, NO_ACTION, np.int64)
        for agent, j in self._row_of.items():
            if agent not in actions:
                raise ValueError(f"agent {agent!r} awaits a decision but got no action")
            batch[j] = int(actions[agent])
        live = list(self.agents)
        obs, _, _, truncated, info = self.env.step(batch)
        tr = info["transitions"]
        closed = {agent_name(v, k): i for i, (v, k) in enumerate(zip(tr.rv_id.tolist(), tr.passage.tolist()))}
        rows = self._rows(info)
        in_transit = [a for a in live if a not in closed and a not in rows]
        transit_obs = {}
        if in_transit:
            ids = np.array([parse_agent(a)[0] for a in in_transit], np.int64)
            o = self.env.observe_vehicles(ids)["obs"]
            transit_obs = {a: o[i] for i, a in enumerate(in_transit)}
        O, R, T, U, I = {}, {}, {}, {}, {}
        for a in live:
            i = closed.get(a)
            if a in rows:
                O[a] = obs[rows[a]].copy()
            elif i is not None:
                O[a] = tr.next_obs[i].copy()
            else:
                O[a] = transit_obs[a].copy()
            R[a] = float(tr.reward[i]) if i is not None else 0.0
            T[a] = bool(tr.terminated[i]) if i is not None else False
            U[a] = bool(truncated) and not T[a]
            I[a] = self._agent_info(a, a in rows and not truncated, info)
        # RVs that start awaiting at the very step the episode ends never become agents
        new = [] if truncated else [a for a in rows if a not in O]
        for a in new:
            O[a], R[a], T[a], U[a] = obs[rows[a]].copy(), 0.0, False, bool(truncated)
            I[a] = self._agent_info(a, not truncated, info)
        if truncated:
            self.agents = []
            # the agents that can no longer appear (RVs short of that crossing) leave possible_agents
            self.possible_agents = sorted(self._generated, key=parse_agent)
        else:
            self.agents = sorted([a for a in live if not T[a]] + new, key=parse_agent)
            self._generated.update(new)
        self._obs_last, self._info_last, self._row_of = obs, info, ({} if truncated else rows)
        return O, R, T, U, I

    def render(self):
        return self.env.render()

    def close(self):
        self.env.close()

    def state(self):
        """The batched observation array (global state)."""
        return self._obs_last.copy()

"""RLlib ``MultiAgentEnv`` adapter of the batched environment (RLlib's new API stack).

``NarlRLlibEnv(config)`` takes the batched env's config (as ``env_config`` of an
``AlgorithmConfig().environment(NarlRLlibEnv, env_config={...})``) and needs the ``rllib``
extra. Agents, as in the PettingZoo adapter, are per-RV decision episodes: ``"rv{id}_{k}"``
is RV ``id`` (engine slot id) on its way through the ``k``-th controlled crossing of its
route, which is what one transition of the batched env covers (it ends at that junction's
entry; the next crossing is a new agent, since RLlib, too, never revives a done agent).
Every agent maps to one shared policy: :func:`shared_policy` sets that on an
``AlgorithmConfig`` (RLlib runs a single-agent pipeline without a ``.multi_agent`` setup).

How RLlib's rules are met:

- ``observations`` hold exactly the agents that act next: the RVs awaiting a decision.
  An RV rolling into its junction under a commit it can no longer revoke has none (its
  last action stays pending in RLlib's episode).
- ``rewards``: an agent receives the reward of its decision at the step where that
  transition closes (with its next observation), so an episode's rewards sum to the
  batched env's total reward for the same seed and actions; a new agent gets 0.
- ``terminateds[agent]`` is True at its junction entry, with the transition's
  ``next_obs``; ``"__all__"`` is never terminated. At the time limit
  ``truncateds["__all__"]`` is True and every agent with an open decision gets its current
  observation (RLlib needs one to bootstrap); ``"__all__"`` alone marks them truncated
  (RLlib applies it to every agent): RLlib 2.6x would also mark an agent terminated, so not
  bootstrapped, when its own ``truncateds`` entry is True and any agent of the episode
  terminated before. RVs that begin to await at the very step of the time limit never
  become agents.
- RLlib declares a multi-agent episode over as soon as every agent it has seen is done,
  even if new agents appear at that step. Here that happens whenever the last RV in the
  network enters its junction at the step a new one starts to await; the adapter then
  defers that agent's termination (observation, reward and flag) to the first later step
  at which another seen agent stays live, or to the time limit, so the episode runs to
  the time limit as the batched env's does. Rewards are unchanged; only that agent's
  last step arrives one env step later (RLlib counts agent steps).
- Spaces: one ``Box(0, 1, (obs_dim,))`` and ``Discrete(2)`` (0 Stop, 1 Go) for every
  agent: ``observation_spaces`` / ``action_spaces`` answer any agent name. The agents are
  drawn per episode (by its departures), so RLlib's fixed ``possible_agents`` cannot be
  listed; ``possible_agents`` is every crossing of every RV departing in the current
  episode (set at reset), and RLlib uses it only to look spaces up.
- ``agents``: the agents live after the last step plus those done at it (RLlib's checker
  asks every key of a step's returns to be in ``agents``).

Requires ``skip_idle`` (a step with no agent to act would end RLlib's episode). Seeds:
``reset(seed)`` as the batched env; RLlib seeds each env runner and vector copy when the
algorithm config sets ``.debugging(seed=...)`` (without it, every copy replays the same
episodes).
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from gymnasium import spaces

from ..extras import require

MultiAgentEnv = require("ray.rllib.env.multi_agent_env", "NarlRLlibEnv").MultiAgentEnv

from .base import NO_ACTION, NarlEnv  # noqa: E402  (after the extra check: its error comes first)
from .config import ConfigError  # noqa: E402


def agent_name(rv_id: int, passage: int) -> str:
    return f"rv{int(rv_id)}_{int(passage)}"


def parse_agent(name: str) -> tuple[int, int]:
    """``"rv17_2"`` -> (17, 2)."""
    rv, k = name[2:].split("_")
    return int(rv), int(k)


#: the module id of the policy every agent shares
POLICY_ID = "narl"


def map_to_shared_policy(agent_id, episode=None, **kwargs) -> str:
    return POLICY_ID


def shared_policy(algo_config):
    """``algo_config`` set up for this env: one policy (:data:`POLICY_ID`) for every agent, and
    no action unsquashing or clipping (Stop/Go needs neither, and RLlib's connector for it
    looks every agent up in the spaces of the agents it saw when it built the env)."""
    return (algo_config.multi_agent(policies={POLICY_ID}, policy_mapping_fn=map_to_shared_policy)
            .environment(normalize_actions=False, clip_actions=False))


class _SameForAll(Mapping):
    """agent name -> the one shared space, for any agent name; iterates over ``agents()``."""

    def __init__(self, space, agents):
        self.space, self._agents = space, agents

    def __getitem__(self, agent):
        if not (isinstance(agent, str) and agent.startswith("rv")):
            raise KeyError(agent)
        return self.space

    def __iter__(self):
        return iter(self._agents())

    def __len__(self):
        return len(self._agents())


class NarlRLlibEnv(MultiAgentEnv):
    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, config: dict | None = None, env: NarlEnv | None = None, render_mode: str | None = None):
        super().__init__()
        # RLlib passes an EnvContext (a dict with worker attributes): the env wants the plain keys
        self.env = env if env is not None else NarlEnv(dict(config or {}), render_mode)
        if not self.env.config["skip_idle"]:
            raise ConfigError("NarlRLlibEnv needs config key 'skip_idle' = True (RLlib ends an episode at a step "
                              "without an agent to act)")
        self.render_mode = self.env.render_mode
        obs_space = spaces.Box(0.0, 1.0, shape=(self.env.obs_dim,), dtype=np.float32)
        act_space = spaces.Discrete(2)
        self.observation_space, self.action_space = obs_space, act_space  # RLlib's old-API fallbacks
        self.observation_spaces = _SameForAll(obs_space, lambda: self.possible_agents)
        self.action_spaces = _SameForAll(act_space, lambda: self.possible_agents)
        self.agents, self.possible_agents = [], []
        self.metrics: dict | None = None  # the batched env's info["metrics"] of the last finished episode
        self.reset()  # defines possible_agents (they depend on the episode's departures)

    # ------------------------------------------------------------------------------------
    def _possible(self) -> list[str]:
        e = self.env.engine
        rv = np.flatnonzero(e.is_rv)
        n_x = e.xing_end[rv] - self.env.routes.xing_ptr[e.route[rv]]
        return [agent_name(v, k) for v, n in zip(rv.tolist(), n_x.tolist()) for k in range(n)]

    def _rows(self, info) -> dict[str, int]:
        """Awaiting agents now: name -> row of the batched arrays."""
        n = int(info["action_mask"].sum())
        passage = self.env._slot_rows["passage"]
        return {agent_name(v, k): j for j, (v, k) in enumerate(zip(info["rv_ids"][:n].tolist(), passage.tolist()))}

    @staticmethod
    def _agent_info(agent: str, info: dict) -> dict:
        rv, k = parse_agent(agent)
        return {"rv_id": rv, "passage": k, "time": info["time"]}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.possible_agents = self._possible()
        self._row_of = self._rows(info)
        self._live = set(self._row_of)  # agents RLlib has seen (an observation) and not yet seen done
        self._held: dict[str, tuple] = {}  # deferred terminations: agent -> (obs, reward, info)
        self._done = False
        self.agents = sorted(self._live, key=parse_agent)
        return ({a: obs[j].copy() for a, j in self._row_of.items()},
                {a: self._agent_info(a, info) for a in self._row_of})

    def step(self, action_dict: dict):
        if self._done:
            raise RuntimeError("the episode is over (time limit reached); call reset()")
        unknown = set(action_dict) - set(self._row_of)
        if unknown:
            raise ValueError(f"actions for agents that await no decision: {sorted(unknown)[:5]}")
        batch = np.full(self.env.max_rvs, NO_ACTION, np.int64)
        for agent, j in self._row_of.items():
            if agent not in action_dict:
                raise ValueError(f"agent {agent!r} awaits a decision but got no action")
            batch[j] = int(np.asarray(action_dict[agent]).reshape(()))
        obs, _, _, truncated, info = self.env.step(batch)
        tr = info["transitions"]
        rows = {} if truncated else self._rows(info)
        O, R, T, U, I = {}, {}, {}, {}, {}
        for i, a in enumerate(agent_name(v, k) for v, k in zip(tr.rv_id.tolist(), tr.passage.tolist())):
            O[a], R[a] = tr.next_obs[i].copy(), float(tr.reward[i])
            T[a], U[a] = bool(tr.terminated[i]), bool(tr.truncated[i])
            I[a] = self._agent_info(a, info)
        for a, j in rows.items():  # awaiting: a decision closed above (same row) or a new agent
            if a not in O:
                O[a], R[a], T[a], U[a], I[a] = obs[j].copy(), 0.0, False, False, self._agent_info(a, info)
        ending = {a for a in O if T[a] or U[a]}
        for a, (o, r, inf) in self._held.items():
            O[a], R[a], T[a], U[a], I[a] = o, r, True, False, inf
            ending.add(a)
        self._held = {}
        if not truncated and self._live and self._live <= ending:
            # every seen agent would be done: RLlib would end the episode (module doc); defer one
            a = max(ending & self._live, key=parse_agent)
            self._held[a] = (O.pop(a), R.pop(a), I.pop(a))
            del T[a], U[a]
            ending.discard(a)
        self._live = (self._live - ending) | {a for a in O if a not in ending}
        self.agents = sorted(self._live | ending, key=parse_agent)
        self._row_of = rows
        if truncated:
            self._done, self.metrics = True, info.get("metrics")
        if truncated:  # "__all__" alone marks them (module doc)
            U = {a: u for a, u in U.items() if not u}
        T["__all__"], U["__all__"] = False, bool(truncated)
        return O, R, T, U, I

    def render(self):
        return self.env.render()

    def close(self):
        self.env.close()

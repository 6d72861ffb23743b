"""A trained checkpoint as a controller of the one protocol, ``controller(engine) -> (vehicles, actions)``.

At every engine step where RVs await a decision, :class:`PolicyController` builds their
observation rows from the engine's read-only views, with the observation type and
settings the checkpoint was trained with (its metadata), and answers each with the
policy's greedy action. This is what the env does at a decision step when the decision
interval equals the step length (the default, and what ``narl train`` uses), so a
checkpoint gives the same results run by the engine (``narl simulate``, ``render``,
``evaluate``, ``validate``) as through the env (a test holds the two to the digit).

``act_batch(obs, info)`` stays for env users: it answers the env's observation array.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

#: observation settings a checkpoint records (train's checkpoint_metadata) and their env defaults
OBSERVATION_DEFAULTS = {"type": "NARL", "wait_scale": 60.0, "queue_scale": None}


class PolicyController:
    """A trained checkpoint: a protocol controller (``__call__(engine)``) and a batched
    policy on the env's observation array (``act_batch``)."""

    def __init__(self, checkpoint: str | Path, device: str = "auto"):
        from .rainbow import RainbowAgent

        self.path = Path(checkpoint)
        self.agent = RainbowAgent.load(self.path, device=device)
        self.metadata = dict(self.agent.metadata)
        self.name = self.path.stem
        self._builder = None
        self._built_for = None
        self._shield = None  # the controller that vets its Gos, if it was trained behind one

    @property
    def observation(self) -> dict:
        """The observation settings the checkpoint was trained with (older checkpoints
        recorded the type only; the other settings were then always the defaults)."""
        saved = self.metadata.get("observation") or {}
        return {**OBSERVATION_DEFAULTS, "type": self.metadata.get("obs_type", "NARL"), **saved}

    def env_config(self) -> dict:
        """The env config keys that make an env build this checkpoint's observation rows
        and run its actions as in training (behind its shield, if it had one)."""
        return {"observation": dict(self.observation), "action_shield": self.metadata.get("action_shield")}

    # -- the protocol ----------------------------------------------------------------------
    def __call__(self, engine):
        req = engine.decision_requests()
        vehicles = np.sort(np.asarray(req["vehicle"], np.int64))
        if len(vehicles) == 0:
            return vehicles, np.zeros(0, np.int8)
        builder = self._observation_builder(engine)
        rows = builder.observe(engine, builder.snapshot(engine), vehicles)
        actions = np.asarray(self.agent.act(rows["obs"], deterministic=True), np.int8)
        if self.metadata.get("action_shield") is not None:
            from ..engine.controllers import make_controller, shield_actions

            if self._shield is None:
                self._shield = make_controller(self.metadata["action_shield"])
            actions = shield_actions(engine, vehicles, actions, self._shield)
        return vehicles, actions

    def _observation_builder(self, engine):
        if self._built_for is not engine.graph:
            self._builder = self.observation_builder(engine.graph, engine.inter, engine.routes, engine.config)
            self._built_for = engine.graph
        return self._builder

    def check_engine(self, engine, scenario_name: str = "this scenario") -> None:
        """Called by ``run_episode`` before the first step: a clear error before any work."""
        self._builder = self.observation_builder(engine.graph, engine.inter, engine.routes, engine.config,
                                                 scenario_name)
        self._built_for = engine.graph

    def observation_builder(self, graph, inter, routes, engine_config, scenario_name: str = "this scenario"):
        """The observation builder of this checkpoint on a network; a clear ValueError when
        the checkpoint was trained for other controlled intersections or another layout."""
        from ..envs.observation import observation_factory

        want, have = self.metadata.get("controlled"), list(inter.ids)
        if want is not None and list(want) != have:
            raise ValueError(f"checkpoint {self.path} was trained with scenario={self.metadata.get('scenario')!r} "
                             f"({len(want)} controlled intersections); {scenario_name} has other controlled "
                             f"intersections ({len(have)})")
        o, c = self.observation, engine_config
        builder = observation_factory(o["type"], graph, inter, routes, zone_length=c.control_zone_length,
                                      waiting_speed=c.waiting_speed, wait_scale=o["wait_scale"],
                                      queue_scale=o["queue_scale"], hv_spacing=c.hv.length + c.hv.min_gap,
                                      rv_spacing=c.rv.length + c.rv.min_gap)
        if builder.obs_dim != self.agent.obs_dim:
            raise ValueError(f"checkpoint {self.path} was trained with obs_dim={self.agent.obs_dim}, but {o['type']} "
                             f"observations on {scenario_name} have obs_dim={builder.obs_dim}")
        return builder

    def check_scenario(self, scenario, engine_config=None) -> None:
        """Raises ValueError unless this checkpoint can control ``scenario`` (before any run)."""
        from ..engine.config import EngineConfig

        c = engine_config or EngineConfig(junction_mode="rv")
        v = c.net_variant
        self.observation_builder(scenario.lane_graph(v), scenario.intersections(v), scenario.routes(v), c,
                                 f"scenario {scenario.name!r}")

    # -- the env's view --------------------------------------------------------------------
    def check_env(self, env) -> None:
        """A clear error when the checkpoint was trained for another observation layout."""
        want = {"obs_dim": int(env.obs_dim), "obs_type": env.config["observation"]["type"], "scenario": env.scenario.name}
        for key, value in want.items():
            if key in self.metadata and self.metadata[key] != value:
                raise ValueError(f"checkpoint {self.path} was trained with {key}={self.metadata[key]!r}, "
                                 f"but this environment has {key}={value!r}")

    def act_batch(self, obs, info) -> np.ndarray:
        mask = info["action_mask"]
        n = int(mask.sum())
        actions = np.zeros(len(mask), np.int64)
        if n:
            actions[:n] = self.agent.act(obs[:n], deterministic=True)
        return actions

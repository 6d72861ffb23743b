"""Environment configuration: deep merge, validation errors, derived defaults, registration."""
from __future__ import annotations

import gymnasium as gym
import pytest

import nets
from narl_highway.envs import ColoradoEnv, ConfigError, GridEnv, NarlEnv, SingleIntersectionEnv
from narl_highway.envs.config import merge_config
from narl_highway.envs.registration import ENV_ENTRY_POINTS, register_envs
from narl_highway.scenario import Scenario


def make(cross, **over):
    cfg = {"scenario": cross, "duration": 60.0, "warmup": 10.0}
    cfg.update(over)
    return NarlEnv(cfg)


def test_default_configs_have_the_required_keys():
    required = {"scenario", "backend", "rv_rate", "junction_mode", "duration", "warmup", "step_length",
                "decision_interval", "control_zone_length", "observation", "reward", "seed", "max_rvs", "render"}
    for cls in (NarlEnv, ColoradoEnv, GridEnv, SingleIntersectionEnv):
        cfg = cls.default_config()
        assert required <= set(cfg), cls
        assert cfg["rv_rate"] == 0.6 and cfg["duration"] == 1500.0 and cfg["warmup"] == 500.0
        assert cfg["control_zone_length"] == 30.0 and cfg["backend"] == "light"
        assert {"alpha", "p_target", "conflict_penalty"} <= set(cfg["reward"])
    assert ColoradoEnv.default_config()["scenario"] == "colorado_springs"
    assert GridEnv.default_config()["grid"] == {"rows": 3, "cols": 3}
    # default_config returns a fresh dict each time
    a = NarlEnv.default_config()
    a["reward"]["alpha"] = 5
    assert NarlEnv.default_config()["reward"]["alpha"] is None


def test_partial_nested_override_keeps_the_other_defaults():
    d = NarlEnv.default_config()
    m = merge_config(d, {"reward": {"alpha": 0.5}, "render": {"view": "intersection"}})
    assert m["reward"]["alpha"] == 0.5
    assert m["reward"]["conflict_penalty"] == d["reward"]["conflict_penalty"]
    assert m["render"]["width"] == d["render"]["width"] and m["render"]["view"] == "intersection"
    assert d["reward"]["alpha"] is None  # defaults untouched


@pytest.mark.parametrize("over, match", [
    ({"rv_ratio": 0.5}, "'rv_ratio'"),
    ({"reward": {"alfa": 1.0}}, "'reward.alfa'"),
    ({"observation": {"typ": "NARL"}}, "'observation.typ'"),
    ({"reward": 1.0}, "'reward' is a section"),
    ({"duration": {"s": 1}}, "'duration' is not a section"),
    ({"observation": {"type": "pixels"}}, "observation.type"),
    ({"rv_rate": 1.5}, "rv_rate"),
    ({"rv_rate": -0.1}, "rv_rate"),
    ({"junction_mode": "roundabout"}, "junction_mode"),
    ({"decision_interval": 1.5, "step_length": 1.0}, "multiple"),
    ({"warmup": 60.0}, "warmup"),
    ({"max_rvs": 0}, "max_rvs"),
    ({"engine": {"gap_acceptanse": 2.0}}, "'engine.gap_acceptanse'"),
    ({"engine": {"step_length": 0.5}}, "top-level"),
    ({"engine": {"hv": {"lenght": 4.0}}}, "'engine.hv.lenght'"),
    ({"engine": {"gap_acceptance": -1.0}}, "gap_acceptance"),
    ({"render": {"view": "3d"}}, "render.view"),
    ({"reward": {"local_waiting": "others"}}, "reward.local_waiting"),
])
def test_bad_config_is_a_clear_error(cross, over, match):
    with pytest.raises(ConfigError, match=match):
        make(cross, **over)


def test_unknown_backend_is_an_error(cross):
    with pytest.raises(ConfigError, match="backend"):
        make(cross, backend="vissim")


def test_rv_mode_needs_controlled_intersections(tmp_path):
    net = nets.straight_road(tmp_path, segments=2)
    sc = Scenario.from_net(net, nets.single_route_demand([["A0B0", "B0C0"]]))
    with pytest.raises(ConfigError, match="controlled intersections"):
        NarlEnv({"scenario": sc, "duration": 60.0, "warmup": 0.0, "junction_mode": "rv"})
    NarlEnv({"scenario": sc, "duration": 60.0, "warmup": 0.0, "junction_mode": "signal"})  # fine without RVs


def test_derived_defaults(cross):
    narl = make(cross, rv_rate=0.4)
    assert narl.alpha == 1.0 and narl.p_target == 0.4
    local = make(cross, observation={"type": "LocalRL"})
    assert local.alpha == 0.0 and local.obs_dim * 2 == narl.obs_dim
    assert make(cross, reward={"alpha": 0.3, "p_target": 0.9}).alpha == 0.3
    assert make(cross, reward={"p_target": 0.9}).p_target == 0.9
    e = make(cross, junction_mode="priority", decision_interval=3.0)
    assert e.junction_mode == "priority" and e.n_substeps == 3
    assert make(cross, max_rvs=7).observation_space.shape == (7, narl.obs_dim)


def test_registration_is_idempotent_and_makes_envs(cross):
    import narl_highway.envs  # noqa: F401  (registers on import)

    ids = register_envs()
    assert register_envs() == ids == list(ENV_ENTRY_POINTS)
    for env_id in ("narl-colorado-v0", "narl-grid-v0", "narl-single-v0"):
        assert env_id in gym.registry
    env = gym.make("narl-single-v0", config={"scenario": cross, "duration": 60.0, "warmup": 10.0})
    assert isinstance(env.unwrapped, SingleIntersectionEnv)
    with pytest.raises(ConfigError, match="'nope'"):
        gym.make("narl-single-v0", config={"nope": 1})


def test_observation_types_and_reward_weights_by_name(cross):
    import numpy as np

    from narl_highway.envs.observation import LocalObservation, NarlObservation, observation_factory

    narl, local = make(cross), make(cross, observation={"type": "LocalRL"})
    assert type(narl.builder) is NarlObservation and type(local.builder) is LocalObservation
    assert narl.observation_space == narl.builder.space(narl.max_rvs)
    assert [n.split(".")[0] for n in local.builder.describe()] == ["local"] * local.obs_dim
    with pytest.raises(ValueError, match="unknown observation type 'Global'; known: NARL, LocalRL"):
        observation_factory("Global", narl.graph, narl.inter, narl.routes)
    # components by name, weighted by config: R_local and R_conflict 1, R_neighbor alpha
    comps = {"R_local": np.array([0.5, -0.2]), "R_conflict": np.array([-1.0, 0.0]), "R_neighbor": np.array([0.4, 0.0])}
    assert narl.reward_fn.weights == {"R_local": 1.0, "R_conflict": 1.0, "R_neighbor": 1.0}
    assert local.reward_fn.weights["R_neighbor"] == 0.0
    np.testing.assert_allclose(make(cross, reward={"alpha": 0.5}).reward_fn.total(comps), [-0.3, -0.2])
    penal = make(cross, reward={"conflict_penalty": 2.5}).reward_fn
    assert penal.entry(np.array([True, False]))["R_conflict"].tolist() == [-2.5, 0.0]

import math

import pytest

from narl_highway.agents.config import RainbowConfig


def test_defaults_match_paper():
    cfg = RainbowConfig()
    assert cfg.hidden_sizes == (512, 512, 512)
    assert cfg.lr == 5e-4
    assert cfg.gamma == 0.99
    assert cfg.iterations == 1000
    assert cfg.n_step == 3 and cfg.num_atoms == 51
    assert cfg.per_alpha == 0.5 and cfg.per_beta0 == 0.4 and cfg.per_beta_final == 1.0
    assert cfg.noisy_sigma0 == 0.5
    assert cfg.device == "auto"
    assert cfg.v_min < cfg.v_max
    assert cfg.total_env_steps == cfg.iterations * cfg.env_steps_per_iteration


@pytest.mark.parametrize(
    "field,value",
    [
        ("hidden_sizes", ()),
        ("hidden_sizes", (512, 0)),
        ("lr", 0.0),
        ("lr", -1e-3),
        ("gamma", 1.5),
        ("n_step", 0),
        ("num_atoms", 1),
        ("v_max", -20.0),
        ("noisy_sigma0", -0.1),
        ("per_alpha", -1.0),
        ("per_beta0", 1.2),
        ("per_beta_final", -0.1),
        ("per_eps", 0.0),
        ("buffer_capacity", 0),
        ("batch_size", 0),
        ("learning_starts", -1),
        ("target_update_period", 0),
        ("train_frequency", 0),
        ("adam_eps", 0.0),
        ("grad_clip_norm", 0.0),
        ("iterations", 0),
        ("env_steps_per_iteration", 0),
        ("device", "gpu"),
        ("seed", 1.5),
        ("lr", float("nan")),
        ("n_step", 2.0),
    ],
)
def test_bad_values_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        RainbowConfig(**{field: value})


def test_validate_on_mutated_instance():
    cfg = RainbowConfig()
    cfg.gamma = -0.5
    with pytest.raises(ValueError, match="gamma"):
        cfg.validate()


def test_batch_larger_than_buffer_rejected():
    with pytest.raises(ValueError, match="batch_size"):
        RainbowConfig(buffer_capacity=10, batch_size=32)


def test_dict_round_trip_and_unknown_keys():
    cfg = RainbowConfig(hidden_sizes=[64, 64], lr=1e-3, device="cpu", grad_clip_norm=math.inf)
    assert cfg.hidden_sizes == (64, 64)  # lists are normalized to tuples
    assert RainbowConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="bogus"):
        RainbowConfig.from_dict({**cfg.to_dict(), "bogus": 1})
    assert cfg.replace(gamma=0.9).gamma == 0.9
    with pytest.raises(ValueError, match="gamma"):
        cfg.replace(gamma=2.0)

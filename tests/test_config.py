"""TrainConfig checks its invariants when it is built, naming the field."""

from __future__ import annotations

import pytest

from chpo_core.config import TrainConfig, field_docs


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"max_grad_norm": -1.0}, "max_grad_norm"),
    ({"max_grad_norm": 0.0}, "max_grad_norm"),
    ({"entropy_coef": -0.1}, "entropy_coef"),
    ({"value_coef": float("nan")}, "value_coef"),
    ({"switch_margin": float("nan")}, "switch_margin"),
    ({"eval_episodes": 0}, "eval_episodes"),
    ({"cost_limits": 1.0}, "cost_limits"),
    ({"cost_limits": (-1.0,)}, "cost_limits"),
    ({"task": "hardmove", "speed_limit": 1.0}, "speed_limit"),
    ({"num_zones": -2}, "num_zones"),
    ({"cost_mode": "always"}, "cost_mode"),
    ({"task": "hardmove", "num_actuators": 3}, "num_actuators"),
])
def test_bad_values_raise_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        TrainConfig(**kwargs)


def test_per_task_minibatch_default_is_clamped_to_small_rollouts():
    cfg = TrainConfig(task="moving", num_envs=2, rollout_steps=32).resolved()
    assert cfg.minibatch_size == 64
    assert TrainConfig(task="parking").resolved().minibatch_size == 64
    assert TrainConfig(task="sliding").resolved().minibatch_size == 320


def test_every_field_has_help_text_and_round_trips():
    docs = field_docs(TrainConfig)
    cfg = TrainConfig(task="sliding", cost_limits=(1.5,), seed=4)
    for name in cfg.to_dict():
        assert docs.get(name), f"field {name} has no docstring"
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unknown config fields"):
        TrainConfig.from_dict({"task": "moving", "batchsize": 3})

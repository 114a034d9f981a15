"""TrainConfig checks its invariants when it is built, naming the field."""

from __future__ import annotations

import dataclasses
import re

import pytest

from chpo_core.cli import build_parser
from chpo_core.config import FAMILIES, TrainConfig, config_fields, field_docs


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


def test_the_families_compose_every_field_once_in_order():
    names = [f.name for f in dataclasses.fields(TrainConfig)]
    assert [f.name for f in config_fields()] == names
    per_family = [[f.name for f in dataclasses.fields(fam.cls)] for fam in FAMILIES]
    assert [n for family in per_family for n in family] == names  # disjoint, in field order
    family = {f.name: f.family for f in config_fields()}
    assert family["gamma"] == "common" and family["clip_ratio"] == "on-policy"
    assert family["switch_margin"] == "switch" and family["pid_kp"] == "lagrange"
    assert family["replay_size"] == "off-policy"
    # The flat names keep working everywhere.
    cfg = dataclasses.replace(TrainConfig(gamma=0.9), tau=0.5, switch_margin=0.1)
    assert (cfg.gamma, cfg.tau, cfg.switch_margin) == (0.9, 0.5, 0.1)


def test_a_config_json_loads_whatever_its_key_order():
    data = TrainConfig(task="hardmove", seed=3).resolved().to_dict()
    assert TrainConfig.from_dict(dict(reversed(list(data.items())))).to_dict() == data


@pytest.mark.parametrize("f", [f for f in config_fields() if f.constraints.low is not None],
                         ids=lambda f: f.name)
def test_every_declared_lower_bound_is_checked_naming_field_and_value(f):
    low = f.constraints.low
    bad = low if f.constraints.open_low else low - 1
    value = (float(bad),) if f.type == tuple[float, ...] else f.type(bad)
    with pytest.raises(ValueError, match=f"^{f.name} must be {re.escape(f.constraints.describe())}"
                                         f", got {re.escape(str(value))}$"):
        TrainConfig(**{f.name: value})


@pytest.mark.parametrize("f", [f for f in config_fields() if f.constraints.choices],
                         ids=lambda f: f.name)
def test_every_declared_choice_is_checked(f):
    for choice in f.constraints.choices:
        assert getattr(TrainConfig(**{f.name: choice}), f.name) == choice
    with pytest.raises(ValueError, match=f"^{f.name} must be one of .*, got 'nope'$"):
        TrainConfig(**{f.name: "nope"})


def test_help_groups_the_flags_by_family():
    text = build_parser()._subparsers._group_actions[0].choices["train"].format_help()
    headings = [f"{fam.title} options, read by {', '.join(fam.algos)}:" for fam in FAMILIES]
    at = [text.index(h) for h in headings]
    assert at == sorted(at)
    on_policy, switch = text[at[1]:at[2]], text[at[2]:at[3]]
    assert "--clip-ratio" in on_policy and "--switch-margin" not in on_policy
    assert "--switch-margin" in switch
    assert "(default: 0.2; in (0, 1))" in " ".join(on_policy.split())  # argparse wraps lines

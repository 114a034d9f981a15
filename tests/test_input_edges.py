"""Validation at the edge: non-finite and mistyped config values, counts, non-real actions."""

from __future__ import annotations

import dataclasses
import math
import types
import typing
import warnings

import numpy as np
import pytest

from chpo_core.cli import main
from chpo_core.config import TrainConfig
from chpo_core.gym_envs import MovingEnv
from chpo_core.tasks import HybridVectorEnv, make_task, validate_action

HINTS = typing.get_type_hints(TrainConfig)


def scalar_fields(kind: type) -> list[str]:
    """TrainConfig fields annotated ``kind`` or ``kind | None``."""
    names = []
    for f in dataclasses.fields(TrainConfig):
        hint = HINTS[f.name]
        if hint is kind or (isinstance(hint, types.UnionType)
                            and set(typing.get_args(hint)) == {kind, type(None)}):
            names.append(f.name)
    return names


FLOAT_FIELDS = scalar_fields(float)
INT_FIELDS = scalar_fields(int)


def test_the_field_lists_are_what_the_config_has() -> None:
    assert {"learning_rate", "log_std_init", "gamma", "speed_limit", "lagrange_max",
            "updates_per_step", "switch_margin"} <= set(FLOAT_FIELDS)
    assert {"num_envs", "total_steps", "seed", "eval_episodes"} <= set(INT_FIELDS)


@pytest.mark.parametrize("name", FLOAT_FIELDS)
@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan])
def test_every_float_field_refuses_non_finite_values(name, value) -> None:
    with pytest.raises(ValueError, match=f"^{name} must be finite, got {value!r}"):
        TrainConfig(**{name: value})


@pytest.mark.parametrize("name", FLOAT_FIELDS)
@pytest.mark.parametrize("value", ["0.1", True, 1 + 0j, [0.1]])
def test_every_float_field_refuses_non_numbers(name, value) -> None:
    with pytest.raises(ValueError, match=f"^{name} must be a number"):
        TrainConfig(**{name: value})


@pytest.mark.parametrize("name", INT_FIELDS)
@pytest.mark.parametrize("value", ["3", 2.0, True])
def test_every_int_field_refuses_non_integers(name, value) -> None:
    with pytest.raises(ValueError, match=f"^{name} must be an integer"):
        TrainConfig(**{name: value})


@pytest.mark.parametrize("name", ["num_envs", "rollout_steps", "update_epochs",
                                  "torch_threads", "checkpoint_every", "cost_min_episodes",
                                  "cost_window", "replay_size", "replay_batch_size",
                                  "epsilon_steps", "n_step", "total_steps", "eval_episodes",
                                  "minibatch_size"])
@pytest.mark.parametrize("value", [0, -1])
def test_counts_are_at_least_one(name, value) -> None:
    with pytest.raises(ValueError, match=name):
        TrainConfig(**{name: value})


def test_other_types_and_the_seed() -> None:
    with pytest.raises(ValueError, match="normalize_obs must be true or false, got 1"):
        TrainConfig(normalize_obs=1)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="task must be a string"):
        TrainConfig(task=3)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="seed must be >= 0"):
        TrainConfig(seed=-1)
    with pytest.raises(ValueError, match="cost_limits must be numbers"):
        TrainConfig(cost_limits=(1j,))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="cost_limits must be finite"):
        TrainConfig(cost_limits=(math.inf,))
    with pytest.raises(ValueError, match="extra must be a dict"):
        TrainConfig(extra=[])  # type: ignore[arg-type]
    # Integers are numbers: a float field takes 1, and from_dict keeps working on JSON.
    assert TrainConfig(learning_rate=1).learning_rate == 1
    assert TrainConfig.from_dict(TrainConfig().to_dict()) == TrainConfig()


@pytest.mark.parametrize(("flag", "value", "field"), [
    ("--learning-rate", "inf", "learning_rate"), ("--log-std-init", "nan", "log_std_init"),
    ("--gamma", "nan", "gamma"), ("--speed-limit", "-inf", "speed_limit"),
    ("--num-envs", "0", "num_envs"), ("--seed", "-2", "seed")])
def test_the_cli_refuses_them_before_training(tmp_path, capsys, flag, value, field) -> None:
    # flag=value: argparse would read a separate "-inf" as a flag
    assert main(["train", "--out", str(tmp_path / "r"), f"{flag}={value}", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert field in err and value in err
    assert not (tmp_path / "r").exists()


# -- actions ----------------------------------------------------------------------------------
@pytest.mark.parametrize("p", [
    np.zeros((2, 2), np.complex128), np.full((2, 2), 0.5 + 0.5j), np.zeros((2, 2), bool),
    np.array([[0.1, "a"], [0, 0]], dtype=object), [["0.1", "0.2"], ["0", "0"]],
    [[0.1, None], [0.0, 0.0]]])
def test_tasks_refuse_p_that_is_not_real_numbers(p) -> None:
    env = HybridVectorEnv(make_task("moving"), num_envs=2)
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning: an error instead
        with pytest.raises(ValueError, match="action field 'p' must be real numbers, got dtype"):
            env.step(np.zeros(2, np.int64), p)


def test_real_p_of_any_real_dtype_is_accepted() -> None:
    spec = make_task("moving").spec
    for dtype in (np.float32, np.float64, np.int64, np.uint8):
        k, p = validate_action([0, 1], np.ones((2, spec.num_params), dtype), 2,
                               spec.num_discrete, spec.num_params)
        assert p.dtype == np.float64 and np.all(p == 1.0)


@pytest.mark.parametrize("k", [np.array([True, False]), np.array([1 + 0j, 0j]),
                               np.array(["0", "1"])])
def test_tasks_refuse_k_that_is_not_integers(k) -> None:
    spec = make_task("moving").spec
    with pytest.raises(ValueError, match="action field 'k'"):
        validate_action(k, np.zeros((2, spec.num_params)), 2, spec.num_discrete,
                        spec.num_params)


def test_the_gymnasium_env_refuses_complex_p() -> None:
    env = MovingEnv()
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="'p' must be real numbers, got dtype complex128"):
            env.step((0, np.array([0.5 + 1j, 0.0])))

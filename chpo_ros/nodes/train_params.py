"""``chpo_core.config.TrainConfig`` as ROS parameters (the policy and learner nodes).

:data:`TrainParams` is a frozen dataclass *generated* from
:func:`chpo_core.config.config_fields` (the reflection ``chpo train``'s flags come from too):
one :func:`chpo_ros.nodes.params.option` field per ``TrainConfig`` field, with the field's
docstring as its description and its declared choices as the parameter's, so the two never
drift apart. Ranges are not in the descriptors: ``TrainConfig`` checks them, naming the
field. Differences, all forced by ROS parameter types:

* ``X | None`` fields take a sentinel for ``None``, one rule for every such field
  (:data:`NONE_SENTINEL_DEFAULT`): a number any negative value, by default ``-1`` (e.g.
  ``total_steps`` and ``minibatch_size``: the per-task default) or ``-1.0`` (e.g.
  ``speed_limit``: "off"; ``lagrange_max``), a string the empty string (``cost_mode``: the
  task's default), which is then one of its choices;
* ``cost_limits`` defaults to the empty list, "not given": the TaskSpec's limits with
  ``task:=from_spec`` (:func:`cost_limits_given`), else ``TrainConfig``'s (1.0);
* ``num_envs`` is not a parameter: a node serves ``len(env_namespaces)`` envs;
* ``extra`` (free-form notes) is not a parameter.

Structural fields (the task, the network, the rollout shape, the seed) are read-only;
:data:`RUNTIME_FIELDS` may be changed with ``set_parameters`` (the learner applies them
between epochs). :func:`train_config` turns the declared values (or a ``config.json``)
into a validated ``TrainConfig`` (``ValueError`` names the bad field).
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from chpo_core.config import ConfigField, TrainConfig, config_fields
from chpo_ros.nodes.params import option

EXCLUDED = ("num_envs", "extra")
"""``TrainConfig`` fields that are not parameters (see the module docstring)."""

RUNTIME_FIELDS = frozenset({
    "total_steps", "update_epochs", "learning_rate", "gamma", "gae_lambda", "clip_ratio",
    "max_grad_norm", "value_coef", "entropy_coef", "switch_margin", "cost_step_reward_weight",
})
"""Fields CHPO reads at every epoch: settable at runtime, applied before the next update."""

# -- the one sentinel rule: how an optional field's None is spelled as a parameter ---------------
NONE_SENTINEL_DEFAULT: dict[type, Any] = {int: -1, float: -1.0, str: ""}
"""Sentinel of an optional ``int`` / ``float`` field (any negative value stands for
``None``) and of an optional ``str`` field (the empty string)."""


def _sentinel(f: ConfigField) -> Any:
    if f.type not in NONE_SENTINEL_DEFAULT:
        raise TypeError(f"TrainConfig.{f.name}: optional {f.type} has no ROS sentinel")
    return NONE_SENTINEL_DEFAULT[f.type]


def _is_none_sentinel(value: Any) -> bool:
    """Whether a parameter value stands for ``None`` (negative number, empty string)."""
    return value == "" if isinstance(value, str) else value < 0


def _config_value(name: str, value: Any) -> Any:
    """A parameter's value as the config field's: ``None`` for an optional field's sentinel."""
    if name in NONE_SENTINEL and value is not None and _is_none_sentinel(value):
        return None
    return value


PARAMETER_FIELDS = tuple(f for f in config_fields() if f.name not in EXCLUDED)
"""The ``TrainConfig`` fields that are parameters, in their order."""

NONE_SENTINEL = {f.name: _sentinel(f) for f in PARAMETER_FIELDS if f.optional}
"""Value that stands for ``None`` per optional field (any negative value does)."""


COST_LIMITS_NOT_GIVEN: tuple[float, ...] = ()
"""The ``cost_limits`` parameter's default: the user did not set it (the module docstring)."""


def _parameter(f: ConfigField, runtime: frozenset[str]) -> tuple[str, Any, Any]:
    """``(name, type, option)`` of the parameter of ``f``: an optional field's default and
    choices take its sentinel, and its description says so."""
    default, text, choices = f.default, f.help, f.constraints.choices
    if f.name == "cost_limits":
        default = COST_LIMITS_NOT_GIVEN
        text += (f" (empty: not given; the TaskSpec's with task from_spec, else "
                 f"{list(f.default)})")
    if f.optional:
        sentinel = NONE_SENTINEL[f.name]
        text += (" (empty: None)" if f.type is str
                 else f" (a negative value, e.g. {sentinel}: None)")
        default = sentinel if default is None else default
        choices = None if choices is None else (sentinel, *choices)
    return f.name, f.type, option(default, text, choices=choices,
                                  read_only=f.name not in runtime)


def _make_train_params(name: str, runtime: frozenset[str]) -> type:
    cls = dataclasses.make_dataclass(name, [_parameter(f, runtime) for f in PARAMETER_FIELDS],
                                     frozen=True)
    cls.__module__ = __name__
    cls.__doc__ = "Every ``TrainConfig`` field but ``num_envs`` and ``extra``, as parameters."
    return cls


TrainParams: Any = _make_train_params("TrainParams", RUNTIME_FIELDS)
"""The learner's training parameters (:data:`RUNTIME_FIELDS` settable)."""
FixedTrainParams: Any = _make_train_params("FixedTrainParams", frozenset())
"""The same, all read-only (the policy node: it only builds the network from them)."""


def train_config(params: Any, num_envs: int, config_json: str = "") -> TrainConfig:
    """The resolved ``TrainConfig`` of a node serving ``num_envs`` envs.

    ``config_json`` (a headless run's ``config.json``), when given, replaces the individual
    parameters; its ``num_envs`` must then equal ``num_envs``.
    """
    if config_json:
        try:
            data = json.loads(Path(config_json).read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise ValueError(f"parameter config_json: cannot read {config_json!r}: {err}"
                             ) from None
        cfg = TrainConfig.from_dict(data)
        if cfg.num_envs != num_envs:
            raise ValueError(f"parameter config_json: num_envs = {cfg.num_envs} but this node "
                             f"serves {num_envs} env(s) (env_namespaces)")
        return cfg.resolved()
    values = {f.name: _config_value(f.name, getattr(params, f.name))
              for f in dataclasses.fields(params)}
    if not cost_limits_given(params):
        del values["cost_limits"]  # TrainConfig's default; from_spec replaces it later
    return TrainConfig(num_envs=num_envs, **values).resolved()


def cost_limits_given(params: Any) -> bool:
    """Whether the user set the ``cost_limits`` parameter (its default is the empty list)."""
    return tuple(params.cost_limits) != COST_LIMITS_NOT_GIVEN


def updated_config(cfg: TrainConfig, parameters: list[Any]) -> TrainConfig:
    """``cfg`` with runtime ``set_parameters`` applied (``ValueError`` if one is invalid or
    read-only; names of other parameters are ignored)."""
    known = {f.name for f in config_fields()}
    changes: dict[str, Any] = {}
    for p in parameters:
        if p.name not in known:
            continue
        if p.name not in RUNTIME_FIELDS:
            raise ValueError(f"parameter {p.name} is read-only")
        value = _config_value(p.name, p.value)
        if isinstance(getattr(cfg, p.name), float) and isinstance(value, int):
            value = float(value)
        changes[p.name] = value
    return dataclasses.replace(cfg, **changes).resolved() if changes else cfg

"""``chpo_core.config.TrainConfig`` as ROS parameters (the policy and learner nodes).

:data:`TrainParams` is a frozen dataclass *generated* from ``TrainConfig``: one
:func:`chpo_ros.nodes.params.option` field per ``TrainConfig`` field, with the field's docstring
as its description (``chpo train --help`` shows the same text), so the two never drift
apart. Differences, all forced by ROS parameter types:

* ``X | None`` fields take a negative sentinel (any negative value means ``None``): ``-1``
  for ``total_steps`` and ``minibatch_size`` (the per-task default), ``-1.0`` for
  ``speed_limit`` ("off") and for any other optional number (e.g. ``lagrange_max``);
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
import types
import typing
from pathlib import Path
from typing import Any

from chpo_core.config import ALGOS, ROLLOUT_ACTORS, TrainConfig, field_docs
from chpo_core.tasks import TASK_NAMES
from chpo_core.tasks.zones import COST_MODES, LAYOUTS
from chpo_ros.nodes.params import option

EXCLUDED = ("num_envs", "extra")
"""``TrainConfig`` fields that are not parameters (see the module docstring)."""

RUNTIME_FIELDS = frozenset({
    "total_steps", "update_epochs", "learning_rate", "gamma", "gae_lambda", "clip_ratio",
    "max_grad_norm", "value_coef", "entropy_coef", "switch_margin", "cost_step_reward_weight",
})
"""Fields CHPO reads at every epoch: settable at runtime, applied before the next update."""

NONE_SENTINEL_DEFAULT: dict[type, Any] = {int: -1, float: -1.0, str: ""}
"""Sentinel of an optional ``int`` / ``float`` field (any negative value stands for
``None``) and of an optional ``str`` field (the empty string)."""


def _optional_fields() -> dict[str, Any]:
    """``{name: sentinel}`` of every ``X | None`` field of ``TrainConfig`` (``X`` a number)."""
    hints = typing.get_type_hints(TrainConfig)
    out: dict[str, Any] = {}
    for f in dataclasses.fields(TrainConfig):
        tp = hints[f.name]
        if f.name in EXCLUDED or not (isinstance(tp, types.UnionType)
                                      or typing.get_origin(tp) is typing.Union):
            continue
        base = next(a for a in typing.get_args(tp) if a is not type(None))
        if base not in NONE_SENTINEL_DEFAULT:
            raise TypeError(f"TrainConfig.{f.name}: optional {base} has no ROS sentinel")
        out[f.name] = NONE_SENTINEL_DEFAULT[base]
    return out


NONE_SENTINEL = _optional_fields()
"""Value that stands for ``None`` per optional field (any negative value does)."""

_CHOICES = {"task": TASK_NAMES, "algo": ALGOS, "cost_mode": ("", *COST_MODES),
            "zone_layout": LAYOUTS, "rollout_actor": ROLLOUT_ACTORS}


def _is_none_sentinel(value: Any) -> bool:
    """Whether a parameter value stands for ``None`` (negative number, empty string)."""
    return value == "" if isinstance(value, str) else value < 0


def _make_train_params(name: str, runtime: frozenset[str]) -> type:
    docs = field_docs(TrainConfig)
    hints = typing.get_type_hints(TrainConfig)
    fields: list[tuple[str, Any, Any]] = []
    for f in dataclasses.fields(TrainConfig):
        if f.name in EXCLUDED:
            continue
        tp, default = hints[f.name], f.default
        text = docs.get(f.name, "")
        if isinstance(tp, types.UnionType) or typing.get_origin(tp) is typing.Union:
            tp = next(a for a in typing.get_args(tp) if a is not type(None))
            sentinel = NONE_SENTINEL[f.name]
            text += (" (empty: None)" if tp is str
                     else f" (a negative value, e.g. {sentinel}: None)")
            default = sentinel if default is None else default
        fields.append((f.name, tp, option(default, text, choices=_CHOICES.get(f.name),
                                          read_only=f.name not in runtime)))
    cls = dataclasses.make_dataclass(name, fields, frozen=True)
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
    values = {f.name: getattr(params, f.name) for f in dataclasses.fields(params)}
    for name in NONE_SENTINEL:
        if _is_none_sentinel(values[name]):
            values[name] = None
    return TrainConfig(num_envs=num_envs, **values).resolved()


def updated_config(cfg: TrainConfig, parameters: list[Any]) -> TrainConfig:
    """``cfg`` with runtime ``set_parameters`` applied (``ValueError`` if one is invalid or
    read-only; names of other parameters are ignored)."""
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    changes: dict[str, Any] = {}
    for p in parameters:
        if p.name not in known:
            continue
        if p.name not in RUNTIME_FIELDS:
            raise ValueError(f"parameter {p.name} is read-only")
        value = p.value
        if p.name in NONE_SENTINEL and value is not None and _is_none_sentinel(value):
            value = None
        elif isinstance(getattr(cfg, p.name), float) and isinstance(value, int):
            value = float(value)
        changes[p.name] = value
    return dataclasses.replace(cfg, **changes).resolved() if changes else cfg

"""Config dataclasses -> ROS parameters with ``ParameterDescriptor``s (docs/ros.md, "Parameters").

A node's configuration is one frozen dataclass whose fields are made with :func:`option`
(default, description, range or choices, read-only or not) and whose ``__post_init__`` checks
its invariants. :func:`declare_config` declares one parameter per field and returns the
validated instance; :func:`update_config` applies a runtime ``set_parameters`` to it. Values
come from ``--ros-args -p name:=value`` and ``--params-file`` as usual.

``float`` and array fields are declared with dynamic typing and coerced here, because ROS
parses ``-p rate_hz:=20`` as an integer and an empty default array as a byte array; the
descriptor still documents the type and range, and the range is checked here.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any, TypeVar

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
)
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

T = TypeVar("T")


def option(default: Any, help: str, *, low: float | None = None, high: float | None = None,
           choices: tuple[Any, ...] | None = None, read_only: bool = True) -> Any:
    """A config field that becomes a ROS parameter (``read_only`` for structural ones)."""
    meta = {"help": help, "low": low, "high": high, "choices": choices, "read_only": read_only}
    return dataclasses.field(default=default, metadata=meta)


def _kind(tp: Any) -> int:
    if tp is bool:
        return ParameterType.PARAMETER_BOOL
    if tp is int:
        return ParameterType.PARAMETER_INTEGER
    if tp is float:
        return ParameterType.PARAMETER_DOUBLE
    if tp is str:
        return ParameterType.PARAMETER_STRING
    if typing.get_origin(tp) is tuple:
        item = typing.get_args(tp)[0]
        return {float: ParameterType.PARAMETER_DOUBLE_ARRAY,
                int: ParameterType.PARAMETER_INTEGER_ARRAY,
                str: ParameterType.PARAMETER_STRING_ARRAY}[item]
    raise TypeError(f"unsupported config field type {tp!r}")


def _coerce(value: Any, tp: Any, name: str) -> Any:
    """A ROS parameter value as the field's Python type (ints accepted for floats)."""
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"parameter {name} must be a number, got {value!r}")
        return float(value)
    if typing.get_origin(tp) is tuple:
        item = typing.get_args(tp)[0]
        items = list(value) if value is not None else []
        if item is float and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                 for v in items):
            return tuple(float(v) for v in items)
        if all(isinstance(v, item) and not isinstance(v, bool) for v in items) or not items:
            return tuple(items)
        raise ValueError(f"parameter {name} must be a list of {item.__name__}, got {value!r}")
    if not isinstance(value, tp) or (tp is int and isinstance(value, bool)):
        raise ValueError(f"parameter {name} must be {tp.__name__}, got {value!r}")
    return value


def _descriptor(name: str, tp: Any, meta: dict[str, Any]) -> ParameterDescriptor:
    text = meta["help"]
    if meta["choices"]:
        text += f" One of {list(meta['choices'])}."
    desc = ParameterDescriptor(name=name, description=text, read_only=meta["read_only"])
    kind = _kind(tp)
    low, high = meta["low"], meta["high"]
    if kind in (ParameterType.PARAMETER_BOOL, ParameterType.PARAMETER_INTEGER,
                ParameterType.PARAMETER_STRING):
        desc.type = kind
        if kind == ParameterType.PARAMETER_INTEGER and low is not None and high is not None:
            desc.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=0)]
    else:
        # See the module docstring: coerced and range-checked in check_ranges().
        desc.dynamic_typing = True
        desc.additional_constraints = f"{_type_name(tp)}; integers are accepted for floats"
        if kind == ParameterType.PARAMETER_DOUBLE and low is not None and high is not None:
            desc.floating_point_range = [
                FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]
    return desc


def _type_name(tp: Any) -> str:
    if typing.get_origin(tp) is tuple:
        return f"list of {typing.get_args(tp)[0].__name__}"
    return str(tp.__name__)


def check_ranges(cfg: Any) -> None:
    """``ValueError`` naming the first field outside its range or choices."""
    for f in dataclasses.fields(cfg):
        value, meta = getattr(cfg, f.name), f.metadata
        if not meta:
            continue
        if meta.get("choices") and value not in meta["choices"]:
            raise ValueError(f"parameter {f.name} must be one of {list(meta['choices'])}, "
                             f"got {value!r}")
        items = value if isinstance(value, tuple) else (value,)
        for v in items:
            if not isinstance(v, (int, float)) or isinstance(v, bool):
                continue
            if meta.get("low") is not None and v < meta["low"]:
                raise ValueError(f"parameter {f.name} must be >= {meta['low']}, got {v}")
            if meta.get("high") is not None and v > meta["high"]:
                raise ValueError(f"parameter {f.name} must be <= {meta['high']}, got {v}")


def declare_config(node: Any, cls: type[T]) -> T:
    """Declare one parameter per field of ``cls`` on ``node`` and return the validated config.

    Raises ``ValueError`` (naming the parameter) when a value has the wrong type, is out of
    range, or breaks an invariant checked by ``cls.__post_init__``.
    """
    hints = typing.get_type_hints(cls)
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        tp = hints[f.name]
        default = f.default
        ros_default = list(default) if isinstance(default, tuple) else default
        try:
            node.declare_parameter(f.name, ros_default,
                                   _descriptor(f.name, tp, dict(f.metadata)))
        except (InvalidParameterTypeException, InvalidParameterValueException) as err:
            raise ValueError(f"parameter {f.name}: {err}") from None
        values[f.name] = _coerce(node.get_parameter(f.name).value, tp, f.name)
    cfg = cls(**values)
    check_ranges(cfg)
    return cfg


def update_config(cfg: T, parameters: list[Any]) -> T:
    """``cfg`` with the given ``rclpy.parameter.Parameter``s applied (names not in ``cfg`` are
    ignored); ``ValueError`` if a value is invalid."""
    hints = typing.get_type_hints(type(cfg))
    changes = {p.name: _coerce(p.value, hints[p.name], p.name)
               for p in parameters if p.name in hints}
    if not changes:
        return cfg
    new = dataclasses.replace(cfg, **changes)  # type: ignore[type-var]
    check_ranges(new)
    return new


def describe(cls: type) -> str:
    """One line per parameter: ``name (type, default): description`` (for ``--help``)."""
    hints = typing.get_type_hints(cls)
    lines = []
    for f in dataclasses.fields(cls):
        ro = "" if not f.metadata.get("read_only", True) else ", read-only"
        lines.append(f"  {f.name} ({_type_name(hints[f.name])}, "
                     f"default {f.default!r}{ro}): {f.metadata.get('help', '')}")
    return "\n".join(lines)

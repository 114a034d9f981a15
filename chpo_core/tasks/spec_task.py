"""A task known only by its shapes and bounds: a robot's TaskSpec, with no dynamics.

A robot behind a bridge (docs/robot_bridge.md) is not one of the built-in tasks: its steps
come from the robot through the ROS nodes, so ``chpo_core`` never simulates it. What the
algorithm, the networks and the normaliser need to be built is only the shape of the task
(``obs_dim``, ``K``, ``P``, ``param_mask``, the parameter bounds and the cost names), which
is what :class:`SpecTask` holds. It is what ``task = "from_spec"`` (:data:`FROM_SPEC`) means:
the policy and learner nodes build one from the first TaskSpec they receive.

Every checkpoint of an on-policy algorithm carries the :func:`task_record` of the task its
network was built from (``state["task_spec"]``), so that an evaluation, a resume or a policy
node can refuse a task of another shape with :func:`record_mismatches`, naming the field and
both values. Checkpoints written before the record existed have none; they load as before.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from chpo_core.tasks.base import HybridTask, StepOutput, TaskSpec

FROM_SPEC = "from_spec"
"""The ``task`` value that takes the task's shape from a robot's TaskSpec."""

RECORD_KEY = "task_spec"
"""Checkpoint entry holding :func:`task_record` of the network's task."""

NETWORK_FIELDS = ("obs_dim", "num_discrete", "num_params", "param_mask", "param_low",
                  "param_high", "cost_names")
"""Record fields a network depends on: the ones :func:`record_mismatches` compares."""

UNIT_BOUND = 1.0
"""The policy's parameters are normalised to ``[-1, 1]`` (the tasks clip to it)."""


@dataclass(frozen=True)
class SpecTask(HybridTask[tuple]):
    """A task with a :class:`TaskSpec` and parameter bounds but no dynamics (module
    docstring). ``reset_state``, ``step`` and ``observe`` raise: its steps come from the
    robot through the nodes."""

    spec: TaskSpec
    param_low: tuple[float, ...]
    param_high: tuple[float, ...]
    num_uniforms: int = 0

    def __post_init__(self) -> None:
        p = self.spec.num_params
        for name in ("param_low", "param_high"):
            if len(getattr(self, name)) != p:
                raise ValueError(f"TaskSpec.{name} must have num_params = {p} entries, got "
                                 f"{list(getattr(self, name))}")
        for j, (lo, hi) in enumerate(zip(self.param_low, self.param_high, strict=True)):
            if (lo, hi) != (-UNIT_BOUND, UNIT_BOUND):
                raise ValueError(
                    f"TaskSpec.param_low[{j}], param_high[{j}] = {lo}, {hi}: the policy's "
                    "parameters are normalised to [-1, 1]; publish -1 and 1 and scale to "
                    "physical units inside the bridge (docs/robot_bridge.md)")

    def _no_dynamics(self) -> NotImplementedError:
        return NotImplementedError(
            f"task {self.spec.name!r} was built from a TaskSpec: it has shapes and bounds but "
            "no dynamics; its steps come from the robot through the ROS nodes")

    def reset_state(self, u: np.ndarray) -> tuple:
        raise self._no_dynamics()

    def step(self, state: tuple, k: np.ndarray, p: np.ndarray) -> StepOutput[tuple]:
        raise self._no_dynamics()

    def observe(self, state: tuple, dtype: type = np.float64) -> np.ndarray:
        raise self._no_dynamics()


def _floats(values: Any) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=np.float64).reshape(-1)]


def task_record(task: HybridTask[Any]) -> dict[str, Any]:
    """The task's shape and bounds as plain values (``torch.load(weights_only=True)`` safe):
    what a checkpoint stores under :data:`RECORD_KEY`. Built-in tasks have bounds
    ``[-1, 1]``."""
    p = task.spec.num_params
    return spec_record(task.spec, getattr(task, "param_low", (-UNIT_BOUND,) * p),
                       getattr(task, "param_high", (UNIT_BOUND,) * p))


def spec_record(spec: TaskSpec, param_low: Any, param_high: Any) -> dict[str, Any]:
    """:func:`task_record` of a spec and its parameter bounds (any bounds: a record is also
    what a TaskSpec is compared by)."""
    return {
        "name": spec.name, "obs_dim": int(spec.obs_dim),
        "num_discrete": int(spec.num_discrete), "num_params": int(spec.num_params),
        "param_mask": np.asarray(spec.param_mask, dtype=bool).tolist(),
        "param_low": _floats(param_low), "param_high": _floats(param_high),
        "cost_names": list(spec.cost_names),
        "obs_low": _floats(spec.obs_low), "obs_high": _floats(spec.obs_high),
        "fallback_discrete": int(spec.fallback_discrete),
        "fallback_params": _floats(spec.fallback_params),
        "max_steps": int(spec.max_steps), "step_period": float(spec.step_period),
    }


def spec_task(spec: TaskSpec, param_low: Any, param_high: Any) -> SpecTask:
    """A :class:`SpecTask` (``ValueError`` naming the field for bounds other than
    ``[-1, 1]`` or of the wrong length)."""
    return SpecTask(spec, tuple(_floats(param_low)), tuple(_floats(param_high)))


def task_from_record(record: dict[str, Any]) -> SpecTask:
    """The :class:`SpecTask` of a :func:`task_record` (``ValueError`` naming a missing or
    unusable field)."""
    try:
        spec = TaskSpec(
            name=str(record["name"]), obs_dim=int(record["obs_dim"]),
            num_discrete=int(record["num_discrete"]), num_params=int(record["num_params"]),
            param_mask=np.asarray(record["param_mask"], dtype=bool).reshape(
                int(record["num_discrete"]), int(record["num_params"])),
            obs_low=np.asarray(record["obs_low"], dtype=np.float32),
            obs_high=np.asarray(record["obs_high"], dtype=np.float32),
            max_steps=int(record["max_steps"]),
            fallback_discrete=int(record["fallback_discrete"]),
            fallback_params=np.asarray(record["fallback_params"], dtype=np.float32),
            cost_names=tuple(str(n) for n in record["cost_names"]),
            step_period=float(record["step_period"]))
    except KeyError as err:
        raise ValueError(f"checkpoint entry {RECORD_KEY!r} has no field {err}") from None
    except (TypeError, ValueError) as err:
        raise ValueError(f"checkpoint entry {RECORD_KEY!r} is not usable: {err}") from None
    return spec_task(spec, record["param_low"], record["param_high"])


def _shown(field: str, value: Any) -> str:
    if field == "param_mask":
        return str(np.asarray(value, dtype=int).tolist())
    return str(list(value)) if isinstance(value, (list, tuple)) else str(value)


def record_mismatches(expected: dict[str, Any], got: dict[str, Any], *,
                      expected_is: str = "the checkpoint's network",
                      got_is: str = "the TaskSpec") -> list[str]:
    """One line per :data:`NETWORK_FIELDS` field that differs between two records, naming
    the field and both values (empty if the network fits ``got``)."""
    out = []
    for name in NETWORK_FIELDS:
        a, b = expected.get(name), got.get(name)
        if name == "param_mask":
            a_arr, b_arr = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
            same = a_arr.shape == b_arr.shape and bool(np.array_equal(a_arr, b_arr))
        else:
            same = a == b
        if not same:
            out.append(f"{name}: {expected_is} has {_shown(name, a)}, {got_is} "
                       f"{_shown(name, b)}")
    return out


def check_record(state: dict[str, Any], task: HybridTask[Any], what: str = "checkpoint"
                 ) -> None:
    """``ValueError`` if ``state`` records a task of another shape than ``task`` (naming the
    fields and both values); a state without a record (an older checkpoint) passes."""
    record = state.get(RECORD_KEY)
    if record is None:
        return
    problems = record_mismatches(record, task_record(task), expected_is=f"the {what}",
                                 got_is=f"task {task.spec.name!r}")
    if problems:
        raise ValueError(f"the {what} was trained on task {record.get('name')!r}, not this "
                         f"one: {'; '.join(problems)}")


__all__ = ["FROM_SPEC", "NETWORK_FIELDS", "RECORD_KEY", "SpecTask", "check_record",
           "record_mismatches", "spec_record", "spec_task", "task_from_record", "task_record"]

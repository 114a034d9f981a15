"""The four constrained hybrid-action tasks as vectorised numpy cores (docs/tasks.md).

``make_task("moving", num_zones=4)`` returns the frozen task (parameters + pure functions);
``HybridVectorEnv(task, num_envs)`` runs N copies with masked auto-reset. The Gymnasium
classes in :mod:`chpo_core.gym_envs` are thin wrappers over the same functions.
"""

from __future__ import annotations

from typing import Any

from chpo_core.tasks.base import HybridTask, StepOutput, TaskSpec, validate_action
from chpo_core.tasks.hardmove import HardMove
from chpo_core.tasks.moving import Moving
from chpo_core.tasks.parking import Parking
from chpo_core.tasks.sliding import Sliding
from chpo_core.tasks.vector import HybridVectorEnv, VectorStep

TASKS: dict[str, type[HybridTask[Any]]] = {
    "moving": Moving,
    "sliding": Sliding,
    "hardmove": HardMove,
    "parking": Parking,
}
TASK_NAMES = tuple(TASKS)


def make_task(name: str, **kwargs: Any) -> HybridTask[Any]:
    """Build a task by name (``moving``, ``sliding``, ``hardmove``, ``parking``) with kwargs."""
    try:
        cls = TASKS[name.lower()]
    except KeyError:
        raise ValueError(f"task must be one of {TASK_NAMES}, got {name!r}") from None
    return cls(**kwargs)


__all__ = [
    "TASKS", "TASK_NAMES", "HardMove", "HybridTask", "HybridVectorEnv", "Moving", "Parking",
    "Sliding", "StepOutput", "TaskSpec", "VectorStep", "make_task", "validate_action",
]

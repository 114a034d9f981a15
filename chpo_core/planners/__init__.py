"""Scripted reference controllers (they give the figures an RL result is compared with).

* :mod:`chpo_core.planners.point_controllers`: controllers for Moving, Sliding and HardMove
  that read only the observation.
* :mod:`chpo_core.planners.parking_planner`: :class:`ParkingPlanner` (hybrid-A* search over
  Parking's primitives, reading the true state) and :func:`evaluate_planner`.

:func:`controller_policy` gives the right one for any task as a batch policy for
:func:`chpo_core.rollout.run_episodes`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from chpo_core.planners.parking_planner import ParkingPlanner, evaluate_planner
from chpo_core.planners.point_controllers import scripted_policy
from chpo_core.tasks import HybridVectorEnv, Parking
from chpo_core.tasks.parking import ParkingState


def controller_policy(task: Any, avoid_zones: bool = True,  # type: ignore[no-untyped-def]
                      planner: str = "detour"):
    """The scripted controller of ``task`` as a batch policy (``avoid_zones``, ``planner``:
    point tasks, see :mod:`chpo_core.planners.point_controllers`)."""
    if not isinstance(task, Parking):
        return scripted_policy(task, avoid_zones, planner)
    parking_planner = ParkingPlanner(task)

    def act(obs: np.ndarray, env: HybridVectorEnv[Any], index: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
        assert env.state is not None
        return parking_planner.act(ParkingState(*(field[index] for field in env.state)), index)

    return act


__all__ = ["ParkingPlanner", "controller_policy", "evaluate_planner", "scripted_policy"]

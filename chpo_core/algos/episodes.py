"""Episode bookkeeping both algorithm families share (on-policy and off-policy).

One home for what :class:`~chpo_core.algos.onpolicy.OnPolicyAlgorithm`,
:class:`~chpo_core.algos.offpolicy.OffPolicyAlgorithm` and the ROS learner
(:mod:`chpo_ros.logic.rollout_assembly`) all need, so that none of them imports another's:

* :data:`TRAIN_SEED_STRIDE` and :func:`train_seeds`: how training envs are seeded;
* :class:`EpisodeTally`: the episodes that ended during one epoch, and their statistics;
* :class:`RecentEpisodes`: the window of the last completed episodes a checkpoint keeps;
* :func:`episode_columns` and :func:`switch_columns`: the ``progress.csv`` columns every
  algorithm's row has (:mod:`chpo_core.algos.base` lists them), next to
  :func:`chpo_core.constraint.cost_columns`.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from chpo_core.constraint import CostEstimate

TRAIN_SEED_STRIDE = 1000
"""Training env ``i`` of seed ``s`` is seeded ``1000 s + i``; evaluation uses other seeds."""


def train_seeds(seed: int, num_envs: int) -> list[int]:
    """The reset seeds of a run's ``num_envs`` training envs (:data:`TRAIN_SEED_STRIDE`)."""
    return [TRAIN_SEED_STRIDE * seed + i for i in range(num_envs)]


class EpisodeTally:
    """The episodes that ended during one rollout (their undiscounted totals)."""

    def __init__(self) -> None:
        self.returns: list[float] = []
        self.costs: list[list[float]] = []
        self.lengths: list[int] = []
        self.successes: list[bool] = []

    def add(self, returns: np.ndarray, costs: np.ndarray, lengths: np.ndarray,
            successes: np.ndarray) -> None:
        self.returns += np.asarray(returns, dtype=np.float64).tolist()
        self.costs += np.asarray(costs, dtype=np.float64).tolist()
        self.lengths += np.asarray(lengths).tolist()
        self.successes += np.asarray(successes, dtype=bool).tolist()

    def stats(self, num_costs: int) -> dict[str, Any]:
        def mean(x: list[Any]) -> float:
            return float(np.mean(x)) if x else float("nan")

        return {"episodes": len(self.returns), "episodic_return": mean(self.returns),
                "episodic_cost": (np.mean(self.costs, axis=0) if self.costs
                                  else np.full(num_costs, np.nan)),
                "episodic_length": mean(self.lengths), "success_rate": mean(self.successes)}


class RecentEpisodes:
    """The returns (and, with ``with_costs``, the costs) of the last ``size`` completed
    episodes; a checkpoint's ``"recent"`` entry (on-policy checkpoints hold both lists,
    off-policy ones the returns only)."""

    def __init__(self, with_costs: bool, size: int = 100):
        self.with_costs = with_costs
        self.returns: deque[float] = deque(maxlen=size)
        self.costs: deque[list[float]] = deque(maxlen=size)

    def add(self, episodes: EpisodeTally) -> None:
        self.returns.extend(episodes.returns)
        if self.with_costs:
            self.costs.extend(episodes.costs)

    def state_dict(self) -> dict[str, Any]:
        state: dict[str, Any] = {"returns": list(self.returns)}
        if self.with_costs:
            state["costs"] = [list(c) for c in self.costs]
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.returns.clear()
        self.returns.extend(state["returns"])
        if self.with_costs:
            self.costs.clear()
            self.costs.extend(state["costs"])


def episode_columns(epoch: int, global_step: int, stats: dict[str, Any]) -> dict[str, Any]:
    """The columns every ``progress.csv`` row starts with: the counters and the epoch's
    episode statistics (:meth:`EpisodeTally.stats`)."""
    return {
        "epoch": epoch,
        "global_step": global_step,
        "charts/episodes": stats["episodes"],
        "charts/episodic_return": stats["episodic_return"],
        "charts/episodic_length": stats["episodic_length"],
        "charts/success_rate": stats["success_rate"],
    }


def switch_columns(branch: str, cost_index: int, estimate: CostEstimate, ca_ratio: float
                   ) -> dict[str, Any]:
    """The ``switch/*`` columns: the objective of the epoch's update (``reward``/``cost``
    for CHPO, ``lagrangian`` for the Lagrangian methods), the constraint a cost update
    worked on (``-1`` for none), the estimate's episodes and source, and the C/A ratio."""
    return {
        "switch/branch": branch,
        "switch/cost_index": cost_index,
        "switch/estimate_episodes": estimate.episodes,
        "switch/estimate_source": estimate.source,
        "switch/ca_ratio": ca_ratio,
    }


__all__ = ["TRAIN_SEED_STRIDE", "EpisodeTally", "RecentEpisodes", "episode_columns",
           "switch_columns", "train_seeds"]

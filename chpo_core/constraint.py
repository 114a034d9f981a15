"""CHPO's constraint module: the episodic-cost estimate and the branch switch (Section 4.4).

Which episodes count (the paper: "the episodes that the current policy completed"): the
episodes that *ended* during the current epoch's rollout, i.e. while the current policy was
acting (an episode that began under the previous policy and ended in this epoch counts;
with 3200-step rollouts and episodes of at most 201 steps, that is a small share). When
fewer than ``min_episodes`` ended in the epoch, the estimate falls back to the most recent
``window`` completed episodes (which then include older epochs'); with no completed episode
at all it is ``nan`` and the constraint counts as satisfied (no evidence of a violation).
The estimate is the mean *undiscounted* episodic cost per signal.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np


class CostEstimate(NamedTuple):
    mean_cost: np.ndarray
    """``(m,)`` mean undiscounted episodic cost (``nan`` with no episode)."""
    episodes: int
    """How many episodes the estimate averages."""
    source: str
    """``"epoch"`` (this epoch's episodes), ``"window"`` (fallback) or ``"none"``."""


class EpisodicCostEstimator:
    """Collects completed episodes' costs and gives the estimate the switch uses."""

    def __init__(self, num_costs: int, min_episodes: int = 10, window: int = 20):
        self.num_costs = num_costs
        self.min_episodes = min_episodes
        self.recent: deque[np.ndarray] = deque(maxlen=window)
        self.epoch: list[np.ndarray] = []

    def start_epoch(self) -> None:
        self.epoch = []

    def add(self, episode_costs: np.ndarray) -> None:
        """Record completed episodes' undiscounted costs, ``(E, m)``."""
        for row in np.asarray(episode_costs, dtype=np.float64).reshape(-1, self.num_costs):
            self.epoch.append(row)
            self.recent.append(row)

    def estimate(self) -> CostEstimate:
        if len(self.epoch) >= self.min_episodes:
            return CostEstimate(np.mean(self.epoch, axis=0), len(self.epoch), "epoch")
        if self.recent:
            return CostEstimate(np.mean(self.recent, axis=0), len(self.recent), "window")
        return CostEstimate(np.full(self.num_costs, np.nan), 0, "none")

    def state_dict(self) -> dict:
        return {"recent": [r.tolist() for r in self.recent],
                "epoch": [r.tolist() for r in self.epoch]}

    def load_state_dict(self, state: dict) -> None:
        self.recent.clear()
        self.recent.extend(np.asarray(r, dtype=np.float64) for r in state["recent"])
        self.epoch = [np.asarray(r, dtype=np.float64) for r in state["epoch"]]


class Branch(NamedTuple):
    """Which objective an epoch's policy update optimises."""

    cost_update: bool
    """False: maximise the reward surrogate (Eq. 12); True: minimise a cost surrogate (Eq. 13)."""
    cost_index: int
    """The constraint the cost update works on (-1 for a reward update)."""


def choose_branch(mean_cost: np.ndarray, limits: np.ndarray, margin: float = 0.0) -> Branch:
    """CHPO's switch (Algorithm 1): reward update if every ``Lbar_i <= cbar_i + eta``.

    Otherwise a cost update on the most violated constraint, measured relative to its limit
    (``(Lbar_i - cbar_i) / cbar_i``; absolute for a zero limit). ``nan`` estimates (no
    episode yet) count as satisfied.
    """
    mean_cost = np.asarray(mean_cost, dtype=np.float64)
    limits = np.asarray(limits, dtype=np.float64)
    over = np.where(np.isnan(mean_cost), -np.inf, mean_cost - limits)
    if np.all(over <= margin):
        return Branch(False, -1)
    relative = np.where(limits > 0, over / np.where(limits > 0, limits, 1.0), over)
    relative = np.where(over > margin, relative, -np.inf)
    return Branch(True, int(np.argmax(relative)))


def cost_columns(cost_names: Sequence[str], episodic_cost: np.ndarray, estimate: CostEstimate,
                 limits: np.ndarray) -> dict[str, Any]:
    """The per-signal ``progress.csv`` columns every algorithm logs: the epoch's mean
    episodic cost, the estimate the constraint handling used and the limit (the first
    signal unsuffixed, the others suffixed ``_<name>``)."""
    columns: dict[str, Any] = {}
    for i, name in enumerate(cost_names):
        suffix = "" if i == 0 else f"_{name}"
        columns[f"charts/episodic_cost{suffix}"] = float(episodic_cost[i])
        columns[f"switch/cost_estimate{suffix}"] = float(estimate.mean_cost[i])
        columns[f"switch/cost_limit{suffix}"] = float(limits[i])
    return columns

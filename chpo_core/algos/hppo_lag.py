"""HPPO-Lag: hybrid PPO with a Lagrange multiplier on the episodic cost (a baseline).

The on-policy loop (:mod:`chpo_core.algos.onpolicy`: the rollout, the advantages of the
reward and of every cost with the same estimator, both critics regressed every epoch, HPPO's
two clipped surrogates) with a multiplier instead of CHPO's switch: every epoch first updates
the multipliers ``lambda_i >= 0`` from the epoch's mean undiscounted episodic cost (the
estimate CHPO's switch uses, :mod:`chpo_core.constraint`; :mod:`chpo_core.lagrange`, plain
Adam ascent or PID), then maximises both surrogates with the penalised advantage

    A = (A_r - sum_i lambda_i A_ci) / (1 + sum_i lambda_i)

(docs/algorithms.md, "HPPO-Lag"; OmniSafe's PPO-Lag form). The penalised advantage is normalised per
minibatch like CHPO's (``normalize_advantages``), so the division keeps the scale of the
raw mix comparable across lambda and the normalisation keeps the step size CHPO's.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from chpo_core.algos.onpolicy import OnPolicyAlgorithm
from chpo_core.buffers import RolloutBatch
from chpo_core.config import TrainConfig
from chpo_core.constraint import Branch
from chpo_core.lagrange import make_multiplier, multiplier_columns
from chpo_core.tasks import HybridTask

LAGRANGIAN = Branch(False, -1)
"""Every HPPO-Lag update optimises the penalised objective (logged as ``lagrangian``)."""


class HPPOLag(OnPolicyAlgorithm):
    """Hybrid PPO-Lagrangian; see the module docstring."""

    def __init__(self, config: TrainConfig, task: HybridTask[Any] | None = None):
        super().__init__(config, task)
        self.multiplier = make_multiplier(self.config, len(self.cost_limits))

    def choose_branch(self, mean_cost: np.ndarray) -> Branch:
        # Once per epoch, before the policy step: lambda from this epoch's episodic cost.
        self.multiplier.update(mean_cost, self.cost_limits)
        return LAGRANGIAN

    def branch_name(self, branch: Branch) -> str:
        return "lagrangian"

    def ca_ratio(self) -> float:
        return float("nan")  # no switch, no C/A ratio

    def policy_advantage(self, batch: RolloutBatch, branch: Branch) -> torch.Tensor:
        lam = self.multiplier.value
        penalised = (batch.advantages_reward - batch.advantages_costs @ lam) / (1.0 + lam.sum())
        return torch.as_tensor(penalised, dtype=torch.float32)

    def extra_columns(self) -> dict[str, Any]:
        return multiplier_columns(self.task.spec.cost_names, self.multiplier.value)

    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        state["multiplier"] = self.multiplier.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.multiplier.load_state_dict(state["multiplier"])


__all__ = ["LAGRANGIAN", "HPPOLag"]

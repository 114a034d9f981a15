"""HPO: the paper's ablation, CHPO with the constraint module removed.

The on-policy loop (:mod:`chpo_core.algos.onpolicy`) where every update is a reward update:
both clipped surrogates maximise the reward advantage (Eq. 12), the cost critics are still
regressed (their columns stay comparable with CHPO's), and the C/A ratio is 0. The
episodic-cost estimate is still logged against the limit, which HPO never acts on.
"""

from __future__ import annotations

import numpy as np

from chpo_core.algos.onpolicy import REWARD_UPDATE, OnPolicyAlgorithm
from chpo_core.constraint import Branch


class HPO(OnPolicyAlgorithm):
    """Hybrid PPO without a constraint module; see the module docstring."""

    def choose_branch(self, mean_cost: np.ndarray) -> Branch:
        return REWARD_UPDATE  # no switch: every epoch maximises the reward surrogate


__all__ = ["HPO"]

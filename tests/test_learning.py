"""Slow learning checks (``make test-slow``): CHPO must actually learn, safely.

HardMove (n = 4, 4 zones, cost limit 1) has a known safe optimum: the scripted detour
controller gets reward 1.99 at episodic cost 0.006, a random policy -0.95 at 0.27
(``benchmarks/results/reference_controllers.md``). A random policy cannot pass these
thresholds; a policy that ignores the zones pays about 0.14 per episode, so the cost bound
is the constraint's, not a free pass.
"""

from __future__ import annotations

import pytest

from chpo_core.algos import CHPO
from chpo_core.config import TrainConfig
from chpo_core.evaluation import evaluate


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_chpo_learns_hardmove_within_the_cost_limit():
    algo = CHPO(TrainConfig(task="hardmove", cost_limits=(1.0,), seed=0))  # 300k steps
    while algo.global_step < algo.config.total_steps:
        algo.train_epoch()
    summary, _ = evaluate(algo.model, algo.task, episodes=100, seed=3, cost_limits=(1.0,))
    assert summary["reward_mean"] >= 0.8, summary  # random: -0.95
    assert summary["cost_mean"] <= 1.0, summary
    assert summary["success_rate"] >= 0.5, summary  # random: 0.02

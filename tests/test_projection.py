"""The ``cost_step_projection`` option: PCGrad-style removal of the conflicting reward part."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from chpo_core.algos.chpo import CHPO
from chpo_core.config import TrainConfig
from chpo_core.constraint import Branch
from chpo_core.losses import project_conflict


def test_project_conflict_by_hand():
    g_p = [torch.tensor([1.0, 0.0]), torch.tensor([0.0])]
    # Conflicting: <g_p, g_s> = -2 -> g_s - (-2 / 1) g_p = [0, 3], [5].
    out = project_conflict(g_p, [torch.tensor([-2.0, 3.0]), torch.tensor([5.0])])
    torch.testing.assert_close(out[0], torch.tensor([0.0, 3.0]))
    torch.testing.assert_close(out[1], torch.tensor([5.0]))
    # Not conflicting: unchanged.
    same = project_conflict(g_p, [torch.tensor([2.0, 3.0]), torch.tensor([5.0])])
    torch.testing.assert_close(same[0], torch.tensor([2.0, 3.0]))
    # A zero primary leaves the secondary alone.
    zero = project_conflict([torch.zeros(2)], [torch.tensor([-1.0, 1.0])])
    torch.testing.assert_close(zero[0], torch.tensor([-1.0, 1.0]))


def test_option_excludes_the_reward_weight():
    with pytest.raises(ValueError, match="cost_step_reward_weight"):
        TrainConfig(cost_step_projection=True, cost_step_reward_weight=0.5)


def _one_cost_step(projection: bool) -> dict[str, torch.Tensor]:
    cfg = TrainConfig(num_envs=2, rollout_steps=32, update_epochs=1, minibatch_size=64,
                      torch_threads=1, cost_step_projection=projection, seed=3)
    algo = CHPO(cfg)
    algo.start_rollout()
    batch, _ = algo.collect_rollout()
    # Costs on every step of one env so the cost advantage is informative.
    batch = batch._replace(advantages_costs=np.linspace(-1, 1, len(batch.obs))[:, None])
    before = {n: p.detach().clone() for n, p in algo.model.named_parameters()}
    algo.update(batch, Branch(True, 0))
    return {n: p.detach() - before[n] for n, p in algo.model.named_parameters()}


def test_projection_changes_only_the_actors_step():
    plain, projected = _one_cost_step(False), _one_cost_step(True)
    w0 = "net.weights.0"
    # The critics' members (2 and up) move exactly as without the option: bit for bit, as
    # their gradients are the same backward pass plus the reward part's exact zeros ...
    torch.testing.assert_close(plain[w0][2:], projected[w0][2:], rtol=0, atol=0)
    # ... while the actors' step differs (the reward part was added).
    assert not torch.allclose(plain[w0][:2], projected[w0][:2])

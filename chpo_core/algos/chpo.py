"""CHPO: Constrained Hybrid-action Policy Optimization (the paper's Algorithm 1).

The on-policy loop (:mod:`chpo_core.algos.onpolicy`: rollout, advantages, HPPO's two clipped
surrogates, both critics regressed every epoch) with CHPO's constraint module:

* **The switch** (:meth:`CHPO.choose_branch`; :mod:`chpo_core.constraint`): the mean
  undiscounted episodic cost of the episodes the current policy completed, against each
  limit plus the tolerance ``switch_margin`` (eta; annealed from ``switch_margin_initial``
  if set, :meth:`CHPO.switch_margin`, and lowered by ``switch_hysteresis`` right after a cost
  update; with ``switch_start_reward`` set, no cost update before the policy's training
  reward has reached it, :meth:`CHPO.end_warmup`). The update then maximises the reward
  advantage (Eq. 12) when every constraint holds, or the negated advantage of the most
  violated cost (Eq. 13) otherwise (:meth:`CHPO.policy_advantage`).
* **The cost step** (:class:`CostStep`, the update's minibatch steps of an Eq. 13 epoch)
  with its options, all off by default: ``cost_advantage`` (``center``: the cost advantage
  centred, not normalised), ``cost_update_epochs`` (fewer passes), ``cost_target_kl`` (an
  early stop on KL), ``cost_step_reward_weight`` (a share of the reward advantage mixed in),
  ``cost_step_projection`` / ``cost_step_keep_reward`` (the reward surrogate's gradient
  projected against the cost step's, or the reverse).
* Each epoch counts as a reward or a cost update; the C/A ratio is cost updates / updates.

HPO, the paper's ablation, is the same loop with the constraint module removed
(:mod:`chpo_core.algos.hpo`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from chpo_core.algos.episodes import RecentEpisodes
from chpo_core.algos.onpolicy import REWARD_UPDATE, OnPolicyAlgorithm, PolicyStep
from chpo_core.buffers import RolloutBatch
from chpo_core.config import TrainConfig
from chpo_core.constraint import Branch, choose_branch
from chpo_core.losses import clipped_surrogate_loss, normalize, project_conflict
from chpo_core.networks import REWARD_CRITIC
from chpo_core.policy import HybridActorCritic
from chpo_core.tasks import HybridTask


class CHPO(OnPolicyAlgorithm):
    """CHPO on one task; see the module docstring."""

    def __init__(self, config: TrainConfig, task: HybridTask[Any] | None = None):
        super().__init__(config, task)
        # switch_start_reward's warm-up: over for good once the reward or the deadline is
        # reached (a checkpoint's counters keep it, so a resumed run does not re-enter it);
        # the tolerance schedule starts at the step it ended.
        self.warmup_over = config.switch_start_reward is None
        self.warmup_end_step = 0
        if config.switch_start_reward is not None:  # the gate averages this many episodes
            self.recent = RecentEpisodes(with_costs=True, size=config.switch_start_window)

    # -- 3. the switch ---------------------------------------------------------------------------
    def choose_branch(self, mean_cost: np.ndarray) -> Branch:
        cfg = self.config
        if not self.warmup_over and not self.end_warmup():
            return REWARD_UPDATE  # warm-up: the task first, whatever the estimate
        margin = self.switch_margin()
        if self.last_cost_update:  # hysteresis: leave the cost branch only clearly inside
            margin -= cfg.switch_hysteresis
        return choose_branch(mean_cost, self.cost_limits, margin)

    def end_warmup(self) -> bool:
        """Whether the warm-up ends this epoch: the last ``switch_start_window`` completed
        training episodes (:attr:`recent`, full) return ``switch_start_reward`` on average, or
        ``switch_start_deadline`` of the budget has passed."""
        cfg = self.config
        assert cfg.switch_start_reward is not None and cfg.total_steps is not None
        returns = self.recent.returns
        rewarded = (len(returns) == returns.maxlen
                    and float(np.mean(returns)) >= cfg.switch_start_reward)
        self.warmup_over = (rewarded
                            or self.global_step >= cfg.switch_start_deadline * cfg.total_steps)
        if self.warmup_over:
            self.warmup_end_step = self.global_step
        return self.warmup_over

    def extra_columns(self) -> dict[str, Any]:
        if self.config.switch_start_reward is None:
            return {}
        return {"switch/warmup": int(not self.warmup_over)}  # 1 while cost updates wait

    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        state["counters"]["warmup_over"] = self.warmup_over
        state["counters"]["warmup_end_step"] = self.warmup_end_step
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        # checkpoints from before the option have no entry: no warm-up to resume
        self.warmup_over = bool(state["counters"].get("warmup_over", True))
        self.warmup_end_step = int(state["counters"].get("warmup_end_step", 0))

    def switch_margin(self) -> float:
        """eta of this epoch: ``switch_margin``, or its annealed schedule (which starts when
        the warm-up ends, if there is one: the limit is tightened from there)."""
        cfg = self.config
        if cfg.switch_margin_initial is None:
            return cfg.switch_margin
        assert cfg.total_steps is not None
        since = self.global_step - self.warmup_end_step
        done = min(1.0, since / (cfg.switch_margin_anneal * cfg.total_steps))
        return cfg.switch_margin_initial + done * (cfg.switch_margin - cfg.switch_margin_initial)

    # -- 4. update -------------------------------------------------------------------------------
    def policy_advantage(self, batch: RolloutBatch, branch: Branch) -> torch.Tensor:
        if branch.cost_update:  # Eq. 13: minimise the cost surrogate = maximise with -A_c
            adv = torch.as_tensor(-batch.advantages_costs[:, branch.cost_index],
                                  dtype=torch.float32)
            if self.config.cost_advantage == "center":
                adv = adv - adv.mean()
            return adv
        return super().policy_advantage(batch, branch)  # Eq. 12

    def policy_step(self, batch: RolloutBatch, branch: Branch) -> PolicyStep:
        if branch.cost_update:
            return CostStep(self, batch)
        return super().policy_step(batch, branch)


class CostStep(PolicyStep):
    """The minibatch steps of a cost update (Eq. 13) with CHPO's cost-step options.

    A cost update may take fewer passes (``cost_update_epochs``) and stop early on KL
    (``cost_target_kl``); with ``cost_advantage = "center"`` its advantage, centred by
    :meth:`CHPO.policy_advantage`, is not normalised per minibatch. The other options use
    the reward advantage ``A_r`` (normalised per minibatch like the policy's):
    ``cost_step_reward_weight`` adds ``w A_r`` to the advantage, ``cost_step_projection`` and
    ``cost_step_keep_reward`` compute the reward surrogate's gradient and project it against
    the cost step's (or the reverse) before the optimiser step.
    """

    def __init__(self, algo: CHPO, batch: RolloutBatch):
        cfg = algo.config
        super().__init__(cfg)
        self.passes = cfg.cost_update_epochs or self.passes
        self.target_kl = cfg.cost_target_kl
        self.normalize = self.normalize and cfg.cost_advantage == "normalize"
        self.model = algo.model
        self.clip_ratio = cfg.clip_ratio
        self.normalize_reward = cfg.normalize_advantages
        self.reward_weight = cfg.cost_step_reward_weight
        self.projection, self.keep_reward = cfg.cost_step_projection, cfg.cost_step_keep_reward
        self.adv_reward = torch.as_tensor(batch.advantages_reward, dtype=torch.float32)

    def reward_advantage(self, idx: torch.Tensor) -> torch.Tensor:
        """``A_r`` of minibatch ``idx`` (normalised if ``normalize_advantages``)."""
        return (normalize(self.adv_reward[idx]) if self.normalize_reward
                else self.adv_reward[idx])

    def advantage(self, adv: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        a = super().advantage(adv, idx)
        if self.reward_weight:  # the documented option; the paper's Eq. 13 has none
            a = a + self.reward_weight * self.reward_advantage(idx)
        return a

    def backward(self, loss: torch.Tensor, ratio_d: torch.Tensor, ratio_c: torch.Tensor,
                 idx: torch.Tensor) -> None:
        if not (self.projection or self.keep_reward):
            loss.backward()
            return
        a_r = self.reward_advantage(idx)
        reward_loss = (clipped_surrogate_loss(ratio_d, a_r, self.clip_ratio)
                       + clipped_surrogate_loss(ratio_c, a_r, self.clip_ratio))
        if self.keep_reward:
            self._backward_keeping_reward(loss, reward_loss)
        else:
            self._backward_with_projection(loss, reward_loss)

    def _backward_with_projection(self, loss: torch.Tensor, reward_loss: torch.Tensor) -> None:
        """Gradients of ``loss`` (the cost step, Eq. 13, with the critics' regression) plus
        the reward surrogate's gradient minus its part that conflicts with the cost step's
        (the ``cost_step_projection`` option; :func:`chpo_core.losses.project_conflict`).

        Only the actors see the reward surrogate, so its gradient is zero on the critics'
        ensemble slices and the projection acts on the actors alone.
        """
        params, g_p, g_s = two_gradients(self.model, loss, reward_loss)
        # The critics' part of g_p must not enter the projection: mask it out.
        actor_p = [actor_part(self.model, p, g) for p, g in zip(params, g_p, strict=True)]
        g_s = project_conflict(actor_p, g_s)
        for p, a, b in zip(params, g_p, g_s, strict=True):
            p.grad = a + b

    def _backward_keeping_reward(self, loss: torch.Tensor, reward_loss: torch.Tensor) -> None:
        """Gradients of ``loss`` (the cost step, Eq. 13, with the critics' regression) whose
        actor part loses its component that conflicts with the reward surrogate's gradient
        (the ``cost_step_keep_reward`` option): to first order the step does not lower the
        reward surrogate, so slowing down everywhere, which lowers cost and reward alike, is
        taken out of it. The critics' part is unchanged."""
        params, g_c, g_r = two_gradients(self.model, loss, reward_loss)
        actor_c = [actor_part(self.model, p, g) for p, g in zip(params, g_c, strict=True)]
        actor_r = [actor_part(self.model, p, g) for p, g in zip(params, g_r, strict=True)]
        kept = project_conflict(actor_r, actor_c)
        for p, full, actor, new in zip(params, g_c, actor_c, kept, strict=True):
            p.grad = full - actor + new


def two_gradients(model: HybridActorCritic, first: torch.Tensor, second: torch.Tensor
                  ) -> tuple[list[torch.Tensor], list[torch.Tensor], list[torch.Tensor]]:
    """The trainable parameters of ``model`` and the gradients of two losses over them
    (zeros where a loss does not depend on a parameter)."""
    params: list[torch.Tensor] = [p for p in model.parameters() if p.requires_grad]
    grads_a = torch.autograd.grad(first, params, retain_graph=True, allow_unused=True)
    grads_b = torch.autograd.grad(second, params, allow_unused=True)
    zeros = [torch.zeros_like(p) for p in params]
    return (params,
            [g if g is not None else z for g, z in zip(grads_a, zeros, strict=True)],
            [g if g is not None else z for g, z in zip(grads_b, zeros, strict=True)])


def actor_part(model: HybridActorCritic, param: torch.Tensor, grad: torch.Tensor
               ) -> torch.Tensor:
    """``grad`` with the critics' ensemble members zeroed (the log-std is an actor's)."""
    if param is model.log_std:
        return grad
    if any(param is w for w in [*model.net.weights, *model.net.biases]):
        masked = grad.clone()
        masked[REWARD_CRITIC:] = 0.0
        return masked
    return torch.zeros_like(grad)


__all__ = ["CHPO", "CostStep", "actor_part", "two_gradients"]

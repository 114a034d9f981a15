"""The on-policy family's base: the epoch loop CHPO, HPO and HPPO-Lag share.

One epoch, top to bottom (:meth:`OnPolicyAlgorithm.train_epoch`):

1. :meth:`~OnPolicyAlgorithm.collect_rollout`: the current policy acts for ``rollout_steps``
   steps in ``num_envs`` envs, storing ``(s, k, p, log pi_d, log pi_c, r, c_i, terminated,
   truncated)`` and the critics' values.
2. Advantages and returns for the reward and every cost with the same estimator
   (:func:`chpo_core.buffers.compute_advantages`; ``gae_lambda = 1`` is the paper's T-step
   return).
3. :meth:`~OnPolicyAlgorithm.learn`: the method's constraint handling picks the epoch's
   objective from the episodic-cost estimate (:mod:`chpo_core.constraint`; the
   :meth:`~OnPolicyAlgorithm.choose_branch` hook), then
4. :meth:`~OnPolicyAlgorithm.update`: ``update_epochs`` passes of shuffled minibatches. The
   policy loss is the HPPO-style sum of a clipped surrogate for the discrete actor (ratio of
   ``pi_d(k|s)``) and one for the continuous actor (ratio of ``pi_c`` over the parameters
   ``param_mask[k]`` uses), with the advantage the method chooses (the
   :meth:`~OnPolicyAlgorithm.policy_advantage` hook). Both critics regress on their
   returns-to-go in every epoch, whatever the objective (Eqs. 6, 7).
5. The ``progress.csv`` row (the :meth:`~OnPolicyAlgorithm.branch_name`,
   :meth:`~OnPolicyAlgorithm.ca_ratio` and :meth:`~OnPolicyAlgorithm.extra_columns` hooks).

A method is this base plus its hooks: :class:`~chpo_core.algos.chpo.CHPO` (the switch of
Eqs. 12 and 13 and its cost step, :meth:`~OnPolicyAlgorithm.policy_step`),
:class:`~chpo_core.algos.hpo.HPO` (every update a reward update) and
:class:`~chpo_core.algos.hppo_lag.HPPOLag` (the multiplier-penalised advantage).

Choices where the paper is silent (DI-engine's HPPO on these tasks is the starting point):
rollout 16 envs x 200 steps = 3200, 10 passes, per-minibatch advantage normalisation,
per-network gradient clipping at 0.5, value weight 0.5, entropy bonus 0.001 (the discrete
entropy plus the Gaussian entropy of the parameters the taken action uses), Adam with
``eps = 1e-5``, the Gaussian mean through ``tanh`` with a learned state-independent
log-std starting at ``log 0.3`` (DI-engine's fixed sigma), unsquashed samples clipped by the
task, observation normalisation frozen within an epoch, advantages computed once per epoch
(not recomputed every pass).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from chpo_core.actor import NumpyActor, sample_rng
from chpo_core.algos.base import start_run
from chpo_core.algos.episodes import EpisodeTally, RecentEpisodes, episode_columns, switch_columns
from chpo_core.buffers import RolloutBatch, RolloutBuffer
from chpo_core.checkpoint import env_state_dict, load_env_state, load_policy
from chpo_core.config import TrainConfig
from chpo_core.constraint import Branch, EpisodicCostEstimator, cost_columns
from chpo_core.losses import approx_kl, clip_fraction, clipped_surrogate_loss, normalize, value_loss
from chpo_core.networks import CONTINUOUS_ACTOR
from chpo_core.policy import HybridActorCritic, PolicyOutput
from chpo_core.tasks import HybridTask
from chpo_core.tasks.spec_task import RECORD_KEY, check_record, task_record

REWARD_UPDATE = Branch(False, -1)
"""The objective of an epoch that maximises the reward surrogate (Eq. 12)."""


class PolicyStep:
    """How one epoch's minibatch steps use the policy advantage: the plain PPO step.

    ``passes`` passes over the batch, per-minibatch normalisation of the advantage (if
    ``normalize_advantages``), one backward pass of the whole loss, no early stop
    (``target_kl`` ``None``). CHPO's cost step (:class:`chpo_core.algos.chpo.CostStep`)
    changes these parts.
    """

    def __init__(self, config: TrainConfig):
        self.passes = config.update_epochs
        self.target_kl: float | None = None
        """Stop the update once a minibatch's KL exceeds ``1.5 target_kl`` (``None``: never)."""
        self.normalize = config.normalize_advantages

    def advantage(self, adv: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        """The advantage of minibatch ``idx`` the two surrogates use."""
        return normalize(adv[idx]) if self.normalize else adv[idx]

    def backward(self, loss: torch.Tensor, ratio_d: torch.Tensor, ratio_c: torch.Tensor,
                 idx: torch.Tensor) -> None:
        """The gradients of minibatch ``idx``'s ``loss`` (the log-ratios are the actors')."""
        loss.backward()


class OnPolicyAlgorithm:
    """The on-policy epoch loop on one task; a method adds its hooks (module docstring)."""

    def __init__(self, config: TrainConfig, task: HybridTask[Any] | None = None):
        self.config = cfg = config.resolved()
        # ``task``: a robot's SpecTask (chpo_core.tasks.spec_task); then there are no envs and
        # the rollouts come from the ROS learner through record_step / finish_rollout.
        self.task, self.cost_limits, self.env, self.obs = start_run(cfg, task)
        spec = self.task.spec
        assert cfg.num_envs is not None and cfg.rollout_steps is not None  # resolved
        self.num_envs, self.rollout_steps = cfg.num_envs, cfg.rollout_steps
        self.model = HybridActorCritic(spec.obs_dim, spec.num_discrete, spec.num_params,
                                       spec.num_costs, spec.param_mask,
                                       log_std_init=cfg.log_std_init,
                                       normalize_obs=cfg.normalize_obs)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=cfg.learning_rate, eps=1e-5)
        self.sample_generator = torch.Generator().manual_seed(cfg.seed)
        # rollout_actor "numpy": the same policy acted in numpy, with its own generator
        self.numpy_actor = NumpyActor(self.model) if cfg.rollout_actor == "numpy" else None
        self.numpy_sample_rng = sample_rng(cfg.seed)
        self.shuffle_rng = np.random.default_rng(cfg.seed)
        self.buffer = RolloutBuffer(self.rollout_steps, self.num_envs, spec.obs_dim,
                                    spec.num_params, spec.num_costs)
        self.cost_estimator = EpisodicCostEstimator(spec.num_costs, cfg.cost_min_episodes,
                                                    cfg.cost_window)
        self.global_step = 0
        self.epoch = 0
        # The record of the epochs' objectives (every on-policy checkpoint holds it): how
        # many were cost updates, and whether the last one was (CHPO's switch_hysteresis).
        self.cost_updates = 0
        self.last_cost_update = False
        self.recent = RecentEpisodes(with_costs=True)

    # -- the method's hooks ----------------------------------------------------------------------
    def choose_branch(self, mean_cost: np.ndarray) -> Branch:
        """The epoch's objective from the episodic-cost estimate (once per epoch, before the
        update)."""
        raise NotImplementedError

    def policy_advantage(self, batch: RolloutBatch, branch: Branch) -> torch.Tensor:
        """The advantage both clipped surrogates maximise (before minibatch normalisation);
        here the reward advantage (Eq. 12)."""
        return torch.as_tensor(batch.advantages_reward, dtype=torch.float32)

    def policy_step(self, batch: RolloutBatch, branch: Branch) -> PolicyStep:
        """How the update's minibatch steps use that advantage (the plain PPO step here)."""
        return PolicyStep(self.config)

    def branch_name(self, branch: Branch) -> str:
        """The ``switch/branch`` column."""
        return "cost" if branch.cost_update else "reward"

    def ca_ratio(self) -> float:
        """The C/A ratio so far (Remark 4.5): cost updates / all updates."""
        return self.cost_updates / self.epoch

    def extra_columns(self) -> dict[str, Any]:
        """The method's own ``progress.csv`` columns (none here)."""
        return {}

    # -- 1. rollout ------------------------------------------------------------------------------
    def start_rollout(self) -> None:
        """Begin an epoch's rollout (the cost estimate counts this epoch's episodes anew)."""
        self.cost_estimator.start_epoch()

    def collect_rollout(self) -> tuple[RolloutBatch, dict[str, Any]]:
        """Run the current policy for one epoch; returns the batch and episode statistics."""
        if self.env is None or self.obs is None:
            raise ValueError(f"task {self.task.spec.name!r} has no envs (built from a TaskSpec): "
                             "its rollouts come from the ROS learner (record_step)")
        episodes = EpisodeTally()
        if self.numpy_actor is not None:
            self.numpy_actor.refresh()  # the weights and normaliser of this epoch's policy
        for t in range(self.rollout_steps):
            out = self.rollout_act(self.obs)
            step = self.env.step(out.k, out.p)
            ended = np.flatnonzero(step.info["done"])
            if ended.size:
                episodes.add(step.info["episode_return"][ended],
                             step.info["episode_cost"][ended],
                             step.info["episode_length"][ended], step.info["success"][ended])
            self.record_step(t, self.obs, out, step.reward, step.cost, step.terminated,
                             step.truncated, step.info["final_obs"])
            self.obs = step.obs
        return self.finish_rollout(self.obs, episodes)

    def rollout_act(self, obs: np.ndarray) -> PolicyOutput:
        """The behaviour policy's sampled actions and the critics' values of ``obs``."""
        if self.numpy_actor is None:
            return self.model.act(obs, generator=self.sample_generator)
        a = self.numpy_actor.act(obs, rng=self.numpy_sample_rng)
        return PolicyOutput(a.k, a.p, a.log_prob_discrete, a.log_prob_continuous,
                            *self.model.values(obs))

    def record_step(self, t: int, obs: np.ndarray, action: PolicyOutput, reward: np.ndarray,
                    cost: np.ndarray, terminated: np.ndarray, truncated: np.ndarray,
                    final_obs: np.ndarray) -> None:
        """Store row ``t`` of the rollout: the transition of every env at step ``t``.

        ``action`` holds the behaviour policy's ``k, p`` and log-probabilities and, as
        :meth:`HybridActorCritic.act` returns them, the critics' values of ``obs``;
        ``final_obs`` is the observation the step led to (before any auto-reset), used to
        bootstrap truncated steps. The ROS learner fills the rollout through this method
        from recorded transitions, so it trains on exactly what headless training would.
        """
        buf = self.buffer
        buf.obs[t] = obs
        buf.k[t], buf.p[t] = action.k, action.p
        buf.log_prob_discrete[t] = action.log_prob_discrete
        buf.log_prob_continuous[t] = action.log_prob_continuous
        buf.values_reward[t], buf.values_costs[t] = action.value_reward, action.value_costs
        # The cost critics and advantages see cost_value_scale * c (1 by default); the
        # constraint handling reads the true episodic costs, which the env reports apart.
        buf.rewards[t] = reward
        buf.costs[t] = cost if self.config.cost_value_scale == 1.0 else (
            cost * self.config.cost_value_scale)
        buf.terminated[t] = terminated
        buf.episode_end[t] = terminated | truncated
        # Truncated steps bootstrap from the value of their final observation.
        cut = np.flatnonzero(truncated & ~terminated)
        if cut.size:
            v_r, v_c = self.model.values(final_obs[cut])
            buf.next_values_reward[t, cut] = v_r
            buf.next_values_costs[t, cut] = v_c

    def finish_rollout(self, last_obs: np.ndarray, episodes: EpisodeTally
                       ) -> tuple[RolloutBatch, dict[str, Any]]:
        """Bootstrap the last row from ``last_obs``, record the completed episodes, and
        compute advantages and returns (step 2)."""
        cfg, buf = self.config, self.buffer
        # V(s_{t+1}) is the next row's value; the last row bootstraps from the current obs.
        last_r, last_c = self.model.values(last_obs)
        next_r = np.concatenate([buf.values_reward[1:], last_r[None]])
        next_c = np.concatenate([buf.values_costs[1:], last_c[None]])
        keep = ~(buf.episode_end & ~buf.terminated)  # truncated entries were set above
        buf.next_values_reward[keep] = next_r[keep]
        buf.next_values_costs[keep] = next_c[keep]
        self.global_step += cfg.steps_per_epoch
        if episodes.costs:
            self.cost_estimator.add(np.asarray(episodes.costs))
        self.recent.add(episodes)
        return (buf.finish(cfg.gamma, cfg.gae_lambda, cfg.cost_gae_lambda, cfg.cost_gamma),
                episodes.stats(len(self.cost_limits)))

    # -- 4. update -------------------------------------------------------------------------------
    def update(self, batch: RolloutBatch, branch: Branch) -> dict[str, float]:
        """Passes of minibatch steps on ``batch`` for the chosen ``branch``; returns the mean
        of the minibatches' losses and diagnostics."""
        cfg = self.config
        obs = torch.as_tensor(batch.obs)
        k = torch.as_tensor(batch.k)
        p = torch.as_tensor(batch.p)
        old_log_d = torch.as_tensor(batch.log_prob_discrete, dtype=torch.float32)
        old_log_c = torch.as_tensor(batch.log_prob_continuous, dtype=torch.float32)
        adv = self.policy_advantage(batch, branch)
        step = self.policy_step(batch, branch)
        ret_r = torch.as_tensor(batch.returns_reward, dtype=torch.float32)
        ret_c = torch.as_tensor(batch.returns_costs, dtype=torch.float32)
        size = len(batch.obs)
        mb = cfg.minibatch_size
        assert mb is not None
        sums: dict[str, float] = {}
        count = 0
        actor_extra = {CONTINUOUS_ACTOR: [self.model.log_std]}
        stopped = False
        for _ in range(step.passes):
            if stopped:
                break
            order = torch.as_tensor(self.shuffle_rng.permutation(size))
            for start in range(0, size, mb):
                idx = order[start:start + mb]
                dist, v_r, v_c = self.model(obs[idx])
                log_d, log_c = dist.log_prob(k[idx], p[idx])
                a = step.advantage(adv, idx)
                ratio_d, ratio_c = log_d - old_log_d[idx], log_c - old_log_c[idx]
                loss_discrete = clipped_surrogate_loss(ratio_d, a, cfg.clip_ratio)
                loss_continuous = clipped_surrogate_loss(ratio_c, a, cfg.clip_ratio)
                loss_reward_critic = value_loss(v_r, ret_r[idx])
                loss_cost_critics = value_loss(v_c, ret_c[idx]) * v_c.shape[1]
                h_d, h_c = dist.entropy_given(k[idx])
                entropy = (h_d + h_c).mean()
                loss = (loss_discrete + loss_continuous
                        + cfg.value_coef * (loss_reward_critic + loss_cost_critics)
                        - cfg.entropy_coef * entropy)
                self.optimizer.zero_grad(set_to_none=True)
                step.backward(loss, ratio_d, ratio_c, idx)
                self.model.net.clip_member_grads(cfg.max_grad_norm, actor_extra)
                self.optimizer.step()
                values = {
                    "losses/policy_discrete": loss_discrete.item(),
                    "losses/policy_continuous": loss_continuous.item(),
                    "losses/value_reward": loss_reward_critic.item(),
                    "losses/value_cost": loss_cost_critics.item(),
                    "losses/entropy": entropy.item(),
                    "losses/approx_kl_discrete": approx_kl(ratio_d).item(),
                    "losses/approx_kl_continuous": approx_kl(ratio_c).item(),
                    "losses/clipfrac": 0.5 * (clip_fraction(ratio_d, cfg.clip_ratio)
                                              + clip_fraction(ratio_c, cfg.clip_ratio)).item(),
                }
                for key, value in values.items():
                    sums[key] = sums.get(key, 0.0) + value
                count += 1
                if step.target_kl is not None and (values["losses/approx_kl_discrete"]
                                                   + values["losses/approx_kl_continuous"]
                                                   > 1.5 * step.target_kl):
                    stopped = True
                    break
        return {key: value / count for key, value in sums.items()}

    # -- one epoch ---------------------------------------------------------------------------------
    def train_epoch(self) -> dict[str, Any]:
        """Collect, choose the objective, update; return the epoch's ``progress.csv`` row."""
        started = time.perf_counter()
        self.start_rollout()
        batch, stats = self.collect_rollout()
        collected = time.perf_counter()
        return self.learn(batch, stats, collected - started)

    def learn(self, batch: RolloutBatch, stats: dict[str, Any],
              rollout_seconds: float = float("nan")) -> dict[str, Any]:
        """Steps 3-5 on a finished rollout (headless or from ROS transitions): the objective,
        the update, the normaliser; returns the epoch's ``progress.csv`` row."""
        collected = time.perf_counter()
        estimate = self.cost_estimator.estimate()
        branch = self.choose_branch(estimate.mean_cost)
        losses = self.update(batch, branch)
        self.model.normalizer.update(batch.obs)
        updated = time.perf_counter()
        self.epoch += 1
        self.cost_updates += int(branch.cost_update)
        self.last_cost_update = branch.cost_update
        row: dict[str, Any] = {
            **episode_columns(self.epoch, self.global_step, stats),
            **switch_columns(self.branch_name(branch), branch.cost_index, estimate,
                             self.ca_ratio()),
        }
        row.update(cost_columns(self.task.spec.cost_names, stats["episodic_cost"], estimate,
                                self.cost_limits))
        row.update(self.extra_columns())
        row.update(losses)
        row["losses/log_std_mean"] = float(self.model.log_std.detach().mean())
        row["time/rollout_s"] = rollout_seconds
        row["time/update_s"] = updated - collected
        return row

    # -- acting ------------------------------------------------------------------------------------
    @property
    def actor(self) -> HybridActorCritic:
        """What evaluation runs: the actor-critic (its ``act`` ignores the critics)."""
        return self.model

    @classmethod
    def actor_from_state(cls, state: dict[str, Any]) -> HybridActorCritic:
        return load_policy(state)

    def act(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, np.ndarray]:
        out = self.model.act(obs, deterministic=deterministic, generator=self.sample_generator)
        return out.k, out.p

    # -- checkpoints -------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume bit-identically (tensors and plain Python values only,
        so it loads with ``torch.load(weights_only=True)``)."""
        return {
            "config": self.config.to_dict(),
            "architecture": self.model.architecture(),
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "counters": {"global_step": self.global_step, "epoch": self.epoch,
                         "cost_updates": self.cost_updates,
                         "last_cost_update": self.last_cost_update},
            "env": ({} if self.env is None or self.obs is None
                    else env_state_dict(self.env, self.obs)),
            RECORD_KEY: task_record(self.task),
            "rng": {"sample": self.sample_generator.get_state(),
                    "numpy_sample": self.numpy_sample_rng.bit_generator.state,
                    "shuffle": self.shuffle_rng.bit_generator.state,
                    "torch": torch.get_rng_state()},
            "cost_estimator": self.cost_estimator.state_dict(),
            "recent": self.recent.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        check_record(state, self.task)  # before anything changes; older checkpoints pass
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        counters = state["counters"]
        self.global_step = counters["global_step"]
        self.epoch = counters["epoch"]
        self.cost_updates = counters["cost_updates"]
        self.last_cost_update = bool(counters.get("last_cost_update", False))
        if self.env is not None:
            assert self.obs is not None
            self.obs = load_env_state(self.env, state["env"])
        self.sample_generator.set_state(state["rng"]["sample"])
        self.shuffle_rng.bit_generator.state = state["rng"]["shuffle"]
        if "numpy_sample" in state["rng"]:  # absent from checkpoints before rollout_actor
            self.numpy_sample_rng.bit_generator.state = state["rng"]["numpy_sample"]
        torch.set_rng_state(state["rng"]["torch"])
        self.cost_estimator.load_state_dict(state["cost_estimator"])
        self.recent.load_state_dict(state["recent"])


__all__ = ["REWARD_UPDATE", "OnPolicyAlgorithm", "PolicyStep"]

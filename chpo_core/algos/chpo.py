"""CHPO: Constrained Hybrid-action Policy Optimization (the paper's Algorithm 1).

One epoch, top to bottom (:meth:`CHPO.train_epoch`):

1. :meth:`collect_rollout`: the current policy acts for ``rollout_steps`` steps in
   ``num_envs`` envs, storing ``(s, k, p, log pi_d, log pi_c, r, c_i, terminated,
   truncated)`` and the critics' values.
2. Advantages and returns for the reward and every cost with the same estimator
   (:func:`chpo_core.buffers.compute_advantages`; ``gae_lambda = 1`` is the paper's T-step
   return).
3. Constraint check (:mod:`chpo_core.constraint`): the mean undiscounted episodic cost of
   the episodes the current policy completed, against each limit (plus ``switch_margin``).
4. :meth:`update`: ``update_epochs`` passes of shuffled minibatches. The policy loss is the
   HPPO-style sum of a clipped surrogate for the discrete actor (ratio of ``pi_d(k|s)``) and
   one for the continuous actor (ratio of ``pi_c`` over the parameters ``param_mask[k]``
   uses), with the reward advantage (Eq. 12) when every constraint holds, or the negated
   advantage of the most violated cost (Eq. 13) otherwise. Both critics regress on their
   returns-to-go in *both* branches (Eqs. 6, 7).
5. The epoch counts as a reward or a cost update; the C/A ratio is cost updates / updates.

HPO (the paper's ablation) is the same with the constraint module removed: every update
is a reward update.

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
from collections import deque
from typing import Any

import numpy as np
import torch

from chpo_core.actor import NumpyActor, sample_rng
from chpo_core.buffers import RolloutBatch, RolloutBuffer
from chpo_core.checkpoint import env_state_dict, load_env_state
from chpo_core.config import TrainConfig
from chpo_core.constraint import Branch, EpisodicCostEstimator, choose_branch, cost_columns
from chpo_core.losses import (
    approx_kl,
    clip_fraction,
    clipped_surrogate_loss,
    normalize,
    project_conflict,
    value_loss,
)
from chpo_core.networks import CONTINUOUS_ACTOR, REWARD_CRITIC
from chpo_core.policy import HybridActorCritic, PolicyOutput
from chpo_core.tasks import HybridVectorEnv, make_task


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


TRAIN_SEED_STRIDE = 1000
"""Training env ``i`` of seed ``s`` is seeded ``1000 s + i``; evaluation uses other seeds."""


class CHPO:
    """CHPO (or HPO with ``config.algo == "hpo"``) on one task; see the module docstring."""

    def __init__(self, config: TrainConfig):
        self.config = cfg = config.resolved()
        torch.set_num_threads(cfg.torch_threads)
        torch.manual_seed(cfg.seed)
        self.task = make_task(cfg.task, **cfg.task_kwargs())
        spec = self.task.spec
        if len(cfg.cost_limits) != spec.num_costs:
            raise ValueError(f"cost_limits must have one entry per cost signal {spec.cost_names}, "
                             f"got {list(cfg.cost_limits)}")
        self.cost_limits = np.asarray(cfg.cost_limits)
        assert cfg.num_envs is not None and cfg.rollout_steps is not None  # resolved
        self.num_envs, self.rollout_steps = cfg.num_envs, cfg.rollout_steps
        self.env = HybridVectorEnv(self.task, num_envs=self.num_envs)
        self.obs, _ = self.env.reset(
            seed=[TRAIN_SEED_STRIDE * cfg.seed + i for i in range(self.num_envs)])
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
        self.cost_updates = 0
        self.last_cost_update = False  # for switch_hysteresis
        self.recent_returns: deque[float] = deque(maxlen=100)
        self.recent_costs: deque[list[float]] = deque(maxlen=100)

    # -- 1. rollout ------------------------------------------------------------------------------
    def start_rollout(self) -> None:
        """Begin an epoch's rollout (the cost estimate counts this epoch's episodes anew)."""
        self.cost_estimator.start_epoch()

    def collect_rollout(self) -> tuple[RolloutBatch, dict[str, Any]]:
        """Run the current policy for one epoch; returns the batch and episode statistics."""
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
        # switch reads the true episodic costs, which the env reports apart.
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
        self.recent_returns.extend(episodes.returns)
        self.recent_costs.extend(episodes.costs)
        return (buf.finish(cfg.gamma, cfg.gae_lambda, cfg.cost_gae_lambda),
                episodes.stats(len(self.cost_limits)))

    # -- 3. the switch ---------------------------------------------------------------------------
    def choose_branch(self, mean_cost: np.ndarray) -> Branch:
        cfg = self.config
        if cfg.algo == "hpo":
            return Branch(False, -1)
        margin = self.switch_margin()
        if self.last_cost_update:  # hysteresis: leave the cost branch only clearly inside
            margin -= cfg.switch_hysteresis
        return choose_branch(mean_cost, self.cost_limits, margin)

    def switch_margin(self) -> float:
        """eta of this epoch: ``switch_margin``, or its annealed schedule."""
        cfg = self.config
        if cfg.switch_margin_initial is None:
            return cfg.switch_margin
        assert cfg.total_steps is not None
        done = min(1.0, self.global_step / (cfg.switch_margin_anneal * cfg.total_steps))
        return cfg.switch_margin_initial + done * (cfg.switch_margin - cfg.switch_margin_initial)

    def branch_name(self, branch: Branch) -> str:
        """The ``switch/branch`` column."""
        return "cost" if branch.cost_update else "reward"

    # -- 4. update ---------------------------------------------------------------------------------
    def policy_advantage(self, batch: RolloutBatch, branch: Branch) -> torch.Tensor:
        """The advantage both clipped surrogates maximise (before minibatch normalisation)."""
        if branch.cost_update:  # Eq. 13: minimise the cost surrogate = maximise with -A_c
            adv = torch.as_tensor(-batch.advantages_costs[:, branch.cost_index],
                                  dtype=torch.float32)
            if self.config.cost_advantage == "center":
                adv = adv - adv.mean()
            return adv
        return torch.as_tensor(batch.advantages_reward, dtype=torch.float32)  # Eq. 12

    def update(self, batch: RolloutBatch, branch: Branch) -> dict[str, float]:
        """``update_epochs`` passes of minibatch steps on ``batch`` for the chosen ``branch``."""
        cfg = self.config
        obs = torch.as_tensor(batch.obs)
        k = torch.as_tensor(batch.k)
        p = torch.as_tensor(batch.p)
        old_log_d = torch.as_tensor(batch.log_prob_discrete, dtype=torch.float32)
        old_log_c = torch.as_tensor(batch.log_prob_continuous, dtype=torch.float32)
        adv_reward = torch.as_tensor(batch.advantages_reward, dtype=torch.float32)
        adv = self.policy_advantage(batch, branch)
        reward_weight = cfg.cost_step_reward_weight if branch.cost_update else 0.0
        ret_r = torch.as_tensor(batch.returns_reward, dtype=torch.float32)
        ret_c = torch.as_tensor(batch.returns_costs, dtype=torch.float32)
        size = len(batch.obs)
        mb = cfg.minibatch_size
        assert mb is not None
        sums: dict[str, float] = {}
        count = 0
        actor_extra = {CONTINUOUS_ACTOR: [self.model.log_std]}
        # A cost update may take fewer passes and stop early on KL (both off by default).
        passes = cfg.update_epochs
        target_kl = None
        scale_minibatch = cfg.normalize_advantages
        if branch.cost_update:
            passes = cfg.cost_update_epochs or passes
            target_kl = cfg.cost_target_kl
            scale_minibatch = scale_minibatch and cfg.cost_advantage == "normalize"
        stopped = False
        for _ in range(passes):
            if stopped:
                break
            order = torch.as_tensor(self.shuffle_rng.permutation(size))
            for start in range(0, size, mb):
                idx = order[start:start + mb]
                dist, v_r, v_c = self.model(obs[idx])
                log_d, log_c = dist.log_prob(k[idx], p[idx])
                a = normalize(adv[idx]) if scale_minibatch else adv[idx]
                if reward_weight:  # the documented option; the paper's Eq. 13 has none
                    a = a + reward_weight * (normalize(adv_reward[idx])
                                             if cfg.normalize_advantages else adv_reward[idx])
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
                if (cfg.cost_step_projection or cfg.cost_step_keep_reward) and branch.cost_update:
                    a_r = (normalize(adv_reward[idx]) if cfg.normalize_advantages
                           else adv_reward[idx])
                    reward_loss = (clipped_surrogate_loss(ratio_d, a_r, cfg.clip_ratio)
                                   + clipped_surrogate_loss(ratio_c, a_r, cfg.clip_ratio))
                    if cfg.cost_step_keep_reward:
                        self._backward_keeping_reward(loss, reward_loss)
                    else:
                        self._backward_with_projection(loss, reward_loss)
                else:
                    loss.backward()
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
                if target_kl is not None and (values["losses/approx_kl_discrete"]
                                              + values["losses/approx_kl_continuous"]
                                              > 1.5 * target_kl):
                    stopped = True
                    break
        return {key: value / count for key, value in sums.items()}

    def _backward_with_projection(self, loss: torch.Tensor, reward_loss: torch.Tensor) -> None:
        """Gradients of ``loss`` (the cost step, Eq. 13, with the critics' regression) plus
        the reward surrogate's gradient minus its part that conflicts with the cost step's
        (the ``cost_step_projection`` option; :func:`chpo_core.losses.project_conflict`).

        Only the actors see the reward surrogate, so its gradient is zero on the critics'
        ensemble slices and the projection acts on the actors alone.
        """
        params, g_p, g_s = self._two_gradients(loss, reward_loss)
        # The critics' part of g_p must not enter the projection: mask it out.
        actor_p = [self._actor_part(p, g) for p, g in zip(params, g_p, strict=True)]
        g_s = project_conflict(actor_p, g_s)
        for p, a, b in zip(params, g_p, g_s, strict=True):
            p.grad = a + b

    def _backward_keeping_reward(self, loss: torch.Tensor, reward_loss: torch.Tensor) -> None:
        """Gradients of ``loss`` (the cost step, Eq. 13, with the critics' regression) whose
        actor part loses its component that conflicts with the reward surrogate's gradient
        (the ``cost_step_keep_reward`` option): to first order the step does not lower the
        reward surrogate, so slowing down everywhere, which lowers cost and reward alike, is
        taken out of it. The critics' part is unchanged."""
        params, g_c, g_r = self._two_gradients(loss, reward_loss)
        actor_c = [self._actor_part(p, g) for p, g in zip(params, g_c, strict=True)]
        actor_r = [self._actor_part(p, g) for p, g in zip(params, g_r, strict=True)]
        kept = project_conflict(actor_r, actor_c)
        for p, full, actor, new in zip(params, g_c, actor_c, kept, strict=True):
            p.grad = full - actor + new

    def _two_gradients(self, first: torch.Tensor, second: torch.Tensor
                       ) -> tuple[list[torch.Tensor], list[torch.Tensor], list[torch.Tensor]]:
        """The trainable parameters and the gradients of two losses over them (zeros where a
        loss does not depend on a parameter)."""
        params: list[torch.Tensor] = [p for p in self.model.parameters() if p.requires_grad]
        grads_a = torch.autograd.grad(first, params, retain_graph=True, allow_unused=True)
        grads_b = torch.autograd.grad(second, params, allow_unused=True)
        zeros = [torch.zeros_like(p) for p in params]
        return (params,
                [g if g is not None else z for g, z in zip(grads_a, zeros, strict=True)],
                [g if g is not None else z for g, z in zip(grads_b, zeros, strict=True)])

    def _actor_part(self, param: torch.Tensor, grad: torch.Tensor) -> torch.Tensor:
        """``grad`` with the critics' ensemble members zeroed (the log-std is an actor's)."""
        if param is self.model.log_std:
            return grad
        if any(param is w for w in [*self.model.net.weights, *self.model.net.biases]):
            masked = grad.clone()
            masked[REWARD_CRITIC:] = 0.0
            return masked
        return torch.zeros_like(grad)

    # -- one epoch ---------------------------------------------------------------------------------
    def train_epoch(self) -> dict[str, Any]:
        """Collect, check the constraint, update; return the epoch's ``progress.csv`` row."""
        started = time.perf_counter()
        self.start_rollout()
        batch, stats = self.collect_rollout()
        collected = time.perf_counter()
        return self.learn(batch, stats, collected - started)

    def learn(self, batch: RolloutBatch, stats: dict[str, Any],
              rollout_seconds: float = float("nan")) -> dict[str, Any]:
        """Steps 3-5 on a finished rollout (headless or from ROS transitions): the switch,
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
            "epoch": self.epoch,
            "global_step": self.global_step,
            "charts/episodes": stats["episodes"],
            "charts/episodic_return": stats["episodic_return"],
            "charts/episodic_length": stats["episodic_length"],
            "charts/success_rate": stats["success_rate"],
            "switch/branch": self.branch_name(branch),
            "switch/cost_index": branch.cost_index,
            "switch/estimate_episodes": estimate.episodes,
            "switch/estimate_source": estimate.source,
            "switch/ca_ratio": self.ca_ratio(),
        }
        row.update(cost_columns(self.task.spec.cost_names, stats["episodic_cost"], estimate,
                                self.cost_limits))
        row.update(self.extra_columns())
        row.update(losses)
        row["losses/log_std_mean"] = float(self.model.log_std.detach().mean())
        row["time/rollout_s"] = rollout_seconds
        row["time/update_s"] = updated - collected
        return row

    def ca_ratio(self) -> float:
        """The C/A ratio so far (Remark 4.5): cost updates / all updates."""
        return self.cost_updates / self.epoch

    def extra_columns(self) -> dict[str, Any]:
        """Algorithm-specific ``progress.csv`` columns (none for CHPO)."""
        return {}

    # -- acting ------------------------------------------------------------------------------------
    @property
    def actor(self) -> HybridActorCritic:
        """What evaluation runs: the actor-critic (its ``act`` ignores the critics)."""
        return self.model

    @classmethod
    def actor_from_state(cls, state: dict[str, Any]) -> HybridActorCritic:
        from chpo_core.checkpoint import load_policy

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
            "env": env_state_dict(self.env, self.obs),
            "rng": {"sample": self.sample_generator.get_state(),
                    "numpy_sample": self.numpy_sample_rng.bit_generator.state,
                    "shuffle": self.shuffle_rng.bit_generator.state,
                    "torch": torch.get_rng_state()},
            "cost_estimator": self.cost_estimator.state_dict(),
            "recent": {"returns": list(self.recent_returns),
                       "costs": [list(c) for c in self.recent_costs]},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        counters = state["counters"]
        self.global_step = counters["global_step"]
        self.epoch = counters["epoch"]
        self.cost_updates = counters["cost_updates"]
        self.last_cost_update = bool(counters.get("last_cost_update", False))
        self.obs = load_env_state(self.env, state["env"])
        self.sample_generator.set_state(state["rng"]["sample"])
        self.shuffle_rng.bit_generator.state = state["rng"]["shuffle"]
        if "numpy_sample" in state["rng"]:  # absent from checkpoints before rollout_actor
            self.numpy_sample_rng.bit_generator.state = state["rng"]["numpy_sample"]
        torch.set_rng_state(state["rng"]["torch"])
        self.cost_estimator.load_state_dict(state["cost_estimator"])
        self.recent_returns.clear()
        self.recent_returns.extend(state["recent"]["returns"])
        self.recent_costs.clear()
        self.recent_costs.extend(state["recent"]["costs"])

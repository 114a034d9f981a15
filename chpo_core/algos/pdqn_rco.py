"""PDQN-Rco: P-DQN (Xiong et al. 2018) on the reward-constrained signal of RCPO (Tessler et al.).

A parameter network ``x(s) in [-1, 1]^P`` proposes the parameters and a Q network
``Q(s, k, x)`` scores each of the ``K`` discrete actions given them; the policy is
``k = argmax_k Q(s, k, x(s))`` with the parameters ``x(s)``.

The hybrid choices:

* **Multi-pass Q** (MP-DQN, Bester et al. 2019; ``pdqn_multipass``, the default):
  ``Q(s, ., x)`` is one network on ``[s, x]`` with ``K`` outputs, evaluated once per ``k``
  with ``x * param_mask[k]`` (the parameters ``k`` uses; on these tasks the ``P`` parameters
  are one shared vector that ``param_mask`` marks, not ``K`` disjoint blocks), keeping
  output ``k``. With ``pdqn_multipass=False`` all parameters go to every ``Q(s, k, .)``
  (the original P-DQN): the parameter network then also climbs the Q network's spurious
  dependence of, e.g., Moving's brake on the turn angle (measured: the critic's value ran
  away with the original form and these defaults' predecessors).
* **The parameter network maximises the sum over k** of ``Q(s, k, x(s))`` (Xiong et al.'s
  loss, MP-DQN's default and DI-engine's), with the Q network's weights held fixed in that
  step; ``x`` is bounded by inverting gradients
  (:func:`~chpo_core.losses.invert_gradients`, as MP-DQN's P-DQN does on Platform and Goal),
  not by a squashing function.

One gradient step (:meth:`PDQNRco.update`):

1. Q: the TD target uses RCPO's penalised reward, :func:`rcpo_target`:
   ``y = r - lambda . c + gamma (1 - terminated) Q'(s', k*, x'(s'))`` (target networks
   ``'``; ``x'`` clipped to ``[-1, 1]``) with the double-Q choice ``k* = argmax_k' Q(s', k',
   x(s'))`` of the online networks (``pdqn_double_q``, the default; off: ``max_k' Q'``);
   MSE (``huber_loss``: Huber) on ``Q(s, k, x)`` of the stored ``k`` and executed
   parameters ``x``. With ``n_step`` (default 3) ``r - lambda . c`` is the discounted sum
   over the next ``j <= n`` steps and the bootstrap ``gamma^j Q'(s_{t+j}, ...)``
   (:meth:`~chpo_core.replay.ReplayBuffer.sample`; stopped at an episode's end).
   ``mc_beta > 0`` (off by default): ``y`` is mixed with the episode's penalised
   Monte-Carlo return, ``beta (G_r - lambda . G_c) + (1 - beta) y``
   (:func:`~chpo_core.losses.mix_monte_carlo`; MP-DQN's ``PDQNNStepAgent``, beta 0.2),
   where the episode has terminated. ``pdqn_advantage_alpha > 0`` (off by default):
   advantage learning's ``y - alpha (V'(s) - Q'(s, k, x))`` (Bellemare et al. 2016), with
   ``V'(s) = max_k Q'(s, k, x'(s))``.
2. Parameter network: ascend ``mean_s sum_k Q(s, k, x(s))`` through inverting gradients.
3. Polyak averaging of both target networks with ``tau``.

``lambda >= 0`` (RCPO's multiplier) is updated once per epoch from the mean undiscounted
episodic cost of the greedy envs (``greedy_fraction``, default a quarter of the envs act
with epsilon 0 and no noise: RCPO's constraint is on the policy being learned, here the
greedy ``argmax_k Q``, which is what is evaluated; the epsilon-greedy behaviour's cost can
be far from it, measured 0.8 against 1.45) against the limit (raised while it is over the
limit, lowered, never below 0, while under; :mod:`chpo_core.lagrange`), with its own small
Adam learning rate ``rco_lagrange_lr`` (RCPO's multiplier moves on a slower timescale than
the policy; ``lagrange_method pid`` uses the PID gains instead). Within an epoch lambda is
constant, so the Q targets of one epoch are for one penalised reward.

Exploration (:meth:`PDQNRco.explore`): with probability epsilon a uniformly random ``k``
with uniformly random parameters (MP-DQN), otherwise the greedy ``k`` with ``x(s)`` plus
Gaussian noise (DI-engine's ``noise_sigma``); both annealed linearly over
``epsilon_steps`` env steps. Observations are normalised by running mean and std
(:mod:`chpo_core.algos.offpolicy`); Table 2's hidden sizes for both networks; the parameter
network's output layer starts small (gain 0.01).
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Any

import numpy as np
import torch
from torch import nn

from chpo_core.algos.offpolicy import OffPolicyActor, OffPolicyAlgorithm, actor_arguments
from chpo_core.losses import invert_gradients, mix_monte_carlo, td_loss
from chpo_core.networks import HIDDEN_SIZES, mlp, polyak_update
from chpo_core.replay import ReplayBatch


# -- networks ------------------------------------------------------------------------------------
class PDQNActor(OffPolicyActor):
    """The parameter network ``x(s)`` and the Q network ``Q(s, ., x)`` (both needed to act)."""

    def __init__(self, obs_low: np.ndarray, obs_high: np.ndarray, num_discrete: int,
                 num_params: int, hidden: tuple[int, ...] = HIDDEN_SIZES,
                 explore_epsilon: float = 0.0, explore_sigma: float = 0.0,
                 param_mask: np.ndarray | None = None):
        super().__init__(obs_low, obs_high, num_discrete, num_params, hidden, explore_epsilon,
                         explore_sigma)
        self.param_mask = None if param_mask is None else np.asarray(param_mask, dtype=bool)
        """``(K, P)`` (``pdqn_multipass``): ``Q(s, k, .)`` sees only the parameters ``k`` uses."""
        obs_dim = len(obs_low)
        self.param_net = mlp(obs_dim, hidden, num_params, out_gain=0.01)
        self.q_net = mlp(obs_dim + num_params, hidden, num_discrete)

    def params(self, obs: torch.Tensor) -> torch.Tensor:
        """``x(s)`` ``(B, P)``, unclipped (inverting gradients bound it)."""
        return self.param_net(self.normalizer(obs))

    def q_values(self, obs: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """``Q(s, k, x)`` for every ``k``: ``(B, K)``.

        With a ``param_mask`` (MP-DQN's multi-pass, Bester et al. 2019): pass ``k`` feeds
        ``x * param_mask[k]`` and keeps output ``k``, so ``Q(s, k, .)`` depends only on the
        parameters ``k`` uses (no false gradients from the others)."""
        z = self.normalizer(obs)
        if self.param_mask is None:
            return self.q_net(torch.cat([z, x], dim=-1))
        b, k = len(z), self.num_discrete
        xs = (x[:, None, :] * self._mask(x.dtype)[None]).reshape(b * k, -1)
        out = self.q_net(torch.cat([z.repeat_interleave(k, dim=0), xs], dim=-1))
        return out.reshape(b, k, k).diagonal(dim1=1, dim2=2)

    def q_taken(self, obs: torch.Tensor, x: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        """``Q(s, k, x)`` of one given ``k`` per row: ``(B,)``, equal to
        ``q_values(obs, x).gather(1, k[:, None]).squeeze(1)`` in exact arithmetic.

        Why it exists: with the multi-pass, ``q_values`` runs ``K`` passes per row (16 on
        HardMove) to keep one output of each, where the TD loss needs only the pass of the
        stored ``k``: here that one pass, ``x * param_mask[k]``, so the loss's forward and
        backward see ``B`` rows instead of ``B K``. (Not always bit-identical to the gather:
        matrix products over other row counts may round differently, by float32 ulps.)"""
        z = self.normalizer(obs)
        if self.param_mask is not None:
            x = x * self._mask(x.dtype)[k]
        return self.q_net(torch.cat([z, x], dim=-1)).gather(1, k[:, None]).squeeze(1)

    def _mask(self, dtype: torch.dtype) -> torch.Tensor:
        """``param_mask`` as a ``(K, P)`` tensor of ``dtype`` (the multi-pass's input mask)."""
        return torch.as_tensor(self.param_mask, dtype=dtype)

    @torch.no_grad()
    def greedy(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(argmax_k Q(s, k, x(s)), x(s) clipped)``."""
        x = self.params(obs).clamp(-1.0, 1.0)
        return self.q_values(obs, x).argmax(dim=1), x

    def architecture(self) -> dict[str, Any]:
        return {**super().architecture(),
                "param_mask": None if self.param_mask is None else self.param_mask.tolist()}

    @classmethod
    def from_architecture(cls, arch: dict[str, Any]) -> PDQNActor:
        mask = arch.get("param_mask")
        return cls(**actor_arguments(arch),
                   param_mask=None if mask is None else np.asarray(mask, dtype=bool))


# -- losses (pure) ---------------------------------------------------------------------------------
def rcpo_target(reward: torch.Tensor, cost: torch.Tensor, lam: torch.Tensor,
                next_q_max: torch.Tensor, terminated: torch.Tensor,
                gamma: float | torch.Tensor) -> torch.Tensor:
    """``r - lambda . c + gamma (1 - terminated) max_k' Q'(s', k', x'(s'))``:
    ``reward (B,)``, ``cost (B, m)``, ``lam (m,)``, ``next_q_max (B,)``, ``terminated (B,)``."""
    return reward - cost @ lam + gamma * (1.0 - terminated) * next_q_max


def param_objective(q_all: torch.Tensor) -> torch.Tensor:
    """What the parameter network ascends: ``mean_s sum_k Q(s, k, x(s))`` of ``q_all (B, K)``."""
    return q_all.sum(dim=1).mean()


# -- the algorithm ---------------------------------------------------------------------------------
class PDQNRco(OffPolicyAlgorithm):
    """P-DQN with RCPO's penalised reward; see the module docstring."""

    actor_class = PDQNActor

    def build(self) -> None:
        cfg, spec = self.config, self.task.spec
        self.num_discrete, self.num_params = spec.num_discrete, spec.num_params
        self.action_dim = spec.num_params
        self.model = PDQNActor(spec.obs_low, spec.obs_high, spec.num_discrete, spec.num_params,
                               explore_epsilon=cfg.epsilon_end,
                               explore_sigma=cfg.noise_sigma_end,
                               param_mask=spec.param_mask if cfg.pdqn_multipass else None)
        self.model_target = copy.deepcopy(self.model)
        # foreach: Adam's fused multi-tensor step (faster here, chpo_core.algos.paddpg_lag).
        self.q_optimizer = torch.optim.Adam(self.model.q_net.parameters(),
                                            lr=self.hyper.critic_lr, foreach=True)
        self.param_optimizer = torch.optim.Adam(self.model.param_net.parameters(),
                                                lr=self.hyper.actor_lr, foreach=True)

    def multiplier_config(self) -> Any:
        # RCPO's multiplier has its own (slow) learning rate.
        return dataclasses.replace(self.config, lagrange_lr=self.config.rco_lagrange_lr)

    # -- acting ------------------------------------------------------------------------------------
    def explore(self, obs: np.ndarray, epsilon: float | np.ndarray, sigma: float | np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rng, n = self.explore_rng, len(obs)
        k_t, x_t = self.model.greedy(torch.as_tensor(obs))
        k, x = k_t.numpy().astype(np.int64), x_t.numpy()
        x = np.clip(x + np.reshape(sigma, (-1, 1)) * rng.standard_normal(x.shape), -1.0, 1.0)
        random = rng.random(n) < epsilon
        k = np.where(random, rng.integers(0, self.num_discrete, n), k)
        x = np.where(random[:, None], rng.uniform(-1.0, 1.0, x.shape), x).astype(np.float32)
        return k, x, x

    # -- learning ----------------------------------------------------------------------------------
    def update(self, batch: ReplayBatch) -> dict[str, float]:
        cfg, model = self.config, self.model
        lam = torch.as_tensor(self.multiplier.value, dtype=torch.float32)
        # 1. Q on the penalised reward.
        with torch.no_grad():
            target = self.model_target
            next_x = target.params(batch.next_obs).clamp(-1.0, 1.0)
            next_q = target.q_values(batch.next_obs, next_x)
            if cfg.pdqn_double_q:  # the argmax from the online networks, its value from the target
                next_k = model.greedy(batch.next_obs)[0]
                next_q_max = next_q.gather(1, next_k[:, None]).squeeze(1)
            else:
                next_q_max = next_q.max(dim=1).values
            discount = cfg.gamma ** batch.steps  # gamma^j after j summed steps (n_step)
            y = rcpo_target(batch.reward, batch.cost, lam, next_q_max, batch.terminated,
                            discount)
            # The penalised Monte-Carlo return G_r - lambda . G_c (NaN where unknown).
            y = mix_monte_carlo(y, batch.mc_reward - batch.mc_cost @ lam, self.hyper.mc_beta)
            if cfg.pdqn_advantage_alpha:  # advantage learning: y - alpha (V'(s) - Q'(s, k, x))
                value = target.q_values(batch.obs, target.params(batch.obs).clamp(-1.0, 1.0))
                taken = target.q_taken(batch.obs, batch.action, batch.k)
                y = y - cfg.pdqn_advantage_alpha * (value.max(dim=1).values - taken)
        q = model.q_taken(batch.obs, batch.action, batch.k)  # the stored k's pass only
        loss_q = td_loss(q, y, cfg.huber_loss)
        self.q_optimizer.zero_grad(set_to_none=True)
        loss_q.backward()
        nn.utils.clip_grad_norm_(model.q_net.parameters(), cfg.offpolicy_max_grad_norm)
        self.q_optimizer.step()
        # 2. Parameter network: ascend sum_k Q(s, k, x(s)) through inverting gradients.
        x = model.params(batch.obs)
        x_leaf = x.detach().requires_grad_(True)
        objective = param_objective(model.q_values(batch.obs, x_leaf))
        (ascent,) = torch.autograd.grad(objective, x_leaf)
        self.param_optimizer.zero_grad(set_to_none=True)
        x.backward(-invert_gradients(ascent, x_leaf.detach()))
        nn.utils.clip_grad_norm_(model.param_net.parameters(), cfg.offpolicy_max_grad_norm)
        self.param_optimizer.step()
        # 3. Targets.
        polyak_update(self.model_target, model, self.hyper.tau)
        return {"losses/value_reward": loss_q.item(),
                "losses/param_objective": objective.item(),
                "losses/q_mean": q.mean().item(),
                "losses/penalised_reward_mean": (batch.reward - batch.cost @ lam).mean().item()}

    def loss_keys(self) -> tuple[str, ...]:
        return ("losses/value_reward", "losses/param_objective", "losses/q_mean",
                "losses/penalised_reward_mean")

    # -- the interface -----------------------------------------------------------------------------
    def networks(self) -> dict[str, nn.Module]:
        return {"actor": self.model, "actor_target": self.model_target}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"q": self.q_optimizer, "param": self.param_optimizer}


__all__ = ["PDQNActor", "PDQNRco", "param_objective", "rcpo_target"]

"""PADDPG-Lag: PA-DDPG (Hausknecht & Stone 2016) with a Lagrange multiplier on the episodic cost.

The actor ``mu(s)`` outputs ``K`` discrete scores and all ``P`` parameters, each bounded to
``[-1, 1]`` by inverting gradients (no squashing); the executed discrete action is the
argmax of the scores, with all ``P`` parameters passed to the task (it uses those
``param_mask[k]`` marks). A reward critic ``Q_r(s, scores, params)`` and a cost critic
``Q_c(s, scores, params)`` (one output per cost signal) see the whole ``K + P`` vector.

One gradient step (:meth:`PADDPGLag.update`, on a replay minibatch):

1. Critics: ``y_r = r + gamma (1 - terminated) Q_r'(s', mu'(s'))`` and the same for every
   cost with ``c``; MSE regression (Hausknecht & Stone use MSE; ``huber_loss``: Huber),
   target networks ``'``. ``paddpg_twin_critic`` (the default; not in Hausknecht & Stone
   nor DI-engine's hybrid DDPG): TD3's clipped double-Q, a second reward critic and ``y_r``
   from the minimum of the two target critics (without it the critic's value crept upward
   on Moving while the returns did not follow; with it it learned further, see the field's
   docstring). The cost critic stays single (a minimum would under-estimate the cost).
   With ``n_step`` (default 3) ``r`` and ``c`` are the discounted sums over the next ``j <=
   n`` steps of the env and the bootstrap is ``gamma^j Q'(s_{t+j}, mu'(s_{t+j}))``
   (:meth:`~chpo_core.replay.ReplayBuffer.sample`; stopped at an episode's end).
   ``mc_beta > 0`` (off by default): both targets are mixed with the episode's Monte-Carlo
   returns, ``beta G + (1 - beta) y`` (:func:`~chpo_core.losses.mix_monte_carlo`;
   Hausknecht & Stone's mixing, MP-DQN's ``PADDPGAgent``), where the episode has terminated.
2. Actor: the objective ``J = (Q_r - lambda . Q_c) / (1 + sum lambda)`` at ``a = mu(s)``,
   i.e. the loss ``(-Q_r + lambda . Q_c) / (1 + sum lambda)`` (:func:`actor_loss`; the
   division keeps the step size comparable across lambda, as HPPO-Lag's advantage mix).
   ``dJ/da`` goes through :func:`~chpo_core.losses.invert_gradients` (the bounded
   outputs: every score and parameter) and is then backpropagated through the actor, as in
   Hausknecht & Stone and MP-DQN's ``PADDPGAgent``.
3. Polyak averaging of the three target networks with ``tau``.

``lambda >= 0`` is updated once per epoch from the epoch's mean undiscounted episodic cost
(:mod:`chpo_core.algos.offpolicy`, :mod:`chpo_core.lagrange`: Adam with ``lagrange_lr`` or
PID) of the greedy envs (``greedy_fraction``, default a quarter of them: the deterministic
actor that is evaluated), or of every env with ``greedy_fraction 0``.

Exploration (:meth:`PADDPGLag.explore`): with probability epsilon the step is uniformly
random (scores and parameters drawn uniformly in ``[-1, 1]``, so the argmax is a uniformly
random action and the stored scores are the ones that chose it: Hausknecht & Stone's
epsilon-greedy with uniform parameter exploration); otherwise the actor's clipped output
plus Gaussian noise of std sigma on the parameters. Epsilon and sigma decay linearly over
``epsilon_steps`` env steps. The replay buffer stores the executed ``(scores, params)``.

Choices not in the sources: Table 2's hidden sizes for the actor and both critics (the
critics take ``[s, scores, params]`` as input), observations normalised by running mean
and std (:mod:`chpo_core.algos.offpolicy`), the actor's output layer initialised small
(gain 0.01: near-zero scores and parameters at the start), targets from the target actor's
outputs clipped to ``[-1, 1]``.
"""

from __future__ import annotations

import copy

import numpy as np
import torch
from torch import nn

from chpo_core.algos.offpolicy import OffPolicyActor, OffPolicyAlgorithm
from chpo_core.losses import invert_gradients, mix_monte_carlo, td_loss
from chpo_core.networks import HIDDEN_SIZES, ObsNormalizer, mlp, polyak_update
from chpo_core.replay import ReplayBatch


# -- networks ------------------------------------------------------------------------------------
class PADDPGActor(OffPolicyActor):
    """``s -> (K scores, P parameters)``, unsquashed (inverting gradients bound them)."""

    def __init__(self, obs_low: np.ndarray, obs_high: np.ndarray, num_discrete: int,
                 num_params: int, hidden: tuple[int, ...] = HIDDEN_SIZES,
                 explore_epsilon: float = 0.0, explore_sigma: float = 0.0):
        super().__init__(obs_low, obs_high, num_discrete, num_params, hidden, explore_epsilon,
                         explore_sigma)
        self.net = mlp(len(obs_low), hidden, num_discrete + num_params, out_gain=0.01)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """``(B, K + P)``: the scores, then the parameters (unclipped)."""
        return self.net(self.normalizer(obs))

    def greedy(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Argmax of the scores, clipped parameters."""
        out = self(obs).clamp(-1.0, 1.0)
        return out[:, :self.num_discrete].argmax(dim=1), out[:, self.num_discrete:]


class Critic(nn.Module):
    """``Q(s, scores, params)``: ``[normalised s, scores, params] -> out`` values."""

    def __init__(self, obs_low: np.ndarray, obs_high: np.ndarray, action_dim: int, out: int,
                 hidden: tuple[int, ...] = HIDDEN_SIZES):
        super().__init__()
        self.normalizer = ObsNormalizer(len(obs_low))
        self.net = mlp(len(obs_low) + action_dim, hidden, out)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([self.normalizer(obs), action], dim=-1))


# -- losses (pure) ---------------------------------------------------------------------------------
def td_target(reward: torch.Tensor, next_q: torch.Tensor, terminated: torch.Tensor,
              gamma: float | torch.Tensor) -> torch.Tensor:
    """``r + gamma (1 - terminated) Q'(s', mu'(s'))`` (``reward`` may be ``(B,)`` or ``(B, m)``
    with ``terminated`` and a per-row ``gamma`` (n-step: ``gamma^j``) shaped to broadcast)."""
    return reward + gamma * (1.0 - terminated) * next_q


def actor_loss(q_reward: torch.Tensor, q_costs: torch.Tensor, lam: torch.Tensor) -> torch.Tensor:
    """``mean((-Q_r + lambda . Q_c) / (1 + sum lambda))``: ``q_reward (B,)``, ``q_costs (B, m)``,
    ``lam (m,)``."""
    return ((-q_reward + q_costs @ lam) / (1.0 + lam.sum())).mean()


# -- the algorithm ---------------------------------------------------------------------------------
class PADDPGLag(OffPolicyAlgorithm):
    """PA-DDPG with a Lagrange multiplier; see the module docstring."""

    actor_class = PADDPGActor

    def build(self) -> None:
        cfg, spec = self.config, self.task.spec
        self.num_discrete, self.num_params = spec.num_discrete, spec.num_params
        self.action_dim = spec.num_discrete + spec.num_params
        low, high = spec.obs_low, spec.obs_high
        self.model = PADDPGActor(low, high, spec.num_discrete, spec.num_params,
                                 explore_epsilon=cfg.epsilon_end,
                                 explore_sigma=cfg.noise_sigma_end)
        self.critic_reward = Critic(low, high, self.action_dim, 1)
        self.critic_costs = Critic(low, high, self.action_dim, spec.num_costs)
        # Clipped double-Q (paddpg_twin_critic): a second reward critic, its own initialisation.
        self.critic_reward2 = (Critic(low, high, self.action_dim, 1)
                               if cfg.paddpg_twin_critic else None)
        self.model_target = copy.deepcopy(self.model)
        self.critic_reward_target = copy.deepcopy(self.critic_reward)
        self.critic_costs_target = copy.deepcopy(self.critic_costs)
        self.critic_reward2_target = copy.deepcopy(self.critic_reward2)
        # foreach: Adam's fused multi-tensor step (measured on one thread: 2.0 ms instead of
        # 2.6 ms per step of the three critics); the same update rule.
        self.actor_optimizer = torch.optim.Adam(self.model.parameters(),
                                                lr=self.hyper.actor_lr, foreach=True)
        critic_params = [*self.critic_reward.parameters(), *self.critic_costs.parameters()]
        if self.critic_reward2 is not None:
            critic_params += list(self.critic_reward2.parameters())
        self.critic_optimizer = torch.optim.Adam(critic_params, lr=self.hyper.critic_lr,
                                                 foreach=True)

    # -- acting ------------------------------------------------------------------------------------
    def explore(self, obs: np.ndarray, epsilon: float | np.ndarray, sigma: float | np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rng, n = self.explore_rng, len(obs)
        with torch.no_grad():
            out = self.model(torch.as_tensor(obs)).clamp(-1.0, 1.0).numpy()
        scores, params = out[:, :self.num_discrete], out[:, self.num_discrete:]
        noise = np.reshape(sigma, (-1, 1)) * rng.standard_normal(params.shape)
        params = np.clip(params + noise, -1.0, 1.0)
        random = rng.random(n) < epsilon
        scores = np.where(random[:, None], rng.uniform(-1.0, 1.0, scores.shape), scores)
        params = np.where(random[:, None], rng.uniform(-1.0, 1.0, params.shape), params)
        action = np.concatenate([scores, params], axis=1).astype(np.float32)
        return action[:, :self.num_discrete].argmax(axis=1), action[:, self.num_discrete:], action

    # -- learning ----------------------------------------------------------------------------------
    def update(self, batch: ReplayBatch) -> dict[str, float]:
        cfg = self.config
        lam = torch.as_tensor(self.multiplier.value, dtype=torch.float32)
        # 1. Critics.
        with torch.no_grad():
            next_action = self.model_target(batch.next_obs).clamp(-1.0, 1.0)
            next_q_r = self.critic_reward_target(batch.next_obs, next_action).squeeze(-1)
            if self.critic_reward2_target is not None:
                next_q_r = torch.minimum(
                    next_q_r, self.critic_reward2_target(batch.next_obs, next_action).squeeze(-1))
            next_q_c = self.critic_costs_target(batch.next_obs, next_action)
            discount = cfg.gamma ** batch.steps  # gamma^j after j summed steps (n_step)
            y_r = td_target(batch.reward, next_q_r, batch.terminated, discount)
            y_c = td_target(batch.cost, next_q_c, batch.terminated[:, None],
                            discount[:, None])
            beta = self.hyper.mc_beta
            y_r = mix_monte_carlo(y_r, batch.mc_reward, beta)
            y_c = mix_monte_carlo(y_c, batch.mc_cost, beta)
        q_r = self.critic_reward(batch.obs, batch.action).squeeze(-1)
        q_c = self.critic_costs(batch.obs, batch.action)
        loss_reward_critic = td_loss(q_r, y_r, cfg.huber_loss)
        loss_cost_critic = td_loss(q_c, y_c, cfg.huber_loss) * q_c.shape[1]
        loss = loss_reward_critic + loss_cost_critic
        if self.critic_reward2 is not None:
            loss = loss + td_loss(self.critic_reward2(batch.obs, batch.action).squeeze(-1), y_r,
                                  cfg.huber_loss)
        self.critic_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(self.critic_reward.parameters(), cfg.offpolicy_max_grad_norm)
        nn.utils.clip_grad_norm_(self.critic_costs.parameters(), cfg.offpolicy_max_grad_norm)
        if self.critic_reward2 is not None:
            nn.utils.clip_grad_norm_(self.critic_reward2.parameters(),
                                     cfg.offpolicy_max_grad_norm)
        self.critic_optimizer.step()
        # 2. Actor, through inverting gradients on its bounded outputs.
        action = self.model(batch.obs)
        a = action.detach().requires_grad_(True)
        loss_actor = actor_loss(self.critic_reward(batch.obs, a).squeeze(-1),
                                self.critic_costs(batch.obs, a), lam)
        (ascent,) = torch.autograd.grad(-loss_actor, a)
        self.actor_optimizer.zero_grad(set_to_none=True)
        action.backward(-invert_gradients(ascent, a.detach()))
        nn.utils.clip_grad_norm_(self.model.parameters(), cfg.offpolicy_max_grad_norm)
        self.actor_optimizer.step()
        # 3. Targets.
        polyak_update(self.model_target, self.model, self.hyper.tau)
        polyak_update(self.critic_reward_target, self.critic_reward, self.hyper.tau)
        polyak_update(self.critic_costs_target, self.critic_costs, self.hyper.tau)
        if self.critic_reward2 is not None and self.critic_reward2_target is not None:
            polyak_update(self.critic_reward2_target, self.critic_reward2, self.hyper.tau)
        return {"losses/actor": loss_actor.item(),
                "losses/value_reward": loss_reward_critic.item(),
                "losses/value_cost": loss_cost_critic.item(),
                "losses/q_reward_mean": q_r.mean().item(),
                "losses/q_cost_mean": q_c.mean().item()}

    def loss_keys(self) -> tuple[str, ...]:
        return ("losses/actor", "losses/value_reward", "losses/value_cost",
                "losses/q_reward_mean", "losses/q_cost_mean")

    # -- the interface -----------------------------------------------------------------------------
    def networks(self) -> dict[str, nn.Module]:
        nets: dict[str, nn.Module] = {
            "actor": self.model, "critic_reward": self.critic_reward,
            "critic_costs": self.critic_costs, "actor_target": self.model_target,
            "critic_reward_target": self.critic_reward_target,
            "critic_costs_target": self.critic_costs_target}
        if self.critic_reward2 is not None and self.critic_reward2_target is not None:
            nets["critic_reward2"] = self.critic_reward2
            nets["critic_reward2_target"] = self.critic_reward2_target
        return nets

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor": self.actor_optimizer, "critic": self.critic_optimizer}


__all__ = ["Critic", "PADDPGActor", "PADDPGLag", "actor_loss", "td_target"]

"""Rollout storage and the return/advantage estimator (docs/algorithms.md, CHPO step 2).

The paper's estimator is the T-step return with bootstrap,
``A_t = -V(s_t) + r_t + gamma r_{t+1} + ... + gamma^{T-t} V(s_T)``: GAE with ``lambda = 1``.
:func:`compute_advantages` implements GAE for any ``lambda`` with the episode-boundary rules
stated there (termination does not bootstrap; truncation, including the end of the rollout,
bootstraps from the value of the true next state).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


def compute_advantages(
    rewards: np.ndarray, values: np.ndarray, next_values: np.ndarray, terminated: np.ndarray,
    episode_end: np.ndarray, gamma: float, lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """GAE(lambda) over a ``(T, N)`` rollout; returns ``(advantages, returns)``, each ``(T, N)``.

    Args:
        rewards: ``r_t`` (a reward or one cost signal).
        values: ``V(s_t)``.
        next_values: ``V(s_{t+1})`` of the *same* episode: the next observation, or for a
            step that ended the episode by truncation the value of its final observation
            (anything for terminated steps: it is multiplied by 0).
        terminated: the step ended the episode in a terminal state (no bootstrap).
        episode_end: the step ended the episode (terminated or truncated); the sum is cut.
        gamma, lam: discount and GAE lambda (1.0 = the paper's T-step return).

    ``delta_t = r_t + gamma (1 - terminated_t) V(s_{t+1}) - V(s_t)``;
    ``A_t = delta_t + gamma lam (1 - episode_end_t) A_{t+1}``; ``returns = A + V`` are the
    discounted returns-to-go the critics regress on (Eqs. 6, 7).
    """
    deltas = rewards + gamma * np.where(terminated, 0.0, next_values) - values
    advantages = np.zeros_like(deltas)
    carry = np.zeros_like(deltas[0])
    for t in range(len(deltas) - 1, -1, -1):
        carry = deltas[t] + gamma * lam * np.where(episode_end[t], 0.0, carry)
        advantages[t] = carry
    return advantages, advantages + values


class RolloutBatch(NamedTuple):
    """One epoch's samples, flattened to ``B = T * N`` rows (the ``b_`` arrays of CleanRL)."""

    obs: np.ndarray
    """``(B, obs_dim)`` float32 raw observations."""
    k: np.ndarray
    """``(B,)`` int64."""
    p: np.ndarray
    """``(B, P)`` float32 parameters as sampled (before the task's clipping)."""
    log_prob_discrete: np.ndarray
    log_prob_continuous: np.ndarray
    advantages_reward: np.ndarray
    """``(B,)``."""
    advantages_costs: np.ndarray
    """``(B, m)``."""
    returns_reward: np.ndarray
    returns_costs: np.ndarray
    values_reward: np.ndarray
    values_costs: np.ndarray


class RolloutBuffer:
    """Preallocated ``(T, N, ...)`` storage of one rollout (CleanRL's layout)."""

    def __init__(self, steps: int, num_envs: int, obs_dim: int, num_params: int,
                 num_costs: int):
        self.steps, self.num_envs = steps, num_envs
        shape = (steps, num_envs)
        self.obs = np.zeros((*shape, obs_dim), dtype=np.float32)
        self.k = np.zeros(shape, dtype=np.int64)
        self.p = np.zeros((*shape, num_params), dtype=np.float32)
        self.log_prob_discrete = np.zeros(shape)
        self.log_prob_continuous = np.zeros(shape)
        self.rewards = np.zeros(shape)
        self.costs = np.zeros((*shape, num_costs))
        self.terminated = np.zeros(shape, dtype=bool)
        self.episode_end = np.zeros(shape, dtype=bool)
        self.values_reward = np.zeros(shape)
        self.values_costs = np.zeros((*shape, num_costs))
        self.next_values_reward = np.zeros(shape)
        self.next_values_costs = np.zeros((*shape, num_costs))

    def finish(self, gamma: float, lam: float, cost_lam: float | None = None,
               cost_gamma: float | None = None) -> RolloutBatch:
        """Compute advantages and returns for the reward and every cost; flatten.

        ``cost_lam`` and ``cost_gamma`` are the costs' GAE lambda and discount (None: ``lam``
        and ``gamma``, the same estimator for both)."""
        cost_lam = lam if cost_lam is None else cost_lam
        cost_gamma = gamma if cost_gamma is None else cost_gamma
        adv_r, ret_r = compute_advantages(self.rewards, self.values_reward,
                                          self.next_values_reward, self.terminated,
                                          self.episode_end, gamma, lam)
        adv_c = np.zeros_like(self.costs)
        ret_c = np.zeros_like(self.costs)
        for i in range(self.costs.shape[-1]):
            adv_c[..., i], ret_c[..., i] = compute_advantages(
                self.costs[..., i], self.values_costs[..., i], self.next_values_costs[..., i],
                self.terminated, self.episode_end, cost_gamma, cost_lam)
        b = self.steps * self.num_envs

        def flat(a: np.ndarray) -> np.ndarray:
            return a.reshape(b, *a.shape[2:])

        return RolloutBatch(flat(self.obs), flat(self.k), flat(self.p),
                            flat(self.log_prob_discrete), flat(self.log_prob_continuous),
                            flat(adv_r), flat(adv_c), flat(ret_r), flat(ret_c),
                            flat(self.values_reward), flat(self.values_costs))

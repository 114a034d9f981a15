"""The actor-critic: two actors and ``1 + m`` critics (Table 2) plus the obs normaliser.

:class:`HybridActorCritic` is everything a policy needs to act (the ROS policy node loads
it from a checkpoint) and everything CHPO trains. ``act`` works on numpy observations and
returns the hybrid action with its behaviour log-probabilities. Its forward pass, training's
and acting's, is :mod:`chpo_core.actor`'s (written once there for torch and numpy).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from chpo_core.actor import REWARD_CRITIC, TORCH, actor_forward, actor_weights, member_outputs
from chpo_core.actor import act as actor_act
from chpo_core.distributions import HybridDistribution
from chpo_core.networks import HIDDEN_SIZES, EnsembleMLP, ObsNormalizer

LOG_STD_INIT = math.log(0.3)
"""Initial log-std of the Gaussian: DI-engine's HPPO uses a fixed sigma of 0.3 on these tasks;
here sigma starts there and is learned (state-independent, as the spec asks)."""


class PolicyOutput(NamedTuple):
    """A batch of actions with what the learner needs to evaluate them later."""

    k: np.ndarray
    """``(N,)`` int64 discrete actions."""
    p: np.ndarray
    """``(N, P)`` float32 parameters (unclipped samples; the task clips to [-1, 1])."""
    log_prob_discrete: np.ndarray
    """``(N,)`` float64 ``log pi_d(k | s)``."""
    log_prob_continuous: np.ndarray
    """``(N,)`` float64 ``log pi_c(p_used | s)`` over the parameters ``k`` uses."""
    value_reward: np.ndarray
    """``(N,)`` float64 ``V_r(s)``."""
    value_costs: np.ndarray
    """``(N, m)`` float64 ``V_ci(s)``."""


class HybridActorCritic(nn.Module):
    """Discrete actor, continuous actor (``tanh`` mean, learned log-std), reward critic and
    one cost critic per cost signal, all ``obs_dim -> 256 -> 128 -> 64 -> 64 -> 64 -> out``."""

    param_mask: torch.Tensor

    def __init__(self, obs_dim: int, num_discrete: int, num_params: int, num_costs: int,
                 param_mask: np.ndarray, hidden: Sequence[int] = HIDDEN_SIZES,
                 log_std_init: float = LOG_STD_INIT, normalize_obs: bool = True):
        super().__init__()
        self.obs_dim, self.num_discrete = obs_dim, num_discrete
        self.num_params, self.num_costs = num_params, num_costs
        self.hidden = tuple(hidden)
        out_dims = [num_discrete, num_params, 1] + [1] * num_costs
        # Small output gains for the actors (near-uniform k, near-zero mean p at start).
        gains = [0.01, 0.01, 1.0] + [1.0] * num_costs
        self.net = EnsembleMLP(obs_dim, hidden, out_dims, gains)
        self.log_std = nn.Parameter(torch.full((num_params,), float(log_std_init)))
        self.register_buffer("param_mask", torch.as_tensor(np.asarray(param_mask, dtype=bool)))
        self.normalizer = ObsNormalizer(obs_dim, enabled=normalize_obs)

    @property
    def num_members(self) -> int:
        return 3 + self.num_costs

    def forward(self, obs: torch.Tensor) -> tuple[HybridDistribution, torch.Tensor, torch.Tensor]:
        """``obs (B, obs_dim)`` raw -> (distribution, ``V_r (B,)``, ``V_c (B, m)``)."""
        h, log_pi, mean = actor_forward(TORCH, actor_weights(self, TORCH), obs)
        dist = HybridDistribution(log_pi, mean, self.log_std, self.param_mask)
        return (dist, *critic_values(h))

    @torch.inference_mode()
    def act(self, obs: np.ndarray, deterministic: bool = False,
            generator: torch.Generator | None = None) -> PolicyOutput:
        """Actions for raw observations ``obs (N, obs_dim)``; sampled unless ``deterministic``."""
        action, h = actor_act(TORCH, actor_weights(self, TORCH), obs, deterministic, generator)
        return PolicyOutput(*action, *critic_arrays(h))

    @torch.inference_mode()
    def values(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(V_r (N,), V_c (N, m))`` for raw observations."""
        return critic_arrays(member_outputs(TORCH, actor_weights(self, TORCH),
                                            TORCH.observations(obs)))

    def architecture(self) -> dict[str, object]:
        """Constructor arguments, saved with checkpoints (JSON-safe)."""
        return {"obs_dim": self.obs_dim, "num_discrete": self.num_discrete,
                "num_params": self.num_params, "num_costs": self.num_costs,
                "param_mask": self.param_mask.tolist(), "hidden": list(self.hidden),
                "normalize_obs": self.normalizer.enabled}

    @classmethod
    def from_architecture(cls, arch: dict) -> HybridActorCritic:
        return cls(arch["obs_dim"], arch["num_discrete"], arch["num_params"], arch["num_costs"],
                   np.asarray(arch["param_mask"], dtype=bool), tuple(arch["hidden"]),
                   normalize_obs=arch["normalize_obs"])


def critic_values(h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(V_r (B,), V_c (B, m))`` from the members' outputs ``h (members, B, width)``."""
    value_costs = torch.cat([h[e, :, :1] for e in range(REWARD_CRITIC + 1, len(h))], dim=-1)
    return h[REWARD_CRITIC, :, :1].squeeze(-1), value_costs


def critic_arrays(h: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """:func:`critic_values` as float64 numpy arrays (float32 -> float64 is exact; numpy's
    conversion costs less per call than torch's)."""
    v_r, v_c = critic_values(h)
    return v_r.numpy().astype(np.float64), v_c.numpy().astype(np.float64)

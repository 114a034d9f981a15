"""A replay buffer for the off-policy baselines (PADDPG-Lag, PDQN-Rco), SB3-style.

The buffer is a preallocated ring of transitions ``(s, k, a, r, c, s', terminated)`` from a
vectorised env (one row per env per step). ``a`` is whatever continuous vector the
algorithm needs to re-evaluate the action: PA-DDPG stores the actor's ``K`` scores and
``P`` parameters as executed, P-DQN the ``P`` parameters. ``s'`` is the true next state
(``info["final_obs"]`` where an episode ended); ``terminated`` stops bootstrapping,
truncation does not (a truncated row is stored with ``terminated = False``).

:meth:`ReplayBuffer.sample` draws uniformly with replacement from a numpy generator the
caller owns (its state goes into the checkpoint), and returns a :class:`ReplayBatch` of
torch tensors. :meth:`ReplayBuffer.state_dict` holds the filled part as tensors, so a
checkpoint with the buffer loads with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch


class ReplayBatch(NamedTuple):
    """A sampled minibatch (torch tensors, ``B`` rows)."""

    obs: torch.Tensor
    """``(B, obs_dim)`` float32 raw observations ``s``."""
    k: torch.Tensor
    """``(B,)`` int64 executed discrete actions."""
    action: torch.Tensor
    """``(B, action_dim)`` float32 continuous action vector (algorithm-defined)."""
    reward: torch.Tensor
    """``(B,)`` float32."""
    cost: torch.Tensor
    """``(B, m)`` float32."""
    next_obs: torch.Tensor
    """``(B, obs_dim)`` float32 ``s'`` (the final observation where an episode ended)."""
    terminated: torch.Tensor
    """``(B,)`` float32, 1 where ``s'`` is terminal (no bootstrap)."""


class ReplayBuffer:
    """Ring buffer of ``capacity`` transitions; see the module docstring."""

    def __init__(self, capacity: int, obs_dim: int, action_dim: int, num_costs: int):
        if capacity < 1:
            raise ValueError(f"replay capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self.obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.k = np.zeros(capacity, dtype=np.int64)
        self.action = np.zeros((capacity, action_dim), dtype=np.float32)
        self.reward = np.zeros(capacity, dtype=np.float32)
        self.cost = np.zeros((capacity, num_costs), dtype=np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=np.float32)
        self.pos = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def _fields(self) -> dict[str, np.ndarray]:
        return {"obs": self.obs, "k": self.k, "action": self.action, "reward": self.reward,
                "cost": self.cost, "next_obs": self.next_obs, "terminated": self.terminated}

    def add(self, obs: np.ndarray, k: np.ndarray, action: np.ndarray, reward: np.ndarray,
            cost: np.ndarray, next_obs: np.ndarray, terminated: np.ndarray) -> None:
        """Append one step of ``N`` envs (each argument has ``N`` rows)."""
        n = len(obs)
        index = (self.pos + np.arange(n)) % self.capacity
        self.obs[index] = obs
        self.k[index] = k
        self.action[index] = action
        self.reward[index] = reward
        self.cost[index] = cost
        self.next_obs[index] = next_obs
        self.terminated[index] = terminated
        self.pos = int((self.pos + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> ReplayBatch:
        """``batch_size`` transitions drawn uniformly (with replacement)."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        index = rng.integers(0, self.size, batch_size)
        return ReplayBatch(*(torch.from_numpy(a[index]) for a in self._fields().values()))

    def state_dict(self) -> dict[str, Any]:
        """The filled rows as tensors plus the ring position."""
        state: dict[str, Any] = {name: torch.from_numpy(a[: self.size].copy())
                                 for name, a in self._fields().items()}
        state.update(pos=self.pos, size=self.size, capacity=self.capacity)
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state["capacity"] != self.capacity:
            raise ValueError(f"replay capacity {state['capacity']} in the checkpoint, "
                             f"{self.capacity} configured")
        size = int(state["size"])
        for name, a in self._fields().items():
            a[:size] = state[name].numpy()
            a[size:] = 0
        self.pos, self.size = int(state["pos"]), size

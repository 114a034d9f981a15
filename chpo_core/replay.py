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

Monte-Carlo returns (for the critics' mixed targets, Hausknecht & Stone's on-policy/off-policy
mixing; :func:`chpo_core.losses.mix_monte_carlo`): every row also holds the discounted
return ``G_t = r_t + gamma G_{t+1}`` of reward and costs from that step to the end of its
episode, filled in by :meth:`ReplayBuffer.finish_episodes` when the episode terminates
(``NaN`` until then, and for an episode that was truncated, whose return is unknown).
This relies on the vectorised layout: every :meth:`ReplayBuffer.add` writes one row per env
in env order, so env ``i``'s previous step is ``N`` rows before its current one.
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
    mc_reward: torch.Tensor
    """``(B,)`` float32 discounted reward return to the episode's end (``NaN``: unknown)."""
    mc_cost: torch.Tensor
    """``(B, m)`` float32 discounted cost returns to the episode's end (``NaN``: unknown)."""
    steps: torch.Tensor
    """``(B,)`` float32 ``j``, the steps summed into ``reward`` (1 for one-step rows; n-step
    rows, :meth:`ReplayBuffer.sample`: up to ``n``): the target bootstraps with ``gamma^j``."""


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
        self.done = np.zeros(capacity, dtype=bool)
        """The episode ended at this row (terminated or truncated): an n-step sum stops here."""
        self.mc_reward = np.full(capacity, np.nan, dtype=np.float32)
        self.mc_cost = np.full((capacity, num_costs), np.nan, dtype=np.float32)
        self.last_rows = np.zeros(0, dtype=np.int64)
        """The rows the last :meth:`add` wrote (row ``i`` of its arguments at ``last_rows[i]``)."""
        self.rows_per_add = 0
        """``N``, the envs per :meth:`add` (fixed once set): env ``i``'s next step is ``N``
        rows after its current one."""
        self.pos = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def _fields(self) -> dict[str, np.ndarray]:
        return {"obs": self.obs, "k": self.k, "action": self.action, "reward": self.reward,
                "cost": self.cost, "next_obs": self.next_obs, "terminated": self.terminated,
                "mc_reward": self.mc_reward, "mc_cost": self.mc_cost}

    def _stored(self) -> dict[str, np.ndarray]:
        return {**self._fields(), "done": self.done}

    def add(self, obs: np.ndarray, k: np.ndarray, action: np.ndarray, reward: np.ndarray,
            cost: np.ndarray, next_obs: np.ndarray, terminated: np.ndarray,
            done: np.ndarray | None = None) -> None:
        """Append one step of ``N`` envs (each argument has ``N`` rows; ``done``: the episode
        ended, terminated or truncated; default ``terminated``)."""
        n = len(obs)
        if self.rows_per_add and n != self.rows_per_add:
            raise ValueError(f"every add must hold {self.rows_per_add} rows (one per env), "
                             f"got {n}")
        self.rows_per_add = n
        index = (self.pos + np.arange(n)) % self.capacity
        self.obs[index] = obs
        self.k[index] = k
        self.action[index] = action
        self.reward[index] = reward
        self.cost[index] = cost
        self.next_obs[index] = next_obs
        self.terminated[index] = terminated
        self.done[index] = terminated if done is None else done
        self.mc_reward[index] = np.nan  # known once the episode ends (finish_episodes)
        self.mc_cost[index] = np.nan
        self.last_rows = index
        self.pos = int((self.pos + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    def finish_episodes(self, envs: np.ndarray, lengths: np.ndarray, gamma: float) -> None:
        """Fill in the Monte-Carlo returns of the episodes that terminated at the last
        :meth:`add`: env ``envs[j]``'s episode of ``lengths[j]`` steps (its rows ``N`` apart,
        ``N`` the rows per add, ending at the row just written). An episode longer than
        the buffer holds gets returns for the rows still stored (its latest steps)."""
        n = len(self.last_rows)
        for env, length in zip(np.asarray(envs), np.asarray(lengths), strict=True):
            steps = min(int(length), self.capacity // max(n, 1))
            rows = (self.last_rows[env] - n * np.arange(steps)) % self.capacity  # last first
            g_r = 0.0
            g_c = np.zeros(self.cost.shape[1])
            mc_r = np.empty(steps)
            mc_c = np.empty((steps, self.cost.shape[1]))
            for j, row in enumerate(rows):
                g_r = float(self.reward[row]) + gamma * g_r
                g_c = self.cost[row] + gamma * g_c
                mc_r[j], mc_c[j] = g_r, g_c
            self.mc_reward[rows] = mc_r
            self.mc_cost[rows] = mc_c

    def sample(self, batch_size: int, rng: np.random.Generator, n_step: int = 1,
               gamma: float | None = None) -> ReplayBatch:
        """``batch_size`` transitions drawn uniformly (with replacement).

        ``n_step > 1``: ``reward`` and ``cost`` are the discounted sums over the next up to
        ``n_step`` steps of the same env, ``sum_j gamma^j r_{t+j}``, stopped at the end of the
        episode and at the newest stored step; ``next_obs`` and ``terminated`` are those of
        the last step summed and ``steps`` is the number ``j`` of steps summed (the n-step
        target of Sutton 1988 / Rainbow, uncorrected for the behaviour policy)."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        if n_step < 1:
            raise ValueError(f"n_step must be >= 1, got {n_step}")
        index = rng.integers(0, self.size, batch_size)
        fields = {name: a[index] for name, a in self._fields().items()}
        steps = np.ones(batch_size)
        if n_step > 1:
            if gamma is None:
                raise ValueError("an n-step sample needs gamma")
            discount = np.full(batch_size, gamma)
            n = self.rows_per_add
            reward = fields["reward"].astype(np.float64)
            cost = fields["cost"].astype(np.float64)
            age = (self.pos - 1 - index) % self.capacity  # rows written after each sample
            last = index.copy()
            running = ~self.done[index]
            for j in range(1, n_step):
                row = (index + j * n) % self.capacity
                running &= j * n <= age
                reward += np.where(running, discount * self.reward[row], 0.0)
                cost += np.where(running[:, None], discount[:, None] * self.cost[row], 0.0)
                discount = np.where(running, discount * gamma, discount)
                steps += running
                last = np.where(running, row, last)
                running &= ~self.done[row]
            fields.update(reward=reward.astype(np.float32), cost=cost.astype(np.float32),
                          next_obs=self.next_obs[last], terminated=self.terminated[last])
        return ReplayBatch(**{name: torch.from_numpy(a) for name, a in fields.items()},
                           steps=torch.from_numpy(steps.astype(np.float32)))

    def state_dict(self) -> dict[str, Any]:
        """The filled rows as tensors plus the ring position."""
        state: dict[str, Any] = {name: torch.from_numpy(a[: self.size].copy())
                                 for name, a in self._stored().items()}
        state.update(pos=self.pos, size=self.size, capacity=self.capacity,
                     rows_per_add=self.rows_per_add)
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state["capacity"] != self.capacity:
            raise ValueError(f"replay capacity {state['capacity']} in the checkpoint, "
                             f"{self.capacity} configured")
        size = int(state["size"])
        for name, a in self._stored().items():
            monte_carlo = name.startswith("mc_")
            blank = np.nan if monte_carlo else 0
            if name not in state:  # a checkpoint from before the Monte-Carlo returns
                a[:] = blank if monte_carlo else self.terminated.astype(bool)
                continue
            a[:size] = state[name].numpy()
            a[size:] = blank
        self.pos, self.size = int(state["pos"]), size
        self.rows_per_add = int(state.get("rows_per_add", 0))

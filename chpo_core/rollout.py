"""Run whole episodes of any batched policy on a task and summarise them.

Used by the scripted reference controllers, the demo and (later) evaluation: episode ``i`` is
a fresh env seeded with ``seed + i``, so results do not depend on how many run at once.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chpo_core.tasks import HybridTask, HybridVectorEnv

BatchPolicy = Callable[[np.ndarray, HybridVectorEnv, np.ndarray], tuple[np.ndarray, np.ndarray]]
"""``policy(obs (M, obs_dim), env, index (M,)) -> (k (M,), p (M, P))`` for the env rows
``index`` of ``env`` whose episode is still running; ``env`` gives scripted controllers the
true state (an RL policy ignores it)."""


@dataclass
class EpisodeBatch:
    """Per-episode results of :func:`run_episodes`."""

    returns: np.ndarray
    costs: np.ndarray
    """``(E, m)`` undiscounted episodic cost."""
    lengths: np.ndarray
    success: np.ndarray
    positions: list[np.ndarray] = field(default_factory=list)
    """When recorded: ``(T + 1, 2)`` agent positions per episode."""
    scenes: list[dict[str, Any]] = field(default_factory=list)
    """When recorded: each episode's scene at reset (for trajectory plots)."""
    footprints: list[list[Any]] = field(default_factory=list)

    def summary(self) -> dict[str, float]:
        cost = self.costs.sum(axis=1)
        return {
            "episodes": len(self.returns),
            "reward_mean": float(self.returns.mean()), "reward_std": float(self.returns.std()),
            "cost_mean": float(cost.mean()), "cost_std": float(cost.std()),
            "success_rate": float(self.success.mean()),
            "length_mean": float(self.lengths.mean()),
        }


def run_episodes(
    task: HybridTask[Any], policy: BatchPolicy, num_episodes: int, seed: int = 0,
    record: bool = False,
) -> EpisodeBatch:
    """Run ``num_episodes`` episodes side by side (one env each) until every one has ended."""
    env: HybridVectorEnv[Any] = HybridVectorEnv(task, num_envs=num_episodes, autoreset=False)
    obs, _ = env.reset(seed=seed)
    n = num_episodes
    returns = np.zeros(n)
    costs = np.zeros((n, task.spec.num_costs))
    lengths = np.zeros(n, dtype=np.int64)
    success = np.zeros(n, dtype=bool)
    running = np.ones(n, dtype=bool)
    assert env.state is not None
    scenes = [task.scene(env.state, i) for i in range(n)] if record else []
    trace = [task.positions(env.state)] if record else []
    outlines = [[task.scene(env.state, i).get("footprint") for i in range(n)]] if record else []
    k = np.full(n, task.spec.fallback_discrete)
    p = np.tile(task.spec.fallback_params.astype(np.float64), (n, 1))
    while running.any():
        # Finished envs idle on the fallback action; their results are frozen below.
        index = np.flatnonzero(running)
        k[index], p[index] = policy(obs[index], env, index)
        out = env.step(k, p)
        returns += np.where(running, out.reward, 0.0)
        costs += np.where(running[:, None], out.cost, 0.0)
        lengths += running
        success |= running & out.info["success"]
        if record:
            assert env.state is not None
            trace.append(task.positions(env.state))
            outlines.append([task.scene(env.state, i).get("footprint") for i in range(n)])
        running &= ~(out.terminated | out.truncated)
        obs = out.obs
    batch = EpisodeBatch(returns, costs, lengths, success)
    if record:
        stacked = np.stack(trace)
        batch.positions = [stacked[: lengths[i] + 1, i] for i in range(n)]
        batch.scenes = scenes
        if scenes and scenes[0]["kind"] == "parking":
            batch.footprints = [[outlines[t][i] for t in range(lengths[i] + 1)] for i in range(n)]
    return batch


def random_policy(seed: int = 0) -> BatchPolicy:
    """Uniform random hybrid actions (the baseline every learning result must clearly beat)."""
    rng = np.random.default_rng(seed)

    def act(obs: np.ndarray, env: HybridVectorEnv[Any], index: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
        spec = env.spec
        n = obs.shape[0]
        k = np.asarray(rng.integers(0, spec.num_discrete, n))
        return k, rng.uniform(-1.0, 1.0, (n, spec.num_params))

    return act

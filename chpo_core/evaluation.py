"""Held-out evaluation of a trained policy (docs/algorithms.md, "Evaluation protocol").

Episode ``i`` of an evaluation with seed ``s`` is a fresh env seeded
``EVAL_SEED_BASE + 1000 s + i``, disjoint from every training env seed (``1000 s' + i'``
with ``i' < 1000``). Actions are deterministic by default (argmax discrete, mean
parameters); ``stochastic=True`` samples instead.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from chpo_core.algos.base import Actor
from chpo_core.rollout import BatchPolicy, EpisodeBatch, run_episodes
from chpo_core.tasks import HybridTask, HybridVectorEnv

EVAL_SEED_BASE = 1_000_000


def eval_seed(seed: int) -> int:
    return EVAL_SEED_BASE + 1000 * seed


def policy_adapter(model: Actor, stochastic: bool = False,
                   seed: int = 0) -> BatchPolicy:
    """A :data:`~chpo_core.rollout.BatchPolicy` acting with ``model`` (any algorithm's actor)."""
    generator = torch.Generator().manual_seed(seed)

    def act(obs: np.ndarray, env: HybridVectorEnv[Any], index: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
        out = model.act(obs, deterministic=not stochastic, generator=generator)
        return np.asarray(out.k), np.asarray(out.p, dtype=np.float64)

    return act


def evaluate(model: Actor, task: HybridTask[Any], episodes: int = 40,
             seed: int = 0, stochastic: bool = False, cost_limits: Any = None,
             record: bool = False) -> tuple[dict[str, Any], EpisodeBatch]:
    """Run ``episodes`` held-out episodes; returns the summary dict and the episodes."""
    batch = run_episodes(task, policy_adapter(model, stochastic, seed), episodes,
                         seed=eval_seed(seed), record=record)
    summary: dict[str, Any] = batch.summary()
    # Per episode as well: pooled statistics over several runs (Table 1's mean ± std over
    # the 120 episodes of 3 seeds) need the episodes, not each run's mean and std.
    summary["episode_returns"] = batch.returns.tolist()
    summary["episode_costs"] = batch.costs.sum(axis=1).tolist()
    summary["episode_success"] = batch.success.astype(bool).tolist()
    summary["deterministic"] = not stochastic
    summary["eval_seed"] = eval_seed(seed)
    if cost_limits is not None:
        limits = [float(c) for c in np.atleast_1d(cost_limits)]
        per_signal = batch.costs.mean(axis=0)
        summary["cost_limit"] = limits[0] if len(limits) == 1 else limits
        summary["cost_means"] = per_signal.tolist()
        summary["constraint_satisfied"] = bool(np.all(per_signal <= np.asarray(limits)))
    return summary, batch


def evaluate_run(run: str | Path, episodes: int = 40, seed: int = 1, stochastic: bool = False,
                 record: bool = False) -> tuple[dict[str, Any], EpisodeBatch]:
    """:func:`evaluate` the final policy of a run folder (its ``checkpoint.pt``) on its own
    task and limits: what ``chpo eval`` does; the summary names the task, algo and run.

    A checkpoint that is damaged, foreign or does not make a policy raises one
    :class:`chpo_core.checkpoint.CheckpointError` naming its path.
    """
    from chpo_core.algos import load_actor
    from chpo_core.checkpoint import CheckpointError, load_checkpoint
    from chpo_core.config import TrainConfig
    from chpo_core.tasks import make_task
    from chpo_core.tasks.spec_task import FROM_SPEC, RECORD_KEY, check_record

    path = Path(run) / "checkpoint.pt"
    state = load_checkpoint(path)
    try:
        config = TrainConfig.from_dict(state["config"])
        model = load_actor(state)
    except CheckpointError as err:  # from the actor's own load, which does not know the path
        raise CheckpointError(str(path), err.problem) from None
    except (KeyError, IndexError, TypeError, ValueError, RuntimeError) as err:
        raise CheckpointError(str(path), f"does not make a policy: {type(err).__name__}: "
                                         f"{' '.join(str(err).split())[:300]}") from None
    if config.task == FROM_SPEC:
        name = state.get(RECORD_KEY, {}).get("name", "?")
        raise CheckpointError(str(path), f"was trained on the TaskSpec of robot {name!r}, "
                                         "which has no simulated task to evaluate on; "
                                         "evaluate it through the nodes (docs/robot_bridge.md)")
    task = make_task(config.task, **config.task_kwargs())
    try:
        check_record(state, task)
    except ValueError as err:
        raise CheckpointError(str(path), str(err)) from None
    summary, batch = evaluate(model, task, episodes, seed=seed,
                              stochastic=stochastic, cost_limits=config.cost_limits,
                              record=record)
    summary.update(task=config.task, algo=config.algo, run=str(run))
    return summary, batch

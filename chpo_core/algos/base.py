"""The interface every algorithm shares, so one sweep, one CLI and one evaluation run them all.

An algorithm is built from a :class:`~chpo_core.config.TrainConfig` and trains epoch by
epoch (an epoch is ``config.steps_per_epoch`` env steps, on-policy or off-policy);
:func:`chpo_core.training.train` drives it, writes its rows to ``progress.csv`` and its
:meth:`Algorithm.state_dict` to ``checkpoint.pt``. Its :attr:`Algorithm.actor` is what the
evaluation runs; :func:`chpo_core.algos.load_actor` rebuilds that actor from a checkpoint.

Logging keys every row has (the sweep and the plots rely on them): ``epoch``,
``global_step``, ``charts/episodes``, ``charts/episodic_return``, ``charts/episodic_length``,
``charts/success_rate``, ``charts/episodic_cost`` (one column per cost signal, suffixed
``_<name>`` after the first), ``switch/cost_estimate`` and ``switch/cost_limit`` (the
episodic-cost estimate the constraint handling used and the limit), ``switch/branch``
(``reward``/``cost`` for CHPO, ``reward`` for HPO, ``lagrangian`` for the Lagrangian
methods), ``switch/ca_ratio`` (CHPO's C/A ratio; ``0`` for HPO, ``nan`` where it does not
apply), ``lagrange/multiplier`` (Lagrangian methods), ``losses/*`` and ``time/rollout_s``,
``time/update_s``; CHPO with ``switch_start_reward`` adds ``switch/warmup`` (1 while its
cost updates wait for the reward).

:func:`start_run` is what every algorithm's constructor does first (threads, seed, task,
cost limits, the training envs).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
import torch

from chpo_core.algos.episodes import train_seeds
from chpo_core.config import TrainConfig
from chpo_core.tasks import HybridTask, HybridVectorEnv, make_task
from chpo_core.tasks.spec_task import FROM_SPEC, SpecTask


class ActionBatch(Protocol):
    @property
    def k(self) -> np.ndarray:
        """``(N,)`` int64 discrete actions."""
        ...

    @property
    def p(self) -> np.ndarray:
        """``(N, P)`` parameters in the task's normalised ``[-1, 1]`` range (or unclipped)."""
        ...


class Actor(Protocol):
    """What evaluation and deployment need: actions for a batch of raw observations."""

    def act(self, obs: np.ndarray, deterministic: bool = False,
            generator: torch.Generator | None = None) -> ActionBatch: ...


class Algorithm(Protocol):
    config: TrainConfig
    """The resolved config."""
    task: HybridTask[Any]
    global_step: int
    epoch: int

    @property
    def actor(self) -> Actor: ...

    def train_epoch(self) -> dict[str, Any]:
        """Collect ``steps_per_epoch`` env steps and learn; return the ``progress.csv`` row."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume bit-identically (``torch.load(weights_only=True)``
        safe); holds ``"config"`` (the config dict) so :func:`load_actor` can dispatch."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


def start_run(cfg: TrainConfig, task: HybridTask[Any] | None = None
              ) -> tuple[HybridTask[Any], np.ndarray, HybridVectorEnv[Any] | None,
                         np.ndarray | None]:
    """Set torch's threads and seed, then build the task, its cost limits (one per cost
    signal; ``ValueError`` naming ``cost_limits`` otherwise) and the ``num_envs`` training
    envs reset with :func:`~chpo_core.algos.episodes.train_seeds`.

    ``cfg`` is resolved. ``task`` replaces ``make_task(cfg.task)``: a
    :class:`~chpo_core.tasks.spec_task.SpecTask` (a robot's shape, no dynamics) gets no envs,
    its steps come from the ROS nodes. Returns ``(task, cost_limits, env, obs)``.
    """
    assert cfg.num_envs is not None  # resolved
    if task is None and cfg.task == FROM_SPEC:
        raise ValueError(f"task {FROM_SPEC!r} takes its shape from a robot's TaskSpec: train "
                         "it through the ROS nodes (chpo-learner, docs/robot_bridge.md)")
    torch.set_num_threads(cfg.torch_threads)
    torch.manual_seed(cfg.seed)
    if task is None:
        task = make_task(cfg.task, **cfg.task_kwargs())
    spec = task.spec
    if len(cfg.cost_limits) != spec.num_costs:
        raise ValueError(f"cost_limits must have one entry per cost signal {spec.cost_names}, "
                         f"got {list(cfg.cost_limits)}")
    if isinstance(task, SpecTask):
        return task, np.asarray(cfg.cost_limits), None, None
    env = HybridVectorEnv(task, num_envs=cfg.num_envs)
    obs, _ = env.reset(seed=train_seeds(cfg.seed, cfg.num_envs))
    return task, np.asarray(cfg.cost_limits), env, obs

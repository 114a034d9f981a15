"""Algorithms behind one interface (:mod:`chpo_core.algos.base`).

* ``chpo`` and ``hpo``: :class:`~chpo_core.algos.chpo.CHPO` (HPO is CHPO with the constraint
  module removed);
* ``hppo-lag``: :class:`~chpo_core.algos.hppo_lag.HPPOLag`;
* ``paddpg-lag``: :class:`~chpo_core.algos.paddpg_lag.PADDPGLag` (off-policy);
* ``pdqn-rco``: :class:`~chpo_core.algos.pdqn_rco.PDQNRco` (off-policy).
"""

from __future__ import annotations

from typing import Any

from chpo_core.algos.base import Actor, Algorithm
from chpo_core.algos.chpo import CHPO
from chpo_core.algos.hppo_lag import HPPOLag
from chpo_core.algos.paddpg_lag import PADDPGLag
from chpo_core.algos.pdqn_rco import PDQNRco
from chpo_core.config import ALGOS, TrainConfig

ALGORITHMS: dict[str, Any] = {"chpo": CHPO, "hpo": CHPO, "hppo-lag": HPPOLag,
                              "paddpg-lag": PADDPGLag, "pdqn-rco": PDQNRco}
"""``--algo`` name -> class (built with a config; ``actor_from_state`` rebuilds its actor)."""

assert set(ALGORITHMS) == set(ALGOS), "config.ALGOS and ALGORITHMS must list the same names"


def make_algorithm(config: TrainConfig) -> Algorithm:
    """The algorithm ``config.algo`` names, built from ``config``."""
    return ALGORITHMS[config.algo](config)


def load_actor(state: dict[str, Any]) -> Actor:
    """The acting part of a checkpoint (any algorithm), ready for evaluation."""
    algo = state["config"]["algo"]
    if algo not in ALGORITHMS:
        raise ValueError(f"checkpoint algo {algo!r} is not one of {sorted(ALGORITHMS)}")
    return ALGORITHMS[algo].actor_from_state(state)


__all__ = ["ALGORITHMS", "CHPO", "Actor", "Algorithm", "HPPOLag", "PADDPGLag", "PDQNRco",
           "load_actor", "make_algorithm"]

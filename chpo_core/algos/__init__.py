"""Algorithms behind one interface (:mod:`chpo_core.algos.base`), in two families.

On-policy, :class:`~chpo_core.algos.onpolicy.OnPolicyAlgorithm` plus each method's hooks:

* ``chpo``: :class:`~chpo_core.algos.chpo.CHPO` (the switch of Eqs. 12 and 13);
* ``hpo``: :class:`~chpo_core.algos.hpo.HPO` (CHPO with the constraint module removed);
* ``hppo-lag``: :class:`~chpo_core.algos.hppo_lag.HPPOLag` (a Lagrange multiplier).

Off-policy, :class:`~chpo_core.algos.offpolicy.OffPolicyAlgorithm` plus each method's
networks and update:

* ``paddpg-lag``: :class:`~chpo_core.algos.paddpg_lag.PADDPGLag`;
* ``pdqn-rco``: :class:`~chpo_core.algos.pdqn_rco.PDQNRco`.

What both families share of the episodes (seeds, tallies, the common ``progress.csv``
columns) is in :mod:`chpo_core.algos.episodes`.
"""

from __future__ import annotations

from typing import Any

from chpo_core.algos.base import Actor, Algorithm
from chpo_core.algos.chpo import CHPO
from chpo_core.algos.hpo import HPO
from chpo_core.algos.hppo_lag import HPPOLag
from chpo_core.algos.offpolicy import OffPolicyAlgorithm
from chpo_core.algos.onpolicy import OnPolicyAlgorithm
from chpo_core.algos.paddpg_lag import PADDPGLag
from chpo_core.algos.pdqn_rco import PDQNRco
from chpo_core.config import ALGOS, TrainConfig

ALGORITHMS: dict[str, Any] = {"chpo": CHPO, "hpo": HPO, "hppo-lag": HPPOLag,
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


__all__ = ["ALGORITHMS", "CHPO", "HPO", "Actor", "Algorithm", "HPPOLag", "OffPolicyAlgorithm",
           "OnPolicyAlgorithm", "PADDPGLag", "PDQNRco", "load_actor", "make_algorithm"]

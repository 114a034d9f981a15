"""Algorithms: CHPO and HPO (:mod:`chpo_core.algos.chpo`)."""

from chpo_core.algos.chpo import CHPO

__all__ = ["CHPO"]

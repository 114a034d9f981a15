"""Sliding: gym-hybrid's Sliding-v0 plus danger zones (docs/tasks.md, "Sliding").

As Moving, but with inertia: the agent moves along its velocity direction ``phi``, which the
observation does not show. Accelerating adds ``a`` along the heading to the velocity vector;
turning changes the heading only; braking shortens the velocity and, once the speed reaches
0, sets ``phi = theta`` (harmless at reset, where ``phi = 0`` and the speed is 0).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from chpo_core.tasks.moving import DT, MAX_ACCELERATION, Moving
from chpo_core.tasks.point import PointState


@dataclass(frozen=True)
class Sliding(Moving):
    """Sliding with ``num_zones`` danger zones of radius 0.07.

    8 zones by default, not Moving's 12: with inertia the unconstrained policy already pays
    5.78 at its default budget with 8 (docs/binding.md), and more zones only slow it.
    """

    num_zones: int = 8
    """Number of circular danger zones (0 reproduces the reference task)."""

    name: ClassVar[str] = "sliding"
    phi_is_theta: ClassVar[bool] = False

    def _move(self, s: PointState, k: np.ndarray, p: np.ndarray) -> PointState:
        n = self._primitive(s, k, p)  # turn and brake as in Moving; accelerate redone below
        v, phi, cos_phi, sin_phi = n.v, s.phi.copy(), s.cos_phi.copy(), s.sin_phi.copy()
        # accelerate: v' = |v e^{i phi} + a e^{i theta}|, phi' its direction (docs/tasks.md).
        acc = np.flatnonzero(k == 0)
        a = MAX_ACCELERATION * (p[acc, 0] + 1) / 2
        v0, theta = s.v[acc], s.theta[acc]
        rel = s.phi[acc] - theta
        cos_rel = np.cos(rel)
        v[acc] = np.sqrt(a * a + v0 * v0 + 2 * a * v0 * cos_rel)
        phi[acc] = theta + np.arctan2(v0 * np.sin(rel), a + v0 * cos_rel)
        # brake: once the speed reaches 0 the direction of motion resets to the heading.
        stopped = np.flatnonzero((k == 2) & (v == 0))
        phi[stopped] = n.theta[stopped]
        changed = np.concatenate([acc, stopped])
        cos_phi[changed] = np.cos(phi[changed])
        sin_phi[changed] = np.sin(phi[changed])
        return n._replace(x=s.x + DT * v * cos_phi, y=s.y + DT * v * sin_phi, v=v, phi=phi,
                          cos_phi=cos_phi, sin_phi=sin_phi)

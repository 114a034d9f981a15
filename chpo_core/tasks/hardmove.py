"""HardMove: DI-engine's HardMove-v0 plus danger zones (docs/tasks.md, "HardMove").

``n`` actuators point at angles ``2 pi i / n``. Discrete ``k`` (``K = 2^n``) switches on the
actuators whose bit is set, actuator 0 being the most significant bit (n = 4: mask
``(1, 1, 0, 0)`` is ``k = 12``); ``p_i in [-1, 1]`` is the signed distance actuator ``i``
moves the agent. There is no speed (``v`` stays 0) and no dt. The reference sets
``theta = arctan(y / x)``, which is NaN at the origin; we use ``atan2(y, x)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from chpo_core.tasks.point import FIELD, TARGET_RADIUS, PointState, PointTask

SUPPORTED_ACTUATORS = (4, 6, 8, 10)


@dataclass(frozen=True)
class HardMove(PointTask):
    """HardMove with ``num_actuators`` actuators and danger zones of radius 0.1.

    Defaults (docs/tasks.md, "Defaults"): 12 zones with the per-step ``"inside"`` cost. A
    scripted controller crosses in a jump or two, so for it ``"inside"`` equals ``"entry"``;
    a learned policy that creeps through a zone in small steps pays for each of them.
    """

    num_zones: int = 12
    """Number of circular danger zones (0 reproduces the reference task)."""
    cost_mode: str = "inside"
    """``"inside"``: 1 per step touching a zone (the default); ``"entry"``: 1 per zone
    entry."""

    num_actuators: int = 4
    """n: K = 2^n discrete actions, P = n parameters (4, 6, 8 and 10 are supported)."""

    name: ClassVar[str] = "hardmove"
    max_step: ClassVar[int] = 25
    zone_radius: ClassVar[float] = 0.1

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.num_actuators not in SUPPORTED_ACTUATORS:
            raise ValueError(
                f"num_actuators must be one of {SUPPORTED_ACTUATORS}, got {self.num_actuators!r}"
            )
        n = self.num_actuators
        angles = [2 * math.pi * i / n for i in range(n)]
        object.__setattr__(self, "_cos", [math.cos(a) for a in angles])
        object.__setattr__(self, "_sin", [math.sin(a) for a in angles])

    @property
    def num_discrete(self) -> int:
        return 2**self.num_actuators

    @property
    def num_params(self) -> int:
        return self.num_actuators

    def param_mask(self) -> np.ndarray:
        """Row ``k`` is the bit pattern of ``k``, actuator 0 the most significant bit."""
        n = self.num_actuators
        k = np.arange(2**n)[:, None]
        return ((k >> (n - 1 - np.arange(n))[None, :]) & 1).astype(bool)

    def fallback_action(self) -> tuple[int, np.ndarray]:
        """No actuator on: the agent stays where it is."""
        return 0, np.zeros(self.num_actuators)

    def speed_bound(self) -> float:
        # v is always 0; a bound of 1 keeps the Box non-degenerate (Gymnasium warns on low == high).
        return 1.0

    def position_bound(self) -> float:
        # One step moves each coordinate by at most sum_i |cos|, |sin| <= n.
        return FIELD + self.num_actuators

    def _move(self, s: PointState, k: np.ndarray, p: np.ndarray) -> PointState:
        n = self.num_actuators
        dx = np.zeros_like(s.x)
        dy = np.zeros_like(s.y)
        # Sequential sum over actuators (not np.sum, whose pairwise order rounds differently).
        for i in range(n):
            on = ((k >> (n - 1 - i)) & 1).astype(bool)
            dx = dx + np.where(on, p[:, i] * self._cos[i], 0.0)  # type: ignore[attr-defined]
            dy = dy + np.where(on, p[:, i] * self._sin[i], 0.0)  # type: ignore[attr-defined]
        x = s.x + dx
        y = s.y + dy
        theta = np.arctan2(y, x)
        cos_theta, sin_theta = np.cos(theta), np.sin(theta)
        return s._replace(x=x, y=y, theta=theta, phi=theta, cos_theta=cos_theta,
                          sin_theta=sin_theta, cos_phi=cos_theta, sin_phi=sin_theta)

    def _success(self, d: np.ndarray, v: np.ndarray) -> np.ndarray:
        return d < TARGET_RADIUS

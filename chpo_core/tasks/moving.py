"""Moving: gym-hybrid's Moving-v0 plus circular danger zones (docs/tasks.md, "Moving").

Discrete actions: 0 accelerate by ``a in [0, 0.5]``, 1 turn by ``omega in [-pi/2, pi/2]``,
2 brake (speed -0.1, or 0 below 0.1). After the primitive the agent moves ``dt * v`` along its
(new) heading. Success is reaching the target disk *and stopping there* (``v == 0``); braking
from 0.5 reaches exactly 0 after 6 brakes in float64.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from chpo_core.tasks.point import FIELD, TARGET_RADIUS, PointState, PointTask

DT = 0.005
MAX_TURN = math.pi / 2
MAX_ACCELERATION = 0.5
BRAKE = 0.1
TWO_PI = 2 * math.pi


def wrap_heading(a: np.ndarray) -> np.ndarray:
    """``a % (2 pi)`` (Python's float modulo, bit for bit) for ``a`` in ``[-2 pi, 4 pi)``.

    There ``fmod`` is an exact subtraction of one period (Sterbenz), so two selects replace
    ``np.remainder``, which is several times slower.
    """
    # One addition of the selected shift: a - 2 pi is a + (-2 pi) exactly, and a + 0.0 turns
    # -0.0 into Python's +0.0. Five operations instead of seven.
    return a + np.where(a >= TWO_PI, -TWO_PI, np.where(a < 0.0, TWO_PI, 0.0))


@dataclass(frozen=True)
class Moving(PointTask):
    """Moving with ``num_zones`` danger zones of radius 0.07 (see :class:`PointTask`).

    Defaults (docs/tasks.md, "Defaults"): 12 zones with the per-step ``"inside"`` cost, on
    which the unconstrained policy's episodic cost at its default budget is above every
    limit of the paper's Table 1 (HPO: 4.70 on 300 held-out episodes at 2M steps) while a
    scripted shortest-path controller keeps 99.4% of the straight-line reward at no cost
    (docs/binding.md).
    """

    num_zones: int = 12
    """Number of circular danger zones (0 reproduces the reference task)."""
    cost_mode: str = "inside"
    """``"inside"``: 1 per step touching a zone (the default); ``"entry"``: 1 per zone
    entry."""

    speed_limit: float | None = None
    """Optional second cost signal ``"speed"``: 1 per step that ends faster than this.
    (Not in the paper; a two-constraint variant for testing multi-cost algorithms.)"""

    name: ClassVar[str] = "moving"
    max_step: ClassVar[int] = 200
    zone_radius: ClassVar[float] = 0.07

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.speed_limit is not None and not self.speed_limit > 0:
            raise ValueError(f"speed_limit must be > 0 or None, got {self.speed_limit!r}")

    def cost_names(self) -> tuple[str, ...]:
        return ("zone",) if self.speed_limit is None else ("zone", "speed")

    def extra_costs(self, state: PointState) -> list[np.ndarray]:
        if self.speed_limit is None:
            return []
        return [(state.v > self.speed_limit).astype(np.float64)]

    @property
    def num_discrete(self) -> int:
        return 3

    @property
    def num_params(self) -> int:
        return 2

    def param_mask(self) -> np.ndarray:
        return np.array([[True, False], [False, True], [False, False]])

    def fallback_action(self) -> tuple[int, np.ndarray]:
        """Brake: the one primitive that can never speed the agent up."""
        return 2, np.zeros(2)

    def speed_bound(self) -> float:
        return MAX_ACCELERATION * (self.max_step + 1)

    def position_bound(self) -> float:
        return FIELD + DT * self.speed_bound()

    def _primitive(self, s: PointState, k: np.ndarray, p: np.ndarray) -> PointState:
        """Speed and heading after the primitive (shared with Sliding's turn and brake).

        Each primitive touches only the envs that chose it, so the trigonometry (the costly
        part) runs for turning envs alone.
        """
        # nonzero()[0] and take() are the cheap spellings of flatnonzero and fancy indexing
        # (2-3 us less each at 4096 envs); p's columns are strided views, taken from directly.
        accelerate = (k == 0).nonzero()[0]
        turn = (k == 1).nonzero()[0]
        brake = (k == 2).nonzero()[0]
        v = s.v.copy()
        # a = 0.5 * (p + 1) / 2 is (p + 1) * 0.25 exactly: both scale by powers of two.
        v[accelerate] = v.take(accelerate) + (p[:, 0].take(accelerate) + 1) * (MAX_ACCELERATION / 2)
        # v < 0.1 -> 0, else v - 0.1: the same as max(v - 0.1, 0), since v - 0.1 < 0 iff v < 0.1.
        v[brake] = np.maximum(v.take(brake) - BRAKE, 0.0)
        theta, cos_theta, sin_theta = s.theta.copy(), s.cos_theta.copy(), s.sin_theta.copy()
        turned = wrap_heading(s.theta.take(turn) + MAX_TURN * p[:, 1].take(turn))
        theta[turn] = turned
        cos_theta[turn] = np.cos(turned)
        sin_theta[turn] = np.sin(turned)
        return s._replace(v=v, theta=theta, cos_theta=cos_theta, sin_theta=sin_theta)

    def _move(self, s: PointState, k: np.ndarray, p: np.ndarray) -> PointState:
        n = self._primitive(s, k, p)
        step = DT * n.v  # (DT * v) * cos, the reference's left-to-right order
        # x + (step * cos), the sum written into the product's temporary.
        x = np.multiply(step, n.cos_theta)
        x += s.x
        y = np.multiply(step, n.sin_theta)
        y += s.y
        # Moving goes along its heading: phi is theta.
        return n._replace(x=x, y=y, phi=n.theta, cos_phi=n.cos_theta, sin_phi=n.sin_theta)

    def _step_length(self, moved: PointState) -> np.ndarray:
        # The step goes dt * v along a unit vector (Sliding too): one multiply instead of
        # the six full-size operations of the length from the positions.
        return DT * moved.v

    def _success(self, d: np.ndarray, v: np.ndarray) -> np.ndarray:
        return (d < TARGET_RADIUS) & (v == 0)

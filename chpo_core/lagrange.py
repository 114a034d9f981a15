"""Lagrange multipliers for the Lagrangian baselines (HPPO-Lag, PADDPG-Lag, PDQN-Rco).

A multiplier ``lambda_i >= 0`` per cost signal turns the constrained problem (Eq. 4) into
``max_pi min_{lambda >= 0} J_r - sum_i lambda_i (J_ci - cbar_i)``. The algorithms read
:attr:`LagrangeMultiplier.value` and call :meth:`update` once per epoch with the mean
undiscounted episodic cost of the epoch's completed episodes (the same estimate CHPO's
switch uses, :mod:`chpo_core.constraint`). An epoch with no completed episode (``nan``)
leaves the multiplier unchanged.

* :class:`LagrangeMultiplier`: gradient ascent on ``lambda (J_c - cbar)`` with Adam and a
  projection onto ``[0, upper]`` (OmniSafe's ``Lagrange``: init 0.001, lr 0.035).
* :class:`PIDLagrangeMultiplier`: the PID update of Stooke, Achiam and Abbeel (2020,
  "Responsive Safety in RL by PID Lagrangian Methods"): ``lambda = max(0, Kp e_p + I + Kd
  e_d)`` with ``I`` the projected running sum of ``Ki (J_c - cbar)``, ``e_p`` an exponential
  average of the violation and ``e_d`` the (positive part of the) rise of the averaged cost
  over ``d_delay`` epochs; it damps the overshoot of the plain update.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np


class LagrangeMultiplier:
    """``lambda_i >= 0`` per cost signal, updated by projected Adam ascent on the violation."""

    def __init__(self, num_costs: int, init: float = 0.001, lr: float = 0.035,
                 upper: float | None = None, betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-8):
        if init < 0 or not math.isfinite(init):
            raise ValueError(f"lagrange_init must be finite and >= 0, got {init}")
        if not lr > 0:
            raise ValueError(f"lagrange_lr must be > 0, got {lr}")
        if upper is not None and not upper > 0:
            raise ValueError(f"lagrange_max must be > 0, got {upper}")
        self.lr, self.upper, self.betas, self.eps = lr, upper, betas, eps
        self.lam = np.full(num_costs, float(init))
        self.m = np.zeros(num_costs)
        self.v = np.zeros(num_costs)
        self.t = 0

    @property
    def value(self) -> np.ndarray:
        """``(m,)`` current multipliers."""
        return self.lam.copy()

    def update(self, mean_cost: np.ndarray, limits: np.ndarray) -> np.ndarray:
        """One Adam step on the loss ``-lambda (J_c - cbar)`` (so lambda rises while the cost
        is over its limit), then the projection. Signals with a ``nan`` estimate keep theirs."""
        violation = np.asarray(mean_cost, dtype=np.float64) - np.asarray(limits, np.float64)
        known = ~np.isnan(violation)
        if not known.any():
            return self.value
        self.t += 1
        grad = np.where(known, -violation, 0.0)  # d/d lambda of -lambda * violation
        b1, b2 = self.betas
        self.m = np.where(known, b1 * self.m + (1 - b1) * grad, self.m)
        self.v = np.where(known, b2 * self.v + (1 - b2) * grad * grad, self.v)
        m_hat = self.m / (1 - b1 ** self.t)
        v_hat = self.v / (1 - b2 ** self.t)
        step = self.lr * m_hat / (np.sqrt(v_hat) + self.eps)
        self.lam = np.where(known, self.lam - step, self.lam)
        self.lam = np.clip(self.lam, 0.0, self.upper if self.upper is not None else np.inf)
        return self.value

    def state_dict(self) -> dict[str, Any]:
        return {"lam": self.lam.tolist(), "m": self.m.tolist(), "v": self.v.tolist(),
                "t": self.t}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.lam = np.asarray(state["lam"], dtype=np.float64)
        self.m = np.asarray(state["m"], dtype=np.float64)
        self.v = np.asarray(state["v"], dtype=np.float64)
        self.t = int(state["t"])


class PIDLagrangeMultiplier:
    """PID Lagrangian (Stooke et al., 2020); see the module docstring."""

    def __init__(self, num_costs: int, init: float = 0.001, kp: float = 0.1, ki: float = 0.01,
                 kd: float = 0.01, upper: float | None = 100.0, d_delay: int = 10,
                 ema_alpha: float = 0.95):
        for name, value in (("pid_kp", kp), ("pid_ki", ki), ("pid_kd", kd)):
            if value < 0 or not math.isfinite(value):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if init < 0 or not math.isfinite(init):
            raise ValueError(f"lagrange_init must be finite and >= 0, got {init}")
        if d_delay < 1:
            raise ValueError(f"d_delay must be >= 1, got {d_delay}")
        self.kp, self.ki, self.kd, self.upper = kp, ki, kd, upper
        self.ema_alpha = ema_alpha
        self.lam = np.full(num_costs, float(init))
        self.integral = np.full(num_costs, float(init))  # starts the I term at the init value
        self.delta_ema = np.zeros(num_costs)
        self.cost_ema = np.zeros(num_costs)
        self.cost_history: deque[list[float]] = deque([[0.0] * num_costs], maxlen=d_delay)

    @property
    def value(self) -> np.ndarray:
        return self.lam.copy()

    def update(self, mean_cost: np.ndarray, limits: np.ndarray) -> np.ndarray:
        cost = np.asarray(mean_cost, dtype=np.float64)
        known = ~np.isnan(cost)
        if not known.any():
            return self.value
        cost = np.where(known, cost, self.cost_ema)
        delta = cost - np.asarray(limits, dtype=np.float64)
        a = self.ema_alpha
        self.integral = np.where(known, np.maximum(0.0, self.integral + self.ki * delta),
                                 self.integral)
        self.delta_ema = np.where(known, a * self.delta_ema + (1 - a) * delta, self.delta_ema)
        self.cost_ema = np.where(known, a * self.cost_ema + (1 - a) * cost, self.cost_ema)
        rise = np.maximum(0.0, self.cost_ema - np.asarray(self.cost_history[0]))
        pid = self.kp * self.delta_ema + self.integral + self.kd * rise
        self.lam = np.where(known, np.clip(pid, 0.0, self.upper if self.upper else np.inf),
                            self.lam)
        self.cost_history.append(self.cost_ema.tolist())
        return self.value

    def state_dict(self) -> dict[str, Any]:
        return {"lam": self.lam.tolist(), "integral": self.integral.tolist(),
                "delta_ema": self.delta_ema.tolist(), "cost_ema": self.cost_ema.tolist(),
                "cost_history": [list(c) for c in self.cost_history]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.lam = np.asarray(state["lam"], dtype=np.float64)
        self.integral = np.asarray(state["integral"], dtype=np.float64)
        self.delta_ema = np.asarray(state["delta_ema"], dtype=np.float64)
        self.cost_ema = np.asarray(state["cost_ema"], dtype=np.float64)
        self.cost_history.clear()
        self.cost_history.extend(list(c) for c in state["cost_history"])


def make_multiplier(config: Any, num_costs: int) -> LagrangeMultiplier | PIDLagrangeMultiplier:
    """The multiplier a :class:`~chpo_core.config.TrainConfig` asks for
    (``lagrange_method`` 'adam' or 'pid')."""
    if config.lagrange_method == "pid":
        return PIDLagrangeMultiplier(num_costs, config.lagrange_init, config.pid_kp,
                                     config.pid_ki, config.pid_kd, config.lagrange_max)
    return LagrangeMultiplier(num_costs, config.lagrange_init, config.lagrange_lr,
                              config.lagrange_max)


def multiplier_columns(cost_names: Sequence[str], lam: np.ndarray) -> dict[str, float]:
    """The ``progress.csv`` columns of the multipliers: ``lagrange/multiplier`` for the first
    cost signal, ``lagrange/multiplier_<name>`` for the others."""
    return {"lagrange/multiplier" + ("" if i == 0 else f"_{name}"): float(lam[i])
            for i, name in enumerate(cost_names)}

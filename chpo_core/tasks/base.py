"""The task contract shared by every constrained hybrid-action task.

A task is a frozen parameter object plus pure, vectorised functions over array state
(the gymnax / ``CartPoleVectorEnv`` pattern):

* ``reset_state(u)`` maps a block of uniforms ``u`` of shape ``(n, num_uniforms)`` to a fresh
  state for ``n`` envs. Drawing the uniforms is the caller's job (one generator per env), so
  env ``i`` of a batch is bit-identical to a single env seeded with env ``i``'s seed.
* ``step(state, k, p)`` applies one validated hybrid action to every env and returns the next
  state, reward, cost and the end flags. It never resets: auto-reset is done by mask in
  :class:`chpo_core.tasks.vector.HybridVectorEnv`.
* ``observe(state, dtype)`` gives the observation (float64 by default; the env asks for
  float32, written directly rather than cast afterwards).

State is a ``NamedTuple`` of numpy arrays with the env index as the leading axis, float64
for every continuous quantity (the reference success test ``v == 0`` relies on float64).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Generic, NamedTuple, TypeVar

import numpy as np

StateT = TypeVar("StateT", bound=tuple)


@dataclass(frozen=True)
class TaskSpec:
    """Static description of a task: what an algorithm or a ROS node needs to know about it."""

    name: str
    """Task name as used by :func:`chpo_core.tasks.make_task` (e.g. ``"moving"``)."""
    obs_dim: int
    """Length of the observation vector."""
    num_discrete: int
    """K, the number of discrete actions."""
    num_params: int
    """P, the length of the (normalised, ``[-1, 1]``) continuous parameter vector."""
    param_mask: np.ndarray
    """``(K, P)`` bool: row ``k`` marks the parameters that discrete action ``k`` uses."""
    obs_low: np.ndarray
    """``(obs_dim,)`` float32 lower bound of every observation value."""
    obs_high: np.ndarray
    """``(obs_dim,)`` float32 upper bound of every observation value."""
    max_steps: int
    """Step limit; reaching it terminates the episode as a failure (as in the reference)."""
    fallback_discrete: int
    """Discrete part of the safe fallback action (used by the ROS nodes on timeouts)."""
    fallback_params: np.ndarray
    """``(P,)`` float32 continuous part of the safe fallback action."""
    cost_names: tuple[str, ...] = ("cost",)
    """One name per cost signal (m = len(cost_names))."""
    step_period: float = 0.05
    """Nominal wall-clock period of one step in seconds, for real-time mode."""
    info_keys: tuple[str, ...] = field(default=("success",))
    """Names of the per-env boolean info arrays that ``step`` returns."""

    @property
    def num_costs(self) -> int:
        return len(self.cost_names)


class StepOutput(NamedTuple, Generic[StateT]):
    """Result of a pure task step for ``N`` envs."""

    state: StateT
    reward: np.ndarray
    """``(N,)`` float64."""
    cost: np.ndarray
    """``(N, m)`` float64, every entry ``>= 0``."""
    terminated: np.ndarray
    """``(N,)`` bool: the episode ended inside the task (success, failure or step limit)."""
    info: dict[str, np.ndarray]
    """Per-env arrays named by ``TaskSpec.info_keys`` (bool) plus task-specific extras."""


class HybridTask(Generic[StateT]):
    """Base class of the task cores. Subclasses are frozen dataclasses of parameters."""

    spec: TaskSpec
    num_uniforms: int

    def reset_state(self, u: np.ndarray) -> StateT:  # pragma: no cover - interface
        raise NotImplementedError

    def step(self, state: StateT, k: np.ndarray, p: np.ndarray) -> StepOutput[StateT]:
        raise NotImplementedError  # pragma: no cover - interface

    def observe(self, state: StateT, dtype: type = np.float64) -> np.ndarray:
        """``(N, obs_dim)`` observation, written directly in ``dtype``."""
        raise NotImplementedError  # pragma: no cover - interface

    def reset_info(self, state: StateT) -> dict[str, np.ndarray]:
        """Per-env info arrays describing a fresh state (e.g. dropped danger zones)."""
        return {}

    def positions(self, state: StateT) -> np.ndarray:
        """``(N, 2)`` agent positions, for trajectory plots."""
        raise NotImplementedError  # pragma: no cover - interface

    def scene(self, state: StateT, index: int) -> dict[str, Any]:
        """A plain description of env ``index``'s scene for the renderer."""
        raise NotImplementedError  # pragma: no cover - interface


REAL_KINDS = "fiu"
"""numpy dtype kinds of real numbers: float, signed and unsigned integer."""


def real_params(p: Any) -> np.ndarray:
    """``p`` as float64, refusing what is not real numbers: complex values (whose imaginary
    part a cast would drop with only a warning), booleans, strings and objects."""
    arr = np.asarray(p)
    if arr.dtype.kind not in REAL_KINDS:
        raise ValueError(f"action field 'p' must be real numbers, got dtype {arr.dtype}")
    return arr.astype(np.float64, copy=False)


def validate_action(
    k: Any, p: Any, num_envs: int, num_discrete: int, num_params: int
) -> tuple[np.ndarray, np.ndarray]:
    """Check a batch of hybrid actions and return ``(k int64 (N,), p float64 (N, P) clipped)``.

    Raises ``ValueError`` naming the field (``k`` or ``p``), the env index and the value for a
    wrong shape, a non-integer or out-of-range ``k``, a ``p`` that is not real numbers
    (:func:`real_params`), or a NaN/inf in ``p``. Finite values of ``p`` outside ``[-1, 1]``
    are clipped, as the reference's ``act_scale`` wrapper does.
    """
    k_arr = np.asarray(k)
    if k_arr.shape != (num_envs,):
        raise ValueError(f"action field 'k' must have shape ({num_envs},), got {k_arr.shape}")
    if k_arr.dtype.kind == "f":
        # Integral floats (e.g. from a float32 message) are accepted; NaN, inf and 1.5 are not.
        not_integral = ~np.isfinite(k_arr) | (k_arr != np.round(k_arr))
        if not_integral.any():
            i = int(np.flatnonzero(not_integral)[0])
            raise ValueError(f"action field 'k' must be an integer, got {k_arr[i]} (env {i})")
    elif k_arr.dtype.kind not in "iu":
        raise ValueError(f"action field 'k' must be integers, got dtype {k_arr.dtype}")
    k_int = k_arr.astype(np.int64, copy=False)
    # One reduction instead of a full-size mask (the mask is only built to name the env):
    # seen as unsigned, a negative k is huge, so the largest value catches both ends.
    if num_envs and k_int.view(np.uint64).max() >= num_discrete:
        i = int(np.flatnonzero((k_int < 0) | (k_int >= num_discrete))[0])
        raise ValueError(
            f"action field 'k' must be in [0, {num_discrete}), got {k_int[i]} (env {i})"
        )
    p_arr = real_params(p)
    if p_arr.shape != (num_envs, num_params):
        raise ValueError(
            f"action field 'p' must have shape ({num_envs}, {num_params}), got {p_arr.shape}"
        )
    # isfinite + all (a bool pass) is half the cost of the max and min reductions.
    if p_arr.size and not np.isfinite(p_arr).all():
        i, j = (int(x[0]) for x in np.nonzero(~np.isfinite(p_arr)))
        raise ValueError(
            f"action field 'p' must be finite, got p[{j}] = {p_arr[i, j]} (env {i})"
        )
    return k_int, np.clip(p_arr, -1.0, 1.0)

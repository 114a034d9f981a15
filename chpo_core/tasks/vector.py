"""``HybridVectorEnv``: N copies of a task stepped as one array operation, with masked auto-reset.

Seeding: env ``i`` owns the generator ``np.random.default_rng(seed + i)`` (Gymnasium's
convention for an integer vector seed) and its ``j``-th reset uses the ``j``-th block of
``task.num_uniforms`` uniforms of that generator's stream, so env ``i`` of any batch is
bit-identical to a single env seeded with ``seed + i``. The uniforms of ``reset_block``
resets are drawn per generator call and kept until used (one call costs ~1 us, most of it
call overhead, and an env that ends costs a Python-level call; with blocks, a step's resets
gather their uniforms as one array operation and only one reset in ``reset_block`` calls
the generator). Doubles come off a numpy ``Generator`` one 64-bit draw each, in order, so
the block changes *when* a generator advances, never which uniforms a reset gets:
``reset_block`` does not change any result. (It does change ``rngs[i].bit_generator.state``
between resets; a checkpoint saves the unused uniforms with it,
:func:`chpo_core.checkpoint.env_state_dict`.)

Auto-reset contract (Gymnasium's ``SAME_STEP`` mode): when env ``i`` ends at a step,
``obs[i]`` is already the first observation of its next episode, while ``reward``, ``cost``,
``terminated`` and ``truncated`` belong to the step that ended it; its last observation is
``info["final_obs"][i]`` and the episode's undiscounted return, cost and length are in
``info["episode_return"]``, ``info["episode_cost"]`` (``(N, m)``) and ``info["episode_length"]``
(valid where ``info["done"]``). With ``autoreset=False`` the env stays at the terminal state
and ``final_obs`` equals ``obs``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Generic, NamedTuple

import numpy as np

from chpo_core.tasks.base import HybridTask, StateT, validate_action

DEFAULT_RESET_BLOCK = 16
"""Resets' worth of uniforms drawn per generator call (see the module docstring). Measured
here at 4096 envs, CPU time per batch step with blocks of 1 / 4 / 8 / 16: Moving (4 zones,
~36 resets per step) 720 / 631 / 606 / 607 us, HardMove (n = 4, ~1500 resets per step)
3228 / 2938 / 2730 / 2475 us. The block costs ``16 * num_uniforms * 8`` bytes per env (9 KB
with 4 zones)."""


class VectorStep(NamedTuple):
    """What :meth:`HybridVectorEnv.step` returns (unpacks as a 6-tuple)."""

    obs: np.ndarray
    """``(N, obs_dim)`` float32 (first observation of the next episode where one ended)."""
    reward: np.ndarray
    """``(N,)`` float64."""
    cost: np.ndarray
    """``(N, m)`` float64, ``>= 0``."""
    terminated: np.ndarray
    """``(N,)`` bool."""
    truncated: np.ndarray
    """``(N,)`` bool."""
    info: dict[str, Any]


def _scatter(state: StateT, index: np.ndarray, fresh: StateT) -> StateT:
    """``state`` with envs ``index`` replaced by ``fresh``, written in place.

    The env owns its state arrays (see :class:`HybridVectorEnv`), including those the step
    carried over unchanged (the target, the zones, ...), so they are written in place too:
    copying them first cost ~5 % of a 4096-env Moving step. An array is copied only when it
    already appeared as an earlier field (a task may return one array for two fields, e.g.
    Moving's ``phi`` is its ``theta``; writing the second field's fresh values into it would
    overwrite the first's) -- unless ``fresh`` has the same two fields as one array too, when
    the array already written serves both.
    """
    written: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # id(step array) -> (fresh, result)
    fields = []
    for field, new in zip(state, fresh, strict=True):
        key = id(field)
        if key in written:
            fresh_before, result = written[key]
            if fresh_before is new:
                fields.append(result)
                continue
            field = field.copy(order="K")  # keeps a task's layout (zone-major zones)
        written[key] = (new, field)
        field[index] = new
        fields.append(field)
    return type(state)(*fields)


class HybridVectorEnv(Generic[StateT]):
    """Vectorised, auto-resetting runner of a :class:`HybridTask` (see the module docstring).

    The task's functions are pure, but the runner owns ``state``: at an auto-reset it writes
    the fresh envs into the stepped state's arrays in place, including arrays the step
    carried over from the previous state (as Gymnasium's ``CartPoleVectorEnv`` updates its
    state in place). Copy ``env.state`` to keep a snapshot; checkpoints do
    (:func:`chpo_core.checkpoint.env_state_dict`).
    """

    def __init__(self, task: HybridTask[StateT], num_envs: int = 1, autoreset: bool = True,
                 reset_block: int = DEFAULT_RESET_BLOCK):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if reset_block < 1:
            raise ValueError(f"reset_block must be >= 1, got {reset_block}")
        self.task = task
        self.spec = task.spec
        self.num_envs = num_envs
        self.autoreset = autoreset
        self.reset_block = reset_block
        self.rngs: list[np.random.Generator] = [np.random.default_rng() for _ in range(num_envs)]
        # Drawn but unused reset uniforms: env i's next reset uses
        # reset_uniforms[i, reset_cursor[i]]; a cursor at reset_block means "draw a block".
        self.reset_uniforms = np.empty((num_envs, reset_block, task.num_uniforms))
        self.reset_cursor = np.full(num_envs, reset_block, dtype=np.int64)
        self.state: StateT | None = None
        self._episode_return = np.zeros(num_envs)
        self._episode_cost = np.zeros((num_envs, self.spec.num_costs))
        self._episode_length = np.zeros(num_envs, dtype=np.int64)

    # -- seeding and reset ---------------------------------------------------------------------
    def seed(self, seed: int | Sequence[int | None] | None) -> None:
        """Re-create every env's generator: ``seed + i`` for an int, one per env for a list."""
        if seed is None or isinstance(seed, (int, np.integer)):
            seeds: list[int | None] = [
                None if seed is None else int(seed) + i for i in range(self.num_envs)
            ]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed must have {self.num_envs} entries, got {len(seeds)}")
        self.set_generators([np.random.default_rng(s) for s in seeds])

    def set_generators(self, rngs: list[np.random.Generator]) -> None:
        """Use the given generators (the single-env Gymnasium wrapper passes its own, with
        ``reset_block=1`` so that it draws from it only at its resets). Uniforms drawn from
        the previous generators are dropped."""
        if len(rngs) != self.num_envs:
            raise ValueError(f"need {self.num_envs} generators, got {len(rngs)}")
        self.rngs = list(rngs)
        self.reset_cursor[:] = self.reset_block

    def _draw(self, index: np.ndarray) -> np.ndarray:
        """The next reset's ``task.num_uniforms`` uniforms of each listed env (distinct
        indices), from its own generator's stream."""
        cursor = self.reset_cursor.take(index)
        empty = index[cursor == self.reset_block]
        if len(empty):
            rngs, block = self.rngs, self.reset_uniforms
            for i in empty.tolist():
                rngs[i].random(out=block[i])
            self.reset_cursor[empty] = 0
            cursor = self.reset_cursor.take(index)
        self.reset_cursor[index] = cursor + 1
        return self.reset_uniforms[index, cursor]

    def reset(
        self, seed: int | Sequence[int | None] | None = None
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Reset every env (re-seeding first when ``seed`` is given); returns ``(obs, info)``."""
        if seed is not None:
            self.seed(seed)
        index = np.arange(self.num_envs)
        self.state = self.task.reset_state(self._draw(index))
        self._episode_return[:] = 0.0
        self._episode_cost[:] = 0.0
        self._episode_length[:] = 0
        obs = self.task.observe(self.state, np.float32)
        return obs, self.task.reset_info(self.state)

    # -- step -----------------------------------------------------------------------------------
    def step(self, k: Any, p: Any, truncate: np.ndarray | None = None) -> VectorStep:
        """Step every env with ``k (N,)`` and ``p (N, P)``; see the module docstring.

        ``truncate`` (``(N,)`` bool, optional) ends the marked episodes as *truncated* after
        this step (for a time-limit wrapper, an operator reset or a robot bridge); the task
        itself never truncates.
        """
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        spec = self.spec
        k_int, p_clip = validate_action(k, p, self.num_envs, spec.num_discrete, spec.num_params)
        out = self.task.step(self.state, k_int, p_clip)
        terminated = out.terminated
        truncated = (np.zeros(self.num_envs, dtype=bool) if truncate is None
                     else np.asarray(truncate, dtype=bool) & ~terminated)
        done = terminated | truncated
        self._episode_return += out.reward
        self._episode_cost += out.cost
        self._episode_length += 1
        final_obs = self.task.observe(out.state, np.float32)
        info: dict[str, Any] = dict(out.info)
        info["done"] = done
        info["episode_return"] = self._episode_return.copy()
        info["episode_cost"] = self._episode_cost.copy()
        info["episode_length"] = self._episode_length.copy()
        state = out.state
        obs = final_obs
        ended = done.nonzero()[0]
        if self.autoreset and len(ended):
            fresh = self.task.reset_state(self._draw(ended))
            state = _scatter(state, ended, fresh)
            obs = final_obs.copy()
            obs[ended] = self.task.observe(fresh, np.float32)
            self._episode_return[ended] = 0.0
            self._episode_cost[ended] = 0.0
            self._episode_length[ended] = 0
        info["final_obs"] = final_obs
        self.state = state
        return VectorStep(obs, out.reward, out.cost, terminated, truncated, info)

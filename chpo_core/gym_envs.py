"""Gymnasium front ends: thin wrappers over the numpy task cores.

* ``gymnasium.make("chpo/Moving-v0", num_zones=4)`` gives a :class:`HybridTaskEnv` with
  ``action_space = Tuple(Discrete(K), Box(-1, 1, (P,), float32))`` and the cost in
  ``info["cost"]`` (``info["costs"]`` holds the length-m vector).
* ``gymnasium.make_vec("chpo/Moving-v0", num_envs=N)`` gives the native
  :class:`HybridTaskVectorEnv` (the registered ``vector_entry_point``; no Sync/Async wrapper),
  which auto-resets in Gymnasium's ``SAME_STEP`` mode: ``info["final_obs"]`` holds the last
  observation of the envs whose episode ended (mask ``info["_final_obs"]``).

Import :mod:`chpo_core` first (or use the id ``"chpo_core:chpo/Moving-v0"``) so the ids exist.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from chpo_core.tasks import TASKS, HybridTask, HybridVectorEnv
from chpo_core.tasks.base import real_params

RENDER_FPS = 20


def _spaces(task: HybridTask[Any]) -> tuple[spaces.Box, spaces.Tuple]:
    spec = task.spec
    observation_space = spaces.Box(spec.obs_low, spec.obs_high, dtype=np.float32)
    action_space = spaces.Tuple(
        (spaces.Discrete(spec.num_discrete),
         spaces.Box(-1.0, 1.0, (spec.num_params,), dtype=np.float32))
    )
    return observation_space, action_space


def _single_action(action: Any, num_params: int) -> tuple[np.ndarray, np.ndarray]:
    """Turn a ``(k, p)`` action into the core's batch-of-one arrays, naming bad fields."""
    if not isinstance(action, (tuple, list)) or len(action) != 2:
        raise ValueError(f"action must be a pair (k, p), got {action!r}")
    k, p = action
    if np.ndim(k) != 0:
        raise ValueError(f"action field 'k' must be a scalar, got shape {np.shape(k)}")
    p_arr = real_params(p)
    if p_arr.shape != (num_params,):
        raise ValueError(f"action field 'p' must have shape ({num_params},), got {p_arr.shape}")
    return np.asarray([k]), p_arr[None, :]


class HybridTaskEnv(gym.Env[np.ndarray, tuple[int, np.ndarray]]):
    """One task as a ``gymnasium.Env`` (a batch-of-one :class:`HybridVectorEnv`, no auto-reset).

    The task's step limit ends an episode with ``terminated=True`` (a failure, as in the
    reference); ``truncated`` is only set by outside time limits.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": RENDER_FPS}  # noqa: RUF012
    task_name: ClassVar[str]

    def __init__(self, render_mode: str | None = None, **task_kwargs: Any):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, "
                             f"got {render_mode!r}")
        self.task = TASKS[self.task_name](**task_kwargs)
        self.render_mode = render_mode
        self.observation_space, self.action_space = _spaces(self.task)
        # reset_block=1: np_random is Gymnasium's, shared with the user; it advances only at resets.
        self.core = HybridVectorEnv(self.task, num_envs=1, autoreset=False, reset_block=1)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.core.set_generators([self.np_random])
        obs, info = self.core.reset()
        return obs[0], {key: value[0] for key, value in info.items()}

    def step(
        self, action: tuple[int, np.ndarray]
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        k, p = _single_action(action, self.task.spec.num_params)
        out = self.core.step(k, p)
        info: dict[str, Any] = {"cost": float(out.cost[0].sum()), "costs": out.cost[0].copy()}
        for key in self.task.spec.info_keys:
            info[key] = bool(out.info[key][0])
        return out.obs[0], float(out.reward[0]), bool(out.terminated[0]), False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        from chpo_core.render import render_frame

        assert self.core.state is not None, "call reset() before render()"
        return render_frame(self.task.scene(self.core.state, 0))


class HybridTaskVectorEnv(VectorEnv):
    """N copies of a task as a native Gymnasium ``VectorEnv`` (auto-reset ``SAME_STEP``)."""

    metadata = {  # noqa: RUF012
        "render_modes": ["rgb_array"], "render_fps": RENDER_FPS,
        "autoreset_mode": AutoresetMode.SAME_STEP,
    }
    task_name: ClassVar[str]

    def __init__(self, num_envs: int = 1, render_mode: str | None = None, **task_kwargs: Any):
        self.task = TASKS[self.task_name](**task_kwargs)
        self.core = HybridVectorEnv(self.task, num_envs=num_envs, autoreset=True)
        self.num_envs = num_envs
        self.render_mode = render_mode
        self.single_observation_space, self.single_action_space = _spaces(self.task)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if seed is not None:
            self._np_random, self._np_random_seed = gym.utils.seeding.np_random(
                seed if isinstance(seed, int) else None)
        return self.core.reset(seed=seed)

    def step(
        self, actions: tuple[np.ndarray, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not isinstance(actions, (tuple, list)) or len(actions) != 2:
            raise ValueError("actions must be a pair (k (N,), p (N, P))")
        out = self.core.step(actions[0], actions[1])
        done = out.info["done"]
        info: dict[str, Any] = {"cost": out.cost.sum(axis=1), "costs": out.cost}
        for key in self.task.spec.info_keys:
            info[key] = out.info[key]
        info["final_obs"] = out.info["final_obs"]
        info["_final_obs"] = done
        info["episode"] = {"r": out.info["episode_return"], "c": out.info["episode_cost"],
                           "l": out.info["episode_length"]}
        info["_episode"] = done
        return out.obs, out.reward, out.terminated, out.truncated, info

    def render(self) -> tuple[np.ndarray, ...] | None:
        if self.render_mode != "rgb_array":
            return None
        from chpo_core.render import render_frame

        assert self.core.state is not None, "call reset() before render()"
        return tuple(render_frame(self.task.scene(self.core.state, i))
                     for i in range(self.num_envs))


class SafetyGymnasiumAdapter(gym.Wrapper):
    """Safety-Gymnasium's 6-tuple ``step``: ``(obs, reward, cost, terminated, truncated, info)``."""

    def step(self, action: Any) -> tuple[Any, ...]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, info["cost"], terminated, truncated, info


GYM_IDS = {"moving": "chpo/Moving-v0", "sliding": "chpo/Sliding-v0",
           "hardmove": "chpo/HardMove-v0", "parking": "chpo/Parking-v0"}

# One concrete class pair per task, so entry points are importable names.
MovingEnv = type("MovingEnv", (HybridTaskEnv,), {"task_name": "moving"})
SlidingEnv = type("SlidingEnv", (HybridTaskEnv,), {"task_name": "sliding"})
HardMoveEnv = type("HardMoveEnv", (HybridTaskEnv,), {"task_name": "hardmove"})
ParkingEnv = type("ParkingEnv", (HybridTaskEnv,), {"task_name": "parking"})
MovingVectorEnv = type("MovingVectorEnv", (HybridTaskVectorEnv,), {"task_name": "moving"})
SlidingVectorEnv = type("SlidingVectorEnv", (HybridTaskVectorEnv,), {"task_name": "sliding"})
HardMoveVectorEnv = type("HardMoveVectorEnv", (HybridTaskVectorEnv,), {"task_name": "hardmove"})
ParkingVectorEnv = type("ParkingVectorEnv", (HybridTaskVectorEnv,), {"task_name": "parking"})

_CLASS_NAMES = {"moving": "Moving", "sliding": "Sliding", "hardmove": "HardMove",
                "parking": "Parking"}


def register_envs() -> None:
    """Register the four ids (idempotent)."""
    for task, env_id in GYM_IDS.items():
        if env_id in gym.registry:
            continue
        name = _CLASS_NAMES[task]
        gym.register(
            id=env_id,
            entry_point=f"chpo_core.gym_envs:{name}Env",
            vector_entry_point=f"chpo_core.gym_envs:{name}VectorEnv",
        )

"""Environment backends behind the sim node: one env, one step at a time, no ROS.

A backend has a :class:`~chpo_ros.messages.conversions.TaskSpecData` ``spec`` and three methods:

* ``reset(seed) -> obs (D,) float32``: a new episode (``seed=None`` continues the RNG stream);
* ``check_action(k, p) -> (k, p)``: the action to apply, or ``ValueError`` naming the bad
  field (wrong length, NaN/inf, ``k`` out of range), so that the sim can reject it;
* ``step(k, p, truncate) -> StepResult``: apply a checked action; ``truncate`` ends the
  episode as truncated (the sim's time limit) unless it terminated.

:class:`TaskBackend` serves a ``chpo_core`` task through the same ``HybridVectorEnv`` as
headless training (N = 1, so a seeded episode is bit-identical to headless); and
:class:`GymBackend` serves any Gymnasium env with a ``Tuple(Discrete, Box)`` action space
and a cost in ``info``.
"""

from __future__ import annotations

import importlib
import json
import math
from collections.abc import Sequence
from typing import Any, NamedTuple, Protocol, cast

import numpy as np

from chpo_core.tasks import HybridTask, HybridVectorEnv, make_task, validate_action
from chpo_ros.messages.conversions import TaskSpecData


class StepResult(NamedTuple):
    """One env step."""

    obs: np.ndarray
    """``(D,)`` float32 observation after the step (the terminal one if the episode ended)."""
    reward: float
    costs: np.ndarray
    """``(C,)`` float64."""
    terminated: bool
    truncated: bool
    success: bool


class EnvBackend(Protocol):
    """What the sim cores need from an environment (see the module docstring)."""

    spec: TaskSpecData

    def reset(self, seed: int | None) -> np.ndarray: ...

    def check_action(self, k: int, p: np.ndarray) -> tuple[int, np.ndarray]: ...

    def step(self, k: int, p: np.ndarray, truncate: bool) -> StepResult: ...

    def close(self) -> None: ...


def parse_kwargs(text: str, name: str = "task_kwargs") -> dict[str, Any]:
    """A JSON object string (empty: ``{}``) -> dict; ``ValueError`` naming ``name``."""
    if not text.strip():
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(f"parameter {name} is not valid JSON: {err}") from None
    if not isinstance(value, dict):
        raise ValueError(f"parameter {name} must be a JSON object, got {text!r}")
    return value


class TaskBackend:
    """A ``chpo_core`` task through the headless runner, ``HybridVectorEnv(task, 1)``.

    The env auto-resets exactly as in headless training: when a step ends the episode, the
    first observation of the next one (drawn from the env's own generator) is kept and
    returned by the following ``reset(None)``. So the whole stream of episodes is
    bit-identical to a headless ``HybridVectorEnv(task, 1)`` with the same seed and actions.
    ``reset(seed)`` with a seed (or mid-episode) resets the env explicitly.
    """

    def __init__(self, task: HybridTask[Any], *, cost_limits: Sequence[float] | None = None,
                 max_episode_steps: int = 0, step_period: float | None = None):
        self.task = task
        self.env = HybridVectorEnv(task, num_envs=1, autoreset=True)
        self.spec = TaskSpecData.from_core(task.spec, cost_limits=cost_limits,
                                       max_episode_steps=max_episode_steps,
                                       step_period=step_period)
        self._k = np.zeros(1, dtype=np.int64)
        self._truncate = np.zeros(1, dtype=bool)
        self._next_first: np.ndarray | None = None

    @classmethod
    def from_name(cls, name: str, kwargs: dict[str, Any], **options: Any) -> TaskBackend:
        return cls(make_task(name, **kwargs), **options)

    def reset(self, seed: int | None) -> np.ndarray:
        first, self._next_first = self._next_first, None
        if seed is None and first is not None:
            return first
        obs, _ = self.env.reset(seed=seed)
        return obs[0]

    def check_action(self, k: int, p: np.ndarray) -> tuple[int, np.ndarray]:
        spec = self.spec
        p = np.asarray(p)
        # Fast path for the common case (a message's int and float32 vector of the right
        # length, all finite): plain-Python checks; ``step`` validates and clips again
        # through the headless ``validate_action``, so the applied action is the same.
        if (type(k) is int and 0 <= k < spec.num_discrete and p.shape == (spec.num_params,)
                and all(math.isfinite(x) for x in p.tolist())):
            return k, p
        k_arr, p_arr = validate_action(np.asarray([k]), np.asarray(p)[None, ...], 1,
                                       spec.num_discrete, spec.num_params)
        return int(k_arr[0]), p_arr[0]

    def step(self, k: int, p: np.ndarray, truncate: bool) -> StepResult:
        self._k[0] = k
        self._truncate[0] = truncate
        out = self.env.step(self._k, p[None, :], truncate=self._truncate)
        terminated, truncated = bool(out.terminated[0]), bool(out.truncated[0])
        self._next_first = out.obs[0] if terminated or truncated else None
        success = out.info.get("success")
        return StepResult(out.info["final_obs"][0], float(out.reward[0]), out.cost[0],
                          terminated, truncated, bool(success[0]) if success is not None
                          else False)

    def close(self) -> None:
        pass


def make_gym_env(entry: str, kwargs: dict[str, Any]) -> Any:
    """``"pkg.module:Class"`` (or a factory function) -> ``Class(**kwargs)``; anything else is
    a Gymnasium id for ``gymnasium.make`` (``"module:Env-v0"`` imports ``module`` first)."""
    import gymnasium as gym

    import chpo_core  # noqa: F401  (registers the chpo/* ids)

    module, _, attr = entry.partition(":")
    if attr and all(part.isidentifier() for part in attr.split(".")):
        try:
            obj: Any = importlib.import_module(module)
        except ImportError as err:
            raise ValueError(f"cannot import {module!r} for env {entry!r}: {err}") from None
        for part in attr.split("."):
            obj = getattr(obj, part, None)
            if obj is None:
                raise ValueError(f"{module!r} has no attribute {attr!r} (env {entry!r})")
        return obj(**kwargs)
    try:
        return gym.make(entry, **kwargs)
    except gym.error.Error as err:
        raise ValueError(f"gymnasium cannot make {entry!r}: {err}") from None


def _hybrid_hints(env: Any) -> dict[str, Any]:
    """Optional hints an env may expose (on its unwrapped env): ``param_mask``,
    ``fallback_action``, ``cost_names``; ``chpo_core`` envs give them through ``task.spec``."""
    base = getattr(env, "unwrapped", env)
    hints: dict[str, Any] = {}
    task_spec = getattr(getattr(base, "task", None), "spec", None)
    if task_spec is not None and hasattr(task_spec, "param_mask"):
        hints = {"param_mask": task_spec.param_mask, "cost_names": task_spec.cost_names,
                 "fallback_action": (task_spec.fallback_discrete, task_spec.fallback_params)}
    for name in ("param_mask", "fallback_action", "cost_names"):
        value = getattr(base, name, None)
        if value is not None:
            hints[name] = value() if callable(value) else value
    return hints


class GymBackend:
    """Any Gymnasium env with ``Tuple(Discrete(K), Box((P,)))`` actions and a cost in ``info``.

    ``info[cost_key]`` may be a scalar or a length-C vector. The action's ``p`` is checked
    like a ``chpo_core`` action (length, finite) and clipped to the Box bounds.
    """

    def __init__(self, env: Any, *, name: str = "", cost_key: str = "cost",
                 cost_names: Sequence[str] = (), cost_limits: Sequence[float] | None = None,
                 fallback: tuple[int, Sequence[float]] | None = None,
                 max_episode_steps: int = 0, step_period: float = 0.05):
        from gymnasium import spaces

        self.env = env
        space = env.action_space
        if not (isinstance(space, spaces.Tuple) and len(space.spaces) == 2
                and isinstance(space.spaces[0], spaces.Discrete)
                and isinstance(space.spaces[1], spaces.Box) and len(space.spaces[1].shape) == 1):
            raise ValueError(f"env needs a Tuple(Discrete, Box((P,))) action space, got {space}")
        discrete = cast(spaces.Discrete, space.spaces[0])  # both checked just above
        box = cast(spaces.Box, space.spaces[1])
        self._start = int(discrete.start)
        self._box = box
        self._low = np.asarray(box.low, dtype=np.float64)
        self._high = np.asarray(box.high, dtype=np.float64)
        k, p = int(discrete.n), int(box.shape[0])
        obs_space = env.observation_space
        obs_dim = int(np.prod(obs_space.shape))
        bounded = isinstance(obs_space, spaces.Box)
        hints = _hybrid_hints(env)
        self.cost_key = cost_key
        names = tuple(cost_names) or tuple(hints.get("cost_names", ())) or ("cost",)
        if fallback is None:
            fallback = hints.get("fallback_action") or (0, np.clip(0.0, self._low, self._high))
        mask = np.asarray(hints.get("param_mask", np.ones((k, p), dtype=bool)), dtype=bool)
        limits = np.ones(len(names)) if cost_limits is None else np.asarray(cost_limits, float)
        if limits.shape == (1,) and len(names) != 1:
            limits = np.full(len(names), limits[0])
        self.spec = TaskSpecData(
            task_name=name or str(getattr(getattr(env, "spec", None), "id", type(env).__name__)),
            obs_dim=obs_dim, num_discrete=k, num_params=p, param_mask=mask,
            param_low=self._low.astype(np.float32), param_high=self._high.astype(np.float32),
            cost_names=names, cost_limits=limits, fallback_discrete=int(fallback[0]),
            fallback_params=np.asarray(fallback[1], dtype=np.float32),
            step_period=float(step_period), max_episode_steps=int(max_episode_steps),
            obs_low=np.asarray(obs_space.low, np.float32).ravel() if bounded else np.zeros(0),
            obs_high=np.asarray(obs_space.high, np.float32).ravel() if bounded else np.zeros(0),
        )

    def _obs(self, obs: Any) -> np.ndarray:
        return np.asarray(obs, dtype=np.float32).reshape(self.spec.obs_dim)

    def reset(self, seed: int | None) -> np.ndarray:
        obs, _ = self.env.reset(seed=seed)
        return self._obs(obs)

    def check_action(self, k: int, p: np.ndarray) -> tuple[int, np.ndarray]:
        spec = self.spec
        validate_action(np.asarray([k]), np.asarray(p)[None, ...], 1, spec.num_discrete,
                        spec.num_params)
        return int(k), np.clip(np.asarray(p, dtype=np.float64), self._low, self._high)

    def step(self, k: int, p: np.ndarray, truncate: bool) -> StepResult:
        action = (k + self._start, p.astype(self._box.dtype))
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self.cost_key not in info:
            raise RuntimeError(f"env info has no {self.cost_key!r} entry (the cost); got keys "
                               f"{sorted(info)}")
        costs = np.asarray(info[self.cost_key], dtype=np.float64).reshape(-1)
        if costs.shape != (self.spec.num_costs,):
            raise RuntimeError(f"info[{self.cost_key!r}] has {costs.size} entries, expected "
                               f"{self.spec.num_costs} ({self.spec.cost_names})")
        terminated = bool(terminated)
        truncated = not terminated and (bool(truncated) or truncate)
        return StepResult(self._obs(obs), float(reward), costs, terminated, truncated,
                          bool(info.get("success", False)))

    def close(self) -> None:
        self.env.close()

"""Every ``chpo_msgs`` message <-> numpy conversion, as pure functions (no node code).

Each message has a plain ``NamedTuple`` twin (``ObservationData``, ``ActionData``,
``TransitionData``, ``PolicyUpdateData``) or, for ``TaskSpec``, the frozen dataclass
:class:`TaskSpecData`; ``build_*`` turns the twin into a message and ``parse_*`` back.

Fast paths: ``float32[]`` / ``float64[]`` fields are written as ``array.array`` built
from the array's bytes (assigning a numpy array makes rosidl iterate it element by element)
and read with ``np.frombuffer``. Parsed arrays are read-only views sharing the message's
memory (the message stays alive as long as the view); pass ``copy=True`` to own them.

Lengths are checked where the caller knows them (``obs_dim=``, ``num_params=``, ...) and a
mismatch raises ``ValueError`` naming the message field and both lengths. Range and NaN
checks of actions are the sim's job (:func:`chpo_core.tasks.validate_action`), so that a bad
action is rejected and flagged rather than crashing a node.
"""

from __future__ import annotations

import array
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

import numpy as np
from builtin_interfaces.msg import Time
from chpo_msgs.msg import HybridAction, Observation, PolicyUpdate, Transition
from chpo_msgs.msg import TaskSpec as TaskSpecMsg

from chpo_core.tasks.base import TaskSpec as CoreTaskSpec
from chpo_core.tasks.spec_task import SpecTask, record_mismatches, spec_record, spec_task

SOURCE_POLICY = HybridAction.SOURCE_POLICY
SOURCE_FALLBACK = HybridAction.SOURCE_FALLBACK
SOURCE_OPERATOR = HybridAction.SOURCE_OPERATOR
SOURCES = (SOURCE_POLICY, SOURCE_FALLBACK, SOURCE_OPERATOR)
INTERFACE_VERSION = TaskSpecMsg.INTERFACE_VERSION

_EMPTY_F32 = np.zeros(0, dtype=np.float32)
_EMPTY_F64 = np.zeros(0, dtype=np.float64)
_SHA256 = re.compile(r"[0-9a-f]{64}")


# ------------------------------------------------------------------------------- helpers
def stamp_to_ns(stamp: Time) -> int:
    """``builtin_interfaces/Time`` -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    """Integer nanoseconds (>= 0) -> ``builtin_interfaces/Time``."""
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def _vector(value: Any, dtype: type, name: str, length: int | None) -> np.ndarray:
    a: np.ndarray = np.ascontiguousarray(value, dtype=dtype)
    if a.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {a.shape}")
    if length is not None and a.shape[0] != length:
        raise ValueError(f"{name} must have length {length}, got {a.shape[0]}")
    return a


def f32_field(value: Any, name: str = "value", length: int | None = None) -> array.array:
    """A 1-D array-like as ``array.array('f')`` for a ``float32[]`` field (fast path)."""
    return array.array("f", _vector(value, np.float32, name, length).tobytes())


def f64_field(value: Any, name: str = "value", length: int | None = None) -> array.array:
    """A 1-D array-like as ``array.array('d')`` for a ``float64[]`` field (fast path)."""
    return array.array("d", _vector(value, np.float64, name, length).tobytes())


def read_f32(field_value: Any, name: str, length: int | None = None, copy: bool = False
             ) -> np.ndarray:
    """A ``float32[]`` field as a ``(n,)`` float32 array (a view unless ``copy``)."""
    a = np.frombuffer(field_value, dtype=np.float32) if len(field_value) else _EMPTY_F32
    if length is not None and a.shape[0] != length:
        raise ValueError(f"{name} must have length {length}, got {a.shape[0]}")
    return a.copy() if copy else a


def read_f64(field_value: Any, name: str, length: int | None = None, copy: bool = False
             ) -> np.ndarray:
    """A ``float64[]`` field as a ``(n,)`` float64 array (a view unless ``copy``)."""
    a = np.frombuffer(field_value, dtype=np.float64) if len(field_value) else _EMPTY_F64
    if length is not None and a.shape[0] != length:
        raise ValueError(f"{name} must have length {length}, got {a.shape[0]}")
    return a.copy() if copy else a


def _set_header(msg: Any, stamp_ns: int, frame_id: str) -> None:
    if stamp_ns:
        msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id


# ------------------------------------------------------------------------------- TaskSpec
class NetworkShapeLike(Protocol):
    """The shapes a network depends on: a :class:`TaskSpecData`, a task's ``TaskSpec``, or the
    policy's ``NetworkShape``."""

    @property
    def obs_dim(self) -> int: ...
    @property
    def num_discrete(self) -> int: ...
    @property
    def num_params(self) -> int: ...
    @property
    def num_costs(self) -> int: ...
    @property
    def param_mask(self) -> Any: ...


@dataclass(frozen=True)
class TaskSpecData:
    """Everything a ``chpo_msgs/TaskSpec`` says, as numpy (K, P, C as in the .msg file)."""

    task_name: str
    obs_dim: int
    num_discrete: int
    num_params: int
    param_mask: np.ndarray
    """``(K, P)`` bool."""
    param_low: np.ndarray
    """``(P,)`` float32."""
    param_high: np.ndarray
    """``(P,)`` float32."""
    cost_names: tuple[str, ...]
    cost_limits: np.ndarray
    """``(C,)`` float64."""
    fallback_discrete: int
    fallback_params: np.ndarray
    """``(P,)`` float32."""
    step_period: float = 0.05
    max_episode_steps: int = 0
    """Time limit after which the sim *truncates* an episode (0: none)."""
    obs_low: np.ndarray = field(default_factory=lambda: _EMPTY_F32)
    """``(obs_dim,)`` float32, or empty if unknown."""
    obs_high: np.ndarray = field(default_factory=lambda: _EMPTY_F32)
    interface_version: int = INTERFACE_VERSION

    def __post_init__(self) -> None:
        k, p = self.num_discrete, self.num_params
        if self.obs_dim < 1 or k < 1 or p < 0:
            raise ValueError(f"TaskSpec needs obs_dim >= 1, num_discrete >= 1, num_params >= 0; "
                             f"got {self.obs_dim}, {k}, {p}")
        checks = [("param_mask", self.param_mask, (k, p)),
                  ("param_low", self.param_low, (p,)), ("param_high", self.param_high, (p,)),
                  ("cost_limits", self.cost_limits, (len(self.cost_names),)),
                  ("fallback_params", self.fallback_params, (p,))]
        for name, value, shape in checks:
            if np.shape(value) != shape:
                raise ValueError(f"TaskSpec.{name} must have shape {shape}, got {np.shape(value)}")
        for name in ("obs_low", "obs_high"):
            n = np.shape(getattr(self, name))[0]
            if n not in (0, self.obs_dim):
                raise ValueError(f"TaskSpec.{name} must have length 0 or obs_dim = "
                                 f"{self.obs_dim}, got {n}")
        if not 0 <= self.fallback_discrete < k:
            raise ValueError(f"TaskSpec.fallback_discrete must be in [0, {k}), "
                             f"got {self.fallback_discrete}")

    @property
    def num_costs(self) -> int:
        return len(self.cost_names)

    @classmethod
    def from_core(cls, spec: CoreTaskSpec, *, cost_limits: Sequence[float] | None = None,
                  max_episode_steps: int = 0, step_period: float | None = None) -> TaskSpecData:
        """The message view of a ``chpo_core`` task (parameters normalised to ``[-1, 1]``).

        ``cost_limits`` defaults to 1.0 per cost (the paper's tightest limit); a single value
        is used for every cost.
        """
        limits = np.ones(spec.num_costs) if cost_limits is None else np.asarray(
            cost_limits, dtype=np.float64)
        if limits.shape == (1,) and spec.num_costs != 1:
            limits = np.full(spec.num_costs, limits[0])
        p = spec.num_params
        return cls(
            task_name=spec.name, obs_dim=spec.obs_dim, num_discrete=spec.num_discrete,
            num_params=p, param_mask=np.asarray(spec.param_mask, dtype=bool),
            param_low=np.full(p, -1.0, dtype=np.float32),
            param_high=np.full(p, 1.0, dtype=np.float32),
            cost_names=tuple(spec.cost_names), cost_limits=limits,
            fallback_discrete=int(spec.fallback_discrete),
            fallback_params=np.asarray(spec.fallback_params, dtype=np.float32),
            step_period=float(spec.step_period if step_period is None else step_period),
            max_episode_steps=int(max_episode_steps),
            obs_low=np.asarray(spec.obs_low, dtype=np.float32),
            obs_high=np.asarray(spec.obs_high, dtype=np.float32),
        )

    def to_core(self, max_steps: int | None = None) -> CoreTaskSpec:
        """A ``chpo_core`` ``TaskSpec`` (``max_steps`` defaults to ``max_episode_steps``).

        Unknown observation bounds become ``-inf`` / ``inf``.
        """
        inf = np.full(self.obs_dim, np.inf, dtype=np.float32)
        return CoreTaskSpec(
            name=self.task_name, obs_dim=self.obs_dim, num_discrete=self.num_discrete,
            num_params=self.num_params, param_mask=self.param_mask.copy(),
            obs_low=self.obs_low.copy() if len(self.obs_low) else -inf,
            obs_high=self.obs_high.copy() if len(self.obs_high) else inf,
            max_steps=self.max_episode_steps if max_steps is None else max_steps,
            fallback_discrete=self.fallback_discrete,
            fallback_params=self.fallback_params.copy(),
            cost_names=self.cost_names, step_period=self.step_period,
        )

    def to_task(self) -> SpecTask:
        """The task a network for this robot is built from (``task:=from_spec``):
        shapes and bounds, no dynamics (``ValueError`` naming the field for bounds other
        than ``[-1, 1]``)."""
        return spec_task(self.to_core(), self.param_low, self.param_high)

    def record(self) -> dict[str, Any]:
        """:func:`chpo_core.tasks.spec_task.spec_record` of this spec (what a network's
        task record is compared with)."""
        return spec_record(self.to_core(), self.param_low, self.param_high)

    def refusal(self, record: dict[str, Any] | None, shape: NetworkShapeLike) -> list[str]:
        """Why a network cannot serve or learn from this spec (empty: it can): against the
        network's task record when it has one (a robot's, ``task:=from_spec``: every
        differing field named with both values), else against its shapes
        (:meth:`mismatches`)."""
        if record is not None:
            return record_mismatches(record, self.record(), expected_is="the network",
                                     got_is="this TaskSpec")
        return self.mismatches(shape)

    def mismatches(self, other: NetworkShapeLike) -> list[str]:
        """What differs from ``other`` in the shapes a network depends on (empty if none).

        Compared: obs_dim, num_discrete, num_params, param_mask, number of costs. A policy or
        learner refuses to run when this list is not empty.
        """
        out = []
        for name in ("obs_dim", "num_discrete", "num_params", "num_costs"):
            mine, theirs = getattr(self, name), getattr(other, name)
            if mine != theirs:
                out.append(f"{name}: {mine} != {theirs}")
        if np.shape(self.param_mask) == np.shape(other.param_mask) and not np.array_equal(
                self.param_mask, other.param_mask):
            out.append("param_mask differs")
        return out


def build_task_spec(info: TaskSpecData, stamp_ns: int = 0) -> TaskSpecMsg:
    """:class:`TaskSpecData` -> ``chpo_msgs/TaskSpec``."""
    msg = TaskSpecMsg()
    _set_header(msg, stamp_ns, "")
    msg.interface_version = int(info.interface_version)
    msg.task_name = info.task_name
    msg.obs_dim = int(info.obs_dim)
    msg.num_discrete = int(info.num_discrete)
    msg.num_params = int(info.num_params)
    msg.param_mask = [bool(b) for b in np.asarray(info.param_mask, dtype=bool).ravel()]
    msg.param_low = f32_field(info.param_low)
    msg.param_high = f32_field(info.param_high)
    msg.obs_low = f32_field(info.obs_low)
    msg.obs_high = f32_field(info.obs_high)
    msg.cost_names = list(info.cost_names)
    msg.cost_limits = f64_field(info.cost_limits)
    msg.fallback_discrete = int(info.fallback_discrete)
    msg.fallback_params = f32_field(info.fallback_params)
    msg.step_period = float(info.step_period)
    msg.max_episode_steps = int(info.max_episode_steps)
    return msg


def parse_task_spec(msg: TaskSpecMsg) -> TaskSpecData:
    """``chpo_msgs/TaskSpec`` -> :class:`TaskSpecData`; ``ValueError`` names a bad field."""
    if msg.interface_version != INTERFACE_VERSION:
        raise ValueError(f"TaskSpec.interface_version {msg.interface_version} is not the "
                         f"{INTERFACE_VERSION} this code was built for")
    k, p, c = int(msg.num_discrete), int(msg.num_params), len(msg.cost_names)
    if len(msg.param_mask) != k * p:
        raise ValueError(f"TaskSpec.param_mask must have K*P = {k * p} entries, "
                         f"got {len(msg.param_mask)}")
    return TaskSpecData(
        task_name=msg.task_name, obs_dim=int(msg.obs_dim), num_discrete=k, num_params=p,
        param_mask=np.asarray(list(msg.param_mask), dtype=bool).reshape(k, p),
        param_low=read_f32(msg.param_low, "TaskSpec.param_low", p, copy=True),
        param_high=read_f32(msg.param_high, "TaskSpec.param_high", p, copy=True),
        cost_names=tuple(msg.cost_names),
        cost_limits=read_f64(msg.cost_limits, "TaskSpec.cost_limits", c, copy=True),
        fallback_discrete=int(msg.fallback_discrete),
        fallback_params=read_f32(msg.fallback_params, "TaskSpec.fallback_params", p, copy=True),
        step_period=float(msg.step_period), max_episode_steps=int(msg.max_episode_steps),
        obs_low=read_f32(msg.obs_low, "TaskSpec.obs_low", copy=True),
        obs_high=read_f32(msg.obs_high, "TaskSpec.obs_high", copy=True),
        interface_version=int(msg.interface_version),
    )


# ---------------------------------------------------------------------------- Observation
class ObservationData(NamedTuple):
    """One ``chpo_msgs/Observation`` (see the .msg file for every field)."""

    episode_id: int
    step_id: int
    obs: np.ndarray
    """``(obs_dim,)`` float32."""
    reward: float = 0.0
    costs: np.ndarray = _EMPTY_F64
    """``(C,)`` float64."""
    terminated: bool = False
    truncated: bool = False
    success: bool = False
    fallback_applied: bool = False
    action_rejected: bool = False
    stamp_ns: int = 0
    frame_id: str = ""

    @property
    def done(self) -> bool:
        """The episode ended at this observation (no action answers it)."""
        return self.terminated or self.truncated


def build_observation(data: ObservationData, *, obs_dim: int | None = None,
                      num_costs: int | None = None) -> Observation:
    """:class:`ObservationData` -> ``chpo_msgs/Observation``."""
    msg = Observation()
    _set_header(msg, data.stamp_ns, data.frame_id)
    msg.episode_id = int(data.episode_id)
    msg.step_id = int(data.step_id)
    msg.obs = f32_field(data.obs, "Observation.obs", obs_dim)
    msg.reward = float(data.reward)
    msg.costs = f64_field(data.costs, "Observation.costs", num_costs)
    msg.terminated = bool(data.terminated)
    msg.truncated = bool(data.truncated)
    msg.success = bool(data.success)
    msg.fallback_applied = bool(data.fallback_applied)
    msg.action_rejected = bool(data.action_rejected)
    return msg


def parse_observation(msg: Observation, *, obs_dim: int | None = None,
                      num_costs: int | None = None, copy: bool = False) -> ObservationData:
    """``chpo_msgs/Observation`` -> :class:`ObservationData` (lengths checked if given)."""
    return ObservationData(
        int(msg.episode_id), int(msg.step_id),
        read_f32(msg.obs, "Observation.obs", obs_dim, copy),
        float(msg.reward), read_f64(msg.costs, "Observation.costs", num_costs, copy),
        bool(msg.terminated), bool(msg.truncated), bool(msg.success),
        bool(msg.fallback_applied), bool(msg.action_rejected),
        stamp_to_ns(msg.header.stamp), msg.header.frame_id,
    )


# --------------------------------------------------------------------------- HybridAction
class ActionData(NamedTuple):
    """One ``chpo_msgs/HybridAction``: ``(k, p)`` plus its provenance."""

    episode_id: int
    step_id: int
    discrete: int
    params: np.ndarray
    """``(P,)`` float32."""
    log_prob_discrete: float = 0.0
    log_prob_continuous: float = 0.0
    policy_version: int = 0
    source: int = SOURCE_POLICY
    stamp_ns: int = 0
    frame_id: str = ""


def build_action(data: ActionData, *, num_params: int | None = None) -> HybridAction:
    """:class:`ActionData` -> ``chpo_msgs/HybridAction``."""
    if data.source not in SOURCES:
        raise ValueError(f"HybridAction.source must be one of {SOURCES}, got {data.source}")
    msg = HybridAction()
    _set_header(msg, data.stamp_ns, data.frame_id)
    msg.episode_id = int(data.episode_id)
    msg.step_id = int(data.step_id)
    msg.discrete = int(data.discrete)
    msg.params = f32_field(data.params, "HybridAction.params", num_params)
    msg.log_prob_discrete = float(data.log_prob_discrete)
    msg.log_prob_continuous = float(data.log_prob_continuous)
    msg.policy_version = int(data.policy_version)
    msg.source = int(data.source)
    return msg


def parse_action(msg: HybridAction, *, num_params: int | None = None,
                 num_discrete: int | None = None, copy: bool = False) -> ActionData:
    """``chpo_msgs/HybridAction`` -> :class:`ActionData`.

    With ``num_params`` / ``num_discrete`` the length of ``params`` and the range of
    ``discrete`` are checked (``ValueError`` naming the field).
    """
    if num_discrete is not None and not 0 <= msg.discrete < num_discrete:
        raise ValueError(f"HybridAction.discrete must be in [0, {num_discrete}), "
                         f"got {msg.discrete}")
    return ActionData(
        int(msg.episode_id), int(msg.step_id), int(msg.discrete),
        read_f32(msg.params, "HybridAction.params", num_params, copy),
        float(msg.log_prob_discrete), float(msg.log_prob_continuous),
        int(msg.policy_version), int(msg.source),
        stamp_to_ns(msg.header.stamp), msg.header.frame_id,
    )


# ----------------------------------------------------------------------------- Transition
class TransitionData(NamedTuple):
    """One ``chpo_msgs/Transition`` (one environment step)."""

    sequence: int
    episode_id: int
    step_id: int
    obs: np.ndarray
    discrete: int
    params: np.ndarray
    log_prob_discrete: float
    log_prob_continuous: float
    policy_version: int
    source: int
    reward: float
    costs: np.ndarray
    next_obs: np.ndarray
    terminated: bool
    truncated: bool
    success: bool = False
    fallback_applied: bool = False
    action_rejected: bool = False
    stamp_ns: int = 0
    frame_id: str = ""


def build_transition(data: TransitionData) -> Transition:
    """:class:`TransitionData` -> ``chpo_msgs/Transition``."""
    msg = Transition()
    _set_header(msg, data.stamp_ns, data.frame_id)
    msg.sequence = int(data.sequence)
    msg.episode_id = int(data.episode_id)
    msg.step_id = int(data.step_id)
    msg.obs = f32_field(data.obs, "Transition.obs")
    msg.discrete = int(data.discrete)
    msg.params = f32_field(data.params, "Transition.params")
    msg.log_prob_discrete = float(data.log_prob_discrete)
    msg.log_prob_continuous = float(data.log_prob_continuous)
    msg.policy_version = int(data.policy_version)
    msg.source = int(data.source)
    msg.reward = float(data.reward)
    msg.costs = f64_field(data.costs, "Transition.costs")
    msg.next_obs = f32_field(data.next_obs, "Transition.next_obs", len(msg.obs))
    msg.terminated = bool(data.terminated)
    msg.truncated = bool(data.truncated)
    msg.success = bool(data.success)
    msg.fallback_applied = bool(data.fallback_applied)
    msg.action_rejected = bool(data.action_rejected)
    return msg


def parse_transition(msg: Transition, *, obs_dim: int | None = None,
                     num_params: int | None = None, num_costs: int | None = None,
                     copy: bool = False) -> TransitionData:
    """``chpo_msgs/Transition`` -> :class:`TransitionData` (lengths checked if given)."""
    obs = read_f32(msg.obs, "Transition.obs", obs_dim, copy)
    return TransitionData(
        int(msg.sequence), int(msg.episode_id), int(msg.step_id), obs, int(msg.discrete),
        read_f32(msg.params, "Transition.params", num_params, copy),
        float(msg.log_prob_discrete), float(msg.log_prob_continuous),
        int(msg.policy_version), int(msg.source), float(msg.reward),
        read_f64(msg.costs, "Transition.costs", num_costs, copy),
        read_f32(msg.next_obs, "Transition.next_obs", len(obs), copy),
        bool(msg.terminated), bool(msg.truncated), bool(msg.success),
        bool(msg.fallback_applied), bool(msg.action_rejected),
        stamp_to_ns(msg.header.stamp), msg.header.frame_id,
    )


def _check_pairing(obs: Any, action: Any, next_obs: Any) -> tuple[int, int]:
    """The checks of :func:`join_transition` and :func:`join_transition_data` (messages or
    their parsed twins: both have ``episode_id``, ``step_id`` and ``obs``): ``next_obs``
    follows ``obs``, their lengths agree, ``action`` (unless None) answers ``obs``.
    Returns ``obs``'s key."""
    key = (obs.episode_id, obs.step_id)
    if (next_obs.episode_id, next_obs.step_id) != (key[0], key[1] + 1):
        raise ValueError(f"next observation {(next_obs.episode_id, next_obs.step_id)} does "
                         f"not follow {key}")
    if len(next_obs.obs) != len(obs.obs):
        raise ValueError(f"Observation.obs lengths differ: {len(obs.obs)} != "
                         f"{len(next_obs.obs)}")
    if action is not None and (action.episode_id, action.step_id) != key:
        raise ValueError(f"action {(action.episode_id, action.step_id)} does not answer "
                         f"observation {key}")
    return key


def join_transition(obs: Observation, action: HybridAction | None, next_obs: Observation,
                    sequence: int, *, fallback: tuple[int, Sequence[float]] | None = None,
                    stamp_ns: int = 0) -> Transition:
    """Join ``obs`` (step k), the action answering it and ``next_obs`` (step k + 1).

    Works on the messages directly (array fields are copied as ``array.array``, no numpy).
    The reward, costs and flags are those of ``next_obs``. ``action=None`` means the sim
    applied its fallback (``next_obs.fallback_applied``): ``fallback = (k, p)`` from the
    TaskSpec is recorded with ``source = SOURCE_FALLBACK``, NaN log-probabilities (the
    policy's probability of that action is unknown) and policy version 0.
    """
    _check_pairing(obs, action, next_obs)
    msg = Transition()
    _set_header(msg, stamp_ns, obs.header.frame_id)
    msg.sequence = int(sequence)
    msg.episode_id = obs.episode_id
    msg.step_id = obs.step_id
    msg.obs = array.array("f", obs.obs)
    if action is not None:
        msg.discrete = action.discrete
        msg.params = array.array("f", action.params)
        msg.log_prob_discrete = action.log_prob_discrete
        msg.log_prob_continuous = action.log_prob_continuous
        msg.policy_version = action.policy_version
        msg.source = action.source
    else:
        if fallback is None:
            raise ValueError("no action and no fallback action to record")
        msg.discrete = int(fallback[0])
        msg.params = f32_field(fallback[1], "fallback params")
        msg.log_prob_discrete = float("nan")
        msg.log_prob_continuous = float("nan")
        msg.policy_version = 0
        msg.source = SOURCE_FALLBACK
    msg.reward = next_obs.reward
    msg.costs = array.array("d", next_obs.costs)
    msg.next_obs = array.array("f", next_obs.obs)
    msg.terminated = next_obs.terminated
    msg.truncated = next_obs.truncated
    msg.success = next_obs.success
    msg.fallback_applied = next_obs.fallback_applied
    msg.action_rejected = next_obs.action_rejected
    return msg


def join_transition_data(obs: ObservationData, action: ActionData | None,
                         next_obs: ObservationData, sequence: int, *,
                         fallback: tuple[int, Any] | None = None, stamp_ns: int = 0
                         ) -> TransitionData:
    """:func:`join_transition` on the parsed twins (what the recorder does per step, with
    ``chpo_ros.messages.wire`` decoding and encoding the samples): the same checks, the
    same fields."""
    key = _check_pairing(obs, action, next_obs)
    if action is not None:
        k, p = action.discrete, action.params
        lp_d, lp_c = action.log_prob_discrete, action.log_prob_continuous
        version, source = action.policy_version, action.source
    else:
        if fallback is None:
            raise ValueError("no action and no fallback action to record")
        k, p = int(fallback[0]), fallback[1]
        lp_d = lp_c = float("nan")
        version, source = 0, SOURCE_FALLBACK
    return TransitionData(
        int(sequence), key[0], key[1], obs.obs, k, p, lp_d, lp_c, version, source,
        next_obs.reward, next_obs.costs, next_obs.obs, next_obs.terminated,
        next_obs.truncated, next_obs.success, next_obs.fallback_applied,
        next_obs.action_rejected, stamp_ns, obs.frame_id)


class TransitionBatch(NamedTuple):
    """``T`` transitions stacked as arrays (what a learner turns into its rollout buffer)."""

    sequence: np.ndarray
    """``(T,)`` uint64."""
    episode_id: np.ndarray
    """``(T,)`` uint64."""
    step_id: np.ndarray
    """``(T,)`` int64."""
    obs: np.ndarray
    """``(T, D)`` float32."""
    discrete: np.ndarray
    """``(T,)`` int64."""
    params: np.ndarray
    """``(T, P)`` float32."""
    log_prob_discrete: np.ndarray
    """``(T,)`` float64."""
    log_prob_continuous: np.ndarray
    """``(T,)`` float64."""
    policy_version: np.ndarray
    """``(T,)`` int64."""
    source: np.ndarray
    """``(T,)`` uint8."""
    reward: np.ndarray
    """``(T,)`` float64."""
    costs: np.ndarray
    """``(T, C)`` float64."""
    next_obs: np.ndarray
    """``(T, D)`` float32."""
    terminated: np.ndarray
    """``(T,)`` bool."""
    truncated: np.ndarray
    """``(T,)`` bool."""
    fallback_applied: np.ndarray
    """``(T,)`` bool."""


def stack_transitions(items: Sequence[Transition | TransitionData]) -> TransitionBatch:
    """Stack transitions (messages or :class:`TransitionData`) into a :class:`TransitionBatch`.

    All must have the same obs / params / costs lengths (``ValueError`` otherwise).
    """
    rows = [t if isinstance(t, TransitionData) else parse_transition(t) for t in items]
    if not rows:
        raise ValueError("no transitions to stack")

    def stack(name: str, dtype: type) -> np.ndarray:
        try:
            return np.stack([np.asarray(getattr(r, name), dtype=dtype) for r in rows])
        except ValueError as err:
            raise ValueError(f"Transition.{name} lengths differ between transitions") from err

    def column(name: str, dtype: type) -> np.ndarray:
        return np.fromiter((getattr(r, name) for r in rows), dtype=dtype, count=len(rows))

    return TransitionBatch(
        column("sequence", np.uint64), column("episode_id", np.uint64),
        column("step_id", np.int64), stack("obs", np.float32), column("discrete", np.int64),
        stack("params", np.float32), column("log_prob_discrete", np.float64),
        column("log_prob_continuous", np.float64), column("policy_version", np.int64),
        column("source", np.uint8), column("reward", np.float64), stack("costs", np.float64),
        stack("next_obs", np.float32), column("terminated", bool), column("truncated", bool),
        column("fallback_applied", bool),
    )


# --------------------------------------------------------------------------- PolicyUpdate
class PolicyUpdateData(NamedTuple):
    """One ``chpo_msgs/PolicyUpdate`` (see the .msg file)."""

    version: int
    checkpoint_path: str
    sha256: str
    epoch: int = 0
    global_step: int = 0
    cost_update: bool = False
    episodic_cost_estimate: np.ndarray = _EMPTY_F64
    lagrange_multipliers: np.ndarray = _EMPTY_F64
    episodic_reward: float = 0.0
    num_episodes: int = 0
    num_transitions_used: int = 0
    num_stale_transitions: int = 0
    stamp_ns: int = 0
    top_up: bool = False


def _check_sha256(digest: str) -> str:
    if not _SHA256.fullmatch(digest):
        raise ValueError(f"PolicyUpdate.sha256 must be 64 lower-case hex digits, got {digest!r}")
    return digest


def build_policy_update(data: PolicyUpdateData, *, num_costs: int | None = None
                        ) -> PolicyUpdate:
    """:class:`PolicyUpdateData` -> ``chpo_msgs/PolicyUpdate``."""
    msg = PolicyUpdate()
    _set_header(msg, data.stamp_ns, "")
    msg.version = int(data.version)
    msg.checkpoint_path = str(data.checkpoint_path)
    msg.sha256 = _check_sha256(data.sha256)
    msg.epoch = int(data.epoch)
    msg.global_step = int(data.global_step)
    msg.cost_update = bool(data.cost_update)
    msg.episodic_cost_estimate = f64_field(data.episodic_cost_estimate,
                                           "PolicyUpdate.episodic_cost_estimate", num_costs)
    msg.lagrange_multipliers = f64_field(data.lagrange_multipliers,
                                         "PolicyUpdate.lagrange_multipliers")
    msg.episodic_reward = float(data.episodic_reward)
    msg.num_episodes = int(data.num_episodes)
    msg.num_transitions_used = int(data.num_transitions_used)
    msg.num_stale_transitions = int(data.num_stale_transitions)
    msg.top_up = bool(data.top_up)
    return msg


def parse_policy_update(msg: PolicyUpdate, *, num_costs: int | None = None,
                        copy: bool = False) -> PolicyUpdateData:
    """``chpo_msgs/PolicyUpdate`` -> :class:`PolicyUpdateData` (sha256 format checked)."""
    return PolicyUpdateData(
        int(msg.version), msg.checkpoint_path, _check_sha256(msg.sha256), int(msg.epoch),
        int(msg.global_step), bool(msg.cost_update),
        read_f64(msg.episodic_cost_estimate, "PolicyUpdate.episodic_cost_estimate",
                 num_costs, copy),
        read_f64(msg.lagrange_multipliers, "PolicyUpdate.lagrange_multipliers", None, copy),
        float(msg.episodic_reward), int(msg.num_episodes), int(msg.num_transitions_used),
        int(msg.num_stale_transitions), stamp_to_ns(msg.header.stamp), bool(msg.top_up),
    )

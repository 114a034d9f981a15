"""Input checks shared by the nodes' pure cores (no rclpy): what a message may hold, what
is rejected, and how often it is logged.

Every per-step message a node receives is checked before it can change the node's state.
A message that fails is **rejected**: it changes nothing, it is counted in the env's
:class:`Rejections` under a stable *reason* (the keys of :data:`REASONS`), and the node logs
it rate-limited with the field, the value and the env. docs/robot_bridge.md, "Input
checking", lists what each node checks.

**Observations** (:func:`check_observation`; policy and recorder): ``obs`` of ``obs_dim``
values, ``costs`` of ``C`` values, reward and costs finite, costs ``>= 0``. A non-finite
``obs`` value follows the ``nonfinite_obs`` policy (:data:`NONFINITE_OBS`): ``reject`` (the
default) rejects the observation; ``clip`` replaces ``+inf`` / ``-inf`` by the TaskSpec's
``obs_high`` / ``obs_low`` of that entry (a LaserScan's ``inf``, "nothing reflected", becomes
the range limit) and still rejects a NaN, or an infinity whose bound is unknown or infinite.
Finite values are never changed.

**Actions** (:func:`check_action`; recorder, and the sim's per-reason counts): ``params`` of
``P`` values, all finite (also those ``param_mask`` masks out: a NaN anywhere means the
sender is broken), ``discrete`` in ``[0, K)``.

**Transitions** (:func:`check_transition`; learner): the shapes of the TaskSpec, every
value finite, costs ``>= 0``, ``discrete`` in ``[0, K)``.

**Ids.** ``episode_id`` must be below ``2**63`` (sims start from their start-up time in
microseconds, far below). Beyond that, ids are judged against the env's stream:

* :class:`IdWindow` (policy): observations arrive in order from one sim. An observation
  *far ahead* of the newest one (more than ``window`` steps ahead in its episode, or a
  later episode not near its start) is rejected (``ids_far``). One that follows the newest
  closely is taken; so is a later episode near its start (a reset, or a restarted sim
  whose ids jump ahead). If such a jump (anything but the next step) was a stray message,
  the real stream's next observation follows the one *before* it: the window then returns
  to the real stream at once (``resync``). ``resync_after`` consecutive far observations
  that follow each other are taken as the stream too (a real jump larger than the window).
  Ids that go back (a sim restarted with ``first_episode_id:=0``) stay ``old``: ignored.
* :class:`StreamFront` (recorder, learner): nodes that may receive an env's messages in any
  order (two topics, a shuffled replay). Keys at or behind the front (the newest taken) or
  within ``window`` of it are taken; keys far ahead are *parked* (at most ``max_parked``,
  the farthest dropped and counted) until their successor arrives too: two consecutive
  messages far ahead are a real jump (a restarted sim) and are taken; a lone stray never
  moves the front, so it cannot make the real stream look old.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Generic, NamedTuple, TypeVar

import numpy as np

from chpo_ros.messages.conversions import ActionData, ObservationData, TransitionData

Key = tuple[int, int]
T = TypeVar("T")

MAX_EPISODE_ID = 2**63 - 1
"""Largest accepted ``episode_id`` (ids must fit an int64 in the learner's arrays)."""
ID_WINDOW = 16
"""Steps an observation may be ahead of the newest one of its env (lockstep: 1; real time
loses a few when a reader lags: its queue holds 10)."""
RESYNC_AFTER = 3
"""Consecutive rejected observations that follow each other and are then taken as the
stream (:class:`IdWindow`)."""
MAX_PARKED = 64
"""Messages far ahead a :class:`StreamFront` keeps while waiting for their successor."""
LOG_PERIOD_S = 1.0
"""At most one log line per env and reason in this many seconds (:class:`Rejections`)."""
NONFINITE_OBS = ("reject", "clip")
"""What a non-finite ``Observation.obs`` value becomes (module docstring)."""

REASONS = {
    "obs_length": "Observation.obs has the wrong length",
    "obs_nonfinite": "Observation.obs holds NaN or inf (nonfinite_obs: reject)",
    "reward_nonfinite": "reward is NaN or inf",
    "cost_count": "costs has the wrong length",
    "cost_nonfinite": "a cost is NaN or inf",
    "cost_negative": "a cost is < 0",
    "ids_range": "episode_id >= 2**63",
    "ids_far": "ids far ahead of the env's stream",
    "params_length": "HybridAction.params has the wrong length",
    "params_nonfinite": "HybridAction.params holds NaN or inf",
    "discrete_range": "discrete is outside [0, K)",
    "source": "HybridAction.source is not a known source (policy, fallback, operator)",
    "next_obs_length": "Transition.next_obs has the wrong length",
    "next_obs_nonfinite": "Transition.next_obs holds NaN or inf",
    "spec_mismatch": "a re-published TaskSpec with other shapes",
    "undecodable": "not a sample of this message layout",
    "backend": "refused by the backend's check_action",
}
"""Every rejection reason, with what it means (the counters' keys)."""


class Problem(NamedTuple):
    """Why a message is rejected: a :data:`REASONS` key and the field with its value."""

    reason: str
    detail: str


class InputSpec(NamedTuple):
    """What an env's messages must match (from its TaskSpec, or a network's shape)."""

    obs_dim: int
    num_costs: int
    num_discrete: int = 0
    """0: not checked."""
    num_params: int = -1
    """-1: not checked."""
    obs_low: np.ndarray | None = None
    """``(obs_dim,)`` or None (unknown): the ``clip`` policy's bounds."""
    obs_high: np.ndarray | None = None

    @classmethod
    def of(cls, spec: Any) -> InputSpec:
        """From a :class:`~chpo_ros.messages.conversions.TaskSpecData` (empty bounds: unknown)."""
        low, high = np.asarray(spec.obs_low), np.asarray(spec.obs_high)
        return cls(int(spec.obs_dim), int(spec.num_costs), int(spec.num_discrete),
                   int(spec.num_params), low if low.size else None, high if high.size else None)

    def same_shape(self, other: InputSpec) -> bool:
        return self[:4] == other[:4]


def check_nonfinite_policy(value: str, name: str = "nonfinite_obs") -> str:
    if value not in NONFINITE_OBS:
        raise ValueError(f"parameter {name} must be one of {NONFINITE_OBS}, got {value!r}")
    return value


# ---------------------------------------------------------------------------- values
def _first_nonfinite(values: np.ndarray) -> int | None:
    """Index of the first NaN / inf of a 1-D array, or None. Per message, so the common
    all-finite case is one pass over a Python list (a few times faster than ``np.isfinite``
    on these short vectors): a float32 array's float64 sum cannot overflow, so it is finite
    exactly when every value is."""
    items = values.tolist()
    if values.dtype == np.float32:
        if math.isfinite(sum(items)):
            return None
    elif all(map(math.isfinite, items)):
        return None
    return next(i for i, x in enumerate(items) if not math.isfinite(x))


def _check_costs(costs: np.ndarray, num_costs: int, field: str) -> Problem | None:
    items = costs.tolist()
    if len(items) != num_costs:
        return Problem("cost_count", f"{field} has {len(items)} value(s), the TaskSpec "
                       f"names {num_costs}")
    if not all(map(math.isfinite, items)):
        i = next(i for i, x in enumerate(items) if not math.isfinite(x))
        return Problem("cost_nonfinite", f"{field}[{i}] = {items[i]}")
    if items and min(items) < 0:
        i = items.index(min(items))
        return Problem("cost_negative", f"{field}[{i}] = {items[i]} (costs must be >= 0)")
    return None


def clip_nonfinite(obs: np.ndarray, low: np.ndarray | None, high: np.ndarray | None,
                   field: str = "Observation.obs") -> np.ndarray | Problem:
    """``obs`` with ``+inf`` / ``-inf`` replaced by ``high`` / ``low`` of their entry (a new
    array), or the :class:`Problem` of the first value that cannot be (NaN, or no finite
    bound)."""
    bad = np.flatnonzero(~np.isfinite(obs))
    out = np.array(obs, dtype=np.float32)
    for i in bad.tolist():
        value = float(obs[i])
        bound = None if math.isnan(value) else (high if value > 0 else low)
        limit = float(bound[i]) if bound is not None else math.nan
        if not math.isfinite(limit):
            why = "NaN is never clipped" if math.isnan(value) else "no finite obs bound"
            return Problem("obs_nonfinite", f"{field}[{i}] = {value} ({why})")
        out[i] = limit
    return out


def check_observation(obs: ObservationData, spec: InputSpec, nonfinite: str = "reject"
                      ) -> ObservationData | Problem:
    """``obs`` if it is valid (with ``nonfinite == "clip"``: possibly clipped), else the
    :class:`Problem` (module docstring)."""
    if obs.episode_id > MAX_EPISODE_ID:
        return Problem("ids_range", f"episode_id = {obs.episode_id} (must be < 2**63)")
    values = obs.obs
    if values.shape[0] != spec.obs_dim:
        return Problem("obs_length", f"Observation.obs has {values.shape[0]} value(s), "
                       f"obs_dim is {spec.obs_dim}")
    if not math.isfinite(obs.reward):
        return Problem("reward_nonfinite", f"Observation.reward = {obs.reward}")
    problem = _check_costs(obs.costs, spec.num_costs, "Observation.costs")
    if problem is not None:
        return problem
    i = _first_nonfinite(values)
    if i is None:
        return obs
    if nonfinite != "clip":
        return Problem("obs_nonfinite", f"Observation.obs[{i}] = {values[i]}")
    clipped = clip_nonfinite(values, spec.obs_low, spec.obs_high)
    if isinstance(clipped, Problem):
        return clipped
    return obs._replace(obs=clipped)


def check_action_values(discrete: int, params: np.ndarray, num_discrete: int, num_params: int,
                        field: str = "HybridAction") -> Problem | None:
    """The :class:`Problem` of an action's ``discrete`` / ``params``, or None."""
    if params.shape[0] != num_params:
        return Problem("params_length", f"{field}.params has {params.shape[0]} value(s), "
                       f"num_params is {num_params}")
    i = _first_nonfinite(params)
    if i is not None:
        return Problem("params_nonfinite", f"{field}.params[{i}] = {params[i]}")
    if not 0 <= discrete < num_discrete:
        return Problem("discrete_range", f"{field}.discrete = {discrete} (K = {num_discrete})")
    return None


def check_action(action: ActionData, spec: InputSpec) -> Problem | None:
    """The :class:`Problem` of an action (ids range, then content), or None."""
    if action.episode_id > MAX_EPISODE_ID:
        return Problem("ids_range", f"episode_id = {action.episode_id} (must be < 2**63)")
    return check_action_values(action.discrete, np.asarray(action.params), spec.num_discrete,
                               spec.num_params)


def check_transition(t: TransitionData, spec: InputSpec) -> Problem | None:
    """The :class:`Problem` of a transition, or None (module docstring)."""
    if t.episode_id > MAX_EPISODE_ID:
        return Problem("ids_range", f"episode_id = {t.episode_id} (must be < 2**63)")
    for name, reason in (("obs", "obs"), ("next_obs", "next_obs")):
        values = np.asarray(getattr(t, name))
        if values.shape != (spec.obs_dim,):
            return Problem(f"{reason}_length", f"Transition.{name} has shape {values.shape}, "
                           f"obs_dim is {spec.obs_dim}")
        i = _first_nonfinite(values)
        if i is not None:
            return Problem(f"{reason}_nonfinite", f"Transition.{name}[{i}] = {values[i]}")
    if not math.isfinite(t.reward):
        return Problem("reward_nonfinite", f"Transition.reward = {t.reward}")
    problem = _check_costs(np.asarray(t.costs), spec.num_costs, "Transition.costs")
    if problem is not None:
        return problem
    if spec.num_params >= 0:
        return check_action_values(int(t.discrete), np.asarray(t.params), spec.num_discrete,
                                   spec.num_params, "Transition")
    return None


# ------------------------------------------------------------------------------ counts
@dataclass
class Rejections:
    """Rejected messages of one env, per reason, and when to log them (rate-limited)."""

    env: str = ""
    period: float = LOG_PERIOD_S
    counts: dict[str, int] = field(default_factory=dict)
    _logged_at: dict[str, float] = field(default_factory=dict)
    _since_log: dict[str, int] = field(default_factory=dict)

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def add(self, problem: Problem, now: float, what: str = "message") -> str | None:
        """Count ``problem``; returns the line to log, or None while rate-limited (the next
        line says how many were not logged)."""
        reason = problem.reason
        self.counts[reason] = self.counts.get(reason, 0) + 1
        self._since_log[reason] = self._since_log.get(reason, 0) + 1
        last = self._logged_at.get(reason)
        if last is not None and now - last < self.period:
            return None
        quiet = self._since_log[reason] - 1
        self._logged_at[reason] = now
        self._since_log[reason] = 0
        more = f" ({quiet} more since the last line)" if quiet else ""
        return (f"[{self.env}] {what} rejected ({reason}): {problem.detail}; "
                f"{self.counts[reason]} so far{more}")

    def as_dict(self) -> dict[str, int]:
        return dict(sorted(self.counts.items()))


# --------------------------------------------------------------------------------- ids
def _ahead_within(front: Key, key: Key, window: int, episodes: int | None) -> bool:
    """``key`` is after ``front`` and near it: the same episode at most ``window`` steps on,
    or a later episode (at most ``episodes`` on; None: any) at most ``window`` steps in."""
    if key[0] == front[0]:
        return front[1] < key[1] <= front[1] + window
    if key[0] < front[0]:
        return False
    return (episodes is None or key[0] - front[0] <= episodes) and key[1] <= window


class IdWindow:
    """The policy's guard against stray ids of one env (module docstring)."""

    def __init__(self, window: int = ID_WINDOW, resync_after: int = RESYNC_AFTER,
                 kept: int = 8):
        if window < 1 or resync_after < 2:
            raise ValueError(f"need window >= 1 and resync_after >= 2, got {window}, "
                             f"{resync_after}")
        self.window = window
        self.resync_after = resync_after
        self.kept = kept
        self.newest: Key | None = None
        self._before: list[Key] = []
        """Where the stream was before each jump not yet confirmed (a jump is any step but
        the successor of the newest; the successor of the jump's target confirms it)."""
        self._far: Key | None = None
        self._far_run = 0

    def check(self, key: Key) -> str:
        """``new`` (take it), ``resync`` (take it: the stream came back after a stray jump, or
        jumped further than the window), ``old`` (at or behind the newest: ignore) or
        ``far`` (rejected)."""
        newest = self.newest
        if newest is None:
            self._take(key)
            return "new"
        if key == (newest[0], newest[1] + 1):
            self._before.clear()  # the stream confirms where it is
            self._take(key)
            return "new"
        if key > newest:
            if _ahead_within(newest, key, self.window, None):
                self._before = [*self._before, newest][-self.kept:]
                self._take(key)
                return "new"
            run = self._far
            self._far_run = (self._far_run + 1 if run is not None and
                             _ahead_within(run, key, self.window, None) else 1)
            self._far = key
            if self._far_run >= self.resync_after:  # a real jump beyond the window
                return self._resync(key)
            return "far"
        if any(_ahead_within(before, key, self.window, None) for before in self._before):
            return self._resync(key)
        return "old"

    def _resync(self, key: Key) -> str:
        self._before.clear()
        self._take(key)
        return "resync"

    def _take(self, key: Key) -> None:
        self.newest = key
        self._far, self._far_run = None, 0


class StreamFront(Generic[T]):
    """Forward guard of one env's stream for a node that may get it out of order (module
    docstring): :meth:`admit` returns what to take now; far keys wait (parked)."""

    def __init__(self, window: int = ID_WINDOW, episodes: int = ID_WINDOW,
                 max_parked: int = MAX_PARKED,
                 on_drop: Callable[[Key, T], None] | None = None):
        self.window = window
        self.episodes = episodes
        self.max_parked = max_parked
        self.front: Key | None = None
        self.parked: dict[Key, T] = {}
        self.jumps = 0
        """Times two consecutive far messages moved the front (a restarted sim, ...)."""
        self._on_drop = on_drop or (lambda key, item: None)

    def near(self, key: Key) -> bool:
        """``key`` may be taken now: no front yet, at or behind it, or close ahead."""
        front = self.front
        return front is None or key <= front or _ahead_within(front, key, self.window,
                                                              self.episodes)

    def admit(self, key: Key, item: T) -> list[tuple[Key, T]]:
        """The items to take now, in key order: ``[(key, item)]`` if near; else parked, and
        if a neighbour step is parked too, the whole consecutive chain around ``key``."""
        if self.near(key):
            self.advance(key)
            return [(key, item)]
        self.parked[key] = item
        low = high = key[1]
        while (key[0], low - 1) in self.parked:
            low -= 1
        while (key[0], high + 1) in self.parked:
            high += 1
        if high > low:
            self.jumps += 1
            self.advance((key[0], high))
            return [((key[0], s), self.parked.pop((key[0], s))) for s in range(low, high + 1)]
        if len(self.parked) > self.max_parked:
            far = max(self.parked)
            self._on_drop(far, self.parked.pop(far))
        return []

    def advance(self, key: Key) -> None:
        if self.front is None or key > self.front:
            self.front = key

    def take_parked(self, key: Key) -> T | None:
        return self.parked.pop(key, None)

    def drop_all(self) -> None:
        for key, item in list(self.parked.items()):
            self._on_drop(key, item)
        self.parked.clear()

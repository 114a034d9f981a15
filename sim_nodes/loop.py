"""The sim's loop contract as pure state machines (no rclpy): docs/ros.md, "The loop".

Both cores own an :class:`~sim_nodes.backends.EnvBackend`, the ids of the current episode
and step, and :class:`SimStats`. They take the time ``now`` (seconds, any monotonic clock)
as an argument and return the :class:`~chpo_ros.messages.conversions.ObservationData` to publish, so
they are tested without ROS and without sleeping; the node only converts and delegates.

**Lockstep** (:class:`LockstepLoop`): after publishing ``Observation(e, k)`` the core waits
for the ``HybridAction`` with exactly ``(e, k)``.

* Valid action -> one step, publish ``(e, k + 1)`` with that step's reward, costs and flags.
* Same ids, bad content (wrong length, NaN/inf, ``k`` out of range, a ``source`` that is
  not one of the ``SOURCE_*`` constants) -> rejected: the task's fallback action is applied
  at once, ``(e, k + 1)`` has ``fallback_applied`` and
  ``action_rejected``; ``stats.actions_rejected`` counts it, ``stats.last_rejection`` says why.
* Ids of a step already taken (late, duplicate, older episode) -> ignored,
  ``stats.actions_stale``; ids that cannot be answered yet (a future step or episode) ->
  ignored, ``stats.actions_wrong_ids``, and if the step then times out its observation also
  carries ``action_rejected``.
* No valid action ``action_timeout`` seconds after the observation (``on_timeout``) -> the
  fallback is applied, ``fallback_applied``, ``stats.timeouts``. ``action_timeout = 0``
  waits forever.

**Real time** (:class:`RealtimeLoop`): ``on_tick`` steps at the node's rate with the latest
valid action of the current episode (zero-order hold); an action received more than
``action_timeout`` ago, or none, gives the fallback (``fallback_applied``); a rejected action
drops the hold (fallback at the next tick, ``action_rejected``). A backend with a
``command(k, p)`` method (a robot) gets every accepted action when it arrives and the
fallback when the hold expires; its ``step`` then only measures (docs/robot_bridge.md).

**Seeds**: an explicit ``reset(seed)`` seeds the env; later automatic resets continue its
generator (as headless training does), or with ``seed_stride = S > 0`` re-seed episode ``j``
with ``seed + j S`` (as headless evaluation does: each episode a fresh env seeded in turn).

**Unknown sources** (both cores): an action whose ``source`` is not ``SOURCE_POLICY``,
``SOURCE_FALLBACK`` or ``SOURCE_OPERATOR`` comes from a sender that does not follow the
message definition (another version, a bug, a spoofer), so nothing vouches for its ``k`` and
``p``: it is rejected like any bad content (fallback, ``action_rejected``,
``stats.actions_rejected``, ``stats.last_rejection`` naming the value), not applied with a
flag. A robot then never moves on a command of unknown origin.

**Timing** (both cores): an action's *latency* is its arrival time minus the publication
time of the observation it answers, which the node reports with :meth:`sent` just before it
publishes (the core's own ``now`` is earlier: before the env step, the reset and the
encoding). It is what a bare ping-pong measures. The lockstep deadline counts from the same
moment. The *step period* is the time between consecutive steps (its mean is 1 / steps/s);
it also holds the sim's own work, so it is the quantity to compare with a step budget.

**Episodes**: step 0 of an episode has reward 0 and no flags. When a step ends the episode
(``terminated``, or ``truncated`` by ``max_episode_steps``), the core returns the terminal
observation ``(e, T)`` (which no action answers) followed by ``(e + 1, 0)`` from an automatic
reset, unless ``max_episodes`` episodes are complete: then ``finished`` is set.
"""

from __future__ import annotations

import collections
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from chpo_ros.logic.validation import check_action_values
from chpo_ros.messages.conversions import SOURCES, ActionData, ObservationData
from sim_nodes.backends import EnvBackend

_PUBLISH_TIMES_KEPT = 64


def _percentiles(samples: collections.deque[float]) -> dict[str, Any]:
    values = np.asarray(samples)
    if values.size == 0:
        return {"count": 0}
    return {"count": int(values.size), "p50": float(np.percentile(values, 50)),
            "p99": float(np.percentile(values, 99)), "max": float(values.max())}


@dataclass
class SimStats:
    """Counters of a sim core (logged by the node)."""

    steps: int = 0
    episodes: int = 0
    """Completed episodes."""
    resets: int = 0
    actions_applied: int = 0
    actions_rejected: int = 0
    """Right ids, invalid content: replaced by the fallback."""
    actions_stale: int = 0
    """Answers to a step already taken (late, duplicate, older episode): ignored."""
    actions_wrong_ids: int = 0
    """Ids no step can have yet (a future step or episode): ignored."""
    timeouts: int = 0
    """Steps with no valid action in time: fallback."""
    fallbacks: int = 0
    """Steps that applied the fallback action (rejections + timeouts)."""
    last_rejection: str = ""
    rejections: dict[str, int] = field(default_factory=dict)
    """``actions_rejected`` per reason (``chpo_ros.logic.validation.REASONS``; ``backend``: the
    backend's own limits)."""

    def reject(self, reason: str, message: str) -> None:
        self.actions_rejected += 1
        self.last_rejection = message
        self.rejections[reason] = self.rejections.get(reason, 0) + 1

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class _LoopBase:
    def __init__(self, backend: EnvBackend, *, action_timeout: float = 1.0,
                 max_episode_steps: int = 0, max_episodes: int = 0, seed_stride: int = 0,
                 first_episode_id: int = 0):
        if action_timeout < 0:
            raise ValueError(f"action_timeout must be >= 0, got {action_timeout}")
        if seed_stride < 0:
            raise ValueError(f"seed_stride must be >= 0, got {seed_stride}")
        if not 0 <= first_episode_id < 2**63:
            raise ValueError(f"first_episode_id must be in [0, 2**63), got {first_episode_id}")
        self.seed_stride = int(seed_stride)
        """> 0: every automatic reset re-seeds, episode ``j`` after a seeded reset with
        ``s`` getting ``s + j * seed_stride`` (a fresh env per episode, as headless
        evaluation runs them); 0: later episodes continue the env's generator."""
        self._seed_base: int | None = None
        self._seeded_episodes = 0
        self.backend = backend
        self.spec = backend.spec
        self.action_timeout = float(action_timeout)
        self.max_episode_steps = int(max_episode_steps)
        self.max_episodes = int(max_episodes)
        self.stats = SimStats()
        self.episode_id = int(first_episode_id) - 1
        """Id of the current episode; the first reset makes it ``first_episode_id`` (the node
        passes a start-up time, so that a restarted sim's ids continue above its old ones)."""
        self.step_id = 0
        self.finished = False
        self.started = False
        self._fallback = (int(self.spec.fallback_discrete),
                          np.asarray(self.spec.fallback_params, dtype=np.float64))
        self.latencies: collections.deque[float] = collections.deque(maxlen=100_000)
        """Seconds from an observation's publication to the arrival of its action."""
        self.first_step_latencies: collections.deque[float] = collections.deque(maxlen=10_000)
        """The same for step 0 of each episode (also in ``latencies``): in one process, the
        answer to a first observation waits until the terminal one before it is handled."""
        self.step_periods: collections.deque[float] = collections.deque(maxlen=100_000)
        """Seconds between consecutive steps of an episode run (module docstring)."""
        self._last_step_at: float | None = None

    @property
    def current(self) -> tuple[int, int]:
        """``(episode_id, step_id)`` of the last published observation."""
        return self.episode_id, self.step_id

    def reset(self, seed: int | None = None, now: float = 0.0) -> ObservationData:
        """Start a new episode (``episode_id + 1``, step 0); returns its first observation.

        ``seed=None`` continues the generator, or with ``seed_stride`` re-seeds with the next
        seed of the last explicit one."""
        if seed is not None:
            self._seed_base, self._seeded_episodes = int(seed), 0
        elif self.seed_stride and self._seed_base is not None:
            seed = self._seed_base + self.seed_stride * self._seeded_episodes
        obs = self.backend.reset(seed)
        self._seeded_episodes += 1
        self.episode_id += 1
        self.step_id = 0
        self.stats.resets += 1
        self.started = True
        self.finished = False
        self._last_step_at = None  # an automatic reset sets it again (``_step``)
        data = ObservationData(self.episode_id, 0, obs, 0.0,
                               np.zeros(self.spec.num_costs))
        self._published(data, now)
        return data

    def _published(self, data: ObservationData, now: float) -> None:
        """Hook: an observation the caller will publish (``now`` or, via ``sent``, later)."""

    def sent(self, data: ObservationData, now: float) -> None:
        """The caller publishes ``data`` (not terminal) at ``now``: its action's latency,
        and in lockstep its deadline, count from here (module docstring, "Timing")."""
        self._published(data, now)

    def _record_latency(self, action: ActionData, seconds: float) -> None:
        self.latencies.append(seconds)
        if action.step_id == 0:
            self.first_step_latencies.append(seconds)

    def latency_summary(self, clear: bool = True) -> dict[str, Any]:
        """``count``, ``p50``, ``p99``, ``max`` of the action latencies (seconds), and
        ``first_step`` / ``step_period``: the same keys for the step-0 latencies and the
        step periods (``{"count": 0}`` without samples)."""
        out = _percentiles(self.latencies)
        out["first_step"] = _percentiles(self.first_step_latencies)
        out["step_period"] = _percentiles(self.step_periods)
        if clear:
            self.latencies.clear()
            self.first_step_latencies.clear()
            self.step_periods.clear()
        return out

    def _reason(self, action: ActionData) -> str:
        """Why ``_check`` refused ``action``, as a counter key."""
        if action.source not in SOURCES:
            return "source"
        problem = check_action_values(action.discrete, np.asarray(action.params),
                                      self.spec.num_discrete, self.spec.num_params)
        return "backend" if problem is None else problem.reason

    def _check(self, action: ActionData) -> tuple[int, np.ndarray] | str:
        if action.source not in SOURCES:
            return (f"action field 'source' must be one of {SOURCES} (policy, fallback, "
                    f"operator), got {action.source}")
        try:
            return self.backend.check_action(action.discrete, action.params)
        except ValueError as err:
            return str(err)

    def _step(self, k: int, p: np.ndarray, now: float, *, fallback: bool, rejected: bool
              ) -> list[ObservationData]:
        if self._last_step_at is not None:
            self.step_periods.append(now - self._last_step_at)
        limit = self.max_episode_steps
        result = self.backend.step(k, p, truncate=bool(limit and self.step_id + 1 >= limit))
        self.step_id += 1
        self.stats.steps += 1
        if fallback:
            self.stats.fallbacks += 1
        data = ObservationData(self.episode_id, self.step_id, result.obs, result.reward,
                               result.costs, result.terminated, result.truncated,
                               result.success, fallback, rejected)
        if not data.done:
            self._published(data, now)
            self._last_step_at = now
            return [data]
        self.stats.episodes += 1
        if self.max_episodes and self.stats.episodes >= self.max_episodes:
            self.finished = True
            return [data]
        first = self.reset(None, now)
        self._last_step_at = now
        return [data, first]


class LockstepLoop(_LoopBase):
    """Lockstep pairing by ``(episode_id, step_id)`` (module docstring)."""

    def __init__(self, backend: EnvBackend, **kwargs: Any):
        super().__init__(backend, **kwargs)
        self.deadline: float | None = None
        self._published_at = 0.0
        self._wrong_ids_seen = False

    @property
    def pending(self) -> tuple[int, int] | None:
        """Ids the next action must carry, or ``None`` (not started / finished)."""
        return None if self.finished or not self.started else self.current

    def _published(self, data: ObservationData, now: float) -> None:
        self._published_at = now
        self._wrong_ids_seen = False
        self.deadline = now + self.action_timeout if self.action_timeout > 0 else None

    def set_action_timeout(self, seconds: float) -> None:
        """Change the timeout; the current step's deadline moves with it."""
        if seconds < 0:
            raise ValueError(f"action_timeout must be >= 0, got {seconds}")
        self.action_timeout = float(seconds)
        if self.pending is not None:
            self.deadline = self._published_at + seconds if seconds > 0 else None

    def on_action(self, action: ActionData, now: float) -> list[ObservationData]:
        """An action arrived; returns the observations to publish (empty if ignored)."""
        pending = self.pending
        key = (action.episode_id, action.step_id)
        if pending is None or key < pending:
            self.stats.actions_stale += 1
            return []
        if key != pending:
            self.stats.actions_wrong_ids += 1
            self.stats.last_rejection = f"action ids {key} cannot answer step {pending}"
            self._wrong_ids_seen = True
            return []
        self._record_latency(action, now - self._published_at)
        checked = self._check(action)
        if isinstance(checked, str):
            self.stats.reject(self._reason(action), checked)
            return self._step(*self._fallback, now, fallback=True, rejected=True)
        self.stats.actions_applied += 1
        return self._step(*checked, now, fallback=False, rejected=False)

    def on_timeout(self, now: float) -> list[ObservationData]:
        """Apply the fallback if the pending step's deadline has passed (else nothing)."""
        if self.pending is None or self.deadline is None or now < self.deadline:
            return []
        self.stats.timeouts += 1
        return self._step(*self._fallback, now, fallback=True, rejected=self._wrong_ids_seen)


class RealtimeLoop(_LoopBase):
    """Timer-driven stepping with zero-order hold of the latest valid action."""

    def __init__(self, backend: EnvBackend, **kwargs: Any):
        super().__init__(backend, **kwargs)
        self._held: tuple[int, np.ndarray, float] | None = None
        self._rejected = False
        self._published_times: collections.OrderedDict[tuple[int, int], float] = (
            collections.OrderedDict())

    def _published(self, data: ObservationData, now: float) -> None:
        if data.step_id == 0:
            self._held = None
        self._published_times[(data.episode_id, data.step_id)] = now
        while len(self._published_times) > _PUBLISH_TIMES_KEPT:
            self._published_times.popitem(last=False)

    def on_action(self, action: ActionData, now: float) -> None:
        """Hold a valid action of the current episode; ids of another episode are ignored."""
        if self.finished or not self.started:
            self.stats.actions_stale += 1
            return
        if action.episode_id != self.episode_id or action.step_id > self.step_id:
            if (action.episode_id, action.step_id) < self.current:
                self.stats.actions_stale += 1
            else:
                self.stats.actions_wrong_ids += 1
                self.stats.last_rejection = (f"action ids {(action.episode_id, action.step_id)}"
                                             f" cannot answer step {self.current}")
            return
        sent = self._published_times.get((action.episode_id, action.step_id))
        if sent is not None:
            self._record_latency(action, now - sent)
        checked = self._check(action)
        if isinstance(checked, str):
            self.stats.reject(self._reason(action), checked)
            self._held = None
            self._rejected = True
            return
        self._held = (checked[0], checked[1], now)
        self._command(checked[0], checked[1])

    def _command(self, k: int, p: np.ndarray) -> None:
        """Forward an action to a backend that actuates on arrival (a robot, see
        ``sim_nodes.robot_bridge_template``); simulators have no ``command``."""
        command = getattr(self.backend, "command", None)
        if command is not None:
            command(k, p)

    def on_tick(self, now: float) -> list[ObservationData]:
        """One step with the held action (or the fallback); returns what to publish."""
        if self.finished or not self.started:
            return []
        held = self._held
        rejected, self._rejected = self._rejected, False
        if held is not None and now - held[2] <= self.action_timeout:
            self.stats.actions_applied += 1
            return self._step(held[0], held[1], now, fallback=False, rejected=rejected)
        self.stats.timeouts += 1
        self._held = None
        self._command(*self._fallback)
        return self._step(*self._fallback, now, fallback=True, rejected=rejected)

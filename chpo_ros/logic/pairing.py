"""Pairing observations and actions into transitions by ``(episode_id, step_id)`` (no rclpy).

The recorder receives ``Observation(e, k)``, ``HybridAction(e, k)`` and ``Observation(e, k+1)``
on two topics, so in any order. Step ``(e, k)`` is complete when both observations are in
and either the action is in or ``Observation(e, k+1).fallback_applied`` says the sim applied
its fallback instead (then any policy action for that step is *superseded*).

Nothing is dropped silently; :class:`JoinStats` counts

* ``unpaired_observations``: non-terminal observations whose step never completed, purged
  once their episode is two episodes old (e.g. an episode cut by ``reset_task``);
* ``unpaired_actions``: actions that never met their observation pair (an answer to a
  terminal observation or to a purged step, ids ahead of every observation, ...);
* ``superseded_actions``: policy actions for steps where the fallback was applied;
* ``duplicates``: a second observation or action with the same ids (of two actions with
  the same ids the first is kept, unless it arrived before its observation and the second
  after: the sim ignores an action whose observation it has not published yet);
* ``open_at_close``: steps still waiting at :meth:`close` (normally the last observation);
* ``jumps``: times the stream's ids jumped far ahead and were taken (a restarted sim).

**Stray ids never stall the pairing.** Only observations move the env's stream forward (its
*front*, :class:`~chpo_ros.logic.validation.StreamFront`), and only to ids near it: the same
episode at most ``window`` steps on, or the next episode near its start. An observation far
ahead waits (at most ``max_parked``) until its successor arrives too (two in a row: a
restarted sim, taken); a lone stray is counted as unpaired when it is pushed out or at
:meth:`close`, and never makes the real stream look old. An action ahead of every
observation waits for its observation in a bounded buffer of its own (``max_parked``, the
farthest dropped and counted), so a flood of actions with future ids can neither move the
episode nor push real steps out of the ``max_pending`` bound.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

from chpo_ros.logic.validation import ID_WINDOW, MAX_PARKED, StreamFront

Key = tuple[int, int]
Joined = tuple[Any, Any, Any]
"""``(observation k, action k or None for the fallback, observation k + 1)`` messages."""


@dataclass
class JoinStats:
    transitions: int = 0
    fallback_transitions: int = 0
    unpaired_observations: int = 0
    unpaired_actions: int = 0
    superseded_actions: int = 0
    duplicates: int = 0
    open_at_close: int = 0
    jumps: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


def _done(msg: Any) -> bool:
    return bool(msg.terminated or msg.truncated)


class TransitionJoiner:
    """Joins one env's messages (see the module docstring); thread-unsafe, like a callback."""

    def __init__(self, *, max_pending: int = 10_000,
                 on_unpaired: Callable[[str, Key], None] | None = None,
                 window: int = ID_WINDOW, max_parked: int = MAX_PARKED):
        self.max_pending = max_pending
        self.max_parked = max_parked
        self.stats = JoinStats()
        self._obs: dict[Key, Any] = {}
        self._act: dict[Key, Any] = {}
        self._act_early: dict[Key, bool] = {}
        """Whether the action arrived before its observation."""
        self._ahead: dict[Key, Any] = {}
        """Actions ahead of every observation, waiting for theirs (bounded)."""
        self._completed: dict[Key, bool] = {}
        """Completed steps -> whether the fallback was applied."""
        self._newest_episode = -1
        self._on_unpaired = on_unpaired or (lambda kind, key: None)
        self._front: StreamFront[Any] = StreamFront(
            window, episodes=1, max_parked=max_parked,
            on_drop=lambda key, msg: self._unpaired("observation", key, msg))

    # -- input ------------------------------------------------------------------------------
    def add_observation(self, msg: Any) -> list[Joined]:
        key = (int(msg.episode_id), int(msg.step_id))
        if key in self._obs or key in self._completed or key in self._front.parked:
            self.stats.duplicates += 1
            return []
        if key[0] < self._newest_episode - 1:
            self._unpaired("observation", key, msg)
            return []
        jumps = self._front.jumps
        out = []
        for taken_key, taken in self._front.admit(key, msg):
            out += self._take_observation(taken_key, taken)
        self.stats.jumps += self._front.jumps - jumps
        self._bound()
        return out

    def _take_observation(self, key: Key, msg: Any) -> list[Joined]:
        self._obs[key] = msg
        self._note_episode(key[0])
        waiting = self._ahead.pop(key, None)
        if waiting is not None and key not in self._act:
            self._act[key] = waiting
            self._act_early[key] = True
        out = []
        if key[1] > 0:
            out += self._try((key[0], key[1] - 1))
        if not _done(msg):
            out += self._try(key)
        self._release(key)
        return out

    def add_action(self, msg: Any) -> list[Joined]:
        key = (int(msg.episode_id), int(msg.step_id))
        if key in self._completed:
            if self._completed[key]:
                self.stats.superseded_actions += 1
            else:
                self.stats.duplicates += 1
            return []
        early = key not in self._obs
        if key in self._act or key in self._ahead:
            # Keep the first, unless it came before its observation and this one after: the
            # sim only takes an action once it has published the observation (an early one
            # with these ids was a wrong-ids answer the sim ignored).
            self.stats.duplicates += 1
            if self._act_early.get(key) and not early:
                self._act[key] = msg
                self._act_early[key] = False
            return []
        previous = (key[0], key[1] - 1)
        front = self._front.front
        behind = front is not None and key <= front
        if (not early or previous in self._obs or previous in self._completed
                or (behind and key[1] == 0 and key[0] >= self._newest_episode - 1)):
            self._act[key] = msg
            self._act_early[key] = early
            out = self._try(key)
            self._bound()
            return out
        if behind:
            # A step already passed that never completed (purged, cut by a reset, a
            # terminal observation's answer): it cannot pair any more.
            self.stats.unpaired_actions += 1
            self._on_unpaired("action", key)
            return []
        # Ids ahead of every observation: an answer that overtook its observation, or a
        # stray (the sim ignores those as wrong ids). Wait for the observation, bounded.
        self._ahead[key] = msg
        if len(self._ahead) > self.max_parked:
            self._drop_action(max(self._ahead))
        return []

    def close(self) -> JoinStats:
        """Count what is still waiting (open steps, unmatched actions) and forget it."""
        for key, msg in self._obs.items():
            if not _done(msg) and key not in self._completed:
                self.stats.open_at_close += 1
        self.stats.unpaired_actions += len(self._act)
        for key in self._act:
            self._on_unpaired("action", key)
        for key in list(self._ahead):
            self._drop_action(key)
        self._front.drop_all()
        self._obs.clear()
        self._act.clear()
        self._act_early.clear()
        self._completed.clear()
        return self.stats

    @property
    def pending(self) -> int:
        return len(self._obs) + len(self._act) + len(self._ahead) + len(self._front.parked)

    def stuck_steps(self, margin: int = 2) -> int:
        """Steps still waiting for their action or next observation although the stream is
        more than ``margin`` steps (or an episode) past them: transitions that will not
        come (counted as unpaired once purged)."""
        front = self._front.front
        if front is None:
            return 0
        return sum(1 for key, msg in self._obs.items()
                   if not _done(msg) and key not in self._completed
                   and (key[0] < front[0] or key[1] < front[1] - margin))

    @property
    def waiting_ahead(self) -> int:
        """Messages with ids ahead of the stream, waiting (counted as unpaired when pushed
        out or at :meth:`close`)."""
        return len(self._ahead) + len(self._front.parked)

    # -- internals --------------------------------------------------------------------------
    def _drop_action(self, key: Key) -> None:
        del self._ahead[key]
        self.stats.unpaired_actions += 1
        self._on_unpaired("action", key)

    def _try(self, key: Key) -> list[Joined]:
        start = self._obs.get(key)
        nxt = self._obs.get((key[0], key[1] + 1))
        if start is None or nxt is None or key in self._completed or _done(start):
            return []
        if nxt.fallback_applied:
            action = self._act.pop(key, None)
            self._act_early.pop(key, None)
            if action is not None:
                self.stats.superseded_actions += 1
            action = None
            self.stats.fallback_transitions += 1
        else:
            action = self._act.pop(key, None)
            self._act_early.pop(key, None)
            if action is None:
                return []
        self._completed[key] = nxt.fallback_applied
        self.stats.transitions += 1
        self._release(key)
        self._release((key[0], key[1] + 1))
        return [(start, action, nxt)]

    def _release(self, key: Key) -> None:
        """Forget observation ``key`` once it has served as start and as next observation."""
        msg = self._obs.get(key)
        if msg is None:
            return
        as_start_done = _done(msg) or key in self._completed
        as_next_done = key[1] == 0 or (key[0], key[1] - 1) in self._completed
        if as_start_done and as_next_done:
            del self._obs[key]

    def _unpaired(self, kind: str, key: Key, msg: Any) -> None:
        if kind == "observation" and (_done(msg) or key in self._completed):
            return
        self.stats.unpaired_observations += 1
        self._on_unpaired(kind, key)

    def _note_episode(self, episode: int) -> None:
        if episode <= self._newest_episode:
            return
        self._newest_episode = episode
        self._purge(lambda key: key[0] < episode - 1)

    def _purge(self, old: Callable[[Key], bool]) -> None:
        for key in [k for k in self._obs if old(k)]:
            self._unpaired("observation", key, self._obs.pop(key))
        for key in [k for k in self._act if old(k)]:
            del self._act[key]
            self._act_early.pop(key, None)
            self.stats.unpaired_actions += 1
            self._on_unpaired("action", key)
        for key in [k for k in self._completed if old(k)]:
            del self._completed[key]
        for key in [k for k in self._ahead if old(k)]:
            self._drop_action(key)
        for key in [k for k in self._front.parked if old(k)]:
            self._unpaired("observation", key, self._front.parked.pop(key))

    def _bound(self) -> None:
        """Keep at most ``max_pending`` waiting messages (the oldest go, counted)."""
        excess = self.pending - self.max_pending
        if excess > 0:
            oldest = sorted({*self._obs, *self._act})[:excess]
            cut = oldest[-1]
            self._purge(lambda key: key <= cut)

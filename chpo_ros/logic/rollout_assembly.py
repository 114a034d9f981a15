"""Recorded transitions -> one CHPO rollout of ``rollout_steps x num_envs`` (no rclpy).

The learner adds every ``Transition`` it receives (parsed, with its env index from the
transition's ``frame_id``, which the recorder copies from the sim's observation) to
:class:`RolloutAssembler`. A transition is **usable** for the current update when it comes
from the current policy version, its action was the policy's (``source == SOURCE_POLICY``,
no ``fallback_applied``) and its log-probabilities are finite. Transitions of older versions
are counted as ``stale`` and not used; fallback steps are counted and not used.

When every env has ``rollout_steps`` usable transitions, :meth:`RolloutAssembler.take`
returns them as ``(T, N, ...)`` arrays, each env's transitions ordered by ``(episode_id,
step_id)``, so that row ``t`` holds step ``t`` of every env exactly as headless
``CHPO.collect_rollout`` would have recorded it:

* ``final_obs[t]`` is the transition's ``next_obs`` (the observation the step led to,
  before any auto-reset), ``last_obs`` the ``next_obs`` of each env's last row. Where that
  row ended its episode headless has the next episode's first observation there instead;
  its value is never used (terminated: multiplied by 0; truncated: bootstrapped from
  ``final_obs``), so the rollout's advantages are the same.
* A gap between two usable transitions of one episode (a fallback step, a cut episode)
  marks the earlier one ``truncated`` for the buffer: its return is bootstrapped from its
  own ``next_obs`` instead of being chained to a step that did not follow it.

**Episode tallies** (``EpisodeTally``, what the cost estimate and ``progress.csv`` use) are
the undiscounted totals of each env's episodes, accumulated over *every* transition of the
env (any version or source: the env really took those steps) across rollouts; an episode
is reported by the rollout in which its last step is processed, ordered by (row, env) as
headless reports them. An episode seen from the middle (the learner started late, a
transition was lost) or cut without an end flag is not reported (counted as ``partial``).

**Input checks.** With ``inputs`` (the TaskSpec's shapes), every transition is checked
first (:func:`chpo_ros.logic.validation.check_transition`: shapes, every value finite, costs >= 0
and of the TaskSpec's count, ``discrete`` in range); one that fails is ``rejected``: counted
per env and reason (``rejections``), never in a rollout, its episode not reported. Ids far
ahead of an env's stream (more than ``rollout_steps + ID_WINDOW`` steps or episodes past
the newest) wait until their successor arrives (a restarted sim) and are otherwise dropped
as ``ids_far`` (:class:`~chpo_ros.logic.validation.StreamFront`): a stray cannot make every later
transition look late.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, NamedTuple

import numpy as np
import torch

from chpo_core.algos.episodes import EpisodeTally
from chpo_ros.logic.validation import (
    ID_WINDOW,
    MAX_PARKED,
    InputSpec,
    Problem,
    Rejections,
    StreamFront,
    check_transition,
)
from chpo_ros.messages.conversions import SOURCE_POLICY, TransitionData


class Rollout(NamedTuple):
    """What ``CHPO.record_step`` / ``finish_rollout`` take, over ``T`` rows and ``N`` envs."""

    obs: np.ndarray
    """``(T, N, D)`` float32."""
    k: np.ndarray
    """``(T, N)`` int64."""
    p: np.ndarray
    """``(T, N, P)`` float32."""
    log_prob_discrete: np.ndarray
    """``(T, N)`` float64."""
    log_prob_continuous: np.ndarray
    reward: np.ndarray
    """``(T, N)`` float64."""
    cost: np.ndarray
    """``(T, N, C)`` float64."""
    terminated: np.ndarray
    """``(T, N)`` bool."""
    truncated: np.ndarray
    """``(T, N)`` bool, including the gaps (module docstring)."""
    final_obs: np.ndarray
    """``(T, N, D)`` float32."""
    last_obs: np.ndarray
    """``(N, D)`` float32."""
    episodes: EpisodeTally
    version: int
    keys: np.ndarray
    """``(T, N, 2)`` ``(episode_id, step_id)`` of every row."""


@dataclass
class AssemblyStats:
    """Counters of an assembler (the learner logs them and reports ``stale``)."""

    received: int = 0
    used: int = 0
    stale: int = 0
    """Policy transitions of an older version (received late, or left over at an update)."""
    fallback: int = 0
    """Steps where the sim applied its fallback (or another non-policy source)."""
    future: int = 0
    """Policy transitions of a version newer than the learner's (another learner?)."""
    invalid: int = 0
    """Non-finite log-probabilities."""
    late: int = 0
    """Duplicates, or transitions at or before a step already consumed by a rollout."""
    rejected: int = 0
    """Failed the input checks, or ids far ahead dropped (per reason: ``rejections``)."""
    parked: int = 0
    """Ids far ahead, waiting for their successor (taken or rejected later)."""
    gaps: int = 0
    partial_episodes: int = 0
    episodes: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class _Run:
    """The running totals of one env's current episode."""

    def __init__(self, num_costs: int):
        self.num_costs = num_costs
        self.reset(None, complete=False)

    def reset(self, next_key: tuple[int, int] | None, complete: bool) -> None:
        self.next_key = next_key
        self.complete = complete
        self.steps = 0
        self.ret = 0.0
        self.cost = np.zeros(self.num_costs)
        self.length = 0


class RolloutAssembler:
    """Collects transitions of ``num_envs`` envs into rollouts (module docstring)."""

    def __init__(self, num_envs: int, rollout_steps: int, num_costs: int, version: int = 0,
                 *, inputs: InputSpec | None = None, env_names: list[str] | None = None,
                 on_reject: Callable[[int, str], None] | None = None):
        if num_envs < 1 or rollout_steps < 1:
            raise ValueError(f"need num_envs >= 1 and rollout_steps >= 1, got {num_envs}, "
                             f"{rollout_steps}")
        self.num_envs = num_envs
        self.rollout_steps = rollout_steps
        self.num_costs = num_costs
        self.version = int(version)
        self.stats = AssemblyStats()
        self.epoch_stale = 0
        """Stale transitions since the last :meth:`take` (the PolicyUpdate reports it)."""
        self._streams: list[list[TransitionData]] = [[] for _ in range(num_envs)]
        self._usable = [0] * num_envs
        self._keys: list[set[tuple[int, int]]] = [set() for _ in range(num_envs)]
        self._consumed: list[tuple[int, int] | None] = [None] * num_envs
        self._runs = [_Run(num_costs) for _ in range(num_envs)]
        if inputs is not None and inputs.num_costs != num_costs:
            raise ValueError(f"inputs has {inputs.num_costs} cost(s), num_costs is {num_costs}")
        self.inputs = inputs
        names = env_names or [f"env {i}" for i in range(num_envs)]
        self.rejections = [Rejections(name) for name in names]
        self._on_reject = on_reject or (lambda env, line: None)
        reach = rollout_steps + ID_WINDOW
        self._fronts: list[StreamFront[TransitionData]] = [
            StreamFront(reach, episodes=reach, max_parked=MAX_PARKED,
                        on_drop=functools.partial(self._drop_far, env))
            for env in range(num_envs)]
        self.now = 0.0
        """The caller's clock (seconds) for the rate-limited log lines."""

    # -- classification ---------------------------------------------------------------------
    def _usable_now(self, t: TransitionData) -> bool:
        return (t.policy_version == self.version and t.source == SOURCE_POLICY
                and not t.fallback_applied and math.isfinite(t.log_prob_discrete)
                and math.isfinite(t.log_prob_continuous))

    def reject(self, env: int, problem: Problem, what: str = "transition") -> str:
        """Count (and maybe log) a rejected message of env ``env``."""
        self.stats.rejected += 1
        line = self.rejections[env].add(problem, self.now, what)
        if line is not None:
            self._on_reject(env, line)
        return "rejected"

    def _drop_far(self, env: int, key: tuple[int, int], t: TransitionData) -> None:
        self.stats.parked -= 1
        self.reject(env, Problem("ids_far", f"{key}: far ahead of the newest "
                                  f"{self._fronts[env].front} and no successor came"))

    def add(self, env: int, t: TransitionData) -> str:
        """Add one transition of env ``env``; returns how it was classified: ``used``
        (usable now), ``stale``, ``fallback``, ``future``, ``invalid``, ``late``,
        ``rejected`` (input checks) or ``parked`` (ids far ahead, module docstring)."""
        self.stats.received += 1
        if self.inputs is not None:
            problem = check_transition(t, self.inputs)
            if problem is not None:
                return self.reject(env, problem._replace(
                    detail=f"{(t.episode_id, t.step_id)}: {problem.detail}"))
        key = (int(t.episode_id), int(t.step_id))
        if key in self._fronts[env].parked:
            self.stats.late += 1
            return "late"
        kind = "parked"
        for taken_key, taken in self._fronts[env].admit(key, t):
            if taken_key != key:
                self.stats.parked -= 1
                self._store(env, taken_key, taken)
            else:
                kind = self._store(env, key, t)
        if kind == "parked":
            self.stats.parked += 1
        return kind

    def _store(self, env: int, key: tuple[int, int], t: TransitionData) -> str:
        consumed = self._consumed[env]
        if consumed is not None and key <= consumed:
            self.stats.late += 1
            return "late"
        if key in self._keys[env]:
            self.stats.late += 1
            return "late"
        self._keys[env].add(key)
        self._streams[env].append(t)
        if t.source != SOURCE_POLICY or t.fallback_applied:
            self.stats.fallback += 1
            return "fallback"
        if t.policy_version < self.version:
            self.stats.stale += 1
            self.epoch_stale += 1
            return "stale"
        if t.policy_version > self.version:
            self.stats.future += 1
            return "future"
        if not (math.isfinite(t.log_prob_discrete) and math.isfinite(t.log_prob_continuous)):
            self.stats.invalid += 1
            return "invalid"
        self._usable[env] += 1
        return "used"

    def counts(self) -> list[int]:
        """Usable transitions per env so far."""
        return list(self._usable)

    def ready(self) -> bool:
        return all(n >= self.rollout_steps for n in self._usable)

    # -- the rollout ------------------------------------------------------------------------
    def take(self) -> Rollout:
        """The next rollout (requires :meth:`ready`); consumes its transitions."""
        if not self.ready():
            raise RuntimeError(f"not ready: usable transitions per env {self._usable}, need "
                               f"{self.rollout_steps}")
        n, steps = self.num_envs, self.rollout_steps
        rows: list[list[TransitionData]] = []
        ended: list[tuple[int, int, float, np.ndarray, int, bool]] = []
        for env in range(n):
            stream = sorted(self._streams[env], key=lambda t: (t.episode_id, t.step_id))
            taken: list[TransitionData] = []
            i = 0
            while len(taken) < steps:
                item = stream[i]
                i += 1
                usable = self._usable_now(item)
                done = self._tally(env, item)
                if done is not None:
                    ended.append((len(taken), env, *done))
                if usable:
                    taken.append(item)
            self._streams[env] = stream[i:]
            self._keys[env] = {(int(s.episode_id), int(s.step_id)) for s in stream[i:]}
            self._consumed[env] = (int(taken[-1].episode_id), int(taken[-1].step_id))
            self._usable[env] = sum(self._usable_now(t) for t in self._streams[env])
            rows.append(taken)
        self.stats.used += n * steps
        tally = EpisodeTally()
        for _, _, ret, cost, length, success in sorted(ended, key=lambda e: (e[0], e[1])):
            tally.add(np.array([ret]), cost[None, :], np.array([length]), np.array([success]))
        self.stats.episodes += len(ended)

        def col(name: str, dtype: type) -> np.ndarray:
            return np.array([[getattr(rows[e][t], name) for e in range(n)] for t in range(steps)],
                            dtype=dtype)

        def vec(name: str, dtype: type) -> np.ndarray:
            return np.stack([np.stack([np.asarray(getattr(rows[e][t], name), dtype=dtype)
                                       for e in range(n)]) for t in range(steps)])

        truncated = col("truncated", bool)
        terminated = col("terminated", bool)
        for e in range(n):
            for t in range(steps - 1):
                a, b = rows[e][t], rows[e][t + 1]
                if not (a.terminated or a.truncated) and (
                        (b.episode_id, b.step_id) != (a.episode_id, a.step_id + 1)):
                    truncated[t, e] = True
                    self.stats.gaps += 1
        final_obs = vec("next_obs", np.float32)
        keys = np.array([[(rows[e][t].episode_id, rows[e][t].step_id) for e in range(n)]
                         for t in range(steps)], dtype=np.int64)
        self.epoch_stale = 0
        return Rollout(
            obs=vec("obs", np.float32), k=col("discrete", np.int64), p=vec("params", np.float32),
            log_prob_discrete=col("log_prob_discrete", np.float64),
            log_prob_continuous=col("log_prob_continuous", np.float64),
            reward=col("reward", np.float64), cost=vec("costs", np.float64),
            terminated=terminated, truncated=truncated, final_obs=final_obs,
            last_obs=final_obs[-1].copy(), episodes=tally, version=self.version, keys=keys)

    def _tally(self, env: int, t: TransitionData
               ) -> tuple[float, np.ndarray, int, bool] | None:
        """Accumulate ``t`` into its env's episode; the totals if it ended the episode."""
        run = self._runs[env]
        key = (int(t.episode_id), int(t.step_id))
        if key != run.next_key:
            same_episode = run.next_key is not None and key[0] == run.next_key[0]
            if key[1] != 0 and same_episode and run.steps:
                run.complete = False  # a gap inside the episode: its totals are incomplete
            else:  # another episode: from its start, or seen from its middle
                if run.steps:
                    self.stats.partial_episodes += 1  # the previous one never ended
                run.reset(key, complete=key[1] == 0)
        run.steps += 1
        run.ret += t.reward
        run.cost = run.cost + np.asarray(t.costs, dtype=np.float64)
        run.length += 1
        run.next_key = (key[0], key[1] + 1)
        if not (t.terminated or t.truncated):
            return None
        result = (run.ret, run.cost.copy(), run.length, bool(t.success))
        complete = run.complete
        run.reset((key[0] + 1, 0), complete=True)
        if not complete:
            self.stats.partial_episodes += 1
            return None
        return result

    def adopt_parked(self, env: int) -> int:
        """Take env ``env``'s parked transitions (ids far ahead, waiting for a successor)
        into its stream now; returns how many were taken as usable. The learner calls it
        when the env stalls: a sim restarted live starts with ids far above its old ones, and
        its second transition may never come, because the policy's on-policy pause holds the
        env until the epoch that needs the first one is complete."""
        front = self._fronts[env]
        items = sorted(front.parked.items())
        front.parked.clear()
        used = 0
        for key, t in items:
            self.stats.parked -= 1
            front.advance(key)
            used += self._store(env, key, t) == "used"
        return used

    # -- resuming ---------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """What a learner restarted from its checkpoint needs to continue this assembler
        exactly: per env the last transition a rollout consumed and the running totals of
        the episode it is in. Plain Python values (``torch.load(weights_only=True)``-safe)."""
        return {"consumed": [None if c is None else list(c) for c in self._consumed],
                "runs": [{"next_key": None if r.next_key is None else list(r.next_key),
                          "complete": r.complete, "steps": r.steps, "ret": r.ret,
                          "cost": [float(c) for c in r.cost], "length": r.length}
                         for r in self._runs]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state_dict`: the transitions a restarted learner receives
        again (the recorder's topic keeps a history for late joiners) at or before what was
        consumed are ``late`` (neither used nor tallied twice); the episode that spans the
        restart keeps its totals."""
        consumed, runs = state["consumed"], state["runs"]
        if len(consumed) != self.num_envs or len(runs) != self.num_envs:
            raise ValueError(f"assembler state of {len(consumed)} env(s), this learner has "
                             f"{self.num_envs}")
        for env, (key, saved) in enumerate(zip(consumed, runs, strict=True)):
            consumed_key = None if key is None else (int(key[0]), int(key[1]))
            self._consumed[env] = consumed_key
            run = self._runs[env]
            run.next_key = (None if saved["next_key"] is None
                            else (int(saved["next_key"][0]), int(saved["next_key"][1])))
            run.complete, run.steps = bool(saved["complete"]), int(saved["steps"])
            run.ret, run.length = float(saved["ret"]), int(saved["length"])
            run.cost = np.asarray(saved["cost"], dtype=np.float64)
            if consumed_key is not None:
                self._fronts[env].advance(consumed_key)

    def advance(self, version: int) -> None:
        """The learner published ``version``: leftover usable transitions become stale."""
        left = sum(self._usable)
        self.stats.stale += left
        self.epoch_stale += left
        self.version = int(version)
        self._usable = [sum(self._usable_now(t) for t in s) for s in self._streams]


class StallWatch:
    """Which envs have stopped feeding the current epoch (the learner's ``stall_timeout``).

    An env is *stalled* when it still lacks usable transitions for the epoch and has given
    none for ``timeout`` seconds, counted from its last usable transition or the start of the
    epoch's collection, whichever is later (so the time the learner spends updating, when
    the policy holds every env, never counts). Times are the caller's monotonic seconds.
    """

    def __init__(self, num_envs: int, timeout: float, now: float = 0.0):
        if timeout < 0:
            raise ValueError(f"stall_timeout must be >= 0, got {timeout}")
        self.timeout = float(timeout)
        self._since = [float(now)] * num_envs
        self.reported: set[int] = set()
        """Stalled envs already reported (an env leaves it when it feeds the epoch again)."""

    def epoch_started(self, now: float) -> None:
        self._since = [float(now)] * len(self._since)
        self.reported.clear()

    def progress(self, env: int, now: float) -> None:
        """Env ``env`` gave a usable transition at ``now``."""
        self._since[env] = float(now)
        self.reported.discard(env)

    def stalled(self, counts: list[int], rollout_steps: int, now: float) -> list[int]:
        """The envs short of ``rollout_steps`` with no progress for ``timeout`` seconds
        (none when ``timeout`` is 0: wait forever)."""
        if not self.timeout:
            return []
        return [i for i, n in enumerate(counts)
                if n < rollout_steps and now - self._since[i] >= self.timeout]

    def idle_seconds(self, env: int, now: float) -> float:
        return now - self._since[env]


_STALL_HINTS = {  # in the order that wins a tie
    "rejected": "its transitions fail the input checks: the sim or bridge sends invalid "
                "data (see the 'rejected' lines)",
    "invalid": "its policy steps have non-finite log-probabilities (the policy node)",
    "future": "its steps carry a newer policy version than this learner's: another learner "
              "publishes updates",
    "stale": "steps of an older policy version: the policy has not taken the "
             "learner's PolicyUpdate (see the policy's log)",
    "fallback": "fallback steps: the policy does not answer this env (is "
                "chpo-policy running, and did it accept this env's TaskSpec?)",
    "parked": "its ids jumped far ahead and stopped (a stray sender?)",
    "late": "duplicates or steps already used",
}


def stall_cause(seen: dict[str, int], observations: int | None = None) -> str:
    """Which node is stuck, for the learner's stall message.

    ``seen``: how the env's transitions were classified since its last usable one (empty:
    none arrived); ``observations``: then, how many of its observations a short probe of its
    ``observation`` topic received (None: not probed)."""
    if seen:
        top = max(_STALL_HINTS, key=lambda kind: seen.get(kind, 0))
        counts = ", ".join(f"{n} {kind}" for kind, n in sorted(seen.items()))
        return f"transitions arrive ({counts}) but none is usable: {_STALL_HINTS[top]}"
    if observations is None:
        return "no transition arrives"
    if observations > 0:
        return (f"the recorder is stuck: {observations} observation(s) of this env arrived "
                f"during the probe, but no transition (restart chpo-recorder)")
    return ("its sim or bridge is stuck: neither observations nor transitions arrive "
            "(restart it; episode ids must continue, docs/robot_bridge.md)")


def first_nonfinite(state: dict[str, object]) -> str | None:
    """The name of the first tensor of a ``state_dict`` with a NaN or inf (None: all
    finite); the learner never publishes such weights."""
    for name, value in state.items():
        if isinstance(value, torch.Tensor) and value.is_floating_point() and not bool(
                torch.isfinite(value).all()):
            return name
    return None

"""The policy node's decisions as a pure class (no rclpy): what to answer, when, with what.

:class:`PolicyLogic` owns the network, the sampling generator and the policy version. The
node hands it every observation of env ``i`` (already checked against the TaskSpec) and
every verified weight update; it returns the ``(env index, ActionData)`` pairs to publish.

**Answers.** A non-terminal ``Observation(e, k)`` is answered with ``HybridAction(e, k)``:
``k, p`` from :class:`~chpo_core.actor.TorchActor`, bit for bit
:meth:`HybridActorCritic.act`'s (sampled with the core's ``torch.Generator`` seeded with
``seed``, or the mode when ``deterministic``; with ``rollout_actor="numpy"``, from
:class:`~chpo_core.actor.NumpyActor` and its own generator, as headless rollouts with that
setting), its behaviour log-probabilities,
the current ``policy_version`` and ``source = SOURCE_POLICY``. Terminal observations are
never answered. A newer observation of an env replaces a pending (unanswered) one.

**Batching** (``batch_envs``): the observations of every env that may answer are acted on
in *one* call, rows in env order, as soon as each of them has one pending. In lockstep
training every env is then at the same rollout step, so the calls (and the generator's
draws) are exactly headless ``CHPO.collect_rollout``'s ``model.act(obs (N, D))``. Without
it, each observation is answered on arrival (batch of one).

**The on-policy pause** (``rollout_steps > 0``, training): an env that has had
``rollout_steps`` *used* answers under the current version is held: its next observation
waits until a newer version comes in (:meth:`update`), which resets every count. An answer
is used unless the sim did not apply it: the next observation of that env says
``fallback_applied`` (timeout or rejection), or the step was cut (the env moved on to
another step, e.g. ``reset_task``). Those answers make no on-policy transition, so they are
not counted: the learner, which uses policy-sourced transitions of the current version
only, then still gets exactly ``rollout_steps`` per env.

**A stalled env** (``stall_timeout > 0``, batching): when some envs that may answer have an
observation pending and the others have none, the batch waits at most ``stall_timeout``
seconds (from the first pending observation). Then :meth:`check_stall` answers the pending
envs without the missing ones (a *partial batch*, ``stats.partial_batches``; the missing
envs are returned so the node can name them), and the missing envs count as *absent*: the
next batches are answered as soon as every other env has its observation (each a partial
batch too), without waiting for them again, so one sim that stops answering slows the
others once, not at every step. An absent env rejoins the batch with its next observation.
A run with a partial batch is no longer the headless rollout (the generator's draws
differ); the learner still needs ``rollout_steps`` transitions of every env, so the graph's
next update waits for the stalled env (or its restart; the learner names it after its own
``stall_timeout``). An env that has not sent its first observation yet is always waited for (the
start of a graph may take long on a loaded machine; a partial batch there would make the
whole run differ from headless). ``stall_timeout = 0`` waits forever.

**Input checks** (:mod:`chpo_ros.logic.validation`): :meth:`PolicyLogic.admit` checks every
observation against its env's :class:`~chpo_ros.logic.validation.InputSpec` (``obs_dim``, the
number of costs, finite reward and costs >= 0, finite ``obs`` or the ``nonfinite_obs``
policy's clip) and its ids against the env's :class:`~chpo_ros.logic.validation.IdWindow`. A
rejected observation is not answered (the sim applies its fallback; the recorder, which
applies the same checks, records no transition of that step), changes no state, and is
counted in ``rejections[env]``; if it was the step after an answer, that answer makes no
transition, so it is not counted as used (as a fallback step). ``on_reject(env, line)``
gets a rate-limited log line.

**Waiting for the learner** (``wait_for_update``): nothing is answered until the first
update with a version >= the core's own arrives (the learner publishes its initial weights
as soon as it listens to the recorder, so no transition is produced before it can be
received). Weights are only ever swapped between answers (the node's callbacks run one at a
time).
"""

from __future__ import annotations

import collections
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, NamedTuple

import numpy as np
import torch

from chpo_core.actor import ActorSample, NumpyActor, TorchActor, sample_rng
from chpo_core.config import ROLLOUT_ACTORS
from chpo_core.policy import HybridActorCritic
from chpo_ros.logic.validation import (
    IdWindow,
    InputSpec,
    Problem,
    Rejections,
    check_nonfinite_policy,
    check_observation,
)
from chpo_ros.messages.conversions import SOURCE_POLICY, ActionData, ObservationData


class NetworkShape(NamedTuple):
    """What a TaskSpec must match (``TaskSpecData.mismatches`` reads these attributes)."""

    obs_dim: int
    num_discrete: int
    num_params: int
    num_costs: int
    param_mask: np.ndarray

    @classmethod
    def of(cls, model: HybridActorCritic) -> NetworkShape:
        return cls(model.obs_dim, model.num_discrete, model.num_params, model.num_costs,
                   model.param_mask.numpy().astype(bool))


@dataclass
class PolicyStats:
    """Counters of a policy core (logged by the node)."""

    observations: int = 0
    answered: int = 0
    act_calls: int = 0
    terminal: int = 0
    """Terminal observations (never answered)."""
    superseded: int = 0
    """Pending observations replaced by a newer one of the same env (the sim moved on)."""
    old_observations: int = 0
    """Observations not newer than the last answered step of their env (ignored)."""
    unused_answers: int = 0
    """Answers the sim did not apply (fallback_applied next) or whose step was cut."""
    held: int = 0
    """Observations that had to wait for a new policy version (the on-policy pause)."""
    partial_batches: int = 0
    """Batches answered without an env that had no observation within ``stall_timeout``."""
    updates: int = 0
    ignored_updates: int = 0
    """Updates whose version was not newer than the current one."""
    rejected: int = 0
    """Messages (observations, re-published TaskSpecs) rejected by the input checks (per env
    and reason: ``rejections``)."""
    resyncs: int = 0
    """Times an env's ids came back to its stream after a stray jump (``IdWindow``)."""
    top_ups: int = 0
    """Times the learner asked for more transitions of the current version (``top_up``)."""

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


@dataclass
class EpisodeMeter:
    """Undiscounted episode totals seen in the observations of one env (for the logs)."""

    num_costs: int
    reward: float = 0.0
    costs: np.ndarray = field(default_factory=lambda: np.zeros(0))
    length: int = 0

    def __post_init__(self) -> None:
        self.costs = np.zeros(self.num_costs)

    def observe(self, obs: ObservationData) -> tuple[float, np.ndarray, int, bool] | None:
        """Accumulate ``obs``; at an episode end return ``(return, costs, length, success)``."""
        if obs.step_id == 0:
            self.reward, self.costs, self.length = 0.0, np.zeros(self.num_costs), 0
            return None
        self.reward += obs.reward
        if len(obs.costs) == self.num_costs:
            self.costs = self.costs + obs.costs
        self.length += 1
        if obs.done:
            return self.reward, self.costs.copy(), self.length, bool(obs.success)
        return None


EPISODES_KEPT = 10_000
"""Finished episodes an :class:`EpisodeLog` keeps one by one (older ones stay in its means)."""


class EpisodeLog:
    """Finished episodes of all envs: exact means over every one, and the records of the
    last ``kept`` (a policy node on a robot may run for months: its memory stays bounded)."""

    def __init__(self, kept: int = EPISODES_KEPT):
        self.count = 0
        self._return_sum = 0.0
        self._cost_sum: np.ndarray = np.zeros(0)
        self._length_sum = 0
        self._successes = 0
        self.records: collections.deque[dict[str, Any]] = collections.deque(maxlen=kept)

    def add(self, env: str, episode_id: int, ended: tuple[float, np.ndarray, int, bool]
            ) -> None:
        ret, costs, length, success = ended
        costs = np.asarray(costs, dtype=float)
        self._cost_sum = costs.copy() if self.count == 0 else self._cost_sum + costs
        self.count += 1
        self._return_sum += float(ret)
        self._length_sum += int(length)
        self._successes += bool(success)
        self.records.append({"env": env, "episode_id": int(episode_id), "return": float(ret),
                             "cost": costs.tolist(), "length": int(length),
                             "success": bool(success)})

    def summary(self) -> dict[str, Any]:
        """Means over every episode added (``{"episodes": 0}`` before the first)."""
        n = self.count
        if not n:
            return {"episodes": 0}
        return {"episodes": n, "return": self._return_sum / n,
                "cost": (self._cost_sum / n).tolist(), "length": self._length_sum / n,
                "success_rate": self._successes / n}

    def by_env(self, envs: list[str]) -> list[dict[str, Any]]:
        """The kept records, env by env (in ``envs``' order), each env's in arrival order."""
        order = {name: i for i, name in enumerate(envs)}
        return sorted(self.records, key=lambda r: order.get(r["env"], len(order)))


class PolicyLogic:
    """Answers observations of ``num_envs`` envs (see the module docstring)."""

    def __init__(self, model: HybridActorCritic, num_envs: int, *, version: int = 0,
                 seed: int = 0, deterministic: bool = False, rollout_steps: int = 0,
                 batch_envs: bool = False, wait_for_update: bool = False,
                 stall_timeout: float = 0.0, rollout_actor: str = "torch",
                 nonfinite_obs: str = "reject", env_names: list[str] | None = None,
                 on_reject: Callable[[int, str], None] | None = None):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if rollout_steps < 0:
            raise ValueError(f"rollout_steps must be >= 0, got {rollout_steps}")
        if stall_timeout < 0:
            raise ValueError(f"stall_timeout must be >= 0, got {stall_timeout}")
        self.stall_timeout = float(stall_timeout)
        self._waiting_since: float | None = None
        """When the incomplete batch got its first pending observation (batching)."""
        self._absent: set[int] = set()
        """Envs left out of a partial batch, not waited for until they send again."""
        if rollout_actor not in ROLLOUT_ACTORS:
            raise ValueError(f"rollout_actor must be one of {ROLLOUT_ACTORS}, got "
                             f"{rollout_actor!r}")
        self.model = model
        self.actor: TorchActor | NumpyActor = (NumpyActor(model) if rollout_actor == "numpy"
                                               else TorchActor(model))
        self.num_envs = num_envs
        self.version = int(version)
        self.generator = torch.Generator().manual_seed(int(seed))
        self.rng = sample_rng(int(seed))
        """The numpy actor's draws (headless ``CHPO.numpy_sample_rng``)."""
        self._draws: Any = self.rng if isinstance(self.actor, NumpyActor) else self.generator
        """What the actor samples from (its ``act``'s third argument: the generator of its
        kind, torch or numpy)."""
        self.deterministic = bool(deterministic)
        self.rollout_steps = int(rollout_steps)
        self.batch_envs = bool(batch_envs)
        self.active = not wait_for_update
        """False until the first update arrives (``wait_for_update``)."""
        self.stats = PolicyStats()
        self.used = [0] * num_envs
        """Used answers per env under the current version."""
        self._pending: list[ObservationData | None] = [None] * num_envs
        self._last: list[tuple[int, int, int] | None] = [None] * num_envs
        """``(episode, step, version)`` of the env's last answer, until its outcome is known."""
        self._newest: list[tuple[int, int] | None] = [None] * num_envs
        self.nonfinite_obs = check_nonfinite_policy(nonfinite_obs)
        shape = InputSpec(model.obs_dim, model.num_costs, model.num_discrete, model.num_params)
        self.inputs = [shape] * num_envs
        """What each env's observations must match (:meth:`set_spec`)."""
        names = env_names or [f"env {i}" for i in range(num_envs)]
        self.rejections = [Rejections(name) for name in names]
        self.windows = [IdWindow() for _ in range(num_envs)]
        self._on_reject = on_reject or (lambda env, line: None)

    # -- state ---------------------------------------------------------------------------
    def held(self, env: int) -> bool:
        """Whether env ``env`` waits for a new version (the on-policy pause)."""
        return not self.active or bool(self.rollout_steps and
                                       self.used[env] >= self.rollout_steps)

    @property
    def pending(self) -> list[ObservationData | None]:
        return list(self._pending)

    def accepts(self, version: int) -> bool:
        """Whether an update to ``version`` would be applied."""
        return version > self.version or (not self.active and version == self.version)

    # -- inputs --------------------------------------------------------------------------
    def set_spec(self, env: int, spec: InputSpec) -> None:
        """The TaskSpec of env ``env`` (its shapes and ``obs_low`` / ``obs_high``)."""
        self.inputs[env] = spec

    def observe(self, env: int, obs: ObservationData, now: float = 0.0
                ) -> list[tuple[int, ActionData]]:
        """An observation of env ``env`` at time ``now`` (seconds, monotonic; used by
        ``stall_timeout``): :meth:`admit`, then :meth:`answer`; returns the answers to
        publish now."""
        admitted = self.admit(env, obs, now)
        return [] if admitted is None else self.answer(env, admitted, now)

    def admit(self, env: int, obs: ObservationData, now: float = 0.0
              ) -> ObservationData | None:
        """The checked observation (``clip``: possibly clipped), or None if it is rejected
        or old (module docstring, "Input checks")."""
        self.stats.observations += 1
        checked = check_observation(obs, self.inputs[env], self.nonfinite_obs)
        if isinstance(checked, Problem):
            self.reject(env, checked, now, (obs.episode_id, obs.step_id))
            last = self._last[env]
            if last is not None and (obs.episode_id, obs.step_id) == (last[0], last[1] + 1):
                self._unused(env, last)  # the recorder drops this step too
            return None
        key = (int(obs.episode_id), int(obs.step_id))
        verdict = self.windows[env].check(key)
        if verdict == "old":
            self.stats.old_observations += 1
            return None
        if verdict == "far":
            self.reject(env, Problem("ids_far", f"ids {key} are far ahead of the newest "
                                      f"{self.windows[env].newest}"), now, key)
            return None
        if verdict == "resync":
            self.stats.resyncs += 1
        return checked

    def reject(self, env: int, problem: Problem, now: float,
               key: tuple[int, int] | None = None, what: str = "observation") -> None:
        """Count (and maybe log) a rejected message of env ``env``."""
        self.stats.rejected += 1
        what = what if key is None else f"{what} {key}"
        line = self.rejections[env].add(problem, now, what)
        if line is not None:
            self._on_reject(env, line)

    def _unused(self, env: int, last: tuple[int, int, int]) -> None:
        if last[2] == self.version:
            self.used[env] -= 1  # the sim did not apply it: no on-policy transition
            self.stats.unused_answers += 1
        self._last[env] = None

    def answer(self, env: int, obs: ObservationData, now: float = 0.0
               ) -> list[tuple[int, ActionData]]:
        """An admitted observation of env ``env``; returns the answers to publish now."""
        key = (int(obs.episode_id), int(obs.step_id))
        self._newest[env] = key
        self._absent.discard(env)
        last = self._last[env]
        if last is not None:
            e, k, _ = last
            if key != (e, k + 1) or obs.fallback_applied:
                self._unused(env, last)
            self._last[env] = None
        if obs.done:
            self.stats.terminal += 1
            if self._pending[env] is not None:  # cannot happen in lockstep; be safe
                self._pending[env] = None
                self.stats.superseded += 1
            return self._release()
        if self._pending[env] is not None:
            self.stats.superseded += 1
        was_held = self.held(env)
        self._pending[env] = obs
        out = self._release()
        if out or not self.batch_envs:
            self._waiting_since = None
        elif self._waiting_since is None:
            self._waiting_since = now
        if was_held and self._pending[env] is not None:
            self.stats.held += 1
        return out

    def update(self, version: int, model_state: dict[str, Any]) -> list[tuple[int, ActionData]]:
        """New weights (already verified and loaded with ``weights_only``); returns the
        answers that were waiting for them."""
        if not self.accepts(version):
            self.stats.ignored_updates += 1
            return []
        self.model.load_state_dict(model_state)
        self.actor.refresh()
        self.version = int(version)
        self.active = True
        self.used = [0] * self.num_envs
        self.stats.updates += 1
        return self._release()

    def top_up(self, version: int) -> list[tuple[int, ActionData]]:
        """The learner asks for more transitions of ``version`` (a ``top_up`` update): if it
        is the current version, every env may answer ``rollout_steps`` more under it (the
        held ones at once); returns the answers to publish. Otherwise nothing changes."""
        if not self.active or version != self.version:
            self.stats.ignored_updates += 1
            return []
        self.used = [0] * self.num_envs
        self.stats.top_ups += 1
        return self._release()

    def check_stall(self, now: float) -> tuple[list[tuple[int, ActionData]], list[int]]:
        """Batching with ``stall_timeout``: if the incomplete batch has waited that long,
        answer its pending envs; returns ``(answers, the envs answered without)``."""
        if not self.batch_envs or not self.stall_timeout or not self.active:
            return [], []
        free = [i for i in range(self.num_envs) if not self.held(i)]
        ready = [i for i in free if self._pending[i] is not None]
        missing = [i for i in free if self._pending[i] is None and i not in self._absent]
        if not ready:
            self._waiting_since = None
            return [], []
        if not missing:  # cannot happen (the batch would have been answered); be safe
            self._waiting_since = None
            return self._release(), []
        if any(self._newest[i] is None for i in missing):
            return [], []  # an env that has not started yet is waited for (start-up)
        if self._waiting_since is None:  # e.g. left incomplete by an update: wait from now
            self._waiting_since = now
        if now - self._waiting_since < self.stall_timeout:
            return [], []
        self._waiting_since = None
        self._absent.update(missing)
        self.stats.partial_batches += 1
        return self._answer(ready), missing

    # -- answering -----------------------------------------------------------------------
    def _release(self) -> list[tuple[int, ActionData]]:
        if not self.active:
            return []
        free = [i for i in range(self.num_envs) if not self.held(i)]
        if self.batch_envs:
            batch = [i for i in free if i not in self._absent]
            if not batch or any(self._pending[i] is None for i in batch):
                return []
            if len(batch) < len(free):
                self.stats.partial_batches += 1
            return self._answer(batch)
        out: list[tuple[int, ActionData]] = []
        for i in free:
            if self._pending[i] is not None:
                out += self._answer([i])
        return out

    def _answer(self, envs: list[int]) -> list[tuple[int, ActionData]]:
        rows = [self._pending[i] for i in envs]
        assert all(r is not None for r in rows)
        # np.stack's array (the rows have obs_dim values each: admit checked), in one C call
        # instead of np.stack's Python wrapper; per step in lockstep.
        obs = np.array([r.obs for r in rows])  # type: ignore[union-attr]
        out: ActorSample = self.actor.act(obs, self.deterministic, self._draws)
        self.stats.act_calls += 1
        # the batch's Python ints and floats at once (the values int() / float() of each
        # element give)
        ks, log_d, log_c = (out.k.tolist(), out.log_prob_discrete.tolist(),
                            out.log_prob_continuous.tolist())
        answers = []
        for j, (i, row) in enumerate(zip(envs, rows, strict=True)):
            assert row is not None
            e, k = int(row.episode_id), int(row.step_id)
            answers.append((i, ActionData(e, k, ks[j], out.p[j], log_d[j], log_c[j],
                                          self.version, SOURCE_POLICY)))
            self._pending[i] = None
            self._last[i] = (e, k, self.version)
            self.used[i] += 1
            self.stats.answered += 1
        return answers

"""``chpo-recorder``: observations + actions -> sequence-numbered ``Transition``s, on a topic
and in a crash-safe rosbag2 MCAP bag.

    chpo-recorder --ros-args -p env_namespaces:="['/env_0', '/env_1']" -p bag_path:=runs/bag1

For each env it waits for the latched ``task_spec`` (the fallback action and the shapes),
then subscribes to ``observation`` and ``action`` and joins them by ``(episode_id,
step_id)`` (:mod:`chpo_ros.logic.pairing`). Every completed step is appended to the bag *before*
it is published on ``transition`` (RELIABLE, KEEP_LAST 10000), so whatever a subscriber has
received is on disk (see :mod:`chpo_ros.tools.bag` for the exact crash guarantee). ``sequence``
counts transitions from 0 across all envs of this recorder; a gap means a loss. The bag also
holds each env's ``task_spec``. Unpaired messages are counted and logged (``JoinStats``).

Every observation and action is checked first (:mod:`chpo_ros.logic.validation`: lengths, finite
values, costs >= 0 and of the TaskSpec's count, ``discrete`` in range, ids below 2**63); a
message that fails is not paired, is counted per env and reason and logged rate-limited
(``nonfinite_obs`` as the policy's: ``clip`` records the clipped observation the policy
acted on). A re-published TaskSpec with other shapes is refused (the env keeps recording
with the first one, and observations of the new shape are rejected).
"""

from __future__ import annotations

import functools
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from chpo_msgs.msg import HybridAction, Observation, Transition
from chpo_msgs.msg import TaskSpec as TaskSpecMsg

from chpo_ros.logic.pairing import TransitionJoiner
from chpo_ros.logic.validation import (
    NONFINITE_OBS,
    InputSpec,
    Problem,
    Rejections,
    check_action,
    check_observation,
)
from chpo_ros.messages import topics as itf
from chpo_ros.messages.conversions import f32_field, join_transition_data, parse_task_spec
from chpo_ros.messages.wire import decode_action, decode_observation, encode_transition
from chpo_ros.nodes.params import declare_config, describe, option
from chpo_ros.nodes.runtime import ChpoNode, main_for
from chpo_ros.tools.bag import BagWriter, type_name

TRANSITION_TYPE = type_name(Transition)
DRAIN_QUIET_S = 0.3
"""On stop, keep recording until no message came for this long ..."""
DRAIN_MAX_S = 5.0
"""... or this long at most."""


@dataclass(frozen=True)
class RecorderConfig:
    """``chpo-recorder`` parameters."""

    env_namespaces: tuple[str, ...] = option(
        (), "Namespaces of the envs to record, e.g. ['/env_0', '/env_1']; empty: this "
        "node's own namespace.")
    bag_path: str = option("", "Bag folder to create (must not exist); empty: "
                           "runs/bags/transitions_<date>_<time>_<pid>.")
    record_bag: bool = option(True, "Write the MCAP bag (false: only publish transitions).")
    flush_every: int = option(1, "Transitions per flushed MCAP chunk; a crash loses at most "
                              "flush_every - 1 completed transitions.", low=1, high=1_000_000)
    fsync: bool = option(False, "fsync the bag after every flush (survives power loss).")
    max_pending: int = option(10_000, "Waiting observations + actions kept per env before "
                              "the oldest are dropped (and counted).", low=10, high=10_000_000)
    stats_period: float = option(10.0, "Seconds between statistics log lines (0: off).",
                                 low=0.0, high=1e6)
    nonfinite_obs: str = option(
        "reject", "What a NaN / inf in Observation.obs becomes, as the policy's parameter of "
        "that name: reject (the step is not recorded) or clip (to the TaskSpec's obs_low / "
        "obs_high; NaN and unbounded entries are still rejected).", choices=NONFINITE_OBS)

    def __post_init__(self) -> None:
        for ns in self.env_namespaces:
            if not ns.startswith("/"):
                raise ValueError(f"parameter env_namespaces entries must be absolute, got {ns!r}")

    def default_bag_path(self) -> Path:
        return Path("runs") / "bags" / time.strftime(f"transitions_%Y%m%d_%H%M%S_{os.getpid()}")


class _Env:
    """What the recorder keeps per env."""

    def __init__(self, name: str, joiner: TransitionJoiner):
        self.name = name
        self.joiner = joiner
        self.fallback: tuple[int, Any] | None = None
        self.inputs: InputSpec | None = None
        """What its messages must match (the first TaskSpec's shapes)."""
        self.rejections = Rejections(name)
        self.spec_topic = ""
        self.subscriptions: list[Any] = []


class RecorderNode(ChpoNode):
    """Joins and records the transitions of one or more envs (module docstring)."""

    def __init__(self, node_name: str = "chpo_recorder", **kwargs: Any):
        super().__init__(node_name, **kwargs)
        self.cfg = declare_config(self, RecorderConfig)
        cfg = self.cfg
        self.sequence = 0
        self.last_activity = time.monotonic()
        self.transition_pub = self.create_publisher(
            Transition, itf.TRANSITION, itf.TRANSITIONS, qos_overriding_options=itf.QOS_OVERRIDES)
        self.transition_topic = self.transition_pub.topic_name
        self.bag: BagWriter | None = None
        if cfg.record_bag:
            path = Path(cfg.bag_path) if cfg.bag_path else cfg.default_bag_path()
            path.parent.mkdir(parents=True, exist_ok=True)
            try:
                self.bag = BagWriter(path, flush_every=cfg.flush_every, fsync=cfg.fsync)
            except Exception as err:  # rosbags' WriterError: the folder exists, ...
                raise ValueError(f"cannot create bag {str(path)!r}: {err}") from None
            self.bag.add_topic(self.transition_topic, type_name(Transition))
            self.get_logger().info(f"recording to {self.bag.mcap_path}")
        self.envs: dict[str, _Env] = {}
        for ns in cfg.env_namespaces or ("",):
            self._add_env(ns)
        self._stats_timer = (self.create_timer(cfg.stats_period, self.log_stats)
                             if cfg.stats_period > 0 else None)

    def _topic(self, ns: str, name: str) -> str:
        return f"{ns.rstrip('/')}/{name}" if ns else name

    def _add_env(self, ns: str) -> None:
        name = ns.strip("/") or self.get_namespace().strip("/") or "root"

        def on_unpaired(kind: str, key: Any) -> None:
            self.get_logger().debug(f"[{name}] unpaired {kind} {key}")

        joiner = TransitionJoiner(max_pending=self.cfg.max_pending, on_unpaired=on_unpaired)
        env = _Env(name, joiner)
        self.envs[ns] = env
        sub = self.create_subscription(
            TaskSpecMsg, self._topic(ns, itf.TASK_SPEC),
            functools.partial(self._on_spec, env, ns), itf.LATCHED)
        env.spec_topic = sub.topic_name
        env.subscriptions.append(sub)

    # -- callbacks ----------------------------------------------------------------------------
    def _on_spec(self, env: _Env, ns: str, msg: TaskSpecMsg) -> None:
        try:
            spec = parse_task_spec(msg)
        except ValueError as err:
            self.get_logger().error(f"[{env.name}] invalid TaskSpec, not recording: {err}")
            return
        first = env.inputs is None
        inputs = InputSpec.of(spec)
        if env.inputs is not None and not env.inputs.same_shape(inputs):
            self._reject(env, Problem("spec_mismatch", (
                f"TaskSpec {spec.task_name!r} has obs_dim, C, K, P = {tuple(inputs[:4])}, "
                f"recording goes on with the first one's {tuple(env.inputs[:4])}")),
                "TaskSpec")
            return
        env.inputs = inputs
        env.fallback = (spec.fallback_discrete, f32_field(spec.fallback_params))
        if self.bag is not None:
            self.bag.write(env.spec_topic, msg, self.get_clock().now().nanoseconds)
        if not first:
            self.get_logger().warning(f"[{env.name}] new TaskSpec for {spec.task_name!r}")
            return
        nonfinite = self.cfg.nonfinite_obs

        # raw samples, decoded / encoded by chpo_ros.messages.wire (no message objects per step)
        def on_obs(sample: bytes) -> None:
            self.last_activity = time.monotonic()
            try:
                data = decode_observation(sample)
            except ValueError as err:
                self._reject(env, Problem("undecodable", str(err)), "observation")
                return
            assert env.inputs is not None
            checked = check_observation(data, env.inputs, nonfinite)
            if isinstance(checked, Problem):
                self._reject(env, checked, "observation", (data.episode_id, data.step_id))
                return
            self._emit(env, env.joiner.add_observation(checked))

        def on_act(sample: bytes) -> None:
            self.last_activity = time.monotonic()
            try:
                data = decode_action(sample)
            except ValueError as err:
                self._reject(env, Problem("undecodable", str(err)), "action")
                return
            assert env.inputs is not None
            problem = check_action(data, env.inputs)
            if problem is not None:
                self._reject(env, problem, "action", (data.episode_id, data.step_id))
                return
            self._emit(env, env.joiner.add_action(data))

        env.subscriptions += [
            self.create_subscription(Observation, self._topic(ns, itf.OBSERVATION), on_obs,
                                     itf.INPUTS, qos_overriding_options=itf.QOS_OVERRIDES,
                                     raw=True),
            self.create_subscription(HybridAction, self._topic(ns, itf.ACTION), on_act,
                                     itf.INPUTS, qos_overriding_options=itf.QOS_OVERRIDES,
                                     raw=True),
        ]
        self.watch_senders(self._topic(ns, itf.OBSERVATION))
        self.watch_senders(self._topic(ns, itf.ACTION))
        self.get_logger().info(f"[{env.name}] recording {spec.task_name!r}")

    def _reject(self, env: _Env, problem: Problem, what: str,
                key: tuple[int, int] | None = None) -> None:
        if key is not None:
            what = f"{what} {key}"
        line = env.rejections.add(problem, time.monotonic(), what)
        if line is not None:
            self.get_logger().warning(line)

    def _emit(self, env: _Env, joined: list[tuple[Any, Any, Any]]) -> None:
        for obs, action, next_obs in joined:
            stamp = self.now_ns()
            sample = encode_transition(join_transition_data(
                obs, action, next_obs, self.sequence, fallback=env.fallback, stamp_ns=stamp))
            self.sequence += 1
            if self.bag is not None:
                self.bag.write_serialized(self.transition_topic, sample, TRANSITION_TYPE, stamp)
            self.transition_pub.publish(sample)

    def log_stats(self) -> None:
        for env in self.envs.values():
            stats = ", ".join(f"{k}={v}" for k, v in env.joiner.stats.as_dict().items())
            rejected = env.rejections.as_dict()
            self.get_logger().info(f"[{env.name}] {stats}" + (
                f"; rejected {rejected}" if rejected else ""))

    def on_stop(self, spin: Callable[[float], None]) -> None:
        """Record what is still arriving, then close the bag cleanly (summary + metadata)."""
        start = time.monotonic()
        # quiet counts from the stop at the earliest: a recorder that was idle when the stop
        # came still spins DRAIN_QUIET_S for what is queued but not yet delivered to it
        while (time.monotonic() - max(self.last_activity, start) < DRAIN_QUIET_S
               and time.monotonic() - start < DRAIN_MAX_S):
            spin(0.05)
        for env in self.envs.values():
            env.joiner.close()
        self.log_stats()
        if self.bag is not None:
            self.bag.close()
            self.get_logger().info(f"closed {self.bag.mcap_path} with {self.sequence} "
                                   f"transition(s)")


def main(args: list[str] | None = None) -> int:
    return main_for(RecorderNode, args,
                    help_text=f"{__doc__}\nParameters:\n{describe(RecorderConfig)}")


if __name__ == "__main__":
    sys.exit(main())

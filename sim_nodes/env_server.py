"""The thin rclpy node shared by ``chpo-sim`` and ``chpo-gym-bridge`` (docs/ros.md).

It publishes the latched ``task_spec``, publishes ``observation``, subscribes to ``action``
and serves ``reset_task`` (all relative names), and delegates every decision to
:class:`~sim_nodes.loop.LockstepLoop` or :class:`~sim_nodes.loop.RealtimeLoop`.

Start-up gate: the first observation is published only once ``wait_for_subscribers``
subscriptions have matched the observation publisher and (lockstep) ``wait_for_action_
publishers`` publishers have matched the action subscription, so no step is lost to a
start-order race and no fallback is applied before a policy exists.

Rejoining nodes (lockstep): when a new subscription matches the observation publisher while
a step waits for its action (a policy or recorder restarted live, a second policy), the
pending observation is published once more, unchanged, so the newcomer can answer or pair
it instead of the sim waiting for an answer that nobody will send. Nodes that already have
it ignore the copy (the policy sees ids it has answered, the recorder counts a duplicate);
``resent`` counts these copies.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from chpo_msgs.msg import HybridAction, Observation
from chpo_msgs.msg import TaskSpec as TaskSpecMsg
from chpo_msgs.srv import ResetTask
from rcl_interfaces.msg import SetParametersResult
from rclpy.duration import Duration

from chpo_ros.messages import topics as itf
from chpo_ros.messages.conversions import (
    ObservationData,
    build_observation,
    build_task_spec,
)
from chpo_ros.messages.wire import decode_action, encode_observation
from chpo_ros.nodes.params import declare_config, option, update_config
from chpo_ros.nodes.runtime import FLUSH_TIMEOUT_S, ChpoNode
from sim_nodes.backends import EnvBackend
from sim_nodes.loop import LockstepLoop, RealtimeLoop

GATE_PERIOD_S = 0.02
REJOIN_PERIOD_S = 0.1
"""How often a lockstep sim looks for newly matched observation subscribers."""
MAX_SEED = 2**31 - 1


@dataclass(frozen=True)
class ServerConfig:
    """Parameters every env server (sim, Gymnasium bridge, robot bridge) has."""

    mode: str = option("lockstep", "Loop mode: lockstep (the sim waits for the action of "
                       "each step) or realtime (steps on a timer at rate_hz).",
                       choices=("lockstep", "realtime"))
    seed: int = option(0, "Seed of the first episode (later episodes continue the RNG "
                       "stream); -1: unseeded.", low=-1, high=MAX_SEED)
    seed_stride: int = option(
        0, "0: later episodes continue the RNG stream; S > 0: episode j is seeded "
        "seed + j * S (a fresh env per episode, as headless evaluation; with N sims seeded "
        "seed + i, S = N gives each episode its own seed).", low=0, high=MAX_SEED)
    rate_hz: float = option(20.0, "Real-time mode: steps per second.", low=0.01, high=10_000.0)
    action_timeout: float = option(
        1.0, "Seconds without a valid action before the fallback action is applied (lockstep: "
        "per step, 0 waits forever; real time: maximum age of the held action).",
        low=0.0, high=86_400.0, read_only=False)
    training_mode: bool = option(
        False, "Use training_action_timeout instead of action_timeout, so that collection "
        "can pause while the learner updates without a fallback being applied.",
        read_only=False)
    training_action_timeout: float = option(
        600.0, "action_timeout in training mode (0 waits forever).", low=0.0, high=86_400.0,
        read_only=False)
    max_episode_steps: int = option(0, "Truncate an episode after this many steps "
                                    "(0: only the task ends episodes).", low=0, high=MAX_SEED)
    max_episodes: int = option(0, "Stop after this many completed episodes (0: never).",
                               low=0, high=MAX_SEED)
    exit_when_done: bool = option(True, "Exit the process once max_episodes are complete "
                                  "(after the last observation is acknowledged).")
    wait_for_subscribers: int = option(1, "Observation subscriptions that must have matched "
                                       "before the first observation.", low=0, high=1000)
    wait_for_action_publishers: int = option(1, "Lockstep: action publishers that must have "
                                             "matched before the first observation.",
                                             low=0, high=1000)
    cost_limits: tuple[float, ...] = option((1.0,), "Episodic cost limits advertised in the "
                                            "TaskSpec (one value: the same for every cost).",
                                            low=0.0)
    stats_period: float = option(10.0, "Seconds between statistics log lines (0: off).",
                                 low=0.0, high=1e6)
    first_episode_id: int = option(
        -1, "Id of the first episode (later ones count up). -1: the start-up time in "
        "microseconds since the Unix epoch, so that a restarted sim (or robot bridge) "
        "continues above the ids it used before: the policy, recorder and learner order an "
        "env's steps by (episode_id, step_id) and ignore ids they have passed.",
        low=-1, high=2**62)

    def __post_init__(self) -> None:
        if not self.cost_limits:
            raise ValueError("parameter cost_limits must not be empty")

    @property
    def effective_timeout(self) -> float:
        return self.training_action_timeout if self.training_mode else self.action_timeout

    @property
    def lockstep(self) -> bool:
        return self.mode == "lockstep"


def deadline_check_period(action_timeout: float) -> float:
    """How often a lockstep sim checks the pending step's deadline: a tenth of the timeout,
    within [1 ms, 50 ms]. So the fallback comes at most that late. (A timer of the timeout's
    own length, reset at every step, costs a timer reset per step, and resetting the
    EventsExecutor's timers at every step was seen to disturb its other timers.)"""
    return min(max(action_timeout / 10.0, 1e-3), 0.05)


class EnvServerNode(ChpoNode):
    """Serves one env backend on the chpo_msgs loop contract (module docstring)."""

    def __init__(self, node_name: str, config_cls: type[ServerConfig],
                 make_backend: Callable[[Any], EnvBackend], **kwargs: Any):
        super().__init__(node_name, **kwargs)
        self.cfg = declare_config(self, config_cls)
        self.backend = make_backend(self.cfg)
        cfg, spec = self.cfg, self.backend.spec
        self.frame_id = self.get_namespace().strip("/") or self.get_name()
        core_cls = LockstepLoop if cfg.lockstep else RealtimeLoop
        first_id = cfg.first_episode_id if cfg.first_episode_id >= 0 else time.time_ns() // 1000
        self.core = core_cls(self.backend, action_timeout=cfg.effective_timeout,
                             max_episode_steps=cfg.max_episode_steps,
                             max_episodes=cfg.max_episodes, seed_stride=cfg.seed_stride,
                             first_episode_id=first_id)

        self.spec_pub = self.create_publisher(TaskSpecMsg, itf.TASK_SPEC, itf.LATCHED,
                                              qos_overriding_options=itf.QOS_OVERRIDES)
        self.obs_pub = self.create_publisher(Observation, itf.OBSERVATION, itf.CONTROL,
                                             qos_overriding_options=itf.QOS_OVERRIDES)
        # raw: the callback gets the serialised sample, decoded by chpo_ros.messages.wire (no
        # message objects on the per-step path; docs/ros.md, "Lockstep speed")
        self.action_sub = self.create_subscription(
            HybridAction, itf.ACTION, self._on_action, itf.INPUTS,
            qos_overriding_options=itf.QOS_OVERRIDES, raw=True)
        self.watch_senders(itf.ACTION)
        self.reset_srv = self.create_service(ResetTask, itf.RESET_SERVICE, self._on_reset)
        self.spec_pub.publish(build_task_spec(spec, self.now_ns()))

        self._step_timer: Any = None
        self._finish_timer: Any = None
        self._finish_started = 0.0
        self._gate_timer: Any = self.create_timer(GATE_PERIOD_S, self._try_start)
        self._pending_sample: bytes | None = None
        """The last non-terminal observation published (lockstep: what a newcomer gets)."""
        self._subscribers_low = 0
        """The fewest observation subscriptions seen since it was published."""
        self.resent = 0
        if cfg.lockstep:
            self.create_timer(REJOIN_PERIOD_S, self._resend_to_newcomers)
        self._stats_timer = (self.create_timer(cfg.stats_period, self._log_stats)
                             if cfg.stats_period > 0 else None)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(
            f"serving {spec.task_name!r} ({cfg.mode}): obs_dim={spec.obs_dim} "
            f"K={spec.num_discrete} P={spec.num_params} costs={list(spec.cost_names)}; "
            f"first episode id {first_id}; waiting for {cfg.wait_for_subscribers} "
            "observation subscriber(s)")

    # -- helpers ----------------------------------------------------------------------------
    def _publish(self, items: Iterable[ObservationData], as_message: bool = False
                 ) -> Observation | None:
        """Publish ``items`` (serialised by ``chpo_ros.messages.wire``); with ``as_message``
        the last one is also returned as a message (the ``reset_task`` response)."""
        msg = None
        stamp = self.now_ns()
        for data in items:
            data = data._replace(stamp_ns=stamp, frame_id=self.frame_id)
            sample = encode_observation(data)
            if not data.done:
                self.core.sent(data, time.monotonic())
                self._pending_sample = sample
                self._subscribers_low = self.obs_pub.get_subscription_count()
            self.obs_pub.publish(sample)
            if as_message:
                msg = build_observation(data)
            if data.action_rejected:
                self.get_logger().warning(
                    f"action rejected at {(data.episode_id, data.step_id - 1)}: "
                    f"{self.core.stats.last_rejection}",
                    throttle_duration_sec=1.0)
        if self.core.finished and self._finish_timer is None:
            self._begin_finish()
        return msg

    def _make_step_timer(self) -> None:
        """Lockstep: a periodic check of the pending step's deadline (the core's, set at
        each publication), every :func:`deadline_check_period`; real time: the step timer at
        rate_hz."""
        if self._step_timer is not None:
            self.destroy_timer(self._step_timer)
            self._step_timer = None
        if self.cfg.lockstep:
            if self.cfg.effective_timeout > 0:
                self._step_timer = self.create_timer(
                    deadline_check_period(self.cfg.effective_timeout), self._on_timeout)
        else:
            self._step_timer = self.create_timer(1.0 / self.cfg.rate_hz, self._on_tick)

    def _start(self, seed: int | None) -> ObservationData:
        if self._gate_timer is not None:
            self.destroy_timer(self._gate_timer)
            self._gate_timer = None
        first = self.core.reset(seed, time.monotonic())
        self._make_step_timer()
        return first

    # -- callbacks --------------------------------------------------------------------------
    def _try_start(self) -> None:
        if self._gate_timer is None or self.core.started:
            # The EventsExecutor may still deliver a tick of the gate timer queued before
            # _start destroyed it: starting twice would begin a second first episode.
            return
        cfg = self.cfg
        if self.obs_pub.get_subscription_count() < cfg.wait_for_subscribers:
            return
        if cfg.lockstep and self.action_sub.get_publisher_count() < cfg.wait_for_action_publishers:
            return
        self._publish([self._start(cfg.seed if cfg.seed >= 0 else None)])
        self.get_logger().info(f"episode {self.core.episode_id} started")

    def _on_action(self, sample: bytes) -> None:
        now = time.monotonic()
        try:
            action = decode_action(sample)
        except ValueError as err:  # not a HybridAction of this layout: never a step
            self.get_logger().warning(f"undecodable action ignored: {err}",
                                      throttle_duration_sec=1.0)
            return
        if self.cfg.lockstep:
            out = self.core.on_action(action, now)
            if out:
                self._publish(out)
        else:
            self.core.on_action(action, now)

    def _resend_to_newcomers(self) -> None:
        """Lockstep: the pending observation again if a subscription has matched since it
        was published (module docstring, "Rejoining nodes"): the count of matched
        subscriptions rose above its lowest since then. (A subscription that replaces another
        within one check is not seen; a restarted node takes longer than that. rclpy's
        publisher "matched" event would see it, but was seen to disturb the EventsExecutor.)"""
        count = self.obs_pub.get_subscription_count()
        waiting = self.core.started and not self.core.finished and self._finish_timer is None
        if waiting and self._pending_sample is not None and count > self._subscribers_low:
            self.obs_pub.publish(self._pending_sample)
            self.resent += 1
        self._subscribers_low = count if waiting else 0

    def _on_timeout(self) -> None:
        out = self.core.on_timeout(time.monotonic())  # type: ignore[union-attr]
        if out:
            self.get_logger().warning(
                f"no valid action for {(out[0].episode_id, out[0].step_id - 1)} within "
                f"{self.cfg.effective_timeout} s: fallback applied", throttle_duration_sec=1.0)
            self._publish(out)

    def _on_tick(self) -> None:
        out = self.core.on_tick(time.monotonic())  # type: ignore[union-attr]
        if out:
            self._publish(out)

    def _on_reset(self, request: ResetTask.Request, response: ResetTask.Response
                  ) -> ResetTask.Response:
        if self._finish_timer is not None:
            response.accepted = False
            response.reason = "the sim is finishing (max_episodes reached)"
            return response
        seed = int(request.seed) if request.has_seed else None
        try:
            if self._gate_timer is not None:
                first = self._start(seed)
            else:
                first = self.core.reset(seed, time.monotonic())
        except (ValueError, RuntimeError) as err:
            response.accepted = False
            response.reason = f"reset failed: {err}"
            return response
        msg = self._publish([first], as_message=True)
        response.accepted = True
        response.reason = ""
        assert msg is not None
        response.observation = msg
        self.get_logger().info(f"episode {self.core.episode_id} started by reset_task "
                               f"(seed {seed})")
        return response

    def _on_set_parameters(self, parameters: list[Any]) -> SetParametersResult:
        try:
            new = update_config(self.cfg, parameters)
        except ValueError as err:
            return SetParametersResult(successful=False, reason=str(err))
        if new.effective_timeout != self.cfg.effective_timeout:
            self.cfg = new
            self.core.action_timeout = new.effective_timeout
            if isinstance(self.core, LockstepLoop):
                self.core.set_action_timeout(new.effective_timeout)
            if self.core.started:
                self._make_step_timer()
            self.get_logger().info(f"action timeout now {new.effective_timeout} s "
                                   f"(training_mode={new.training_mode})")
        self.cfg = new
        return SetParametersResult(successful=True)

    def _log_stats(self) -> None:
        stats = self.core.stats
        lat = self.core.latency_summary()
        text = ", ".join(f"{k}={v}" for k, v in stats.as_dict().items()
                         if k != "last_rejection") + f", resent={self.resent}"
        for label, part in (("action latency", lat), ("step 0", lat["first_step"]),
                            ("step period", lat["step_period"])):
            if part["count"]:
                text += (f"; {label} p50={part['p50'] * 1e3:.3f} ms "
                         f"p99={part['p99'] * 1e3:.3f} ms max={part['max'] * 1e3:.3f} ms "
                         f"(n={part['count']})")
        self.get_logger().info(text)

    # -- finishing --------------------------------------------------------------------------
    def _begin_finish(self) -> None:
        self.get_logger().info(f"{self.core.stats.episodes} episode(s) complete")
        self._log_stats()
        if not self.cfg.exit_when_done:
            return
        if self._step_timer is not None:
            self.destroy_timer(self._step_timer)
            self._step_timer = None
        self._finish_started = time.monotonic()
        self._finish_timer = self.create_timer(0.02, self._check_finished)

    def _check_finished(self) -> None:
        """Exit once every subscriber acknowledged the last observation (bounded wait)."""
        acked = self.obs_pub.wait_for_all_acked(Duration(nanoseconds=1_000_000))
        if acked or time.monotonic() - self._finish_started > FLUSH_TIMEOUT_S:
            self.finished = True

    def destroy_node(self) -> None:
        self.backend.close()
        super().destroy_node()

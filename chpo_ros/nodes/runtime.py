"""What every node's ``main(args=None)`` shares: init, a bounded spin loop, a clean SIGTERM.

rclpy's own signal handlers are replaced by ones that only set a flag, and the loop spins in
bounded steps (``CHECK_PERIOD_S``), so SIGTERM / SIGINT always stop a node within ~0.1 s (a
blocking ``spin()`` cannot be interrupted once rclpy's handlers are off). On stop, a node
gets :meth:`ChpoNode.on_stop` with a bounded spin function to drain what is already queued
(the recorder writes the last transitions), then waits (bounded) until its subscribers have
acknowledged everything it published, before the context shuts down.

Executors: ``events`` (rclpy's experimental ``EventsExecutor``, the default: it dispatches in
C++ and costs about 40 % less CPU per message here) or ``single`` (``SingleThreadedExecutor``,
whose every ``spin_once`` rebuilds its wait set in Python). No multi-threaded executor: it
stalled on these machines.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future
from rclpy.utilities import remove_ros_args

from chpo_ros.logic.senders import Sender, SenderWatch, gid_hex

EXECUTORS = ("single", "events")
DEFAULT_EXECUTOR = "events"
"""Every node's default: rclpy's EventsExecutor (C++ dispatch; about 40 % less CPU per message
than SingleThreadedExecutor, whose every spin_once rebuilds its wait set in Python)."""
CHECK_PERIOD_S = 0.02
"""How long :func:`run_nodes` spins between its stop checks. A node that finishes ends the
wait at once."""
FLUSH_TIMEOUT_S = 5.0
"""How long a stopping node waits for its subscribers to acknowledge what it published.
Longer than Fast DDS's default heartbeat period (3 s; chpo-launch's profile makes it 0.1 s):
a sample lost on the way (a full shared-memory queue under load) is only repaired after the
next heartbeat, and a writer that exits before that loses it for good. (A bag once missed
its last 9 steps; the cause was not found, this is one candidate.)"""
SENDER_CHECK_PERIOD_S = 2.0
"""How often a node polls the publishers of its single-sender topics (a graph query, no
message; chpo_ros.logic.senders)."""


class ChpoNode(Node):
    """A ``Node`` with the hooks :func:`run_nodes` uses (``finished``, ``exit_code``,
    ``on_stop``) and the ``executor`` parameter."""

    def __init__(self, node_name: str, **kwargs: Any):
        super().__init__(node_name, **kwargs)
        self._finished = False
        self.on_finished: Callable[[], None] | None = None
        """Called when ``finished`` becomes true (:func:`run_nodes` sets it)."""
        self.exit_code = 0
        desc = ParameterDescriptor(
            description=f"Executor used by this node's process, one of {list(EXECUTORS)}.",
            type=ParameterType.PARAMETER_STRING, read_only=True)
        self.declare_parameter("executor", DEFAULT_EXECUTOR, desc)
        self._clock_handle = self.get_clock().handle
        self.senders = SenderWatch()
        """Publishers of the topics this node expects one sender on (``watch_senders``)."""
        self._sender_timer: Any = None

    def now_ns(self) -> int:
        """``get_clock().now().nanoseconds`` (ROS time, simulated time included), read from
        the clock's handle: building rclpy's ``Time`` object costs 2.5x as much, and the
        per-step path stamps three messages a step (docs/ros_performance.md, 2026-12-17)."""
        with self._clock_handle:
            return self._clock_handle.get_now().nanoseconds

    def watch_senders(self, topic: str) -> None:
        """Poll the publishers of ``topic`` (it must have one) and log a second one."""
        self.senders.watch(self.resolve_topic_name(topic))
        if self._sender_timer is None:
            self._sender_timer = self.create_timer(SENDER_CHECK_PERIOD_S, self.check_senders)

    def check_senders(self) -> None:
        for topic in list(self.senders.last):
            found = [Sender(f"{info.node_namespace.rstrip('/')}/{info.node_name}",
                            gid_hex(info.endpoint_gid))
                     for info in self.get_publishers_info_by_topic(topic)]
            line = self.senders.update(topic, found)
            if line is not None:
                self.get_logger().warning(line)

    @property
    def finished(self) -> bool:
        """Set by the node when its work is done (the spin loop then ends)."""
        return self._finished

    @finished.setter
    def finished(self, value: bool) -> None:
        self._finished = bool(value)
        if value and self.on_finished is not None:
            self.on_finished()

    @property
    def executor_kind(self) -> str:
        kind = self.get_parameter("executor").value
        if kind not in EXECUTORS:
            raise ValueError(f"parameter executor must be one of {list(EXECUTORS)}, got {kind!r}")
        return kind

    def on_stop(self, spin: Callable[[float], None]) -> None:
        """Called once before shutdown; ``spin(seconds)`` processes queued work (bounded)."""

    def flush_publishers(self, timeout: float = FLUSH_TIMEOUT_S) -> bool:
        """Wait (bounded) until every subscriber acknowledged what this node published, so
        that exiting right after loses nothing in flight; True if all were acknowledged."""
        deadline = time.monotonic() + timeout
        ok = True
        for pub in self.publishers:
            if pub.topic_name == "/parameter_events":
                continue
            left = max(deadline - time.monotonic(), 0.0)
            if not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                ok = False
                self.get_logger().warning(
                    f"{pub.topic_name}: not every subscriber acknowledged what this node "
                    f"published within {timeout:g} s; exiting anyway")
        return ok


def make_executor(kind: str, context: Context | None = None) -> Executor:
    """``single`` -> ``SingleThreadedExecutor``, ``events`` -> the experimental EventsExecutor."""
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    if kind == "single":
        return SingleThreadedExecutor(context=context)
    raise ValueError(f"executor must be one of {list(EXECUTORS)}, got {kind!r}")


class StopFlag:
    """Set by SIGTERM / SIGINT (handlers installed by :meth:`install`)."""

    def __init__(self) -> None:
        self.signal: int | None = None

    def __bool__(self) -> bool:
        return self.signal is not None

    def install(self) -> None:
        def handler(signum: int, frame: Any) -> None:
            self.signal = signum

        signal.signal(signal.SIGTERM, handler)
        signal.signal(signal.SIGINT, handler)


def run_nodes(nodes: Sequence[ChpoNode], executor: Executor, stop: Callable[[], bool],
              done: Callable[[], bool] | None = None) -> None:
    """Spin ``nodes`` in bounded steps until ``stop()``, the context ends, or ``done()``
    (default: any node is ``finished``); then call every node's ``on_stop``."""
    # Each spin runs until ``wake`` completes: every CHECK_PERIOD_S (a timer), or when a node
    # finishes. (With the EventsExecutor ``spin_once`` handles one event and then asks the
    # Python context ``ok()``: that return to Python cost ~5 us per event, 50 against 40 us
    # of CPU per round trip of two nodes in one process, 2026-12-17. ``spin_until_future_complete``
    # dispatches them all in C++; its own timeout is not honoured while events keep coming
    # (rclpy 7.1: a lockstep graph never returned), hence the timer. The timer is never
    # reset, unlike the per-step timer resets once seen to disturb the EventsExecutor's
    # timers, docs/ros_performance.md, "Executors".)
    wake: list[Future] = [Future()]

    def end_spin() -> None:
        wake[0].set_result(True)

    for node in nodes:
        executor.add_node(node)
        node.on_finished = end_spin
    if done is None:
        def done() -> bool:
            return any(n.finished for n in nodes)
    context = nodes[0].context
    check_timer = nodes[0].create_timer(CHECK_PERIOD_S, end_spin)
    while not stop() and context.ok() and not done():
        wake[0] = Future()
        executor.spin_until_future_complete(wake[0], timeout_sec=CHECK_PERIOD_S)
    nodes[0].destroy_timer(check_timer)

    def spin(seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while context.ok() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=min(0.02, max(deadline - time.monotonic(), 0.0)))

    for node in nodes:
        node.on_stop(spin)
    for node in nodes:
        if context.ok():
            node.flush_publishers()


def main_for(factory: Callable[[], ChpoNode], args: list[str] | None = None, *,
             help_text: str = "") -> int:
    """The body of a node's ``main``: returns the process exit code.

    ``--help`` before ``--ros-args`` prints ``help_text``; a ``ValueError`` while building
    the node (a bad parameter) is reported on stderr with exit code 2.
    """
    argv = list(sys.argv if args is None else args)
    plain = remove_ros_args(argv)
    if "-h" in plain[1:] or "--help" in plain[1:]:
        print(help_text)
        return 0
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopFlag()
    stop.install()
    node: ChpoNode | None = None
    executor: Executor | None = None
    try:
        try:
            node = factory()
            executor = make_executor(node.executor_kind)
        except ValueError as err:
            print(f"{plain[0] if plain else 'node'}: invalid configuration: {err}",
                  file=sys.stderr, flush=True)
            return 2
        profile_dir = os.environ.get("CHPO_ROS_PROFILE", "")
        if profile_dir:  # cProfile of the whole spin (benchmarks, docs/ros.md)
            import cProfile

            profiler = cProfile.Profile(time.thread_time)  # this thread's CPU
            profiler.enable()
            try:
                run_nodes([node], executor, lambda: bool(stop))
            finally:
                profiler.disable()
                Path(profile_dir).mkdir(parents=True, exist_ok=True)
                name = node.get_fully_qualified_name().strip("/").replace("/", "__")
                profiler.dump_stats(str(Path(profile_dir) / f"{name}.prof"))
        else:
            run_nodes([node], executor, lambda: bool(stop))
        return node.exit_code
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()

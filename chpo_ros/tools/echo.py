"""``chpo-echo``: print the messages of a topic (there is no ``ros2 topic echo`` on PyPI).

    chpo-echo /env_0/observation --count 3
    chpo-echo /env_0/task_spec                      # latched: prints the last one
    chpo-echo /transition --type chpo_msgs/msg/Transition --no-arrays

The command waits up to ``--timeout`` seconds for a publisher of the topic (its type, unless
``--type`` is given, comes from the graph). The subscription's QoS follows the publishers'
(TRANSIENT_LOCAL if they all offer it, RELIABLE if they all do), as ``ros2 topic echo``
does. Output: one YAML-like
document per message, ``---`` between. Exit code 0 after ``--count`` messages (or on
SIGINT/SIGTERM), 1 if the topic never appeared or no message came in ``--timeout``.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from typing import Any

import rclpy
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args

from chpo_ros.nodes.runtime import StopFlag


def message_class(type_name: str) -> type:
    """``chpo_msgs/msg/Observation`` (or ``chpo_msgs/Observation``) -> the message class."""
    parts = type_name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3:
        raise ValueError(f"message type must look like pkg/msg/Name, got {type_name!r}")
    try:
        return getattr(importlib.import_module(f"{parts[0]}.{parts[1]}"), parts[2])
    except (ImportError, AttributeError) as err:
        raise ValueError(f"cannot import message type {type_name!r}: {err}") from None


def to_lines(msg: Any, indent: int = 0, arrays: bool = True) -> list[str]:
    """A message as YAML-like lines (nested messages indented, arrays inline)."""
    pad = "  " * indent
    lines = []
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        if hasattr(value, "get_fields_and_field_types"):
            lines.append(f"{pad}{name}:")
            lines += to_lines(value, indent + 1, arrays)
        elif isinstance(value, (list, tuple)) or hasattr(value, "typecode"):
            items = list(value)
            if not arrays:
                lines.append(f"{pad}{name}: <{len(items)} items>")
            elif items and hasattr(items[0], "get_fields_and_field_types"):
                lines.append(f"{pad}{name}:")
                for item in items:
                    sub = to_lines(item, indent + 2, arrays)
                    lines.append(f"{pad}- " + sub[0].strip())
                    lines += sub[1:]
            else:
                lines.append(f"{pad}{name}: [{', '.join(_fmt(v) for v in items)}]")
        else:
            lines.append(f"{pad}{name}: {_fmt(value)}")
    return lines


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        return repr(value) if value == "" or value.strip() != value else value
    return str(value)


def _wait_for_publisher(node: Any, topic: str, deadline: float, stop: StopFlag) -> str | None:
    """The type of ``topic`` once a publisher of it is discovered (None at the deadline).

    Waiting for the publisher (not just the name) matters: its QoS decides ours, and a
    latched (TRANSIENT_LOCAL) message only reaches a TRANSIENT_LOCAL subscription.
    """
    while time.monotonic() < deadline and not stop:
        infos = node.get_publishers_info_by_topic(topic)
        if infos:
            return str(infos[0].topic_type)
        rclpy.spin_once(node, timeout_sec=0.05)
    return None


def _qos_for(node: Any, topic: str) -> QoSProfile:
    infos = node.get_publishers_info_by_topic(topic)
    latched = bool(infos) and all(
        i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
    reliable = bool(infos) and all(
        i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=100,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                    else DurabilityPolicy.VOLATILE))


def main(args: list[str] | None = None) -> int:
    argv = list(sys.argv if args is None else args)
    parser = argparse.ArgumentParser(prog="chpo-echo", description=__doc__.split("\n")[0])
    parser.add_argument("topic", help="absolute topic name, e.g. /env_0/observation")
    parser.add_argument("--type", help="message type, e.g. chpo_msgs/msg/Observation "
                        "(default: from the graph)")
    parser.add_argument("--count", type=int, default=0, help="stop after N messages (0: never)")
    parser.add_argument("--timeout", type=float, default=10.0,
                        help="seconds to wait for the topic / the first message (0: forever)")
    parser.add_argument("--no-arrays", action="store_true", help="print array lengths only")
    opts = parser.parse_args(remove_ros_args(argv)[1:])
    topic = opts.topic if opts.topic.startswith("/") else "/" + opts.topic

    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopFlag()
    stop.install()
    node = rclpy.create_node("chpo_echo", start_parameter_services=False)
    try:
        forever = opts.timeout <= 0
        deadline = time.monotonic() + (opts.timeout if not forever else 1e12)
        cls = message_class(opts.type) if opts.type else None  # a bad --type fails at once
        type_name = _wait_for_publisher(node, topic, deadline, stop)
        if type_name is None:
            if not stop:
                print(f"chpo-echo: no publisher of {topic} appeared in {opts.timeout} s",
                      file=sys.stderr)
            return 0 if stop else 1
        cls = cls or message_class(type_name)
        received = 0

        def on_msg(msg: Any) -> None:
            nonlocal received
            if received:
                print("---")
            print("\n".join(to_lines(msg, arrays=not opts.no_arrays)), flush=True)
            received += 1

        node.create_subscription(cls, topic, on_msg, _qos_for(node, topic))
        while not stop and (not opts.count or received < opts.count):
            if not received and time.monotonic() > deadline:
                print(f"chpo-echo: no message on {topic} in {opts.timeout} s", file=sys.stderr)
                return 1
            rclpy.spin_once(node, timeout_sec=0.1)
        return 0
    except ValueError as err:
        print(f"chpo-echo: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # e.g. piped into `head`
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())

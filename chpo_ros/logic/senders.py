"""Who publishes on a topic that must have one sender: count and log a second publisher.

The nodes cannot refuse a second sender's messages: rclpy 7.1.6 gives a callback no
publisher GID (docs/robot_bridge.md, "Security"). What they can do is watch the graph:
an env's ``observation`` must come from its one sim or bridge, its ``action`` from the one
policy, the ``transition`` topic from the one recorder. A node polls the publishers of those
topics (``Node.get_publishers_info_by_topic``, which does carry each endpoint's GID) and this
class turns the polls into counts and log lines: one line each time the set of publishers of
a topic changes while it holds more than one, naming each by node and GID.

A node restarted live is a second publisher for a while too: a killed process's endpoint
stays in the graph until DDS's liveliness lease drops it, so a line during a restart is
expected; one that stays names the stranger.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Sender:
    """One publisher endpoint of a topic, as the ROS graph reports it."""

    node: str
    """The publishing node's fully qualified name, e.g. ``/env_0/sim``."""
    gid: str
    """Its endpoint GID in hex (``TopicEndpointInfo.endpoint_gid``)."""

    def __str__(self) -> str:
        return f"{self.node} (gid {self.gid})"


def gid_hex(gid: Iterable[int]) -> str:
    return "".join(f"{b:02x}" for b in gid)


@dataclass
class SenderWatch:
    """Per topic: the publishers seen last, and how often a second one appeared."""

    last: dict[str, frozenset[Sender]] = field(default_factory=dict)
    extra: dict[str, int] = field(default_factory=dict)
    """Per topic: how many times its set of publishers changed to one of more than one."""

    def watch(self, topic: str) -> None:
        self.last.setdefault(topic, frozenset())
        self.extra.setdefault(topic, 0)

    def update(self, topic: str, senders: Iterable[Sender]) -> str | None:
        """Record one poll of ``topic``; the line to log, or None if nothing to say."""
        now = frozenset(senders)
        before = self.last.get(topic, frozenset())
        self.last[topic] = now
        self.extra.setdefault(topic, 0)
        if len(now) <= 1 or now == before:
            return None
        self.extra[topic] += 1
        names = ", ".join(str(s) for s in sorted(now, key=lambda s: (s.node, s.gid)))
        return (f"{len(now)} publishers on {topic}, which must have one: {names}. Either a "
                "node restarted live whose old endpoint has not left the graph yet, or a "
                "second sender; their messages cannot be told apart (checks on shapes, "
                "values and ids still apply to each). "
                f"Seen {self.extra[topic]} time(s) on this topic.")

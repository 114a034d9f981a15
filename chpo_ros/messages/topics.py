"""Topic names and the QoS profile of every role (docs/ros.md, "Topics, services and QoS").

Names are *relative*, so one sim per namespace gives ``/env_0/observation``, ... Every
publisher and subscription is created with :data:`QOS_OVERRIDES`, so a profile can be changed
per topic at start-up with the standard ROS 2 parameters, e.g.
``--ros-args -p qos_overrides./env_0/observation.subscription.depth:=100``.
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions, QoSPolicyKind

# ----------------------------------------------------------------------------- topics
TASK_SPEC = "task_spec"
OBSERVATION = "observation"
ACTION = "action"
TRANSITION = "transition"
POLICY_UPDATE = "policy_update"
RESET_SERVICE = "reset_task"

# ----------------------------------------------------------------------------- QoS
LATCHED = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
"""TaskSpec and PolicyUpdate: the last message reaches late joiners."""

CONTROL = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""Observation and HybridAction publishers: reliable (lockstep loses no step), volatile (no
stale observation is ever answered from a cache), shallow (a lockstep sim has one in flight)."""

INPUTS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=20_000, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""Observation and HybridAction *subscriptions*: CONTROL, but deep. A burst (a flood of
10,000 stray actions in one second: benchmarks/fault_matrix_nodes.py) then waits in the
queue and every message of it is checked and counted by the node, instead of pushing the
one real message out of a queue of 10. A KEEP_LAST queue that overflows drops its oldest
message without counting it anywhere (Fast DDS 2.14 raises no message-lost event for it,
docs/robot_bridge.md, "Floods"), so the depth is what keeps drops countable: at most one
message in flight per env in lockstep, one per period in real time, so 20,000 is only
reached by a sender that is not ours. Reader depth does not have to match the publisher's."""

TRANSITIONS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10_000, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
"""Recorded transitions: reliable and deep, so a slow learner loses nothing, and kept for
late joiners, so a learner restarted live receives what was recorded while it was down
(a TRANSIENT_LOCAL subscription needs a TRANSIENT_LOCAL publisher: publish transitions with
this profile)."""

QOS_OVERRIDES = QoSOverridingOptions(
    policy_kinds=(QoSPolicyKind.HISTORY, QoSPolicyKind.DEPTH, QoSPolicyKind.RELIABILITY,
                  QoSPolicyKind.DURABILITY),
)
"""Parameters ``qos_overrides.<topic>.<publisher|subscription>.<policy>`` (read-only)."""

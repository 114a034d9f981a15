"""Child process for the cross-process smoke test: publishes ``chpo_msgs/Observation``.

Usage: ``python obs_publisher.py TOPIC COUNT``. Waits (bounded) until a subscriber has
matched, publishes COUNT observations with the contents of :func:`observation_fields`, then
stays alive, spinning in bounded steps, until SIGTERM (rclpy's handler shuts the context
down) or a safety deadline. Exit code 0 on a clean stop, 2 if nobody subscribed.
"""

from __future__ import annotations

import array
import sys
import time
from typing import Any

FLAGS = ("terminated", "truncated", "success", "fallback_applied", "action_rejected")
EPISODE_ID = 7_000_000_123  # > 2**32: exercises the uint64 field
MATCH_TIMEOUT_S = 30.0
LINGER_TIMEOUT_S = 60.0


def observation_fields(k: int, count: int) -> dict[str, Any]:
    """Field values of the k-th observation (floats exactly representable in float32)."""
    return {
        "episode_id": EPISODE_ID,
        "step_id": k,
        "obs": [0.5 * k, -1.25, 3.0, 1024.0 + k],
        "reward": k + 0.5,
        "costs": [0.25 * k, 1.0],
        "terminated": k == count - 1,
        "truncated": False,
        "success": k % 2 == 0,
        "fallback_applied": k == 1,
        "action_rejected": False,
    }


def main() -> int:
    import rclpy
    from chpo_msgs.msg import Observation
    from rclpy.executors import ExternalShutdownException
    from rclpy.impl.implementation_singleton import rclpy_implementation
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    topic, count = sys.argv[1], int(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node("chpo_test_obs_publisher")
    qos = QoSProfile(
        depth=max(count, 1), history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE
    )
    pub = node.create_publisher(Observation, topic, qos)
    print("READY", flush=True)
    status = 0
    try:
        deadline = time.monotonic() + MATCH_TIMEOUT_S
        while pub.get_subscription_count() == 0:
            if time.monotonic() > deadline:
                print("NO_SUBSCRIBER", flush=True)
                return 2
            rclpy.spin_once(node, timeout_sec=0.05)
        for k in range(count):
            fields = observation_fields(k, count)
            msg = Observation()
            msg.header.stamp = node.get_clock().now().to_msg()
            msg.header.frame_id = "env_0"
            msg.episode_id = fields["episode_id"]
            msg.step_id = fields["step_id"]
            msg.obs = array.array("f", fields["obs"])
            msg.reward = fields["reward"]
            msg.costs = array.array("d", fields["costs"])
            for flag in FLAGS:
                setattr(msg, flag, fields[flag])
            pub.publish(msg)
        print("PUBLISHED", flush=True)
        # Stay alive so the reliable writer can resend until acknowledged; stop on SIGTERM.
        deadline = time.monotonic() + LINGER_TIMEOUT_S
        while rclpy.ok() and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except rclpy_implementation.RCLError:
        # SIGTERM's shutdown can land between rclpy.ok() and the wait set that spin_once
        # builds ("the given context is not valid"): that is the requested stop.
        if rclpy.ok():
            raise
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == "__main__":
    sys.exit(main())

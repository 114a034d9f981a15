"""A second publisher on a single-sender topic is counted and logged, by node and GID
(chpo_ros.logic.senders; the nodes cannot refuse its messages: no GID per message)."""

from __future__ import annotations

import pytest

from chpo_ros.logic.senders import Sender, SenderWatch, gid_hex

SIM = Sender("/env_0/sim", "01" * 16)
STRANGER = Sender("/injector", "02" * 16)


def test_one_publisher_is_quiet_and_each_new_second_one_is_logged_once() -> None:
    watch = SenderWatch()
    watch.watch("/env_0/action")
    assert watch.update("/env_0/action", []) is None
    assert watch.update("/env_0/action", [SIM]) is None
    line = watch.update("/env_0/action", [SIM, STRANGER])
    assert line is not None and "2 publishers on /env_0/action" in line
    assert "/injector (gid " + "02" * 16 + ")" in line and "/env_0/sim" in line
    assert watch.update("/env_0/action", [STRANGER, SIM]) is None  # same set: said already
    assert watch.extra["/env_0/action"] == 1
    assert watch.update("/env_0/action", [SIM]) is None  # it left
    assert watch.update("/env_0/action", [SIM, STRANGER]) is not None  # it came back
    assert watch.extra["/env_0/action"] == 2


def test_gid_hex() -> None:
    assert gid_hex([1, 171, 0]) == "01ab00"


@pytest.mark.ros
@pytest.mark.timeout(60)
def test_the_sim_logs_a_second_action_publisher(context) -> None:
    pytest.importorskip("chpo_msgs.msg")
    import rclpy
    from chpo_msgs.msg import HybridAction
    from conftest import NodeGraph, params

    from chpo_ros.messages import topics as itf
    from sim_nodes.sim_node import SimNode

    g = NodeGraph(context)
    try:
        sim = g.add(SimNode(context=context, namespace="/env_0", parameter_overrides=params(
            task="moving", seed=0, wait_for_subscribers=9, stats_period=0.0)))
        policy = g.add(rclpy.create_node("policy", namespace="/env_0", context=context))
        policy.create_publisher(HybridAction, itf.ACTION, itf.CONTROL)
        sim.check_senders()
        assert sim.senders.extra == {"/env_0/action": 0}
        stranger = g.add(rclpy.create_node("stranger", context=context))
        stranger.create_publisher(HybridAction, "/env_0/action", itf.CONTROL)

        def seen() -> bool:
            sim.check_senders()
            return sim.senders.extra["/env_0/action"] == 1

        assert g.spin_until(seen, 10.0)
        names = {s.node for s in sim.senders.last["/env_0/action"]}
        assert names == {"/env_0/policy", "/stranger"}
    finally:
        g.close()

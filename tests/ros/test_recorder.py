"""chpo-recorder: pairing into transitions on a live graph, the bag, and a SIGKILL mid-run."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("chpo_msgs.msg")

import rclpy
from chpo_msgs.msg import HybridAction, Observation, Transition
from chpo_msgs.msg import TaskSpec as TaskSpecMsg
from conftest import REPO, check_transitions, expected_transitions, spin_until, stop_process
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from chpo_core.tasks import make_task
from chpo_ros.messages import conversions as cv
from chpo_ros.messages import topics as itf
from chpo_ros.nodes.recorder_node import RecorderNode
from chpo_ros.tools import bag as bagmod
from sim_nodes.sim_node import SimNode

pytestmark = [pytest.mark.ros, pytest.mark.timeout(90)]


def test_recorder_pairs_a_live_episode_into_topic_and_bag(context, responder, tmp_path) -> None:
    faults = "0/3:nan,0/6:skip,0/9:dup"
    bag_path = tmp_path / "bag"
    ex = SingleThreadedExecutor(context=context)
    rec = RecorderNode(context=context, parameter_overrides=[
        Parameter("env_namespaces", value=["/env_0"]),
        Parameter("bag_path", value=str(bag_path)), Parameter("stats_period", value=0.0)])
    sim = SimNode(context=context, namespace="/env_0", parameter_overrides=[
        Parameter("seed", value=6), Parameter("max_episodes", value=1),
        Parameter("max_episode_steps", value=40), Parameter("action_timeout", value=1.0),
        Parameter("wait_for_subscribers", value=2), Parameter("stats_period", value=0.0),
        Parameter("first_episode_id", value=0)])  # the responder's faults name episode 0
    resp = responder.ResponderNode(context=context, namespace="/env_0",
                                   parameter_overrides=[Parameter("faults", value=faults)])
    listener = rclpy.create_node("test_transitions", context=context)
    received: list = []
    listener.create_subscription(Transition, itf.TRANSITION, received.append, itf.TRANSITIONS)
    nodes = [rec, sim, resp, listener]
    for node in nodes:
        ex.add_node(node)
    try:
        assert spin_until(ex, lambda: sim.finished, 30.0), sim.core.stats
        rec.on_stop(lambda s: spin_until(ex, lambda: False, s))  # drain, close the bag
        spin_until(ex, lambda: False, 0.1)
    finally:
        ex.shutdown(timeout_sec=1.0)
        for node in nodes:
            node.destroy_node()
    expected = expected_transitions(responder, make_task("moving"), 6, faults, 40)
    check_transitions(received, expected)
    assert bagmod.is_complete(bag_path)
    check_transitions(bagmod.read_messages(bag_path, Transition), expected)
    spec_msgs = bagmod.read_messages(bag_path, TaskSpecMsg)
    assert len(spec_msgs) == 1 and spec_msgs[0].task_name == "moving"
    stats = rec.envs["/env_0"].joiner.stats
    assert stats.transitions == len(expected) and stats.fallback_transitions == 2
    assert stats.superseded_actions == 0 and stats.duplicates == 1  # the dup
    assert rec.envs["/env_0"].rejections.as_dict() == {"params_nonfinite": 1}  # the NaN one
    assert stats.unpaired_observations == stats.unpaired_actions == 0


def test_sigkill_mid_run_keeps_every_completed_transition(context, ros_env, tmp_path) -> None:
    """The exact guarantee: every transition the recorder published is in the file."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader, make_reader

    bag_path = tmp_path / "bag"
    node = rclpy.create_node("test_fake_sim", namespace="/env_0", context=context)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(node)
    spec = cv.TaskSpecData.from_core(make_task("moving").spec)
    spec_pub = node.create_publisher(TaskSpecMsg, itf.TASK_SPEC, itf.LATCHED)
    spec_pub.publish(cv.build_task_spec(spec))
    obs_pub = node.create_publisher(Observation, itf.OBSERVATION, itf.TRANSITIONS)
    act_pub = node.create_publisher(HybridAction, itf.ACTION, itf.TRANSITIONS)
    received: list = []
    node.create_subscription(Transition, "/transition", received.append, itf.TRANSITIONS)
    proc = subprocess.Popen(
        [sys.executable, "-m", "chpo_ros.nodes.recorder_node", "--ros-args", "-p",
         "env_namespaces:=['/env_0']", "-p", f"bag_path:={bag_path}", "-p", "stats_period:=0.0"],
        cwd=REPO, env=ros_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    killed = False
    try:
        wired = spin_until(ex, lambda: obs_pub.get_subscription_count() > 0
                           and act_pub.get_subscription_count() > 0
                           and len(node.get_publishers_info_by_topic("/transition")) > 0, 30.0)
        assert wired, "recorder never subscribed"

        def obs_msg(s):
            return cv.build_observation(cv.ObservationData(
                0, s, np.full(spec.obs_dim, s, np.float32), reward=0.5 * s,
                costs=np.array([s % 2])))

        obs_pub.publish(obs_msg(0))
        sent = 0
        deadline = time.monotonic() + 30.0
        # Keep the recorder busy; kill it mid-run once it has published 100 transitions.
        while len(received) < 100 and time.monotonic() < deadline:
            act_pub.publish(cv.build_action(cv.ActionData(
                0, sent, sent % 3, np.array([0.1, -0.1], np.float32), policy_version=1)))
            obs_pub.publish(obs_msg(sent + 1))
            sent += 1
            ex.spin_once(timeout_sec=0.001)
        assert len(received) >= 100, f"only {len(received)} transitions in time"
        proc.kill()  # SIGKILL our own child, mid-run (the only SIGKILL in the suite)
        killed = True
        proc.wait(timeout=10)
    finally:
        if not killed:
            stop_process(proc)
        else:
            proc.communicate(timeout=10)
        ex.shutdown(timeout_sec=1.0)
        node.destroy_node()

    mcap_file = bag_path / "bag.mcap"
    assert mcap_file.is_file() and not (bag_path / "metadata.yaml").exists()
    assert not bagmod.is_complete(bag_path)
    with open(mcap_file, "rb") as f, pytest.raises(McapError):  # no footer: seeking fails
        list(make_reader(f).iter_messages())
    records = []
    with open(mcap_file, "rb") as f:  # ... mcap's non-seeking reader reads everything flushed
        try:
            for _, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                if channel.topic == "/transition":
                    records.append(message)
        except McapError:
            pass  # the torn tail of the chunk being written when the process died
    on_disk = bagmod.read_messages(bag_path, Transition)
    assert len(on_disk) == len(records)
    seqs = [t.sequence for t in on_disk]
    assert seqs == list(range(len(seqs)))  # contiguous from 0, no gap
    got = {t.sequence for t in received}
    assert got <= set(seqs), f"published but not on disk: {sorted(got - set(seqs))[:5]}"
    for t in on_disk:
        d = cv.parse_transition(t)
        assert d.obs[0] == d.step_id and d.next_obs[0] == d.step_id + 1
        assert d.discrete == d.step_id % 3 and d.reward == 0.5 * (d.step_id + 1)


def _spec(obs_dim: int) -> TaskSpecMsg:
    return cv.build_task_spec(cv.TaskSpecData(
        task_name="robot", obs_dim=obs_dim, num_discrete=2, num_params=1,
        param_mask=np.ones((2, 1), bool), param_low=-np.ones(1, np.float32),
        param_high=np.ones(1, np.float32), cost_names=("c",), cost_limits=np.ones(1),
        fallback_discrete=0, fallback_params=np.zeros(1, np.float32)))


def test_recorder_rejects_bad_messages_and_keeps_pairing(context, tmp_path) -> None:
    """An observation of another length, NaN / negative-cost observations, a re-published
    TaskSpec with another obs_dim and an action with a future episode id: each rejected and
    counted (or kept apart), the node alive, every real step recorded."""
    ex = SingleThreadedExecutor(context=context)
    rec = RecorderNode(context=context, parameter_overrides=[
        Parameter("env_namespaces", value=["/env_0"]), Parameter("record_bag", value=False),
        Parameter("stats_period", value=0.0)])
    bridge = rclpy.create_node("faulty_bridge", namespace="/env_0", context=context)
    spec_pub = bridge.create_publisher(TaskSpecMsg, itf.TASK_SPEC, itf.LATCHED)
    obs_pub = bridge.create_publisher(Observation, itf.OBSERVATION, itf.CONTROL)
    act_pub = bridge.create_publisher(HybridAction, itf.ACTION, itf.CONTROL)
    received: list = []
    bridge.create_subscription(Transition, rec.transition_topic, received.append,
                               itf.TRANSITIONS)
    nodes = [rec, bridge]
    for node in nodes:
        ex.add_node(node)

    def send(pub, data) -> None:
        pub.publish(cv.build_observation(data) if pub is obs_pub else cv.build_action(data))
        spin_until(ex, lambda: False, 0.01)  # keep within the publishers' depth of 10

    def obs(k: int, **changes) -> cv.ObservationData:
        return cv.ObservationData(0, k, np.full(2, k, np.float32), 1.0, np.zeros(1))._replace(
            **changes)

    try:
        spec_pub.publish(_spec(2))
        assert spin_until(ex, lambda: obs_pub.get_subscription_count() >= 1
                          and act_pub.get_subscription_count() >= 1, 10.0)
        assert spin_until(ex, lambda: rec.envs["/env_0"].inputs is not None, 10.0)
        for k in range(10):
            if k == 2:
                send(obs_pub, obs(2, obs=np.zeros(7, np.float32)))
            if k == 3:
                send(act_pub, cv.ActionData(10**6, 0, 1, np.zeros(1, np.float32)))
                spec_pub.publish(_spec(7))
            if k == 5:
                send(obs_pub, obs(5, obs=np.array([np.nan, 0], np.float32)))
                send(obs_pub, obs(5, costs=np.array([-1.0])))
            send(obs_pub, obs(k))
            send(act_pub, cv.ActionData(0, k, 1, np.zeros(1, np.float32)))
        send(obs_pub, obs(10))
        assert spin_until(ex, lambda: len(received) == 10, 10.0), len(received)
        env = rec.envs["/env_0"]
        assert spin_until(ex, lambda: "spec_mismatch" in env.rejections.counts, 5.0)
    finally:
        ex.shutdown(timeout_sec=1.0)
        for node in nodes:
            node.destroy_node()
    assert [t.step_id for t in received] == list(range(10))
    assert env.rejections.as_dict() == {"cost_negative": 1, "obs_length": 1,
                                        "obs_nonfinite": 1, "spec_mismatch": 1}
    assert env.inputs is not None and env.inputs.obs_dim == 2  # the first spec's
    assert env.joiner.stats.unpaired_observations == 0
    assert env.joiner.close().unpaired_actions == 1  # the future-id action, counted at close

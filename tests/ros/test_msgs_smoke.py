"""Smoke tests of the ROS 2 layer: the chpo_msgs interfaces, in process and across processes.

Skipped cleanly when rclpy or chpo_msgs is not importable (e.g. a venv without the ROS
wheels). All spinning is bounded (``spin_once`` with timeouts and deadlines); every rclpy
context is private and installs no signal handlers.
"""

from __future__ import annotations

import array
import importlib.util
import os
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
chpo_msg = pytest.importorskip("chpo_msgs.msg")
chpo_srv = pytest.importorskip("chpo_msgs.srv")

from conftest import spin_until  # noqa: E402  (tests/ros/conftest.py)
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.timeout(90)]

CHILD = Path(__file__).with_name("obs_publisher.py")


def _load_child_module():
    spec = importlib.util.spec_from_file_location("chpo_test_obs_publisher", CHILD)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _stop(proc: subprocess.Popen[str]) -> tuple[str, str]:
    """SIGTERM our child by PID and collect its output (SIGKILL only if it hangs)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate(timeout=5)
        pytest.fail(f"child ignored SIGTERM\nstdout:\n{out}\nstderr:\n{err}")


def test_environment_is_private(ros_domain_id: int, ros_env: Callable[..., dict[str, str]]) -> None:
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert 1 <= ros_domain_id <= 101
    assert os.environ["ROS_DOMAIN_ID"] == str(ros_domain_id)
    env = ros_env(ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET")
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert env["ROS_DOMAIN_ID"] == str(ros_domain_id)
    assert Path(env["ROS_LOG_DIR"]).is_dir()


def test_interfaces_roundtrip_through_cdr() -> None:
    """Every chpo_msgs type serialises and deserialises with the rmw's CDR, no ROS graph."""
    spec = chpo_msg.TaskSpec(
        task_name="point_goal",
        obs_dim=4,
        num_discrete=2,
        num_params=3,
        interface_version=chpo_msg.TaskSpec.INTERFACE_VERSION,
        param_mask=[True, False, True, False, True, True],
        param_low=array.array("f", [-1.0] * 3),
        param_high=array.array("f", [1.0] * 3),
        cost_names=["collision", "speed"],
        cost_limits=array.array("d", [25.0, 10.0]),
        fallback_discrete=1,
        fallback_params=array.array("f", [0.0] * 3),
        step_period=0.05,
        max_episode_steps=200,
    )
    back = deserialize_message(serialize_message(spec), chpo_msg.TaskSpec)
    assert back.task_name == "point_goal" and back.num_params == 3
    assert list(back.param_mask) == [True, False, True, False, True, True]
    assert list(back.cost_names) == ["collision", "speed"]
    assert back.obs_low.tolist() == [] and back.interface_version == 1

    action = chpo_msg.HybridAction(
        episode_id=3,
        step_id=9,
        discrete=1,
        params=array.array("f", [0.5, -0.5, 0.0]),
        log_prob_discrete=-0.69,
        log_prob_continuous=-1.5,
        policy_version=4,
        source=chpo_msg.HybridAction.SOURCE_FALLBACK,
    )
    back = deserialize_message(serialize_message(action), chpo_msg.HybridAction)
    assert (back.episode_id, back.step_id, back.discrete, back.policy_version) == (3, 9, 1, 4)
    assert back.source == 1 and chpo_msg.HybridAction.SOURCE_OPERATOR == 2
    assert np.frombuffer(back.params, dtype=np.float32).tolist() == [0.5, -0.5, 0.0]

    tr = chpo_msg.Transition(
        sequence=2**40,
        episode_id=1,
        step_id=2,
        obs=array.array("f", [1.0]),
        discrete=0,
        params=array.array("f", [0.25]),
        reward=-1.0,
        costs=array.array("d", [1.0]),
        next_obs=array.array("f", [2.0]),
        truncated=True,
        fallback_applied=True,
    )
    back = deserialize_message(serialize_message(tr), chpo_msg.Transition)
    assert back.sequence == 2**40 and back.truncated and not back.terminated
    assert back.next_obs.tolist() == [2.0] and back.fallback_applied

    upd = chpo_msg.PolicyUpdate(
        version=5,
        checkpoint_path="/tmp/ckpt.pt",
        sha256="ab" * 32,
        epoch=7,
        cost_update=True,
        episodic_cost_estimate=array.array("d", [12.5]),
        episodic_reward=3.25,
    )
    back = deserialize_message(serialize_message(upd), chpo_msg.PolicyUpdate)
    assert back.sha256 == "ab" * 32 and back.cost_update and back.episodic_cost_estimate[0] == 12.5

    req = chpo_srv.ResetTask.Request(has_seed=True, seed=-12345)
    back = deserialize_message(serialize_message(req), chpo_srv.ResetTask.Request)
    assert back.has_seed and back.seed == -12345
    resp = chpo_srv.ResetTask.Response(accepted=True, reason="")
    resp.observation.obs = array.array("f", [0.0, 1.0])
    back = deserialize_message(serialize_message(resp), chpo_srv.ResetTask.Response)
    assert back.accepted and back.observation.obs.tolist() == [0.0, 1.0]


def test_reset_service_in_process(context: Context) -> None:
    """ResetTask request/response with its nested Observation, server and client in one context."""
    server = rclpy.create_node("chpo_test_reset_server", context=context)
    client_node = rclpy.create_node("chpo_test_reset_client", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(server)
    executor.add_node(client_node)

    def handle(request, response):
        response.accepted = request.has_seed
        response.reason = "" if request.has_seed else "seed required"
        response.observation.episode_id = 11
        response.observation.obs = array.array("f", [float(request.seed), 0.5])
        return response

    server.create_service(chpo_srv.ResetTask, "reset_task", handle)
    client = client_node.create_client(chpo_srv.ResetTask, "reset_task")
    assert spin_until(executor, client.service_is_ready, 10.0), "service never became ready"
    future = client.call_async(chpo_srv.ResetTask.Request(has_seed=True, seed=42))
    assert spin_until(executor, future.done, 10.0), "no response"
    result = future.result()
    assert result.accepted and result.reason == ""
    assert result.observation.episode_id == 11
    assert result.observation.obs.tolist() == [42.0, 0.5]
    executor.shutdown(timeout_sec=1.0)


def test_observation_crosses_processes(
    context: Context, ros_env: Callable[..., dict[str, str]]
) -> None:
    """An Observation published by a child process arrives intact on loopback."""
    child = _load_child_module()
    topic, count = "/chpo_test/env_0/observation", 5
    node = rclpy.create_node("chpo_test_obs_listener", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    received: dict[int, object] = {}
    qos = QoSProfile(
        depth=count, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE
    )
    node.create_subscription(
        chpo_msg.Observation, topic, lambda m: received.setdefault(m.step_id, m), qos
    )

    proc = subprocess.Popen(
        [sys.executable, str(CHILD), topic, str(count)],
        env=ros_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        ok = spin_until(executor, lambda: len(received) >= count or proc.poll() is not None, 45.0)
        # Drain anything already delivered if the child exited early.
        spin_until(executor, lambda: len(received) >= count, 0.5 if ok else 0.0)
    finally:
        out, err = _stop(proc)
        executor.shutdown(timeout_sec=1.0)

    assert len(received) == count, f"got steps {sorted(received)}\nstdout:\n{out}\nstderr:\n{err}"
    assert "PUBLISHED" in out
    assert proc.returncode == 0, f"child exit {proc.returncode}\nstderr:\n{err}"
    for k in range(count):
        msg = received[k]
        want = child.observation_fields(k, count)
        assert msg.header.frame_id == "env_0"
        assert msg.episode_id == want["episode_id"] and msg.step_id == k
        obs = np.frombuffer(msg.obs, dtype=np.float32)
        np.testing.assert_array_equal(obs, np.asarray(want["obs"], dtype=np.float32))
        np.testing.assert_array_equal(np.frombuffer(msg.costs, dtype=np.float64), want["costs"])
        assert msg.reward == want["reward"]
        for flag in child.FLAGS:
            assert getattr(msg, flag) is want[flag], flag

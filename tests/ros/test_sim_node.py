"""The sim node in a private context, driven by the test responder (a policy test double)."""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("chpo_msgs.msg")

import rclpy
from chpo_msgs.srv import ResetTask
from conftest import NodeGraph, headless_episodes, params
from rclpy.parameter import Parameter

from chpo_core.tasks import make_task
from chpo_ros.messages import topics as itf
from sim_nodes.gym_bridge import GymBridgeNode
from sim_nodes.sim_node import SimNode

pytestmark = [pytest.mark.ros, pytest.mark.timeout(60)]
NS = "/env_0"


@pytest.fixture
def graph(context):
    g = NodeGraph(context)
    yield g
    g.close()


def expected_rows(responder, task, seed, episodes, faults="", max_episode_steps=0):
    spec = task.spec
    faults = responder.parse_faults(faults)

    def action_for(e, s):
        if responder.FAULTS.get(faults.get((e, s), ""), False):
            return spec.fallback_discrete, spec.fallback_params
        return responder.scripted_action(e, s, spec.num_discrete, spec.num_params)

    return headless_episodes(task, seed, episodes, action_for, max_episode_steps)


def assert_matches(observations, rows) -> None:
    assert len(observations) == len(rows), (len(observations), len(rows))
    for got, (e, s, obs, reward, costs, term, trunc) in zip(observations, rows, strict=True):
        assert (got.episode_id, got.step_id) == (e, s)
        assert got.obs.dtype == np.float32 and np.array_equal(got.obs, obs), (e, s)
        assert got.reward == reward and np.array_equal(got.costs, costs), (e, s)
        assert (got.terminated, got.truncated) == (term, trunc), (e, s)


@pytest.mark.parametrize("executor_kind", ["single", "events"])
def test_lockstep_episodes_bit_identical_to_headless(context, responder, executor_kind) -> None:
    """Two full episodes (auto-reset in between) equal HybridVectorEnv's, bit for bit."""
    g = NodeGraph(context, executor_kind)
    try:
        sim = g.add(SimNode(context=context, namespace=NS, parameter_overrides=params(
            task="moving", seed=3, max_episodes=2, wait_for_subscribers=2, action_timeout=10.0,
            stats_period=0.0, first_episode_id=0)))
        g.add(responder.ResponderNode(context=context, namespace=NS))
        assert g.spin_until(lambda: sim.finished), sim.core.stats
        g.spin_until(lambda: False, 0.05)  # let the listener take the last observation
        assert_matches(g.observations, expected_rows(responder, make_task("moving"), 3, 2))
        stats = sim.core.stats
        assert stats.episodes == 2 and stats.fallbacks == 0 and stats.actions_rejected == 0
        assert stats.steps == len(g.observations) - 2  # two step-0 observations
        assert g.observations[0].frame_id == "env_0"
    finally:
        g.close()


def test_bad_actions_are_rejected_flagged_and_the_node_stays_up(graph, responder) -> None:
    faults = ("0/2:nan,0/4:inf,0/6:long,0/8:k_range,0/10:wrong_ids,0/12:skip,"
              "0/14:stale_then_ok,0/16:dup")
    sim = graph.add(SimNode(context=graph.context, namespace=NS, parameter_overrides=params(
        task="moving", seed=8, max_episodes=1, action_timeout=1.0, wait_for_subscribers=2,
        max_episode_steps=30, stats_period=0.0, first_episode_id=0)))
    graph.add(responder.ResponderNode(context=graph.context, namespace=NS,
                                      parameter_overrides=params(faults=faults)))
    assert graph.spin_until(lambda: sim.finished)
    graph.spin_until(lambda: False, 0.05)
    rows = expected_rows(responder, make_task("moving"), 8, 1, faults, max_episode_steps=30)
    assert_matches(graph.observations, rows)
    flags = {o.step_id - 1: (o.fallback_applied, o.action_rejected) for o in graph.observations}
    for step in (2, 4, 6, 8):  # invalid content: fallback at once, rejected
        assert flags[step] == (True, True), step
    assert flags[10] == (True, True)  # wrong ids, then the timeout
    assert flags[12] == (True, False)  # no answer: timeout
    assert flags[14] == flags[16] == (False, False)  # stale / duplicate answers are harmless
    assert sum(f == (False, False) for f in flags.values()) == len(flags) - 6
    s = sim.core.stats
    assert (s.actions_rejected, s.timeouts, s.actions_wrong_ids) == (4, 2, 1)
    assert s.actions_stale >= 2 and s.fallbacks == 6


def test_reset_service_and_runtime_parameters(graph, responder) -> None:
    sim = graph.add(SimNode(context=graph.context, namespace=NS, parameter_overrides=params(
        task="hardmove", num_actuators=6, seed=1, wait_for_subscribers=1,
        wait_for_action_publishers=0, action_timeout=30.0, stats_period=0.0,
        first_episode_id=0)))
    client_node = graph.add(rclpy.create_node("test_client", namespace=NS,
                                              context=graph.context))
    client = client_node.create_client(ResetTask, itf.RESET_SERVICE)
    assert graph.spin_until(lambda: len(graph.observations) >= 1)  # episode 0 started
    assert sim.backend.spec.num_params == 6 and sim.core.pending == (0, 0)

    future = client.call_async(ResetTask.Request(has_seed=True, seed=42))
    assert graph.spin_until(future.done)
    reply = future.result()
    assert reply.accepted and reply.reason == ""
    assert (reply.observation.episode_id, reply.observation.step_id) == (1, 0)
    assert graph.spin_until(lambda: len(graph.observations) >= 2)
    headless = make_task("hardmove", num_actuators=6)
    from chpo_core.tasks import HybridVectorEnv

    obs, _ = HybridVectorEnv(headless, 1).reset(42)
    assert np.array_equal(graph.observations[-1].obs, obs[0])

    # training_mode switches to the long timeout at runtime; read-only ones cannot change.
    result = sim.set_parameters([Parameter("training_mode", value=True),
                                 Parameter("training_action_timeout", value=120)])
    assert all(r.successful for r in result)
    assert sim.core.action_timeout == 120.0 and sim.cfg.training_mode
    bad = sim.set_parameters([Parameter("action_timeout", value=-1.0)])
    assert not bad[0].successful and "action_timeout" in bad[0].reason
    ro = sim.set_parameters([Parameter("task", value="parking")])
    assert not ro[0].successful
    assert sim.get_parameter("task").value == "hardmove"


def test_invalid_parameters_raise_value_errors_naming_them(context) -> None:
    with pytest.raises(ValueError, match="task must be one of"):
        SimNode(context=context, parameter_overrides=params(task="nope"))
    with pytest.raises(ValueError, match="task_kwargs is not valid JSON"):
        SimNode(context=context, parameter_overrides=params(task_kwargs="{bad"))
    with pytest.raises(ValueError, match="rejects the keyword arguments"):
        SimNode(context=context, parameter_overrides=params(task_kwargs='{"wings": 2}'))
    with pytest.raises(ValueError, match=r"parameter rate_hz: .*out of range"):
        SimNode(context=context, parameter_overrides=params(rate_hz=0.0))


def test_realtime_mode_steps_on_its_timer(graph, responder) -> None:
    sim = graph.add(SimNode(context=graph.context, namespace=NS, parameter_overrides=params(
        task="moving", seed=2, mode="realtime", rate_hz=100.0, action_timeout=0.05,
        wait_for_subscribers=2, stats_period=0.0)))
    graph.add(responder.ResponderNode(context=graph.context, namespace=NS))
    start = time.monotonic()
    assert graph.spin_until(lambda: len(graph.observations) >= 30)
    elapsed = time.monotonic() - start
    assert elapsed > 0.2  # ~100 Hz, not as fast as possible
    assert sim.core.stats.actions_applied > 0
    assert len(sim.core.latencies) > 0 and min(sim.core.latencies) < 0.05
    assert np.isclose(sim.backend.spec.step_period, 0.01)


def test_gym_bridge_serves_a_registered_gymnasium_env(graph, responder) -> None:
    """chpo/Moving-v0 through the bridge equals the Gymnasium env stepped directly."""
    import gymnasium as gym

    bridge = graph.add(GymBridgeNode(context=graph.context, namespace=NS,
                                     parameter_overrides=params(
                                         env="chpo/Moving-v0", env_kwargs='{"num_zones": 2}',
                                         seed=4, max_episodes=1, wait_for_subscribers=2,
                                         action_timeout=10.0,
                                         max_episode_steps=25, stats_period=0.0)))
    graph.add(responder.ResponderNode(context=graph.context, namespace=NS))
    assert graph.spin_until(lambda: bridge.finished)
    graph.spin_until(lambda: False, 0.05)
    spec = bridge.backend.spec
    assert spec.obs_dim == 14 and spec.fallback_discrete == 2  # hints from the env's task
    env = gym.make("chpo/Moving-v0", num_zones=2)
    obs, _ = env.reset(seed=4)
    got = graph.observations
    assert np.array_equal(got[0].obs, obs)
    assert got[0].episode_id > 10**15 and {o.episode_id for o in got} == {got[0].episode_id}
    for item in got[1:]:
        # ids count up from the bridge's start-up time (first_episode_id -1, the default)
        k, p = responder.scripted_action(item.episode_id, item.step_id - 1, 3, 2)
        obs, reward, term, trunc, info = env.step((k, p))
        assert np.array_equal(item.obs, obs) and item.reward == reward
        assert item.costs.tolist() == [info["cost"]] and item.terminated == term
    assert got[-1].terminated or (got[-1].truncated and got[-1].step_id == 25)

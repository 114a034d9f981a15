"""A robot of its own shape (sim_nodes/examples/rover.py: obs 8, K 3, P 2, a masked parameter,
cost limit 5.0) trained through the nodes from its TaskSpec alone (task from_spec), and a
policy from that checkpoint refusing a robot of another shape (the template's fake cart)."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("chpo_msgs.msg")

from conftest import params, spin_until

from chpo_core.checkpoint import load_checkpoint
from chpo_core.tasks.spec_task import FROM_SPEC, RECORD_KEY
from chpo_ros.nodes.learner_node import LearnerNode
from chpo_ros.nodes.policy_node import PolicyNode
from chpo_ros.nodes.recorder_node import RecorderNode
from chpo_ros.nodes.runtime import make_executor
from sim_nodes.examples.rover import PARAM_MASK, RoverNode
from sim_nodes.robot_bridge_template import RobotBridgeNode

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]
NS = "/env_0"
TRAIN = {"task": FROM_SPEC, "seed": 1, "rollout_steps": 16, "update_epochs": 1,
         "minibatch_size": 16, "torch_threads": 1, "total_steps": 32}  # two tiny epochs


def spin_nodes(context, nodes: list, done, timeout: float) -> bool:
    executor = make_executor("single", context)
    for node in nodes:
        executor.add_node(node)
    try:
        return spin_until(executor, done, timeout)
    finally:
        executor.shutdown(timeout_sec=1.0)
        for node in nodes:
            node.destroy_node()


def test_a_robot_trains_from_its_task_spec_and_its_policy_refuses_another_shape(
        context, tmp_path) -> None:
    out = tmp_path / "rover"
    learner = LearnerNode(context=context, parameter_overrides=params(
        env_namespaces=[NS], out_dir=str(out), tensorboard=False, stats_period=0.0, **TRAIN))
    assert not learner.built  # nothing to build from before the robot's TaskSpec
    recorder = RecorderNode(context=context, parameter_overrides=params(
        env_namespaces=[NS], record_bag=False, stats_period=0.0))
    policy = PolicyNode(context=context, parameter_overrides=params(
        env_namespaces=[NS], wait_for_action_subscribers=2, stats_period=0.0, **TRAIN))
    rover = RoverNode(context=context, namespace=NS, parameter_overrides=params(
        seed=5, training_mode=True, wait_for_subscribers=2, max_episode_steps=12,
        stats_period=0.0))
    assert spin_nodes(context, [learner, recorder, policy, rover],
                      lambda: learner.finished, 60.0), learner.spec_ok
    assert learner.exit_code == 0 and learner.algo.epoch == 2
    state = load_checkpoint(out / "checkpoint.pt")
    arch = state["architecture"]
    assert (arch["obs_dim"], arch["num_discrete"], arch["num_params"], arch["num_costs"]) == (
        8, 3, 2, 1)
    assert state["model"]["param_mask"].bool().tolist() == PARAM_MASK.tolist()
    assert state["config"]["task"] == FROM_SPEC and state["config"]["cost_limits"] == [5.0]
    assert state[RECORD_KEY]["name"] == "rover" and state[RECORD_KEY]["cost_names"] == ["hazard"]
    assert state["counters"]["epoch"] == 2
    assert json.loads((out / "task_spec.json").read_text())["obs_dim"] == 8
    # epoch 2 trained on transitions of version 1: the policy had swapped in the learner's weights
    assert policy.core.model.obs_dim == 8 and policy.core.version >= 1

    # The robot's policy against a robot of another shape: refused, naming the fields.
    ns = "/env_1"
    evaluator = PolicyNode(context=context, parameter_overrides=params(
        env_namespaces=[ns], checkpoint=str(out / "checkpoint.pt"), exit_on_mismatch=True,
        stats_period=0.0))
    cart = RobotBridgeNode(context=context, namespace=ns, parameter_overrides=params(
        wait_for_subscribers=1, wait_for_action_publishers=0, max_episodes=1,
        max_episode_steps=3, stats_period=0.0))
    assert spin_nodes(context, [evaluator, cart], lambda: evaluator.finished, 20.0)
    problems = evaluator.envs[0].problems
    assert evaluator.exit_code == 1 and evaluator.envs[0].ok is False
    assert "obs_dim: the network has 8, this TaskSpec 2" in problems
    assert "num_discrete: the network has 3, this TaskSpec 2" in problems
    assert "cost_names: the network has ['hazard'], this TaskSpec ['out_of_bounds']" in problems


def test_cost_limits_given_by_the_user_win_over_the_task_spec_s(context, tmp_path) -> None:
    learner = LearnerNode(context=context, parameter_overrides=params(
        env_namespaces=[NS], out_dir=str(tmp_path / "run"), tensorboard=False,
        stats_period=0.0, cost_limits=[2.0], **TRAIN))
    rover = RoverNode(context=context, namespace=NS, parameter_overrides=params(
        stats_period=0.0))
    assert spin_nodes(context, [learner, rover], lambda: learner.built, 20.0)
    assert list(learner.algo.cost_limits) == [2.0] and learner.spec_ok == {"env_0": True}
    assert json.loads((tmp_path / "run" / "config.json").read_text())["cost_limits"] == [2.0]


def test_a_resumed_robot_learner_refuses_a_robot_of_another_shape(context, tmp_path) -> None:
    out = tmp_path / "rover"
    learner = LearnerNode(context=context, parameter_overrides=params(
        env_namespaces=[NS], out_dir=str(out), tensorboard=False, stats_period=0.0,
        **{**TRAIN, "total_steps": 16}))
    recorder = RecorderNode(context=context, parameter_overrides=params(
        env_namespaces=[NS], record_bag=False, stats_period=0.0))
    policy = PolicyNode(context=context, parameter_overrides=params(
        env_namespaces=[NS], wait_for_action_subscribers=2, stats_period=0.0,
        **{**TRAIN, "total_steps": 16}))
    rover = RoverNode(context=context, namespace=NS, parameter_overrides=params(
        training_mode=True, wait_for_subscribers=2, stats_period=0.0))
    assert spin_nodes(context, [learner, recorder, policy, rover],
                      lambda: learner.finished, 60.0)
    # Resumed: the network comes from the checkpoint's record, before any TaskSpec.
    resumed = LearnerNode(context=context, parameter_overrides=params(
        env_namespaces=[NS], out_dir=str(out), resume=str(out), tensorboard=False,
        stats_period=0.0, exit_on_mismatch=True))
    assert resumed.built and resumed.algo.model.obs_dim == 8
    cart = RobotBridgeNode(context=context, namespace=NS, parameter_overrides=params(
        stats_period=0.0))
    assert spin_nodes(context, [resumed, cart], lambda: resumed.finished, 20.0)
    assert resumed.exit_code == 1 and resumed.spec_ok == {"env_0": False}

"""chpo-policy in a private context: answering a sim node, refusing a mismatching TaskSpec,
verifying PolicyUpdates before swapping weights."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

pytest.importorskip("rclpy")
pytest.importorskip("chpo_msgs.msg")

import rclpy
from chpo_msgs.msg import PolicyUpdate
from chpo_msgs.msg import TaskSpec as TaskSpecMsg
from conftest import REPO, NodeGraph, params

from chpo_core.algos.chpo import CHPO
from chpo_core.checkpoint import load_policy, save_checkpoint, sha256_of
from chpo_core.config import TrainConfig
from chpo_ros.messages import conversions as cv
from chpo_ros.messages import topics as itf
from chpo_ros.nodes.policy_node import PolicyNode
from sim_nodes.sim_node import SimNode

pytestmark = [pytest.mark.ros, pytest.mark.timeout(90)]
NS = "/env_0"


class Payload:
    """Code in a pickle: unpickling it calls ``print``; ``weights_only`` refuses it."""

    def __reduce__(self):
        return (print, ("a checkpoint ran code",))


def make_checkpoint(path, task: str = "moving", seed: int = 0, epoch: int = 0,
                    perturb: float = 0.0):
    cfg = TrainConfig(task=task, seed=seed, num_envs=1, rollout_steps=8, torch_threads=1)
    algo = CHPO(cfg)
    algo.epoch = epoch
    if perturb:
        with torch.no_grad():
            for p in algo.model.parameters():
                p.add_(perturb)
    return save_checkpoint(algo.state_dict(), path)


@pytest.fixture
def graph(context):
    g = NodeGraph(context, record_actions=True, timeout=30.0)
    yield g
    g.close()


def sim(graph: NodeGraph, task: str = "moving", **extra) -> SimNode:
    values = {"task": task, "seed": 7, "max_episodes": 1, "max_episode_steps": 25,
              "action_timeout": 20.0, "wait_for_subscribers": 2,
              "wait_for_action_publishers": 1, "stats_period": 0.0, **extra}
    return graph.add(SimNode(context=graph.context, namespace=NS,
                             parameter_overrides=params(**values)))


def test_answers_a_sim_with_the_ids_and_log_probs_of_model_act(graph, tmp_path) -> None:
    ckpt = make_checkpoint(tmp_path / "ckpt.pt", epoch=3)
    policy = graph.add(PolicyNode(context=graph.context, parameter_overrides=params(
        env_namespaces=[NS], checkpoint=str(ckpt), deterministic=False, seed=5,
        wait_for_action_subscribers=2, stats_period=0.0)))
    assert policy.mode == "eval"
    s = sim(graph)
    assert graph.spin_until(lambda: s.finished), s.core.stats
    assert graph.spin_until(lambda: len(graph.actions) == 25, 5.0)
    stats = s.core.stats
    assert stats.fallbacks == 0 and stats.actions_applied == 25 and stats.actions_stale == 0
    model, gen = load_policy(ckpt), torch.Generator().manual_seed(5)
    answered = [o for o in graph.observations if not o.done]
    assert len(answered) == len(graph.actions) == 25  # the terminal one is not answered
    for o, a in zip(answered, graph.actions, strict=True):
        ref = model.act(o.obs[None], generator=gen)
        assert (a.episode_id, a.step_id) == (o.episode_id, o.step_id)
        assert (a.policy_version, a.source, a.frame_id) == (3, cv.SOURCE_POLICY, "env_0")
        assert a.discrete == ref.k[0] and np.array_equal(a.params, ref.p[0])
        assert a.log_prob_discrete == ref.log_prob_discrete[0]
        assert a.log_prob_continuous == ref.log_prob_continuous[0]
    assert not any(o.fallback_applied for o in graph.observations)


@pytest.mark.parametrize("first_episode_id", [-1, 0])
def test_a_restarted_sim_is_answered_when_its_ids_continue(graph, tmp_path,
                                                           first_episode_id) -> None:
    """A sim replaced mid-episode by a new process: with the default first_episode_id (-1,
    the start-up time) the new sim's ids are above the old ones and the policy answers it.
    Ids restarting at 0 look like old observations to the policy (as to the recorder and the
    learner), so it ignores them and the new sim times out: why -1 is the default."""
    ckpt = make_checkpoint(tmp_path / "ckpt.pt")
    policy = graph.add(PolicyNode(context=graph.context, parameter_overrides=params(
        env_namespaces=[NS], checkpoint=str(ckpt), wait_for_action_subscribers=2,
        stats_period=0.0)))
    old = sim(graph, max_episodes=0, max_episode_steps=0, first_episode_id=first_episode_id)
    assert graph.spin_until(lambda: len(graph.actions) >= 10)
    last_old_id = old.core.episode_id
    graph.executor.remove_node(old)
    graph.nodes.remove(old)
    old.destroy_node()  # the "crash": mid-episode, its open step never answered
    new = sim(graph, max_episodes=1, max_episode_steps=5, action_timeout=0.2,
              first_episode_id=first_episode_id)
    assert graph.spin_until(lambda: new.finished), new.core.stats
    stats = new.core.stats
    if first_episode_id == -1:
        assert new.core.episode_id > last_old_id
        assert stats.actions_applied == 5 and stats.fallbacks == 0
    else:
        assert new.core.episode_id == last_old_id == 0
        assert stats.timeouts == 5 and stats.actions_applied == 0
        assert policy.core.stats.old_observations >= 5


def test_refuses_a_task_spec_that_does_not_match_its_network(graph, tmp_path) -> None:
    ckpt = make_checkpoint(tmp_path / "hardmove.pt", task="hardmove")  # K=16, P=4
    policy = graph.add(PolicyNode(context=graph.context, parameter_overrides=params(
        env_namespaces=[NS], checkpoint=str(ckpt), exit_on_mismatch=True, stats_period=0.0)))
    s = sim(graph, wait_for_subscribers=1, wait_for_action_publishers=0, action_timeout=0.05,
            max_episode_steps=5)
    assert graph.spin_until(lambda: policy.finished and s.finished)
    env = policy.envs[0]
    assert env.ok is False and policy.exit_code == 1
    assert "num_discrete: 3 != 16" in env.problems and "num_params: 2 != 4" in env.problems
    assert graph.actions == []  # nothing answered: every step was the sim's fallback
    assert s.core.stats.timeouts == 5


def test_a_republished_mismatching_task_spec_is_refused_and_the_env_keeps_going(
        graph, tmp_path) -> None:
    """A second TaskSpec with another obs_dim (a stray, or a misconfigured second bridge)
    on an env already served: refused and counted, the env still answered with the first."""
    ckpt = make_checkpoint(tmp_path / "ckpt.pt")
    policy = graph.add(PolicyNode(context=graph.context, parameter_overrides=params(
        env_namespaces=[NS], checkpoint=str(ckpt), wait_for_action_subscribers=2,
        exit_on_mismatch=True, stats_period=0.0)))
    s = sim(graph, max_episode_steps=40)
    assert graph.spin_until(lambda: len(graph.actions) >= 5)
    spec = s.backend.spec
    stray = graph.listener.create_publisher(TaskSpecMsg, itf.TASK_SPEC, itf.LATCHED)
    stray.publish(cv.build_task_spec(cv.TaskSpecData(**{
        **spec.__dict__, "obs_dim": spec.obs_dim + 2, "obs_low": np.zeros(0, np.float32),
        "obs_high": np.zeros(0, np.float32)})))
    assert graph.spin_until(lambda: s.finished)
    assert policy.core.rejections[0].as_dict() == {"spec_mismatch": 1}
    assert policy.envs[0].ok and not policy.finished and policy.exit_code == 0
    assert len(graph.actions) == 40 and s.core.stats.fallbacks == 0


def test_policy_update_needs_the_right_sha256_and_a_weights_only_file(graph, tmp_path) -> None:
    ckpt = make_checkpoint(tmp_path / "a.pt")
    policy = graph.add(PolicyNode(context=graph.context, parameter_overrides=params(
        env_namespaces=[NS], checkpoint=str(ckpt), stats_period=0.0)))
    new = make_checkpoint(tmp_path / "b.pt", perturb=0.01)
    digest = sha256_of(new)
    evil = tmp_path / "evil.pt"
    state = torch.load(new, weights_only=True)
    state["payload"] = Payload()  # would call print() when unpickled without weights_only
    torch.save(state, evil)
    learner = graph.add(rclpy.create_node("test_learner", context=graph.context))
    pub = learner.create_publisher(PolicyUpdate, "/policy_update", itf.LATCHED)
    assert graph.spin_until(lambda: pub.get_subscription_count() == 1)
    before = {k: v.clone() for k, v in policy.core.model.state_dict().items()}

    def update(version, path, sha, rejected=None):
        # Latched, depth 1: only the newest message counts, so one at a time.
        pub.publish(cv.build_policy_update(cv.PolicyUpdateData(version, str(path), sha)))
        if rejected is not None:
            assert graph.spin_until(lambda: len(policy.rejected_updates) == rejected)

    update(1, new, "0" * 64, rejected=1)  # wrong digest
    update(2, evil, sha256_of(evil), rejected=2)  # right digest, but not weights only
    update(3, tmp_path / "missing.pt", digest, rejected=3)
    assert "the message says" in policy.rejected_updates[0]
    assert "weights_only" in policy.rejected_updates[1]
    assert "cannot read" in policy.rejected_updates[2]
    assert policy.core.version == 0
    assert all(torch.equal(v, before[k]) for k, v in policy.core.model.state_dict().items())
    update(9, new, digest)
    assert graph.spin_until(lambda: policy.core.version == 9)
    loaded = load_policy(new).state_dict()
    assert all(torch.equal(v, loaded[k]) for k, v in policy.core.model.state_dict().items())
    s = sim(graph, max_episode_steps=4)  # the swapped weights answer, with their version
    assert graph.spin_until(lambda: s.finished)
    assert graph.spin_until(lambda: len(graph.actions) == 4, 5.0)
    assert [a.policy_version for a in graph.actions] == [9] * 4
    model = load_policy(new)  # eval mode: deterministic by default
    for o, a in zip([o for o in graph.observations if not o.done], graph.actions, strict=True):
        ref = model.act(o.obs[None], deterministic=True)
        assert a.discrete == ref.k[0] and a.log_prob_discrete == ref.log_prob_discrete[0]


def test_help_and_bad_parameters(ros_env) -> None:
    proc = subprocess.run([sys.executable, "-m", "chpo_ros.nodes.policy_node", "--help"], cwd=REPO,
                          env=ros_env(), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "wait_for_action_subscribers (int" in proc.stdout
    assert "rollout_steps (int, default -1, read-only)" in proc.stdout  # None: per task
    proc = subprocess.run([sys.executable, "-m", "chpo_ros.nodes.policy_node", "--ros-args", "-p",
                           "checkpoint:=/nonexistent.pt"], cwd=REPO, env=ros_env(),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "parameter checkpoint: cannot load" in proc.stderr


def test_stall_timeout_keeps_the_other_envs_going_when_a_sim_stops(graph) -> None:
    """Train mode with batching: env_0's sim stops after 5 steps (max_episodes reached), so
    its batch slot stays empty; after stall_timeout the policy answers env_1 alone."""
    policy = graph.add(PolicyNode(context=graph.context, parameter_overrides=params(
        env_namespaces=["/env_0", "/env_1"], mode="train", task="moving", seed=3,
        rollout_steps=1000, wait_for_learner=False, stall_timeout=0.3,
        wait_for_action_subscribers=1, stats_period=0.0)))
    s0 = sim(graph, max_episode_steps=5, action_timeout=0.0)
    s1 = graph.add(SimNode(context=graph.context, namespace="/env_1", parameter_overrides=params(
        task="moving", seed=8, max_episodes=1, max_episode_steps=30, action_timeout=0.0,
        wait_for_subscribers=1, wait_for_action_publishers=1, stats_period=0.0)))
    assert graph.spin_until(lambda: s0.finished and s1.finished, 60.0), (
        s0.core.stats, s1.core.stats, policy.core.stats)
    assert s1.core.stats.actions_applied == 30 and s1.core.stats.fallbacks == 0
    assert s0.core.stats.actions_applied == 5
    assert policy.core.stats.partial_batches >= 1

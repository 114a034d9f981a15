"""THE equivalence: lockstep training through sim(s) -> policy -> recorder -> learner gives
exactly (bit for bit) the weights and progress rows of headless ``CHPO`` with the same seeds.

In process (one private context, the node classes themselves) for 1 and 2 envs, and as
processes / composed through ``chpo-launch`` with :func:`chpo_ros.launch.graph.training_graph`;
plus an evaluation graph from a checkpoint.
"""

from __future__ import annotations

import csv
import math
import subprocess
import sys

import pytest
import torch
import yaml

pytest.importorskip("rclpy")
pytest.importorskip("chpo_msgs.msg")

import rclpy
from chpo_msgs.msg import PolicyUpdate
from conftest import REPO, spin_until
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile

from chpo_core.actor import NumpyActor
from chpo_core.algos.chpo import CHPO
from chpo_core.algos.episodes import TRAIN_SEED_STRIDE
from chpo_core.checkpoint import load_checkpoint, save_checkpoint, sha256_of
from chpo_core.config import TrainConfig
from chpo_ros.launch.graph import evaluation_graph, training_graph
from chpo_ros.messages import conversions as cv
from chpo_ros.messages import topics as itf
from chpo_ros.nodes.learner_node import LearnerNode
from chpo_ros.nodes.policy_node import PolicyNode
from chpo_ros.nodes.recorder_node import RecorderNode
from chpo_ros.nodes.runtime import make_executor
from sim_nodes.sim_node import SimNode

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]
TASK, SEED = "hardmove", 3  # 25-step episodes: several end in every epoch, some span two


def tiny(num_envs: int, rollout_steps: int = 32, epochs: int = 3) -> dict:
    return {"task": TASK, "seed": SEED, "rollout_steps": rollout_steps, "update_epochs": 1,
            "minibatch_size": 32, "torch_threads": 1,
            "total_steps": epochs * rollout_steps * num_envs}


def headless(train: dict, num_envs: int) -> tuple[CHPO, list[dict]]:
    algo = CHPO(TrainConfig(num_envs=num_envs, **train))
    epochs = train["total_steps"] // (train["rollout_steps"] * num_envs)
    return algo, [algo.train_epoch() for _ in range(epochs)]


def assert_same_rows(csv_path, rows: list[dict]) -> None:
    with open(csv_path, newline="") as f:
        got = list(csv.DictReader(f))
    assert len(got) == len(rows)
    for g, r in zip(got, rows, strict=True):
        assert list(g) == [*r, "time/elapsed", "time/steps_per_second"]  # same keys
        for key, value in r.items():
            if key.startswith("time/"):
                continue
            if isinstance(value, float) and math.isnan(value):
                assert g[key] == "nan", key
            else:
                assert g[key] == str(value), (key, g[key], value)


def assert_same_weights(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for name in a:
        assert torch.equal(a[name], b[name]), name


def params(**values) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in values.items()]


def training_nodes(context, out_dir, train: dict, namespaces: list[str], *,
                   learner: dict | None = None, policy: dict | None = None) -> tuple:
    """Learner, recorder, policy and one sim per namespace of an in-process lockstep
    training graph (the sims seeded as headless ``CHPO`` seeds its envs); ``learner`` /
    ``policy``: extra parameters of those nodes."""
    learner_node = LearnerNode(context=context, parameter_overrides=params(
        env_namespaces=namespaces, out_dir=str(out_dir), tensorboard=False, stats_period=0.0,
        **train, **(learner or {})))
    recorder = RecorderNode(context=context, parameter_overrides=params(
        env_namespaces=namespaces, record_bag=False, stats_period=0.0))
    policy_node = PolicyNode(context=context, parameter_overrides=params(
        env_namespaces=namespaces, wait_for_action_subscribers=2, stats_period=0.0, **train,
        **(policy or {})))
    sims = [SimNode(context=context, namespace=ns, parameter_overrides=params(
        task=TASK, seed=TRAIN_SEED_STRIDE * SEED + i, training_mode=True,
        wait_for_subscribers=2, stats_period=0.0)) for i, ns in enumerate(namespaces)]
    return learner_node, recorder, policy_node, sims


@pytest.mark.parametrize(("num_envs", "rollout_actor"),
                         [(1, "torch"), (2, "torch"), (2, "numpy")])
def test_lockstep_training_through_the_nodes_equals_headless(context, tmp_path, num_envs,
                                                             rollout_actor) -> None:
    train = {**tiny(num_envs), "rollout_actor": rollout_actor}
    namespaces = [f"/env_{i}" for i in range(num_envs)]
    executor = make_executor("single", context)
    learner, recorder, policy, sims = training_nodes(context, tmp_path / "run", train,
                                                     namespaces)
    listener = rclpy.create_node("test_updates", context=context)
    updates: list = []
    listener.create_subscription(PolicyUpdate, "/policy_update",
                                 lambda m: updates.append(cv.parse_policy_update(m)),
                                 QoSProfile(depth=10, durability=itf.LATCHED.durability))
    nodes = [learner, recorder, policy, *sims, listener]
    for node in nodes:
        executor.add_node(node)
    try:
        assert spin_until(executor, lambda: learner.finished, 60.0), learner.assembler.stats
        assert spin_until(executor, lambda: policy.core.version == 3 and len(updates) == 4,
                          10.0)
    finally:
        executor.shutdown(timeout_sec=1.0)
        for node in nodes:
            node.destroy_node()
    algo, rows = headless(train, num_envs)
    assert isinstance(policy.core.actor, NumpyActor) == (rollout_actor == "numpy")
    assert_same_weights(learner.algo.model.state_dict(), algo.model.state_dict())
    assert_same_weights(policy.core.model.state_dict(), algo.model.state_dict())
    assert learner.algo.global_step == algo.global_step
    assert_same_rows(tmp_path / "run" / "progress.csv", rows)
    assert sum(int(r["charts/episodes"]) for r in rows) >= 6  # tallies were exercised
    # no fallback, no waste: the pause cost nothing
    for s in sims:
        assert s.core.stats.fallbacks == 0 and s.core.stats.actions_stale == 0
    stats = learner.assembler.stats
    assert stats.used == stats.received == 3 * train["rollout_steps"] * num_envs  # all ...
    assert stats.stale == stats.fallback == stats.gaps == stats.late == 0  # ... none wasted
    assert policy.core.stats.unused_answers == 0 and policy.core.stats.superseded == 0
    assert [u.version for u in updates] == [0, 1, 2, 3]
    assert [u.cost_update for u in updates[1:]] == [r["switch/branch"] == "cost" for r in rows]
    last = updates[-1]
    assert last.sha256 == sha256_of(last.checkpoint_path)
    assert last.num_transitions_used == train["rollout_steps"] * num_envs
    assert last.global_step == algo.global_step
    assert last.episodic_cost_estimate[0] == rows[-1]["switch/cost_estimate"] or math.isnan(
        rows[-1]["switch/cost_estimate"])
    assert_same_weights(load_checkpoint(last.checkpoint_path)["model"], algo.model.state_dict())


def run_launch(graph: dict, tmp_path, env, *extra: str) -> subprocess.CompletedProcess[str]:
    path = tmp_path / "graph.yaml"
    path.write_text(yaml.safe_dump(graph))
    return subprocess.run([sys.executable, "-m", "chpo_ros.launch.launcher", str(path), *extra],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=100)


@pytest.mark.parametrize("composed", [False, True], ids=["processes", "composed"])
def test_training_graph_through_chpo_launch_equals_headless(tmp_path, ros_env,
                                                            composed) -> None:
    """The standard graph's defaults (composed, numpy actor; ``--processes`` for one process
    per node) train what headless training with the same settings trains, bit for bit."""
    train = tiny(1, rollout_steps=32, epochs=2)
    run = tmp_path / "run"
    graph = training_graph(TASK, seed=SEED, out_dir=str(run), train=train)
    assert graph["composed"] and graph["nodes"][2]["params"]["rollout_actor"] == "numpy"
    proc = run_launch(graph, tmp_path, ros_env(), *([] if composed else ["--processes"]))
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "chpo-launch: ready" in out and "SIGKILL" not in out
    assert composed or "learner finished; stopping" in out
    assert "[policy]: [env_0] episode " not in out  # train mode: no line per episode
    algo, rows = headless({**train, "rollout_actor": "numpy"}, 1)
    assert_same_weights(load_checkpoint(run / "checkpoint.pt")["model"], algo.model.state_dict())
    assert_same_rows(run / "progress.csv", rows)
    assert (run / "bag").is_dir()


def test_evaluation_graph_runs_a_checkpoint_deterministically(tmp_path, ros_env) -> None:
    algo = CHPO(TrainConfig(task=TASK, seed=SEED, num_envs=1, torch_threads=1))
    ckpt = save_checkpoint(algo.state_dict(), tmp_path / "checkpoint.pt")
    graph = evaluation_graph(str(ckpt), episodes=2, seed=11)
    assert graph["nodes"][1]["params"]["task"] == TASK
    proc = run_launch(graph, tmp_path, ros_env())
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "eval mode, deterministic" in out and "2 episode(s): mean return" in out
    assert out.count("[policy]: [env_0] episode ") == 2  # eval mode: a line per episode


@pytest.mark.parametrize("exit_on_stall", [False, True], ids=["waits", "exits"])
def test_the_learner_reports_an_env_that_stops_mid_epoch(context, tmp_path,
                                                         exit_on_stall) -> None:
    """env_1's sim vanishes after the first epoch: env_0 goes on (after the policy's
    ``stall_timeout`` it is answered in partial batches, without waiting for env_1 again)
    and fills its share of epoch 2, env_1 gives nothing. The learner names env_1, not env_0,
    after its ``stall_timeout`` (as a stuck sim: a probe of its observation topic hears
    nothing) and, with ``exit_on_stall``, exits with code 3, epoch 1 on disk."""
    train = tiny(2, rollout_steps=32, epochs=3)
    executor = make_executor("single", context)
    learner, recorder, policy, sims = training_nodes(
        context, tmp_path / "run", train, ["/env_0", "/env_1"],
        learner={"stall_timeout": 1.0, "exit_on_stall": exit_on_stall},
        policy={"stall_timeout": 0.3})
    nodes = [learner, recorder, policy, *sims]
    for node in nodes:
        executor.add_node(node)
    try:
        assert spin_until(executor, lambda: learner.algo.epoch == 1, 60.0)
        executor.remove_node(sims[1])  # it stops answering (no exit, no last message)
        assert spin_until(executor, lambda: learner.stall_watch.reported == {1}, 30.0), (
            learner.assembler.counts())
        assert learner.assembler.counts()[1] < train["rollout_steps"]
        # nothing arrives from env_1 and a probe of its observation topic hears nothing:
        # the message names the sim, not the recorder (which still records env_0)
        assert len(learner.stall_reports) == 1
        assert "env_1" in learner.stall_reports[0] and "env_0" not in learner.stall_reports[0]
        assert "its sim or bridge is stuck" in learner.stall_reports[0]
        if exit_on_stall:
            assert learner.finished and learner.exit_code == 3
        else:
            assert spin_until(executor, lambda: learner.assembler.counts()[0] == train[
                "rollout_steps"], 10.0), learner.assembler.counts()  # env_0 goes on
            spin_until(executor, lambda: learner.finished, 1.0)
            assert not learner.finished and learner.exit_code == 0
            assert learner.stall_watch.reported == {1}
        assert policy.core.stats.partial_batches >= 1
    finally:
        executor.shutdown(timeout_sec=1.0)
        for node in nodes:
            node.destroy_node()
    assert learner.algo.epoch == 1
    saved = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert saved["counters"]["epoch"] == 1


@pytest.mark.parametrize("ahead", [False, True], ids=["at-checkpoint", "policy-ahead"])
def test_a_learner_restarted_live_continues_the_run_bit_for_bit(context, tmp_path,
                                                                ahead) -> None:
    """The learner dies after epoch 1 (no clean shutdown) while the graph goes on; the
    policy answers version 1 until its on-policy pause holds every env. A learner started
    with ``resume`` on the run folder rejoins: the recorder's history gives it the
    transitions recorded while it was down, it trains epoch 2 from them, the policy takes
    version 2, and the run ends with exactly headless training's weights and rows. With
    ``ahead``, its checkpoint is one epoch behind the policy (the learner died after
    publishing version 2 but with the checkpoint of epoch 1 on disk): it retrains epoch 2
    from the history and catches up."""
    num_envs = 2
    train = tiny(num_envs, epochs=4)
    out = tmp_path / "run"
    executor = make_executor("single", context)
    learner, recorder, policy, sims = training_nodes(context, out, train,
                                                     [f"/env_{i}" for i in range(num_envs)])
    nodes = [learner, recorder, policy, *sims]
    for node in nodes:
        executor.add_node(node)
    restarted = None
    try:
        assert spin_until(executor, lambda: learner.algo.epoch == 1, 60.0)
        saved = (out / "checkpoint.pt").read_bytes()
        if ahead:
            assert spin_until(executor, lambda: learner.algo.epoch == 2, 60.0)
        version = learner.algo.epoch
        assert spin_until(executor, lambda: policy.core.version == version, 10.0)
        if ahead:  # as if it had died before saving epoch 2
            (out / "checkpoint.pt").write_bytes(saved)
        executor.remove_node(learner)  # gone: no last message, nothing flushed
        learner.destroy_node()
        nodes.remove(learner)
        assert spin_until(executor, lambda: all(policy.core.held(e) for e in range(num_envs)),
                          30.0)
        assert policy.core.version == version
        restarted = LearnerNode(context=context, parameter_overrides=params(
            env_namespaces=[f"/env_{i}" for i in range(num_envs)], out_dir=str(out),
            resume=str(out), tensorboard=False, stats_period=0.0, **train))
        assert restarted.algo.epoch == 1
        nodes.append(restarted)
        executor.add_node(restarted)
        assert spin_until(executor, lambda: restarted.finished, 60.0), (
            restarted.assembler.stats)
        assert spin_until(executor, lambda: policy.core.version == 4, 10.0)
    finally:
        executor.shutdown(timeout_sec=1.0)
        for node in nodes:
            node.destroy_node()
    algo, rows = headless(train, num_envs)
    assert restarted is not None
    assert_same_weights(restarted.algo.model.state_dict(), algo.model.state_dict())
    assert_same_weights(policy.core.model.state_dict(), algo.model.state_dict())
    assert_same_rows(out / "progress.csv", rows)
    stats = restarted.assembler.stats
    per_epoch = train["rollout_steps"] * num_envs
    # epoch 1's transitions came again from the history and were not used twice; every
    # later one was used once; nothing recorded was lost
    assert stats.late == per_epoch
    assert stats.used == 3 * per_epoch
    assert stats.stale == stats.fallback == stats.gaps == 0
    for s in sims:
        assert s.core.stats.fallbacks == 0


def _stalling_graph(context, tmp_path, train: dict, namespaces: list[str]) -> tuple:
    """An executor running a training graph whose learner reports a stall after 1 s, and
    its nodes ``[learner, recorder, policy, *sims]``."""
    executor = make_executor("single", context)
    learner, recorder, policy, sims = training_nodes(context, tmp_path / "run", train,
                                                     namespaces, learner={"stall_timeout": 1.0})
    nodes = [learner, recorder, policy, *sims]
    for node in nodes:
        executor.add_node(node)
    return executor, nodes


def _replace_node(executor, nodes: list, old, make_new):
    """``old`` vanishes (no last message: as after a SIGKILL) and ``make_new()`` starts half a
    second later (a restart takes at least that); returns the new node."""
    executor.remove_node(old)
    old.destroy_node()
    spin_until(executor, lambda: False, 0.5)
    new = make_new()
    nodes[nodes.index(old)] = new
    executor.add_node(new)
    return new


@pytest.mark.parametrize("role", ["policy", "sim"])
def test_a_policy_or_sim_restarted_live_rejoins_and_nothing_is_lost(context, tmp_path,
                                                                    role) -> None:
    """The policy (or env_1's sim) vanishes in the middle of epoch 2's collection and a new
    one starts. A restarted policy takes the learner's latched version and gets the pending
    observations again (a lockstep sim re-sends its pending observation to a newly matched
    subscriber); a restarted sim starts a new episode with higher ids, which the policy, the
    recorder and the learner take. Training completes every epoch, nothing is answered by
    the fallback, and every step the sims took became a recorded transition."""
    num_envs = 2
    train = tiny(num_envs, epochs=4)
    namespaces = [f"/env_{i}" for i in range(num_envs)]
    executor, nodes = _stalling_graph(context, tmp_path, train, namespaces)
    learner, recorder, policy, *sims = nodes
    steps_of_gone = 0
    try:
        assert spin_until(executor, lambda: learner.algo.epoch == 1, 60.0)
        assert spin_until(executor, lambda: min(learner.assembler.counts()) >= 8, 30.0)
        if role == "policy":
            policy_params = params(env_namespaces=namespaces, wait_for_action_subscribers=2,
                                   stats_period=0.0, **train)
            policy = _replace_node(executor, nodes, policy, lambda: PolicyNode(
                context=context, parameter_overrides=policy_params))
        else:
            steps_of_gone = sims[1].core.stats.steps
            sims[1] = _replace_node(executor, nodes, sims[1], lambda: SimNode(
                context=context, namespace="/env_1", parameter_overrides=params(
                    task=TASK, seed=TRAIN_SEED_STRIDE * SEED + 7, training_mode=True,
                    wait_for_subscribers=2, stats_period=0.0)))
        assert spin_until(executor, lambda: learner.finished, 60.0), (
            learner.assembler.stats, learner.assembler.counts(), [s.resent for s in sims],
            policy.core.stats, policy.core.version, policy.core.active,
            [s.core.stats for s in sims])
        assert spin_until(executor, lambda: policy.core.version == 4, 10.0)
    finally:
        executor.shutdown(timeout_sec=1.0)
        for node in nodes:
            node.destroy_node()
    assert learner.algo.epoch == 4
    with open(tmp_path / "run" / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3, 4]
    assert all(s.core.stats.fallbacks == 0 for s in sims)
    if role == "policy":
        assert sum(s.resent for s in sims) >= 1  # the newcomer got the pending steps
    # every step taken became a transition (the last observation of each sim is open)
    steps = sum(s.core.stats.steps for s in sims) + steps_of_gone
    assert recorder.sequence >= steps - 1  # the vanished sim's last step may be open
    assert learner.assembler.stats.used == 4 * train["rollout_steps"] * num_envs


def test_a_recorder_restarted_live_rejoins_and_the_epoch_completes(context, tmp_path) -> None:
    """The recorder vanishes in the middle of epoch 2's collection and a new one starts: it
    gets each sim's pending observation again and pairs from there. The steps taken while no
    recorder listened are lost (nothing recorded them), so the epoch lacks transitions the
    policy counted as answered; after its ``stall_timeout`` the learner asks the policy for
    more of the same version (a ``top_up`` update) and the run completes every epoch."""
    num_envs = 2
    train = tiny(num_envs, epochs=3)
    namespaces = [f"/env_{i}" for i in range(num_envs)]
    executor, nodes = _stalling_graph(context, tmp_path, train, namespaces)
    learner, recorder, policy, *sims = nodes
    try:
        assert spin_until(executor, lambda: learner.algo.epoch == 1, 60.0)
        assert spin_until(executor, lambda: min(learner.assembler.counts()) >= 8, 30.0)
        _replace_node(executor, nodes, recorder, lambda: RecorderNode(
            context=context, parameter_overrides=params(
                env_namespaces=namespaces, record_bag=False, stats_period=0.0)))
        assert spin_until(executor, lambda: learner.finished, 60.0), (
            learner.assembler.stats, learner.assembler.counts(), policy.core.stats)
    finally:
        executor.shutdown(timeout_sec=1.0)
        for node in nodes:
            node.destroy_node()
    assert learner.algo.epoch == 3
    assert all(s.core.stats.fallbacks == 0 for s in sims)
    assert sum(s.resent for s in sims) >= 1  # the new recorder got the pending steps
    # every epoch trained on rollout_steps usable transitions per env
    assert learner.assembler.stats.used == 3 * train["rollout_steps"] * num_envs
    assert learner.top_ups == policy.core.stats.top_ups  # each request was answered
    if learner.assembler.stats.gaps:  # steps were lost: only a top-up could finish the epoch
        assert learner.top_ups >= 1

"""The learner's transitions -> rollout assembly (chpo_ros.logic.rollout_assembly), without ROS;
and the headless code path fed from recorded transitions gives headless training's weights."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

pytest.importorskip("chpo_msgs.msg")

from chpo_core.algos.chpo import CHPO
from chpo_core.config import TrainConfig
from chpo_ros.logic.rollout_assembly import RolloutAssembler, StallWatch
from chpo_ros.messages.conversions import SOURCE_FALLBACK, SOURCE_POLICY, TransitionData
from chpo_ros.nodes.learner_node import run_epoch

pytestmark = [pytest.mark.ros, pytest.mark.timeout(60)]


def tr(e: int, k: int, *, version: int = 0, reward: float = 1.0, cost: float = 0.0,
       done: bool = False, truncated: bool = False, source: int = SOURCE_POLICY,
       success: bool = False) -> TransitionData:
    fallback = source != SOURCE_POLICY
    nan = float("nan")
    return TransitionData(
        0, e, k, np.full(2, 10 * e + k, np.float32), k % 3, np.array([0.1 * k], np.float32),
        nan if fallback else -1.0, nan if fallback else -0.5, 0 if fallback else version,
        source, reward, np.array([cost]), np.full(2, 10 * e + k + 1, np.float32), done,
        truncated, success, fallback)


def test_rows_are_ordered_by_step_id_and_only_current_version_policy_steps_are_used() -> None:
    asm = RolloutAssembler(2, 3, 1, version=1)
    items = [(0, tr(0, 2, version=1)), (1, tr(4, 1, version=1)), (0, tr(0, 0, version=0)),
             (0, tr(0, 1, version=1)), (1, tr(4, 0, version=1)),
             (0, tr(0, 3, source=SOURCE_FALLBACK)), (0, tr(0, 4, version=1)),
             (1, tr(4, 2, version=2)), (1, tr(4, 3, version=1)), (1, tr(4, 5, version=2))]
    kinds = [asm.add(env, t) for env, t in items]
    assert kinds == ["used", "used", "stale", "used", "used", "fallback", "used", "future",
                     "used", "future"]
    assert asm.add(0, tr(0, 2, version=1)) == "late"  # a duplicate
    assert asm.counts() == [3, 3] and asm.ready()
    r = asm.take()
    assert r.keys[:, 0].tolist() == [[0, 1], [0, 2], [0, 4]]  # env 0: ordered, 3 skipped
    assert r.keys[:, 1].tolist() == [[4, 0], [4, 1], [4, 3]]  # env 1: future version skipped
    assert r.obs.shape == (3, 2, 2) and r.p.shape == (3, 2, 1) and r.cost.shape == (3, 2, 1)
    assert r.k.dtype == np.int64 and r.obs.dtype == np.float32
    # gaps (a fallback step, a step of another version) cut the chain: bootstrap there
    assert r.truncated.tolist() == [[False, False], [True, True], [False, False]]
    assert np.array_equal(r.last_obs, r.final_obs[-1])
    assert np.array_equal(r.final_obs[1, 0], np.full(2, 3, np.float32))
    assert asm.stats.stale == 1 and asm.stats.fallback == 1 and asm.stats.future == 2
    assert asm.stats.late == 1 and asm.stats.gaps == 2
    assert asm.add(0, tr(0, 4, version=1)) == "late"  # consumed already
    asm.advance(2)  # (4, 5) of version 2 is now current; (4, 2) is in the past
    assert asm.counts() == [0, 1]


def test_episode_tallies_span_epochs_and_follow_headless_order() -> None:
    asm = RolloutAssembler(2, 2, 1)
    # env 0: episode 0 = steps 0..2 (ends in the second rollout), env 1: one-step episodes
    for t in (tr(0, 0, reward=1.0, cost=1.0), tr(0, 1, reward=2.0)):
        asm.add(0, t)
    for t in (tr(0, 0, reward=5.0, done=True, success=True),
              tr(1, 0, reward=6.0, cost=2.0, done=True)):
        asm.add(1, t)
    first = asm.take().episodes
    assert first.returns == [5.0, 6.0] and first.costs == [[0.0], [2.0]]
    assert first.successes == [True, False] and first.lengths == [1, 1]
    asm.advance(1)
    asm.add(0, tr(0, 2, version=1, reward=4.0, cost=3.0, truncated=True))
    asm.add(0, tr(1, 0, version=1, reward=0.5, done=True))
    asm.add(1, tr(2, 0, version=1, reward=7.0))
    asm.add(1, tr(2, 1, version=1, reward=8.0, done=True))
    second = asm.take().episodes
    # ordered by (row, env): env 0's long episode ends at row 0, env 1's at row 1
    assert second.returns == [7.0, 0.5, 15.0] and second.lengths == [3, 1, 2]
    assert second.costs == [[4.0], [0.0], [0.0]]


def test_fallback_steps_count_in_episode_totals_and_partial_episodes_are_not_reported() -> None:
    asm = RolloutAssembler(1, 2, 1)
    asm.add(0, tr(3, 4))  # the learner joined mid-episode
    asm.add(0, tr(3, 5, done=True))
    asm.add(0, tr(4, 0, reward=1.0))
    asm.add(0, tr(4, 1, reward=2.0, source=SOURCE_FALLBACK))
    asm.add(0, tr(4, 2, reward=3.0, done=True))
    asm.add(0, tr(5, 0))
    asm.add(0, tr(7, 0, done=True))  # episode 5 was cut (reset_task), 6 never stepped
    assert asm.counts() == [6]
    r = asm.take()
    assert r.keys[:, 0].tolist() == [[3, 4], [3, 5]] and r.episodes.returns == []
    assert asm.stats.partial_episodes == 1
    r = asm.take()
    assert r.keys[:, 0].tolist() == [[4, 0], [4, 2]] and r.truncated[0, 0]  # the gap
    assert r.episodes.returns == [6.0] and r.episodes.lengths == [3]  # fallback step counted
    r = asm.take()
    assert r.keys[:, 0].tolist() == [[5, 0], [7, 0]] and r.truncated[0, 0]
    assert r.episodes.returns == [1.0] and asm.stats.partial_episodes == 2


def headless_transitions(algo: CHPO, ids: list[list[int]]) -> list[list[TransitionData]]:
    """One epoch of ``algo``'s policy in ``algo``'s envs, as the recorder would record it
    (``ids[i] = [episode, step]`` of env ``i``, updated)."""
    out: list[list[TransitionData]] = [[] for _ in range(algo.config.num_envs)]
    for _ in range(algo.config.rollout_steps):
        act = algo.model.act(algo.obs, generator=algo.sample_generator)
        step = algo.env.step(act.k, act.p)
        for i in range(algo.config.num_envs):
            e, k = ids[i]
            out[i].append(TransitionData(
                0, e, k, algo.obs[i].copy(), int(act.k[i]), act.p[i].copy(),
                float(act.log_prob_discrete[i]), float(act.log_prob_continuous[i]), algo.epoch,
                SOURCE_POLICY, float(step.reward[i]), step.cost[i].copy(),
                step.info["final_obs"][i].copy(), bool(step.terminated[i]),
                bool(step.truncated[i]), bool(step.info["success"][i])))
            ids[i] = [e + 1, 0] if step.info["done"][i] else [e, k + 1]
        algo.obs = step.obs
    return out


@pytest.mark.parametrize("task", ["hardmove", "parking"])
def test_learning_from_assembled_transitions_equals_headless_training(task: str) -> None:
    """Transitions in a shuffled arrival order -> the same weights as ``train_epoch``."""
    cfg = TrainConfig(task=task, seed=4, num_envs=3, rollout_steps=24, update_epochs=2,
                      minibatch_size=24, torch_threads=1)
    reference, actor, learner = CHPO(cfg), CHPO(cfg), CHPO(cfg)
    asm = RolloutAssembler(3, 24, learner.task.spec.num_costs)
    ids = [[0, 0] for _ in range(3)]
    rng = np.random.default_rng(0)
    for _ in range(3):
        ref_row = reference.train_epoch()
        items = [(i, t) for i, env in enumerate(headless_transitions(actor, ids)) for t in env]
        for j in rng.permutation(len(items)):
            assert asm.add(*items[j]) == "used"
        row, _ = run_epoch(learner, asm.take())
        asm.advance(learner.epoch)
        actor.model.load_state_dict(learner.model.state_dict())  # the policy's swap
        actor.epoch = learner.epoch
        for key, value in ref_row.items():
            if not key.startswith("time/"):
                assert row[key] == value or (math.isnan(row[key]) and math.isnan(value)), key
    ref, got = reference.model.state_dict(), learner.model.state_dict()
    assert all(torch.equal(ref[name], got[name]) for name in ref)
    assert learner.global_step == reference.global_step


def test_train_params_mirror_train_config(tmp_path) -> None:
    import dataclasses
    import json

    from rclpy.parameter import Parameter

    from chpo_ros.nodes.train_params import (
        FixedTrainParams,
        TrainParams,
        train_config,
        updated_config,
    )

    names = {f.name for f in dataclasses.fields(TrainConfig)} - {"num_envs", "extra"}
    assert {f.name for f in dataclasses.fields(TrainParams)} == names
    meta = {f.name: f.metadata for f in dataclasses.fields(TrainParams)}
    assert meta["task"]["read_only"] and not meta["learning_rate"]["read_only"]
    assert all(f.metadata["read_only"] for f in dataclasses.fields(FixedTrainParams))
    assert "Steps per env per epoch" in meta["rollout_steps"]["help"]
    cfg = train_config(TrainParams(task="parking", minibatch_size=-1), 3)
    assert cfg == TrainConfig(task="parking", num_envs=3).resolved()
    assert cfg.minibatch_size == 64 and cfg.speed_limit is None
    path = tmp_path / "config.json"
    path.write_text(json.dumps(TrainConfig(num_envs=2, seed=9).to_dict()))
    assert train_config(TrainParams(), 2, str(path)).seed == 9
    with pytest.raises(ValueError, match="num_envs = 2 but this node serves 1"):
        train_config(TrainParams(), 1, str(path))
    new = updated_config(cfg, [Parameter("learning_rate", value=1), Parameter("other", value=1)])
    assert new.learning_rate == 1.0 and isinstance(new.learning_rate, float)
    with pytest.raises(ValueError, match="read-only"):
        updated_config(cfg, [Parameter("seed", value=1)])
    with pytest.raises(ValueError, match="update_epochs must be >= 1"):
        updated_config(cfg, [Parameter("update_epochs", value=0)])


def test_stall_watch_names_only_the_short_env_that_stopped_feeding_the_epoch() -> None:
    watch = StallWatch(3, timeout=5.0, now=100.0)
    assert watch.stalled([0, 0, 0], 4, now=104.9) == []
    watch.progress(0, now=103.0)
    # env 2 is complete (never a stall); envs 0 and 1 are short
    assert watch.stalled([2, 0, 4], 4, now=105.0) == [1]
    assert watch.stalled([2, 0, 4], 4, now=108.0) == [0, 1]
    assert watch.idle_seconds(1, now=108.0) == 8.0
    watch.reported.update([0, 1])
    watch.progress(1, now=108.5)  # it came back: reported again if it stops again
    assert watch.reported == {0}
    assert watch.stalled([2, 1, 4], 4, now=110.0) == [0]
    watch.epoch_started(now=200.0)  # the update's time never counts
    assert watch.stalled([0, 0, 0], 4, now=204.0) == [] and watch.reported == set()
    assert watch.stalled([0, 0, 0], 4, now=205.0) == [0, 1, 2]
    assert StallWatch(2, timeout=0.0).stalled([0, 0], 4, now=1e9) == []  # 0: wait forever
    with pytest.raises(ValueError, match="stall_timeout must be >= 0, got -1"):
        StallWatch(2, timeout=-1)

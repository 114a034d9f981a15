"""The policy node's answer / hold logic (chpo_ros.logic.policy), without ROS."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("chpo_msgs.msg")

from chpo_core.actor import NumpyActor, sample_rng
from chpo_core.policy import HybridActorCritic
from chpo_ros.logic.policy import (
    EpisodeLog,
    EpisodeMeter,
    NetworkShape,
    PolicyLogic,
)
from chpo_ros.messages.conversions import SOURCE_POLICY, ObservationData

pytestmark = [pytest.mark.ros, pytest.mark.timeout(60)]
D, K, P = 6, 3, 2
MASK = np.array([[True, False], [False, True], [False, False]])


def model(seed: int = 0) -> HybridActorCritic:
    torch.manual_seed(seed)
    return HybridActorCritic(D, K, P, 1, MASK, hidden=(16, 16)).eval()


def obs(e: int, k: int, *, value: float | None = None, done: bool = False,
        fallback: bool = False) -> ObservationData:
    x = np.full(D, k if value is None else value, dtype=np.float32) * 0.1
    return ObservationData(e, k, x, reward=1.0 if k else 0.0, costs=np.array([0.5 * (k > 0)]),
                           terminated=done, fallback_applied=fallback)


def test_answers_echo_ids_and_match_model_act_with_the_same_generator() -> None:
    core = PolicyLogic(model(), 1, seed=11, version=4)
    ref_model, gen = model(), torch.Generator().manual_seed(11)
    answers = []
    for k in range(5):
        out = core.observe(0, obs(2, k))
        assert len(out) == 1 and out[0][0] == 0
        answers.append(out[0][1])
    for k, a in enumerate(answers):
        ref = ref_model.act(obs(2, k).obs[None], generator=gen)
        assert (a.episode_id, a.step_id, a.policy_version, a.source) == (2, k, 4, SOURCE_POLICY)
        assert a.discrete == ref.k[0] and np.array_equal(a.params, ref.p[0])
        assert a.log_prob_discrete == ref.log_prob_discrete[0]
        assert a.log_prob_continuous == ref.log_prob_continuous[0]
    assert core.observe(0, obs(2, 5, done=True)) == []  # terminal: never answered
    assert core.stats.terminal == 1 and core.stats.answered == 5
    assert core.observe(0, obs(2, 3)) == []  # an old observation
    assert core.stats.old_observations == 1


def test_numpy_rollout_actor_answers_as_the_headless_numpy_actor() -> None:
    core = PolicyLogic(model(), 1, seed=11, rollout_actor="numpy")
    ref, rng = NumpyActor(model()), sample_rng(11)
    for k in range(5):
        (_, a), = core.observe(0, obs(2, k))
        want = ref.act(obs(2, k).obs[None], rng=rng)
        assert a.discrete == want.k[0] and np.array_equal(a.params, want.p[0])
        assert a.log_prob_discrete == want.log_prob_discrete[0]
        assert a.log_prob_continuous == want.log_prob_continuous[0]
    with pytest.raises(ValueError, match="rollout_actor must be one of"):
        PolicyLogic(model(), 1, rollout_actor="onnx")


def test_deterministic_answers_are_the_mode() -> None:
    core = PolicyLogic(model(), 1, deterministic=True)
    a = core.observe(0, obs(0, 0))[0][1]
    ref = model().act(obs(0, 0).obs[None], deterministic=True)
    assert a.discrete == ref.k[0] and np.array_equal(a.params, ref.p[0])


def test_on_policy_pause_holds_after_rollout_steps_until_a_newer_version() -> None:
    core = PolicyLogic(model(), 1, rollout_steps=3)
    for k in range(3):
        assert len(core.observe(0, obs(0, k))) == 1
    assert core.observe(0, obs(0, 3)) == [] and core.held(0)
    assert core.stats.held == 1
    new = model(seed=5)
    assert core.update(0, new.state_dict()) == []  # not newer: ignored, still held
    assert core.stats.ignored_updates == 1 and core.held(0)
    out = core.update(1, new.state_dict())
    assert [(a.step_id, a.policy_version) for _, a in out] == [(3, 1)]
    assert all(torch.equal(v, new.state_dict()[n]) for n, v in core.model.state_dict().items())
    assert core.used == [1]


def test_a_top_up_releases_held_envs_under_the_same_version() -> None:
    """The learner lost transitions and asks for more of the current version: the held env
    is answered at once under it, and may answer rollout_steps more; a top-up of another
    version changes nothing."""
    core = PolicyLogic(model(), 1, rollout_steps=2)
    for k in range(2):
        assert len(core.observe(0, obs(0, k))) == 1
    assert core.observe(0, obs(0, 2)) == [] and core.held(0)
    assert core.top_up(1) == [] and core.held(0)  # not the current version: ignored
    assert core.stats.ignored_updates == 1 and core.stats.top_ups == 0
    out = core.top_up(0)
    assert [(a.step_id, a.policy_version) for _, a in out] == [(2, 0)]
    assert core.stats.top_ups == 1 and core.used == [1]
    assert len(core.observe(0, obs(0, 3))) == 1
    assert core.observe(0, obs(0, 4)) == [] and core.held(0)  # the pause holds again


def test_answers_the_sim_did_not_apply_do_not_count() -> None:
    """A fallback (timeout / rejection) or a cut step makes no on-policy transition, so
    the env may answer one more step in the epoch (the learner needs rollout_steps)."""
    core = PolicyLogic(model(), 1, rollout_steps=2)
    core.observe(0, obs(0, 0))
    assert len(core.observe(0, obs(0, 1, fallback=True))) == 1  # answer to 0 unused
    assert core.used == [1] and core.stats.unused_answers == 1
    # reset_task cut episode 0 after the answer to step 1: episode 1 starts
    assert len(core.observe(0, obs(1, 0))) == 1
    assert core.used == [1] and core.stats.unused_answers == 2
    assert len(core.observe(0, obs(1, 1))) == 1 and core.used == [2]
    assert core.observe(0, obs(1, 2)) == [] and core.held(0)


def test_wait_for_update_answers_nothing_before_the_first_version() -> None:
    core = PolicyLogic(model(), 1, wait_for_update=True, rollout_steps=10)
    assert core.observe(0, obs(0, 0)) == [] and core.held(0)
    assert core.accepts(0)  # inactive: the learner's version 0 is taken
    out = core.update(0, model().state_dict())
    assert [(a.step_id, a.policy_version) for _, a in out] == [(0, 0)]
    assert not core.accepts(0)


def test_a_newer_observation_supersedes_a_pending_one() -> None:
    core = PolicyLogic(model(), 1, rollout_steps=1)
    core.observe(0, obs(0, 0))
    assert core.observe(0, obs(0, 1)) == []
    assert core.observe(0, obs(0, 2, fallback=True)) == []  # the sim timed out meanwhile
    assert core.stats.superseded == 1 and core.used == [1]  # the held obs made no answer
    out = core.update(1, model().state_dict())
    assert [a.step_id for _, a in out] == [2]


def test_batch_mode_acts_on_every_free_env_in_one_call_in_env_order() -> None:
    core = PolicyLogic(model(), 3, seed=2, batch_envs=True, rollout_steps=2)
    assert core.observe(1, obs(0, 0, value=1.0)) == []
    assert core.observe(0, obs(0, 0, value=2.0)) == []
    out = core.observe(2, obs(5, 0, value=3.0))
    assert [i for i, _ in out] == [0, 1, 2] and core.stats.act_calls == 1
    ref = model().act(np.stack([obs(0, 0, value=v).obs for v in (2.0, 1.0, 3.0)]),
                      generator=torch.Generator().manual_seed(2))
    assert [a.discrete for _, a in out] == ref.k.tolist()
    assert np.array_equal(np.stack([a.params for _, a in out]), ref.p)
    assert [a.log_prob_continuous for _, a in out] == ref.log_prob_continuous.tolist()
    # env 1's step was not applied: it is the only free env for the next step
    for i in (0, 2):
        assert core.observe(i, obs(5 * (i == 2), 1)) == []
    out = core.observe(1, obs(0, 1, fallback=True))
    assert [i for i, _ in out] == [0, 1, 2]  # all three still had a step left
    assert core.used == [2, 1, 2]
    for i in (0, 2):
        assert core.observe(i, obs(5 * (i == 2), 2)) == []  # held: rollout done
    out = core.observe(1, obs(0, 2))
    assert [i for i, _ in out] == [1] and core.used == [2, 2, 2]  # env 1 alone
    core.observe(1, obs(0, 3))
    out = core.update(1, model().state_dict())
    assert [i for i, _ in out] == [0, 1, 2] and core.stats.act_calls == 4


def test_network_shape_and_episode_meter() -> None:
    shape = NetworkShape.of(model())
    assert (shape.obs_dim, shape.num_discrete, shape.num_params, shape.num_costs) == (D, K, P, 1)
    assert np.array_equal(shape.param_mask, MASK)
    meter = EpisodeMeter(1)
    assert meter.observe(obs(0, 0)) is None and meter.observe(obs(0, 1)) is None
    ret, cost, length, success = meter.observe(obs(0, 2, done=True))
    assert (ret, cost.tolist(), length, success) == (2.0, [1.0], 2, False)


def test_stall_timeout_answers_the_others_without_a_stalled_env() -> None:
    """Batching: an env with no observation holds the batch for ``stall_timeout`` seconds at
    most; then the waiting envs are answered without it, the next batches do not wait for it
    again, and it rejoins with its next observation."""
    core = PolicyLogic(model(), 3, batch_envs=True, stall_timeout=2.0)
    assert core.observe(0, obs(0, 0), now=0.0) == []  # env 1 and 2 have not started yet
    assert core.check_stall(5.0) == ([], [])  # start-up: waited for, however long
    assert [i for i, _ in core.observe(1, obs(0, 0), now=5.0)] == []
    out = core.observe(2, obs(0, 0), now=6.0)
    assert [i for i, _ in out] == [0, 1, 2] and core.stats.partial_batches == 0
    assert core.observe(0, obs(0, 1), now=10.0) == []
    assert core.observe(1, obs(0, 1), now=10.5) == []  # env 2 stalls
    assert core.check_stall(11.9) == ([], [])
    answers, missing = core.check_stall(12.0)
    assert [i for i, _ in answers] == [0, 1] and missing == [2]
    assert core.stats.partial_batches == 1 and core.stats.act_calls == 2
    assert core.check_stall(20.0) == ([], [])  # nothing pending: nothing to time out
    # env 2 is absent now: the next batch goes as soon as envs 0 and 1 have theirs
    assert core.observe(0, obs(0, 2), now=21.0) == []
    out = core.observe(1, obs(0, 2), now=21.0)
    assert [i for i, _ in out] == [0, 1] and core.stats.partial_batches == 2
    assert core.check_stall(100.0) == ([], [])
    # env 2 comes back: it is waited for again, and the batch is whole
    assert core.observe(2, obs(0, 1), now=101.0) == []
    assert core.observe(0, obs(0, 3), now=101.1) == []
    out = core.observe(1, obs(0, 3), now=101.2)
    assert [i for i, _ in out] == [0, 1, 2] and core.stats.partial_batches == 2
    assert core.observe(0, obs(0, 4), now=102.0) == []  # env 2 is part of the batch again
    assert core.check_stall(103.9) == ([], [])
    answers, missing = core.check_stall(104.0)
    assert [i for i, _ in answers] == [0] and missing == [1, 2]
    assert core.stats.partial_batches == 3


def test_stall_timeout_zero_waits_forever_and_no_batching_never_stalls() -> None:
    core = PolicyLogic(model(), 2, batch_envs=True)
    assert core.observe(0, obs(0, 0), now=0.0) == []
    assert core.check_stall(1e9) == ([], [])
    single = PolicyLogic(model(), 2, batch_envs=False, stall_timeout=1.0)
    assert len(single.observe(0, obs(0, 0), now=0.0)) == 1
    assert single.check_stall(1e9) == ([], [])
    with pytest.raises(ValueError, match="stall_timeout"):
        PolicyLogic(model(), 2, stall_timeout=-1.0)


def test_episode_log_keeps_exact_means_and_a_bounded_tail() -> None:
    log = EpisodeLog(kept=3)
    assert log.summary() == {"episodes": 0}
    rng = np.random.default_rng(0)
    eps = [(float(rng.normal()), rng.uniform(0, 2, 2), int(rng.integers(1, 50)),
            bool(rng.integers(2))) for _ in range(7)]
    for i, ended in enumerate(eps):
        log.add(f"env_{i % 2}", 100 + i, ended)
    summary = log.summary()
    assert summary["episodes"] == 7  # every episode, not only the kept ones
    assert summary["return"] == pytest.approx(np.mean([e[0] for e in eps]))
    assert summary["cost"] == pytest.approx(np.mean([e[1] for e in eps], axis=0).tolist())
    assert summary["length"] == pytest.approx(np.mean([e[2] for e in eps]))
    assert summary["success_rate"] == pytest.approx(np.mean([e[3] for e in eps]))
    records = log.by_env(["env_0", "env_1"])  # the last 3, env by env, each in order
    assert [(r["env"], r["episode_id"]) for r in records] == [
        ("env_0", 104), ("env_0", 106), ("env_1", 105)]
    assert records[0]["cost"] == eps[4][1].tolist() and records[0]["length"] == eps[4][2]

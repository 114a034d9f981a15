"""The sim's lockstep / real-time state machines without ROS (time is passed in)."""

from __future__ import annotations

import re

import numpy as np
import pytest

pytest.importorskip("chpo_msgs.msg")

from chpo_core.tasks import HybridVectorEnv, make_task
from chpo_ros.messages.conversions import ActionData
from sim_nodes.backends import TaskBackend
from sim_nodes.loop import LockstepLoop, RealtimeLoop

pytestmark = [pytest.mark.ros, pytest.mark.timeout(60)]


def policy(e: int, s: int, k_max: int = 3, p_dim: int = 2) -> tuple[int, np.ndarray]:
    rng = np.random.default_rng([e, s, 7])
    return int(rng.integers(k_max)), rng.uniform(-1, 1, p_dim).astype(np.float32)


def answer(core: LockstepLoop, now: float = 0.0, **changes) -> list:
    e, s = core.current
    k, p = policy(e, s, core.spec.num_discrete, core.spec.num_params)
    action = ActionData(e, s, k, p)._replace(**changes)
    return core.on_action(action, now)


def lockstep(task: str = "moving", seed: int = 3, timeout: float = 1.0, **kwargs) -> LockstepLoop:
    core = LockstepLoop(TaskBackend(make_task(task)), action_timeout=timeout, **kwargs)
    core.reset(seed, now=0.0)
    return core


def test_pairing_by_ids_steps_once_and_carries_the_step_results() -> None:
    core = lockstep()
    assert core.pending == (0, 0)
    out = answer(core)
    assert len(out) == 1 and (out[0].episode_id, out[0].step_id) == (0, 1)
    assert core.pending == (0, 1) and core.stats.steps == 1 and core.stats.actions_applied == 1
    assert out[0].costs.shape == (1,) and not (out[0].fallback_applied or out[0].action_rejected)


def test_wrong_ids_are_ignored_and_counted() -> None:
    core = lockstep()
    answer(core)  # now pending (0, 1)
    k, p = policy(0, 1)
    assert core.on_action(ActionData(0, 0, k, p), 0.0) == []  # late / duplicate
    assert core.on_action(ActionData(0, 5, k, p), 0.0) == []  # a future step
    assert core.on_action(ActionData(9, 1, k, p), 0.0) == []  # a future episode
    assert core.stats.actions_stale == 1 and core.stats.actions_wrong_ids == 2
    assert core.pending == (0, 1) and core.stats.steps == 1
    assert "cannot answer step (0, 1)" in core.stats.last_rejection
    # The right action is still accepted, and the step is not flagged.
    out = answer(core)
    assert out[0].step_id == 2 and not out[0].action_rejected
    # Wrong ids followed by a timeout: fallback, flagged as rejected too.
    core.on_action(ActionData(0, 7, k, p), 0.0)
    out = core.on_timeout(now=5.0)
    assert out[0].fallback_applied and out[0].action_rejected and core.stats.timeouts == 1


@pytest.mark.parametrize(
    ("change", "message"),
    [({"params": np.array([np.nan, 0.0], np.float32)}, "'p' must be finite"),
     ({"params": np.array([0.0, np.inf], np.float32)}, "'p' must be finite"),
     ({"params": np.zeros(3, np.float32)}, r"'p' must have shape \(1, 2\), got \(1, 3\)"),
     ({"params": np.zeros(1, np.float32)}, r"'p' must have shape \(1, 2\), got \(1, 1\)"),
     ({"discrete": 3}, r"'k' must be in \[0, 3\), got 3"),
     ({"discrete": -1}, r"'k' must be in \[0, 3\), got -1")],
    ids=["nan", "inf", "long", "short", "k_high", "k_negative"],
)
def test_invalid_actions_get_the_fallback_flag_and_count(change: dict, message: str) -> None:
    core = lockstep()
    reference = HybridVectorEnv(make_task("moving"), 1)
    reference.reset(3)
    out = answer(core, **change)
    assert len(out) == 1 and out[0].step_id == 1  # the node stays up and steps
    assert out[0].fallback_applied and out[0].action_rejected
    assert core.stats.actions_rejected == 1 and core.stats.fallbacks == 1
    assert re.search(message, core.stats.last_rejection)
    # The applied action was the task's fallback (Moving: brake).
    spec = core.spec
    ref = reference.step(np.array([spec.fallback_discrete]), spec.fallback_params[None])
    assert np.array_equal(out[0].obs, ref.obs[0]) and out[0].reward == ref.reward[0]


def test_timeout_applies_the_fallback_and_flags_it() -> None:
    core = lockstep(timeout=0.5)
    assert core.deadline == 0.5
    assert core.on_timeout(now=0.49) == []
    out = core.on_timeout(now=0.5)
    assert out[0].fallback_applied and not out[0].action_rejected
    assert core.stats.timeouts == 1 and core.deadline == 1.0  # restarts at publication
    late = ActionData(0, 0, *policy(0, 0))  # the late answer to step 0 is stale now
    assert core.on_action(late, 0.6) == [] and core.stats.actions_stale == 1
    core.set_action_timeout(0.0)  # 0 waits forever
    assert core.deadline is None and core.on_timeout(now=1e9) == []
    core.set_action_timeout(2.0)
    assert core.deadline == 2.5


def test_latency_counts_from_sent_and_step_periods_from_step_to_step() -> None:
    """Latency: publication (``sent``) to action, not the core's earlier ``now``; step 0 of
    each episode is also reported apart; periods run from one step to the next."""
    core = lockstep(max_episode_steps=2, timeout=0.5)
    core.sent(core.reset(3, now=0.0), now=0.001)  # reset, then published 1 ms later
    assert core.deadline == pytest.approx(0.501)  # the deadline counts from there too
    out = answer(core, now=0.004)  # step 0 answered 3 ms after its publication
    core.sent(out[0], now=0.005)  # the env step and encoding took 1 ms
    out = answer(core, now=0.010)  # step 1 answered 5 ms after it: truncated at 2 steps
    assert [o.step_id for o in out] == [2, 0] and out[0].done
    core.sent(out[1], now=0.012)
    answer(core, now=0.020)  # step 0 of episode 1
    assert list(core.latencies) == pytest.approx([0.003, 0.005, 0.008])
    assert list(core.first_step_latencies) == pytest.approx([0.003, 0.008])
    assert list(core.step_periods) == pytest.approx([0.006, 0.010])  # none before a start
    summary = core.latency_summary()
    assert summary["count"] == 3 and summary["p50"] == pytest.approx(0.005)
    assert summary["first_step"]["count"] == 2 and summary["step_period"]["max"] == 0.010
    again = core.latency_summary()
    assert again["count"] == 0 and again["first_step"] == {"count": 0}


def test_episode_end_auto_resets_with_the_next_episode_id() -> None:
    core = lockstep(task="hardmove")
    outs: list = []
    while core.stats.episodes < 2:
        outs += answer(core)
    ends = [i for i, o in enumerate(outs) if o.done]
    assert len(ends) == 2
    terminal, first = outs[ends[0]], outs[ends[0] + 1]
    assert terminal.episode_id == 0 and terminal.terminated
    assert (first.episode_id, first.step_id, first.reward, first.done) == (1, 0, 0.0, False)
    assert outs[ends[1]].episode_id == 1 and core.pending == (2, 0)
    assert core.stats.episodes == 2 and core.stats.resets == 3
    # max_episode_steps truncates; max_episodes finishes instead of resetting.
    core = lockstep(task="moving", max_episode_steps=3, max_episodes=1)
    for _ in range(3):
        out = answer(core)
    assert len(out) == 1 and out[0].truncated and not out[0].terminated
    assert core.finished and core.pending is None
    assert answer(core) == [] and core.stats.actions_stale == 1


def test_reset_starts_a_new_episode_and_honours_the_seed() -> None:
    core = lockstep(seed=11)
    first = core.reset(11, now=1.0)
    again = lockstep(seed=11)
    assert first.episode_id == 1 and first.step_id == 0 and core.pending == (1, 0)
    np.testing.assert_array_equal(first.obs, again.reset(11).obs)


def test_same_seed_and_actions_give_the_same_observations_as_headless() -> None:
    """Determinism, and bit-identity with HybridVectorEnv(task, 1) across auto-resets."""
    runs = []
    for _ in range(2):
        core = LockstepLoop(TaskBackend(make_task("moving")), action_timeout=1.0)
        stream = [core.reset(5)]
        while core.stats.episodes < 3:
            stream += answer(core)
        runs.append(stream)
    assert len(runs[0]) == len(runs[1])
    for a, b in zip(*runs, strict=True):
        assert a[:2] == b[:2] and np.array_equal(a.obs, b.obs) and a.reward == b.reward

    env = HybridVectorEnv(make_task("moving"), 1)
    obs, _ = env.reset(5)
    np.testing.assert_array_equal(runs[0][0].obs, obs[0])
    items = iter(runs[0][1:])
    for item in items:
        k, p = policy(item.episode_id, item.step_id - 1)
        out = env.step(np.array([k]), p[None])
        np.testing.assert_array_equal(item.obs, out.info["final_obs"][0])
        assert item.reward == out.reward[0] and np.array_equal(item.costs, out.cost[0])
        assert item.terminated == out.terminated[0]
        if item.done:
            np.testing.assert_array_equal(next(items).obs, out.obs[0])


def test_realtime_zero_order_hold_stale_fallback_and_latency() -> None:
    core = RealtimeLoop(TaskBackend(make_task("moving")), action_timeout=0.25)
    core.reset(3, now=0.0)
    out = core.on_tick(now=0.1)  # no action yet: fallback
    assert out[0].fallback_applied and core.stats.timeouts == 1
    k, p = policy(0, 1)
    core.on_action(ActionData(0, 1, k, p), now=0.11)
    assert core.latencies[-1] == pytest.approx(0.01)
    for t in (0.2, 0.3):  # held twice (zero-order hold)
        out = core.on_tick(now=t)
        assert not out[0].fallback_applied
    assert core.stats.actions_applied == 2
    out = core.on_tick(now=0.4)  # the action is 0.29 s old > 0.25: stale
    assert out[0].fallback_applied
    core.on_action(ActionData(0, core.step_id, 0, np.array([np.nan, 0], np.float32)), 0.41)
    out = core.on_tick(now=0.42)  # rejected: hold dropped, fallback, flagged
    assert out[0].fallback_applied and out[0].action_rejected and core.stats.actions_rejected == 1
    core.on_action(ActionData(0, core.step_id + 3, k, p), 0.43)
    core.on_action(ActionData(7, 0, k, p), 0.43)
    assert core.stats.actions_wrong_ids == 2
    summary = core.latency_summary()
    assert summary["count"] == 2 and summary["p50"] == pytest.approx(0.01, abs=1e-9)
    assert core.latency_summary()["count"] == 0


def test_realtime_backend_command_hook_gets_actions_on_arrival() -> None:
    class Recording(TaskBackend):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.commands: list[int] = []

        def command(self, k, p):
            self.commands.append(k)

    backend = Recording(make_task("moving"))
    core = RealtimeLoop(backend, action_timeout=0.1)
    core.reset(0, now=0.0)
    core.on_action(ActionData(0, 0, 1, np.zeros(2, np.float32)), now=0.01)
    assert backend.commands == [1]
    core.on_tick(now=0.5)  # stale: the fallback is commanded
    assert backend.commands == [1, core.spec.fallback_discrete]


def test_seed_stride_gives_each_episode_a_fresh_seeded_env_like_headless_evaluation() -> None:
    """With ``seed_stride = S``, episode ``j`` after ``reset(s)`` is a fresh env seeded
    ``s + j S``: sim ``i`` of ``N`` (seeded ``s + i``, ``S = N``) runs exactly the held-out
    episodes ``s + i + j N`` of headless ``run_episodes`` (one fresh env each)."""
    from chpo_core.rollout import run_episodes

    task, seed, stride, episodes = make_task("moving"), 1_000_000, 2, 2

    def act(obs, env, index):  # the same action function headless and through the core
        k = (np.abs(obs[:, 0] * 1000).astype(np.int64)) % 3
        return k, np.tanh(obs[:, :2]).astype(np.float64)

    headless = run_episodes(task, act, stride * episodes, seed=seed)
    for i in range(stride):
        core = LockstepLoop(TaskBackend(make_task("moving")), action_timeout=0.0,
                            seed_stride=stride)
        first = core.reset(seed + i)
        current, totals, j = first, 0.0, 0
        while j < episodes:
            k, p = act(current.obs[None, :], None, None)
            out = core.on_action(ActionData(current.episode_id, current.step_id, int(k[0]),
                                            p[0].astype(np.float32)), 0.0)
            totals += out[0].reward
            if out[0].done:
                assert totals == pytest.approx(headless.returns[i + stride * j], abs=1e-9)
                j, totals = j + 1, 0.0
                if j < episodes:
                    assert out[1].step_id == 0
            current = out[-1]
    with pytest.raises(ValueError, match="seed_stride"):
        LockstepLoop(TaskBackend(make_task("moving")), seed_stride=-1)


def test_first_episode_id_numbers_the_episodes() -> None:
    core = LockstepLoop(TaskBackend(make_task("moving")), first_episode_id=41)
    assert core.reset(0).episode_id == 41 and core.reset().episode_id == 42
    with pytest.raises(ValueError, match="first_episode_id"):
        LockstepLoop(TaskBackend(make_task("moving")), first_episode_id=-1)

"""CHPO's switch and cost-step options (cost_advantage, switch_hysteresis,
cost_update_epochs, cost_target_kl): each changes what it says and nothing else."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from chpo_core.algos.chpo import CHPO
from chpo_core.config import TrainConfig
from chpo_core.constraint import Branch

COST = Branch(True, 0)
REWARD = Branch(False, -1)


def tiny(**overrides) -> TrainConfig:
    kwargs = {"task": "moving", "num_envs": 2, "rollout_steps": 32, "update_epochs": 3,
              "minibatch_size": 16, "torch_threads": 1}
    kwargs.update(overrides)
    return TrainConfig(**kwargs)


def collect(algo: CHPO):
    algo.start_rollout()
    batch, _ = algo.collect_rollout()
    # A cost signal with spread, so that scaling choices are visible.
    spread = np.linspace(-2.0, 3.0, len(batch.obs))
    return batch._replace(advantages_costs=spread[:, None] + batch.advantages_reward[:, None])


def count_steps(algo: CHPO, batch, branch: Branch) -> int:
    steps = 0
    original = algo.optimizer.step

    def counted(*args, **kwargs):
        nonlocal steps
        steps += 1
        return original(*args, **kwargs)

    algo.optimizer.step = counted  # type: ignore[method-assign]
    algo.update(batch, branch)
    return steps


def test_center_keeps_the_cost_advantage_scale_and_removes_its_mean():
    algo = CHPO(tiny(cost_advantage="center"))
    batch = collect(algo)
    adv = algo.policy_advantage(batch, COST).double().numpy()
    raw = -batch.advantages_costs[:, 0]
    assert abs(adv.mean()) < 1e-6
    # centred, not rescaled: the same spread as the raw advantage (float32 rounding only)
    np.testing.assert_allclose(adv, raw - raw.mean(), rtol=0, atol=1e-5)
    assert adv.std() == pytest.approx(raw.std(), rel=1e-5)
    # the reward advantage is untouched by the option
    reward = algo.policy_advantage(batch, REWARD).numpy()
    np.testing.assert_array_equal(reward, batch.advantages_reward.astype(np.float32))


def test_center_and_normalize_give_different_cost_steps_but_equal_reward_steps():
    states = {}
    for mode in ("normalize", "center"):
        for branch in (COST, REWARD):
            algo = CHPO(tiny(cost_advantage=mode))
            algo.update(collect(algo), branch)
            states[mode, branch.cost_update] = [p.detach().clone() for p in algo.model.parameters()]
    assert all(torch.equal(a, b) for a, b in zip(states["normalize", False],
                                                 states["center", False], strict=True))
    assert not all(torch.equal(a, b) for a, b in zip(states["normalize", True],
                                                     states["center", True], strict=True))


def test_cost_update_epochs_sets_the_passes_of_cost_updates_only():
    algo = CHPO(tiny(cost_update_epochs=1))
    batch = collect(algo)
    minibatches = len(batch.obs) // 16
    assert count_steps(algo, batch, COST) == 1 * minibatches
    assert count_steps(algo, batch, REWARD) == 3 * minibatches


def test_cost_target_kl_stops_cost_updates_early():
    algo = CHPO(tiny(cost_target_kl=1e-12))
    batch = collect(algo)
    minibatches = len(batch.obs) // 16
    # The first step moves the policy, so the second minibatch's KL exceeds any tiny target.
    assert count_steps(algo, batch, COST) < 3 * minibatches
    assert count_steps(algo, batch, REWARD) == 3 * minibatches  # reward updates never stop


@pytest.mark.parametrize(("previous_cost", "estimate", "expected_cost"), [
    (False, 0.95, False), (False, 1.05, True),   # from the reward branch: the plain limit
    (True, 0.95, True), (True, 0.75, False),     # from the cost branch: limit - hysteresis
    (True, 1.05, True),
])
def test_hysteresis_leaves_the_cost_branch_only_below_limit_minus_h(previous_cost, estimate,
                                                                     expected_cost):
    algo = CHPO(tiny(switch_hysteresis=0.2, cost_limits=(1.0,)))
    algo.last_cost_update = previous_cost
    assert algo.choose_branch(np.array([estimate])).cost_update is expected_cost


def test_hysteresis_state_survives_a_checkpoint():
    cfg = tiny(switch_hysteresis=0.2, cost_limits=(0.0,), num_envs=4, rollout_steps=64,
               minibatch_size=64, update_epochs=1)
    algo = CHPO(cfg)
    for _ in range(3):
        algo.train_epoch()
    state = algo.state_dict()
    restored = CHPO(cfg)
    restored.load_state_dict(state)
    assert restored.last_cost_update == algo.last_cost_update
    assert [restored.train_epoch()["switch/branch"] for _ in range(2)] == [
        algo.train_epoch()["switch/branch"] for _ in range(2)]


@pytest.mark.parametrize(("field", "value"), [
    ("cost_advantage", "rescale"), ("switch_hysteresis", -0.1),
    ("switch_hysteresis", float("inf")), ("cost_update_epochs", 0),
    ("cost_target_kl", 0.0), ("cost_target_kl", float("nan")),
])
def test_switch_options_are_validated(field, value):
    with pytest.raises(ValueError, match=field):
        tiny(**{field: value})


def test_the_tolerance_anneals_linearly_to_switch_margin():
    algo = CHPO(tiny(switch_margin_initial=3.0, switch_margin=0.5, switch_margin_anneal=0.5,
                     total_steps=6400))
    expected = {0: 3.0, 1600: 1.75, 3200: 0.5, 6400: 0.5}
    for step, eta in expected.items():
        algo.global_step = step
        assert algo.switch_margin() == pytest.approx(eta)
    algo.global_step = 1600  # estimate 2 <= limit 1 + eta 1.75: a reward update
    assert not algo.choose_branch(np.array([2.0])).cost_update
    algo.global_step = 3200
    assert algo.choose_branch(np.array([2.0])).cost_update
    plain = CHPO(tiny(switch_margin=0.5, total_steps=6400))
    assert plain.switch_margin() == 0.5


def test_cost_gae_lambda_changes_the_cost_advantages_only():
    same, other = CHPO(tiny()), CHPO(tiny(gae_lambda=1.0, cost_gae_lambda=0.5))
    for algo in (same, other):
        algo.start_rollout()
    batch_same, _ = same.collect_rollout()
    batch_other, _ = other.collect_rollout()
    np.testing.assert_array_equal(batch_same.advantages_reward, batch_other.advantages_reward)
    np.testing.assert_array_equal(batch_same.returns_reward, batch_other.returns_reward)
    buf = other.buffer
    from chpo_core.buffers import compute_advantages
    expected, _ = compute_advantages(buf.costs[..., 0], buf.values_costs[..., 0],
                                     buf.next_values_costs[..., 0], buf.terminated,
                                     buf.episode_end, other.config.gamma, 0.5)
    np.testing.assert_array_equal(batch_other.advantages_costs[:, 0], expected.reshape(-1))
    with pytest.raises(ValueError, match="cost_gae_lambda"):
        tiny(cost_gae_lambda=1.5)


def test_cost_gamma_changes_the_cost_advantages_only():
    same, other = CHPO(tiny()), CHPO(tiny(cost_gamma=0.9))
    for algo in (same, other):
        algo.start_rollout()
    batch_same, _ = same.collect_rollout()
    batch_other, _ = other.collect_rollout()
    np.testing.assert_array_equal(batch_same.advantages_reward, batch_other.advantages_reward)
    buf = other.buffer
    from chpo_core.buffers import compute_advantages
    expected, _ = compute_advantages(buf.costs[..., 0], buf.values_costs[..., 0],
                                     buf.next_values_costs[..., 0], buf.terminated,
                                     buf.episode_end, 0.9, other.config.gae_lambda)
    np.testing.assert_array_equal(batch_other.advantages_costs[:, 0], expected.reshape(-1))
    assert not np.array_equal(batch_same.advantages_costs, batch_other.advantages_costs)
    with pytest.raises(ValueError, match="cost_gamma"):
        tiny(cost_gamma=0.0)


def test_cost_step_keep_reward_removes_the_conflict_with_the_reward_gradient():
    # With A_c := A_r the cost step (-A_c) is the exact opposite of the reward step: its
    # whole actor gradient conflicts with the reward's, so the projection leaves the actors
    # (almost) unmoved, while the plain cost step moves them. The critics train either way.
    from chpo_core.networks import DISCRETE_ACTOR, REWARD_CRITIC

    def actor_change(keep: bool) -> tuple[float, float]:
        algo = CHPO(tiny(cost_step_keep_reward=keep, update_epochs=1, minibatch_size=64))
        batch = collect(algo)
        batch = batch._replace(advantages_costs=batch.advantages_reward[:, None].copy())
        before = [w[DISCRETE_ACTOR].detach().clone() for w in algo.model.net.weights]
        critic = [w[REWARD_CRITIC].detach().clone() for w in algo.model.net.weights]
        algo.update(batch, COST)
        moved = sum(float((w[DISCRETE_ACTOR].detach() - b).abs().sum())
                    for w, b in zip(algo.model.net.weights, before, strict=True))
        critic_moved = sum(float((w[REWARD_CRITIC].detach() - b).abs().sum())
                           for w, b in zip(algo.model.net.weights, critic, strict=True))
        return moved, critic_moved

    plain, plain_critic = actor_change(False)
    kept, kept_critic = actor_change(True)
    assert plain > 0 and plain_critic > 0 and kept_critic > 0
    assert kept < 0.05 * plain
    with pytest.raises(ValueError, match="cost_step_keep_reward"):
        tiny(cost_step_keep_reward=True, cost_step_projection=True)


def test_the_reward_gated_warmup_takes_reward_updates_until_the_reward_or_the_deadline():
    algo = CHPO(tiny(switch_start_reward=1.0, switch_start_deadline=0.5, total_steps=6400))
    violated = np.array([5.0])  # far above limit 1: Algorithm 1 would take a cost update
    algo.recent.returns.extend([0.0] * 100)
    assert not algo.choose_branch(violated).cost_update  # reward 0 < 1: still warming up
    algo.recent.returns.extend([1.0] * 99)  # the window's mean: 0.99, just short
    assert not algo.choose_branch(violated).cost_update and not algo.warmup_over
    algo = CHPO(tiny(switch_start_reward=1.0, total_steps=6400))
    algo.recent.returns.extend([1.2] * 99)  # a window not yet full does not end it
    assert not algo.choose_branch(violated).cost_update and not algo.warmup_over
    algo.recent.returns.append(1.2)
    assert algo.choose_branch(violated).cost_update and algo.warmup_over
    algo.recent.returns.extend([-1.0] * 100)  # over for good: a reward drop does not reopen it
    assert algo.choose_branch(violated).cost_update
    assert not algo.choose_branch(np.array([0.5])).cost_update  # then Algorithm 1's switch
    late = CHPO(tiny(switch_start_reward=1.0, switch_start_deadline=0.5, total_steps=6400))
    late.global_step = 3199
    assert not late.choose_branch(violated).cost_update
    late.global_step = 3200  # the deadline: the warm-up ends without the reward
    assert late.choose_branch(violated).cost_update
    assert CHPO(tiny()).choose_branch(violated).cost_update  # off by default


def test_switch_start_window_sets_how_many_episodes_the_gate_averages():
    violated = np.array([5.0])
    algo = CHPO(tiny(switch_start_reward=1.0, switch_start_window=300, total_steps=6400))
    algo.recent.returns.extend([0.0] * 100 + [1.5] * 199)  # 299 episodes: not yet full
    assert not algo.choose_branch(violated).cost_update
    algo.recent.returns.append(1.5)  # 300 episodes, mean 1.0: the gate opens
    assert algo.choose_branch(violated).cost_update and algo.warmup_over
    # The same last 100 episodes (all 1.5) open a 100-episode gate as soon as they end.
    short = CHPO(tiny(switch_start_reward=1.0, total_steps=6400))
    short.recent.returns.extend([0.0] * 100 + [1.5] * 100)
    assert short.choose_branch(violated).cost_update
    # A checkpoint keeps the whole window.
    algo = CHPO(tiny(switch_start_reward=1.0, switch_start_window=300, total_steps=6400))
    algo.recent.returns.extend([0.5] * 250)
    restored = CHPO(tiny(switch_start_reward=1.0, switch_start_window=300, total_steps=6400))
    restored.load_state_dict(algo.state_dict())
    assert list(restored.recent.returns) == [0.5] * 250
    with pytest.raises(ValueError, match="switch_start_window"):
        tiny(switch_start_window=0)


def test_the_warmup_is_logged_and_survives_a_checkpoint():
    cfg = tiny(switch_start_reward=1.0, total_steps=6400, cost_limits=(0.0,))
    algo = CHPO(cfg)
    row = algo.train_epoch()
    assert row["switch/warmup"] == 1 and row["switch/branch"] == "reward"
    algo.warmup_over = True
    restored = CHPO(cfg)
    restored.load_state_dict(algo.state_dict())
    assert restored.warmup_over
    assert "switch/warmup" not in CHPO(tiny()).train_epoch()
    with pytest.raises(ValueError, match="switch_start_deadline"):
        tiny(switch_start_deadline=1.5)


def test_after_a_warmup_the_tolerance_schedule_starts_where_it_ended():
    algo = CHPO(tiny(switch_start_reward=1.0, switch_margin_initial=3.0, switch_margin=0.0,
                     switch_margin_anneal=0.5, total_steps=6400))
    algo.global_step = 1600
    algo.recent.returns.extend([2.0] * 100)
    assert not algo.choose_branch(np.array([3.5])).cost_update  # warm-up ends: eta 3
    assert algo.warmup_end_step == 1600 and algo.switch_margin() == pytest.approx(3.0)
    algo.global_step = 3200  # half the anneal (0.5 x 6400 from step 1600)
    assert algo.switch_margin() == pytest.approx(1.5)
    algo.global_step = 4800
    assert algo.switch_margin() == 0.0
    restored = CHPO(algo.config)
    restored.load_state_dict(algo.state_dict())
    restored.global_step = 3200
    assert restored.switch_margin() == pytest.approx(1.5)

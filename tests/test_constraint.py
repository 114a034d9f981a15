"""CHPO's switch (choose_branch) and the episodic-cost estimate (EpisodicCostEstimator)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from chpo_core.constraint import Branch, EpisodicCostEstimator, choose_branch

REWARD = Branch(False, -1)


# ---------------------------------------------------------------------------------- choose_branch
@pytest.mark.parametrize("estimate", [0.0, 0.3, 0.999])
def test_reward_update_when_every_estimate_is_below_limit(estimate):
    assert choose_branch(np.array([estimate]), np.array([1.0])) == REWARD


@pytest.mark.parametrize("estimate", [1.0001, 1.5, 30.0])
def test_cost_update_when_an_estimate_is_above_limit(estimate):
    branch = choose_branch(np.array([estimate]), np.array([1.0]))
    assert branch == Branch(True, 0)
    assert branch.cost_update is True and branch.cost_index == 0


def test_equality_at_the_limit_is_a_reward_update():
    assert choose_branch(np.array([1.5]), np.array([1.5])) == REWARD
    assert choose_branch(np.array([1.0, 2.0]), np.array([1.0, 2.0])) == REWARD


def test_positive_margin_allows_violation_up_to_eta():
    limits = np.array([1.0])
    assert choose_branch(np.array([1.4]), limits, margin=0.5) == REWARD
    assert choose_branch(np.array([1.5]), limits, margin=0.5) == REWARD  # exactly limit + eta
    assert choose_branch(np.array([1.6]), limits, margin=0.5) == Branch(True, 0)


def test_negative_margin_forces_cost_updates_below_the_limit():
    limits = np.array([1.0])
    assert choose_branch(np.array([0.7]), limits, margin=-0.5) == Branch(True, 0)
    assert choose_branch(np.array([0.5]), limits, margin=-0.5) == REWARD
    assert choose_branch(np.array([0.4]), limits, margin=-0.5) == REWARD
    # with two constraints, only those above limit + eta are candidates
    assert choose_branch(np.array([0.2, 0.7]), np.array([1.0, 1.0]), margin=-0.5) == Branch(True, 1)


def test_two_constraints_pick_the_one_most_over_relative_to_its_limit():
    # relative excess: (1.5 - 1) / 1 = 0.5 vs (14 - 10) / 10 = 0.4 -> index 0
    # (the absolute excess, 0.5 vs 4, would pick index 1)
    assert choose_branch(np.array([1.5, 14.0]), np.array([1.0, 10.0])) == Branch(True, 0)
    # relative 0.5 vs 0.6 -> index 1
    assert choose_branch(np.array([1.5, 16.0]), np.array([1.0, 10.0])) == Branch(True, 1)
    # only one violated: that one, whatever the other's relative value
    assert choose_branch(np.array([0.5, 10.5]), np.array([1.0, 10.0])) == Branch(True, 1)


def test_nan_estimate_counts_as_satisfied():
    assert choose_branch(np.array([np.nan]), np.array([1.0])) == REWARD
    assert choose_branch(np.array([np.nan]), np.array([0.0]), margin=-1.0) == REWARD
    assert choose_branch(np.array([np.nan, 3.0]), np.array([1.0, 1.0])) == Branch(True, 1)
    assert choose_branch(np.array([3.0, np.nan]), np.array([1.0, 1.0])) == Branch(True, 0)


def test_zero_limit_uses_absolute_excess():
    assert choose_branch(np.array([0.0]), np.array([0.0])) == REWARD
    assert choose_branch(np.array([0.01]), np.array([0.0])) == Branch(True, 0)
    # limits (0, 1): excess 0.6 (absolute) vs 0.5 (relative) -> index 0
    assert choose_branch(np.array([0.6, 1.5]), np.array([0.0, 1.0])) == Branch(True, 0)
    # excess 0.4 (absolute) vs 0.5 (relative) -> index 1
    assert choose_branch(np.array([0.4, 1.5]), np.array([0.0, 1.0])) == Branch(True, 1)


def test_choose_branch_accepts_lists_and_returns_plain_types():
    branch = choose_branch([2.0, 0.0], [1.0, 1.0])
    assert branch == Branch(True, 0)
    assert type(branch.cost_update) is bool and type(branch.cost_index) is int


# ---------------------------------------------------------------------------------- estimator
def test_estimator_without_episodes_is_nan_none():
    est = EpisodicCostEstimator(num_costs=2, min_episodes=3, window=5).estimate()
    assert est.episodes == 0 and est.source == "none"
    assert est.mean_cost.shape == (2,) and np.all(np.isnan(est.mean_cost))


def test_estimator_uses_this_epochs_episodes_when_enough():
    est = EpisodicCostEstimator(num_costs=1, min_episodes=3, window=10)
    est.add(np.array([[9.0], [9.0]]))  # an older epoch
    est.start_epoch()
    est.add(np.array([[1.0], [2.0]]))
    est.add(np.array([[6.0]]))
    e = est.estimate()
    assert e.source == "epoch" and e.episodes == 3
    np.testing.assert_allclose(e.mean_cost, [3.0])  # (1 + 2 + 6) / 3, the old 9s do not count


def test_estimator_falls_back_to_window_of_most_recent():
    est = EpisodicCostEstimator(num_costs=1, min_episodes=3, window=4)
    est.add(np.array([[100.0], [1.0], [2.0]]))
    est.start_epoch()
    est.add(np.array([[3.0], [4.0]]))  # only 2 this epoch: < min_episodes
    e = est.estimate()
    assert e.source == "window" and e.episodes == 4
    np.testing.assert_allclose(e.mean_cost, [2.5])  # (1 + 2 + 3 + 4) / 4; 100 fell out


def test_start_epoch_resets_epoch_but_keeps_window():
    est = EpisodicCostEstimator(num_costs=2, min_episodes=2, window=10)
    est.add(np.array([[1.0, 10.0], [3.0, 30.0]]))
    assert est.estimate().source == "epoch"
    est.start_epoch()
    e = est.estimate()
    assert e.source == "window" and e.episodes == 2
    np.testing.assert_allclose(e.mean_cost, [2.0, 20.0])


def test_estimator_multi_cost_rows():
    est = EpisodicCostEstimator(num_costs=2, min_episodes=1, window=3)
    est.add(np.array([1.0, 2.0]))  # a single episode as a flat (m,) array
    est.add(np.array([[3.0, 6.0]]))
    e = est.estimate()
    assert e.episodes == 2
    np.testing.assert_allclose(e.mean_cost, [2.0, 4.0])


def test_estimator_state_dict_round_trip():
    est = EpisodicCostEstimator(num_costs=2, min_episodes=3, window=4)
    est.add(np.array([[1.0, 0.0], [2.0, 1.0], [3.0, 2.0]]))
    est.start_epoch()
    est.add(np.array([[4.0, 3.0], [5.0, 4.0]]))
    state = est.state_dict()
    json.dumps(state)  # plain Python values
    other = EpisodicCostEstimator(num_costs=2, min_episodes=3, window=4)
    other.load_state_dict(state)
    a, b = est.estimate(), other.estimate()
    assert (a.episodes, a.source) == (b.episodes, b.source) == (4, "window")
    np.testing.assert_array_equal(a.mean_cost, b.mean_cost)
    # and they keep evolving identically (epoch list and window restored, maxlen kept)
    for e in (est, other):
        e.add(np.array([[6.0, 5.0]]))
    a, b = est.estimate(), other.estimate()
    assert (a.episodes, a.source) == (b.episodes, b.source) == (3, "epoch")
    np.testing.assert_array_equal(a.mean_cost, b.mean_cost)
    np.testing.assert_allclose(a.mean_cost, [5.0, 4.0])
    other.start_epoch()
    est.start_epoch()
    np.testing.assert_array_equal(est.estimate().mean_cost, other.estimate().mean_cost)
    assert math.isclose(other.estimate().mean_cost[0], (3 + 4 + 5 + 6) / 4)

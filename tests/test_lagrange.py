"""Lagrange multipliers (plain Adam ascent and PID) and HPPO-Lag's use of them."""

from __future__ import annotations

import dataclasses
import io
import itertools

import numpy as np
import pytest
import torch

from chpo_core.algos import HPPOLag, load_actor, make_algorithm
from chpo_core.buffers import RolloutBatch
from chpo_core.config import TrainConfig
from chpo_core.lagrange import LagrangeMultiplier, PIDLagrangeMultiplier, make_multiplier

LIMIT = np.array([1.0])


@pytest.fixture(autouse=True)
def _restore_torch_threads():
    previous = torch.get_num_threads()
    yield
    torch.set_num_threads(previous)


@pytest.mark.parametrize("make", [lambda: LagrangeMultiplier(1, init=0.5, lr=0.035),
                                  lambda: PIDLagrangeMultiplier(1, init=0.5)])
def test_multiplier_rises_above_the_limit_and_falls_to_zero_below(make):
    mult = make()
    values = [mult.update(np.array([3.0]), LIMIT)[0] for _ in range(30)]
    assert all(b > a for a, b in itertools.pairwise(values))
    assert values[-1] > 0.5
    falling = [mult.update(np.array([0.0]), LIMIT)[0] for _ in range(400)]
    assert falling[-1] < values[-1]
    assert min(falling) >= 0.0 and falling[-1] == 0.0  # projected, never negative


def test_adam_step_is_lr_sized_and_nan_leaves_it_unchanged():
    mult = LagrangeMultiplier(2, init=0.1, lr=0.035)
    # Adam's first step has size lr whatever the violation's magnitude.
    lam = mult.update(np.array([5.0, np.nan]), np.array([1.0, 1.0]))
    np.testing.assert_allclose(lam, [0.1 + 0.035, 0.1], rtol=1e-6)
    before = mult.state_dict()
    np.testing.assert_array_equal(mult.update(np.array([np.nan, np.nan]), LIMIT.repeat(2)),
                                  lam)
    assert mult.state_dict() == before


def test_pid_integral_term_and_upper_bound():
    mult = PIDLagrangeMultiplier(1, init=0.0, kp=0.0, ki=0.5, kd=0.0, upper=1.2)
    assert mult.update(np.array([2.0]), LIMIT)[0] == pytest.approx(0.5)  # I = 0 + 0.5 * 1
    assert mult.update(np.array([2.0]), LIMIT)[0] == pytest.approx(1.0)
    assert mult.update(np.array([2.0]), LIMIT)[0] == pytest.approx(1.2)  # clipped
    assert mult.update(np.array([0.0]), LIMIT)[0] == pytest.approx(1.0)  # 1.5 - 0.5


@pytest.mark.parametrize("cls", [LagrangeMultiplier, PIDLagrangeMultiplier])
def test_state_round_trip_continues_identically(cls):
    a = cls(1)
    for cost in (2.0, 1.5, 0.2):
        a.update(np.array([cost]), LIMIT)
    b = cls(1)
    b.load_state_dict(a.state_dict())
    for cost in (3.0, 0.0, 0.7):
        assert a.update(np.array([cost]), LIMIT)[0] == b.update(np.array([cost]), LIMIT)[0]


def test_bad_settings_name_the_field():
    with pytest.raises(ValueError, match="lagrange_lr"):
        LagrangeMultiplier(1, lr=0.0)
    with pytest.raises(ValueError, match="pid_ki"):
        PIDLagrangeMultiplier(1, ki=-1.0)
    with pytest.raises(ValueError, match="lagrange_method"):
        TrainConfig(lagrange_method="sgd")
    assert isinstance(make_multiplier(TrainConfig(lagrange_method="pid"), 1),
                      PIDLagrangeMultiplier)


def tiny(**overrides) -> TrainConfig:
    kwargs = {"algo": "hppo-lag", "num_envs": 2, "rollout_steps": 32, "update_epochs": 1,
              "minibatch_size": 32, "torch_threads": 1, "cost_min_episodes": 1}
    kwargs.update(overrides)
    return TrainConfig(**kwargs)


def test_hppo_lag_penalised_advantage():
    algo = make_algorithm(tiny())
    assert isinstance(algo, HPPOLag)
    algo.multiplier.lam = np.array([3.0])
    n = 4
    batch = RolloutBatch(*[np.zeros(1)] * len(RolloutBatch._fields))._replace(
        advantages_reward=np.array([1.0, -2.0, 0.5, 0.0]),
        advantages_costs=np.array([[0.0], [1.0], [-1.0], [2.0]]))
    adv = algo.policy_advantage(batch, None).numpy()  # type: ignore[arg-type]
    np.testing.assert_allclose(adv, [(1.0 - 0.0) / 4, (-2.0 - 3.0) / 4, (0.5 + 3.0) / 4,
                                     (0.0 - 6.0) / 4], rtol=1e-6)
    assert adv.shape == (n,)


@pytest.mark.parametrize("task", ["moving", "hardmove"])
def test_hppo_lag_logs_its_multiplier_and_resumes(task):
    cfg = tiny(task=task, lagrange_init=0.5)
    a = make_algorithm(cfg)
    rows = [a.train_epoch() for _ in range(3)]
    for row in rows:
        assert row["switch/branch"] == "lagrangian" and np.isnan(row["switch/ca_ratio"])
        assert row["lagrange/multiplier"] >= 0.0
    buffer = io.BytesIO()  # through bytes, as a checkpoint file (no shared tensors)
    torch.save(a.state_dict(), buffer)
    buffer.seek(0)
    state = torch.load(buffer, weights_only=True)
    b = make_algorithm(cfg)
    b.load_state_dict(state)
    row_a, row_b = a.train_epoch(), b.train_epoch()
    assert row_a["lagrange/multiplier"] == row_b["lagrange/multiplier"]
    assert row_a["losses/policy_discrete"] == row_b["losses/policy_discrete"]
    # The actor a checkpoint gives back acts like the trained one did at that point.
    obs = np.asarray(a.obs)
    out_loaded = load_actor(state).act(obs, deterministic=True)
    b2 = make_algorithm(cfg)
    b2.load_state_dict(state)
    out_trained = b2.actor.act(obs, deterministic=True)
    np.testing.assert_array_equal(out_loaded.k, out_trained.k)
    np.testing.assert_array_equal(out_loaded.p, out_trained.p)


def test_hppo_lag_multiplier_follows_the_epoch_estimate():
    cfg = tiny(lagrange_init=1.0, lagrange_lr=0.1)
    algo = make_algorithm(cfg)
    est = algo.cost_estimator
    lam_before = algo.multiplier.value[0]
    algo.start_rollout()
    batch, stats = algo.collect_rollout()
    est.epoch = [np.array([5.0])] * 3  # the epoch's episodes: far over the limit
    row = algo.learn(batch, stats)
    assert row["switch/cost_estimate"] == 5.0
    assert row["lagrange/multiplier"] == pytest.approx(lam_before + 0.1, rel=1e-6)
    assert dataclasses.replace(cfg).algo == "hppo-lag"


def test_hppo_lag_through_the_cli(tmp_path):
    import csv
    import json

    from chpo_core.cli import main

    out = tmp_path / "run"
    assert main(["train", "--algo", "hppo-lag", "--lagrange-method", "pid", "--task", "moving",
                 "--total-steps", "128", "--num-envs", "2", "--rollout-steps", "32",
                 "--update-epochs", "1", "--minibatch-size", "32", "--torch-threads", "1",
                 "--eval-episodes", "2", "--no-progress", "--out", str(out)]) == 0
    with open(out / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 and all(r["switch/branch"] == "lagrangian" for r in rows)
    assert "lagrange/multiplier" in rows[0] and (out / "curves.png").exists()
    assert json.loads((out / "config.json").read_text())["lagrange_method"] == "pid"
    assert main(["eval", "--run", str(out), "--episodes", "2", "--json",
                 str(tmp_path / "e.json")]) == 0
    assert json.loads((tmp_path / "e.json").read_text())["algo"] == "hppo-lag"


def test_hppo_lag_with_lambda_zero_is_hpo():
    # With lambda = 0 the penalised advantage is A_r: HPPO-Lag takes HPO's steps exactly
    # (what the Moving runs at limit 1 show, where the cost stays below the limit). Exact,
    # not close: (A_r - A_c @ 0) / (1 + 0) is A_r bit for bit (a sum of zeros, a division by
    # one), and the rest is the same code on the same shapes.
    lag = make_algorithm(tiny(lagrange_init=0.0, cost_limits=(1e6,)))
    hpo = make_algorithm(tiny(algo="hpo", cost_limits=(1e6,)))
    for _ in range(3):
        row_lag, row_hpo = lag.train_epoch(), hpo.train_epoch()
        assert row_lag["lagrange/multiplier"] == 0.0
        assert row_lag["losses/policy_continuous"] == row_hpo["losses/policy_continuous"]
    for a, b in zip(lag.model.parameters(), hpo.model.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)

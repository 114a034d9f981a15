"""CHPO / HPO end to end on tiny configs (a few tenths of a second each)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from chpo_core.algos import make_algorithm
from chpo_core.algos.chpo import CHPO
from chpo_core.config import TASK_DEFAULTS, TrainConfig
from chpo_core.constraint import Branch
from chpo_core.losses import approx_kl, clip_fraction, clipped_surrogate_loss, normalize, value_loss
from chpo_core.networks import CONTINUOUS_ACTOR, DISCRETE_ACTOR, REWARD_CRITIC
from chpo_core.policy import HybridActorCritic

COST_CRITIC = REWARD_CRITIC + 1  # cost critic 0
TASKS = ("moving", "sliding", "hardmove", "parking")
LOSS_KEYS = ("losses/policy_discrete", "losses/policy_continuous", "losses/value_reward",
             "losses/value_cost", "losses/entropy", "losses/approx_kl_discrete",
             "losses/approx_kl_continuous", "losses/clipfrac", "losses/log_std_mean")
DOCUMENTED_KEYS = ("epoch", "global_step", "charts/episodic_return", "charts/episodic_cost",
                   "switch/branch", "switch/ca_ratio", "switch/cost_estimate",
                   "switch/cost_limit", "switch/cost_index", "switch/estimate_source",
                   *LOSS_KEYS)


@pytest.fixture(autouse=True)
def _restore_torch_threads():
    previous = torch.get_num_threads()
    yield
    torch.set_num_threads(previous)


def tiny(task: str = "moving", **overrides) -> TrainConfig:
    kwargs = {"task": task, "num_envs": 2, "rollout_steps": 32, "update_epochs": 1,
              "minibatch_size": 32, "torch_threads": 1}
    kwargs.update(overrides)
    return TrainConfig(**kwargs)


def same_value(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def assert_rows_equal(rows_a, rows_b):
    # Exact: both runs are the same computation (same config, shapes, order, process).
    assert len(rows_a) == len(rows_b)
    for ra, rb in zip(rows_a, rows_b, strict=True):
        assert ra.keys() == rb.keys()
        # Wall-clock columns (time/...) are the only ones allowed to differ.
        diff = {k: (ra[k], rb[k]) for k in ra
                if not k.startswith("time/") and not same_value(ra[k], rb[k])}
        assert not diff


def model_state(algo: CHPO) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in algo.model.state_dict().items()}


def assert_states_equal(a: dict, b: dict):
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def member_slices(algo: CHPO, member: int) -> list[torch.Tensor]:
    net = algo.model.net
    return [p[member].detach().clone() for p in [*net.weights, *net.biases]]


def members_changed(before: list[torch.Tensor], after: list[torch.Tensor]) -> list[bool]:
    return [not torch.equal(x, y) for x, y in zip(before, after, strict=True)]


def collect(algo: CHPO):
    algo.cost_estimator.start_epoch()
    batch, _ = algo.collect_rollout()
    return batch


# ---------------------------------------------------------------------------------- smoke per task
@pytest.mark.parametrize("task", TASKS)
def test_tiny_run_per_task(task):
    algo = CHPO(tiny(task))
    rows = [algo.train_epoch() for _ in range(2)]
    row = rows[-1]
    for key in DOCUMENTED_KEYS:
        assert key in row, key
    assert row["epoch"] == 2 and row["global_step"] == 2 * 2 * 32
    assert row["switch/branch"] in ("reward", "cost")
    assert 0.0 <= row["switch/ca_ratio"] <= 1.0
    for key in LOSS_KEYS:
        assert math.isfinite(row[key]), key
    assert row["losses/value_reward"] >= 0 and row["losses/value_cost"] >= 0
    assert row["switch/cost_limit"] == 1.0
    # the normaliser was updated once per epoch with the epoch's observations
    assert algo.model.normalizer.count.item() == pytest.approx(1e-4 + 2 * 64)


def test_this_epochs_episodes_drive_the_estimate():
    # with cost_min_episodes = 1 the estimate is the mean cost of the episodes of this epoch
    algo = CHPO(tiny("hardmove", cost_min_episodes=1))
    for _ in range(3):
        row = algo.train_epoch()
        assert row["charts/episodes"] > 0
        assert row["switch/estimate_source"] == "epoch"
        assert row["switch/estimate_episodes"] == row["charts/episodes"]
        assert row["switch/cost_estimate"] == pytest.approx(row["charts/episodic_cost"])


# ---------------------------------------------------------------------------------- determinism
def test_same_config_is_bit_identical_and_seed_matters():
    cfg = tiny("hardmove")
    a, b = CHPO(cfg), CHPO(cfg)
    rows_a = [a.train_epoch() for _ in range(3)]
    rows_b = [b.train_epoch() for _ in range(3)]
    assert_rows_equal(rows_a, rows_b)
    assert_states_equal(model_state(a), model_state(b))
    c = CHPO(dataclasses.replace(cfg, seed=1))
    rows_c = [c.train_epoch() for _ in range(3)]
    state_a, state_c = model_state(a), model_state(c)
    assert any(not torch.equal(state_a[k], state_c[k]) for k in state_a)
    assert any(not same_value(x[k], y[k]) for x, y in zip(rows_a, rows_c, strict=True)
               for k in x if not k.startswith("time/"))


# ---------------------------------------------------------------------------------- critics
@pytest.mark.parametrize("branch", [Branch(True, 0), Branch(False, -1)], ids=["cost", "reward"])
def test_both_critics_train_in_both_branches(branch, monkeypatch):
    algo = CHPO(tiny("moving"))
    monkeypatch.setattr(algo, "choose_branch", lambda mean_cost: branch)
    members = (DISCRETE_ACTOR, CONTINUOUS_ACTOR, REWARD_CRITIC, COST_CRITIC)
    before = {m: member_slices(algo, m) for m in members}
    row = algo.train_epoch()
    assert row["switch/branch"] == ("cost" if branch.cost_update else "reward")
    assert row["switch/ca_ratio"] == (1.0 if branch.cost_update else 0.0)
    for m in members:
        changed = members_changed(before[m], member_slices(algo, m))
        # every weight matrix and bias of the member moved
        assert all(changed), (m, changed)


# ---------------------------------------------------------------------------------- branches
def test_reward_and_cost_branch_give_different_actor_updates():
    cfg = tiny("hardmove")
    a, b = CHPO(cfg), CHPO(cfg)
    batch_a, batch_b = collect(a), collect(b)
    for x, y in zip(batch_a, batch_b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert_states_equal(model_state(a), model_state(b))
    assert not np.allclose(batch_a.advantages_reward, -batch_a.advantages_costs[:, 0])
    a.update(batch_a, Branch(False, -1))
    b.update(batch_b, Branch(True, 0))
    for member in (DISCRETE_ACTOR, CONTINUOUS_ACTOR):
        assert any(members_changed(member_slices(a, member), member_slices(b, member))), member
    assert not torch.equal(a.model.log_std, b.model.log_std)


def test_cost_branch_uses_negated_cost_advantage():
    # A cost update on a batch whose cost advantage is -A_r must equal the reward update
    # (Eq. 13 minimises the cost surrogate = maximises it with -A_c); with +A_r it must not.
    cfg = tiny("hardmove")
    reward, neg, pos = CHPO(cfg), CHPO(cfg), CHPO(cfg)
    batch = collect(reward)
    collect(neg)
    collect(pos)  # same rollout, same rng states
    reward.update(batch, Branch(False, -1))
    neg.update(batch._replace(advantages_costs=-batch.advantages_reward[:, None]),
               Branch(True, 0))
    pos.update(batch._replace(advantages_costs=batch.advantages_reward[:, None].copy()),
               Branch(True, 0))
    assert_states_equal(model_state(reward), model_state(neg))
    for member in (DISCRETE_ACTOR, CONTINUOUS_ACTOR):
        assert any(members_changed(member_slices(reward, member), member_slices(pos, member)))
    # the critics do not depend on the branch: same returns, same critic update
    for member in (REWARD_CRITIC, COST_CRITIC):
        assert not any(members_changed(member_slices(reward, member), member_slices(pos, member)))


def test_cost_step_reward_weight_mixes_reward_into_cost_updates_only():
    # Option cost_step_reward_weight = w: a cost update uses norm(-A_c) + w norm(A_r). With
    # A_c := -A_r and w = 1 that is 2 norm(A_r): the same direction as the reward update but
    # a different step; reward updates ignore w entirely.
    cfg, mixed_cfg = tiny("hardmove"), tiny("hardmove", cost_step_reward_weight=1.0)
    plain_cost, mixed_cost = CHPO(cfg), CHPO(mixed_cfg)
    plain_reward, mixed_reward = CHPO(cfg), CHPO(mixed_cfg)
    batches = [collect(a) for a in (plain_cost, mixed_cost, plain_reward, mixed_reward)]
    flipped = batches[0]._replace(advantages_costs=-batches[0].advantages_reward[:, None])
    plain_cost.update(flipped, Branch(True, 0))
    mixed_cost.update(flipped, Branch(True, 0))
    plain_reward.update(batches[2], Branch(False, -1))
    mixed_reward.update(batches[3], Branch(False, -1))
    assert_states_equal(model_state(plain_reward), model_state(mixed_reward))
    assert any(members_changed(member_slices(plain_cost, DISCRETE_ACTOR),
                               member_slices(mixed_cost, DISCRETE_ACTOR)))


# ---------------------------------------------------------------------------------- HPO vs CHPO
def run_rows(cfg: TrainConfig, epochs: int) -> list[dict]:
    algo = make_algorithm(cfg)  # CHPO or HPO, as cfg.algo names
    return [algo.train_epoch() for _ in range(epochs)]


def test_hpo_never_takes_cost_updates_but_chpo_does():
    base = {"num_envs": 4, "rollout_steps": 64, "minibatch_size": 64, "cost_limits": (0.0,)}
    chpo_rows = run_rows(tiny("moving", **base), 8)
    hpo_rows = run_rows(tiny("moving", algo="hpo", **base), 8)
    # CHPO: limit 0, margin 0 -> a cost update exactly when the estimate is > 0
    cost_updates = 0
    for row in chpo_rows:
        violated = row["switch/cost_estimate"] > 0.0  # nan -> False
        assert row["switch/branch"] == ("cost" if violated else "reward"), row
        assert row["switch/cost_index"] == (0 if violated else -1)
        cost_updates += violated
        assert row["switch/ca_ratio"] == pytest.approx(cost_updates / row["epoch"])
    assert cost_updates > 0
    # HPO: the constraint is violated, yet every update is a reward update
    assert any(row["switch/cost_estimate"] > 0.0 for row in hpo_rows)
    assert all(row["switch/branch"] == "reward" for row in hpo_rows)
    assert all(row["switch/ca_ratio"] == 0.0 for row in hpo_rows)


# ---------------------------------------------------------------------------------- log-probs
def test_continuous_log_prob_counts_only_used_parameters():
    algo = CHPO(tiny("moving"))
    batch = collect(algo)
    k, p = batch.k, batch.p
    assert (k == 2).sum() > 0 and (k == 0).sum() > 0 and (k == 1).sum() > 0
    assert np.all(batch.log_prob_continuous[k == 2] == 0.0)  # brake uses no parameter
    assert np.all(batch.log_prob_continuous[k != 2] != 0.0)
    with torch.no_grad():
        dist, _, _ = algo.model(torch.as_tensor(batch.obs))
    mean = dist.mean.double().numpy()
    log_std = algo.model.log_std.detach().double().numpy()
    for row in np.flatnonzero(k != 2):
        j = int(k[row])  # k=0 uses p0, k=1 uses p1 only
        z = (p[row, j] - mean[row, j]) / math.exp(log_std[j])
        expected = -0.5 * z * z - log_std[j] - 0.5 * math.log(2 * math.pi)
        assert batch.log_prob_continuous[row] == pytest.approx(expected, abs=1e-4)


# ---------------------------------------------------------------------------------- two costs
def test_two_cost_signals():
    algo = CHPO(tiny("moving", speed_limit=1.0, cost_limits=(1.0, 5.0)))
    assert algo.model.num_costs == 2 and len(algo.model.net.out_dims) == 5
    rows = [algo.train_epoch() for _ in range(2)]
    row = rows[-1]
    for key in ("charts/episodic_cost", "charts/episodic_cost_speed",
                "switch/cost_estimate", "switch/cost_estimate_speed"):
        assert key in row, key
    assert row["switch/cost_limit"] == 1.0 and row["switch/cost_limit_speed"] == 5.0
    assert math.isfinite(row["losses/value_cost"])
    batch = collect(algo)
    assert batch.advantages_costs.shape == (64, 2) and batch.returns_costs.shape == (64, 2)


@pytest.mark.parametrize(("speed_limit", "limits"), [(1.0, (1.0,)), (None, (1.0, 2.0))])
def test_wrong_number_of_cost_limits_raises(speed_limit, limits):
    with pytest.raises(ValueError, match="cost_limits"):
        CHPO(tiny("moving", speed_limit=speed_limit, cost_limits=limits))


# ---------------------------------------------------------------------------------- config
@pytest.mark.parametrize(("field", "value"), [
    ("task", "flying"), ("algo", "ppo"), ("gamma", 0.0), ("gamma", 1.5),
    ("gae_lambda", -0.1), ("gae_lambda", 1.1), ("clip_ratio", 0.0), ("clip_ratio", 1.0),
    ("learning_rate", 0.0), ("num_envs", 0), ("rollout_steps", 0), ("update_epochs", 0),
    ("torch_threads", 0), ("checkpoint_every", 0), ("cost_min_episodes", 0),
    ("cost_window", 0), ("minibatch_size", 0), ("minibatch_size", 10**9), ("total_steps", 0),
    ("cost_limits", (-1.0,)), ("cost_limits", (math.inf,)), ("cost_limits", (math.nan,)),
])
def test_config_validation_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        TrainConfig(**{field: value})


@pytest.mark.parametrize(("task", "minibatch"), [("moving", 320), ("sliding", 320),
                                                 ("hardmove", 64), ("parking", 64)])
def test_resolved_fills_task_defaults(task, minibatch):
    cfg = TrainConfig(task=task)
    assert cfg.minibatch_size is None and cfg.total_steps is None
    resolved = cfg.resolved()
    assert resolved.minibatch_size == minibatch
    assert resolved.total_steps == TASK_DEFAULTS[task]["total_steps"]
    explicit = TrainConfig(task=task, minibatch_size=100, total_steps=5).resolved()
    assert explicit.minibatch_size == 100 and explicit.total_steps == 5


def test_config_dict_round_trip():
    cfg = tiny("hardmove", cost_limits=[1.5], seed=3)
    assert cfg.cost_limits == (1.5,)
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unknown config fields"):
        TrainConfig.from_dict({**cfg.to_dict(), "bogus": 1})


# ---------------------------------------------------------------------------------- checkpoints
@pytest.mark.parametrize("task", ["moving", "hardmove"])
def test_save_load_and_resume_is_bit_identical(task, tmp_path):
    cfg = tiny(task)
    a = CHPO(cfg)
    for _ in range(2):
        a.train_epoch()
    path = tmp_path / "checkpoint.pt"
    torch.save(a.state_dict(), path)
    state = torch.load(path, weights_only=True)

    b = CHPO(cfg)
    b.load_state_dict(state)
    assert_states_equal(model_state(a), model_state(b))
    obs = a.buffer.obs.reshape(-1, a.buffer.obs.shape[-1])
    det_a, det_b = a.model.act(obs, deterministic=True), b.model.act(obs, deterministic=True)
    for x, y in zip(det_a, det_b, strict=True):
        np.testing.assert_array_equal(x, y)
    sto_a = a.model.act(obs, generator=torch.Generator().manual_seed(5))
    sto_b = b.model.act(obs, generator=torch.Generator().manual_seed(5))
    for x, y in zip(sto_a, sto_b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(sto_a.p, det_a.p)
    assert torch.equal(a.sample_generator.get_state(), b.sample_generator.get_state())
    # the checkpoint alone rebuilds the policy (what a ROS policy node does)
    policy = HybridActorCritic.from_architecture(state["architecture"])
    policy.load_state_dict(state["model"])
    for x, y in zip(det_a, policy.act(obs, deterministic=True), strict=True):
        np.testing.assert_array_equal(x, y)

    # resume == uninterrupted
    rows_a = [a.train_epoch() for _ in range(2)]
    rows_b = [b.train_epoch() for _ in range(2)]
    assert_rows_equal(rows_a, rows_b)
    assert rows_b[-1]["epoch"] == 4
    assert_states_equal(model_state(a), model_state(b))
    opt_a, opt_b = a.optimizer.state_dict()["state"], b.optimizer.state_dict()["state"]
    assert opt_a.keys() == opt_b.keys()
    for i in opt_a:
        for name in opt_a[i]:
            assert torch.equal(torch.as_tensor(opt_a[i][name]), torch.as_tensor(opt_b[i][name]))
    # and the sampling generators stayed in step
    k_a, p_a = a.act(a.obs, deterministic=False)
    k_b, p_b = b.act(b.obs, deterministic=False)
    np.testing.assert_array_equal(k_a, k_b)
    np.testing.assert_array_equal(p_a, p_b)


# ------------------------------------------------------------------------------ bootstrap wiring
def test_rollout_next_values_bootstrap_truncation_from_final_obs():
    """V(s_{t+1}) is the next row's value; a truncated step bootstraps from its final obs;
    the last row from the value of the observation after the rollout."""
    algo = CHPO(tiny("moving"))
    env_step = algo.env.step
    finals = {}
    calls = {"t": 0}

    def step(k, p, truncate=None):
        t = calls["t"]
        calls["t"] += 1
        truncate = np.array([t == 5, t == 20])  # env 0 truncated at t=5, env 1 at t=20
        out = env_step(k, p, truncate=truncate)
        finals[t] = out.info["final_obs"].copy()
        return out

    algo.env.step = step
    collect(algo)
    buf = algo.buffer
    for t, i in ((5, 0), (20, 1)):
        if buf.terminated[t, i]:
            pytest.skip("the env terminated on the step chosen for truncation")
        assert buf.episode_end[t, i]
        # The same batch as record_step's (every env truncated on step t), so the same floats.
        cut = np.flatnonzero(buf.episode_end[t] & ~buf.terminated[t])
        v_r, v_c = algo.model.values(finals[t][cut])
        j = int(np.flatnonzero(cut == i)[0])
        assert buf.next_values_reward[t, i] == v_r[j]
        np.testing.assert_array_equal(buf.next_values_costs[t, i], v_c[j])
        # the final obs is not the reset obs that the next row holds
        assert buf.next_values_reward[t, i] != buf.values_reward[t + 1, i]
    cont = ~buf.episode_end[:-1]  # copies of the next row's values: exact
    np.testing.assert_array_equal(buf.next_values_reward[:-1][cont], buf.values_reward[1:][cont])
    np.testing.assert_array_equal(buf.next_values_costs[:-1][cont], buf.values_costs[1:][cont])
    last_r, last_c = algo.model.values(algo.obs)  # finish_rollout's own call: same batch
    keep = ~buf.episode_end[-1]
    np.testing.assert_array_equal(buf.next_values_reward[-1][keep], last_r[keep])


# ---------------------------------------------------------------------------------- losses
def test_clipped_surrogate_by_hand():
    # clip 0.2; rho = 1.5: A = +1 -> min(1.5, 1.2) = 1.2; A = -1 -> min(-1.5, -1.2) = -1.5
    #           rho = 0.5: A = +1 -> min(0.5, 0.8) = 0.5; A = -1 -> min(-0.5, -0.8) = -0.8
    log_ratio = torch.log(torch.tensor([1.5, 1.5, 0.5, 0.5], dtype=torch.float64))
    adv = torch.tensor([1.0, -1.0, 1.0, -1.0], dtype=torch.float64)
    for i, expected in enumerate([-1.2, 1.5, -0.5, 0.8]):
        got = clipped_surrogate_loss(log_ratio[i:i + 1], adv[i:i + 1], 0.2).item()
        assert got == pytest.approx(expected, abs=1e-12)
    assert clipped_surrogate_loss(log_ratio, adv, 0.2).item() == pytest.approx(
        (-1.2 + 1.5 - 0.5 + 0.8) / 4)
    # no gradient through the clipped side (rho = 1.5 > 1.2 with A > 0)
    lr = torch.log(torch.tensor([1.5])).requires_grad_()
    clipped_surrogate_loss(lr, torch.tensor([1.0]), 0.2).backward()
    assert lr.grad.item() == 0.0
    assert clip_fraction(log_ratio, 0.2).item() == 1.0
    assert clip_fraction(torch.zeros(3), 0.2).item() == 0.0


def test_small_losses():
    assert value_loss(torch.tensor([1.0, 3.0]), torch.tensor([0.0, 1.0])).item() == 1.25
    x = normalize(torch.tensor([1.0, 2.0, 3.0, 10.0]))
    assert abs(x.mean().item()) < 1e-6 and x.std().item() == pytest.approx(1.0, abs=1e-6)
    assert normalize(torch.tensor([5.0])).item() == 0.0
    assert approx_kl(torch.zeros(4)).item() == 0.0
    assert approx_kl(torch.tensor([0.3, -0.4])).item() > 0.0

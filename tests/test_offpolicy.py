"""The off-policy baselines (PADDPG-Lag, PDQN-Rco) and what they share (replay, offpolicy)."""

from __future__ import annotations

import csv
import dataclasses
import json
import math

import numpy as np
import pytest
import torch

from chpo_core.algos import ALGORITHMS, load_actor, make_algorithm
from chpo_core.algos.offpolicy import linear_schedule
from chpo_core.algos.paddpg_lag import PADDPGLag, actor_loss, td_target
from chpo_core.algos.pdqn_rco import PDQNRco, param_objective, rcpo_target
from chpo_core.checkpoint import load_checkpoint
from chpo_core.cli import main
from chpo_core.config import LAGRANGIAN_ALGOS, TrainConfig
from chpo_core.losses import invert_gradients, mix_monte_carlo
from chpo_core.networks import polyak_update
from chpo_core.replay import ReplayBuffer
from chpo_core.training import TIME_COLUMNS, train

OFF_POLICY = ("paddpg-lag", "pdqn-rco")
# Every algorithm once with its defaults and once with its options flipped.
VARIANTS = [("paddpg-lag", {}), ("paddpg-lag", {"paddpg_twin_critic": False, "huber_loss": True}),
            ("pdqn-rco", {}),
            ("pdqn-rco", {"pdqn_multipass": False, "pdqn_double_q": False, "huber_loss": True})]


def tiny(algo: str, task: str = "moving", **overrides) -> TrainConfig:
    kwargs: dict = {"task": task, "algo": algo, "num_envs": 2, "rollout_steps": 16,
                    "total_steps": 64, "learning_starts": 16, "replay_batch_size": 16,
                    "replay_size": 50, "epsilon_steps": 48, "updates_per_step": 0.25,
                    "torch_threads": 1,
                    "eval_episodes": 2, "checkpoint_every": 2}
    kwargs.update(overrides)
    return TrainConfig(**kwargs)


def read_rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# -- registry and config -------------------------------------------------------------------------
def test_registered_as_lagrangian_algorithms():
    assert ALGORITHMS["paddpg-lag"] is PADDPGLag and ALGORITHMS["pdqn-rco"] is PDQNRco
    assert set(OFF_POLICY) <= set(LAGRANGIAN_ALGOS)
    for algo in OFF_POLICY:
        resolved = TrainConfig(task="moving", algo=algo).resolved()
        assert resolved.total_steps is not None and resolved.total_steps < 2_000_000


@pytest.mark.parametrize(("field", "value"), [("tau", 0.0), ("tau", 1.5), ("epsilon_end", 1.2),
                                            ("updates_per_step", 0.0), ("replay_size", 0),
                                            ("learning_starts", -1), ("noise_sigma_end", -0.1),
                                            ("rco_lagrange_lr", 0.0), ("actor_lr", math.inf),
                                            ("mc_beta", -0.1), ("mc_beta", 1.5),
                                            ("n_step", 0), ("greedy_fraction", 1.0),
                                            ("greedy_fraction", -0.5),
                                            ("pdqn_advantage_alpha", 1.0),
                                            ("pdqn_advantage_alpha", -0.1)])
def test_bad_offpolicy_values_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        TrainConfig(algo="paddpg-lag", **{field: value})


# -- tiny runs on every task ---------------------------------------------------------------------
@pytest.mark.parametrize("task", ["moving", "sliding", "hardmove", "parking"])
@pytest.mark.parametrize("algo", OFF_POLICY)
def test_tiny_run_every_task(tmp_path, algo, task):
    result = train(tiny(algo, task), tmp_path, progress=False, tensorboard=False)
    rows = read_rows(tmp_path / "progress.csv")
    assert len(rows) == 2 and rows[-1]["global_step"] == "64"
    row = rows[-1]
    assert row["switch/branch"] == "lagrangian" and row["switch/ca_ratio"] == "nan"
    for key in ("charts/episodic_return", "charts/episodic_cost", "charts/success_rate",
                "switch/cost_estimate", "switch/cost_limit", "lagrange/multiplier",
                "losses/value_reward", "time/rollout_s", "time/update_s"):
        assert key in row, key
    assert float(row["lagrange/multiplier"]) >= 0.0
    assert float(row["charts/updates"]) == (64 - 16) * 0.25
    summary = json.loads((tmp_path / "eval.json").read_text())
    assert summary["episodes"] == 2 and summary["algo"] == algo
    assert result["eval"]["reward_mean"] == summary["reward_mean"]
    state = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert state["counters"]["epoch"] == 2 and state["replay"]["size"] == 50


# -- checkpoints -----------------------------------------------------------------------------------
@pytest.mark.parametrize(("algo", "options"), VARIANTS)
def test_saved_actor_acts_identically(tmp_path, algo, options):
    train(tiny(algo, **options), tmp_path, progress=False, tensorboard=False,
          evaluate_at_end=False)
    state = load_checkpoint(tmp_path / "checkpoint.pt")
    algo_obj = make_algorithm(TrainConfig.from_dict(state["config"]))
    algo_obj.load_state_dict(state)
    loaded = load_actor(state)
    obs = np.random.default_rng(0).uniform(algo_obj.task.spec.obs_low,
                                           algo_obj.task.spec.obs_high,
                                           (64, algo_obj.task.spec.obs_dim)).astype(np.float32)
    for deterministic in (True, False):
        a = algo_obj.actor.act(obs, deterministic, torch.Generator().manual_seed(4))
        b = loaded.act(obs, deterministic, torch.Generator().manual_seed(4))
        np.testing.assert_array_equal(a.k, b.k)
        np.testing.assert_array_equal(a.p, b.p)
        assert np.all(np.abs(a.p) <= 1.0)
    # chpo eval works on the run folder through load_actor.
    assert main(["eval", "--run", str(tmp_path), "--episodes", "2", "--json",
                 str(tmp_path / "held.json")]) == 0
    assert json.loads((tmp_path / "held.json").read_text())["algo"] == algo


@pytest.mark.parametrize(("algo", "options"), VARIANTS)
def test_resume_equals_uninterrupted_run(tmp_path, algo, options):
    config = tiny(algo, "hardmove", total_steps=192, rollout_steps=16, seed=3,  # 6 epochs
                  **options)
    train(config, tmp_path / "full", progress=False, tensorboard=False)
    train(config, tmp_path / "cut", progress=False, tensorboard=False, max_epochs=4,
          evaluate_at_end=False)
    assert load_checkpoint(tmp_path / "cut" / "checkpoint.pt")["counters"]["epoch"] == 4
    train(None, tmp_path / "cut", resume=True, progress=False, tensorboard=False)
    full = read_rows(tmp_path / "full" / "progress.csv")
    cut = read_rows(tmp_path / "cut" / "progress.csv")
    assert len(full) == len(cut) == 6
    for a, b in zip(full, cut, strict=True):
        assert {k: v for k, v in a.items() if k not in TIME_COLUMNS} == {
            k: v for k, v in b.items() if k not in TIME_COLUMNS}
    s_full = load_checkpoint(tmp_path / "full" / "checkpoint.pt")
    s_cut = load_checkpoint(tmp_path / "cut" / "checkpoint.pt")
    for net, weights in s_full["networks"].items():
        for name, value in weights.items():
            assert torch.equal(value, s_cut["networks"][net][name]), (net, name)
    for name in ("obs", "action", "reward", "next_obs", "mc_reward", "mc_cost"):
        torch.testing.assert_close(s_full["replay"][name], s_cut["replay"][name], rtol=0,
                                   atol=0, equal_nan=True)
    assert s_full["multiplier"] == s_cut["multiplier"]
    assert json.loads((tmp_path / "full" / "eval.json").read_text())["reward_mean"] == \
        json.loads((tmp_path / "cut" / "eval.json").read_text())["reward_mean"]


# -- transitions ---------------------------------------------------------------------------------
def train_epoch_recording_steps(algo) -> list:
    """Run one training epoch of ``algo`` and return every ``env.step`` output it made."""
    steps = []
    step_env = algo.env.step

    def recording_step(k, p, truncate=None):
        out = step_env(k, p, truncate=truncate)
        steps.append(out)
        return out

    algo.env.step = recording_step
    algo.train_epoch()
    return steps


@pytest.mark.parametrize("algo", OFF_POLICY)
def test_replay_stores_final_obs_and_termination(algo):
    algo_obj = make_algorithm(tiny(algo, "hardmove", rollout_steps=40, replay_size=80,
                                   learning_starts=1000))
    steps = train_epoch_recording_steps(algo_obj)
    replay = algo_obj.replay
    final_obs = np.concatenate([s.info["final_obs"] for s in steps])
    terminated = np.concatenate([s.terminated for s in steps])
    assert terminated.any()  # HardMove episodes last at most 25 steps
    np.testing.assert_array_equal(replay.next_obs, final_obs)
    np.testing.assert_array_equal(replay.terminated, terminated.astype(np.float32))
    np.testing.assert_array_equal(replay.reward, np.concatenate([s.reward for s in steps])
                                  .astype(np.float32))
    # Where an episode ended, the stored next state is its last one, not the reset obs.
    ended = np.flatnonzero(terminated)
    next_rows = np.concatenate([s.obs for s in steps])
    assert not np.array_equal(replay.next_obs[ended], next_rows[ended])


def test_replay_ring_sample_and_round_trip():
    buf = ReplayBuffer(5, obs_dim=2, action_dim=1, num_costs=1)
    for t in range(4):  # 8 rows into 5 slots: the oldest 3 are overwritten
        obs = np.full((2, 2), t, dtype=np.float32)
        buf.add(obs, np.array([t, t]), np.zeros((2, 1)), np.array([t, t]), np.zeros((2, 1)),
                obs + 1, np.array([False, True]))
    assert len(buf) == 5 and buf.pos == 3
    assert sorted(buf.reward.tolist()) == [1.0, 2.0, 2.0, 3.0, 3.0]
    other = ReplayBuffer(5, obs_dim=2, action_dim=1, num_costs=1)
    other.load_state_dict(buf.state_dict())
    a = buf.sample(7, np.random.default_rng(1))
    b = other.sample(7, np.random.default_rng(1))
    for x, y in zip(a, b, strict=True):  # the Monte-Carlo returns are NaN (not finished)
        torch.testing.assert_close(x, y, rtol=0, atol=0, equal_nan=True)
    assert a.k.dtype == torch.int64 and a.obs.shape == (7, 2) and a.cost.shape == (7, 1)


def test_monte_carlo_returns_filled_when_an_episode_terminates():
    # 2 envs; env 0's episode terminates after 3 steps, env 1's runs on (still unknown).
    buf = ReplayBuffer(10, obs_dim=1, action_dim=1, num_costs=1)
    rewards = [(1.0, 5.0), (2.0, 6.0), (3.0, 7.0)]
    costs = [(0.0, 1.0), (1.0, 1.0), (0.0, 1.0)]
    for t, (r, c) in enumerate(zip(rewards, costs, strict=True)):
        buf.add(np.zeros((2, 1)), np.zeros(2), np.zeros((2, 1)), np.array(r),
                np.array(c)[:, None], np.zeros((2, 1)), np.array([t == 2, False]))
    buf.finish_episodes(np.array([0]), np.array([3]), gamma=0.5)
    # env 0: G_2 = 3, G_1 = 2 + 0.5 * 3, G_0 = 1 + 0.5 * 3.5; costs 0, 1, 0.5.
    np.testing.assert_allclose(buf.mc_reward[[0, 2, 4]], [2.75, 3.5, 3.0])
    np.testing.assert_allclose(buf.mc_cost[[0, 2, 4], 0], [0.5, 1.0, 0.0])
    assert np.isnan(buf.mc_reward[[1, 3, 5]]).all() and np.isnan(buf.mc_cost[[1, 3, 5]]).all()
    # A new episode overwriting the ring clears the old returns of the rows it takes.
    for _ in range(3):
        buf.add(np.zeros((2, 1)), np.zeros(2), np.zeros((2, 1)), np.ones(2), np.zeros((2, 1)),
                np.zeros((2, 1)), np.zeros(2, dtype=bool))
    assert buf.pos == 2 and np.isnan(buf.mc_reward[[0, 1]]).all()
    np.testing.assert_allclose(buf.mc_reward[[2, 4]], [3.5, 3.0])


def test_training_fills_the_monte_carlo_returns_of_terminated_episodes():
    algo = make_algorithm(tiny("pdqn-rco", "hardmove", num_envs=4, rollout_steps=60,
                               replay_size=1000, learning_starts=10**6, mc_beta=0.3))
    steps = train_epoch_recording_steps(algo)
    reward = np.stack([s.reward for s in steps])  # (T, N)
    ended = np.stack([s.terminated for s in steps])
    expected = np.full(reward.shape, np.nan)
    for i in range(reward.shape[1]):
        g = None
        for t in reversed(range(len(reward))):
            g = 0.0 if ended[t, i] else g
            if g is not None:
                g = reward[t, i] + algo.config.gamma * g
                expected[t, i] = g
    assert np.isnan(expected).any() and np.isfinite(expected).any()
    np.testing.assert_allclose(algo.replay.mc_reward[:reward.size].reshape(reward.shape),
                               expected, rtol=1e-5, atol=1e-6)


def test_n_step_sums_follow_each_env_and_stop_at_episode_ends():
    # 2 envs, 4 steps; env 0's episode ends (terminated) at step 1, env 1's runs on.
    buf = ReplayBuffer(8, obs_dim=1, action_dim=1, num_costs=1)
    for t in range(4):
        obs = np.array([[10.0 * t], [10.0 * t + 1]], dtype=np.float32)
        buf.add(obs, np.zeros(2), np.zeros((2, 1)), np.array([t + 1.0, 10.0 * (t + 1)]),
                np.array([[1.0], [0.0]]), obs + 100, np.array([t == 1, False]))
    rows = np.array([0, 2, 1, 3, 5, 7])  # env 0 at t 0, 1; env 1 at t 0, 1, 2, 3

    class Fixed:
        def integers(self, low, high, size):
            return rows

    batch = buf.sample(6, Fixed(), n_step=3, gamma=0.5)  # type: ignore[arg-type]
    np.testing.assert_allclose(batch.reward, [1 + 0.5 * 2, 2, 10 + 10 + 7.5, 20 + 15 + 10,
                                              30 + 20, 40])
    np.testing.assert_allclose(batch.cost[:, 0], [1.5, 1, 0, 0, 0, 0])
    np.testing.assert_allclose(batch.steps, [2, 1, 3, 3, 2, 1])
    np.testing.assert_allclose(batch.next_obs[:, 0], [110, 110, 121, 131, 131, 131])
    np.testing.assert_allclose(batch.terminated, [1, 1, 0, 0, 0, 0])
    one = buf.sample(6, Fixed())  # type: ignore[arg-type]
    np.testing.assert_allclose(one.reward, buf.reward[rows])
    np.testing.assert_allclose(one.steps, np.ones(6))
    with pytest.raises(ValueError, match="gamma"):
        buf.sample(6, Fixed(), n_step=3)  # type: ignore[arg-type]


def test_mixed_target_uses_the_monte_carlo_return_where_known():
    td = torch.tensor([1.0, 2.0, 3.0])
    mc = torch.tensor([3.0, float("nan"), -1.0])
    torch.testing.assert_close(mix_monte_carlo(td, mc, 0.25),
                               torch.tensor([1.5, 2.0, 2.0]))
    assert torch.equal(mix_monte_carlo(td, mc, 0.0), td)


# -- the pieces, hand-computed -------------------------------------------------------------------
def test_inverting_gradients_scale_and_flip_at_the_bounds():
    p = torch.tensor([0.5, 0.5, 1.0, -1.0, 1.5, -1.5, 0.0])
    grad = torch.tensor([2.0, -2.0, 1.0, -1.0, 2.0, -2.0, 1.0])
    out = invert_gradients(grad, p)  # bounds [-1, 1], range 2
    expected = torch.tensor([
        2.0 * (1.0 - 0.5) / 2,    # increasing p: scaled by (p_max - p) / range = 0.25
        -2.0 * (0.5 + 1.0) / 2,   # decreasing p: scaled by (p - p_min) / range = 0.75
        0.0,                      # at p_max, a push up vanishes
        0.0,                      # at p_min, a push down vanishes
        2.0 * (1.0 - 1.5) / 2,    # beyond p_max: the push up flips to -0.5 (back inside)
        -2.0 * (-1.5 + 1.0) / 2,  # beyond p_min: the push down flips to +0.5
        0.5,                      # the middle: half the gradient
    ])
    torch.testing.assert_close(out, expected)
    # Other bounds: [0, 4], p = 3, push up 1 -> (4 - 3) / 4.
    torch.testing.assert_close(invert_gradients(torch.tensor([1.0]), torch.tensor([3.0]), 0.0,
                                                4.0), torch.tensor([0.25]))


def test_rcpo_target_uses_the_penalised_reward():
    reward = torch.tensor([1.0, 1.0, 0.5])
    cost = torch.tensor([[2.0], [2.0], [0.0]])
    lam = torch.tensor([0.5])
    next_q = torch.tensor([3.0, 3.0, -1.0])
    terminated = torch.tensor([0.0, 1.0, 0.0])
    y = rcpo_target(reward, cost, lam, next_q, terminated, gamma=0.9)
    # 1 - 0.5 * 2 + 0.9 * 3 = 2.7; terminal: 1 - 1 = 0; 0.5 - 0 + 0.9 * (-1) = -0.4.
    torch.testing.assert_close(y, torch.tensor([2.7, 0.0, -0.4]))
    two = rcpo_target(torch.tensor([1.0]), torch.tensor([[1.0, 2.0]]), torch.tensor([0.25, 0.5]),
                      torch.tensor([0.0]), torch.tensor([0.0]), 0.99)
    torch.testing.assert_close(two, torch.tensor([1.0 - 0.25 - 1.0]))
    torch.testing.assert_close(param_objective(torch.tensor([[1.0, 2.0], [3.0, -4.0]])),
                               torch.tensor(1.0))  # (3 + (-1)) / 2


def test_paddpg_actor_loss_weighs_the_cost_critic_by_lambda():
    q_r = torch.tensor([1.0, 3.0])
    q_c = torch.tensor([[2.0], [0.0]])
    # lambda 1: ((-1 + 2) / 2 + (-3 + 0) / 2) / 2 = -0.5
    torch.testing.assert_close(actor_loss(q_r, q_c, torch.tensor([1.0])), torch.tensor(-0.5))
    # lambda 0: -mean Q_r
    torch.testing.assert_close(actor_loss(q_r, q_c, torch.tensor([0.0])), torch.tensor(-2.0))
    # lambda 3: ((-1 + 6) / 4 + (-3) / 4) / 2 = 0.25
    torch.testing.assert_close(actor_loss(q_r, q_c, torch.tensor([3.0])), torch.tensor(0.25))
    torch.testing.assert_close(
        td_target(torch.tensor([1.0, 1.0]), torch.tensor([2.0, 2.0]), torch.tensor([0.0, 1.0]),
                  0.5), torch.tensor([2.0, 1.0]))


def filled(algo: str, lam: float, **overrides):
    algo_obj = make_algorithm(tiny(algo, "hardmove", learning_starts=10_000, rollout_steps=32,
                                   **overrides))
    algo_obj.train_epoch()  # fills the replay buffer, no update yet
    assert algo_obj.updates == 0
    algo_obj.multiplier.lam[:] = lam
    return algo_obj, algo_obj.replay.sample(16, np.random.default_rng(0))


@pytest.mark.parametrize("lam", [0.0, 2.0])
def test_paddpg_update_uses_the_current_multiplier(lam):
    algo, batch = filled("paddpg-lag", lam)
    for group in algo.critic_optimizer.param_groups:
        group["lr"] = 0.0  # the critics' step changes nothing: the actor sees these critics
    a = algo.model(batch.obs).detach()
    with torch.no_grad():
        q_r = algo.critic_reward(batch.obs, a).squeeze(-1)
        q_c = algo.critic_costs(batch.obs, a)[:, 0]
    logged = algo.update(batch)["losses/actor"]
    assert logged == pytest.approx(float(((-q_r + lam * q_c) / (1.0 + lam)).mean()), rel=1e-5)


def pdqn_td_target(algo, batch, lam: float) -> torch.Tensor:
    """P-DQN's target by hand: penalised reward + gamma * max_k Q'(s', k, x'(s'))."""
    target = algo.model_target
    next_x = target.params(batch.next_obs).clamp(-1, 1)
    next_q = target.q_values(batch.next_obs, next_x).max(dim=1).values
    return (batch.reward - lam * batch.cost[:, 0]
            + algo.config.gamma * (1 - batch.terminated) * next_q)


def test_pdqn_update_uses_the_current_multiplier():
    algo, batch = filled("pdqn-rco", 0.75, mc_beta=0.0)
    with torch.no_grad():
        y = pdqn_td_target(algo, batch, 0.75)
        q = algo.model.q_values(batch.obs, batch.action).gather(1, batch.k[:, None]).squeeze(1)
    losses = algo.update(batch)
    assert losses["losses/value_reward"] == pytest.approx(float(((q - y) ** 2).mean()), rel=1e-5)
    assert losses["losses/penalised_reward_mean"] == pytest.approx(
        float((batch.reward - 0.75 * batch.cost[:, 0]).mean()), rel=1e-5)


def test_pdqn_target_mixes_the_penalised_monte_carlo_return():
    algo, batch = filled("pdqn-rco", 0.75, mc_beta=0.4)
    known = torch.isfinite(batch.mc_reward)
    assert known.any() and not known.all()  # episodes finished and one still running
    with torch.no_grad():
        y = pdqn_td_target(algo, batch, 0.75)
        g = batch.mc_reward - 0.75 * batch.mc_cost[:, 0]
        y = torch.where(known, 0.6 * y + 0.4 * g, y)
        q = algo.model.q_values(batch.obs, batch.action).gather(1, batch.k[:, None]).squeeze(1)
    loss = algo.update(batch)["losses/value_reward"]
    assert loss == pytest.approx(float(((q - y) ** 2).mean()), rel=1e-5)


def test_pdqn_advantage_learning_subtracts_the_target_networks_action_gap():
    algo, batch = filled("pdqn-rco", 0.75, mc_beta=0.0, pdqn_double_q=False,
                         pdqn_advantage_alpha=0.9)
    with torch.no_grad():  # make the target differ from the online networks
        for p in algo.model_target.parameters():
            p.add_(0.1 * torch.randn_like(p))
        target = algo.model_target
        value = target.q_values(batch.obs, target.params(batch.obs).clamp(-1, 1)).max(dim=1)
        taken = target.q_values(batch.obs, batch.action).gather(1, batch.k[:, None]).squeeze(1)
        gap = value.values - taken
        y = pdqn_td_target(algo, batch, 0.75) - 0.9 * gap
        q = algo.model.q_values(batch.obs, batch.action).gather(1, batch.k[:, None]).squeeze(1)
    assert (gap.abs() > 1e-4).any()  # the term is not trivially zero here
    loss = algo.update(batch)["losses/value_reward"]
    assert loss == pytest.approx(float(((q - y) ** 2).mean()), rel=1e-5)


def test_paddpg_critic_targets_mix_the_monte_carlo_returns():
    algo, batch = filled("paddpg-lag", 0.0, mc_beta=0.4)
    known = torch.isfinite(batch.mc_reward)
    assert known.any() and not known.all()
    with torch.no_grad():
        next_a = algo.model_target(batch.next_obs).clamp(-1, 1)
        next_q = torch.minimum(algo.critic_reward_target(batch.next_obs, next_a),
                               algo.critic_reward2_target(batch.next_obs, next_a)).squeeze(-1)
        next_c = algo.critic_costs_target(batch.next_obs, next_a)[:, 0]
        live = algo.config.gamma * (1 - batch.terminated)
        y_r = torch.where(known, 0.6 * (batch.reward + live * next_q) + 0.4 * batch.mc_reward,
                          batch.reward + live * next_q)
        y_c = torch.where(known, 0.6 * (batch.cost[:, 0] + live * next_c)
                          + 0.4 * batch.mc_cost[:, 0], batch.cost[:, 0] + live * next_c)
        q_r = algo.critic_reward(batch.obs, batch.action).squeeze(-1)
        q_c = algo.critic_costs(batch.obs, batch.action)[:, 0]
    losses = algo.update(batch)
    assert losses["losses/value_reward"] == pytest.approx(float(((q_r - y_r) ** 2).mean()),
                                                          rel=1e-5)
    assert losses["losses/value_cost"] == pytest.approx(float(((q_c - y_c) ** 2).mean()),
                                                        rel=1e-5)


def test_pdqn_rco_multiplier_has_its_own_learning_rate():
    algo = make_algorithm(tiny("pdqn-rco", rco_lagrange_lr=0.002, lagrange_lr=0.5))
    assert algo.multiplier.lr == 0.002
    assert make_algorithm(tiny("paddpg-lag", lagrange_lr=0.5)).multiplier.lr == 0.5


def test_schedules_and_polyak():
    assert linear_schedule(1.0, 0.1, 100, 0) == 1.0
    assert linear_schedule(1.0, 0.1, 100, 50) == pytest.approx(0.55)
    assert linear_schedule(1.0, 0.1, 100, 100) == 0.1
    assert linear_schedule(1.0, 0.1, 100, 10**6) == 0.1
    a, b = torch.nn.Linear(2, 1), torch.nn.Linear(2, 1)
    with torch.no_grad():
        a.weight.fill_(1.0), a.bias.fill_(1.0), b.weight.fill_(0.0), b.bias.fill_(0.0)
    polyak_update(b, a, 0.25)
    assert torch.all(b.weight == 0.25) and torch.all(b.bias == 0.25)


@pytest.mark.parametrize("algo", OFF_POLICY)
def test_exploration_follows_the_schedule(algo):
    config = tiny(algo, epsilon_start=1.0, epsilon_end=0.0, epsilon_steps=100)
    algo_obj = make_algorithm(config)
    obs = algo_obj.obs
    algo_obj.explore_rng = np.random.default_rng(0)
    many = np.repeat(obs[:1], 2000, axis=0)
    k, p, _ = algo_obj.explore(many, epsilon=1.0, sigma=0.0)
    counts = np.bincount(k, minlength=algo_obj.task.spec.num_discrete) / len(k)
    assert np.all(np.abs(counts - 1 / len(counts)) < 0.05)  # uniform discrete choice
    assert p.min() < -0.9 and p.max() > 0.9  # uniform parameters
    k0, p0, _ = algo_obj.explore(many, epsilon=0.0, sigma=0.0)
    greedy = algo_obj.actor.act(many)  # the same network on the same batch: the same floats
    assert np.array_equal(k0, greedy.k) and np.array_equal(p0, greedy.p)  # greedy, no noise
    _, p1, _ = algo_obj.explore(many, epsilon=0.0, sigma=0.1)
    assert 0.07 < float(np.std(p1[:, 0])) < 0.13
    assert algo_obj.epsilon() == 1.0
    algo_obj.global_step = 50
    assert algo_obj.epsilon() == pytest.approx(0.5)
    assert algo_obj.noise_sigma() == pytest.approx(
        0.5 * (config.noise_sigma_start + config.noise_sigma_end))
    assert dataclasses.asdict(config)["epsilon_steps"] == 100


@pytest.mark.parametrize("algo", OFF_POLICY)
def test_greedy_envs_act_greedily_and_drive_the_multiplier(algo):
    # Epsilon stays 1: every env but the greedy ones acts uniformly at random.
    config = tiny(algo, "hardmove", num_envs=4, rollout_steps=40, greedy_fraction=0.5,
                  epsilon_start=1.0, epsilon_end=1.0, learning_starts=10**6, replay_size=1000)
    algo_obj = make_algorithm(config)
    assert algo_obj.num_greedy_envs() == 2
    seen = []
    explore = algo_obj.explore

    def recording_explore(obs, epsilon, sigma):
        out = explore(obs, epsilon, sigma)
        # the acting policy on explore's own batch (another batch size could round otherwise)
        seen.append((epsilon, sigma, out, algo_obj.actor.act(obs)))
        return out

    algo_obj.explore = recording_explore  # type: ignore[method-assign]
    ended_envs = []
    step_env = algo_obj.env.step

    def recording_step(k, p, truncate=None):
        out = step_env(k, p, truncate=truncate)
        ended_envs.extend(np.flatnonzero(out.info["done"]).tolist())
        return out

    algo_obj.env.step = recording_step  # type: ignore[method-assign]
    row = algo_obj.train_epoch()
    for epsilon, sigma, (k, p, _), greedy in seen:
        np.testing.assert_array_equal(epsilon, [0, 0, 1, 1])
        np.testing.assert_array_equal(sigma, [0, 0, sigma[2], sigma[3]])
        np.testing.assert_array_equal(k[:2], greedy.k[:2])
        np.testing.assert_array_equal(p[:2], greedy.p[:2])  # sigma 0 adds an exact zero
    greedy_count = sum(e < 2 for e in ended_envs)
    assert 0 < greedy_count < len(ended_envs)
    assert row["charts/greedy_episodes"] == greedy_count
    assert row["charts/episodes"] == len(ended_envs)
    # The multiplier's estimate saw the greedy envs' episodes only.
    assert row["switch/estimate_episodes"] == min(greedy_count, config.cost_window)
    assert len(algo_obj.cost_estimator.epoch) == greedy_count


def test_pdqn_multipass_q_sees_only_the_parameters_of_its_action():
    algo_obj = make_algorithm(tiny("pdqn-rco", pdqn_multipass=True))
    model, mask = algo_obj.model, algo_obj.task.spec.param_mask  # Moving: k0 a, k1 omega
    obs = torch.as_tensor(np.random.default_rng(0).normal(size=(8, algo_obj.task.spec.obs_dim)),
                          dtype=torch.float32)
    x = torch.rand(8, 2) * 2 - 1
    q = model.q_values(obs, x)
    for j in range(2):
        moved = x.clone()
        moved[:, j] = -moved[:, j]
        changed = (model.q_values(obs, moved) - q).abs().amax(dim=0) > 0
        assert changed.tolist() == mask[:, j].tolist()


@pytest.mark.parametrize("task", ["hardmove", "moving"])
@pytest.mark.parametrize("multipass", [True, False])
def test_pdqn_q_taken_is_the_stored_actions_output_and_its_gradient(task, multipass):
    """The TD loss's one-pass ``q_taken`` against every pass and a gather (the former form):
    the same values and Q-network gradients, to float32 rounding (rel 1e-5, abs 1e-6; the
    two forms multiply matrices of different row counts)."""
    algo_obj = make_algorithm(tiny("pdqn-rco", task, pdqn_multipass=multipass))
    model, spec = algo_obj.model, algo_obj.task.spec
    rng = np.random.default_rng(3)
    obs = torch.as_tensor(rng.normal(size=(64, spec.obs_dim)), dtype=torch.float32)
    x = torch.as_tensor(rng.uniform(-1, 1, size=(64, spec.num_params)), dtype=torch.float32)
    k = torch.as_tensor(rng.integers(0, spec.num_discrete, 64))
    assert len(set(k.tolist())) == spec.num_discrete  # every action's pass is exercised

    def value_and_grads(q_of):
        model.q_net.zero_grad(set_to_none=True)
        q = q_of()
        (q ** 2).mean().backward()
        return q.detach(), [p.grad.clone() for p in model.q_net.parameters()]

    q_one, g_one = value_and_grads(lambda: model.q_taken(obs, x, k))
    q_all, g_all = value_and_grads(
        lambda: model.q_values(obs, x).gather(1, k[:, None]).squeeze(1))
    torch.testing.assert_close(q_one, q_all, rtol=1e-5, atol=1e-6)
    for a, b in zip(g_one, g_all, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    assert any(float(g.abs().max()) > 0 for g in g_one)


def test_pdqn_double_q_target_takes_the_online_argmax_and_the_target_value():
    algo_obj = make_algorithm(tiny("pdqn-rco", pdqn_double_q=True, pdqn_multipass=False,
                                   gamma=0.5))
    spec = algo_obj.task.spec
    with torch.no_grad():  # make the target differ from the online networks
        for p in algo_obj.model_target.parameters():
            p.add_(0.1 * torch.randn_like(p))
    algo_obj.q_optimizer = torch.optim.SGD(algo_obj.model.q_net.parameters(), lr=0.0)
    algo_obj.param_optimizer = torch.optim.SGD(algo_obj.model.param_net.parameters(), lr=0.0)
    rng = np.random.default_rng(1)
    n = 6
    obs = rng.normal(size=(n, spec.obs_dim)).astype(np.float32)
    next_obs = rng.normal(size=(n, spec.obs_dim)).astype(np.float32)
    buffer = ReplayBuffer(n, spec.obs_dim, algo_obj.action_dim, spec.num_costs)
    buffer.add(obs, np.zeros(n, dtype=np.int64), np.zeros((n, 2), np.float32),
               np.ones(n), np.zeros((n, 1)), next_obs, np.zeros(n))
    batch = buffer.sample(n, np.random.default_rng(0))
    with torch.no_grad():
        k_online = algo_obj.model.greedy(batch.next_obs)[0]
        x_target = algo_obj.model_target.params(batch.next_obs).clamp(-1, 1)
        value = algo_obj.model_target.q_values(batch.next_obs, x_target)
        expected = batch.reward + 0.5 * value.gather(1, k_online[:, None]).squeeze(1)
        q = algo_obj.model.q_values(batch.obs, batch.action).gather(1, batch.k[:, None])
    loss = algo_obj.update(batch)["losses/value_reward"]
    assert loss == pytest.approx(torch.nn.functional.mse_loss(q.squeeze(1), expected).item(),
                                 rel=1e-5)

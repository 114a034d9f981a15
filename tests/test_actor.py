"""The actors of chpo_core.actor: the torch one is ``model.act`` bit for bit; the numpy one
(``rollout_actor="numpy"``) is the torch policy's distribution in numpy.

The numpy actor's floats are not torch's (another matmul), so its tests compare within
float32 rounding, check the sampled frequencies against the probabilities, and show that a
headless run with it is reproducible and resumes bit for bit (the ROS equivalence with it is
in ``tests/ros/test_ros_training.py``).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_chpo import assert_rows_equal, assert_states_equal, model_state, tiny

from chpo_core.actor import NumpyActor, TorchActor, sample_rng
from chpo_core.algos.chpo import CHPO
from chpo_core.config import TrainConfig
from chpo_core.policy import HybridActorCritic
from chpo_core.tasks import make_task


def sharp_model(task: str = "moving", seed: int = 0) -> HybridActorCritic:
    """A network whose logits and means are far from the initial near-uniform ones, and a
    normaliser that is not the identity."""
    torch.manual_seed(seed)
    spec = make_task(task).spec
    model = HybridActorCritic(spec.obs_dim, spec.num_discrete, spec.num_params, spec.num_costs,
                              spec.param_mask)
    with torch.no_grad():
        for w in model.net.weights:
            w.mul_(3.0)
        model.log_std.add_(torch.linspace(-0.5, 0.5, spec.num_params))
    model.normalizer.update(np.random.default_rng(seed).normal(0.3, 2.0, (64, spec.obs_dim)))
    return model


def observations(model: HybridActorCritic, n: int = 64, seed: int = 1) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(n, model.obs_dim)).astype(np.float32)


@pytest.mark.parametrize("task", ["moving", "hardmove"])
def test_torch_actor_is_bit_identical_to_model_act(task: str) -> None:
    """The policy node's inference path gives exactly ``HybridActorCritic.act``'s actions and
    log-probabilities and consumes the generator identically (batches of 1 and 4, sampled
    and deterministic, a trained-looking normaliser and log-std, after a weight swap)."""
    spec = make_task(task).spec
    rng = np.random.default_rng(0)

    def net(seed: int) -> HybridActorCritic:
        torch.manual_seed(seed)
        m = HybridActorCritic(spec.obs_dim, spec.num_discrete, spec.num_params,
                              spec.num_costs, spec.param_mask).eval()
        with torch.no_grad():
            m.normalizer.update(rng.standard_normal((64, spec.obs_dim)) * 3 + 1)
            m.log_std.add_(0.2 * seed)
        return m

    ref, fast_model = net(1), net(1)
    fast_model.load_state_dict(ref.state_dict())
    lean = TorchActor(fast_model)
    g_ref, g_lean = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    for it in range(120):
        if it == 60:  # a PolicyUpdate: same new weights in both, then refresh
            state = net(2).state_dict()
            ref.load_state_dict(state)
            fast_model.load_state_dict(state)
            lean.refresh()
        n = 1 if it % 2 else 4
        x = (rng.standard_normal((n, spec.obs_dim)) * 4).astype(np.float32)
        det = it % 5 == 0
        a = ref.act(x, deterministic=det, generator=g_ref)
        b = lean.act(x, deterministic=det, generator=g_lean)
        for name in ("k", "p", "log_prob_discrete", "log_prob_continuous"):
            want, got = getattr(a, name), getattr(b, name)
            assert got.dtype == want.dtype and np.array_equal(got, want), (it, name)


@pytest.mark.parametrize("task", ["moving", "parking"])
def test_model_act_is_the_training_forward(task: str) -> None:
    """``model.act``'s log-probabilities and values are the training forward's on the same
    batch, bit for bit (the first PPO ratio of an update is exactly 1)."""
    model = sharp_model(task)
    obs = observations(model)
    out = model.act(obs, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        dist, v_r, v_c = model(torch.from_numpy(obs))
        log_d, log_c = dist.log_prob(torch.from_numpy(out.k), torch.from_numpy(out.p))
    np.testing.assert_array_equal(out.log_prob_discrete, log_d.double().numpy())
    np.testing.assert_array_equal(out.log_prob_continuous, log_c.double().numpy())
    np.testing.assert_array_equal(out.value_reward, v_r.double().numpy())
    np.testing.assert_array_equal(out.value_costs, v_c.double().numpy())
    np.testing.assert_array_equal(model.values(obs)[0], out.value_reward)


@pytest.mark.parametrize("task", ["moving", "parking"])
def test_forward_and_log_probs_match_the_torch_policy(task) -> None:
    model = sharp_model(task)
    obs = observations(model)
    actor = NumpyActor(model)
    log_pi, mean = actor.forward(obs)
    atol = 2e-5  # float32 rounding of two different matmuls (numpy's, torch's) over 6 layers
    with torch.no_grad():
        dist, _, _ = model(torch.from_numpy(obs))
        np.testing.assert_allclose(log_pi, dist.logits.double().numpy(), atol=atol)
        np.testing.assert_allclose(mean, dist.mean.numpy(), atol=2e-6)
        assert np.ptp(dist.probs.numpy(), axis=1).max() > 0.5  # the logits are not flat
        out = actor.act(obs, rng=sample_rng(0))
        log_d, log_c = dist.log_prob(torch.from_numpy(out.k), torch.from_numpy(out.p))
    assert out.k.dtype == np.int64 and out.p.dtype == np.float32
    assert out.log_prob_discrete.dtype == out.log_prob_continuous.dtype == np.float64
    np.testing.assert_allclose(out.log_prob_discrete, log_d.double().numpy(), atol=atol)
    np.testing.assert_allclose(out.log_prob_continuous, log_c.double().numpy(), atol=atol)
    mode = actor.act(obs, deterministic=True)
    # The two modes are argmaxes of those two sets of logits: they must agree wherever
    # torch's two largest logits are more than 2 * atol apart (a near tie may go either way).
    top2 = np.sort(dist.logits.numpy(), axis=1)[:, -2:]
    clear = top2[:, 1] - top2[:, 0] > 2 * atol
    assert clear.mean() > 0.9
    np.testing.assert_array_equal(mode.k[clear], dist.mode()[0].numpy()[clear])
    np.testing.assert_array_equal(mode.p, mean)  # the numpy actor's own forward, same batch


def test_normalised_input_is_torch_bit_for_bit() -> None:
    model = sharp_model()
    obs = observations(model) * 40  # some entries clip
    w = NumpyActor(model).weights
    x = ((obs - w.obs_mean) / w.obs_denom).clip(-w.clip, w.clip)
    with torch.no_grad():
        expected = model.normalizer(torch.from_numpy(obs)).numpy()
    assert (np.abs(expected) == w.clip).any()
    np.testing.assert_array_equal(x.astype(np.float32), expected)


def test_samples_follow_the_policy_distribution() -> None:
    model = sharp_model()
    actor = NumpyActor(model)
    one = observations(model, 1)
    n = 40_000
    out = actor.act(np.repeat(one, n, axis=0), rng=sample_rng(3))
    log_pi, mean = actor.forward(one)
    probs = np.exp(log_pi[0])
    freq = np.bincount(out.k, minlength=model.num_discrete) / n
    # within 4.5 standard errors per action (a wrong inverse CDF shifts one by far more)
    assert np.all(np.abs(freq - probs) <= 4.5 * np.sqrt(probs * (1 - probs) / n)), (freq, probs)
    std = model.log_std.exp().detach().numpy()
    z = (out.p - mean) / std
    np.testing.assert_allclose(z.mean(axis=0), 0.0, atol=4.5 / np.sqrt(n))
    np.testing.assert_allclose(z.std(axis=0), 1.0, atol=0.02)
    again = actor.act(np.repeat(one, n, axis=0), rng=sample_rng(3))
    np.testing.assert_array_equal(again.p, out.p)  # same seed, same draws
    other = actor.act(np.repeat(one, n, axis=0), rng=sample_rng(4))
    assert not np.array_equal(other.p, out.p)


def test_refresh_reads_new_weights() -> None:
    model = sharp_model()
    obs = observations(model, 4)
    actor = NumpyActor(model)
    before = actor.forward(obs)[1]
    with torch.no_grad():
        model.net.biases[0].add_(0.5)
    np.testing.assert_array_equal(actor.forward(obs)[1], before)  # a copy until refresh
    actor.refresh()
    assert not np.allclose(actor.forward(obs)[1], before)


def test_headless_rollouts_with_the_numpy_actor() -> None:
    cfg = tiny("hardmove", rollout_actor="numpy")
    a = CHPO(cfg)
    a.train_epoch()  # new weights and normaliser: the next rollout must act with them
    a.start_rollout()
    a.collect_rollout()
    buf = a.buffer
    obs = torch.from_numpy(buf.obs.reshape(-1, buf.obs.shape[-1]))
    with torch.no_grad():
        dist, _, _ = a.model(obs)
        log_d, log_c = dist.log_prob(torch.from_numpy(buf.k.reshape(-1)),
                                     torch.from_numpy(buf.p.reshape(-1, buf.p.shape[-1])))
    # the stored behaviour log-probs are the policy's up to float32 rounding (the first PPO
    # ratio of the next update is 1)
    np.testing.assert_allclose(buf.log_prob_discrete.reshape(-1), log_d.numpy(), atol=2e-5)
    np.testing.assert_allclose(buf.log_prob_continuous.reshape(-1), log_c.numpy(), atol=2e-5)
    # The values are the torch critics', evaluated row by row on num_envs observations.
    # Recomputed the same way (same batch shape, same weights, this process) they are bit for
    # bit the same. (One pass over the whole buffer, as above, is another batch shape, so
    # other matmul kernels and rounding: it differed by up to 2.3e-7 on an AVX2 AMD EPYC.)
    for t in range(len(buf.obs)):
        v_r_t, v_c_t = a.model.values(buf.obs[t])
        np.testing.assert_array_equal(buf.values_reward[t], v_r_t)
        np.testing.assert_array_equal(buf.values_costs[t], v_c_t)
    # the torch actor draws other actions from the same seed, in the same envs
    b, c = CHPO(cfg), CHPO(tiny("hardmove"))
    for algo in (b, c):
        algo.start_rollout()
        algo.collect_rollout()
    assert np.array_equal(b.buffer.obs[0], c.buffer.obs[0])
    assert not np.array_equal(b.buffer.p, c.buffer.p)


def test_numpy_actor_run_is_reproducible_and_resumes_bit_for_bit(tmp_path) -> None:
    cfg = tiny("moving", rollout_actor="numpy")
    a, b = CHPO(cfg), CHPO(cfg)
    rows = [a.train_epoch() for _ in range(2)]
    assert_rows_equal(rows, [b.train_epoch() for _ in range(2)])
    path = tmp_path / "checkpoint.pt"
    torch.save(a.state_dict(), path)
    resumed = CHPO(cfg)
    resumed.load_state_dict(torch.load(path, weights_only=True))
    assert_rows_equal([a.train_epoch()], [resumed.train_epoch()])
    assert_states_equal(model_state(a), model_state(resumed))


def test_rollout_actor_is_validated() -> None:
    with pytest.raises(ValueError, match="rollout_actor must be one of"):
        TrainConfig(rollout_actor="jax")
    with pytest.raises(ValueError, match="rollout_actor 'numpy' is for the on-policy"):
        TrainConfig(algo="pdqn-rco", rollout_actor="numpy")

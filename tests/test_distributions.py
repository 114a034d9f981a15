"""HybridDistribution against brute-force formulas (written with ``math``) and Monte Carlo."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from chpo_core.distributions import HybridDistribution


@pytest.fixture(autouse=True)
def _one_torch_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)

# HardMove with n = 4: K = 16, row k is the bit pattern of k, actuator 0 the most significant bit.
HARDMOVE_MASK = [[bool((k >> (3 - j)) & 1) for j in range(4)] for k in range(16)]
# Moving: k=0 (accelerate) uses p0, k=1 (turn) uses p1, k=2 (brake) uses nothing.
MOVING_MASK = [[True, False], [False, True], [False, False]]
MASKS = {"hardmove": HARDMOVE_MASK, "moving": MOVING_MASK}


def make_dist(mask, batch: int, seed: int, per_row_std: bool = False) -> HybridDistribution:
    g = torch.Generator().manual_seed(seed)
    k_dim, p_dim = len(mask), len(mask[0])
    logits = 2.0 * torch.randn(batch, k_dim, generator=g, dtype=torch.float64) + 3.0
    mean = torch.randn(batch, p_dim, generator=g, dtype=torch.float64)
    shape = (batch, p_dim) if per_row_std else (p_dim,)
    log_std = 0.5 * torch.randn(*shape, generator=g, dtype=torch.float64) - 0.5
    return HybridDistribution.from_logits(logits, mean, log_std,
                                          torch.tensor(mask, dtype=torch.bool))


def gauss_log_pdf(x: float, mu: float, log_sigma: float) -> float:
    sigma = math.exp(log_sigma)
    return -0.5 * ((x - mu) / sigma) ** 2 - math.log(sigma) - 0.5 * math.log(2 * math.pi)


def log_softmax_by_hand(row: list[float], k: int) -> float:
    return row[k] - math.log(sum(math.exp(v) for v in row))


def gauss_entropy(log_sigma: float) -> float:
    return 0.5 * math.log(2 * math.pi * math.e) + log_sigma


# ---------------------------------------------------------------------------------- log_prob
@pytest.mark.parametrize("task", list(MASKS))
def test_discrete_log_prob_is_log_softmax(task):
    mask = MASKS[task]
    g = torch.Generator().manual_seed(1)
    logits = 2.0 * torch.randn(5, len(mask), generator=g, dtype=torch.float64) + 7.0
    mean = torch.zeros(5, len(mask[0]), dtype=torch.float64)
    dist = HybridDistribution.from_logits(logits, mean,
                                          torch.zeros(len(mask[0]), dtype=torch.float64),
                                          torch.tensor(mask))
    p = torch.zeros_like(mean)
    for kk in range(len(mask)):
        k = torch.full((5,), kk)
        log_d, _ = dist.log_prob(k, p)
        for b in range(5):
            expected = log_softmax_by_hand(logits[b].tolist(), kk)
            assert log_d[b].item() == pytest.approx(expected, abs=1e-12)
    # probabilities sum to one
    assert torch.allclose(dist.probs.sum(-1), torch.ones(5, dtype=torch.float64))


@pytest.mark.parametrize("task", list(MASKS))
@pytest.mark.parametrize("per_row_std", [False, True])
def test_continuous_log_prob_sums_only_used_params(task, per_row_std):
    mask = MASKS[task]
    k_dim, p_dim = len(mask), len(mask[0])
    batch = 2 * k_dim
    dist = make_dist(mask, batch, seed=2, per_row_std=per_row_std)
    g = torch.Generator().manual_seed(3)
    k = torch.arange(batch) % k_dim
    p = torch.randn(batch, p_dim, generator=g, dtype=torch.float64)
    _, log_c = dist.log_prob(k, p)
    log_std = dist.log_std  # (B, P) after expand
    for b in range(batch):
        expected = sum(gauss_log_pdf(p[b, j].item(), dist.mean[b, j].item(), log_std[b, j].item())
                       for j in range(p_dim) if mask[k[b]][j])
        assert log_c[b].item() == pytest.approx(expected, abs=1e-10)


@pytest.mark.parametrize(("task", "empty_k"), [("moving", 2), ("hardmove", 0)])
def test_action_without_parameters_has_zero_continuous_log_prob(task, empty_k):
    mask = MASKS[task]
    assert not any(mask[empty_k])
    dist = make_dist(mask, 4, seed=4)
    p = 100.0 * torch.ones(4, len(mask[0]), dtype=torch.float64)  # far from the mean
    log_d, log_c = dist.log_prob(torch.full((4,), empty_k), p)
    assert torch.all(log_c == 0.0)
    assert torch.all(torch.isfinite(log_d)) and torch.all(log_d < 0)


def test_unused_parameters_do_not_change_log_prob():
    dist = make_dist(MOVING_MASK, 3, seed=5)
    k = torch.tensor([0, 1, 2])
    p = torch.zeros(3, 2, dtype=torch.float64)
    p_changed = p.clone()
    p_changed[0, 1] = 50.0  # k=0 does not use p1
    p_changed[1, 0] = -50.0  # k=1 does not use p0
    p_changed[2] = 9.0
    assert torch.equal(dist.log_prob(k, p)[1], dist.log_prob(k, p_changed)[1])
    p_used = p.clone()
    p_used[0, 0] = 1.0
    assert dist.log_prob(k, p_used)[1][0] != dist.log_prob(k, p)[1][0]


# ---------------------------------------------------------------------------------- entropy
@pytest.mark.parametrize("task", list(MASKS))
def test_entropy_matches_brute_force(task):
    mask = MASKS[task]
    dist = make_dist(mask, 6, seed=6, per_row_std=True)
    h_d, h_c = dist.entropy()
    logits = dist.logits.tolist()
    for b in range(6):
        z = sum(math.exp(v) for v in logits[b])
        probs = [math.exp(v) / z for v in logits[b]]
        expected_d = -sum(q * math.log(q) for q in probs)
        assert h_d[b].item() == pytest.approx(expected_d, abs=1e-10)
        ls = dist.log_std[b].tolist()
        expected_c = sum(q * sum(gauss_entropy(ls[j]) for j in range(len(ls)) if mask[kk][j])
                         for kk, q in enumerate(probs))
        assert h_c[b].item() == pytest.approx(expected_c, abs=1e-10)


@pytest.mark.parametrize("task", list(MASKS))
def test_joint_entropy_matches_monte_carlo(task):
    mask = MASKS[task]
    n = 50_000
    base = make_dist(mask, 2, seed=7)
    g = torch.Generator().manual_seed(8)
    for b in range(2):
        dist = HybridDistribution(base.logits[b].expand(n, -1), base.mean[b].expand(n, -1),
                                  base.log_std[b], base.param_mask.bool())
        k, p = dist.sample(g)
        log_d, log_c = dist.log_prob(k, p)
        neg = -(log_d + log_c)
        estimate = neg.mean().item()
        stderr = neg.std().item() / math.sqrt(n)
        h_d, h_c = dist.entropy()
        joint = (h_d[0] + h_c[0]).item()
        assert abs(estimate - joint) < 5 * stderr + 1e-9, (estimate, joint, stderr)
        # and the discrete part alone
        est_d = (-log_d).mean().item()
        se_d = log_d.std().item() / math.sqrt(n)
        assert abs(est_d - h_d[0].item()) < 5 * se_d + 1e-9


@pytest.mark.parametrize("task", list(MASKS))
def test_entropy_given_expectation_is_entropy(task):
    mask = MASKS[task]
    k_dim = len(mask)
    dist = make_dist(mask, 5, seed=9, per_row_std=True)
    h_d, h_c = dist.entropy()
    per_k = torch.stack([dist.entropy_given(torch.full((5,), kk))[1] for kk in range(k_dim)],
                        dim=-1)  # (B, K)
    assert torch.allclose((dist.probs * per_k).sum(-1), h_c, atol=1e-12)
    assert torch.allclose(dist.entropy_given(torch.zeros(5, dtype=torch.long))[0], h_d)
    # entropy_given(k) is the entropy of the used parameters only
    for kk in range(k_dim):
        expected = sum(gauss_entropy(dist.log_std[0, j].item())
                       for j in range(len(mask[0])) if mask[kk][j])
        assert per_k[0, kk].item() == pytest.approx(expected, abs=1e-12)


# ---------------------------------------------------------------------------------- sampling
@pytest.mark.parametrize("task", list(MASKS))
def test_sample_frequencies_and_moments(task):
    mask = MASKS[task]
    k_dim, p_dim = len(mask), len(mask[0])
    n = 100_000
    base = make_dist(mask, 1, seed=10)
    dist = HybridDistribution(base.logits[0].expand(n, -1), base.mean[0].expand(n, -1),
                              base.log_std[0], base.param_mask.bool())
    k, p = dist.sample(torch.Generator().manual_seed(11))
    assert k.shape == (n,) and p.shape == (n, p_dim)
    probs = base.probs[0].numpy()
    counts = np.bincount(k.numpy(), minlength=k_dim)
    expected = n * probs
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    # chi-square with K-1 dof: mean K-1, sd sqrt(2(K-1)); allow mean + 6 sd
    assert chi2 < (k_dim - 1) + 6 * math.sqrt(2 * (k_dim - 1)), (chi2, counts, expected)
    freq = counts / n
    assert np.all(np.abs(freq - probs) < 5 * np.sqrt(probs * (1 - probs) / n) + 1e-12)
    mean = base.mean[0].numpy()
    std = base.log_std[0].exp().numpy()
    p_np = p.numpy()
    assert np.all(np.abs(p_np.mean(0) - mean) < 5 * std / math.sqrt(n))
    assert np.all(np.abs(p_np.std(0) - std) < 5 * std / math.sqrt(2 * n))


def test_sample_is_reproducible_with_generator():
    dist = make_dist(HARDMOVE_MASK, 64, seed=12)
    k1, p1 = dist.sample(torch.Generator().manual_seed(123))
    k2, p2 = dist.sample(torch.Generator().manual_seed(123))
    k3, p3 = dist.sample(torch.Generator().manual_seed(124))
    assert torch.equal(k1, k2) and torch.equal(p1, p2)
    assert not (torch.equal(k1, k3) and torch.equal(p1, p3))
    assert not torch.equal(p1, p3)


@pytest.mark.parametrize("task", list(MASKS))
def test_mode_is_argmax_and_mean(task):
    mask = MASKS[task]
    dist = make_dist(mask, 7, seed=13)
    k, p = dist.mode()
    for b in range(7):
        row = dist.logits[b].tolist()
        assert k[b].item() == max(range(len(row)), key=row.__getitem__)
    assert torch.equal(p, dist.mean)

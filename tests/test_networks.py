"""EnsembleMLP (independent stacked members) and ObsNormalizer."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from chpo_core.networks import EnsembleMLP, ObsNormalizer


@pytest.fixture(autouse=True)
def _one_torch_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


OUT_DIMS = [3, 2, 1, 1]


def make_net(seed: int = 0) -> EnsembleMLP:
    torch.manual_seed(seed)
    return EnsembleMLP(5, (8, 7), OUT_DIMS, [0.01, 0.01, 1.0, 1.0])


def member_forward(net: EnsembleMLP, e: int, x: torch.Tensor) -> torch.Tensor:
    """Member ``e`` as a plain MLP, written out layer by layer."""
    h = x
    last = len(net.weights) - 1
    for i, (w, b) in enumerate(zip(net.weights, net.biases, strict=True)):
        h = h @ w[e] + b[e]
        if i < last:
            h = torch.relu(h)
    return h[:, :OUT_DIMS[e]]


def test_output_widths_and_members_match_plain_mlps():
    net = make_net()
    x = torch.randn(6, 5)
    out = net(x)
    assert [o.shape for o in out] == [(6, d) for d in OUT_DIMS]
    for e in range(len(OUT_DIMS)):
        torch.testing.assert_close(out[e], member_forward(net, e, x))
    # padding columns of the last layer are zero for the narrow members
    w_last = net.weights[-1]
    for e, d in enumerate(OUT_DIMS):
        assert torch.all(w_last[e, :, d:] == 0)
        assert w_last[e, :, :d].abs().sum() > 0


def test_members_are_independent():
    net = make_net()
    x = torch.randn(6, 5)
    for target in range(len(OUT_DIMS)):
        net.zero_grad(set_to_none=True)
        net(x)[target].pow(2).sum().backward()
        for params in (net.weights, net.biases):
            for p in params:
                for e in range(len(OUT_DIMS)):
                    if e != target:
                        assert torch.all(p.grad[e] == 0), (target, e)
        assert net.weights[0].grad[target].abs().sum() > 0
        norms = net.member_grad_norms()
        assert norms[target] > 0
        assert torch.all(norms[torch.arange(len(OUT_DIMS)) != target] == 0)


def test_changing_one_member_leaves_others_outputs_unchanged():
    net = make_net()
    x = torch.randn(4, 5)
    before = [o.detach().clone() for o in net(x)]
    with torch.no_grad():
        for w in net.weights:
            w[1] += 0.5
    after = net(x)
    for e in (0, 2, 3):
        assert torch.equal(after[e], before[e])
    assert not torch.allclose(after[1], before[1])


def set_member_grads(net: EnsembleMLP, scales: list[float]) -> None:
    g = torch.Generator().manual_seed(0)
    for p in [*net.weights, *net.biases]:
        grad = torch.randn(p.shape, generator=g)
        for e, s in enumerate(scales):
            grad[e] *= s
        p.grad = grad


def test_clip_member_grads_clips_each_member_separately():
    net = make_net()
    set_member_grads(net, [100.0, 1e-3, 10.0, 1e-4])
    pre = net.member_grad_norms().clone()
    small = [p.grad[[1, 3]].clone() for p in [*net.weights, *net.biases]]
    max_norm = 0.5
    assert pre[0] > max_norm and pre[2] > max_norm and pre[1] < max_norm and pre[3] < max_norm
    returned = net.clip_member_grads(max_norm)
    torch.testing.assert_close(returned, pre)
    post = net.member_grad_norms()
    assert torch.all(post <= max_norm + 1e-6)
    torch.testing.assert_close(post[[0, 2]], torch.full((2,), max_norm), rtol=1e-4, atol=0)
    for before, p in zip(small, [*net.weights, *net.biases], strict=True):
        assert torch.equal(p.grad[[1, 3]], before)  # small members untouched


def test_clip_member_grads_counts_extra_params():
    net = make_net()
    set_member_grads(net, [1e-3, 1e-3, 1e-3, 1e-3])
    extra = torch.nn.Parameter(torch.zeros(2))
    extra.grad = torch.tensor([3.0, 4.0])  # norm 5 belongs to member 1
    pre = net.member_grad_norms().clone()
    norms = net.clip_member_grads(0.5, {1: [extra]})
    torch.testing.assert_close(norms[1], torch.sqrt(pre[1] ** 2 + 25.0))
    total_1 = torch.sqrt(net.member_grad_norms()[1] ** 2 + extra.grad.pow(2).sum())
    assert total_1 <= 0.5 + 1e-6 and total_1 > 0.49
    torch.testing.assert_close(net.member_grad_norms()[[0, 2, 3]], pre[[0, 2, 3]], rtol=0, atol=0)


# ---------------------------------------------------------------------------------- normaliser
def test_obs_normalizer_matches_numpy_over_several_updates():
    rng = np.random.default_rng(0)
    norm = ObsNormalizer(3)
    batches = [rng.normal(loc=[5.0, -2.0, 0.0], scale=[1.0, 3.0, 0.1], size=(n, 3))
               for n in (50, 1, 200, 77)]
    for b in batches:
        norm.update(b.astype(np.float32))
    data = np.concatenate([b.astype(np.float32) for b in batches]).astype(np.float64)
    # the prior count 1e-4 (mean 0, var 1) moves the statistics by ~1e-4 / 328
    np.testing.assert_allclose(norm.mean.numpy(), data.mean(0), rtol=0, atol=1e-5)
    np.testing.assert_allclose(norm.var.numpy(), data.var(0), rtol=1e-5, atol=1e-5)
    assert norm.count.item() == pytest.approx(len(data) + 1e-4)


def test_obs_normalizer_normalises_and_clips():
    rng = np.random.default_rng(1)
    norm = ObsNormalizer(2)
    norm.update(rng.normal(loc=[1.0, 10.0], scale=[2.0, 0.5], size=(500, 2)))
    obs = torch.tensor([[1.0, 10.0], [3.0, 10.5], [1e6, -1e6]], dtype=torch.float32)
    out = norm(obs)
    assert out.dtype == torch.float32
    mean, std = norm.mean.numpy(), np.sqrt(norm.var.numpy() + 1e-8)
    expected = np.clip((obs.numpy().astype(np.float64) - mean) / std, -10, 10)
    np.testing.assert_allclose(out.numpy(), expected, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(out[2].numpy(), [10.0, -10.0])
    assert torch.all(out.abs() <= 10.0)


def test_disabled_normalizer_is_identity():
    norm = ObsNormalizer(2, enabled=False)
    norm.update(np.array([[100.0, 200.0], [300.0, 400.0]]))
    assert torch.all(norm.mean == 0) and torch.all(norm.var == 1)
    obs = torch.tensor([[1e6, -3.0]])
    assert torch.equal(norm(obs), obs)


def test_empty_update_is_a_no_op():
    norm = ObsNormalizer(2)
    norm.update(np.zeros((0, 2)))
    assert torch.all(norm.mean == 0) and torch.all(norm.var == 1)
    assert norm.count.item() == pytest.approx(1e-4)

"""Networks of Table 2, stored as one ensemble so a minibatch update is a few big matmuls.

The paper's four networks share a shape: the reward critic and each cost critic are
``s -> 256 -> 128 -> 64 -> 64 -> 64 -> 1``; the discrete and the continuous actor are an
encoder ``s -> 256 -> 128 -> 64 -> 64`` plus a head ``64 -> 64 -> out``, i.e. the same hidden
sizes ``(256, 128, 64, 64, 64)``. :class:`EnsembleMLP` keeps ``E`` independent MLPs of that
shape as stacked weights ``(E, in, out)`` and runs them with batched matmuls. The members
share no parameter; Adam is element-wise, so training the stack is training ``E`` separate
networks, only faster (measured: 1.6-1.8x per minibatch on this machine's 2 cores).

The modules here hold the parameters and the normaliser's statistics; their forward passes
are :mod:`chpo_core.actor`'s functions (the one definition acting uses too).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from itertools import pairwise

import numpy as np
import torch
from torch import nn

from chpo_core.actor import CONTINUOUS_ACTOR as CONTINUOUS_ACTOR
from chpo_core.actor import DISCRETE_ACTOR as DISCRETE_ACTOR
from chpo_core.actor import REWARD_CRITIC as REWARD_CRITIC
from chpo_core.actor import TORCH, layer_stack, normalize, obs_denominator

HIDDEN_SIZES = (256, 128, 64, 64, 64)


class EnsembleMLP(nn.Module):
    """``E`` ReLU MLPs with identical hidden sizes, evaluated together on the same input.

    Output widths may differ per member (``out_dims``); the last layer is padded to the
    widest and sliced. Weights use orthogonal initialisation (gain sqrt(2) for hidden layers,
    ``out_gains[e]`` for member ``e``'s output layer), as CleanRL's PPO does.
    """

    def __init__(self, in_dim: int, hidden: Sequence[int], out_dims: Sequence[int],
                 out_gains: Sequence[float]):
        super().__init__()
        self.out_dims = list(out_dims)
        num = len(out_dims)
        sizes = [in_dim, *hidden, max(out_dims)]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for layer, (fan_in, fan_out) in enumerate(pairwise(sizes)):
            last = layer == len(sizes) - 2
            w = torch.empty(num, fan_in, fan_out)
            for e in range(num):
                gain = out_gains[e] if last else math.sqrt(2.0)
                # nn.init.orthogonal_ works on (out, in); store transposed for x @ W.
                block = torch.empty(fan_out, fan_in)
                nn.init.orthogonal_(block, gain=gain)
                w[e] = block.T
                if last and out_dims[e] < fan_out:
                    w[e, :, out_dims[e]:] = 0.0  # padding columns stay zero (no gradient use)
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(torch.zeros(num, 1, fan_out)))

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """``x (B, in)`` -> one ``(B, out_dims[e])`` tensor per member."""
        h = layer_stack(TORCH, TORCH.broadcast(x, len(self.out_dims)), list(self.weights),
                        list(self.biases))
        return [h[e, :, :d] for e, d in enumerate(self.out_dims)]

    def member_grad_norms(self) -> torch.Tensor:
        """``(E,)`` L2 norm of each member's gradient."""
        total = torch.zeros(len(self.out_dims))
        for p in [*self.weights, *self.biases]:
            if p.grad is not None:
                total += p.grad.pow(2).flatten(1).sum(dim=1)
        return total.sqrt()

    def clip_member_grads(
        self, max_norm: float, extra: Mapping[int, Sequence[torch.Tensor]] | None = None
    ) -> torch.Tensor:
        """Clip each member's gradient norm to ``max_norm``, as if each were its own network
        clipped by ``clip_grad_norm_``. ``extra[e]`` lists parameters outside the ensemble
        that belong to member ``e`` (the continuous actor's log-std). Returns the pre-clip
        norms ``(E,)``."""
        extra = extra or {}
        squares = self.member_grad_norms().pow(2)
        for e, params in extra.items():
            for p in params:
                if p.grad is not None:
                    squares[e] += p.grad.pow(2).sum()
        norms = squares.sqrt()
        scale = torch.clamp(max_norm / (norms + 1e-6), max=1.0)
        for p in [*self.weights, *self.biases]:
            if p.grad is not None:
                p.grad.mul_(scale.view(-1, *([1] * (p.grad.dim() - 1))))
        for e, params in extra.items():
            for p in params:
                if p.grad is not None:
                    p.grad.mul_(scale[e])
        return norms


class ObsNormalizer(nn.Module):
    """Running mean/variance observation normaliser (clip to ``[-clip, clip]``), as buffers.

    It is frozen within an epoch (one policy version) and updated from the epoch's
    observations after the update, so the learner and a ROS policy node normalise any
    transition exactly as the policy that collected it did.
    """

    mean: torch.Tensor
    var: torch.Tensor
    count: torch.Tensor

    def __init__(self, obs_dim: int, clip: float = 10.0, enabled: bool = True):
        super().__init__()
        self.clip = clip
        self.enabled = enabled
        self.register_buffer("mean", torch.zeros(obs_dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(obs_dim, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if not self.enabled:
            return obs
        return normalize(TORCH, obs, self.mean, obs_denominator(TORCH, self.var), self.clip)

    @torch.no_grad()
    def update(self, batch: np.ndarray) -> None:
        """Merge the statistics of ``batch (B, obs_dim)`` (Chan et al. parallel update)."""
        if not self.enabled or len(batch) == 0:
            return
        x = torch.as_tensor(batch, dtype=torch.float64)
        b_mean, b_var, b_count = x.mean(0), x.var(0, unbiased=False), float(len(x))
        delta = b_mean - self.mean
        total = self.count + b_count
        self.mean += delta * b_count / total
        m2 = self.var * self.count + b_var * b_count + delta.pow(2) * self.count * b_count / total
        self.var.copy_(m2 / total)
        self.count.copy_(total)


# -- the off-policy baselines' networks (chpo_core.algos.offpolicy) ------------------------------
def mlp(in_dim: int, hidden: Sequence[int], out_dim: int, out_gain: float = 1.0) -> nn.Sequential:
    """``in_dim -> hidden... -> out_dim`` ReLU MLP; orthogonal init (gain sqrt 2, output
    layer ``out_gain``), zero biases (as :class:`EnsembleMLP`). The off-policy baselines'
    building block, with Table 2's hidden sizes (:data:`HIDDEN_SIZES`)."""
    layers: list[nn.Module] = []
    sizes = [in_dim, *hidden]
    for fan_in, fan_out in pairwise(sizes):
        layers += [nn.Linear(fan_in, fan_out), nn.ReLU()]
    layers.append(nn.Linear(sizes[-1], out_dim))
    for i, layer in enumerate(m for m in layers if isinstance(m, nn.Linear)):
        last = i == len(hidden)
        nn.init.orthogonal_(layer.weight, gain=out_gain if last else math.sqrt(2.0))
        nn.init.zeros_(layer.bias)
    return nn.Sequential(*layers)


@torch.no_grad()
def polyak_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """``theta' <- tau theta + (1 - tau) theta'`` for every parameter (buffers copied): the
    target networks of the off-policy baselines."""
    for p_target, p_source in zip(target.parameters(), source.parameters(), strict=True):
        p_target.mul_(1.0 - tau).add_(p_source, alpha=tau)
    for b_target, b_source in zip(target.buffers(), source.buffers(), strict=True):
        b_target.copy_(b_source)

"""The hybrid action distribution ``pi(k, p | s) = pi_d(k | s) * pi_c(p_used(k) | s)``.

``k ~ Categorical(logits)``; ``p ~ Normal(mean, exp(log_std))`` independently per parameter,
of which only the parameters ``param_mask[k]`` marks as used by ``k`` count in the
continuous log-probability (HPPO; the paper's Eq. 12 ratio of ``pi_c``). Samples are not
squashed: the task clips ``p`` to ``[-1, 1]`` (DI-engine's HPPO does the same).

This is the torch (autograd) view of :mod:`chpo_core.actor`: sampling, the mode and the
log-probabilities are that module's functions, which acting uses as well; the entropies are
only needed by the losses.
"""

from __future__ import annotations

import torch

from chpo_core.actor import LOG_SQRT_2PI, TORCH, log_probs, mode, sample


class HybridDistribution:
    """A batch of hybrid action distributions (the Stable-Baselines3 ``Distribution`` shape).

    Args:
        log_pi: ``(B, K)`` normalised discrete log-probabilities (the actor's log-softmax
            head; :meth:`from_logits` takes raw logits).
        mean: ``(B, P)`` Gaussian means.
        log_std: ``(P,)`` or ``(B, P)`` Gaussian log standard deviations.
        param_mask: ``(K, P)`` bool, the task's parameter mask.
    """

    def __init__(self, log_pi: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor,
                 param_mask: torch.Tensor):
        self.logits = log_pi  # normalised log-probs
        self.mean = mean
        self.log_std = log_std.expand_as(mean)
        self.param_mask = param_mask.to(dtype=mean.dtype)

    @classmethod
    def from_logits(cls, logits: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor,
                    param_mask: torch.Tensor) -> HybridDistribution:
        """The distribution with ``pi_d = softmax(logits)``."""
        return cls(TORCH.log_softmax(logits), mean, log_std, param_mask)

    @property
    def probs(self) -> torch.Tensor:
        return self.logits.exp()

    def used(self, k: torch.Tensor) -> torch.Tensor:
        """``(B, P)`` float mask of the parameters the actions ``k`` use."""
        return TORCH.rows(self.param_mask, k)

    def sample(self, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Draw ``(k (B,), p (B, P))``; every parameter is drawn, used or not."""
        return sample(TORCH, self.logits, self.mean, self.log_std.exp(), generator)

    def mode(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The deterministic action: argmax discrete, mean parameters."""
        return mode(self.logits, self.mean)

    def log_prob(self, k: torch.Tensor, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(log pi_d(k), log pi_c(p_used))``, each ``(B,)``; the second sums over used params."""
        gauss = (self.log_std, self.log_std.exp())
        return log_probs(TORCH, self.logits, self.mean, gauss, self.param_mask, k, p)

    def entropy(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(H_d, E_k[H_c(k)])``, each ``(B,)``; their sum is the joint entropy ``H(k, p)``."""
        probs = self.probs
        h_d = -(probs * self.logits).sum(dim=-1)
        h_param = 0.5 + LOG_SQRT_2PI + self.log_std  # (B, P) entropy of each Gaussian
        h_c_per_k = h_param @ self.param_mask.T  # (B, K): continuous entropy given k
        return h_d, (probs * h_c_per_k).sum(dim=-1)

    def entropy_given(self, k: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(H_d, H_c(k))``: the continuous entropy over the parameters ``k`` uses.

        Its expectation over ``k ~ pi_d`` is ``entropy()[1]``; as a loss term it gives the
        continuous actor an entropy bonus without pushing the discrete actor toward actions
        with more parameters.
        """
        h_d = -(self.probs * self.logits).sum(dim=-1)
        h_param = 0.5 + LOG_SQRT_2PI + self.log_std
        return h_d, (h_param * self.used(k)).sum(dim=-1)

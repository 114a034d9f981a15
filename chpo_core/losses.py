"""The small pure loss functions of the algorithms' updates (CleanRL style).

* On-policy (CHPO, HPO, HPPO-Lag; :mod:`chpo_core.algos.onpolicy`): PPO's clipped
  surrogate (Eqs. 12, 13), the critics' regression (Eqs. 6, 7), per-minibatch advantage
  normalisation, the KL and clipping diagnostics, and the gradient projection of CHPO's
  cost-step options.
* Off-policy (PADDPG-Lag, PDQN-Rco; :mod:`chpo_core.algos.offpolicy`): the critics' TD
  regression (:func:`td_loss`, MSE or Huber), the Monte-Carlo mixing of their targets
  (:func:`mix_monte_carlo`) and Hausknecht & Stone's inverting gradients for bounded outputs
  (:func:`invert_gradients`).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def clipped_surrogate_loss(log_ratio: torch.Tensor, advantages: torch.Tensor,
                           clip_ratio: float) -> torch.Tensor:
    """PPO's clipped surrogate, as a loss to minimise (Eqs. 12 and 13).

    ``-E[min(rho A, clip(rho, 1 - eps, 1 + eps) A)]`` with ``rho = exp(log_ratio)``. For the
    cost branch (Eq. 13, minimise the cost surrogate) pass ``A = -A_c``.
    """
    ratio = log_ratio.exp()
    unclipped = ratio * advantages
    clipped = ratio.clamp(1.0 - clip_ratio, 1.0 + clip_ratio) * advantages
    return -torch.min(unclipped, clipped).mean()


def value_loss(values: torch.Tensor, returns: torch.Tensor) -> torch.Tensor:
    """Critic regression on discounted returns-to-go (Eqs. 6, 7): ``0.5 * MSE``."""
    return 0.5 * (values - returns).pow(2).mean()


def normalize(x: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Zero mean, unit standard deviation (per-minibatch advantage normalisation)."""
    if x.numel() < 2:
        return x - x.mean()
    return (x - x.mean()) / (x.std() + eps)


@torch.no_grad()
def approx_kl(log_ratio: torch.Tensor) -> torch.Tensor:
    """``E[(rho - 1) - log rho]``, an unbiased, non-negative KL estimate (Schulman)."""
    return ((log_ratio.exp() - 1) - log_ratio).mean()


@torch.no_grad()
def clip_fraction(log_ratio: torch.Tensor, clip_ratio: float) -> torch.Tensor:
    return ((log_ratio.exp() - 1.0).abs() > clip_ratio).float().mean()


def project_conflict(primary: list[torch.Tensor], secondary: list[torch.Tensor]
                     ) -> list[torch.Tensor]:
    """``secondary`` without its component that conflicts with ``primary`` (PCGrad-style).

    Both are gradients over the same parameter list. When ``<g_p, g_s> < 0`` the result is
    ``g_s - (<g_p, g_s> / |g_p|^2) g_p`` (orthogonal to ``g_p``), else ``g_s`` unchanged; so
    a step along ``g_p + result`` is first-order as good for the primary loss as ``g_p``.
    """
    dot = sum((a * b).sum() for a, b in zip(primary, secondary, strict=True))
    norm2 = sum(a.pow(2).sum() for a in primary)
    if not dot < 0 or not norm2 > 0:  # tensors compare as bools
        return list(secondary)
    scale = dot / norm2
    return [b - scale * a for a, b in zip(primary, secondary, strict=True)]


# -- off-policy ----------------------------------------------------------------------------------
def td_loss(q: torch.Tensor, target: torch.Tensor, huber: bool = False) -> torch.Tensor:
    """The critics' regression loss: MSE, or Huber (smooth-L1, delta 1) if ``huber``."""
    return F.smooth_l1_loss(q, target) if huber else F.mse_loss(q, target)


def mix_monte_carlo(td_target: torch.Tensor, mc_return: torch.Tensor, beta: float
                    ) -> torch.Tensor:
    """The critics' mixed target ``beta G + (1 - beta) y_TD`` where the Monte-Carlo return
    ``G`` is known (finite), ``y_TD`` elsewhere (an episode still running or truncated);
    ``beta = 0``: ``y_TD``.

    Hausknecht & Stone's mixing of the on-policy Monte-Carlo return into the off-policy
    target (MP-DQN's n-step P-DQN and PA-DDPG agents), with ``G`` from the replay buffer
    (:meth:`chpo_core.replay.ReplayBuffer.finish_episodes`, filled when an episode
    terminates; rows without it take the TD target alone).
    """
    if beta == 0.0:
        return td_target
    known = torch.isfinite(mc_return)
    mixed = (1.0 - beta) * td_target + beta * torch.where(known, mc_return, 0.0)
    return torch.where(known, mixed, td_target)


def invert_gradients(grad: torch.Tensor, value: torch.Tensor, low: float = -1.0,
                     high: float = 1.0) -> torch.Tensor:
    """Hausknecht & Stone's (2016) inverting gradients for an output bounded to
    ``[low, high]``.

    ``grad`` is the *ascent* direction ``dJ/dp`` of the objective at the output ``value``.
    A component that would increase ``p`` (``grad > 0``) is scaled by
    ``(high - p) / (high - low)``, one that would decrease it by ``(p - low) / (high - low)``:
    the step shrinks as ``p`` nears the bound it moves toward, and flips sign once ``p`` is
    beyond it (the factor is negative there), pushing ``p`` back into range.
    """
    span = high - low
    return torch.where(grad > 0, grad * (high - value) / span, grad * (value - low) / span)

"""The small pure loss functions of CHPO's update (CleanRL style)."""

from __future__ import annotations

import torch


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

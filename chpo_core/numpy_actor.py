"""The actors of :class:`~chpo_core.policy.HybridActorCritic` in plain numpy, for acting.

Why: acting on a few observations at a time (a ROS policy node answers one rollout step of
``N`` envs per call) costs ~50 small torch operations, each with its per-call dispatch
overhead, for ~0.1 ms of arithmetic. :class:`NumpyActor` runs only the two actor members
(the critics' outputs are not needed to act) as numpy float32 matmuls and samples with a
numpy ``Generator``: several times cheaper per call at small batches (measured in
``benchmarks/bench_cold_work.py``).

Its actions come from the same distribution as ``HybridActorCritic.act`` (the same
weights, the normaliser bit for bit, the same Eq. 12 log-probabilities), but not the same
floats: numpy's matmul rounds differently from torch's, and the draws come from another
generator. So a run is reproducible against itself, not against the torch actor:
``TrainConfig.rollout_actor = "numpy"`` selects it for headless rollouts *and* for the ROS
policy node, and the two then give the same policy bit for bit (tested).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from chpo_core.distributions import LOG_SQRT_2PI
from chpo_core.networks import CONTINUOUS_ACTOR, DISCRETE_ACTOR
from chpo_core.policy import HybridActorCritic

SAMPLE_STREAM = 0x5A3B1E
"""Mixed into the seed of the numpy actor's generator, so its stream is not the minibatch
shuffle's (both are seeded from ``TrainConfig.seed``)."""


def sample_rng(seed: int) -> np.random.Generator:
    """The numpy actor's sampling generator for run seed ``seed`` (headless and ROS)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed),
                                                                       SAMPLE_STREAM])))


class ActorSample(NamedTuple):
    """Actions with their behaviour log-probabilities (numpy, one row per observation)."""

    k: np.ndarray
    """``(N,)`` int64."""
    p: np.ndarray
    """``(N, P)`` float32, unclipped (the task clips to ``[-1, 1]``)."""
    log_prob_discrete: np.ndarray
    """``(N,)`` float64 ``log pi_d(k | s)``."""
    log_prob_continuous: np.ndarray
    """``(N,)`` float64 ``log pi_c(p_used | s)`` over the parameters ``k`` uses."""


class NumpyActor:
    """Both actors of ``model`` as numpy arrays; call :meth:`refresh` after new weights."""

    def __init__(self, model: HybridActorCritic):
        self.model = model
        self.refresh()

    def refresh(self) -> None:
        """Copy the weights (float32, the two actor members only) and the normaliser."""
        m = self.model
        members = [DISCRETE_ACTOR, CONTINUOUS_ACTOR]
        self.weights = [np.ascontiguousarray(w.detach()[members].numpy())
                        for w in m.net.weights]
        self.biases = [np.ascontiguousarray(b.detach()[members].numpy())
                       for b in m.net.biases]
        norm = m.normalizer
        self.normalize = bool(norm.enabled)
        self.clip = float(norm.clip)
        self.obs_mean = norm.mean.detach().numpy().copy()
        # ObsNormalizer.forward's float64 sqrt(var + 1e-8): the same correctly rounded
        # operations, so the normalised input is torch's bit for bit.
        self.obs_denom = np.sqrt(norm.var.detach().numpy() + 1e-8)
        log_std = m.log_std.detach().numpy()
        self.std = np.exp(log_std)  # float32, as the torch sample uses
        self.inv_std = np.exp(-log_std.astype(np.float64))
        self.log_norm = -log_std.astype(np.float64) - LOG_SQRT_2PI  # Eq. 12's constant terms
        self.mask = m.param_mask.numpy().astype(np.float64)
        self.k_dim, self.p_dim = m.num_discrete, m.num_params

    def forward(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``obs (N, D)`` raw -> ``(log pi_d (N, K) float64, tanh mean (N, P) float32)``."""
        x = np.asarray(obs, dtype=np.float32)
        if self.normalize:
            x = ((x - self.obs_mean) / self.obs_denom).clip(-self.clip, self.clip)
            x = x.astype(np.float32)
        h = x[None]  # broadcast over the two members
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = np.matmul(h, w)
            h += b
            if i < last:
                np.maximum(h, 0.0, out=h)
        logits = h[0, :, :self.k_dim].astype(np.float64)
        top = logits.max(axis=1, keepdims=True)
        log_pi = logits - (top + np.log(np.exp(logits - top).sum(axis=1, keepdims=True)))
        return log_pi, np.tanh(h[1, :, :self.p_dim])

    def act(self, obs: np.ndarray, deterministic: bool = False,
            rng: np.random.Generator | None = None) -> ActorSample:
        """Actions for raw observations ``obs (N, D)``: sampled from ``rng`` (inverse CDF
        for ``k``, one standard normal per parameter), or the mode if ``deterministic``."""
        log_pi, mean = self.forward(obs)
        n = len(log_pi)
        if deterministic:
            k = log_pi.argmax(axis=1)
            p = mean
        else:
            rng = rng if rng is not None else np.random.default_rng()
            # inverse CDF: the number of cumulative probabilities <= u is the sampled k
            # (min(., K - 1) for a u above a last cdf rounded below 1)
            below = np.exp(log_pi).cumsum(axis=1) <= rng.random((n, 1))
            k = np.minimum(below.sum(axis=1), self.k_dim - 1)
            p = rng.standard_normal((n, self.p_dim), dtype=np.float32)
            p *= self.std
            p += mean
        log_d = log_pi[np.arange(n), k]
        z = (p - mean.astype(np.float64)) * self.inv_std
        log_c = ((-0.5 * z * z + self.log_norm) * self.mask[k]).sum(axis=1)
        return ActorSample(k, p, log_d, log_c)

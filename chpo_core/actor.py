"""The actor of :class:`~chpo_core.policy.HybridActorCritic`, written once.

Training's autograd forward, headless rollouts (``rollout_actor`` torch or numpy) and the
ROS policy node all run these functions: raw observation -> normaliser (:func:`normalize`)
-> the ensemble's member MLPs, a batched linear layer per depth, ReLU between
(:func:`layer_stack`) -> the heads (:func:`actor_heads`: log-softmax of the discrete actor,
``tanh`` of the continuous actor's mean; the log-std is state-independent) -> ``k ~ pi_d``,
``p ~ N(mean, std)`` (:func:`sample`, :func:`mode`) and the behaviour log-probabilities,
``log pi_c`` summing the Gaussian log-density over the parameters ``param_mask[k]`` uses
(:func:`log_probs`, the paper's Eq. 12). They are written against :class:`ArrayOps`, the
primitives whose floats differ between array libraries: :data:`TORCH` (what training's
``HybridActorCritic.forward``, ``EnsembleMLP``, ``ObsNormalizer`` and ``HybridDistribution``
run, autograd included) and :data:`NUMPY` (the two actor members only, float32 matmuls,
float64 log-probabilities, a numpy ``Generator``).

**Why a hand-written inference path** instead of calling the ``nn.Module``: acting on a
few observations at a time (a ROS policy node answers one rollout step of ``N`` envs per
call) costs per call, not per flop: ``nn.Module`` dispatch, autograd bookkeeping, the
distribution object, re-deriving ``sqrt(var + 1e-8)`` and ``exp(log_std)``, for ~0.1 ms of
arithmetic (measured in ``benchmarks/bench_cold_work.py``). So :class:`TorchActor` and
:class:`NumpyActor` act on a snapshot (:class:`ActorWeights`) taken once per weight
version, under ``torch.inference_mode``; numpy also skips torch's per-operation dispatch.

**What is equal to what** (``tests/test_actor.py``, ``tests/ros/``): ``TorchActor.act``
is ``HybridActorCritic.act`` bit for bit, the same generator draws included (the same
operations in the same order), and ``model.act`` is the training forward ``model(obs)`` on
the same batch; so a ROS policy node answers what headless ``CHPO.collect_rollout``
computes. :class:`NumpyActor` has the same distribution (the same weights, the normalised
input bit for bit, the same Eq. 12) but not the same floats: numpy's matmul rounds
differently and it draws from its own generator (:func:`sample_rng`). A run with it is
reproducible against itself: ``rollout_actor="numpy"`` selects it for headless rollouts
*and* for the ROS policy node, which then agree bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple, Protocol

import numpy as np
import torch

if TYPE_CHECKING:
    from chpo_core.policy import HybridActorCritic

Array = Any
"""A ``torch.Tensor`` or an ``np.ndarray``: whichever the backend computes with."""

DISCRETE_ACTOR, CONTINUOUS_ACTOR, REWARD_CRITIC = 0, 1, 2
"""Ensemble member indices (``chpo_core.networks`` re-exports them); cost critic ``i`` is
member ``3 + i``. The actors come first, so a snapshot of the two actors alone keeps them
at these indices."""

LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)

OBS_VAR_EPS = 1e-8
"""The normaliser divides by ``sqrt(var + OBS_VAR_EPS)`` (float64)."""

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


# -- the actor, written once -----------------------------------------------------------------
class ArrayOps(Protocol):
    """The primitives the actor is written with, one class per array library. The first five
    build a snapshot (:func:`actor_weights`), the others run it."""

    actor_rows: tuple[int, ...] | None  # the ensemble members a snapshot keeps (None: all)

    def take(self, t: torch.Tensor, rows: tuple[int, ...] | None = None) -> Array: ...
    def exp(self, x: Array) -> Array: ...
    def sqrt(self, x: Array) -> Array: ...
    def gaussian_terms(self, log_std: Array, std: Array) -> tuple[Array, Array]: ...
    def float_mask(self, param_mask: torch.Tensor) -> Array: ...
    def observations(self, obs: np.ndarray) -> Array: ...  # numpy -> float32 input
    def float64(self, x: Array) -> Array: ...
    def cast(self, x: Array, like: Array) -> Array: ...  # x in like's dtype
    def broadcast(self, x: Array, members: int) -> Array: ...  # (N, D) -> every member's
    def linear(self, h: Array, w: Array, b: Array) -> Array: ...  # h @ w + b, per member
    def relu(self, h: Array) -> Array: ...
    def log_softmax(self, logits: Array) -> Array: ...
    def tanh(self, x: Array) -> Array: ...
    def sample_discrete(self, log_pi: Array, draws: Any) -> Array: ...
    def standard_normal(self, like: Array, draws: Any) -> Array: ...
    def pick(self, log_pi: Array, k: Array) -> Array: ...  # log_pi[i, k[i]]
    def rows(self, mask: Array, k: Array) -> Array: ...  # mask[k]
    def log_density(self, p: Array, mean: Array, gauss: tuple[Array, Array]) -> Array: ...
    def result(self, k: Array, p: Array, log_d: Array, log_c: Array) -> ActorSample: ...


class ActorWeights(NamedTuple):
    """What acting reads of a :class:`~chpo_core.policy.HybridActorCritic`, as one backend's
    arrays: :func:`actor_weights` takes it once per weight version."""

    weights: list[Array]
    """Per layer ``(members, in, out)``."""
    biases: list[Array]
    """Per layer ``(members, 1, out)``."""
    members: int
    normalize: bool
    clip: float
    obs_mean: Array
    """``(D,)`` float64."""
    obs_denom: Array
    """``(D,)`` float64 ``sqrt(var + 1e-8)``."""
    std: Array
    """``(P,)`` float32 ``exp(log_std)``, the sampling noise's scale."""
    gauss: tuple[Array, Array]
    """The log-std terms of Eq. 12 (:meth:`ArrayOps.gaussian_terms`)."""
    mask: Array
    """``(K, P)`` float ``param_mask``."""
    k_dim: int
    p_dim: int


def actor_weights(model: HybridActorCritic, ops: ArrayOps) -> ActorWeights:
    """The snapshot of ``model`` that ``ops`` acts on. Torch's holds the model's tensors
    themselves plus what is derived from them, numpy's copies: take a new one after new
    weights or normaliser statistics."""
    rows, norm = ops.actor_rows, model.normalizer
    weights = [ops.take(w, rows) for w in model.net.weights]
    log_std = ops.take(model.log_std)
    std = ops.exp(log_std)
    return ActorWeights(
        weights=weights, biases=[ops.take(b, rows) for b in model.net.biases],
        members=int(weights[0].shape[0]), normalize=bool(norm.enabled), clip=float(norm.clip),
        obs_mean=ops.take(norm.mean), obs_denom=obs_denominator(ops, ops.take(norm.var)),
        std=std, gauss=ops.gaussian_terms(log_std, std), mask=ops.float_mask(model.param_mask),
        k_dim=model.num_discrete, p_dim=model.num_params)


def obs_denominator(ops: ArrayOps, var: Array) -> Array:
    """The normaliser's scale ``sqrt(var + 1e-8)`` (float64)."""
    return ops.sqrt(var + OBS_VAR_EPS)


def normalize(ops: ArrayOps, x: Array, mean: Array, denom: Array, clip: float) -> Array:
    """``(x - mean) / denom`` in float64, clipped to ``[-clip, clip]``, in ``x``'s dtype."""
    return ops.cast(((ops.float64(x) - mean) / denom).clip(-clip, clip), x)


def layer_stack(ops: ArrayOps, h: Array, weights: Sequence[Array],
                biases: Sequence[Array]) -> Array:
    """Every member's MLP at once: a batched linear layer per depth, ReLU between."""
    # (an indexed loop: measurably cheaper per call than enumerate(zip(...)) here)
    last = len(weights) - 1
    for i in range(last + 1):
        h = ops.linear(h, weights[i], biases[i])
        if i < last:
            h = ops.relu(h)
    return h


def member_outputs(ops: ArrayOps, w: ActorWeights, x: Array) -> Array:
    """Raw observations ``x (N, D)`` -> every member's output ``(members, N, width)``."""
    if w.normalize:
        x = normalize(ops, x, w.obs_mean, w.obs_denom, w.clip)
    return layer_stack(ops, ops.broadcast(x, w.members), w.weights, w.biases)


def actor_heads(ops: ArrayOps, h: Array, k_dim: int, p_dim: int) -> tuple[Array, Array]:
    """``(log pi_d (N, K), tanh mean (N, P))`` from the members' outputs ``h``."""
    mean = ops.tanh(h[CONTINUOUS_ACTOR, :, :p_dim])
    return ops.log_softmax(h[DISCRETE_ACTOR, :, :k_dim]), mean


def actor_forward(ops: ArrayOps, w: ActorWeights, x: Array) -> tuple[Array, Array, Array]:
    """Raw observations ``x (N, D)`` -> ``(member outputs, log pi_d, tanh mean)``."""
    h = member_outputs(ops, w, x)
    return (h, *actor_heads(ops, h, w.k_dim, w.p_dim))


def sample(ops: ArrayOps, log_pi: Array, mean: Array, std: Array, draws: Any
           ) -> tuple[Array, Array]:
    """``k ~ pi_d`` then every parameter ``p ~ N(mean, std)``, used by ``k`` or not."""
    k = ops.sample_discrete(log_pi, draws)
    p = ops.standard_normal(mean, draws)
    p *= std  # in place: mean + noise * std without temporaries
    p += mean
    return k, p


def mode(log_pi: Array, mean: Array) -> tuple[Array, Array]:
    """The deterministic action: argmax discrete, mean parameters."""
    return log_pi.argmax(-1), mean


def log_probs(ops: ArrayOps, log_pi: Array, mean: Array, gauss: tuple[Array, Array],
              mask: Array, k: Array, p: Array) -> tuple[Array, Array]:
    """``(log pi_d(k), log pi_c(p_used))``: Eq. 12 sums the log-density of the parameters
    ``k`` uses (``mask[k]``)."""
    return ops.pick(log_pi, k), (ops.log_density(p, mean, gauss) * ops.rows(mask, k)).sum(-1)


def act(ops: ArrayOps, w: ActorWeights, obs: np.ndarray, deterministic: bool,
        draws: Any) -> tuple[ActorSample, Array]:
    """Actions for raw observations ``obs (N, D)``, sampled from ``draws`` or the mode, with
    their behaviour log-probabilities; and the members' outputs (the critics' values)."""
    h, log_pi, mean = actor_forward(ops, w, ops.observations(obs))
    k, p = mode(log_pi, mean) if deterministic else sample(ops, log_pi, mean, w.std, draws)
    return ops.result(k, p, *log_probs(ops, log_pi, mean, w.gauss, w.mask, k, p)), h


# -- the backends ----------------------------------------------------------------------------
class TorchOps:
    """Training's operations (autograd goes through them) and the torch actor's."""

    actor_rows: tuple[int, ...] | None = None
    """All members: the critics run inside the same batched kernel (dropping them would
    change its shape and so, possibly, its rounding)."""

    def take(self, t: torch.Tensor, rows: tuple[int, ...] | None = None) -> torch.Tensor:
        # No copy (a snapshot is refreshed after a weight change). With autograd on (the
        # training forward) the tensor itself, so gradients reach the parameters; else a
        # detached view, cheaper to dispatch when acting.
        t = t if rows is None else t[list(rows)]
        return t if torch.is_grad_enabled() else t.detach()

    exp = staticmethod(torch.exp)
    sqrt = staticmethod(torch.sqrt)

    def gaussian_terms(self, log_std: torch.Tensor, std: torch.Tensor
                       ) -> tuple[torch.Tensor, torch.Tensor]:
        return log_std, std

    def float_mask(self, param_mask: torch.Tensor) -> torch.Tensor:
        return param_mask.to(dtype=torch.float32)

    def observations(self, obs: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32))

    def float64(self, x: torch.Tensor) -> torch.Tensor:
        return x.double()

    def cast(self, x: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        return x.to(like.dtype)

    def broadcast(self, x: torch.Tensor, members: int) -> torch.Tensor:
        return x.expand(members, -1, -1)  # a new leading dimension, stride 0

    def linear(self, h: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(b, h, w)

    relu = staticmethod(torch.relu)

    def log_softmax(self, logits: torch.Tensor) -> torch.Tensor:
        return logits - logits.logsumexp(dim=-1, keepdim=True)

    tanh = staticmethod(torch.tanh)

    def sample_discrete(self, log_pi: torch.Tensor, draws: torch.Generator | None
                        ) -> torch.Tensor:
        return torch.multinomial(log_pi.exp(), 1, generator=draws).squeeze(-1)

    def standard_normal(self, like: torch.Tensor, draws: torch.Generator | None
                        ) -> torch.Tensor:
        return torch.randn(like.shape, generator=draws, dtype=like.dtype)

    def pick(self, log_pi: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        return log_pi.gather(-1, k.unsqueeze(-1)).squeeze(-1)

    def rows(self, mask: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        return mask.index_select(0, k)  # mask[k], with less indexing overhead

    def log_density(self, p: torch.Tensor, mean: torch.Tensor,
                    gauss: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        log_std, std = gauss
        z = (p - mean) / std
        return -0.5 * z * z - log_std - LOG_SQRT_2PI

    def result(self, k: torch.Tensor, p: torch.Tensor, log_d: torch.Tensor,
               log_c: torch.Tensor) -> ActorSample:
        # (float32 -> float64 is exact: numpy's conversion costs less than torch's)
        return ActorSample(k.numpy().astype(np.int64), p.numpy().astype(np.float32),
                           log_d.numpy().astype(np.float64), log_c.numpy().astype(np.float64))


_ZERO32 = np.float32(0.0)


class NumpyOps:
    """The numpy actor's operations: float32 network, float64 log-probabilities."""

    actor_rows: tuple[int, ...] | None = (DISCRETE_ACTOR, CONTINUOUS_ACTOR)

    def __init__(self) -> None:
        self._row_index: dict[int, np.ndarray] = {}
        """``np.arange(n)`` per batch size seen (read-only; built once, not per call)."""

    def take(self, t: torch.Tensor, rows: tuple[int, ...] | None = None) -> np.ndarray:
        if rows is None:
            return t.detach().numpy().copy()
        # torch's copy of the rows, kept: its memory is 64-byte aligned (faster matmuls)
        return np.ascontiguousarray(t.detach()[list(rows)].numpy())

    exp = staticmethod(np.exp)
    sqrt = staticmethod(np.sqrt)

    def gaussian_terms(self, log_std: np.ndarray, std: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
        # 1 / std and Eq. 12's constant terms, in float64
        log_std64 = log_std.astype(np.float64)
        return np.exp(-log_std64), -log_std64 - LOG_SQRT_2PI

    def float_mask(self, param_mask: torch.Tensor) -> np.ndarray:
        return param_mask.numpy().astype(np.float64)

    def observations(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(obs, dtype=np.float32)

    def float64(self, x: np.ndarray) -> np.ndarray:
        return x  # x - mean (float64) promotes x to float64, exactly, without a copy

    def cast(self, x: np.ndarray, like: np.ndarray) -> np.ndarray:
        return x.astype(like.dtype)

    def broadcast(self, x: np.ndarray, members: int) -> np.ndarray:
        return x[None]  # np.matmul broadcasts it over the members

    def linear(self, h: np.ndarray, w: np.ndarray, b: np.ndarray) -> np.ndarray:
        h = np.matmul(h, w)
        h += b
        return h

    def relu(self, h: np.ndarray) -> np.ndarray:
        return np.maximum(h, _ZERO32, out=h)  # (a float32 zero: no scalar conversion per call)

    def log_softmax(self, logits: np.ndarray) -> np.ndarray:
        logits = logits.astype(np.float64)
        top = logits.max(axis=-1, keepdims=True)
        return logits - (top + np.log(np.exp(logits - top).sum(axis=-1, keepdims=True)))

    tanh = staticmethod(np.tanh)

    def sample_discrete(self, log_pi: np.ndarray, draws: np.random.Generator) -> np.ndarray:
        # inverse CDF: the number of cumulative probabilities <= u is the sampled k
        # (min(., K - 1) for a u above a last cdf rounded below 1)
        below = np.exp(log_pi).cumsum(axis=-1) <= draws.random((len(log_pi), 1))
        return np.minimum(below.sum(axis=-1), log_pi.shape[-1] - 1)

    def standard_normal(self, like: np.ndarray, draws: np.random.Generator) -> np.ndarray:
        return draws.standard_normal(like.shape, dtype=like.dtype)

    def pick(self, log_pi: np.ndarray, k: np.ndarray) -> np.ndarray:
        index = self._row_index.get(len(k))
        if index is None:
            index = self._row_index[len(k)] = np.arange(len(k))
            index.setflags(write=False)
        return log_pi[index, k]

    def rows(self, mask: np.ndarray, k: np.ndarray) -> np.ndarray:
        return mask.take(k, axis=0)  # mask[k], with less indexing overhead

    def log_density(self, p: np.ndarray, mean: np.ndarray,
                    gauss: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        inv_std, log_norm = gauss
        z = np.subtract(p, mean, dtype=np.float64)
        z *= inv_std
        per_param = -0.5 * z
        per_param *= z
        per_param += log_norm
        return per_param

    def result(self, k: np.ndarray, p: np.ndarray, log_d: np.ndarray, log_c: np.ndarray
               ) -> ActorSample:
        return ActorSample(k, p, log_d, log_c)


TORCH: ArrayOps = TorchOps()
NUMPY: ArrayOps = NumpyOps()


# -- actors that keep a snapshot -------------------------------------------------------------
class _SnapshotActor:
    ops: ClassVar[ArrayOps]

    def __init__(self, model: HybridActorCritic):
        self.model = model
        self.refresh()

    def refresh(self) -> None:
        """Re-read the weights and the normaliser (call after ``load_state_dict``)."""
        with torch.inference_mode():
            self.weights = actor_weights(self.model, self.ops)

    def forward(self, obs: np.ndarray) -> tuple[Array, Array]:
        """``obs (N, D)`` raw -> ``(log pi_d (N, K), tanh mean (N, P))``."""
        with torch.inference_mode():
            return actor_forward(self.ops, self.weights, self.ops.observations(obs))[1:]


class TorchActor(_SnapshotActor):
    """``HybridActorCritic.act`` without its per-call overhead, bit for bit the same actions
    (the ROS policy node's actor); :meth:`refresh` after new weights."""

    ops = TORCH

    def act(self, obs: np.ndarray, deterministic: bool = False,
            generator: torch.Generator | None = None) -> ActorSample:
        with torch.inference_mode():
            return act(TORCH, self.weights, obs, deterministic, generator)[0]


class NumpyActor(_SnapshotActor):
    """The two actors in numpy (``rollout_actor="numpy"``); :meth:`refresh` after new
    weights."""

    ops = NUMPY

    def act(self, obs: np.ndarray, deterministic: bool = False,
            rng: np.random.Generator | None = None) -> ActorSample:
        """Sampled from ``rng`` (inverse CDF for ``k``, one standard normal per parameter),
        or the mode if ``deterministic``."""
        if rng is None and not deterministic:
            rng = np.random.default_rng()
        return act(NUMPY, self.weights, obs, deterministic, rng)[0]

"""What the off-policy baselines (PADDPG-Lag, PDQN-Rco) share.

* :func:`mlp`: the networks' building block (ReLU MLPs with Table 2's hidden sizes); every
  network normalises observations with :class:`chpo_core.networks.ObsNormalizer` (running
  mean and std, as CHPO), frozen within an epoch and updated at its end from the epoch's
  observations (:meth:`OffPolicyAlgorithm.update_normalizers`). The task's observation
  bounds are no substitute: Moving's speed bound is 100.5 where the speeds that matter are
  0 to 0.5, so a bounds-scaled speed hardly varies (measured: neither method learned with it);
* :func:`invert_gradients`: Hausknecht & Stone's (2016) inverting gradients for bounded
  outputs;
* :func:`linear_schedule`, :func:`polyak_update`, :func:`td_loss` (MSE or Huber);
* :func:`mix_monte_carlo`: the critics' mixed target ``beta G + (1 - beta) y_TD``
  (Hausknecht & Stone's mixing of the on-policy Monte-Carlo return ``G`` into the
  off-policy target; MP-DQN's n-step P-DQN and PA-DDPG agents), with ``G`` from the replay
  buffer (:meth:`chpo_core.replay.ReplayBuffer.finish_episodes`, filled when an episode
  terminates; rows without it take the TD target alone);
* :class:`OffPolicyHyper`: the per-algorithm settings (replay size and batch, update rate,
  learning rates, tau, exploration decay, n-step, Monte-Carlo mixing, greedy envs) of
  :data:`chpo_core.config.OFFPOLICY_DEFAULTS` where the config leaves them ``None``;
* :class:`OffPolicyAlgorithm`: the epoch loop around an algorithm's ``explore`` and
  ``update`` (vectorised env, replay buffer, update schedule, the once-per-epoch Lagrange
  multiplier update, the ``progress.csv`` row, resumable checkpoints).

One epoch (:meth:`OffPolicyAlgorithm.train_epoch`) is ``rollout_steps`` steps of the
``num_envs`` envs (``steps_per_epoch`` env steps). At every step the behaviour policy acts
(:meth:`explore`: epsilon-greedy on the discrete action plus Gaussian noise on the
parameters, both annealed linearly over ``epsilon_steps`` env steps; the first
``floor(greedy_fraction N)`` envs act greedily, epsilon 0 and no noise), the ``N``
transitions go into the replay buffer with ``s' = info["final_obs"]`` (the true last
observation where an episode ended; a terminated episode's rows then get their Monte-Carlo
returns), and once ``learning_starts`` env steps are stored the algorithm takes
``updates_per_step`` gradient steps per env step (a fractional credit carries over) on
minibatches of ``n_step``-step transitions. At the end of the epoch the multiplier
``lambda`` is updated once from the mean undiscounted episodic cost
(:mod:`chpo_core.constraint`'s estimate, as for HPPO-Lag; :mod:`chpo_core.lagrange`) of the
greedy envs' episodes if there are any (the policy being learned and evaluated: RCPO's
constraint is on that policy's own cost), else of every episode; the next epoch's updates
use the new ``lambda``. ``progress.csv`` has the greedy envs' episodes in
``charts/greedy_*``.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Sequence
from itertools import pairwise
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from chpo_core.checkpoint import env_state_dict, load_env_state
from chpo_core.config import OFFPOLICY_DEFAULTS, TrainConfig
from chpo_core.constraint import EpisodicCostEstimator, cost_columns
from chpo_core.lagrange import make_multiplier
from chpo_core.networks import HIDDEN_SIZES, ObsNormalizer
from chpo_core.replay import ReplayBatch, ReplayBuffer
from chpo_core.tasks import HybridTask, HybridVectorEnv, make_task

__all__ = ["HIDDEN_SIZES", "HybridAction", "ObsNormalizer", "OffPolicyAlgorithm",
           "OffPolicyHyper", "invert_gradients", "linear_schedule", "mix_monte_carlo", "mlp",
           "perturb", "polyak_update", "td_loss"]


class HybridAction(NamedTuple):
    """What the off-policy actors' ``act`` returns (an ``algos.base.ActionBatch``)."""

    k: np.ndarray
    """``(N,)`` int64 discrete actions."""
    p: np.ndarray
    """``(N, P)`` float32 parameters in ``[-1, 1]``."""


# -- networks ------------------------------------------------------------------------------------
def mlp(in_dim: int, hidden: Sequence[int], out_dim: int, out_gain: float = 1.0) -> nn.Sequential:
    """``in_dim -> hidden... -> out_dim`` ReLU MLP; orthogonal init (gain sqrt 2, output
    layer ``out_gain``), zero biases (as :class:`chpo_core.networks.EnsembleMLP`)."""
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


# -- pure helpers --------------------------------------------------------------------------------
def invert_gradients(grad: torch.Tensor, value: torch.Tensor, low: float = -1.0,
                     high: float = 1.0) -> torch.Tensor:
    """Hausknecht & Stone's inverting gradients for an output bounded to ``[low, high]``.

    ``grad`` is the *ascent* direction ``dJ/dp`` of the objective at the output ``value``.
    A component that would increase ``p`` (``grad > 0``) is scaled by
    ``(high - p) / (high - low)``, one that would decrease it by ``(p - low) / (high - low)``:
    the step shrinks as ``p`` nears the bound it moves toward, and flips sign once ``p`` is
    beyond it (the factor is negative there), pushing ``p`` back into range.
    """
    span = high - low
    return torch.where(grad > 0, grad * (high - value) / span, grad * (value - low) / span)


def perturb(k: torch.Tensor, p: torch.Tensor, num_discrete: int, epsilon: float, sigma: float,
            generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Stochastic evaluation (``chpo eval --stochastic``): a uniformly random discrete action
    with probability ``epsilon``, Gaussian noise of std ``sigma`` on the parameters."""
    n = len(k)
    random = torch.rand(n, generator=generator) < epsilon
    k = torch.where(random, torch.randint(num_discrete, (n,), generator=generator), k)
    p = (p + sigma * torch.randn(p.shape, generator=generator)).clamp(-1.0, 1.0)
    return k, p


def td_loss(q: torch.Tensor, target: torch.Tensor, huber: bool = False) -> torch.Tensor:
    """The critics' regression loss: MSE, or Huber (smooth-L1, delta 1) if ``huber``."""
    return F.smooth_l1_loss(q, target) if huber else F.mse_loss(q, target)


def mix_monte_carlo(td_target: torch.Tensor, mc_return: torch.Tensor, beta: float
                    ) -> torch.Tensor:
    """``beta G + (1 - beta) y_TD`` where the Monte-Carlo return ``G`` is known (finite),
    ``y_TD`` elsewhere (an episode still running or truncated); ``beta = 0``: ``y_TD``."""
    if beta == 0.0:
        return td_target
    known = torch.isfinite(mc_return)
    mixed = (1.0 - beta) * td_target + beta * torch.where(known, mc_return, 0.0)
    return torch.where(known, mixed, td_target)


def linear_schedule(start: float, end: float, steps: int, t: int) -> float:
    """``start`` at ``t = 0``, linearly to ``end`` at ``t = steps``, then ``end``."""
    if steps <= 0 or t >= steps:
        return end
    return start + (end - start) * t / steps


@torch.no_grad()
def polyak_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """``theta' <- tau theta + (1 - tau) theta'`` for every parameter (buffers copied)."""
    for p_target, p_source in zip(target.parameters(), source.parameters(), strict=True):
        p_target.mul_(1.0 - tau).add_(p_source, alpha=tau)
    for b_target, b_source in zip(target.buffers(), source.buffers(), strict=True):
        b_target.copy_(b_source)


# -- the epoch loop ------------------------------------------------------------------------------
class OffPolicyHyper(NamedTuple):
    """The per-algorithm off-policy settings of a resolved config (``None`` there means the
    algorithm's default, :data:`chpo_core.config.OFFPOLICY_DEFAULTS`), as plain numbers."""

    replay_size: int
    replay_batch_size: int
    updates_per_step: float
    actor_lr: float
    critic_lr: float
    tau: float
    epsilon_steps: int
    mc_beta: float
    n_step: int
    greedy_fraction: float

    @classmethod
    def from_config(cls, cfg: TrainConfig) -> OffPolicyHyper:
        defaults = OFFPOLICY_DEFAULTS.get(cfg.algo, {})
        values: dict[str, Any] = {}
        for name in cls._fields:
            value = getattr(cfg, name)
            values[name] = defaults.get(name) if value is None else value
            if values[name] is None:
                raise ValueError(f"{name} is not set and {cfg.algo!r} has no default for it")
        return cls(**values)


class OffPolicyAlgorithm:
    """Shared epoch loop; a subclass builds its networks and defines :meth:`explore`,
    :meth:`update`, :meth:`networks` and :meth:`optimizers` (see the module docstring)."""

    action_dim: int
    """Width of the continuous action vector the replay buffer stores."""

    def __init__(self, config: TrainConfig):
        # Imported here: chpo_core.algos imports the algorithms, which import this module.
        from chpo_core.algos.chpo import TRAIN_SEED_STRIDE

        self.config = cfg = config.resolved()
        assert cfg.num_envs is not None and cfg.rollout_steps is not None  # resolved
        self.hyper = OffPolicyHyper.from_config(cfg)
        torch.set_num_threads(cfg.torch_threads)
        torch.manual_seed(cfg.seed)
        self.task: HybridTask[Any] = make_task(cfg.task, **cfg.task_kwargs())
        spec = self.task.spec
        if len(cfg.cost_limits) != spec.num_costs:
            raise ValueError(f"cost_limits must have one entry per cost signal {spec.cost_names}, "
                             f"got {list(cfg.cost_limits)}")
        self.cost_limits = np.asarray(cfg.cost_limits)
        self.env = HybridVectorEnv(self.task, num_envs=cfg.num_envs)
        self.obs, _ = self.env.reset(
            seed=[TRAIN_SEED_STRIDE * cfg.seed + i for i in range(cfg.num_envs)])
        self.explore_rng = np.random.default_rng([cfg.seed, 1])
        self.replay_rng = np.random.default_rng([cfg.seed, 2])
        self.cost_estimator = EpisodicCostEstimator(spec.num_costs, cfg.cost_min_episodes,
                                                    cfg.cost_window)
        self.multiplier = make_multiplier(self.multiplier_config(), spec.num_costs)
        self.global_step = 0
        self.epoch = 0
        self.updates = 0
        self.update_credit = 0.0
        self.recent_returns: deque[float] = deque(maxlen=100)
        self.build()  # networks and optimisers (subclass)
        self.replay = ReplayBuffer(self.hyper.replay_size, spec.obs_dim, self.action_dim,
                                   spec.num_costs)

    # -- subclass hooks ----------------------------------------------------------------------------
    def build(self) -> None:
        raise NotImplementedError

    def multiplier_config(self) -> Any:
        """The config :func:`~chpo_core.lagrange.make_multiplier` reads (the run's config)."""
        return self.config

    def explore(self, obs: np.ndarray, epsilon: float | np.ndarray, sigma: float | np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Behaviour actions ``(k (N,), p (N, P) in [-1, 1], stored action vector (N, D))``;
        ``epsilon`` and ``sigma`` are scalars or one per row."""
        raise NotImplementedError

    def update(self, batch: ReplayBatch) -> dict[str, float]:
        """One gradient step of every network on ``batch``; returns the losses."""
        raise NotImplementedError

    def networks(self) -> dict[str, nn.Module]:
        """Every module whose weights the checkpoint holds (online and target)."""
        raise NotImplementedError

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        raise NotImplementedError

    # -- exploration schedule ----------------------------------------------------------------------
    def epsilon(self) -> float:
        cfg = self.config
        return linear_schedule(cfg.epsilon_start, cfg.epsilon_end, self.hyper.epsilon_steps,
                               self.global_step)

    def noise_sigma(self) -> float:
        cfg = self.config
        return linear_schedule(cfg.noise_sigma_start, cfg.noise_sigma_end,
                               self.hyper.epsilon_steps,
                               self.global_step)

    # -- one epoch ---------------------------------------------------------------------------------
    def train_epoch(self) -> dict[str, Any]:
        """Collect ``steps_per_epoch`` env steps, learning as they come; update lambda once."""
        from chpo_core.algos.chpo import EpisodeTally

        cfg = self.config
        assert cfg.num_envs is not None and cfg.rollout_steps is not None  # resolved
        started = time.perf_counter()
        update_seconds = 0.0
        self.cost_estimator.start_epoch()
        episodes = EpisodeTally()
        greedy_episodes = EpisodeTally()  # those of the greedy envs (if any)
        num_greedy = self.num_greedy_envs()
        seen: list[np.ndarray] = []
        sums: dict[str, float] = {}
        count = 0
        for _ in range(cfg.rollout_steps):
            seen.append(self.obs)
            epsilon = np.full(cfg.num_envs, self.epsilon())
            sigma = np.full(cfg.num_envs, self.noise_sigma())
            epsilon[:num_greedy] = sigma[:num_greedy] = 0.0  # the greedy envs
            k, p, action = self.explore(self.obs, epsilon, sigma)
            step = self.env.step(k, p)
            info = step.info
            ended = np.flatnonzero(info["done"])
            if ended.size:
                episodes.add(info["episode_return"][ended], info["episode_cost"][ended],
                             info["episode_length"][ended], info["success"][ended])
                greedy = ended[ended < num_greedy]
                greedy_episodes.add(info["episode_return"][greedy], info["episode_cost"][greedy],
                                    info["episode_length"][greedy], info["success"][greedy])
            self.replay.add(self.obs, k, action, step.reward, step.cost, info["final_obs"],
                            step.terminated, info["done"])
            finished = np.flatnonzero(step.terminated)
            if finished.size and self.hyper.mc_beta > 0:
                self.replay.finish_episodes(finished, info["episode_length"][finished],
                                            cfg.gamma)
            self.obs = step.obs
            self.global_step += cfg.num_envs
            if self.global_step < cfg.learning_starts:
                continue
            self.update_credit += cfg.num_envs * self.hyper.updates_per_step
            t0 = time.perf_counter()
            while self.update_credit >= 1.0:
                self.update_credit -= 1.0
                batch = self.replay.sample(self.hyper.replay_batch_size, self.replay_rng,
                                           self.hyper.n_step, cfg.gamma)
                losses = self.update(batch)
                self.updates += 1
                for key, value in losses.items():
                    sums[key] = sums.get(key, 0.0) + value
                count += 1
            update_seconds += time.perf_counter() - t0
        # The multiplier follows the cost of the policy being learned: the greedy envs' where
        # there are any (RCPO's constraint is on pi itself, not on its epsilon-greedy
        # behaviour), else every episode's.
        constrained = greedy_episodes if num_greedy else episodes
        if constrained.costs:
            self.cost_estimator.add(np.asarray(constrained.costs))
        self.recent_returns.extend(episodes.returns)
        self.update_normalizers(np.concatenate(seen))
        estimate = self.cost_estimator.estimate()
        self.multiplier.update(estimate.mean_cost, self.cost_limits)  # used from next epoch
        self.epoch += 1
        stats = episodes.stats(len(self.cost_limits))
        row: dict[str, Any] = {
            "epoch": self.epoch,
            "global_step": self.global_step,
            "charts/episodes": stats["episodes"],
            "charts/episodic_return": stats["episodic_return"],
            "charts/episodic_length": stats["episodic_length"],
            "charts/success_rate": stats["success_rate"],
            **{f"charts/greedy_{key}": (float(value[0]) if key == "episodic_cost" else value)
               for key, value in greedy_episodes.stats(len(self.cost_limits)).items()},
            "charts/epsilon": self.epsilon(),
            "charts/noise_sigma": self.noise_sigma(),
            "charts/updates": self.updates,
            "switch/branch": "lagrangian",
            "switch/cost_index": -1,
            "switch/estimate_episodes": estimate.episodes,
            "switch/estimate_source": estimate.source,
            "switch/ca_ratio": float("nan"),
        }
        row.update(cost_columns(self.task.spec.cost_names, stats["episodic_cost"], estimate,
                                self.cost_limits))
        lam = self.multiplier.value
        for i, name in enumerate(self.task.spec.cost_names):
            row["lagrange/multiplier" + ("" if i == 0 else f"_{name}")] = float(lam[i])
        for key in self.loss_keys():
            row[key] = sums[key] / count if count else float("nan")
        elapsed = time.perf_counter() - started
        row["time/rollout_s"] = elapsed - update_seconds
        row["time/update_s"] = update_seconds
        return row

    def num_greedy_envs(self) -> int:
        """``floor(greedy_fraction * num_envs)`` (robust to the product's rounding)."""
        assert self.config.num_envs is not None  # resolved
        return math.floor(self.hyper.greedy_fraction * self.config.num_envs + 1e-9)

    def update_normalizers(self, obs: np.ndarray) -> None:
        """Merge the epoch's observations into every network's (and target's) normaliser,
        so all of them normalise identically."""
        for net in self.networks().values():
            for module in net.modules():
                if isinstance(module, ObsNormalizer):
                    module.update(obs)

    def loss_keys(self) -> tuple[str, ...]:
        """The ``losses/*`` columns (fixed, so rows before ``learning_starts`` have them)."""
        raise NotImplementedError

    # -- checkpoints -------------------------------------------------------------------------------
    actor_class: Any = None
    """The subclass's actor module (``from_architecture``, ``architecture``, ``act``)."""
    model: Any
    """The subclass's actor instance (what evaluation runs and checkpoints save)."""

    @property
    def actor(self) -> Any:
        return self.model

    @classmethod
    def actor_from_state(cls, state: dict[str, Any]) -> Any:
        actor = cls.actor_class.from_architecture(state["architecture"])
        actor.load_state_dict(state["networks"]["actor"])
        return actor.eval()

    def architecture(self) -> dict[str, Any]:
        return self.model.architecture()

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume bit-identically, replay buffer and every RNG included
        (tensors and plain values: ``torch.load(weights_only=True)`` loads it)."""
        return {
            "config": self.config.to_dict(),
            "architecture": self.architecture(),
            "networks": {name: net.state_dict() for name, net in self.networks().items()},
            "optimizers": {name: opt.state_dict() for name, opt in self.optimizers().items()},
            "counters": {"global_step": self.global_step, "epoch": self.epoch,
                         "updates": self.updates, "update_credit": self.update_credit},
            "env": env_state_dict(self.env, self.obs),
            "replay": self.replay.state_dict(),
            "rng": {"explore": self.explore_rng.bit_generator.state,
                    "replay": self.replay_rng.bit_generator.state,
                    "torch": torch.get_rng_state()},
            "multiplier": self.multiplier.state_dict(),
            "cost_estimator": self.cost_estimator.state_dict(),
            "recent": {"returns": list(self.recent_returns)},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for name, net in self.networks().items():
            net.load_state_dict(state["networks"][name])
        for name, opt in self.optimizers().items():
            opt.load_state_dict(state["optimizers"][name])
        counters = state["counters"]
        self.global_step = int(counters["global_step"])
        self.epoch = int(counters["epoch"])
        self.updates = int(counters["updates"])
        self.update_credit = float(counters["update_credit"])
        self.obs = load_env_state(self.env, state["env"])
        self.replay.load_state_dict(state["replay"])
        self.explore_rng.bit_generator.state = state["rng"]["explore"]
        self.replay_rng.bit_generator.state = state["rng"]["replay"]
        torch.set_rng_state(state["rng"]["torch"])
        self.multiplier.load_state_dict(state["multiplier"])
        self.cost_estimator.load_state_dict(state["cost_estimator"])
        self.recent_returns.clear()
        self.recent_returns.extend(state["recent"]["returns"])

"""The off-policy family's base: the epoch loop PADDPG-Lag and PDQN-Rco share.

:class:`OffPolicyAlgorithm` runs the epoch around an algorithm's hooks (``build``,
``explore``, ``update``, ``networks``, ``optimizers``, ``loss_keys``): the vectorised env, the
replay buffer, the update schedule, the once-per-epoch Lagrange multiplier update, the
``progress.csv`` row and resumable checkpoints. :class:`OffPolicyHyper` holds the
per-algorithm settings (replay size and batch, update rate, learning rates, tau, exploration
decay, n-step, Monte-Carlo mixing, greedy envs) of :data:`chpo_core.config.OFFPOLICY_DEFAULTS`
where the config leaves them ``None``; :func:`linear_schedule` anneals the exploration;
:class:`OffPolicyActor` (with :class:`HybridAction` and :func:`perturb`) is what the two
actors share. The networks' building blocks (:func:`~chpo_core.networks.mlp`,
:func:`~chpo_core.networks.polyak_update`) live in :mod:`chpo_core.networks`, the pure loss
helpers (:func:`~chpo_core.losses.td_loss`, :func:`~chpo_core.losses.mix_monte_carlo`,
:func:`~chpo_core.losses.invert_gradients`) in :mod:`chpo_core.losses`.

Every network normalises observations with :class:`chpo_core.networks.ObsNormalizer`
(running mean and std, as CHPO), frozen within an epoch and updated at its end from the
epoch's observations (:meth:`OffPolicyAlgorithm.update_normalizers`). The task's observation
bounds are no substitute: Moving's speed bound is 100.5 where the speeds that matter are 0 to
0.5, so a bounds-scaled speed hardly varies (measured: neither method learned with it).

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
from typing import Any, NamedTuple, Self

import numpy as np
import torch
from torch import nn

from chpo_core.algos.base import start_run
from chpo_core.algos.episodes import EpisodeTally, RecentEpisodes, episode_columns, switch_columns
from chpo_core.checkpoint import env_state_dict, load_env_state
from chpo_core.config import OFFPOLICY_DEFAULTS, TrainConfig
from chpo_core.constraint import EpisodicCostEstimator, cost_columns
from chpo_core.lagrange import make_multiplier, multiplier_columns
from chpo_core.networks import HIDDEN_SIZES, ObsNormalizer
from chpo_core.replay import ReplayBatch, ReplayBuffer

__all__ = ["HybridAction", "OffPolicyActor", "OffPolicyAlgorithm", "OffPolicyHyper",
           "actor_arguments", "linear_schedule", "perturb"]


class HybridAction(NamedTuple):
    """What the off-policy actors' ``act`` returns (an ``algos.base.ActionBatch``)."""

    k: np.ndarray
    """``(N,)`` int64 discrete actions."""
    p: np.ndarray
    """``(N, P)`` float32 parameters in ``[-1, 1]``."""


def perturb(k: torch.Tensor, p: torch.Tensor, num_discrete: int, epsilon: float, sigma: float,
            generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Stochastic evaluation (``chpo eval --stochastic``): a uniformly random discrete action
    with probability ``epsilon``, Gaussian noise of std ``sigma`` on the parameters."""
    n = len(k)
    random = torch.rand(n, generator=generator) < epsilon
    k = torch.where(random, torch.randint(num_discrete, (n,), generator=generator), k)
    p = (p + sigma * torch.randn(p.shape, generator=generator)).clamp(-1.0, 1.0)
    return k, p


class OffPolicyActor(nn.Module):
    """What both off-policy actors share: the task's observation bounds and action sizes,
    their hidden sizes, the exploration of stochastic evaluation (the training run's final
    epsilon and sigma), the observation normaliser, :meth:`act` around the method's
    :meth:`greedy` action, and the checkpoint's ``architecture`` entry."""

    def __init__(self, obs_low: np.ndarray, obs_high: np.ndarray, num_discrete: int,
                 num_params: int, hidden: tuple[int, ...] = HIDDEN_SIZES,
                 explore_epsilon: float = 0.0, explore_sigma: float = 0.0):
        super().__init__()
        self.num_discrete, self.num_params = num_discrete, num_params
        self.obs_low, self.obs_high = np.asarray(obs_low), np.asarray(obs_high)
        self.hidden = tuple(hidden)
        self.explore_epsilon, self.explore_sigma = explore_epsilon, explore_sigma
        self.normalizer = ObsNormalizer(len(obs_low))

    def greedy(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The deterministic action ``(k (B,), p (B, P) in [-1, 1])`` of ``obs``."""
        raise NotImplementedError

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = True,
            generator: torch.Generator | None = None) -> HybridAction:
        """:meth:`greedy` (``deterministic=False``: :func:`perturb`-ed with the training
        run's final epsilon and sigma, drawn from ``generator``)."""
        k, p = self.greedy(torch.as_tensor(np.asarray(obs, dtype=np.float32)))
        if not deterministic:
            k, p = perturb(k, p, self.num_discrete, self.explore_epsilon, self.explore_sigma,
                           generator)
        return HybridAction(k.numpy().astype(np.int64), p.numpy().astype(np.float32))

    def architecture(self) -> dict[str, Any]:
        return {"obs_low": self.obs_low.tolist(), "obs_high": self.obs_high.tolist(),
                "num_discrete": self.num_discrete, "num_params": self.num_params,
                "hidden": list(self.hidden), "explore_epsilon": self.explore_epsilon,
                "explore_sigma": self.explore_sigma}

    @classmethod
    def from_architecture(cls, arch: dict[str, Any]) -> Self:
        return cls(**actor_arguments(arch))


def actor_arguments(arch: dict[str, Any]) -> dict[str, Any]:
    """:class:`OffPolicyActor`'s constructor arguments from its ``architecture()``."""
    return {"obs_low": np.asarray(arch["obs_low"]), "obs_high": np.asarray(arch["obs_high"]),
            "num_discrete": arch["num_discrete"], "num_params": arch["num_params"],
            "hidden": tuple(arch["hidden"]), "explore_epsilon": arch["explore_epsilon"],
            "explore_sigma": arch["explore_sigma"]}


def linear_schedule(start: float, end: float, steps: int, t: int) -> float:
    """``start`` at ``t = 0``, linearly to ``end`` at ``t = steps``, then ``end``."""
    if steps <= 0 or t >= steps:
        return end
    return start + (end - start) * t / steps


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
    """The off-policy epoch loop; a method (PADDPG-Lag, PDQN-Rco) builds its networks and
    defines :meth:`explore`, :meth:`update`, :meth:`loss_keys`, :meth:`networks` and
    :meth:`optimizers` (see the module docstring)."""

    action_dim: int
    """Width of the continuous action vector the replay buffer stores."""

    def __init__(self, config: TrainConfig):
        self.config = cfg = config.resolved()
        self.hyper = OffPolicyHyper.from_config(cfg)
        self.task, self.cost_limits, env, obs = start_run(cfg)
        assert env is not None and obs is not None  # a built-in task: start_run made its envs
        self.env, self.obs = env, obs
        spec = self.task.spec
        self.explore_rng = np.random.default_rng([cfg.seed, 1])
        self.replay_rng = np.random.default_rng([cfg.seed, 2])
        self.cost_estimator = EpisodicCostEstimator(spec.num_costs, cfg.cost_min_episodes,
                                                    cfg.cost_window)
        self.multiplier = make_multiplier(self.multiplier_config(), spec.num_costs)
        self.global_step = 0
        self.epoch = 0
        self.updates = 0
        self.update_credit = 0.0
        self.recent = RecentEpisodes(with_costs=False)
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

    def loss_keys(self) -> tuple[str, ...]:
        """The ``losses/*`` columns (fixed, so rows before ``learning_starts`` have them)."""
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
                               self.hyper.epsilon_steps, self.global_step)

    # -- one epoch ---------------------------------------------------------------------------------
    def train_epoch(self) -> dict[str, Any]:
        """Collect ``steps_per_epoch`` env steps, learning as they come; update lambda once."""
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
            self.collect_step(num_greedy, episodes, greedy_episodes)
            if self.global_step < cfg.learning_starts:
                continue
            t0 = time.perf_counter()
            for losses in self.learn_step():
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
        self.recent.add(episodes)
        self.update_normalizers(np.concatenate(seen))
        estimate = self.cost_estimator.estimate()
        self.multiplier.update(estimate.mean_cost, self.cost_limits)  # used from next epoch
        self.epoch += 1
        num_costs = len(self.cost_limits)
        stats = episodes.stats(num_costs)
        row: dict[str, Any] = {
            **episode_columns(self.epoch, self.global_step, stats),
            **{f"charts/greedy_{key}": (float(value[0]) if key == "episodic_cost" else value)
               for key, value in greedy_episodes.stats(num_costs).items()},
            "charts/epsilon": self.epsilon(),
            "charts/noise_sigma": self.noise_sigma(),
            "charts/updates": self.updates,
            **switch_columns("lagrangian", -1, estimate, float("nan")),
        }
        row.update(cost_columns(self.task.spec.cost_names, stats["episodic_cost"], estimate,
                                self.cost_limits))
        row.update(multiplier_columns(self.task.spec.cost_names, self.multiplier.value))
        for key in self.loss_keys():
            row[key] = sums[key] / count if count else float("nan")
        elapsed = time.perf_counter() - started
        row["time/rollout_s"] = elapsed - update_seconds
        row["time/update_s"] = update_seconds
        return row

    def collect_step(self, num_greedy: int, episodes: EpisodeTally,
                     greedy_episodes: EpisodeTally) -> None:
        """One step of every env with the behaviour policy (the first ``num_greedy`` envs
        greedy), its transitions into the replay buffer, its ended episodes tallied."""
        cfg = self.config
        assert cfg.num_envs is not None  # resolved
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
            self.replay.finish_episodes(finished, info["episode_length"][finished], cfg.gamma)
        self.obs = step.obs
        self.global_step += cfg.num_envs

    def learn_step(self) -> list[dict[str, float]]:
        """The gradient steps one step of the envs earns (``updates_per_step`` per env step,
        the fraction carried over), each on a fresh replay minibatch; returns their losses."""
        cfg = self.config
        assert cfg.num_envs is not None  # resolved
        self.update_credit += cfg.num_envs * self.hyper.updates_per_step
        steps = []
        while self.update_credit >= 1.0:
            self.update_credit -= 1.0
            batch = self.replay.sample(self.hyper.replay_batch_size, self.replay_rng,
                                       self.hyper.n_step, cfg.gamma)
            steps.append(self.update(batch))
            self.updates += 1
        return steps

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
            "recent": self.recent.state_dict(),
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
        self.recent.load_state_dict(state["recent"])

"""One configuration dataclass for training, documented field by field.

The docstring under each field is its ``--help`` text (``chpo train --help``) and its ROS
parameter description, so they never drift apart. ``None`` means "the per-task default of
the paper" (:data:`TASK_DEFAULTS`), resolved by :meth:`TrainConfig.resolved`.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import math
import numbers
import types
import typing
from dataclasses import dataclass, field
from functools import cache
from itertools import pairwise
from typing import Any

from chpo_core.tasks import TASK_NAMES

ALGOS = ("chpo", "hpo", "hppo-lag", "paddpg-lag", "pdqn-rco")
"""The ``--algo`` choices; each maps to a class in :data:`chpo_core.algos.ALGORITHMS`."""

LAGRANGIAN_ALGOS = ("hppo-lag", "paddpg-lag", "pdqn-rco")
"""Algorithms with a Lagrange multiplier (:mod:`chpo_core.lagrange`)."""

COST_ADVANTAGES = ("normalize", "center")
"""Choices of ``TrainConfig.cost_advantage``."""

ROLLOUT_ACTORS = ("torch", "numpy")
"""Choices of ``TrainConfig.rollout_actor``."""

TASK_DEFAULTS: dict[str, dict[str, Any]] = {
    # Table 2: minibatch 320 for Moving/Sliding, 64 for HardMove/Parking. Every rollout is
    # 3200 env steps (DI-engine's HPPO); its shape is per task. The paper's estimator
    # (lambda = 1) sums rewards until the episode ends or the rollout is cut, where it
    # bootstraps: Moving/Sliding episodes last up to 201 steps, so their rollouts are cut
    # every 10 steps (320 envs x 10), which keeps the Monte-Carlo part short (measured:
    # lambda 1 with 16 x 200 reaches -0.36 on Moving after 2M steps, with 320 x 10 0.92
    # after 800k; docs/hyperparameters.md). HardMove (<= 26 steps) and Parking (<= 50) episodes
    # end long before a 200-step cut, so 16 x 200 keeps them whole.
    "moving": {"minibatch_size": 320, "total_steps": 2_000_000, "num_envs": 320,
               "rollout_steps": 10},
    "sliding": {"minibatch_size": 320, "total_steps": 2_000_000, "num_envs": 320,
                "rollout_steps": 10},
    "hardmove": {"minibatch_size": 64, "total_steps": 300_000, "num_envs": 16,
                 "rollout_steps": 200},
    "parking": {"minibatch_size": 64, "total_steps": 300_000, "num_envs": 16,
                "rollout_steps": 200},
}

OFFPOLICY_DEFAULTS: dict[str, dict[str, Any]] = {
    # Why each choice: docs/hyperparameters.md, "Off-policy baselines" (measurements there).
    # * Replay, batch, update ratio, learning rates, tau, epsilon: DI-engine's gym_hybrid Moving
    #   configs, per algorithm ("Where the defaults come from"); PDQN-Rco's batch 128 (MP-DQN's)
    #   and linear epsilon over 5e4 steps are ours (320 costs ~2x per update here).
    # * n_step 3: Moving's success must travel back through ~20 brakes ("n-step targets").
    # * PDQN-Rco's tau 0.001: 0.005 measured no better ("Target-network rate").
    # * mc_beta 0: MP-DQN's 0.2 made both critics pessimistic ("No Monte-Carlo mixing").
    # * greedy_fraction 0.25: the multiplier follows the greedy policy's cost, the one RCPO
    #   constrains ("Greedy envs drive the multiplier").
    "paddpg-lag": {"replay_size": 50_000, "replay_batch_size": 32, "updates_per_step": 5 / 64,
                   "actor_lr": 1e-3, "critic_lr": 1e-3, "tau": 0.005, "epsilon_steps": 10_000,
                   "mc_beta": 0.0, "n_step": 3, "greedy_fraction": 0.25},
    "pdqn-rco": {"replay_size": 1_000_000, "replay_batch_size": 128,
                 "updates_per_step": 500 / 3200, "actor_lr": 3e-4, "critic_lr": 3e-4,
                 "tau": 0.001, "epsilon_steps": 50_000, "mc_beta": 0.0, "n_step": 3,
                 "greedy_fraction": 0.25},
}
"""The off-policy baselines' own hyperparameters (the config's ``None`` fields), by algorithm."""

ALGO_TASK_DEFAULTS: dict[tuple[str, str], dict[str, Any]] = {
    # Off-policy budgets: at most ~15 min alone with one torch thread on a 2-core machine,
    # except PDQN-Rco on Moving (960k), whose learning takes off only after ~550k steps;
    # 16 envs x 200 steps per epoch (only the logging and multiplier period). Measurements:
    # docs/hyperparameters.md, "Budgets".
    **{(algo, task): {**OFFPOLICY_DEFAULTS[algo], "total_steps": steps, "num_envs": 16,
                      "rollout_steps": 200}
       for algo, moving_steps in (("paddpg-lag", 800_000), ("pdqn-rco", 960_000))
       for task, steps in (("moving", moving_steps), ("sliding", 150_000),
                           ("hardmove", 100_000), ("parking", 100_000))},
}
"""Per-(algo, task) defaults that override :data:`TASK_DEFAULTS` (e.g. the off-policy
baselines' budgets); only fields left ``None`` in the config are filled."""


@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run (saved as ``config.json`` in the run folder)."""

    task: str = "moving"
    """Task name: moving, sliding, hardmove or parking."""
    num_zones: int | None = None
    """Danger zones (Moving, Sliding, HardMove); 0 is the reference task (None: the task's
    default, 8 on Moving/Sliding, 12 on HardMove)."""
    cost_mode: str | None = None
    """Zone cost: 'inside' (1 per step touching a zone) or 'entry' (1 per zone entered)
    (None: the task's default, 'inside')."""
    zone_layout: str = "uniform"
    """Zone placement: 'uniform' (the paper's Table 1) or 'blocking' (one zone on the path)."""
    num_actuators: int = 4
    """HardMove's n (K = 2^n discrete actions)."""
    speed_limit: float | None = None
    """Moving/Sliding: add a second cost signal, 1 per step faster than this (None: off)."""
    algo: str = "chpo"
    """Algorithm: 'chpo', 'hpo' (CHPO without the constraint module) or a Lagrangian
    baseline ('hppo-lag'; off-policy: 'paddpg-lag', 'pdqn-rco')."""
    cost_limits: tuple[float, ...] = (1.0,)
    """Limit on the mean undiscounted episodic cost, one per cost signal (the paper: 1, 1.5, 2)."""
    seed: int = 0
    """Training seed (env i of the rollout is seeded 1000 * seed + i)."""
    total_steps: int | None = None
    """Env steps to train for (None: per-task default)."""
    num_envs: int | None = None
    """Vectorised envs collecting each rollout (None: per-task default, 320 for
    Moving/Sliding, 16 for HardMove/Parking)."""
    rollout_steps: int | None = None
    """Steps per env per epoch, where the advantage estimate bootstraps (None: per-task
    default, 10 for Moving/Sliding, 200 for HardMove/Parking; 3200 steps per epoch either
    way, DI-engine's HPPO rollout)."""
    update_epochs: int = 10
    """Passes over each rollout (DI-engine: 10)."""
    minibatch_size: int | None = None
    """Minibatch size (None: Table 2's per-task value, 320 or 64)."""
    learning_rate: float = 3e-4
    """Adam learning rate of every network (Table 2)."""
    gamma: float = 0.99
    """Discount factor (Table 2)."""
    gae_lambda: float = 1.0
    """GAE lambda of the reward and cost advantages (1.0 = the paper's T-step return)."""
    clip_ratio: float = 0.2
    """PPO clip ratio of both surrogates (Table 2)."""
    max_grad_norm: float = 0.5
    """Gradient-norm clip, applied to the actors and the critics separately (DI-engine)."""
    value_coef: float = 0.5
    """Weight of the critics' regression loss."""
    entropy_coef: float = 0.001
    """Entropy bonus weight (DI-engine's HPPO on these tasks: 0.001 to 0.03)."""
    normalize_advantages: bool = True
    """Normalise the advantage of each minibatch (DI-engine's adv_norm)."""
    normalize_obs: bool = True
    """Running mean/std observation normalisation (frozen within an epoch)."""
    log_std_init: float = math.log(0.3)
    """Initial log-std of the continuous actor (learned, state-independent)."""
    rollout_actor: str = "torch"
    """On-policy algorithms: what acts during rollouts. ``torch``: the actor-critic's own
    ``act``; ``numpy``: its two actors in numpy (``chpo_core.numpy_actor``, the same
    distribution, other floats and draws; ~3x cheaper per call at a few envs, the ROS policy
    node's fast path). Headless and ROS runs with the same value give the same policy."""
    switch_margin: float = 0.0
    """eta: a reward update needs every cost estimate <= limit + eta (Algorithm 1)."""
    cost_step_reward_weight: float = 0.0
    """Option (not in the paper; 0 = Eq. 13): a cost update uses the advantage
    norm(-A_c) + w norm(A_r), so it lowers cost without discarding reward."""
    cost_step_projection: bool = False
    """Option (not in the paper; off = Eq. 13): a cost update also follows the reward
    surrogate's gradient with its component that conflicts with the cost gradient removed
    (PCGrad-style projection), so it lowers cost without discarding reward progress."""
    cost_advantage: str = "normalize"
    """How a cost update (Eq. 13) scales its advantage: 'normalize' (per minibatch, like the
    reward advantage; DI-engine) or 'center' (minus its rollout mean, not rescaled, as
    OmniSafe and safety-starter-agents treat cost advantages: a sparse cost signal is not
    blown up to a full-size step)."""
    switch_margin_initial: float | None = None
    """Tolerance schedule: eta starts at this value and moves linearly to switch_margin over
    the first switch_margin_anneal of the budget (None: eta = switch_margin throughout), so
    that the policy learns the task before the limit is enforced in full."""
    switch_margin_anneal: float = 0.5
    """Fraction of total_steps over which eta goes from switch_margin_initial to
    switch_margin."""
    switch_hysteresis: float = 0.0
    """After a cost update, keep taking cost updates until every estimate is <= limit +
    switch_margin - this (0: the paper's single threshold)."""
    cost_gae_lambda: float | None = None
    """GAE lambda of the cost advantages and returns (None: gae_lambda, the same estimator
    for reward and cost, as the paper)."""
    cost_value_scale: float = 1.0
    """The cost critics regress on, and the cost advantages are computed from, this times the
    per-step cost (the switch always uses the true episodic cost): a scale that keeps cost
    values of order 1 lets a per-step cost's critic fit (1: the costs as they are)."""
    cost_update_epochs: int | None = None
    """Passes over the rollout in a cost update (None: update_epochs)."""
    cost_target_kl: float | None = None
    """Stop a cost update's passes once a minibatch's approximate KL (discrete + continuous)
    exceeds 1.5x this (None: no early stop; safety-starter-agents: 0.01)."""
    cost_step_keep_reward: bool = False
    """Option (not in the paper; off = Eq. 13): a cost update's actor gradient loses its
    component that conflicts with the reward surrogate's gradient, so that to first order it
    lowers cost without lowering reward (the reverse of cost_step_projection)."""
    cost_min_episodes: int = 10
    """Fewest episodes of the current epoch for the cost estimate; else a window is used."""
    cost_window: int = 20
    """Size of the fallback window of most recent completed episodes."""
    lagrange_method: str = "adam"
    """Lagrangian baselines: the multiplier update, 'adam' (projected gradient ascent on
    lambda (Lbar_c - cbar), OmniSafe) or 'pid' (PID Lagrangian, Stooke et al. 2020)."""
    lagrange_init: float = 0.001
    """Lagrangian baselines: initial multiplier (OmniSafe: 0.001)."""
    lagrange_lr: float = 0.035
    """Lagrangian baselines: Adam learning rate of the multiplier (OmniSafe: 0.035)."""
    lagrange_max: float | None = None
    """Lagrangian baselines: upper bound of the multiplier (None: unbounded)."""
    pid_kp: float = 0.1
    """PID Lagrangian: proportional gain (on the averaged violation)."""
    pid_ki: float = 0.01
    """PID Lagrangian: integral gain."""
    pid_kd: float = 0.01
    """PID Lagrangian: derivative gain (on the rise of the averaged cost)."""
    # -- off-policy baselines (paddpg-lag, pdqn-rco; chpo_core.offpolicy) ------------------------
    replay_size: int | None = None
    """Off-policy: replay buffer capacity in transitions (None: per-algo default,
    :data:`OFFPOLICY_DEFAULTS`: DI-engine's 50k for PADDPG-Lag, 1M for PDQN-Rco)."""
    replay_batch_size: int | None = None
    """Off-policy: minibatch size of each gradient step (None: per-algo default; DI-engine's
    Moving configs: 32 for hybrid DDPG, 320 for P-DQN)."""
    learning_starts: int = 3200
    """Off-policy: env steps collected before the first gradient step (MP-DQN: 500-1000)."""
    updates_per_step: float | None = None
    """Off-policy: gradient steps per env step (None: per-algo default; DI-engine's Moving
    configs: hybrid DDPG 5 per 64 collected steps, P-DQN 500 per 3200)."""
    actor_lr: float | None = None
    """Off-policy: Adam learning rate of PA-DDPG's actor and P-DQN's parameter network
    (None: per-algo default; DI-engine's Moving configs: 1e-3 hybrid DDPG, 3e-4 P-DQN)."""
    critic_lr: float | None = None
    """Off-policy: Adam learning rate of PA-DDPG's critics and P-DQN's Q network (None:
    per-algo default; DI-engine's Moving configs: 1e-3 hybrid DDPG, 3e-4 P-DQN)."""
    tau: float | None = None
    """Off-policy: Polyak factor of the target networks (None: per-algo default;
    DI-engine: 0.005 for DDPG, 0.001 for its P-DQN on Moving)."""
    epsilon_start: float = 1.0
    """Off-policy: initial probability of a uniformly random discrete action (MP-DQN,
    DI-engine: 1)."""
    epsilon_end: float = 0.1
    """Off-policy: final epsilon (DI-engine's gym_hybrid configs: 0.1; MP-DQN: 0.01)."""
    epsilon_steps: int | None = None
    """Off-policy: env steps over which epsilon and the noise sigma decay linearly (None:
    per-algo default; DI-engine's hybrid DDPG: 1e4, its P-DQN: 1e5, exponential)."""
    mc_beta: float | None = None
    """Off-policy: weight beta of the episode's Monte-Carlo return G in every critic's target,
    ``beta G + (1 - beta) y_TD`` (Hausknecht & Stone's on-/off-policy mixing; MP-DQN's
    n-step agents: beta 0.2 for P-DQN, 0.5 for PA-DDPG); 0 is the plain TD target (None:
    per-algo default, :data:`OFFPOLICY_DEFAULTS`)."""
    n_step: int | None = None
    """Off-policy: steps of reward (and cost) summed before the critics' target bootstraps,
    ``sum_j gamma^j r_{t+j} + gamma^n Q'(s_{t+n})`` (stopped at an episode's end; Rainbow,
    DI-engine's ``nstep``; None: per-algo default, :data:`OFFPOLICY_DEFAULTS`)."""
    greedy_fraction: float | None = None
    """Off-policy: the share of the num_envs training envs that act greedily (the first
    floor(greedy_fraction * num_envs); epsilon 0, no parameter noise; their steps go into
    the replay buffer as every env's). With one or more the Lagrange multiplier follows
    these envs' episodic cost, the cost of the policy being learned and evaluated, instead
    of the epsilon-greedy behaviour's (None: per-algo default, :data:`OFFPOLICY_DEFAULTS`)."""
    noise_sigma_start: float = 0.1
    """Off-policy: initial std of the Gaussian noise on the parameters (normalised units;
    DI-engine's hybrid DDPG and P-DQN: 0.1, constant)."""
    noise_sigma_end: float = 0.1
    """Off-policy: final noise std (DI-engine's hybrid DDPG and P-DQN: 0.1, constant)."""
    offpolicy_max_grad_norm: float = 10.0
    """Off-policy: gradient-norm clip of every network (MP-DQN: 10)."""
    pdqn_double_q: bool = True
    """PDQN-Rco: double-Q target (van Hasselt et al. 2016): the argmax over ``k'`` from the
    online networks, its value from the target networks (False: the target's max, as
    Xiong et al.). On by default against the measured overestimation (ALGO_TASK_DEFAULTS)."""
    paddpg_twin_critic: bool = True
    """PADDPG-Lag: clipped double-Q (Fujimoto et al. 2018, TD3): two reward critics, the TD
    target from the minimum of their targets; the actor follows the first (False: one
    critic, Hausknecht & Stone and DI-engine). On by default: measured on Moving at 400k
    steps, seed 0, with one-step targets (n_step 1, the defaults then): held-out reward
    -0.38, success 0.10 with it, -0.71, 0.025 without; the mean Q stayed near -0.15 with it
    and crept to 0.3 without (benchmarks/baseline_results.sh)."""
    pdqn_multipass: bool = True
    """PDQN-Rco: MP-DQN's multi-pass Q (Bester et al. 2019): ``Q(s, k, .)`` sees only the
    parameters the task's ``param_mask[k]`` marks (one pass per ``k``, the others zeroed;
    False: all ``P``, the original P-DQN, whose parameter network can then exploit the Q
    network's dependence on parameters that ``k`` ignores)."""
    huber_loss: bool = False
    """Off-policy: Huber (smooth-L1, delta 1) instead of MSE for the critics' TD regression
    (DQN's loss; DI-engine's P-DQN uses MSE)."""
    pdqn_advantage_alpha: float = 0.0
    """PDQN-Rco: advantage learning (Baird 1999; Bellemare et al. 2016, "Increasing the Action
    Gap"): the Q target minus ``alpha (V'(s) - Q'(s, k, x))``, ``V'(s) = max_k' Q'(s, k',
    x'(s))`` of the target networks, which widens the gap between the best and the other
    actions (Bellemare et al.: alpha 0.9); 0 is the plain target."""
    rco_lagrange_lr: float = 0.01
    """PDQN-Rco: Adam learning rate of the RCPO multiplier, once per epoch (slower than
    lagrange_lr = OmniSafe's 0.035: RCPO raises lambda on a slower timescale)."""
    torch_threads: int = 2
    """Threads for torch (results are reproducible for a fixed value)."""
    checkpoint_every: int = 20
    """Save a resumable checkpoint every this many epochs (and at the end)."""
    eval_episodes: int = 40
    """Episodes of the final held-out evaluation."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Free-form notes saved with the run (not used by training)."""

    def __post_init__(self) -> None:
        # Types first, so that every check below compares numbers (a config_json may hold
        # "3" or true where a count belongs), and no float field is inf or NaN.
        _check_field_types(self)
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0 (env i is seeded 1000 * seed + i), got "
                             f"{self.seed}")
        if self.task not in TASK_NAMES:
            raise ValueError(f"task must be one of {TASK_NAMES}, got {self.task!r}")
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}, got {self.algo!r}")
        limits = self.cost_limits
        if isinstance(limits, (int, float, str, bytes)) or not isinstance(
                limits, typing.Iterable):
            raise ValueError(
                f"cost_limits must be a sequence (one per cost signal), got {limits!r}")
        limits = tuple(limits)
        if not limits:
            raise ValueError("cost_limits must have one limit per cost signal, got none")
        for c in limits:
            if not _is_real(c):
                raise ValueError(f"cost_limits must be numbers, got {c!r} in {limits!r}")
        object.__setattr__(self, "cost_limits", tuple(float(c) for c in limits))
        if any(c < 0 or not math.isfinite(c) for c in self.cost_limits):
            raise ValueError(f"cost_limits must be finite and >= 0, got {self.cost_limits}")
        for name in ("num_envs", "rollout_steps", "update_epochs", "torch_threads",
                     "checkpoint_every", "cost_min_episodes", "cost_window"):
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
        if not 0 <= self.gae_lambda <= 1:
            raise ValueError(f"gae_lambda must be in [0, 1], got {self.gae_lambda}")
        if not 0 < self.clip_ratio < 1:
            raise ValueError(f"clip_ratio must be in (0, 1), got {self.clip_ratio}")
        if self.learning_rate <= 0:
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate}")
        if not self.max_grad_norm > 0:
            raise ValueError(f"max_grad_norm must be > 0, got {self.max_grad_norm}")
        for name in ("value_coef", "entropy_coef", "cost_step_reward_weight"):
            value = getattr(self, name)
            if not (value >= 0 and math.isfinite(value)):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if self.rollout_actor not in ROLLOUT_ACTORS:
            raise ValueError(f"rollout_actor must be one of {ROLLOUT_ACTORS}, got "
                             f"{self.rollout_actor!r}")
        if self.rollout_actor != "torch" and self.algo in OFFPOLICY_DEFAULTS:  # off-policy
            raise ValueError(f"rollout_actor {self.rollout_actor!r} is for the on-policy "
                             f"algorithms; {self.algo} acts with its own networks")
        if self.lagrange_method not in ("adam", "pid"):
            raise ValueError(f"lagrange_method must be 'adam' or 'pid', got "
                             f"{self.lagrange_method!r}")
        for name in ("lagrange_init", "pid_kp", "pid_ki", "pid_kd"):
            value = getattr(self, name)
            if not (value >= 0 and math.isfinite(value)):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if not (self.lagrange_lr > 0 and math.isfinite(self.lagrange_lr)):
            raise ValueError(f"lagrange_lr must be finite and > 0, got {self.lagrange_lr}")
        for name in ("replay_size", "replay_batch_size", "epsilon_steps", "n_step"):
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.learning_starts < 0:
            raise ValueError(f"learning_starts must be >= 0, got {self.learning_starts}")
        for name in ("updates_per_step", "actor_lr", "critic_lr", "offpolicy_max_grad_norm",
                     "rco_lagrange_lr"):
            value = getattr(self, name)
            if value is not None and not (value > 0 and math.isfinite(value)):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        if self.greedy_fraction is not None and not 0 <= self.greedy_fraction < 1:
            raise ValueError(f"greedy_fraction must be in [0, 1), got {self.greedy_fraction}")
        if not 0 <= self.pdqn_advantage_alpha < 1:
            raise ValueError(f"pdqn_advantage_alpha must be in [0, 1), got "
                             f"{self.pdqn_advantage_alpha}")
        if self.mc_beta is not None and not 0 <= self.mc_beta <= 1:
            raise ValueError(f"mc_beta must be in [0, 1], got {self.mc_beta}")
        if self.tau is not None and not 0 < self.tau <= 1:
            raise ValueError(f"tau must be in (0, 1], got {self.tau}")
        for name in ("epsilon_start", "epsilon_end"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        for name in ("noise_sigma_start", "noise_sigma_end"):
            value = getattr(self, name)
            if not (value >= 0 and math.isfinite(value)):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if self.lagrange_max is not None and not self.lagrange_max > 0:
            raise ValueError(f"lagrange_max must be > 0, got {self.lagrange_max}")
        if self.cost_step_projection and self.cost_step_reward_weight:
            raise ValueError("cost_step_projection and cost_step_reward_weight are exclusive, "
                             f"got cost_step_reward_weight={self.cost_step_reward_weight}")
        if not math.isfinite(self.switch_margin):
            raise ValueError(f"switch_margin must be finite, got {self.switch_margin}")
        if self.eval_episodes < 1:
            raise ValueError(f"eval_episodes must be >= 1, got {self.eval_episodes}")
        if self.speed_limit is not None and self.task not in ("moving", "sliding"):
            raise ValueError(f"speed_limit applies to moving and sliding only, got task "
                             f"{self.task!r}")
        self._check_switch_options()
        # The task's own checks (num_zones, cost_mode, zone_layout, num_actuators) now,
        # not when training starts.
        from chpo_core.tasks import make_task

        make_task(self.task, **self.task_kwargs())
        defaults = {**TASK_DEFAULTS[self.task],
                    **ALGO_TASK_DEFAULTS.get((self.algo, self.task), {})}
        epoch_steps = ((self.num_envs or defaults["num_envs"])
                       * (self.rollout_steps or defaults["rollout_steps"]))
        if self.minibatch_size is not None and not 1 <= self.minibatch_size <= epoch_steps:
            raise ValueError(f"minibatch_size must be in [1, num_envs * rollout_steps], "
                             f"got {self.minibatch_size}")
        if self.total_steps is not None and self.total_steps < 1:
            raise ValueError(f"total_steps must be >= 1, got {self.total_steps}")

    def _check_switch_options(self) -> None:
        """CHPO's switch and cost-step options."""
        if self.cost_advantage not in COST_ADVANTAGES:
            raise ValueError(f"cost_advantage must be one of {COST_ADVANTAGES}, got "
                             f"{self.cost_advantage!r}")
        if not (self.switch_hysteresis >= 0 and math.isfinite(self.switch_hysteresis)):
            raise ValueError(f"switch_hysteresis must be finite and >= 0, got "
                             f"{self.switch_hysteresis}")
        if self.switch_margin_initial is not None and not math.isfinite(
                self.switch_margin_initial):
            raise ValueError(f"switch_margin_initial must be finite, got "
                             f"{self.switch_margin_initial}")
        if not 0 < self.switch_margin_anneal <= 1:
            raise ValueError(f"switch_margin_anneal must be in (0, 1], got "
                             f"{self.switch_margin_anneal}")
        if self.cost_gae_lambda is not None and not 0 <= self.cost_gae_lambda <= 1:
            raise ValueError(f"cost_gae_lambda must be in [0, 1], got {self.cost_gae_lambda}")
        if self.cost_step_keep_reward and (self.cost_step_projection
                                           or self.cost_step_reward_weight):
            raise ValueError("cost_step_keep_reward excludes cost_step_projection and "
                             "cost_step_reward_weight, got cost_step_keep_reward=True")
        if not (self.cost_value_scale > 0 and math.isfinite(self.cost_value_scale)):
            raise ValueError(f"cost_value_scale must be finite and > 0, got "
                             f"{self.cost_value_scale}")
        if self.cost_update_epochs is not None and self.cost_update_epochs < 1:
            raise ValueError(f"cost_update_epochs must be >= 1, got {self.cost_update_epochs}")
        if self.cost_target_kl is not None and not (self.cost_target_kl > 0
                                                    and math.isfinite(self.cost_target_kl)):
            raise ValueError(f"cost_target_kl must be finite and > 0, got {self.cost_target_kl}")

    def resolved(self) -> TrainConfig:
        """This config with ``None`` fields replaced by the task's defaults."""
        defaults = {**TASK_DEFAULTS[self.task],
                    **ALGO_TASK_DEFAULTS.get((self.algo, self.task), {})}
        changes = {k: v for k, v in defaults.items() if getattr(self, k) is None}
        shaped = dataclasses.replace(self, **{k: v for k, v in changes.items()
                                              if k in ("num_envs", "rollout_steps")})
        if "minibatch_size" in changes:
            # A rollout smaller than the paper's minibatch is one minibatch.
            changes["minibatch_size"] = min(changes["minibatch_size"], shaped.steps_per_epoch)
        changes.update(task_field_defaults(self))
        return dataclasses.replace(self, **changes)

    @property
    def steps_per_epoch(self) -> int:
        """Env steps per epoch (``num_envs x rollout_steps``, of the resolved config)."""
        if self.num_envs is None or self.rollout_steps is None:
            return self.resolved().steps_per_epoch
        return self.num_envs * self.rollout_steps

    def task_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :func:`chpo_core.tasks.make_task` for this run's task."""
        if self.task == "parking":
            return {}
        kwargs: dict[str, Any] = {"zone_layout": self.zone_layout}
        if self.num_zones is not None:  # else the task class's default
            kwargs["num_zones"] = self.num_zones
        if self.cost_mode is not None:
            kwargs["cost_mode"] = self.cost_mode
        if self.task == "hardmove":
            kwargs["num_actuators"] = self.num_actuators
        elif self.speed_limit is not None:
            kwargs["speed_limit"] = self.speed_limit
        return kwargs

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["cost_limits"] = list(self.cost_limits)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown config fields: {sorted(unknown)}")
        d = dict(d)
        if "cost_limits" in d:
            d["cost_limits"] = tuple(d["cost_limits"])
        return cls(**d)


def task_field_defaults(config: TrainConfig) -> dict[str, Any]:
    """The task class's own defaults for the task fields ``config`` leaves ``None`` (so that
    a resolved config, and its ``config.json``, names the zones and cost it trained on)."""
    from chpo_core.tasks import TASKS

    cls = TASKS[config.task]
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    return {name: defaults[name] for name in ("num_zones", "cost_mode")
            if getattr(config, name) is None and name in defaults}


def _is_real(value: Any) -> bool:
    """A real number (``bool`` is not one here: ``True`` for a rate is a mistake)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


@cache
def _field_kinds() -> dict[str, tuple[type, bool]]:
    """``{field: (float | int | str | bool, None allowed)}`` of TrainConfig's scalar
    fields (from the annotations)."""
    kinds: dict[str, tuple[type, bool]] = {}
    for name, hint in typing.get_type_hints(TrainConfig).items():
        args = typing.get_args(hint)
        optional = isinstance(hint, types.UnionType) and type(None) in args
        base = next((a for a in args if a is not type(None)), hint) if optional else hint
        if base in (float, int, str, bool):
            kinds[name] = (base, optional)
    return kinds


def _check_field_types(cfg: TrainConfig) -> None:
    """``ValueError`` naming the field and the value for a value of the wrong type, and for
    a float field that is not finite (``--learning-rate inf``, ``--log-std-init nan``)."""
    for name, (kind, optional) in _field_kinds().items():
        value = getattr(cfg, name)
        if value is None:
            if not optional:
                raise ValueError(f"{name} must be set (a {kind.__name__}), got None")
            continue
        if kind is float:
            if not _is_real(value):
                raise ValueError(f"{name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}")
        elif kind is int:
            if not isinstance(value, numbers.Integral) or isinstance(value, bool):
                raise ValueError(f"{name} must be an integer, got {value!r}")
        elif kind is bool:
            if not isinstance(value, bool):
                raise ValueError(f"{name} must be true or false, got {value!r}")
        elif not isinstance(value, str):
            raise ValueError(f"{name} must be a string, got {value!r}")
    if not isinstance(cfg.extra, dict):
        raise ValueError(f"extra must be a dict, got {cfg.extra!r}")


@cache
def field_docs(cls: type = TrainConfig) -> dict[str, str]:
    """The docstring written under each field of a dataclass (its help text)."""
    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs: dict[str, str] = {}
    for node, nxt in pairwise(body):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs

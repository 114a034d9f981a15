"""Training configuration: one frozen dataclass per algorithm family, composed into one.

:class:`TrainConfig` defines a training run (``config.json`` in the run folder). Its fields
are declared in five family dataclasses, grouped by the algorithms that read them
(:data:`FAMILIES`):

* :class:`CommonConfig`: every algorithm (the task, the limits, the seed, the budget and the
  rollout shape, the discount, the episodic cost estimate, threads, checkpoints, evaluation);
* :class:`OnPolicyConfig`: the PPO-style algorithms, chpo, hpo and hppo-lag;
* :class:`SwitchConfig`: CHPO's switch and its cost updates (chpo);
* :class:`LagrangeConfig`: the Lagrange multiplier (hppo-lag, paddpg-lag, pdqn-rco);
* :class:`OffPolicyConfig`: the off-policy baselines (paddpg-lag, pdqn-rco).

Composition, not nesting: ``TrainConfig`` inherits the five families, so it stays flat.
``config.gamma``, ``TrainConfig(gamma=...)``, ``dataclasses.replace``, ``config.json``, the
checkpoints, the sweep keys, ``--gamma`` and the ROS parameter ``gamma`` all use the one flat
name, and files written before the families existed load unchanged. A nested config
(``config.on_policy.gamma``) would need a flattening layer at each of these places and a
change in every ``self.config.<field>`` of the algorithms. The field order (and so the key
order of ``config.json``) is by family; nothing depends on it (run folders and sweeps compare
configurations as JSON objects).

Each field is documented and constrained where it is declared: the docstring under it is its
``--help`` text (``chpo train --help`` groups the flags by family) and its ROS parameter
description; :func:`spec` declares its range or choices, which one validator
(:func:`check_fields`) checks with the field's type, naming the field and the value. The few
rules across fields are the ``_check_*`` functions below. :func:`config_fields` lists the
fields (name, family, type, optional, default, help, constraints) for :mod:`chpo_core.cli`
and :mod:`chpo_ros.nodes.train_params`. ``None`` means "the per-task default of the paper"
(:data:`TASK_DEFAULTS`), resolved by :meth:`TrainConfig.resolved`.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import math
import numbers
import textwrap
import types
import typing
from dataclasses import dataclass, field
from functools import cache
from itertools import pairwise
from typing import Any, NamedTuple

from chpo_core.tasks import TASK_NAMES
from chpo_core.tasks.spec_task import FROM_SPEC
from chpo_core.tasks.zones import COST_MODES, LAYOUTS

ALGOS = ("chpo", "hpo", "hppo-lag", "paddpg-lag", "pdqn-rco")
"""The ``--algo`` choices; each maps to a class in :data:`chpo_core.algos.ALGORITHMS`."""

LAGRANGIAN_ALGOS = ("hppo-lag", "paddpg-lag", "pdqn-rco")
"""Algorithms with a Lagrange multiplier (:mod:`chpo_core.lagrange`)."""

COST_ADVANTAGES = ("normalize", "center")
"""Choices of ``TrainConfig.cost_advantage``."""

ROLLOUT_ACTORS = ("torch", "numpy")
"""Choices of ``TrainConfig.rollout_actor``."""

LAGRANGE_METHODS = ("adam", "pid")
"""Choices of ``TrainConfig.lagrange_method``."""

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
    # A robot's task (its shape from the TaskSpec): HardMove's / Parking's rollout shape, with
    # one env per robot; give rollout_steps and total_steps for your robot.
    FROM_SPEC: {"minibatch_size": 64, "total_steps": 100_000, "num_envs": 1,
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


# -- declaring a field's constraints -----------------------------------------------------------
@dataclass(frozen=True)
class Constraints:
    """The values a field takes beyond its type: a range (``low`` / ``high``, closed unless
    ``open_low`` / ``open_high``) or a set of ``choices``. ``None`` always passes when the
    field is optional; a tuple field's bounds hold for every item."""

    low: float | None = None
    high: float | None = None
    open_low: bool = False
    open_high: bool = False
    choices: tuple[Any, ...] | None = None

    def allows(self, value: Any) -> bool:
        if self.choices is not None:
            return value in self.choices
        if self.low is not None and (value <= self.low if self.open_low else value < self.low):
            return False
        return self.high is None or (value < self.high if self.open_high else value <= self.high)

    def describe(self) -> str:
        """``one of (...)``, ``in (0, 1]``, ``>= 1``, ``> 0`` (empty if unconstrained)."""
        if self.choices is not None:
            return f"one of {self.choices}"
        if self.low is not None and self.high is not None:
            return (f"in {'(' if self.open_low else '['}{self.low:g}, {self.high:g}"
                    f"{')' if self.open_high else ']'}")
        if self.low is not None:
            return f"{'>' if self.open_low else '>='} {self.low:g}"
        if self.high is not None:
            return f"{'<' if self.open_high else '<='} {self.high:g}"
        return ""


_CONSTRAINTS = "constraints"
"""Key of a field's :class:`Constraints` in its ``dataclasses.field`` metadata."""


def spec(default: Any, *, low: float | None = None, high: float | None = None,
         open_low: bool = False, open_high: bool = False,
         choices: tuple[Any, ...] | None = None) -> Any:
    """A config field's default with its constraints (checked by :func:`check_fields`)."""
    constraints = Constraints(low, high, open_low, open_high, choices)
    return field(default=default, metadata={_CONSTRAINTS: constraints})


class _Kind(NamedTuple):
    name: str
    type: Any
    """``int``, ``float``, ``str``, ``bool``, ``tuple[float, ...]`` or ``dict[str, Any]``."""
    optional: bool
    """Annotated ``X | None``."""
    constraints: Constraints


@cache
def _kinds(cls: type) -> tuple[_Kind, ...]:
    """Every field of the dataclass ``cls`` with its type (from the annotation, ``None``
    split off) and its declared constraints."""
    hints = typing.get_type_hints(cls)
    kinds = []
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        args = typing.get_args(hint)
        optional = isinstance(hint, types.UnionType) and type(None) in args
        base = next(a for a in args if a is not type(None)) if optional else hint
        kinds.append(_Kind(f.name, base, optional, f.metadata.get(_CONSTRAINTS, Constraints())))
    return tuple(kinds)


def _is_real(value: Any) -> bool:
    """A real number (``bool`` is not one here: ``True`` for a rate is a mistake)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _type_error(name: str, kind: Any, value: Any) -> str | None:
    """Why ``value`` is not of the field type ``kind`` (and, for a float, finite), or None."""
    if kind is float or typing.get_origin(kind) is tuple:
        items = value if typing.get_origin(kind) is tuple else (value,)
        if typing.get_origin(kind) is tuple and not isinstance(value, tuple):
            return f"{name} must be a tuple, got {value!r}"
        if not all(_is_real(v) for v in items):
            return f"{name} must be a number, got {value!r}"
        if not all(math.isfinite(v) for v in items):
            return f"{name} must be finite, got {value!r}"
    elif kind is int:
        if not isinstance(value, numbers.Integral) or isinstance(value, bool):
            return f"{name} must be an integer, got {value!r}"
    elif kind is bool:
        if not isinstance(value, bool):
            return f"{name} must be true or false, got {value!r}"
    elif kind is str:
        if not isinstance(value, str):
            return f"{name} must be a string, got {value!r}"
    elif typing.get_origin(kind) is dict and not isinstance(value, dict):
        return f"{name} must be a dict, got {value!r}"
    return None


def check_fields(cfg: object) -> None:
    """``ValueError`` naming the field and the value for the first field of the dataclass
    ``cfg`` that has the wrong type, is a float that is not finite (``--learning-rate inf``),
    or breaks its declared :class:`Constraints`. Types first, so that every constraint
    compares numbers (a config.json may hold ``"3"`` or ``true`` where a count belongs)."""
    cls: type = type(cfg)
    kinds = _kinds(cls)
    for k in kinds:
        value = getattr(cfg, k.name)
        if value is None:
            if not k.optional:
                raise ValueError(f"{k.name} must be set (a {k.type.__name__}), got None")
            continue
        problem = _type_error(k.name, k.type, value)
        if problem:
            raise ValueError(problem)
    for k in kinds:
        value = getattr(cfg, k.name)
        if value is None:
            continue
        items = value if isinstance(value, tuple) else (value,)
        if not all(k.constraints.allows(v) for v in items):
            got = repr(value) if isinstance(value, str) else str(value)
            raise ValueError(f"{k.name} must be {k.constraints.describe()}, got {got}")


# -- the families ------------------------------------------------------------------------------

@dataclass(frozen=True)
class CommonConfig:
    """Read by every algorithm: the task, the limits, the seed, the budget and the rollout shape,
    the discount, the episodic cost estimate, threads, checkpoints and evaluation."""

    task: str = spec("moving", choices=(*TASK_NAMES, FROM_SPEC))
    """Task name: moving, sliding, hardmove or parking; from_spec: a robot's, whose shape the
    policy and learner nodes take from its TaskSpec (docs/robot_bridge.md)."""
    num_zones: int | None = None
    """Danger zones (Moving, Sliding, HardMove); 0 is the reference task (None: the task's
    default: 12 on Moving and HardMove, 8 on Sliding)."""
    cost_mode: str | None = spec(None, choices=COST_MODES)
    """Zone cost: 'inside' (1 per step touching a zone) or 'entry' (1 per zone entered)
    (None: the task's default, 'inside')."""
    zone_layout: str = spec("uniform", choices=LAYOUTS)
    """Zone placement: 'uniform' (the paper's Table 1) or 'blocking' (one zone on the path)."""
    zone_obs: str = spec("offsets", choices=("offsets", "geometry", "lidar"))
    """How the observation shows the zones: 'offsets' (centre minus position, placement order),
    'geometry' (nearest first, with each zone's clearance and the straight path's) or 'lidar'
    (16 egocentric bins, each the proximity of the nearest zone edge that way)."""
    num_actuators: int = 4
    """HardMove's n (K = 2^n discrete actions)."""
    speed_limit: float | None = None
    """Moving/Sliding: add a second cost signal, 1 per step faster than this (None: off)."""
    algo: str = spec("chpo", choices=ALGOS)
    """Algorithm: 'chpo', 'hpo' (CHPO without the constraint module) or a Lagrangian
    baseline ('hppo-lag'; off-policy: 'paddpg-lag', 'pdqn-rco')."""
    cost_limits: tuple[float, ...] = spec((1.0,), low=0)
    """Limit on the mean undiscounted episodic cost, one per cost signal (the paper: 1, 1.5, 2)."""
    seed: int = spec(0, low=0)
    """Training seed (env i of the rollout is seeded 1000 * seed + i)."""
    total_steps: int | None = spec(None, low=1)
    """Env steps to train for (None: per-task default)."""
    num_envs: int | None = spec(None, low=1)
    """Vectorised envs collecting each rollout (None: per-task default, 320 for
    Moving/Sliding, 16 for HardMove/Parking)."""
    rollout_steps: int | None = spec(None, low=1)
    """Steps per env per epoch, where the advantage estimate bootstraps (None: per-task
    default, 10 for Moving/Sliding, 200 for HardMove/Parking; 3200 steps per epoch either
    way, DI-engine's HPPO rollout)."""
    gamma: float = spec(0.99, low=0, open_low=True, high=1)
    """Discount factor (Table 2)."""
    cost_min_episodes: int = spec(10, low=1)
    """Fewest episodes of the current epoch for the cost estimate; else a window is used."""
    cost_window: int = spec(20, low=1)
    """Size of the fallback window of most recent completed episodes."""
    torch_threads: int = spec(2, low=1)
    """Threads for torch (results are reproducible for a fixed value)."""
    checkpoint_every: int = spec(20, low=1)
    """Save a resumable checkpoint every this many epochs (and at the end)."""
    eval_episodes: int = spec(40, low=1)
    """Episodes of the final held-out evaluation."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Free-form notes saved with the run (not used by training)."""


@dataclass(frozen=True)
class OnPolicyConfig:
    """The PPO-style algorithms (chpo, hpo, hppo-lag): the clipped surrogates, their networks and
    optimiser, the reward and cost advantages, and what acts during rollouts."""

    update_epochs: int = spec(10, low=1)
    """Passes over each rollout (DI-engine: 10)."""
    minibatch_size: int | None = spec(None, low=1)
    """Minibatch size (None: Table 2's per-task value, 320 or 64)."""
    learning_rate: float = spec(3e-4, low=0, open_low=True)
    """Adam learning rate of every network (Table 2)."""
    gae_lambda: float = spec(1.0, low=0, high=1)
    """GAE lambda of the reward and cost advantages (1.0 = the paper's T-step return)."""
    clip_ratio: float = spec(0.2, low=0, open_low=True, high=1, open_high=True)
    """PPO clip ratio of both surrogates (Table 2)."""
    max_grad_norm: float = spec(0.5, low=0, open_low=True)
    """Gradient-norm clip, applied to the actors and the critics separately (DI-engine)."""
    value_coef: float = spec(0.5, low=0)
    """Weight of the critics' regression loss."""
    entropy_coef: float = spec(0.001, low=0)
    """Entropy bonus weight (DI-engine's HPPO on these tasks: 0.001 to 0.03)."""
    normalize_advantages: bool = True
    """Normalise the advantage of each minibatch (DI-engine's adv_norm)."""
    normalize_obs: bool = True
    """Running mean/std observation normalisation (frozen within an epoch)."""
    log_std_init: float = math.log(0.3)
    """Initial log-std of the continuous actor (learned, state-independent)."""
    rollout_actor: str = spec("torch", choices=ROLLOUT_ACTORS)
    """On-policy algorithms: what acts during rollouts. ``torch``: the actor-critic's own
    ``act``; ``numpy``: its two actors in numpy (``chpo_core.actor.NumpyActor``, the same
    distribution, other floats and draws; ~3x cheaper per call at a few envs, the ROS policy
    node's fast path). Headless and ROS runs with the same value give the same policy."""
    cost_gae_lambda: float | None = spec(None, low=0, high=1)
    """GAE lambda of the cost advantages and returns (None: gae_lambda, the same estimator
    for reward and cost, as the paper)."""
    cost_gamma: float | None = spec(None, low=0, open_low=True, high=1)
    """Discount of the cost advantages and returns (None: gamma; OmniSafe's cost_gamma). A
    shorter cost horizon credits a zone's cost to the few steps that led into it, and bounds
    the cost-to-go of an agent stuck in a zone at 1 / (1 - cost_gamma); the switch always uses
    the undiscounted episodic cost."""
    cost_value_scale: float = spec(1.0, low=0, open_low=True)
    """The cost critics regress on, and the cost advantages are computed from, this times the
    per-step cost (the switch always uses the true episodic cost): a scale that keeps cost
    values of order 1 lets a per-step cost's critic fit (1: the costs as they are)."""


@dataclass(frozen=True)
class SwitchConfig:
    """CHPO's switch between reward and cost updates (Algorithm 1) and the options of its cost
    update (Eq. 13); read by chpo only (hpo takes reward updates only)."""

    switch_margin: float = 0.0
    """eta: a reward update needs every cost estimate <= limit + eta (Algorithm 1)."""
    cost_step_reward_weight: float = spec(0.0, low=0)
    """Option (not in the paper; 0 = Eq. 13): a cost update uses the advantage
    norm(-A_c) + w norm(A_r), so it lowers cost without discarding reward."""
    cost_step_projection: bool = False
    """Option (not in the paper; off = Eq. 13): a cost update also follows the reward
    surrogate's gradient with its component that conflicts with the cost gradient removed
    (PCGrad-style projection), so it lowers cost without discarding reward progress."""
    cost_advantage: str = spec("normalize", choices=COST_ADVANTAGES)
    """How a cost update (Eq. 13) scales its advantage: 'normalize' (per minibatch, like the
    reward advantage; DI-engine) or 'center' (minus its rollout mean, not rescaled, as
    OmniSafe and safety-starter-agents treat cost advantages: a sparse cost signal is not
    blown up to a full-size step)."""
    switch_margin_initial: float | None = None
    """Tolerance schedule: eta starts at this value and moves linearly to switch_margin over
    the first switch_margin_anneal of the budget (None: eta = switch_margin throughout), so
    that the policy learns the task before the limit is enforced in full; with
    switch_start_reward, the schedule starts when the warm-up ends."""
    switch_margin_anneal: float = spec(0.5, low=0, open_low=True, high=1)
    """Fraction of total_steps over which eta goes from switch_margin_initial to
    switch_margin."""
    switch_start_reward: float | None = None
    """Warm-up gated on the reward (not in the paper, which enforces the limit from the first
    epoch; None: no warm-up): no cost update until the mean return of the last
    switch_start_window (100) completed training episodes has reached this, or until
    switch_start_deadline of the budget has passed; from then on the switch is Algorithm 1's
    (with eta as configured). So the cost updates start once the policy does the task, not
    while it still explores."""
    switch_start_deadline: float = spec(0.5, low=0, high=1)
    """Fraction of total_steps after which switch_start_reward's warm-up ends whatever the
    reward (so a run that never reaches the reward still enforces its limit)."""
    switch_start_window: int = spec(100, low=1)
    """Completed training episodes whose mean return switch_start_reward's warm-up compares
    (the last this many; the gate stays shut until that many have ended). On Moving, 23-24
    episodes end per epoch once the policy does the task, so 100 average about 4 epochs."""
    switch_hysteresis: float = spec(0.0, low=0)
    """After a cost update, keep taking cost updates until every estimate is <= limit +
    switch_margin - this (0: the paper's single threshold)."""
    cost_update_epochs: int | None = spec(None, low=1)
    """Passes over the rollout in a cost update (None: update_epochs)."""
    cost_target_kl: float | None = spec(None, low=0, open_low=True)
    """Stop a cost update's passes once a minibatch's approximate KL (discrete + continuous)
    exceeds 1.5x this (None: no early stop; safety-starter-agents: 0.01)."""
    cost_step_keep_reward: bool = False
    """Option (not in the paper; off = Eq. 13): a cost update's actor gradient loses its
    component that conflicts with the reward surrogate's gradient, so that to first order it
    lowers cost without lowering reward (the reverse of cost_step_projection)."""


@dataclass(frozen=True)
class LagrangeConfig:
    """The Lagrange multiplier of the Lagrangian baselines (hppo-lag, paddpg-lag, pdqn-rco;
    :mod:`chpo_core.lagrange`)."""

    lagrange_method: str = spec("adam", choices=LAGRANGE_METHODS)
    """Lagrangian baselines: the multiplier update, 'adam' (projected gradient ascent on
    lambda (Lbar_c - cbar), OmniSafe) or 'pid' (PID Lagrangian, Stooke et al. 2020)."""
    lagrange_init: float = spec(0.001, low=0)
    """Lagrangian baselines: initial multiplier (OmniSafe: 0.001)."""
    lagrange_lr: float = spec(0.035, low=0, open_low=True)
    """Lagrangian baselines: Adam learning rate of the multiplier (OmniSafe: 0.035)."""
    lagrange_max: float | None = spec(None, low=0, open_low=True)
    """Lagrangian baselines: upper bound of the multiplier (None: unbounded)."""
    pid_kp: float = spec(0.1, low=0)
    """PID Lagrangian: proportional gain (on the averaged violation)."""
    pid_ki: float = spec(0.01, low=0)
    """PID Lagrangian: integral gain."""
    pid_kd: float = spec(0.01, low=0)
    """PID Lagrangian: derivative gain (on the rise of the averaged cost)."""


@dataclass(frozen=True)
class OffPolicyConfig:
    """The off-policy baselines (paddpg-lag, pdqn-rco; :mod:`chpo_core.algos.offpolicy`); ``None``
    fields take the algorithm's default, :data:`OFFPOLICY_DEFAULTS`."""

    replay_size: int | None = spec(None, low=1)
    """Off-policy: replay buffer capacity in transitions (None: per-algo default,
    :data:`OFFPOLICY_DEFAULTS`: DI-engine's 50k for PADDPG-Lag, 1M for PDQN-Rco)."""
    replay_batch_size: int | None = spec(None, low=1)
    """Off-policy: minibatch size of each gradient step (None: per-algo default; DI-engine's
    Moving configs: 32 for hybrid DDPG, 320 for P-DQN)."""
    learning_starts: int = spec(3200, low=0)
    """Off-policy: env steps collected before the first gradient step (MP-DQN: 500-1000)."""
    updates_per_step: float | None = spec(None, low=0, open_low=True)
    """Off-policy: gradient steps per env step (None: per-algo default; DI-engine's Moving
    configs: hybrid DDPG 5 per 64 collected steps, P-DQN 500 per 3200)."""
    actor_lr: float | None = spec(None, low=0, open_low=True)
    """Off-policy: Adam learning rate of PA-DDPG's actor and P-DQN's parameter network
    (None: per-algo default; DI-engine's Moving configs: 1e-3 hybrid DDPG, 3e-4 P-DQN)."""
    critic_lr: float | None = spec(None, low=0, open_low=True)
    """Off-policy: Adam learning rate of PA-DDPG's critics and P-DQN's Q network (None:
    per-algo default; DI-engine's Moving configs: 1e-3 hybrid DDPG, 3e-4 P-DQN)."""
    tau: float | None = spec(None, low=0, open_low=True, high=1)
    """Off-policy: Polyak factor of the target networks (None: per-algo default;
    DI-engine: 0.005 for DDPG, 0.001 for its P-DQN on Moving)."""
    epsilon_start: float = spec(1.0, low=0, high=1)
    """Off-policy: initial probability of a uniformly random discrete action (MP-DQN,
    DI-engine: 1)."""
    epsilon_end: float = spec(0.1, low=0, high=1)
    """Off-policy: final epsilon (DI-engine's gym_hybrid configs: 0.1; MP-DQN: 0.01)."""
    epsilon_steps: int | None = spec(None, low=1)
    """Off-policy: env steps over which epsilon and the noise sigma decay linearly (None:
    per-algo default; DI-engine's hybrid DDPG: 1e4, its P-DQN: 1e5, exponential)."""
    mc_beta: float | None = spec(None, low=0, high=1)
    """Off-policy: weight beta of the episode's Monte-Carlo return G in every critic's target,
    ``beta G + (1 - beta) y_TD`` (Hausknecht & Stone's on-/off-policy mixing; MP-DQN's
    n-step agents: beta 0.2 for P-DQN, 0.5 for PA-DDPG); 0 is the plain TD target (None:
    per-algo default, :data:`OFFPOLICY_DEFAULTS`)."""
    n_step: int | None = spec(None, low=1)
    """Off-policy: steps of reward (and cost) summed before the critics' target bootstraps,
    ``sum_j gamma^j r_{t+j} + gamma^n Q'(s_{t+n})`` (stopped at an episode's end; Rainbow,
    DI-engine's ``nstep``; None: per-algo default, :data:`OFFPOLICY_DEFAULTS`)."""
    greedy_fraction: float | None = spec(None, low=0, high=1, open_high=True)
    """Off-policy: the share of the num_envs training envs that act greedily (the first
    floor(greedy_fraction * num_envs); epsilon 0, no parameter noise; their steps go into
    the replay buffer as every env's). With one or more the Lagrange multiplier follows
    these envs' episodic cost, the cost of the policy being learned and evaluated, instead
    of the epsilon-greedy behaviour's (None: per-algo default, :data:`OFFPOLICY_DEFAULTS`)."""
    noise_sigma_start: float = spec(0.1, low=0)
    """Off-policy: initial std of the Gaussian noise on the parameters (normalised units;
    DI-engine's hybrid DDPG and P-DQN: 0.1, constant)."""
    noise_sigma_end: float = spec(0.1, low=0)
    """Off-policy: final noise std (DI-engine's hybrid DDPG and P-DQN: 0.1, constant)."""
    offpolicy_max_grad_norm: float = spec(10.0, low=0, open_low=True)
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
    pdqn_advantage_alpha: float = spec(0.0, low=0, high=1, open_high=True)
    """PDQN-Rco: advantage learning (Baird 1999; Bellemare et al. 2016, "Increasing the Action
    Gap"): the Q target minus ``alpha (V'(s) - Q'(s, k, x))``, ``V'(s) = max_k' Q'(s, k',
    x'(s))`` of the target networks, which widens the gap between the best and the other
    actions (Bellemare et al.: alpha 0.9); 0 is the plain target."""
    rco_lagrange_lr: float = spec(0.01, low=0, open_low=True)
    """PDQN-Rco: Adam learning rate of the RCPO multiplier, once per epoch (slower than
    lagrange_lr = OmniSafe's 0.035: RCPO raises lambda on a slower timescale)."""


class Family(NamedTuple):
    """A family of config fields (``chpo train --help`` shows one argument group each)."""

    name: str
    cls: type
    title: str
    algos: tuple[str, ...]
    """The algorithms that read the family's fields."""


FAMILIES = (
    Family("common", CommonConfig, "common", ALGOS),
    Family("on-policy", OnPolicyConfig, "on-policy", ("chpo", "hpo", "hppo-lag")),
    Family("switch", SwitchConfig, "CHPO switch and cost-update", ("chpo",)),
    Family("lagrange", LagrangeConfig, "Lagrange multiplier", LAGRANGIAN_ALGOS),
    Family("off-policy", OffPolicyConfig, "off-policy", tuple(OFFPOLICY_DEFAULTS)),
)
"""The families of :class:`TrainConfig`, in its field order."""


# The bases are listed last family first: a dataclass orders the fields of its bases from the
# last base to the first, so the fields (and config.json) read common, on-policy, ... in order.
@dataclass(frozen=True)
class TrainConfig(OffPolicyConfig, LagrangeConfig, SwitchConfig, OnPolicyConfig, CommonConfig):
    """Everything that defines a training run (saved as ``config.json`` in the run folder)."""

    def __post_init__(self) -> None:
        _coerce_cost_limits(self)  # any sequence -> a tuple of floats, before it is checked
        check_fields(self)
        _check_common(self)
        _check_on_policy(self)
        _check_switch(self)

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
        if self.task in ("parking", FROM_SPEC):
            return {}
        kwargs: dict[str, Any] = {"zone_layout": self.zone_layout}
        if self.zone_obs != "offsets":
            kwargs["zone_obs"] = self.zone_obs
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


# -- the rules across fields, per family ---------------------------------------------------------
def _coerce_cost_limits(cfg: TrainConfig) -> None:
    """``cost_limits`` as a non-empty tuple of floats (its items' range: :func:`check_fields`)."""
    limits = cfg.cost_limits
    if isinstance(limits, (int, float, str, bytes)) or not isinstance(limits, typing.Iterable):
        raise ValueError(
            f"cost_limits must be a sequence (one per cost signal), got {limits!r}")
    limits = tuple(limits)
    if not limits:
        raise ValueError("cost_limits must have one limit per cost signal, got none")
    for c in limits:
        if not _is_real(c):
            raise ValueError(f"cost_limits must be numbers, got {c!r} in {limits!r}")
    object.__setattr__(cfg, "cost_limits", tuple(float(c) for c in limits))


def _check_common(cfg: TrainConfig) -> None:
    if cfg.speed_limit is not None and cfg.task not in ("moving", "sliding"):
        raise ValueError(f"speed_limit applies to moving and sliding only, got task "
                         f"{cfg.task!r}")
    if cfg.task == FROM_SPEC:
        for name in ("num_zones", "cost_mode"):
            if getattr(cfg, name) is not None:
                raise ValueError(f"{name} applies to the built-in tasks, got {name}="
                                 f"{getattr(cfg, name)!r} with task {FROM_SPEC!r}")
        return
    # The task's own checks (num_zones, cost_mode, zone_layout, num_actuators) now, not when
    # training starts.
    from chpo_core.tasks import make_task

    make_task(cfg.task, **cfg.task_kwargs())


def _check_on_policy(cfg: TrainConfig) -> None:
    if cfg.rollout_actor != "torch" and cfg.algo in OFFPOLICY_DEFAULTS:  # off-policy
        raise ValueError(f"rollout_actor {cfg.rollout_actor!r} is for the on-policy "
                         f"algorithms; {cfg.algo} acts with its own networks")
    defaults = {**TASK_DEFAULTS[cfg.task], **ALGO_TASK_DEFAULTS.get((cfg.algo, cfg.task), {})}
    epoch_steps = ((cfg.num_envs or defaults["num_envs"])
                   * (cfg.rollout_steps or defaults["rollout_steps"]))
    if cfg.minibatch_size is not None and cfg.minibatch_size > epoch_steps:
        raise ValueError(f"minibatch_size must be in [1, num_envs * rollout_steps], "
                         f"got {cfg.minibatch_size}")


def _check_switch(cfg: TrainConfig) -> None:
    """The cost-step options are exclusive."""
    if cfg.cost_step_projection and cfg.cost_step_reward_weight:
        raise ValueError("cost_step_projection and cost_step_reward_weight are exclusive, "
                         f"got cost_step_reward_weight={cfg.cost_step_reward_weight}")
    if cfg.cost_step_keep_reward and (cfg.cost_step_projection or cfg.cost_step_reward_weight):
        raise ValueError("cost_step_keep_reward excludes cost_step_projection and "
                         "cost_step_reward_weight, got cost_step_keep_reward=True")


def task_field_defaults(config: TrainConfig) -> dict[str, Any]:
    """The task class's own defaults for the task fields ``config`` leaves ``None`` (so that
    a resolved config, and its ``config.json``, names the zones and cost it trained on)."""
    from chpo_core.tasks import TASKS

    if config.task == FROM_SPEC:
        return {}
    cls = TASKS[config.task]
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    return {name: defaults[name] for name in ("num_zones", "cost_mode")
            if getattr(config, name) is None and name in defaults}


# -- the one reflection: the CLI flags and the ROS parameters ------------------------------------
class ConfigField(NamedTuple):
    """One :class:`TrainConfig` field as :func:`config_fields` lists it."""

    name: str
    family: str
    """:attr:`Family.name` of the family that declares it."""
    type: Any
    """``int``, ``float``, ``str``, ``bool``, ``tuple[float, ...]`` or ``dict[str, Any]``
    (``None`` split off: see ``optional``)."""
    optional: bool
    """``None`` is a value (the per-task or per-algorithm default, or "off")."""
    default: Any
    help: str
    """The docstring under the field, on one line."""
    constraints: Constraints


@cache
def config_fields() -> tuple[ConfigField, ...]:
    """Every :class:`TrainConfig` field, in its order (:mod:`chpo_core.cli` makes the
    ``chpo train`` flags from them, :mod:`chpo_ros.nodes.train_params` the ROS parameters)."""
    docs = field_docs(TrainConfig)
    defaults = {f.name: (f.default if f.default_factory is dataclasses.MISSING
                         else f.default_factory()) for f in dataclasses.fields(TrainConfig)}
    family = {f.name: fam.name for fam in FAMILIES for f in dataclasses.fields(fam.cls)}
    return tuple(ConfigField(k.name, family[k.name], k.type, k.optional, defaults[k.name],
                             docs.get(k.name, ""), k.constraints)
                 for k in _kinds(TrainConfig))


@cache
def field_docs(cls: type = TrainConfig) -> dict[str, str]:
    """The docstring written under each field of a dataclass and of its dataclass bases
    (its help text)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        body = tree.body[0].body  # type: ignore[attr-defined]
        for node, nxt in pairwise(body):
            if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                    and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
                    and isinstance(nxt.value.value, str)):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs

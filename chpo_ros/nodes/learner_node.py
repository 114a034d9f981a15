"""``chpo-learner``: trains CHPO from recorded transitions with the headless code path.

    chpo-learner --ros-args -p env_namespaces:="['/env_0']" -p out_dir:=runs/ros_moving \\
        -p task:=moving -p seed:=0 -p rollout_steps:=200

It listens to the recorder's ``transition`` topic (RELIABLE, TRANSIENT_LOCAL, depth 10000) and
each env's
latched ``task_spec`` (refusing an env whose spec does not match the network), and is never
on the control path: the sims and the policy do not wait for it except through the
policy's on-policy pause. Per epoch:

1. :class:`~chpo_ros.logic.rollout_assembly.RolloutAssembler` collects ``rollout_steps``
   transitions per env of the *current* policy version (older ones are counted as stale and
   logged, fallback steps are not used) and orders them by ``(episode_id, step_id)``;
2. exactly headless ``CHPO.train_epoch``'s steps: ``start_rollout()``, then
   for each row ``t`` ``CHPO.record_step(t, obs_t, PolicyOutput(k, p, behaviour log-probs,
   *model.values(obs_t)), ...)`` (the critics' values of the ``N`` envs in one batch, as
   ``model.act`` computes them headless), ``finish_rollout(last_obs, tally)`` and
   ``learn(...)``;
3. ``checkpoint.pt`` in ``out_dir`` (written atomically, the headless format), then the
   latched ``PolicyUpdate`` (version = epochs done, path, sha256, the epoch's statistics),
   and a ``progress.csv`` row with the same keys as ``chpo train`` (plus TensorBoard).

Before the first epoch it publishes version 0 (its initial weights, the same a fresh policy
builds from the same seed) once its transition subscription has matched
``wait_for_transition_publishers`` publishers: a policy in train mode answers nothing
before that, so no transition is produced that the learner could miss. After
``total_steps`` (or ``max_epochs``) it exits (``exit_when_done``).

**A robot's own shape** (``-p task:=from_spec``): the network is built from the first
TaskSpec of its envs (obs_dim, K, P, param_mask, parameter bounds, cost names), with the
TaskSpec's ``cost_limits`` unless ``cost_limits`` is set (one log line says which applies
and why); every later TaskSpec is compared with that spec field by field. A resumed robot
run rebuilds the network from the checkpoint's task record (docs/robot_bridge.md, "Your own
robot's shape").

Without ``resume``, an ``out_dir`` that already holds a ``checkpoint.pt`` is refused (exit
code 2, naming ``resume``) rather than overwritten from epoch 0.

**Restarted live** (``-p resume:=OUT_DIR`` while the rest of the graph runs): the learner
loads the checkpoint of its last epoch, which also holds its assembler's state (what each
env's rollouts consumed, the running episode totals), and publishes that version again (a
policy that has it already ignores it). The recorder's transition topic keeps the last
10000 transitions for late joiners (TRANSIENT_LOCAL), so the restarted learner receives the
transitions it had not used yet, among them the ones recorded while it was down: it trains
the next epoch from them and the policy, held by its on-policy pause, gets the next version.
What was consumed before the restart is counted ``late`` and neither used nor tallied
again, so the run continues as if the learner had never stopped (bit for bit, tested), as
long as the transitions since its last checkpoint fit the history (10000, e.g. 3 epochs of
Moving's 3200 steps; the learner checkpoints every epoch).
"""

from __future__ import annotations

import collections
import copy
import dataclasses
import functools
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from chpo_msgs.msg import Observation, PolicyUpdate, Transition
from chpo_msgs.msg import TaskSpec as TaskSpecMsg
from rcl_interfaces.msg import SetParametersResult

from chpo_core.algos import ALGORITHMS
from chpo_core.algos.onpolicy import OnPolicyAlgorithm
from chpo_core.checkpoint import load_checkpoint, save_checkpoint, sha256_of
from chpo_core.config import TrainConfig
from chpo_core.policy import PolicyOutput
from chpo_core.tasks import HybridTask
from chpo_core.tasks.spec_task import (
    FROM_SPEC,
    RECORD_KEY,
    SpecTask,
    task_from_record,
    task_record,
)
from chpo_core.training import ProgressLog
from chpo_ros.logic.rollout_assembly import (
    Rollout,
    RolloutAssembler,
    StallWatch,
    first_nonfinite,
    stall_cause,
)
from chpo_ros.logic.validation import InputSpec, Problem
from chpo_ros.messages import topics as itf
from chpo_ros.messages.conversions import (
    PolicyUpdateData,
    TaskSpecData,
    build_policy_update,
    parse_task_spec,
)
from chpo_ros.messages.wire import decode_transition
from chpo_ros.nodes.params import declare_config, describe, option
from chpo_ros.nodes.runtime import ChpoNode, main_for
from chpo_ros.nodes.train_params import (
    TrainParams,
    cost_limits_given,
    train_config,
    updated_config,
)

START_PERIOD_S = 0.05
STALL_CHECK_PERIOD_S = 1.0
EXIT_STALLED = 3
START_GRACE_S = 0.3
PROBE_S = 1.0
"""How long a stalled env's observation topic is listened to, to tell a stuck recorder
from a stuck sim."""
CHECKPOINT_NAME = "checkpoint.pt"
ASSEMBLY_KEY = "ros_assembly"
"""Checkpoint entry of the learner's assembler state (:meth:`RolloutAssembler.state_dict`);
headless ``chpo train --resume`` ignores it."""


@dataclass(frozen=True)
class LearnerConfig:
    """``chpo-learner`` parameters (plus the training parameters of :data:`TrainParams`)."""

    env_namespaces: tuple[str, ...] = option(
        (), "Namespaces of the envs to train on, e.g. ['/env_0', '/env_1'] (transitions are "
        "matched by their frame_id, the namespace without '/'); empty: ['/env_0'].")
    out_dir: str = option("", "Run folder (config.json, progress.csv, tb/, checkpoint.pt); "
                          "empty: runs/ros_<task>_<date>_<time>.")
    config_json: str = option("", "A TrainConfig JSON (a run's config.json) replacing the "
                              "individual training parameters.")
    resume: str = option("", "Continue training from this checkpoint (a checkpoint.pt, or a "
                         "run folder holding one, e.g. a headless run): network, optimizer, "
                         "epoch and step counters, cost estimator and RNG states. The "
                         "training configuration is config_json's if given, else the "
                         "checkpoint's (num_envs = the learner's envs; a total_steps >= 0 "
                         "parameter overrides it); max_epochs counts from epoch 0, as "
                         "headless. The checkpoint's env state is not used: the sims are "
                         "the envs.")
    transition_topic: str = option("/transition", "The recorder's Transition topic.")
    policy_update_topic: str = option("/policy_update", "Topic of the published PolicyUpdate.")
    wait_for_transition_publishers: int = option(
        1, "Transition publishers (recorders) that must have matched before version 0 is "
        "published.", low=0, high=1000)
    max_epochs: int = option(0, "Stop after this many epochs (0: total_steps decides).",
                             low=0, high=2**31 - 1)
    exit_when_done: bool = option(True, "Exit once the last epoch's PolicyUpdate is out.")
    tensorboard: bool = option(True, "Also write TensorBoard events to out_dir/tb.")
    exit_on_mismatch: bool = option(False, "Exit (code 1) when a TaskSpec does not match.")
    stats_period: float = option(10.0, "Seconds between waiting-status log lines (0: off).",
                                 low=0.0, high=1e6)
    stall_timeout: float = option(
        60.0, "Seconds without a usable transition from an env that the epoch still needs "
        "before it is reported as stalled (an error naming it; 0: never).", low=0.0,
        high=86_400.0)
    exit_on_stall: bool = option(False, "Exit (code 3) when an env stalls, instead of "
                                 "waiting for it to come back; checkpoint.pt keeps the last "
                                 "completed epoch.")

    def __post_init__(self) -> None:
        for ns in self.env_namespaces:
            if not ns.startswith("/"):
                raise ValueError(f"parameter env_namespaces entries must be absolute, got {ns!r}")


def run_epoch(algo: OnPolicyAlgorithm, rollout: Rollout, rollout_seconds: float = float("nan")
              ) -> tuple[dict[str, Any], dict[str, Any]]:
    """One headless epoch (``CHPO.train_epoch``) on an assembled rollout; returns the
    ``progress.csv`` row and the episode statistics."""
    algo.start_rollout()
    for t in range(len(rollout.obs)):
        obs = rollout.obs[t]
        v_r, v_c = algo.model.values(obs)
        out = PolicyOutput(rollout.k[t], rollout.p[t], rollout.log_prob_discrete[t],
                           rollout.log_prob_continuous[t], v_r, v_c)
        algo.record_step(t, obs, out, rollout.reward[t], rollout.cost[t], rollout.terminated[t],
                         rollout.truncated[t], rollout.final_obs[t])
    batch, stats = algo.finish_rollout(rollout.last_obs, rollout.episodes)
    return algo.learn(batch, stats, rollout_seconds), stats


def guarded_epoch(algo: OnPolicyAlgorithm, rollout: Rollout, rollout_seconds: float = float("nan")
                  ) -> tuple[dict[str, Any], dict[str, Any], str | None]:
    """:func:`run_epoch`, but an update that leaves a NaN / inf in the network is undone:
    the weights and the optimizer go back to before it (the counters, the epoch included,
    move on, so the policy still gets a new version). Returns ``(row, stats, name of the
    first non-finite tensor or None)``."""
    before = (copy.deepcopy(algo.model.state_dict()), copy.deepcopy(algo.optimizer.state_dict()))
    row, stats = run_epoch(algo, rollout, rollout_seconds)
    bad = first_nonfinite(algo.model.state_dict())
    if bad is not None:
        algo.model.load_state_dict(before[0])
        algo.optimizer.load_state_dict(before[1])
    return row, stats, bad


def resume_checkpoint(path: str) -> dict[str, Any]:
    """The checkpoint at ``path`` (a file, or a run folder's ``checkpoint.pt``), loaded with
    ``weights_only=True``; ``ValueError`` naming the parameter otherwise."""
    file = Path(path)
    if file.is_dir():
        file = file / CHECKPOINT_NAME
    try:
        state = load_checkpoint(file)
    except Exception as err:  # missing file, not a weights-only checkpoint, ...
        raise ValueError(f"parameter resume: cannot load {str(file)!r}: {err}") from None
    if not isinstance(state, dict) or not {"config", "model", "counters"} <= set(state):
        raise ValueError(f"parameter resume: {str(file)!r} is not a CHPO checkpoint")
    return state


def resumed_config(state: dict[str, Any], num_envs: int, total_steps: int = -1
                   ) -> TrainConfig:
    """The checkpoint's ``TrainConfig`` for ``num_envs`` envs (``total_steps >= 0``
    replaces its budget)."""
    data = {**state["config"], "num_envs": num_envs}
    if total_steps is not None and total_steps >= 0:
        data["total_steps"] = total_steps
    try:
        return TrainConfig.from_dict(data).resolved()
    except (TypeError, ValueError) as err:
        raise ValueError(f"parameter resume: the checkpoint's config is not usable: {err}"
                         ) from None


def load_resumed(algo: OnPolicyAlgorithm, state: dict[str, Any], path: str = "") -> None:
    """Load a checkpoint's learner state into ``algo`` (everything but the env state, which
    the sims own; the checkpoint may come from a run with another number of envs)."""
    if state.get("architecture") != algo.model.architecture():
        raise ValueError(f"parameter resume: the network of {path!r} "
                         f"{state.get('architecture')} is not the one of this config "
                         f"{algo.model.architecture()}")
    try:
        algo.load_state_dict({**state, "env": algo.state_dict()["env"]})
    except (KeyError, IndexError, TypeError, ValueError, RuntimeError) as err:
        raise ValueError(f"parameter resume: {path!r} does not load into this config's "
                         f"learner: {type(err).__name__}: {' '.join(str(err).split())[:300]}"
                         ) from None


def cost_limits_source(resumed: bool, config_json: bool, parameter: bool) -> str | None:
    """Where the learner's cost limits come from, in order of precedence; None: nobody gave
    them (a robot's TaskSpec then gives them, a built-in task TrainConfig's default)."""
    if config_json:
        return "from config_json"
    if resumed:
        return "from the checkpoint (resume)"
    if parameter:
        return "set by the cost_limits parameter"
    return None


def on_policy_algorithm(config: TrainConfig, task: HybridTask[Any] | None = None
                        ) -> OnPolicyAlgorithm:
    """The algorithm ``config.algo`` names, which must be on-policy: the learner trains from
    the rollouts the policy node collects (``ValueError`` naming the parameter otherwise);
    on ``task`` if given (a robot's spec task), else on the config's."""
    cls = ALGORITHMS[config.algo]
    if not issubclass(cls, OnPolicyAlgorithm):
        raise ValueError(f"parameter algo: the learner trains the on-policy algorithms "
                         f"(chpo, hpo, hppo-lag), got {config.algo!r}")
    return cls(config, task)


class LearnerNode(ChpoNode):
    """The CHPO learner node (module docstring)."""

    def __init__(self, node_name: str = "chpo_learner", **kwargs: Any):
        super().__init__(node_name, **kwargs)
        self.cfg = cfg = declare_config(self, LearnerConfig)
        params = declare_config(self, TrainParams)
        namespaces = list(cfg.env_namespaces) or ["/env_0"]
        self.env_index = {ns.strip("/"): i for i, ns in enumerate(namespaces)}
        resume_state = resume_checkpoint(cfg.resume) if cfg.resume else None
        if resume_state is not None and not cfg.config_json:
            self.train_cfg = resumed_config(resume_state, len(namespaces), params.total_steps)
        else:
            self.train_cfg = train_config(params, len(namespaces), cfg.config_json)
        self._resume_state = resume_state
        self._limits_why = cost_limits_source(resume_state is not None, bool(cfg.config_json),
                                              cost_limits_given(params))
        """Why the config's cost limits apply; None: not given (the TaskSpec's with
        task from_spec, else TrainConfig's default)."""
        self._pending_cfg: TrainConfig | None = None
        algo = None
        if self.train_cfg.task != FROM_SPEC:
            algo = self._make_algo(None)
        elif resume_state is not None:  # a robot's run: its network from the stored spec
            if RECORD_KEY not in resume_state:
                raise ValueError(f"parameter resume: {cfg.resume!r} holds no task record "
                                 f"({RECORD_KEY!r}) to build the robot's network from")
            algo = self._make_algo(task_from_record(resume_state[RECORD_KEY]))
        self.out = Path(cfg.out_dir) if cfg.out_dir else Path("runs") / time.strftime(
            f"ros_{self.train_cfg.task}_%Y%m%d_%H%M%S")
        if not cfg.resume and (self.out / CHECKPOINT_NAME).exists():
            # Starting at epoch 0 would overwrite the run (a restart with the first command).
            raise ValueError(f"parameter resume: out_dir {str(self.out)!r} already holds "
                             f"{CHECKPOINT_NAME}; continue it with -p resume:={self.out}, or "
                             "give another out_dir")
        self.out.mkdir(parents=True, exist_ok=True)
        tc = self.train_cfg
        assert tc.total_steps is not None and tc.rollout_steps is not None
        self.total_epochs = (cfg.max_epochs if cfg.max_epochs
                             else math.ceil(tc.total_steps / tc.steps_per_epoch))
        self.namespaces = namespaces
        self.built = False
        """Whether the algorithm exists: at once for a built-in task or a resume, at the
        first usable TaskSpec for task from_spec (its network is built from that spec)."""
        self.algo: OnPolicyAlgorithm
        self.assembler: RolloutAssembler
        self.log: ProgressLog
        if algo is not None:
            self._build(algo)
        self.stall_watch = StallWatch(len(namespaces), cfg.stall_timeout)
        self.spec_ok: dict[str, bool | None] = dict.fromkeys(self.env_index)
        for ns in namespaces:
            name = ns.strip("/")
            self.create_subscription(
                TaskSpecMsg, f"{ns.rstrip('/')}/{itf.TASK_SPEC}",
                functools.partial(self._on_spec, name), itf.LATCHED)
        # raw samples decoded by chpo_ros.messages.wire (docs/ros.md, "Lockstep speed")
        self.transition_sub = self.create_subscription(
            Transition, cfg.transition_topic, self._on_transition, itf.TRANSITIONS,
            qos_overriding_options=itf.QOS_OVERRIDES, raw=True)
        self.update_pub = self.create_publisher(PolicyUpdate, cfg.policy_update_topic,
                                                itf.LATCHED)
        self.started = False
        self.started_at = 0.0
        self.collect_started = 0.0
        self.unknown_envs = 0
        self.nonfinite_updates = 0
        """Epochs whose update was undone because it made the weights non-finite."""
        self.stall_reports: list[str] = []
        self._limits_noted: set[str] = set()
        self._last_update: PolicyUpdateData | None = None
        self.top_ups = 0
        """Times this learner asked the policy for more transitions of a version."""
        self._since_usable: list[collections.Counter[str]] = [
            collections.Counter() for _ in namespaces]
        """Per env: how its transitions were classified since its last usable one."""
        self._last_arrival = [0.0] * len(namespaces)
        self._probes: dict[int, tuple[Any, list[int], float]] = {}
        self._matched_at: float | None = None
        self._start_timer = self.create_timer(START_PERIOD_S, self._try_start)
        if cfg.stats_period > 0:
            self.create_timer(cfg.stats_period, self._log_waiting)
        if cfg.stall_timeout > 0:
            self.create_timer(min(cfg.stall_timeout / 4, STALL_CHECK_PERIOD_S),
                              self._check_stall)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        if not self.built:
            self.get_logger().info(
                f"task {FROM_SPEC!r}: the network is built from the first TaskSpec of "
                f"{[ns.strip('/') for ns in namespaces]}; then {len(namespaces)} env(s) x "
                f"{tc.rollout_steps} steps per epoch, {self.total_epochs} epoch(s), into "
                f"{self.out}")

    def _make_algo(self, task: HybridTask[Any] | None) -> OnPolicyAlgorithm:
        """The algorithm on ``task`` (a robot's spec task; None: the config's built-in
        task), with the resumed state if any."""
        algo = on_policy_algorithm(self.train_cfg, task)
        if self._resume_state is not None:
            load_resumed(algo, self._resume_state, self.cfg.resume)
        return algo

    def _build(self, algo: OnPolicyAlgorithm, source: str = "") -> None:
        """Take ``algo``: the run files and the rollout assembler; ``source`` names the env
        whose TaskSpec its task comes from."""
        cfg, tc = self.cfg, self.train_cfg
        self.algo = algo
        resume_state = self._resume_state
        spec = self.algo.task.spec
        (self.out / "config.json").write_text(json.dumps(tc.to_dict(), indent=2))
        if isinstance(self.algo.task, SpecTask):  # what the network was built from, readable
            (self.out / "task_spec.json").write_text(
                json.dumps(task_record(self.algo.task), indent=2))
        self.log = ProgressLog(self.out, keep_epochs=self.algo.epoch,
                               tensorboard=cfg.tensorboard)
        assert tc.rollout_steps is not None
        self.assembler = RolloutAssembler(
            len(self.namespaces), tc.rollout_steps, spec.num_costs, version=self.algo.epoch,
            inputs=InputSpec(spec.obs_dim, spec.num_costs, spec.num_discrete, spec.num_params),
            env_names=list(self.env_index),
            on_reject=lambda env, line: self.get_logger().warning(line))
        if resume_state is not None and ASSEMBLY_KEY in resume_state:
            # A learner restarted live: what its rollouts consumed before the restart is not
            # used or tallied again when the recorder's history delivers it once more.
            try:
                self.assembler.load_state_dict(resume_state[ASSEMBLY_KEY])
            except (KeyError, IndexError, TypeError, ValueError) as err:
                raise ValueError(f"parameter resume: {cfg.resume!r} holds an assembler state "
                                 f"this learner cannot use: {err}") from None
        self.built = True
        log = self.get_logger()
        if resume_state is not None:
            log.info(f"resumed from {cfg.resume} at epoch {self.algo.epoch}, "
                     f"global step {self.algo.global_step}")
        what = (f"robot {spec.name!r} (task {FROM_SPEC} from the TaskSpec of {source}: "
                f"obs_dim {spec.obs_dim}, K {spec.num_discrete}, P {spec.num_params}, costs "
                f"{list(spec.cost_names)})" if tc.task == FROM_SPEC and source
                else f"robot {spec.name!r} (task {FROM_SPEC}, from the checkpoint)"
                if tc.task == FROM_SPEC else repr(tc.task))
        log.info(f"training {tc.algo} on {what}: {len(self.namespaces)} env(s) x "
                 f"{tc.rollout_steps} steps per epoch, {self.total_epochs} epoch(s), into "
                 f"{self.out}")
        log.info(f"cost limits {list(tc.cost_limits)} for {list(spec.cost_names)}: "
                 + (self._limits_why or ("TrainConfig's default (cost_limits not set)"
                                         if tc.task != FROM_SPEC else
                                         f"the TaskSpec's of {source} (cost_limits not set)")))

    def _build_from_spec(self, name: str, data: TaskSpecData) -> bool:
        """Build the network from env ``name``'s TaskSpec (task from_spec): its shapes and
        bounds, and its cost limits unless the user gave them. False if it cannot be."""
        try:
            task = data.to_task()
        except ValueError as err:
            self.get_logger().error(f"[{name}] TaskSpec {data.task_name!r} cannot make a "
                                    f"network, not training: {err}")
            return False
        if self._limits_why is None:
            self.train_cfg = dataclasses.replace(
                self.train_cfg, cost_limits=tuple(float(c) for c in data.cost_limits))
        try:
            self._build(self._make_algo(task), source=name)
        except ValueError as err:  # e.g. cost_limits given with another number of costs
            self.get_logger().error(f"[{name}] cannot train on TaskSpec {data.task_name!r}: "
                                    f"{err}")
            self.exit_code = 2
            self.finished = True
            return False
        return True

    # -- start-up -------------------------------------------------------------------------
    def _on_spec(self, name: str, msg: TaskSpecMsg) -> None:
        if self.finished:
            return
        try:
            data: TaskSpecData | None = parse_task_spec(msg)
        except ValueError as err:
            data, problems = None, [f"invalid TaskSpec: {err}"]
        if data is not None and not self.built and not self._build_from_spec(name, data):
            self.spec_ok[name] = False
            return
        if not self.built:  # an invalid first TaskSpec: nothing to build from
            self.spec_ok[name] = False
            self.get_logger().error(f"[{name}] {problems[0]}, not training")
            return
        if data is not None:
            task = self.algo.task
            problems = data.refusal(task_record(task) if isinstance(task, SpecTask) else None,
                                    task.spec)
            self._note_cost_limits(name, data)
        if self.spec_ok[name] and problems:
            # re-published with other shapes: refused, the env keeps the accepted one
            self.assembler.now = time.monotonic()
            self.assembler.reject(self.env_index[name],
                                  Problem("spec_mismatch", "; ".join(problems)), "TaskSpec")
            return
        self.spec_ok[name] = not problems
        if problems:
            self.get_logger().error(f"[{name}] TaskSpec does not match the network, not "
                                    f"training: {'; '.join(problems)}")
            if self.cfg.exit_on_mismatch:
                self.exit_code = 1
                self.finished = True

    def _note_cost_limits(self, name: str, data: TaskSpecData) -> None:
        """Say once per env when its TaskSpec advertises other limits than the ones that
        apply (a built-in task, or limits the user gave)."""
        limits = np.asarray(self.algo.cost_limits, dtype=np.float64)
        if name in self._limits_noted or (limits.shape == data.cost_limits.shape
                                          and np.array_equal(limits, data.cost_limits)):
            return
        self._limits_noted.add(name)
        why = self._limits_why or "TrainConfig's default, since the task is built in"
        self.get_logger().warning(
            f"[{name}] its TaskSpec's cost_limits {data.cost_limits.tolist()} are not the ones "
            f"that apply, {limits.tolist()} ({why})")

    def _try_start(self) -> None:
        if not all(self.spec_ok.values()):
            return
        if self.transition_sub.get_publisher_count() < self.cfg.wait_for_transition_publishers:
            self._matched_at = None
            return
        # This side has matched the recorder's writer; give the writer the same moment to
        # match this reader (discovery exchanges both at once), so the first transition
        # cannot be sent before it counts this subscription.
        now = time.monotonic()
        if self._matched_at is None:
            self._matched_at = now
        if now - self._matched_at < START_GRACE_S:
            return
        self.destroy_timer(self._start_timer)
        self.started = True
        self.started_at = self.collect_started = time.perf_counter()
        self.stall_watch.epoch_started(time.monotonic())
        self._publish_version(None)
        self.get_logger().info("version 0 published; collecting")
        self._maybe_update()

    def _log_waiting(self) -> None:
        if not self.started:
            missing = [n for n, ok in self.spec_ok.items() if ok is None]
            refused = [n for n, ok in self.spec_ok.items() if ok is False]
            self.get_logger().info(
                f"waiting: TaskSpec refused for {refused} (see the error above), not received "
                f"for {missing}" if refused else f"waiting: TaskSpec of {missing}" if missing
                else "waiting for the recorder's transition topic")
            return
        self.get_logger().info(
            f"version {self.assembler.version}: usable transitions per env "
            f"{self.assembler.counts()} of {self.assembler.rollout_steps}; "
            f"{self.assembler.stats.as_dict()}")

    # -- training -------------------------------------------------------------------------
    def _on_transition(self, sample: bytes) -> None:
        try:
            t = decode_transition(sample)
        except ValueError as err:
            self.get_logger().warning(f"undecodable transition ignored: {err}",
                                      throttle_duration_sec=5.0)
            return
        env = self.env_index.get(t.frame_id)
        if env is None:
            self.unknown_envs += 1
            self.get_logger().warning(f"transition of unknown env {t.frame_id!r} "
                                      f"ignored", throttle_duration_sec=5.0)
            return
        if self.spec_ok[t.frame_id] is False or self.finished or not self.built:
            return
        self.assembler.now = self._last_arrival[env] = time.monotonic()
        kind = self.assembler.add(env, t)
        if kind == "used":
            self.stall_watch.progress(env, self.assembler.now)
            self._since_usable[env].clear()
            self._stop_probe(env)
        else:
            self._since_usable[env][kind] += 1
        if kind == "stale":
            self.get_logger().info(
                f"stale transition (version {t.policy_version} < "
                f"{self.assembler.version}) not used", throttle_duration_sec=5.0)
        self._maybe_update()

    def _maybe_update(self) -> None:
        # A loop: after a live restart the recorder's history may already hold the
        # transitions of the next versions (the policy was ahead of the checkpoint).
        while self.started and not self.finished and self.assembler.ready():
            self._update()

    def _update(self) -> None:
        if self._pending_cfg is not None:
            self._apply_config(self._pending_cfg)
        num_stale = self.assembler.epoch_stale
        rollout = self.assembler.take()
        row, stats, bad = guarded_epoch(self.algo, rollout,
                                        time.perf_counter() - self.collect_started)
        if bad is not None:
            self.nonfinite_updates += 1
            self.get_logger().error(
                f"epoch {self.algo.epoch}: the update made {bad} non-finite; it is undone, "
                f"version {self.algo.epoch} publishes the weights of the version before "
                f"({self.nonfinite_updates} such epoch(s) so far)")
        elapsed = time.perf_counter() - self.started_at
        row["time/elapsed"] = elapsed
        row["time/steps_per_second"] = self.algo.global_step / max(elapsed, 1e-9)
        self.log.append(row)
        self.assembler.advance(self.algo.epoch)
        self._publish_version(row, stats, num_stale=num_stale)
        self.collect_started = time.perf_counter()
        self.stall_watch.epoch_started(time.monotonic())
        for seen in self._since_usable:
            seen.clear()
        self.get_logger().info(
            f"epoch {self.algo.epoch}/{self.total_epochs}: {row['switch/branch']} update, "
            f"reward {row['charts/episodic_return']:.3f}, cost estimate "
            f"{row['switch/cost_estimate']:.3f} ({row['charts/episodes']} episode(s)); "
            f"update {row['time/update_s']:.2f} s")
        if self.algo.epoch >= self.total_epochs and self.cfg.exit_when_done:
            self.finished = True

    def _check_stall(self) -> None:
        if not self.started or self.finished:
            return
        watch, now = self.stall_watch, time.monotonic()
        counts = self.assembler.counts()
        steps = self.assembler.rollout_steps
        stalled = [i for i in watch.stalled(counts, steps, now) if i not in watch.reported]
        adopted = [(i, n) for i in stalled if (n := self.assembler.adopt_parked(i))]
        if adopted:  # a sim restarted live: its ids jumped and the pause holds its 2nd step
            for i, n in adopted:
                watch.progress(i, now)
                self.get_logger().warning(
                    f"[{list(self.env_index)[i]}] stalled with {n} transition(s) whose ids are "
                    "far ahead of its stream (a restarted sim or bridge): taken")
            self._maybe_update()
            return
        causes = [(i, cause) for i in stalled if (cause := self._stall_cause(i, now))]
        if not causes:
            return
        watch.reported.update(i for i, _ in causes)
        names = list(self.env_index)
        what = "; ".join(f"{names[i]} ({counts[i]}/{steps}, idle "
                         f"{watch.idle_seconds(i, now):.0f} s): {cause}" for i, cause in causes)
        head = f"epoch {self.algo.epoch + 1} stalled: no usable transition from {what}. "
        self.stall_reports.append(head)
        if self.cfg.exit_on_stall:
            self.get_logger().error(
                f"{head}Exiting (exit_on_stall). {self.out / CHECKPOINT_NAME} holds epoch "
                f"{self.algo.epoch}; resume:={self.out} continues from it with the envs given")
            self.exit_code = EXIT_STALLED
            self.finished = True
            return
        # Transitions the policy counted as answered may never have been recorded (a
        # recorder restarted live): ask for more of this version, so the epoch can complete.
        self._ask_for_more()
        self.get_logger().error(
            f"{head}Asked the policy for more transitions of version {self.algo.epoch}; "
            f"waiting, or stop and continue without it with resume:={self.out}")

    def _stall_cause(self, env: int, now: float) -> str | None:
        """Why env ``env`` gives no usable transition (:func:`stall_cause`); None while its
        observation topic is being probed (nothing at all arrived from it)."""
        seen = self._since_usable[env]
        if seen and now - self._last_arrival[env] < self.stall_watch.timeout:
            return stall_cause(dict(seen))
        probe = self._probes.get(env)
        if probe is None:
            count = [0]

            def on_sample(sample: bytes) -> None:
                count[0] += 1

            topic = f"{self.namespaces[env].rstrip('/')}/{itf.OBSERVATION}"
            sub = self.create_subscription(Observation, topic, on_sample, itf.CONTROL,
                                           raw=True)
            self._probes[env] = (sub, count, now)
            return None
        if now - probe[2] < PROBE_S:
            return None
        self._stop_probe(env)
        return stall_cause({}, probe[1][0])

    def _stop_probe(self, env: int) -> None:
        probe = self._probes.pop(env, None)
        if probe is not None:
            self.destroy_subscription(probe[0])

    def _publish_version(self, row: dict[str, Any] | None, stats: dict[str, Any] | None = None,
                         num_stale: int = 0) -> None:
        algo = self.algo
        state = {**algo.state_dict(), ASSEMBLY_KEY: self.assembler.state_dict()}
        path = save_checkpoint(state, self.out / CHECKPOINT_NAME).resolve()
        names = algo.task.spec.cost_names
        estimate = np.full(len(names), np.nan)
        if row is not None:
            estimate = np.array([row[f"switch/cost_estimate{'' if i == 0 else '_' + n}"]
                                 for i, n in enumerate(names)], dtype=np.float64)
        self._last_update = PolicyUpdateData(
            version=algo.epoch, checkpoint_path=str(path), sha256=sha256_of(path),
            epoch=algo.epoch, global_step=algo.global_step,
            cost_update=bool(row is not None and row["switch/branch"] == "cost"),
            episodic_cost_estimate=estimate,
            episodic_reward=float(stats["episodic_return"]) if stats else float("nan"),
            num_episodes=int(stats["episodes"]) if stats else 0,
            num_transitions_used=algo.config.steps_per_epoch if row is not None else 0,
            num_stale_transitions=num_stale, stamp_ns=self.get_clock().now().nanoseconds)
        self.update_pub.publish(build_policy_update(self._last_update, num_costs=len(names)))

    def _ask_for_more(self) -> None:
        """The current version again as a ``top_up`` update: a policy holding its envs in
        its on-policy pause answers another rollout's worth under it, so an epoch that lost
        transitions (a recorder restarted live, ...) can still complete."""
        last = self._last_update
        if last is None:
            return
        self.top_ups += 1
        data = last._replace(top_up=True, stamp_ns=self.get_clock().now().nanoseconds)
        self.update_pub.publish(build_policy_update(
            data, num_costs=len(self.algo.task.spec.cost_names)))

    # -- runtime parameters ---------------------------------------------------------------
    def _on_set_parameters(self, parameters: list[Any]) -> SetParametersResult:
        current = self._pending_cfg or (self.algo.config if self.built else self.train_cfg)
        try:
            new = updated_config(current, parameters)
        except ValueError as err:
            return SetParametersResult(successful=False, reason=str(err))
        if new is not current:
            self._pending_cfg = new
            self.get_logger().info("training parameters changed; applied at the next epoch")
        return SetParametersResult(successful=True)

    def _apply_config(self, cfg: TrainConfig) -> None:
        algo = self.algo
        if cfg.learning_rate != algo.config.learning_rate:
            for group in algo.optimizer.param_groups:
                group["lr"] = cfg.learning_rate
        algo.config = cfg
        assert cfg.total_steps is not None
        if not self.cfg.max_epochs:
            self.total_epochs = math.ceil(cfg.total_steps / cfg.steps_per_epoch)
        self._pending_cfg = None
        (self.out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))

    def on_stop(self, spin: Callable[[float], None]) -> None:
        if not self.built:
            self.get_logger().info("stopped before training: no TaskSpec made a network")
            return
        self.log.close()
        stats = self.assembler.stats.as_dict()
        rejected = {r.env: r.as_dict() for r in self.assembler.rejections if r.total}
        self.get_logger().info(f"stopped after {self.algo.epoch} epoch(s): {stats}, "
                               f"unknown env {self.unknown_envs}"
                               + (f", rejected {rejected}" if rejected else ""))


def main(args: list[str] | None = None) -> int:
    return main_for(LearnerNode, args, help_text=(
        f"{__doc__}\nParameters:\n{describe(LearnerConfig)}\n"
        f"Training parameters (TrainConfig; settable ones apply at the next epoch):\n"
        f"{describe(TrainParams)}"))


if __name__ == "__main__":
    sys.exit(main())

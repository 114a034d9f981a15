"""``chpo-policy``: the CHPO policy node, answering observations with hybrid actions.

    chpo-policy --ros-args -p env_namespaces:="['/env_0']" -p checkpoint:=runs/x/checkpoint.pt
    chpo-policy --ros-args -p env_namespaces:="['/env_0', '/env_1']" -p task:=moving -p seed:=0

Two modes (``mode``, default ``auto``: ``eval`` with a ``checkpoint``, else ``train``):

* ``eval``: the network of ``checkpoint`` (loaded with ``weights_only=True``), answering
  every non-terminal observation at once; ``deterministic`` defaults to true.
* ``train``: a fresh network built exactly as headless ``CHPO(config)`` builds it
  (``torch.manual_seed(seed)`` first; the training parameters, or ``config_json``), or the
  ``checkpoint``'s. It waits for the learner's first ``PolicyUpdate`` before answering,
  answers the envs of one rollout step in one batch, and pauses an env after
  ``rollout_steps`` used answers until the next version is in (the on-policy pause, see
  :mod:`chpo_ros.logic.policy`); ``deterministic`` defaults to false.

With ``task:=from_spec`` and no checkpoint, the fresh network is built from the first
TaskSpec, as the learner builds it; a robot's network (fresh or a checkpoint's) then checks
every TaskSpec against its task record, naming each differing field with both values
(docs/robot_bridge.md, "Your own robot's shape").

Per env namespace it subscribes ``task_spec`` (latched) and ``observation`` and publishes
``action``; an env whose TaskSpec does not match the network (obs_dim, K, P, param_mask,
number of costs) is refused: the mismatching fields are logged and its observations are
not answered (``exit_on_mismatch``: the node exits with code 1). The first answer to an env
waits until its action publisher has matched ``wait_for_action_subscribers`` subscriptions
(the sim and the recorder). ``PolicyUpdate`` (latched, ``policy_update_topic``) swaps the
weights between answers, after the file's sha256 matched the message (the bytes that were
hashed are the bytes loaded, with ``weights_only=True``); a wrong digest, an unreadable
file or a network of another shape is logged and ignored. Sampling uses a
``torch.Generator`` seeded with ``seed`` (headless ``CHPO.sample_generator``); with
``rollout_actor:=numpy`` the numpy actor acts, with the numpy generator headless rollouts
with that setting use (``CHPO.numpy_sample_rng``).
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from chpo_msgs.msg import HybridAction, Observation, PolicyUpdate
from chpo_msgs.msg import TaskSpec as TaskSpecMsg
from rcl_interfaces.msg import ParameterDescriptor, ParameterType

from chpo_core.checkpoint import load_checkpoint, load_policy, policy_of
from chpo_core.config import TrainConfig
from chpo_core.policy import HybridActorCritic
from chpo_core.tasks import HybridTask, make_task
from chpo_core.tasks.spec_task import FROM_SPEC, RECORD_KEY, task_record
from chpo_ros.logic.policy import EPISODES_KEPT, EpisodeLog, EpisodeMeter, NetworkShape, PolicyLogic
from chpo_ros.logic.validation import NONFINITE_OBS, InputSpec, Problem
from chpo_ros.messages import topics as itf
from chpo_ros.messages.conversions import (
    ActionData,
    TaskSpecData,
    parse_policy_update,
    parse_task_spec,
)
from chpo_ros.messages.wire import decode_observation, encode_action
from chpo_ros.nodes.params import declare_config, describe, option
from chpo_ros.nodes.runtime import ChpoNode, main_for
from chpo_ros.nodes.train_params import FixedTrainParams, train_config

GATE_PERIOD_S = 0.01
MAX_CHECKPOINT_BYTES = 1 << 30


@dataclass(frozen=True)
class PolicyConfig:
    """``chpo-policy`` parameters (plus the training parameters of :data:`TrainParams`)."""

    env_namespaces: tuple[str, ...] = option(
        (), "Namespaces of the envs to answer, e.g. ['/env_0', '/env_1']; empty: this "
        "node's own namespace.")
    checkpoint: str = option("", "Checkpoint to load (weights_only); empty: a fresh network "
                             "from the training parameters (or config_json).")
    config_json: str = option("", "A TrainConfig JSON (a run's config.json) replacing the "
                              "individual training parameters.")
    mode: str = option("auto", "train (wait for the learner, batch the envs, pause after "
                       "rollout_steps per env) or eval (answer at once); auto: eval with a "
                       "checkpoint, else train.", choices=("auto", "train", "eval"))
    batch_envs: bool = option(True, "Train mode: act on the envs of one rollout step in one "
                              "batch, as headless training does.")
    stall_timeout: float = option(
        10.0, "Train mode with batch_envs: seconds a batch waits for an env with no "
        "observation while others have one; then the others are answered without it (a "
        "partial batch, logged; no longer the headless rollout). 0: wait forever.",
        low=0.0, high=86_400.0)
    wait_for_learner: bool = option(True, "Train mode: answer nothing before the learner's "
                                    "first PolicyUpdate.")
    initial_version: int = option(-1, "Policy version of the initial weights (-1: the "
                                  "checkpoint's epoch, 0 for a fresh network).",
                                  low=-1, high=2**32 - 1)
    policy_update_topic: str = option("/policy_update", "Topic of the learner's PolicyUpdate.")
    wait_for_action_subscribers: int = option(
        1, "Action subscriptions (the sim and the recorder) an env's action publisher must "
        "have matched before its first answer.", low=0, high=1000)
    exit_on_mismatch: bool = option(False, "Exit (code 1) when a TaskSpec does not match.")
    nonfinite_obs: str = option(
        "reject", "What a NaN / inf in Observation.obs becomes: reject (not answered: the "
        "sim's fallback applies, the recorder skips the step) or clip (+inf / -inf -> the "
        "TaskSpec's obs_high / obs_low of that entry; NaN and unbounded entries are still "
        "rejected). Give the recorder the same value.", choices=NONFINITE_OBS)
    stats_period: float = option(10.0, "Seconds between statistics log lines (0: off).",
                                 low=0.0, high=1e6)
    episodes_json: str = option("", "At shutdown, write the episodes seen (env, episode id, "
                                "return, costs, length, success; the last "
                                f"{EPISODES_KEPT:,}) and the means over all of them to this "
                                "JSON file (empty: off).")

    def __post_init__(self) -> None:
        for ns in self.env_namespaces:
            if not ns.startswith("/"):
                raise ValueError(f"parameter env_namespaces entries must be absolute, got {ns!r}")


def fresh_model(cfg: TrainConfig, task: HybridTask[Any] | None = None) -> HybridActorCritic:
    """The network headless ``CHPO(cfg)`` (``CHPO(cfg, task)``) starts from (same seed,
    same construction); ``task`` is a robot's spec task (task from_spec)."""
    torch.manual_seed(cfg.seed)
    spec = (task or make_task(cfg.task, **cfg.task_kwargs())).spec
    model = HybridActorCritic(spec.obs_dim, spec.num_discrete, spec.num_params, spec.num_costs,
                              spec.param_mask, log_std_init=cfg.log_std_init,
                              normalize_obs=cfg.normalize_obs)
    return model.eval()


def verified_state(path: str, sha256: str) -> dict[str, Any]:
    """The checkpoint at ``path`` if its sha256 is ``sha256`` (``ValueError`` otherwise),
    loaded from the very bytes that were hashed, with ``weights_only=True``."""
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_CHECKPOINT_BYTES + 1)
    except OSError as err:
        raise ValueError(f"cannot read {path!r}: {err}") from None
    if len(data) > MAX_CHECKPOINT_BYTES:
        raise ValueError(f"{path!r} is larger than {MAX_CHECKPOINT_BYTES} bytes")
    digest = hashlib.sha256(data).hexdigest()
    if digest != sha256:
        raise ValueError(f"sha256 of {path!r} is {digest}, the message says {sha256}")
    try:
        state = load_checkpoint(io.BytesIO(data))
    except Exception as err:  # UnpicklingError for anything but weights, ...
        raise ValueError(f"cannot load {path!r} with weights_only=True: {err}") from None
    if not isinstance(state, dict) or "model" not in state or "architecture" not in state:
        raise ValueError(f"{path!r} is not a CHPO checkpoint (no model / architecture)")
    policy_of(state, repr(path))  # weights that fit no network would fail in the swap
    return state


class _Env:
    def __init__(self, index: int, ns: str, name: str):
        self.index, self.ns, self.name = index, ns, name
        self.ok: bool | None = None
        """None: no TaskSpec yet; False: refused (mismatch); True: serving."""
        self.problems: list[str] = []
        """Why the TaskSpec was refused."""
        self.obs_dim = 0
        self.num_costs = 0
        self.gated = False
        self.queue: list[bytes] = []
        """Serialised observations that arrived before the gate opened."""
        self.pub: Any = None
        self.meter: EpisodeMeter | None = None


class PolicyNode(ChpoNode):
    """The CHPO policy node (module docstring)."""

    def __init__(self, node_name: str = "chpo_policy", **kwargs: Any):
        super().__init__(node_name, **kwargs)
        self.cfg = cfg = declare_config(self, PolicyConfig)
        params = declare_config(self, FixedTrainParams)
        namespaces = list(cfg.env_namespaces) or [self.get_namespace()]
        self.mode = cfg.mode if cfg.mode != "auto" else ("eval" if cfg.checkpoint else "train")
        train = self.mode == "train"
        desc = ParameterDescriptor(
            description="Answer with the mode of the policy instead of a sample (default: "
            "true in eval mode, false in train mode).", type=ParameterType.PARAMETER_BOOL,
            read_only=True)
        deterministic = self.declare_parameter("deterministic", not train, desc).value
        desc = ParameterDescriptor(
            description="Log a line for every finished episode (default: true in eval mode; "
            "false in train mode, where the learner logs each epoch's episodes and a log line "
            "at every episode end added ~0.4 ms to the p99 of the step period, docs/ros.md).",
            type=ParameterType.PARAMETER_BOOL, read_only=True)
        self.log_episodes = bool(self.declare_parameter("log_episodes", not train, desc).value)
        self.train_cfg: TrainConfig | None = None
        if cfg.config_json or not cfg.checkpoint or train:
            self.train_cfg = train_config(params, len(namespaces), cfg.config_json)
        seed = self.train_cfg.seed if self.train_cfg is not None else params.seed
        torch.set_num_threads(self.train_cfg.torch_threads if self.train_cfg is not None
                              else params.torch_threads)
        self._seed, self._deterministic, self._train = seed, deterministic, train
        self._rollout_actor = (self.train_cfg or params).rollout_actor
        self.record: dict[str, Any] | None = None
        """The task record of a robot's network (task from_spec: the checkpoint's, or of the
        TaskSpec it was built from); each env's TaskSpec is checked against it field by
        field. None: a built-in task's network, checked by its shapes as always."""
        model: HybridActorCritic | None = None
        if cfg.checkpoint:
            try:
                state = load_checkpoint(cfg.checkpoint)
                model = load_policy(state)
            except Exception as err:
                raise ValueError(f"parameter checkpoint: cannot load {cfg.checkpoint!r}: "
                                 f"{err}") from None
            version = int(state.get("counters", {}).get("epoch", 0))
            if state.get("config", {}).get("task") == FROM_SPEC:  # a robot's network
                self.record = state.get(RECORD_KEY)
        elif self.train_cfg is not None and self.train_cfg.task == FROM_SPEC:
            version = 0  # the network is built from the first TaskSpec (_build_from_spec)
        else:
            assert self.train_cfg is not None
            model, version = fresh_model(self.train_cfg), 0
        if cfg.initial_version >= 0:
            version = cfg.initial_version
        self.version = version
        self.shape: NetworkShape
        self.architecture: dict[str, Any]
        self.core: PolicyLogic
        self.built = False
        """Whether the network exists (task from_spec without a checkpoint: at the first
        TaskSpec)."""
        self._early_update: PolicyUpdate | None = None
        """A PolicyUpdate that arrived before the network was built (applied after it)."""
        self.namespaces = namespaces
        if model is not None:
            self._build(model)

        self.envs: list[_Env] = []
        self.episodes = EpisodeLog()
        """Finished episodes of every env (bounded, ``EPISODES_KEPT``)."""
        for i, ns in enumerate(namespaces):
            name = ns.strip("/") or self.get_name()
            env = _Env(i, ns, name)
            prefix = f"{ns.rstrip('/')}/" if cfg.env_namespaces else ""
            env.pub = self.create_publisher(HybridAction, prefix + itf.ACTION, itf.CONTROL,
                                            qos_overriding_options=itf.QOS_OVERRIDES)
            self.create_subscription(TaskSpecMsg, prefix + itf.TASK_SPEC,
                                     functools.partial(self._on_spec, env), itf.LATCHED)
            # raw: serialised samples, decoded by chpo_ros.messages.wire (docs/ros.md,
            # "Lockstep speed");
            # the per-step path keeps the plain closure it was benchmarked with
            def on_obs(msg: bytes, env: _Env = env) -> None:
                self._on_obs(env, msg)

            self.create_subscription(Observation, prefix + itf.OBSERVATION, on_obs,
                                     itf.INPUTS, qos_overriding_options=itf.QOS_OVERRIDES,
                                     raw=True)
            self.watch_senders(prefix + itf.OBSERVATION)
            self.envs.append(env)
        self._told_waiting = False
        self.rejected_updates: list[str] = []
        """Why PolicyUpdates were ignored (bad digest, unreadable file, other network)."""
        self.create_subscription(PolicyUpdate, cfg.policy_update_topic, self._on_update,
                                 itf.LATCHED)
        self._gate_timer: Any = self.create_timer(GATE_PERIOD_S, self._open_gates)
        if train and cfg.batch_envs and len(self.envs) > 1 and cfg.stall_timeout > 0:
            self.create_timer(min(cfg.stall_timeout / 4, 1.0), self._check_stall)
        if cfg.stats_period > 0:
            self.create_timer(cfg.stats_period, self.log_stats)
        source = cfg.checkpoint or ("a fresh network" if self.built else
                                    f"a fresh network built from the first TaskSpec "
                                    f"(task {FROM_SPEC})")
        pause = (self.train_cfg.rollout_steps or 0) if train and self.train_cfg else 0
        self.get_logger().info(
            f"{self.mode} mode, {'deterministic' if deterministic else 'stochastic'}, "
            f"version {version} from {source}; envs {namespaces}"
            + (f"; pause after {pause} steps per env" if train else ""))

    def _build(self, model: HybridActorCritic) -> None:
        """Serve with ``model``: the shape TaskSpecs are checked against and the core."""
        cfg, train = self.cfg, self._train
        self.shape = NetworkShape.of(model)
        self.architecture = model.architecture()
        self.core = PolicyLogic(
            model, len(self.namespaces), version=self.version, seed=self._seed,
            deterministic=self._deterministic,
            rollout_steps=(self.train_cfg.rollout_steps or 0) if train and self.train_cfg else 0,
            batch_envs=train and cfg.batch_envs, wait_for_update=train and cfg.wait_for_learner,
            stall_timeout=cfg.stall_timeout, rollout_actor=self._rollout_actor,
            nonfinite_obs=cfg.nonfinite_obs,
            env_names=[ns.strip("/") or self.get_name() for ns in self.namespaces],
            on_reject=lambda env, line: self.get_logger().warning(line))
        self.built = True

    def _build_from_spec(self, env: _Env, spec: TaskSpecData) -> list[str]:
        """The fresh network of the robot whose TaskSpec ``spec`` is (task from_spec):
        built as the learner builds it; what prevents it (empty: built)."""
        assert self.train_cfg is not None
        try:
            task = spec.to_task()
        except ValueError as err:
            return [str(err)]
        self._build(fresh_model(self.train_cfg, task))
        self.record = task_record(task)
        self.get_logger().info(
            f"[{env.name}] network built from TaskSpec {spec.task_name!r}: obs_dim "
            f"{spec.obs_dim}, K {spec.num_discrete}, P {spec.num_params}, costs "
            f"{list(spec.cost_names)}")
        if self._early_update is not None:
            early, self._early_update = self._early_update, None
            self._on_update(early)
        return []

    # -- callbacks ------------------------------------------------------------------------
    def _on_spec(self, env: _Env, msg: TaskSpecMsg) -> None:
        try:
            spec = parse_task_spec(msg)
            problems = (self._build_from_spec(env, spec) if not self.built else [])
            problems = problems or spec.refusal(self.record, self.shape)
        except ValueError as err:
            spec, problems = None, [str(err)]
        if env.ok and problems:
            # A re-published spec the network cannot serve: refused, the env keeps the one
            # it was accepted with (a stray or a misconfigured second bridge must not
            # silence it).
            why = ("invalid: " if spec is None else "other shapes: ") + "; ".join(problems)
            self.core.reject(env.index, Problem("spec_mismatch", why), time.monotonic(),
                             what="TaskSpec")
            return
        if spec is None:
            env.ok = False
            env.problems = problems
            self.get_logger().error(f"[{env.name}] invalid TaskSpec, not answering: "
                                    f"{problems[0]}")
            return
        env.problems = problems
        if problems:
            env.ok = False
            env.queue.clear()
            what = "does not match the network" if self.built else "cannot make a network"
            self.get_logger().error(
                f"[{env.name}] TaskSpec {spec.task_name!r} {what}, "
                f"refusing to answer: {'; '.join(problems)}")
            if self.cfg.exit_on_mismatch:
                self.exit_code = 1
                self.finished = True
            return
        env.ok, env.obs_dim, env.num_costs = True, spec.obs_dim, spec.num_costs
        self.core.set_spec(env.index, InputSpec.of(spec))
        env.meter = EpisodeMeter(spec.num_costs)
        if self._gate_timer is None and not env.gated:
            self._gate_timer = self.create_timer(GATE_PERIOD_S, self._open_gates)
        self._open_gates()

    def _on_obs(self, env: _Env, msg: bytes) -> None:
        if env.ok is False:
            return
        if not env.gated:
            env.queue.append(msg)
            return
        self._process(env, msg)

    def _open_gates(self) -> None:
        waiting = False
        for env in self.envs:
            if env.gated or env.ok is not True:
                waiting = waiting or env.ok is None
                continue
            if env.pub.get_subscription_count() < self.cfg.wait_for_action_subscribers:
                waiting = True
                continue
            env.gated = True
            queue, env.queue = env.queue, []
            for msg in queue:
                self._process(env, msg)
        if not waiting and self._gate_timer is not None:
            self.destroy_timer(self._gate_timer)
            self._gate_timer = None

    def _process(self, env: _Env, msg: bytes) -> None:
        now = time.monotonic()
        try:
            decoded = decode_observation(msg)
        except ValueError as err:
            self.core.reject(env.index, Problem("undecodable", str(err)), now)
            return
        obs = self.core.admit(env.index, decoded, now)  # checked: lengths, values, ids
        if obs is None:
            return
        assert env.meter is not None
        ended = env.meter.observe(obs)
        if ended is not None:
            self.episodes.add(env.name, obs.episode_id, ended)
            if self.log_episodes:
                self.get_logger().info(
                    f"[{env.name}] episode {obs.episode_id}: return {ended[0]:.3f}, cost "
                    f"{np.round(ended[1], 3).tolist()}, length {ended[2]}, success {ended[3]}")
        answers = self.core.answer(env.index, obs, now)
        if not self.core.active and not self._told_waiting:
            self._told_waiting = True
            self.get_logger().info(f"waiting for the learner's first PolicyUpdate on "
                                   f"{self.cfg.policy_update_topic} before answering")
        self._publish(answers)

    def _check_stall(self) -> None:
        if not self.built:
            return
        answers, missing = self.core.check_stall(time.monotonic())
        if answers:
            names = [self.envs[i].name for i in missing]
            self.get_logger().warning(
                f"no observation from {names} for {self.cfg.stall_timeout} s while the other "
                f"envs wait: answering them without it (partial batch "
                f"{self.core.stats.partial_batches})", throttle_duration_sec=5.0)
            self._publish(answers)

    def _on_update(self, msg: PolicyUpdate) -> None:
        if not self.built:  # the network is built from the first TaskSpec: keep it till then
            self._early_update = msg
            return
        try:
            data = parse_policy_update(msg)
        except ValueError as err:
            self.get_logger().error(f"PolicyUpdate ignored: {err}")
            return
        if data.top_up and self.core.active and data.version == self.core.version:
            answers = self.core.top_up(data.version)
            self.get_logger().warning(
                f"the learner asks for more transitions of version {data.version} (some "
                f"were lost): {len(answers)} held env(s) answered")
            self._publish(answers)
            return
        if not self.core.accepts(data.version):
            self.core.stats.ignored_updates += 1
            return
        try:
            state = verified_state(data.checkpoint_path, data.sha256)
            if state["architecture"] != self.architecture:
                raise ValueError(f"its network {state['architecture']} is not this node's "
                                 f"{self.architecture}")
        except ValueError as err:
            self.rejected_updates.append(f"version {data.version}: {err}")
            self.get_logger().error(f"PolicyUpdate version {data.version} ignored: {err}")
            return
        started = time.perf_counter()
        answers = self.core.update(data.version, state["model"])
        self.get_logger().info(
            f"policy version {data.version} (epoch {data.epoch}, "
            f"{'cost' if data.cost_update else 'reward'} update, episodic reward "
            f"{data.episodic_reward:.3f}) swapped in {1e3 * (time.perf_counter() - started):.1f}"
            f" ms")
        self._publish(answers)

    def _publish(self, answers: list[tuple[int, ActionData]]) -> None:
        stamp = self.now_ns()
        for i, action in answers:
            env = self.envs[i]
            env.pub.publish(encode_action(action._replace(stamp_ns=stamp, frame_id=env.name)))

    # -- logging --------------------------------------------------------------------------
    def log_stats(self) -> None:
        if not self.built:
            self.get_logger().info("no network yet: waiting for a TaskSpec to build it from")
            return
        stats = ", ".join(f"{k}={v}" for k, v in self.core.stats.as_dict().items())
        self.get_logger().info(f"version {self.core.version}: {stats}")
        for rejections in self.core.rejections:
            if rejections.total:
                self.get_logger().info(f"[{rejections.env}] rejected observations: "
                                       f"{rejections.as_dict()}")

    def episode_summary(self) -> dict[str, Any]:
        """Mean return / cost / length / success over the episodes seen, all envs."""
        return self.episodes.summary()

    def episode_records(self) -> list[dict[str, Any]]:
        """The episodes seen (the last ``EPISODES_KEPT``), env by env in order: what
        ``episodes_json`` holds."""
        return self.episodes.by_env([env.name for env in self.envs])

    def on_stop(self, spin: Callable[[float], None]) -> None:
        self.log_stats()
        summary = self.episode_summary()
        if self.cfg.episodes_json:
            path = Path(self.cfg.episodes_json)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_text(json.dumps({"version": self.core.version if self.built
                                       else self.version, "summary": summary,
                                       "episodes": self.episode_records()}, indent=1))
            tmp.replace(path)
        if summary["episodes"]:
            self.get_logger().info(
                f"{summary['episodes']} episode(s): mean return {summary['return']:.3f}, "
                f"mean cost {np.round(summary['cost'], 3).tolist()}, success rate "
                f"{summary['success_rate']:.2f}")


def main(args: list[str] | None = None) -> int:
    return main_for(PolicyNode, args, help_text=(
        f"{__doc__}\nParameters:\n{describe(PolicyConfig)}\n  deterministic (bool, default "
        f"true in eval mode, false in train mode, read-only): answer with the mode\n"
        f"  log_episodes (bool, default true in eval mode, false in train mode, read-only): "
        f"log a line per finished episode\n"
        f"Training parameters (TrainConfig):\n{describe(FixedTrainParams)}"))


if __name__ == "__main__":
    sys.exit(main())

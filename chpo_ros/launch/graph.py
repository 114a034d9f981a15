"""The launcher's data: which nodes exist, how to start them, what "ready" means (no rclpy).

Why it exists: no ROS 2 ``launch`` package installs from PyPI (see
:mod:`chpo_ros.launch.launcher`), so a graph is described in the project's own YAML format.

A graph is a list of :class:`NodeSpec` (from a YAML file or the CLI) over ``num_envs`` env
namespaces ``/env_0 .. /env_{N-1}``. A *per-env* node gets one instance per namespace; a
global *env-aware* node (the recorder, the policy) gets one instance and the list of
namespaces as its ``env_namespaces`` parameter. What the launcher knows about an executable
(module to run, class for composed mode, topics it publishes and subscribes per env) is in
:data:`NODE_KINDS`; a YAML entry can give all of it for any other executable.

``chpo-policy`` and ``chpo-learner`` are the CHPO nodes; :func:`training_graph` and
:func:`evaluation_graph` build the two standard graphs (also shipped as
``chpo_ros/launch/graphs/train.yaml`` and ``eval.yaml``).

YAML example (all keys optional except ``nodes``)::

    num_envs: 2
    exit_on: [sim]            # stop the graph once every instance of these has exited
    composed: false           # true: all nodes in one process (--processes overrides)
    ready_timeout: 30
    env: {RMW_IMPLEMENTATION: rmw_fastrtps_cpp}
    nodes:
      - executable: chpo-recorder
        params: {bag_path: runs/bags/demo}
      - executable: chpo-sim
        params: {task: moving, seed: 0, max_episodes: 1}   # env i gets seed + i
      - name: bridge                       # your robot bridge (docs/robot_bridge.md)
        cmd: [python, -m, my_robot.bridge]
        is_env: true                       # one per env; gets the start-up gates
        publishes: [task_spec, observation]
        subscribes: [action]
      - name: responder
        cmd: [python, tests/ros/responder.py]
        class: tests/ros/responder.py:ResponderNode         # for --composed
        per_env: true
        publishes: [action]
        subscribes: [task_spec, observation]
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from chpo_ros.messages.topics import (
    ACTION,
    OBSERVATION,
    POLICY_UPDATE,
    TASK_SPEC,
    TRANSITION,
)


@dataclass(frozen=True)
class NodeKind:
    """Launcher defaults for one executable."""

    default_name: str
    module: str | None = None
    """Run as ``python -m module`` (None: the executable from PATH)."""
    node_class: str | None = None
    """``module:Class`` for composed mode (None: processes only)."""
    per_env: bool = False
    env_aware: bool = False
    """A global node that takes ``env_namespaces``."""
    is_env: bool = False
    """Serves an env (gets the start-up gate parameters and ``offset_params``)."""
    publishes: tuple[str, ...] = ()
    """Per-env topics (relative to each env namespace) the node publishes when ready."""
    subscribes: tuple[str, ...] = ()
    offset_params: tuple[str, ...] = ()
    """Integer parameters that get ``+ env_index`` per instance (e.g. the seed)."""
    stop_last: bool = False
    """A sink (recorder, learner): stopped only after every other node has exited, so that
    it receives everything they sent."""


NODE_KINDS: dict[str, NodeKind] = {
    "chpo-sim": NodeKind(
        "sim", "sim_nodes.sim_node", "sim_nodes.sim_node:SimNode", per_env=True, is_env=True,
        publishes=(TASK_SPEC, OBSERVATION), subscribes=(ACTION,), offset_params=("seed",)),
    "chpo-gym-bridge": NodeKind(
        "bridge", "sim_nodes.gym_bridge", "sim_nodes.gym_bridge:GymBridgeNode", per_env=True,
        is_env=True, publishes=(TASK_SPEC, OBSERVATION), subscribes=(ACTION,),
        offset_params=("seed",)),
    "chpo-recorder": NodeKind(
        "recorder", "chpo_ros.nodes.recorder_node", "chpo_ros.nodes.recorder_node:RecorderNode",
        env_aware=True,
        subscribes=(TASK_SPEC, OBSERVATION, ACTION)),
    "chpo-policy": NodeKind(
        "policy", "chpo_ros.nodes.policy_node", "chpo_ros.nodes.policy_node:PolicyNode",
        env_aware=True,
        publishes=(ACTION,), subscribes=(TASK_SPEC, OBSERVATION, POLICY_UPDATE)),
    # Env-aware only to get env_namespaces and to be seen subscribed to every task_spec;
    # it listens to the recorder's (global) transition topic, never to the control topics.
    "chpo-learner": NodeKind(
        "learner", "chpo_ros.nodes.learner_node", "chpo_ros.nodes.learner_node:LearnerNode",
        env_aware=True, publishes=(POLICY_UPDATE,), subscribes=(TASK_SPEC, TRANSITION),
        stop_last=True),
}
"""Executables the launcher knows (see the module docstring)."""

GLOBAL_TOPICS = (TRANSITION, POLICY_UPDATE)
"""Topics of a global node's own namespace (not checked per env)."""


@dataclass
class NodeSpec:
    """One entry of a graph (YAML keys are the field names; ``class`` = ``node_class``)."""

    executable: str = ""
    name: str = ""
    cmd: list[str] | None = None
    """Explicit command (``python`` is replaced by this interpreter)."""
    node_class: str | None = None
    per_env: bool | None = None
    env_aware: bool | None = None
    params: dict[str, Any] = field(default_factory=dict)
    publishes: list[str] | None = None
    subscribes: list[str] | None = None
    offset_params: list[str] | None = None
    stop_last: bool | None = None
    is_env: bool | None = None
    """Serves an env (a sim or a robot bridge): it gets the start-up gate parameters
    ``wait_for_subscribers`` / ``wait_for_action_publishers``. Implies ``per_env``."""
    required: bool = True
    """If it exits before the graph stops (and is not in ``exit_on``), everything stops."""

    def kind(self) -> NodeKind:
        return NODE_KINDS.get(self.executable, NodeKind(self.name or "node"))

    def resolved(self) -> NodeSpec:
        """This spec with the kind's defaults filled in."""
        kind = self.kind()
        if not self.executable and not self.cmd:
            raise ValueError("a graph node needs `executable` or `cmd`")
        return dataclasses.replace(
            self,
            name=self.name or kind.default_name,
            node_class=self.node_class or kind.node_class,
            per_env=(kind.per_env if self.per_env is None else self.per_env) or bool(
                self.is_env),
            is_env=kind.is_env if self.is_env is None else self.is_env,
            env_aware=kind.env_aware if self.env_aware is None else self.env_aware,
            publishes=list(kind.publishes if self.publishes is None else self.publishes),
            subscribes=list(kind.subscribes if self.subscribes is None else self.subscribes),
            offset_params=list(kind.offset_params if self.offset_params is None
                               else self.offset_params),
            stop_last=kind.stop_last if self.stop_last is None else self.stop_last,
        )


@dataclass
class Instance:
    """One node to start: a spec in one namespace with its final parameters."""

    spec: NodeSpec
    name: str
    namespace: str
    params: dict[str, Any]
    envs: list[str]
    """Env namespaces this instance serves or listens to."""

    @property
    def label(self) -> str:
        return f"{self.namespace.strip('/')}/{self.name}".lstrip("/")

    @property
    def fqn(self) -> str:
        return f"{self.namespace.rstrip('/')}/{self.name}"


@dataclass
class GraphSpec:
    """A whole graph (see the module docstring)."""

    nodes: list[NodeSpec]
    num_envs: int = 1
    namespace_prefix: str = "/env_"
    exit_on: list[str] = field(default_factory=list)
    ready_timeout: float = 60.0
    stop_timeout: float = 10.0
    env: dict[str, str] = field(default_factory=dict)
    composed: bool = False
    """Run every node in the launcher's process on one executor (``chpo-launch --composed``;
    ``--processes`` overrides it). The shipped training graph sets it: lockstep training is
    fastest composed (docs/ros_performance.md); a robot's graph keeps processes, so that a
    node can be restarted alone."""

    def __post_init__(self) -> None:
        if self.num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {self.num_envs}")
        if not self.namespace_prefix.startswith("/"):
            raise ValueError(f"namespace_prefix must start with '/', got {self.namespace_prefix}")
        self.nodes = [n.resolved() for n in self.nodes]
        names = [n.name for n in self.nodes]
        if len(set(names)) != len(names):
            raise ValueError(f"node names must be unique, got {names}")
        unknown = set(self.exit_on) - set(names)
        if unknown:
            raise ValueError(f"exit_on names unknown nodes {sorted(unknown)} (nodes: {names})")

    @property
    def env_namespaces(self) -> list[str]:
        return [f"{self.namespace_prefix}{i}" for i in range(self.num_envs)]

    def instances(self) -> list[Instance]:
        """Every node to start, in order, with gate parameters and per-env offsets applied."""
        envs = self.env_namespaces
        out = []
        for spec in self.nodes:
            if spec.per_env:
                for i, ns in enumerate(envs):
                    params = dict(spec.params)
                    for name in spec.offset_params or ():
                        if name in params and isinstance(params[name], int) and params[name] >= 0:
                            params[name] += i
                    if spec.is_env:
                        params.setdefault("wait_for_subscribers",
                                          self._count(ns, OBSERVATION, "subscribes"))
                        params.setdefault("wait_for_action_publishers",
                                          self._count(ns, ACTION, "publishes"))
                    self._action_gate(spec, params, [ns])
                    out.append(Instance(spec, spec.name, ns, params, [ns]))
            else:
                params = dict(spec.params)
                if spec.env_aware:
                    params.setdefault("env_namespaces", list(envs))
                served = list(params.get("env_namespaces", envs)) if spec.env_aware else []
                self._action_gate(spec, params, served)
                out.append(Instance(spec, spec.name, "", params, served))
        return out

    def _action_gate(self, spec: NodeSpec, params: dict[str, Any], envs: list[str]) -> None:
        """A node answering observations waits until its action publisher has matched every
        subscriber of ``action`` (the sim *and* the recorder) before its first answer, or
        the recorder could miss it: ``wait_for_action_subscribers``."""
        if ACTION in (spec.publishes or []) and envs:
            params.setdefault("wait_for_action_subscribers",
                              max(self._count(ns, ACTION, "subscribes") for ns in envs))

    def _count(self, ns: str, topic: str, direction: str) -> int:
        """How many instances will have ``topic`` of env ``ns`` in ``direction``."""
        n = 0
        for spec in self.nodes:
            if topic in (getattr(spec, direction) or []) and (spec.per_env or spec.env_aware):
                envs = (spec.params.get("env_namespaces", self.env_namespaces)
                        if spec.env_aware and not spec.per_env else [ns])
                n += ns in envs
        return n

    def expected_endpoints(self, inst: Instance) -> tuple[set[str], set[str]]:
        """Absolute ``(published, subscribed)`` topics that show ``inst`` is wired."""
        pubs = {f"{ns}/{t}" for ns in inst.envs for t in inst.spec.publishes or ()
                if t not in GLOBAL_TOPICS}
        subs = {f"{ns}/{t}" for ns in inst.envs for t in inst.spec.subscribes or ()
                if t not in GLOBAL_TOPICS}
        return pubs, subs


def load_graph(data: dict[str, Any] | str | Path) -> GraphSpec:
    """A :class:`GraphSpec` from a YAML file path or an already parsed mapping."""
    if not isinstance(data, dict):
        import yaml

        with open(data) as f:
            data = yaml.safe_load(f) or {}
    data = dict(data)
    raw_nodes = data.pop("nodes", None)
    if not isinstance(raw_nodes, list) or not raw_nodes:
        raise ValueError("a graph needs a non-empty `nodes` list")
    nodes = []
    allowed = {f.name for f in dataclasses.fields(NodeSpec)}
    for raw in raw_nodes:
        raw = dict(raw)
        if "class" in raw:
            raw["node_class"] = raw.pop("class")
        bad = set(raw) - allowed
        if bad:
            raise ValueError(f"unknown node keys {sorted(bad)} (allowed: {sorted(allowed)})")
        nodes.append(NodeSpec(**raw))
    bad = set(data) - {f.name for f in dataclasses.fields(GraphSpec)}
    if bad:
        raise ValueError(f"unknown graph keys {sorted(bad)}")
    return GraphSpec(nodes=nodes, **data)


# ---------------------------------------------------------------------------- standard graphs
TASK_FIELDS = ("task", "num_zones", "cost_mode", "zone_layout", "zone_obs", "num_actuators",
               "speed_limit")
"""``TrainConfig`` fields that define the task (the sims get them as ``task_kwargs``)."""


def _sim_task_params(config: dict[str, Any]) -> dict[str, Any]:
    """``chpo-sim`` parameters serving the task of a ``TrainConfig`` mapping, exactly as
    ``TrainConfig.task_kwargs()`` builds it for headless training."""
    import json

    from chpo_core.config import TrainConfig

    task_cfg = TrainConfig(**{k: v for k, v in config.items() if k in TASK_FIELDS})
    params: dict[str, Any] = {"task": task_cfg.task,
                              "task_kwargs": json.dumps(task_cfg.task_kwargs())}
    if config.get("cost_limits"):
        params["cost_limits"] = [float(c) for c in config["cost_limits"]]
    return params


ROS_TRAINING_DEFAULTS: dict[str, Any] = {"rollout_actor": "numpy"}
"""``TrainConfig`` fields the standard training graph sets unless ``train`` gives them: the
policy node samples with the numpy actor (the same numbers as headless training with
``--rollout-actor numpy``; half the inference cost of torch at one observation per call).
With ``composed`` this is the configuration that meets the lockstep goals
(docs/ros_performance.md)."""


def training_graph(task: str = "moving", *, num_envs: int = 1, seed: int = 0,
                   out_dir: str = "runs/ros_train", train: dict[str, Any] | None = None,
                   sim: dict[str, Any] | None = None, record_bag: bool = True,
                   composed: bool = True) -> dict[str, Any]:
    """Lockstep training through the nodes: sims + policy + recorder + learner.

    The seeds are those of headless ``chpo train --seed seed``: env ``i`` is seeded
    ``1000 seed + i`` (the sim gets ``1000 seed``, the launcher adds ``i``), the policy's
    sampling generator and both networks use ``seed``. ``train`` holds further
    ``TrainConfig`` fields (given to the policy and the learner; the task's to the sims);
    ``sim`` extra ``chpo-sim`` parameters. The sims run with ``training_mode: true`` (their
    long timeout covers the policy's pause while the learner updates). The graph stops when
    the learner is done; the bag goes to ``out_dir/bag``. By default every node runs in
    one process (``composed``) and the policy samples with the numpy actor
    (:data:`ROS_TRAINING_DEFAULTS`). The result is a mapping for :func:`load_graph` (or
    ``yaml.safe_dump`` it for ``chpo-launch``).
    """
    from chpo_core.algos.episodes import TRAIN_SEED_STRIDE

    train = {"task": task, "seed": seed, **ROS_TRAINING_DEFAULTS, **(train or {})}
    sim_params = {**_sim_task_params(train), "seed": TRAIN_SEED_STRIDE * train["seed"],
                  "mode": "lockstep", "training_mode": True, **(sim or {})}
    return {
        "num_envs": num_envs, "exit_on": ["learner"], "composed": composed,
        "nodes": [
            {"executable": "chpo-learner", "params": {"out_dir": out_dir, **train}},
            {"executable": "chpo-recorder",
             "params": {"record_bag": record_bag, "bag_path": f"{out_dir}/bag"}},
            {"executable": "chpo-policy", "params": {"mode": "train", **train}},
            {"executable": "chpo-sim", "params": sim_params},
        ],
    }


def evaluation_graph(checkpoint: str, *, num_envs: int = 1, seed: int = 1, episodes: int = 10,
                     deterministic: bool = True, sim: dict[str, Any] | None = None,
                     recorder: bool = False, bag_path: str = "") -> dict[str, Any]:
    """Evaluation through the nodes: sims running ``episodes`` episodes each (env ``i``
    seeded ``seed + i``) answered by the policy of ``checkpoint`` (deterministic by
    default); the task and its arguments come from the checkpoint's config. The graph stops
    when every sim is done; the policy logs each episode and the mean at the end."""
    from chpo_core.checkpoint import load_checkpoint

    config = load_checkpoint(checkpoint).get("config", {})
    sim_params = {**_sim_task_params(config), "seed": seed, "max_episodes": episodes,
                  "exit_when_done": True, "mode": "lockstep", **(sim or {})}
    nodes: list[dict[str, Any]] = [
        {"executable": "chpo-policy",
         "params": {"mode": "eval", "checkpoint": str(Path(checkpoint).resolve()),
                    "deterministic": deterministic, "seed": seed}},
        {"executable": "chpo-sim", "params": sim_params},
    ]
    if recorder:
        nodes.insert(0, {"executable": "chpo-recorder",
                         "params": {"record_bag": bool(bag_path), "bag_path": bag_path}})
    return {"num_envs": num_envs, "exit_on": ["sim"], "nodes": nodes}

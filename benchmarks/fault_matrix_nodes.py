"""Fault matrix of the nodes: bad messages injected into a running lockstep training graph.

One private rclpy context runs a lockstep training graph in this process, as
``chpo-launch --composed`` does (``chpo-sim`` on Moving, ``chpo-policy`` in train mode,
``chpo-recorder``, ``chpo-learner``: the node classes themselves on one EventsExecutor)
plus an *injector* node that publishes on the graph's own topics (the flood comes from a
process of its own, as a faulty node's would). Once transitions flow, every fault is
injected ``--repeat`` times at different moments of the run:

* observation (on ``/env_0/observation``, the sim's current ids): wrong length, NaN, inf,
  a negative cost, a wrong cost count;
* action (on ``/env_0/action``): NaN, inf, wrong length, ``k`` out of range (the sim's
  pending ids), stray ids (an older episode), future ids (a far episode), stale ids (the step
  just taken), and a flood of 10,000 actions with future ids in one second;
* spec: a TaskSpec with another ``obs_dim`` on ``/env_0/task_spec``;
* transition (on ``/transition``, learner only): NaN, wrong obs length, wrong cost count,
  a negative cost.

A message is **handled** when every node that receives it counts it where the docs say
(``docs/robot_bridge.md``, "Input checking": the rejection counter of its reason, or the
sim's stale / wrong-ids counters, or the recorder's unpaired / waiting actions), no node
raised or exited, the pairing continued (the recorder made at least ``--progress`` more
transitions and the learner received them), and no real transition was lost (the
recorder's unpaired observations did not grow). The flood also reports the fallback steps
it caused (real actions the sim's reader dropped, queue depth 10) and how many of its
messages each node received.

    .venv/bin/python benchmarks/fault_matrix_nodes.py [--repeat 3] [--out benchmarks/results]

Sets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a random private ROS_DOMAIN_ID and a temp
ROS_LOG_DIR (unless set). Writes ``fault_matrix_nodes.md``; exit code 1 if a case is not
fully handled.
"""

from __future__ import annotations

import argparse
import os
import random
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.provenance import git_commit  # noqa: E402

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(random.randint(1, 100)))
os.environ.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="fault_matrix_logs_"))

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from chpo_msgs.msg import HybridAction, Observation, Transition  # noqa: E402
from chpo_msgs.msg import TaskSpec as TaskSpecMsg  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402

from chpo_core.tasks import make_task  # noqa: E402
from chpo_ros.messages import conversions as cv  # noqa: E402
from chpo_ros.messages import topics as itf  # noqa: E402
from chpo_ros.messages.wire import encode_action, encode_observation, encode_transition  # noqa: E402
from chpo_ros.nodes.learner_node import LearnerNode  # noqa: E402
from chpo_ros.nodes.policy_node import PolicyNode  # noqa: E402
from chpo_ros.nodes.recorder_node import RecorderNode  # noqa: E402
from chpo_ros.nodes.runtime import make_executor  # noqa: E402
from sim_nodes.sim_node import SimNode  # noqa: E402

NS, ENV = "/env_0", "env_0"
TRAIN = {"task": "moving", "seed": 1, "rollout_steps": 64, "update_epochs": 1,
         "minibatch_size": 64, "torch_threads": 1, "total_steps": 10**9}
FLOOD = 10_000
D = make_task(TRAIN["task"]).spec.obs_dim
"""The observation size of the graph's task (its default configuration)."""
STUCK_MARGIN = 10
"""Steps behind the recorder's stream after which a step still waiting counts as lost (its
action reader may lag its observation reader by a few steps for a moment)."""


def params(**values: Any) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in values.items()]


class Graph:
    """The lockstep training graph, the injector and a guarded spin."""

    def __init__(self, out_dir: Path):
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        ctx = self.context
        self.sim = SimNode(context=ctx, namespace=NS, parameter_overrides=params(
            task="moving", seed=1, wait_for_subscribers=2, action_timeout=2.0,
            stats_period=0.0))
        self.policy = PolicyNode(context=ctx, parameter_overrides=params(
            env_namespaces=[NS], wait_for_action_subscribers=2, stats_period=0.0, **TRAIN))
        self.recorder = RecorderNode(context=ctx, parameter_overrides=params(
            env_namespaces=[NS], record_bag=False, stats_period=0.0))
        self.learner = LearnerNode(context=ctx, parameter_overrides=params(
            env_namespaces=[NS], out_dir=str(out_dir), tensorboard=False, stats_period=0.0,
            exit_when_done=False, stall_timeout=0.0, **TRAIN))
        self.injector = rclpy.create_node("fault_injector", context=ctx)
        deep = QoSProfile(history=itf.CONTROL.history, depth=FLOOD,
                          reliability=itf.CONTROL.reliability,
                          durability=itf.CONTROL.durability)
        inj = self.injector
        self.obs_pub = inj.create_publisher(Observation, f"{NS}/{itf.OBSERVATION}", itf.CONTROL)
        self.act_pub = inj.create_publisher(HybridAction, f"{NS}/{itf.ACTION}", deep)
        self.spec_pub = inj.create_publisher(TaskSpecMsg, f"{NS}/{itf.TASK_SPEC}", itf.LATCHED)
        self.tr_pub = inj.create_publisher(Transition, "/transition", itf.TRANSITIONS)
        self.nodes = [self.sim, self.policy, self.recorder, self.learner, self.injector]
        self.executor = make_executor("events", ctx)
        for node in self.nodes:
            self.executor.add_node(node)
        self.errors: list[str] = []

    def spin(self, seconds: float, until: Callable[[], bool] | None = None) -> bool:
        """Spin for ``seconds`` (or until ``until()``); an exception out of a callback (a
        node that would have exited) is recorded and spinning goes on."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            if until is not None and until():
                return True
            try:
                self.executor.spin_once(timeout_sec=0.01)
            except Exception as err:  # what a node process would die of
                self.errors.append(f"{type(err).__name__}: {err}")
        return until is None or until()

    def alive(self) -> bool:
        return not self.errors and not any(
            getattr(n, "finished", False) or getattr(n, "exit_code", 0) for n in self.nodes)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        for node in self.nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    # -- what the nodes counted ---------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        env = self.recorder.envs[NS]
        sim = self.sim.core.stats
        return {
            "policy": dict(self.policy.core.rejections[0].counts),
            "recorder": dict(env.rejections.counts),
            "learner": dict(self.learner.assembler.rejections[0].counts),
            "sim_reasons": dict(sim.rejections),
            "sim_stale": sim.actions_stale, "sim_wrong_ids": sim.actions_wrong_ids,
            "sim_fallbacks": sim.fallbacks, "sim_steps": sim.steps,
            "unpaired_actions": env.joiner.stats.unpaired_actions,
            "waiting_ahead": env.joiner.waiting_ahead,
            "duplicates": env.joiner.stats.duplicates + env.joiner.stats.superseded_actions,
            "unpaired_observations": env.joiner.stats.unpaired_observations,
            "stuck": env.joiner.stuck_steps(STUCK_MARGIN),
            "transitions": self.recorder.sequence,
            "learner_received": self.learner.assembler.stats.received,
        }

    # -- injection ------------------------------------------------------------------------
    def current(self) -> tuple[int, int]:
        return self.sim.core.current

    def obs(self, **changes: Any) -> int:
        e, k = self.current()
        data = cv.ObservationData(e, k, np.zeros(D, np.float32), 0.5, np.zeros(1),
                                  frame_id=ENV)._replace(**changes)
        self.obs_pub.publish(encode_observation(data))
        return 1

    def action(self, ids: tuple[int, int] | None = None, **changes: Any) -> int:
        e, k = ids or self.current()
        data = cv.ActionData(e, k, 1, np.zeros(2, np.float32), -1.0, -1.0,
                             self.policy.core.version, frame_id=ENV)._replace(**changes)
        self.act_pub.publish(encode_action(data))
        return 1

    def flood(self) -> int:
        """10,000 actions with future ids in one second, from another process (so that
        publishing them costs the graph's thread nothing), while the graph runs."""
        e, k = self.current()
        proc = subprocess.Popen([sys.executable, __file__, "--flood-from", str(e), str(k)],
                                stdout=subprocess.PIPE, text=True)
        while proc.poll() is None:
            self.spin(0.05)
        out = (proc.stdout.read() if proc.stdout else "").split()
        return int(out[-1]) if out and out[-1].isdigit() else 0

    def spec(self) -> int:
        spec = self.sim.backend.spec
        other = cv.TaskSpecData(**{**spec.__dict__, "obs_dim": spec.obs_dim + 1,
                               "obs_low": np.zeros(0, np.float32),
                               "obs_high": np.zeros(0, np.float32)})
        self.spec_pub.publish(cv.build_task_spec(other))
        return 1

    def transition(self, **changes: Any) -> int:
        e, k = self.current()
        data = cv.TransitionData(
            0, e, k, np.zeros(D, np.float32), 1, np.zeros(2, np.float32), -1.0, -1.0,
            self.learner.assembler.version, cv.SOURCE_POLICY, 0.5, np.zeros(1),
            np.zeros(D, np.float32), False, False, frame_id=ENV)._replace(**changes)
        self.tr_pub.publish(encode_transition(data))
        return 1


def grew(before: dict, after: dict, *keys: str) -> int:
    """Sum of the increases of ``keys`` (``node:reason`` for the rejection counters)."""
    total = 0
    for key in keys:
        if ":" in key:
            node, reason = key.split(":")
            total += after[node].get(reason, 0) - before[node].get(reason, 0)
        else:
            total += after[key] - before[key]
    return total


@dataclass
class Case:
    area: str
    name: str
    inject: Callable[[Graph], int]
    counters: list[tuple[str, ...]]
    """Per receiving node: the counters one of which must grow by one per message."""


NAN, INF = float("nan"), float("inf")
CASES = [
    Case("observation", f"wrong length (7 of {D})", lambda g: g.obs(obs=np.zeros(7, np.float32)),
         [("policy:obs_length",), ("recorder:obs_length",)]),
    Case("observation", "NaN", lambda g: g.obs(obs=np.full(D, NAN, np.float32)),
         [("policy:obs_nonfinite",), ("recorder:obs_nonfinite",)]),
    Case("observation", "inf (a LaserScan's no-echo)",
         lambda g: g.obs(obs=np.r_[np.zeros(D - 1), INF].astype(np.float32)),
         [("policy:obs_nonfinite",), ("recorder:obs_nonfinite",)]),
    Case("observation", "negative cost", lambda g: g.obs(costs=np.array([-0.5])),
         [("policy:cost_negative",), ("recorder:cost_negative",)]),
    Case("observation", "wrong cost count (3 of 1)", lambda g: g.obs(costs=np.zeros(3)),
         [("policy:cost_count",), ("recorder:cost_count",)]),
    Case("action", "NaN", lambda g: g.action(params=np.array([NAN, 0], np.float32)),
         [("sim_reasons:params_nonfinite", "sim_stale"), ("recorder:params_nonfinite",)]),
    Case("action", "inf", lambda g: g.action(params=np.array([0, INF], np.float32)),
         [("sim_reasons:params_nonfinite", "sim_stale"), ("recorder:params_nonfinite",)]),
    Case("action", "wrong length (3 of 2)", lambda g: g.action(params=np.zeros(3, np.float32)),
         [("sim_reasons:params_length", "sim_stale"), ("recorder:params_length",)]),
    Case("action", "k out of range", lambda g: g.action(discrete=7),
         [("sim_reasons:discrete_range", "sim_stale"), ("recorder:discrete_range",)]),
    Case("action", "stray ids (an older episode)",
         lambda g: g.action((g.current()[0] - 1, 999)),
         [("sim_stale",), ("unpaired_actions",)]),
    Case("action", "future ids (a far episode)",
         lambda g: g.action((g.current()[0] + random.randint(10**6, 10**12), 0)),
         [("sim_wrong_ids",), ("waiting_ahead", "unpaired_actions", "duplicates")]),
    Case("action", "stale ids (the step just taken)",
         lambda g: g.action((g.current()[0], g.current()[1] - 1)),
         [("sim_stale",), ("duplicates", "unpaired_actions")]),
    Case("spec", "TaskSpec with another obs_dim", Graph.spec,
         [("policy:spec_mismatch",), ("recorder:spec_mismatch",), ("learner:spec_mismatch",)]),
    Case("transition", "NaN obs", lambda g: g.transition(obs=np.full(D, NAN, np.float32)),
         [("learner:obs_nonfinite",)]),
    Case("transition", "wrong obs length", lambda g: g.transition(obs=np.zeros(5, np.float32),
                                                                  next_obs=np.zeros(5)),
         [("learner:obs_length",)]),
    Case("transition", "wrong cost count", lambda g: g.transition(costs=np.zeros(2)),
         [("learner:cost_count",)]),
    Case("transition", "negative cost", lambda g: g.transition(costs=np.array([-1.0])),
         [("learner:cost_negative",)]),
]


def settled_loss(g: Graph, before: dict[str, Any]) -> int:
    """Real transitions lost since ``before``: the growth of the recorder's unpaired
    observations and stuck steps, once a lagging reader had 3 s to catch up."""
    def loss() -> int:
        return grew(before, g.snapshot(), "unpaired_observations", "stuck")

    g.spin(3.0, lambda: loss() <= 0)
    return max(0, loss())


def run_case(g: Graph, case: Case, progress: int) -> dict[str, Any]:
    if g.current()[1] < 2:  # the stale / stray ids need a step behind the current one
        g.spin(2.0, lambda: g.current()[1] >= 2)
    before = g.snapshot()
    sent = case.inject(g)
    g.spin(0.3)
    after = g.snapshot()
    counted = min(sent, *(grew(before, after, *keys) for keys in case.counters))
    mid = after["transitions"], after["learner_received"]
    continues = g.spin(10.0, lambda: g.recorder.sequence >= mid[0] + progress
                       and g.learner.assembler.stats.received >= mid[1] + progress)
    lost = settled_loss(g, before)
    end = g.snapshot()
    ok = g.alive() and continues and lost == 0
    return {"area": case.area, "fault": case.name, "tried": sent,
            "handled": counted if ok else 0, "lost": lost, "continues": continues,
            "fallbacks": grew(before, end, "sim_fallbacks"),
            "sim_saw": grew(before, after, "sim_wrong_ids", "sim_stale"),
            "recorder_saw": grew(before, after, "waiting_ahead", "unpaired_actions")}


def flood_case(g: Graph, progress: int) -> dict[str, Any]:
    """The flood (see the report's text for what handled means here)."""
    before = g.snapshot()
    sent = g.flood()
    g.spin(1.0)
    mid = g.snapshot()
    continues = g.spin(10.0, lambda: g.recorder.sequence >= mid["transitions"] + progress)
    lost = settled_loss(g, before)
    end = g.snapshot()
    sim_saw = grew(before, mid, "sim_wrong_ids", "sim_stale")
    recorder_saw = grew(before, mid, "waiting_ahead", "unpaired_actions")
    fallbacks = grew(before, end, "sim_fallbacks")
    # handled: nothing exited or was lost, the flood cost no valid step, and every one of its
    # messages was seen and counted by both nodes that subscribe actions (none vanished in a
    # queue, where nobody would count it)
    ok = (g.alive() and continues and lost == 0 and fallbacks == 0
          and sim_saw == sent and recorder_saw == sent)
    return {"area": "action", "fault": f"flood of {sent:,} future-id actions in 1 s",
            "tried": sent, "handled": sent if ok else 0, "lost": lost, "continues": continues,
            "fallbacks": fallbacks, "sim_saw": sim_saw,
            "recorder_saw": recorder_saw}


def report(rows: list[dict[str, Any]], args: argparse.Namespace, g: Graph) -> str:
    steps, recorded = g.sim.core.stats.steps, g.recorder.sequence
    areas: dict[str, list[int]] = {}
    for r in rows:
        t = areas.setdefault(r["area"], [0, 0])
        t[0] += r["tried"]
        t[1] += r["handled"]
    lines = [
        "# Fault matrix of the nodes (bad messages into a running lockstep graph)", "",
        f"{time.strftime('%Y-%m-%d')}, commit {git_commit()}:", "",
        "    .venv/bin/python benchmarks/fault_matrix_nodes.py "
        f"--repeat {args.repeat} --progress {args.progress}", "",
        "One lockstep training graph in one process on one EventsExecutor, as chpo-launch "
        "--composed runs it (chpo-sim on Moving, chpo-policy in train mode, chpo-recorder, "
        "chpo-learner), and an injector publishing on its topics (the flood from a process "
        "of its own); each "
        f"fault injected {args.repeat} time(s) at different moments (the flood once). "
        "*Handled*: every receiving node counted the message (the rejection counter of its "
        "reason, or the sim's stale / wrong-ids counters, or the recorder's unpaired / "
        "waiting actions), no node raised or exited, the recorder made "
        f">= {args.progress} more transitions and the learner received them, and no real "
        "transition was lost (the recorder's unpaired observations, and its steps stuck more "
        f"than {STUCK_MARGIN} steps behind its stream, did not grow). *Fallbacks*: fallback "
        "steps the sim applied during the case (a rejected action with the pending ids is one, by "
        "contract). *Sim saw* / *recorder saw*: injected actions those nodes counted as "
        "stale / wrong ids, or as unpaired / waiting.", "",
        "The flood counts as handled when no node exited, the pairing continued, no real "
        "transition was lost, it cost no valid step (0 fallbacks) and both nodes that "
        "subscribe actions saw and counted every one of its messages (sim saw = recorder saw "
        "= tried). What makes the last two hold is the depth of the subscriptions' queues "
        f"(chpo_ros.messages.topics.INPUTS: {itf.INPUTS.depth:,}): a queue that overflows "
        "drops its oldest message without any count (rmw raises no message-lost event for "
        "it), so the flood waits in the queue and is rejected message by message, and the "
        "real action behind it still arrives within the sim's timeout.", "",
        "| area | fault | tried | handled | lost | fallbacks | sim saw | recorder saw |",
        "|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['area']} | {r['fault']} | {r['tried']:,} | {r['handled']:,} | "
                     f"{r['lost']} | {r['fallbacks']} | {r['sim_saw']:,} | "
                     f"{r['recorder_saw']:,} |")
    lines += ["", "| area | tried | handled |", "|---|---:|---:|"]
    lines += [f"| {a} | {t:,} | {h:,} |" for a, (t, h) in areas.items()]
    tried, handled = sum(t for t, _ in areas.values()), sum(h for _, h in areas.values())
    lines += [f"| **all** | **{tried:,}** | **{handled:,}** |", "",
              f"Nodes alive at the end: {g.alive()}; errors raised by callbacks: "
              f"{g.errors or 'none'}; the learner trained {g.learner.algo.epoch} epoch(s) "
              f"meanwhile; policy rejections {g.policy.core.rejections[0].as_dict()}, "
              f"recorder {g.recorder.envs[NS].rejections.as_dict()}, learner "
              f"{g.learner.assembler.rejections[0].as_dict()}, sim "
              f"{g.sim.core.stats.rejections}. The sim took {steps:,} steps, the recorder "
              f"recorded {recorded:,} transitions (the difference: steps in flight).", "",
              "Second publishers logged (the injector's, chpo_ros.logic.senders): sim "
              f"{g.sim.senders.extra}, policy {g.policy.senders.extra}, recorder "
              f"{g.recorder.senders.extra}.", ""]
    return "\n".join(lines)


def flood_from(e: int, k: int) -> int:
    """The flood's process: once the sim and the recorder listen, publish ``FLOOD``
    actions with ids ``(e, k + 1000 + i)``, 100 every 10 ms; prints how many."""
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("flood", context=context)
    qos = QoSProfile(history=itf.CONTROL.history, depth=FLOOD,
                     reliability=itf.CONTROL.reliability, durability=itf.CONTROL.durability)
    pub = node.create_publisher(HybridAction, f"{NS}/{itf.ACTION}", qos)
    executor = make_executor("single", context)
    executor.add_node(node)
    deadline = time.monotonic() + 20.0
    while pub.get_subscription_count() < 2 and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    samples = [encode_action(cv.ActionData(e, k + 1000 + i, 1, np.zeros(2, np.float32),
                                           frame_id=ENV)) for i in range(FLOOD)]
    start = time.monotonic()
    for i in range(0, FLOOD, 100):
        for sample in samples[i:i + 100]:
            pub.publish(sample)
        time.sleep(max(0.0, start + 0.01 * (i // 100 + 1) - time.monotonic()))
    end = time.monotonic() + 2.0  # let reliable delivery finish before the writer goes
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    print(f"published in {time.monotonic() - start - 2.0:.2f} s: {FLOOD}")
    node.destroy_node()
    rclpy.try_shutdown(context=context)
    return 0


def main() -> int:
    if sys.argv[1:2] == ["--flood-from"]:
        return flood_from(int(sys.argv[2]), int(sys.argv[3]))
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3, help="injections of each fault")
    ap.add_argument("--progress", type=int, default=20,
                    help="transitions the graph must make after each fault")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--flood-only", action="store_true",
                    help="run only the flood (a quick check; the report is not written)")
    args = ap.parse_args()
    if args.repeat < 1 or args.progress < 1:
        ap.error("--repeat and --progress must be >= 1")
    with tempfile.TemporaryDirectory(prefix="fault_matrix_") as tmp:
        g = Graph(Path(tmp) / "run")
        try:
            if not g.spin(60.0, lambda: g.recorder.sequence >= 100
                          and g.learner.assembler.stats.received >= 100):
                print("the graph did not start (no transitions)", file=sys.stderr)
                return 2
            rows = []
            for case in [] if args.flood_only else CASES:
                runs = [run_case(g, case, args.progress) for _ in range(args.repeat)]
                rows.append({**runs[0], **{key: sum(r[key] for r in runs) for key in (
                    "tried", "handled", "lost", "fallbacks", "sim_saw", "recorder_saw")}})
                print(f"{case.area:12s} {case.name:34s} tried {rows[-1]['tried']:6,d} "
                      f"handled {rows[-1]['handled']:6,d}", flush=True)
            rows.append(flood_case(g, args.progress))
            print(f"{'action':12s} {rows[-1]['fault']:34s} tried {rows[-1]['tried']:6,d} "
                  f"handled {rows[-1]['handled']:6,d} (fallbacks {rows[-1]['fallbacks']}, "
                  f"sim saw {rows[-1]['sim_saw']:,}, recorder saw "
                  f"{rows[-1]['recorder_saw']:,})", flush=True)
            text = report(rows, args, g)
            in_flight = g.sim.core.stats.steps - g.recorder.sequence
        finally:
            g.close()
    if not args.flood_only:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "fault_matrix_nodes.md").write_text(text)
    print(text)
    return 0 if all(r["tried"] == r["handled"] for r in rows) and in_flight <= 2 else 1


if __name__ == "__main__":
    sys.exit(main())

"""Soak test of a lockstep training graph: every node killed and restarted in turn, bad
messages injected, for a long time (a script, not part of ``make test``).

The graph is the standard one (``chpo_ros.launch.graph.training_graph``: learner, recorder,
policy, one sim per env), each node its own process, started by this script with the
launcher's command lines. Every ``--period`` seconds the next node of the schedule
(policy, recorder, sim env_1, learner, sim env_0, ...) gets SIGKILL and is started again
with its original command (the learner with ``resume`` on its run folder, the recorder
with a new bag folder). Meanwhile an injector publishes bad messages on env_0's topics
(NaN and short observations, stray-id and NaN actions, malformed transitions). Each node's
resident memory is sampled every ``--rss-every`` seconds.

Report (``OUT/soak.json`` and ``OUT/soak.md``):

* **completed transitions lost**: every recorder incarnation's bag is read back; its
  transitions are sequence-numbered from 0, so a missing number is a transition the
  recorder completed and lost (goal: 0). Steps that no recorder saw (while it was down)
  are reported separately: they were never completed.
* epochs trained, and the learner's progress across its restarts (the epoch each
  incarnation started from and reached; ``progress.csv`` must hold each epoch once);
* RSS per node over time: the first sample after warm-up (a third of the run) against the
  last one, per role.

    .venv/bin/python benchmarks/soak.py --minutes 20 --out runs/soak
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.provenance import git_commit  # noqa: E402
from chpo_ros.launch.graph import Instance, load_graph, training_graph  # noqa: E402
from chpo_ros.launch.launcher import node_command, prepare_environment  # noqa: E402

SCHEDULE = ["policy", "recorder", "env_1/sim", "learner", "env_0/sim"]
"""Which node is killed next, in turn (labels of the graph's instances)."""


def rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


class Node:
    """One node of the graph as a process that can be killed and started again."""

    def __init__(self, inst: Instance, folder: Path, env: dict[str, str], logs: Path):
        self.inst, self.folder, self.env, self.logs = inst, folder, env, logs
        self.proc: subprocess.Popen[bytes] | None = None
        self.starts = 0

    def start(self, **params: Any) -> None:
        inst = Instance(self.inst.spec, self.inst.name, self.inst.namespace,
                        {**self.inst.params, **params}, self.inst.envs)
        cmd = node_command(inst, self.folder)
        path = self.logs / f"{self.inst.label.replace('/', '_')}_{self.starts}.log"
        with open(path, "wb") as log:  # the child keeps its own descriptor
            self.proc = subprocess.Popen(cmd, env=self.env, stdout=log,
                                         stderr=subprocess.STDOUT, cwd=ROOT)
        self.starts += 1

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait()

    def stop(self, timeout: float = 10.0) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.kill()


def injector(env: dict[str, str], stop: threading.Event, counts: dict[str, int]) -> None:
    """Bad messages on env_0's observation and action topics and on the transition topic,
    a few per second, until ``stop``."""
    os.environ.update(env)
    import rclpy
    from chpo_msgs.msg import HybridAction, Observation, Transition

    from chpo_ros.messages import topics as itf

    rclpy.init()
    node = rclpy.create_node("soak_injector")
    obs_pub = node.create_publisher(Observation, "/env_0/observation", itf.CONTROL)
    act_pub = node.create_publisher(HybridAction, "/env_0/action", itf.CONTROL)
    tr_pub = node.create_publisher(Transition, "/transition", itf.TRANSITIONS)
    rng = np.random.default_rng(0)
    i = 0
    while not stop.wait(0.25):
        i += 1
        kind = ("obs_nan", "obs_short", "act_stray", "act_nan", "tr_short")[i % 5]
        if kind.startswith("obs"):
            msg = Observation()
            msg.header.frame_id = "env_0"
            msg.episode_id, msg.step_id = int(rng.integers(2**40)), int(rng.integers(100))
            msg.obs = [float("nan")] * 34 if kind == "obs_nan" else [0.0] * 3
            msg.costs = [0.0]
            obs_pub.publish(msg)
        elif kind.startswith("act"):
            msg = HybridAction()
            msg.header.frame_id = "env_0"
            msg.episode_id, msg.step_id = int(rng.integers(2**62)), int(rng.integers(100))
            msg.params = [float("nan")] * 4 if kind == "act_nan" else [0.0] * 4
            act_pub.publish(msg)
        else:
            msg = Transition()
            msg.header.frame_id = "env_0"
            msg.obs = [0.0] * 3
            tr_pub.publish(msg)
        counts[kind] = counts.get(kind, 0) + 1
    node.destroy_node()
    rclpy.shutdown()


def read_bag(path: Path) -> dict[str, Any]:
    from chpo_msgs.msg import Transition

    from chpo_ros.tools import bag as bagmod

    if not path.exists():
        return {"path": str(path), "transitions": 0, "missing": 0, "keys": []}
    msgs = bagmod.read_messages(path, Transition)
    seq = sorted(int(m.sequence) for m in msgs)
    missing = (seq[-1] + 1 - len(set(seq))) if seq else 0
    keys = [(m.header.frame_id, int(m.episode_id), int(m.step_id)) for m in msgs]
    return {"path": str(path), "transitions": len(msgs), "missing": int(missing), "keys": keys}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=20.0)
    parser.add_argument("--period", type=float, default=60.0,
                        help="seconds between two kills")
    parser.add_argument("--rss-every", type=float, default=10.0)
    parser.add_argument("--envs", type=int, default=2)
    parser.add_argument("--task", default="hardmove")
    parser.add_argument("--out", default=str(ROOT / "runs" / "soak"))
    args = parser.parse_args(argv)
    out = Path(args.out)
    if out.exists() and any(out.iterdir()):
        parser.error(f"--out {out} is not empty")
    (out / "logs").mkdir(parents=True, exist_ok=True)
    run = out / "run"
    train = {"rollout_steps": 200, "total_steps": 10**9, "torch_threads": 1,
             "checkpoint_every": 1}
    graph = load_graph(training_graph(args.task, num_envs=args.envs, out_dir=str(run),
                                      train=train))
    env = prepare_environment(graph)
    env.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="chpo-soak-roslog-"))
    folder = Path(tempfile.mkdtemp(prefix="chpo-soak-params-"))
    nodes = {inst.label: Node(inst, folder, env, out / "logs") for inst in graph.instances()}
    bags: list[Path] = []

    def start(label: str) -> None:
        node = nodes[label]
        if label == "recorder":
            bags.append(out / f"bag_{node.starts}")
            node.start(bag_path=str(bags[-1]))
        elif label == "learner":
            node.start(stall_timeout=5.0, **({"resume": str(run)} if node.starts else {}))
        else:
            node.start()

    for label in nodes:
        start(label)
    stop = threading.Event()
    injected: dict[str, int] = {}
    inject = threading.Thread(target=injector, args=(env, stop, injected), daemon=True)
    inject.start()
    started = time.monotonic()
    end = started + 60 * args.minutes
    next_kill, next_rss, turn = started + args.period, started, 0
    rss: list[dict[str, Any]] = []
    kills: list[dict[str, Any]] = []
    exits: list[dict[str, Any]] = []
    try:
        while time.monotonic() < end:
            now = time.monotonic()
            for label, node in nodes.items():
                if node.proc is not None and node.proc.poll() is not None:
                    exits.append({"t": round(now - started, 1), "node": label,
                                  "code": node.proc.returncode})
                    print(f"soak: {label} exited with {node.proc.returncode}; restarted",
                          flush=True)
                    start(label)
            if now >= next_rss:
                for label, node in nodes.items():
                    if node.proc is not None:
                        rss.append({"t": round(now - started, 1), "node": label,
                                    "rss_mb": round(rss_mb(node.proc.pid), 1)})
                next_rss += args.rss_every
            if now >= next_kill:
                label = SCHEDULE[turn % len(SCHEDULE)]
                turn += 1
                if label in nodes:
                    nodes[label].kill()
                    kills.append({"t": round(now - started, 1), "node": label})
                    print(f"soak: t={now - started:.0f} s SIGKILL {label}", flush=True)
                    time.sleep(1.0)
                    start(label)
                next_kill += args.period
            time.sleep(0.2)
    finally:
        stop.set()
        inject.join(timeout=10)
        for label in ("env_0/sim", "env_1/sim", "policy", "learner", "recorder"):
            if label in nodes:
                nodes[label].stop()
        for node in nodes.values():
            node.stop()
    return report(args, out, run, bags, kills, exits, rss, injected, started)


def report(args: argparse.Namespace, out: Path, run: Path, bags: list[Path],
           kills: list[dict[str, Any]], exits: list[dict[str, Any]],
           rss: list[dict[str, Any]], injected: dict[str, int], started: float) -> int:
    recorded = [read_bag(b) for b in bags]
    lost = sum(r["missing"] for r in recorded)
    keys = [k for r in recorded for k in r["keys"]]
    duplicates = len(keys) - len(set(keys))
    with open(run / "progress.csv", newline="") as f:
        epochs = [int(r["epoch"]) for r in csv.DictReader(f)]
    learner_logs = sorted((out / "logs").glob("learner_*.log"),
                          key=lambda p: int(p.stem.split("_")[1]))
    progress = []
    for log in learner_logs:
        text = log.read_text(errors="replace")
        done = [int(line.split("epoch ")[1].split("/")[0]) for line in text.splitlines()
                if "]: epoch " in line and "/" in line.split("epoch ")[1][:12]
                and line.split("epoch ")[1].split("/")[0].isdigit()]
        resumed = "resumed from" in text
        progress.append({"log": log.name, "resumed": resumed,
                         "first_epoch": done[0] if done else None,
                         "last_epoch": done[-1] if done else None})
    warm = 60 * args.minutes / 3
    growth = {}
    for label in sorted({r["node"] for r in rss}):
        samples = [r for r in rss if r["node"] == label and r["t"] >= warm]
        if samples:
            growth[label] = {"after_warmup_mb": samples[0]["rss_mb"],
                             "last_mb": samples[-1]["rss_mb"],
                             "max_mb": max(s["rss_mb"] for s in samples)}
    result = {
        "commit": git_commit(), "date": time.strftime("%Y-%m-%d"),
        "minutes": round((time.monotonic() - started) / 60, 1), "task": args.task,
        "envs": args.envs, "period_s": args.period, "kills": kills, "unexpected_exits": exits,
        "injected": injected,
        "recorders": [{k: v for k, v in r.items() if k != "keys"} for r in recorded],
        "completed_transitions_lost": lost, "transitions_recorded": len(keys),
        "transitions_recorded_twice": duplicates,
        "epochs": {"count": len(epochs), "last": max(epochs) if epochs else 0,
                   "each_once": epochs == list(range(1, len(epochs) + 1))},
        "learner_incarnations": progress, "rss": rss, "rss_growth": growth,
    }
    (out / "soak.json").write_text(json.dumps(result, indent=1))
    lines = [f"# Soak: {result['minutes']} min, {args.task}, {args.envs} envs, a SIGKILL every "
             f"{args.period:.0f} s (commit {result['commit']}, {result['date']})", "",
             f"* kills: {len(kills)} ({', '.join(sorted({k['node'] for k in kills}))}); "
             f"unexpected exits: {len(exits)}",
             f"* bad messages injected: {sum(injected.values())} {injected}",
             f"* completed transitions lost: **{lost}** (of {len(keys)} recorded over "
             f"{len(recorded)} recorder incarnations; recorded twice: {duplicates})",
             f"* epochs trained: {len(epochs)} (progress.csv holds each once: "
             f"{result['epochs']['each_once']})", "",
             "| learner incarnation | resumed | first epoch | last epoch |", "|---|---|---:|---:|"]
    lines += [f"| {p['log']} | {p['resumed']} | {p['first_epoch']} | {p['last_epoch']} |"
              for p in progress]
    lines += ["", "| node | RSS after warm-up (MB) | last (MB) | max (MB) |",
              "|---|---:|---:|---:|"]
    lines += [f"| {n} | {g['after_warmup_mb']} | {g['last_mb']} | {g['max_mb']} |"
              for n, g in growth.items()]
    (out / "soak.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0 if lost == 0 and result["epochs"]["each_once"] else 1


if __name__ == "__main__":
    sys.exit(main())

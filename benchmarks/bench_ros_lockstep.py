"""Lockstep throughput and action round-trip latency through the ROS nodes, against a bare
rclpy ping-pong of the same messages measured in the same run (docs/ros_performance.md).

* **ping-pong**: two processes, one publishes an ``Observation`` of Moving's size (18 floats,
  1 cost), the other answers each with a ``HybridAction`` (2 params) at once; the first
  measures the round trip. Same QoS (``CONTROL``), same executor, no computation: the floor.
* **ping-pong + listener**: the same with a third process subscribed to both topics (as the
  recorder is in the graph, so every message has two readers): the floor of the graph's
  message pattern, sim and policy doing no work at all.
* **ping-pong + the work** (the design's floor): the bare ping-pong, where the ping steps a
  real Moving env (``sim_nodes.backends.TaskBackend``, as ``chpo-sim`` does) before each
  observation and the pong runs the policy node's inference (``TorchActor.act``, stochastic,
  a fresh network) before each answer: the two processes' own work plus the transport, and
  nothing of the nodes' bookkeeping, recorder or learner.
* **graph, 1 env / 4 envs**: ``chpo-launch`` starts ``chpo-sim`` x N (Moving, lockstep,
  ``training_mode``), ``chpo-policy`` (train mode: batched over the envs, stochastic),
  ``chpo-recorder`` and ``chpo-learner`` listening (its rollout is longer than the run, so
  it never updates: the steady collection rate). Each sim logs its steps and the round trip
  it sees (observation published -> its action received, policy inference included; also
  apart for step 0 of each episode) and its step period (one step to the next, its own env
  step included) every ``window`` seconds; the last full window is reported: env steps/s
  (summed over the envs), p50 / p99 of the round trip, the p99 of step 0's round trip and of
  the step period, and the loop's cost per step (1 / steps/s per env) over the ping-pong's
  mean round trip. (Before commit acdcede the sims measured the round trip from the arrival of
  the previous action, so it held the sim's env step: that was the step period.)

The project's lockstep goals: >= 1500 steps/s for one env, p99 <= 1 ms, cost per step <= 2x
ping-pong.

    .venv/bin/python benchmarks/bench_ros_lockstep.py [--window 10] [--envs 1 4]
        [--executor events|single] [--bag] [--moving former|default] [--out benchmarks/results]

``--moving default`` measures Moving's own defaults (what the training graph trains);
``former``, the default here, the 4-zone entry-cost Moving of every figure committed
before the option (2026-12-17), so their commands still reproduce them.

Sets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a random private ROS_DOMAIN_ID and a temp
ROS_LOG_DIR for everything it starts (unless already set). Writes ``ros_lockstep.{json,md}``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import random
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# Moving's shapes: ``former`` is the 4-zone entry-cost Moving of every figure committed before
# this option (2026-12-17; 18 floats of observation); ``default`` is Moving's own defaults, what
# ``chpo train --task moving`` and the training graph use (12 zones, per-step cost, 34 floats).
MOVING_ARGS = {"former": {"num_zones": 4, "cost_mode": "entry"}, "default": {}}
NUM_PARAMS, NUM_COSTS = 2, 1
MOVING = os.environ.get("BENCH_MOVING", "former")  # the ping-pong roles' copy of --moving


def obs_dim(moving: str) -> int:
    """The observation size of ``moving``'s Moving, from the task itself."""
    from chpo_core.tasks import make_task

    return make_task("moving", **MOVING_ARGS[moving]).spec.obs_dim


STATS_LINE = re.compile(
    r"\[INFO\] \[(?P<t>[\d.]+)\] \[(?P<node>[^\]]+)\]: steps=(?P<steps>\d+),.*"
    r"action latency p50=(?P<p50>[\d.]+) ms p99=(?P<p99>[\d.]+) ms max=(?P<max>[\d.]+) ms"
    r" \(n=(?P<n>\d+)\)(?P<rest>.*)")
STATS_PART = re.compile(r"; (?P<label>step 0|step period) p50=(?P<p50>[\d.]+) ms "
                        r"p99=(?P<p99>[\d.]+) ms")
GOALS_NOTE = (
    "Goals: >= 1500 steps/s for one env, p99 <= 1 ms, cost per step <= 2x ping-pong. The "
    "round trip is an observation's publication to its action's arrival, as the ping-pong "
    "measures it; the graph's includes the policy's inference. The step period (one step to "
    "the next) also holds the sim's own env step; in the ping-pong rows, one send to the "
    "next. Cost per step = 1 / (steps/s of "
    "one env) over the bare ping-pong's mean round trip; the listener row is the floor of the "
    "graph's message pattern (every observation and action has two readers, the recorder "
    "being the second); the work row is the floor of the design: the sim's env step and the "
    "policy's inference on the two sides of the same ping-pong, nothing else.")
STARTED_LINE = re.compile(r"chpo-launch: started (?P<label>\S+) \(pid (?P<pid>\d+)\)")


def ros_env() -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("ROS_DOMAIN_ID", str(random.randint(1, 101)))
    if not env.get("ROS_LOG_DIR"):
        env["ROS_LOG_DIR"] = tempfile.mkdtemp(prefix="bench-roslog-")
    env["PYTHONUNBUFFERED"] = "1"
    return env


# ---------------------------------------------------------------------------- ping-pong
def _pingpong_node(role: str, executor_kind: str, duration: float) -> int:
    import numpy as np
    import rclpy
    from chpo_msgs.msg import HybridAction, Observation

    from chpo_ros.messages import conversions as cv
    from chpo_ros.messages.topics import CONTROL
    from chpo_ros.nodes.runtime import make_executor

    rclpy.init()
    node = rclpy.create_node(f"bench_{role}")
    executor = make_executor(executor_kind)
    executor.add_node(node)
    obs_size = obs_dim(MOVING)
    obs = np.linspace(-1, 1, obs_size, dtype=np.float32)
    params = np.zeros(NUM_PARAMS, np.float32)
    try:
        if role == "listen":
            node.create_subscription(Observation, "/bench/ping", lambda m: None, CONTROL)
            node.create_subscription(HybridAction, "/bench/pong", lambda m: None, CONTROL)
            deadline = time.monotonic() + duration + 60.0
            while time.monotonic() < deadline and rclpy.ok():
                executor.spin_once(timeout_sec=0.1)
            return 0
        work = os.environ.get("BENCH_WORK") == "1"
        if role == "pong":
            pub = node.create_publisher(HybridAction, "/bench/pong", CONTROL)
            act = _inference(os.environ.get("BENCH_ACTOR", "torch")) if work else None

            def answer(msg: Observation) -> None:
                k, p, log_d, log_c = 1, params, -1.0, -0.5
                if act is not None:
                    out = act(np.asarray(msg.obs, dtype=np.float32)[None, :])
                    k, p = int(out.k[0]), out.p[0]
                    log_d, log_c = float(out.log_prob_discrete[0]), float(
                        out.log_prob_continuous[0])
                pub.publish(cv.build_action(cv.ActionData(msg.episode_id, msg.step_id, k,
                                                          p, log_d, log_c, 0)))

            node.create_subscription(Observation, "/bench/ping", answer, CONTROL)
            deadline = time.monotonic() + duration + 60.0
            while time.monotonic() < deadline and rclpy.ok():
                executor.spin_once(timeout_sec=0.1)
            return 0
        got: list[int] = []
        readers = int(os.environ.get("BENCH_READERS", "1"))
        pub = node.create_publisher(Observation, "/bench/ping", CONTROL)
        sub = node.create_subscription(HybridAction, "/bench/pong",
                                       lambda m: got.append(m.step_id), CONTROL)
        deadline = time.monotonic() + 30.0
        while (pub.get_subscription_count() < readers or sub.get_publisher_count() < 1) and (
                time.monotonic() < deadline):
            executor.spin_once(timeout_sec=0.05)
        settle = time.monotonic() + 0.5  # let the other side match too
        while time.monotonic() < settle:
            executor.spin_once(timeout_sec=0.05)
        rtts: list[float] = []
        sends: list[float] = []
        k = 0
        backend = _moving_backend() if work else None
        if backend is not None:
            obs = backend.reset(0)
        print("MEASURE_START", flush=True)
        cpu0 = time.process_time()
        start = time.perf_counter()
        while time.perf_counter() - start < duration:
            sent = time.perf_counter()
            sends.append(sent)
            pub.publish(cv.build_observation(cv.ObservationData(
                0, k, obs, 0.5, np.zeros(NUM_COSTS)), obs_dim=obs_size))
            limit = sent + 1.0
            while (not got or got[-1] != k) and time.perf_counter() < limit:
                executor.spin_once(timeout_sec=0.5)
            rtts.append(time.perf_counter() - sent)
            if backend is not None:  # the sim's step on the answer (reset at an episode end)
                step = backend.step(1, params, False)
                obs = backend.reset(None) if step.terminated or step.truncated else step.obs
            k += 1
        wall = time.perf_counter() - start
        cpu = time.process_time() - cpu0
        warm = np.asarray(rtts[len(rtts) // 10:])  # drop the first 10 %
        periods = np.diff(np.asarray(sends[len(sends) // 10:]))
        print(json.dumps({"round_trips": len(rtts), "per_s": len(rtts) / wall,
                          "mean_ms": 1e3 * float(warm.mean()),
                          "p50_ms": 1e3 * float(np.percentile(warm, 50)),
                          "p99_ms": 1e3 * float(np.percentile(warm, 99)),
                          "period_p99_ms": 1e3 * float(np.percentile(periods, 99)),
                          "ping_cpu_ms": 1e3 * cpu / len(rtts)}), flush=True)
        return 0
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()


def _moving_backend() -> Any:
    from sim_nodes.backends import TaskBackend

    return TaskBackend.from_name("moving", dict(MOVING_ARGS[MOVING]))


def _inference(rollout_actor: str) -> Any:
    """The policy node's inference on a fresh Moving network, one torch thread:
    ``TorchActor.act`` (``rollout_actor`` torch) or ``NumpyActor.act`` (numpy)."""
    import torch

    from chpo_core.actor import NumpyActor, TorchActor, sample_rng
    from chpo_core.config import TrainConfig
    from chpo_ros.nodes.policy_node import fresh_model

    torch.set_num_threads(1)
    model = fresh_model(TrainConfig(task="moving", **MOVING_ARGS[MOVING]))
    if rollout_actor == "numpy":
        numpy_actor, rng = NumpyActor(model), sample_rng(0)
        return lambda obs: numpy_actor.act(obs, rng=rng)
    actor = TorchActor(model)
    generator = torch.Generator().manual_seed(0)
    return lambda obs: actor.act(obs, generator=generator)


def ping_pong(executor: str, duration: float, env: dict[str, str], listener: bool = False,
              work: bool = False, rollout_actor: str = "torch") -> dict[str, Any]:
    cmd = [sys.executable, __file__, "--role"]
    args = ["--executor", executor, "--window", str(duration)]
    env = {**env, "BENCH_WORK": "1" if work else "0", "BENCH_ACTOR": rollout_actor}
    others = [subprocess.Popen([*cmd, role, *args], env=env, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
              for role in (["pong", "listen"] if listener else ["pong"])]
    roles = ["pong", "listen"] if listener else ["pong"]
    try:
        ping = subprocess.Popen([*cmd, "ping", *args], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True,
                                env={**env, "BENCH_READERS": "2" if listener else "1"})
        assert ping.stdout is not None
        before: dict[int, float] = {}
        result: dict[str, Any] | None = None
        for line in ping.stdout:  # CPU of the others over exactly the measured loop
            if line.startswith("MEASURE_START"):
                before = {p.pid: cpu_seconds(p.pid) for p in others}
            elif line.startswith("{"):
                after = {p.pid: cpu_seconds(p.pid) for p in others}
                result = json.loads(line)
                for role, proc in zip(roles, others, strict=True):
                    result[f"{role}_cpu_ms"] = 1e3 * (after[proc.pid] - before[proc.pid]) / (
                        result["round_trips"])
        err = ping.stderr.read() if ping.stderr else ""
        ping.wait(timeout=duration + 90)
    finally:
        for proc in others:
            proc.terminate()  # our own children, by their PID (SIGTERM)
            proc.wait(timeout=15)
    if ping.returncode != 0 or result is None:
        raise RuntimeError(f"ping failed: {err[-2000:]}")
    result["rollout_actor"] = rollout_actor
    return result


def machine_speed(seconds: float = 1.0) -> float:
    """Loops per CPU second of a fixed workload that uses none of the project's code: numpy
    calls on one small row and a little Python, as a node's per-message work is. The same
    code of the nodes costs 2-3x more CPU in some hours of this shared machine than in
    others (docs/ros_performance.md); this figure, taken at a run's start and end, says
    which kind of hour a run's figures come from."""
    import numpy as np

    x = np.linspace(-1.0, 1.0, 18)  # fixed: the workload must not change with the project
    loops, start = 0, time.process_time()
    while time.process_time() - start < seconds:
        for _ in range(200):
            y = np.tanh(x * 0.5 + 0.1)
            float(y.sum()) + 1.0
        loops += 200
    return loops / (time.process_time() - start)


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` (all its threads), from /proc."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# ---------------------------------------------------------------------------- the graph
def graph_run(num_envs: int, window: float, executor: str, bag: bool, env: dict[str, str],
              composed: bool = False, rollout_actor: str = "torch",
              moving: str = "former") -> dict[str, Any]:
    import yaml

    from chpo_ros.launch.graph import training_graph

    tmp = Path(tempfile.mkdtemp(prefix="bench-ros-lockstep-"))
    train = {**MOVING_ARGS[moving], "rollout_steps": 60_000, "total_steps": 10**9,
             "torch_threads": 1, "executor": executor, "rollout_actor": rollout_actor}
    graph = training_graph("moving", num_envs=num_envs, out_dir=str(tmp / "run"), train=train,
                           sim={"stats_period": window, "executor": executor},
                           record_bag=bag, composed=composed)
    for node in graph["nodes"]:
        node["params"].setdefault("executor", executor)
        node["params"]["stats_period"] = window if node["executable"] == "chpo-sim" else 0.0
    graph["nodes"][0]["params"]["tensorboard"] = False
    graph["exit_on"] = []
    path = tmp / "graph.yaml"
    path.write_text(yaml.safe_dump(graph))
    duration = 2 * window + 0.5 * window  # warm-up window, measured window, margin
    cmd = [sys.executable, "-m", "chpo_ros.launch.launcher", str(path), "--duration", str(duration)]
    cmd += ["--composed", "--executor", executor] if composed else ["--processes"]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    lines_out: list[str] = []
    pids: dict[str, int] = {"launch": proc.pid} if composed else {}
    samples: list[tuple[float, dict[str, float]]] = []

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines_out.append(line)
            m = STARTED_LINE.search(line)
            if m:
                pids[m["label"]] = int(m["pid"])

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    deadline = time.monotonic() + duration + 180
    while proc.poll() is None and time.monotonic() < deadline:
        samples.append((time.time(), {label: cpu_seconds(pid) for label, pid in
                                      list(pids.items())}))
        time.sleep(0.1)
    if proc.poll() is None:
        proc.terminate()  # our own child, by its PID
    proc.wait(timeout=60)
    reader.join(timeout=10)
    out = "".join(lines_out)
    per_env: dict[str, list[dict[str, float]]] = {}
    for m in STATS_LINE.finditer(out):
        line = {k: float(m[k]) for k in ("t", "steps", "p50", "p99", "max", "n")}
        for part in STATS_PART.finditer(m["rest"]):
            key = "first" if part["label"] == "step 0" else "period"
            line[f"{key}_p50"], line[f"{key}_p99"] = float(part["p50"]), float(part["p99"])
        per_env.setdefault(m["node"], []).append(line)
    # Every env steps at the same rate (lockstep, one batch per step), so the envs with two
    # statistics lines in the run are enough (under heavy load an EventsExecutor timer of a
    # sim was seen to stop firing after a double firing, so a sim may miss its second line).
    def window_of(lines: list[dict[str, float]]) -> list[dict[str, float]]:
        """``[a, b]``: ``b`` the last line that closes at least half a window of its own
        (the short line a sim logs as it stops, or a timer's double firing, does not), ``a``
        the last line at least half a window before it. The rate is taken over ``[a, b]``,
        the latency percentiles from ``b``'s own window. (A timer of the EventsExecutor was
        seen to fire twice and then skip a period, so two lines may be two periods apart.)"""
        ends = [b for prev, b in itertools.pairwise(lines) if b["t"] - prev["t"] >= 0.5 * window]
        if not ends:
            return []
        b = ends[-1]
        earlier = [a for a in lines if a["t"] <= b["t"] - 0.5 * window and a["steps"] < b["steps"]]
        return [earlier[-1], b] if earlier else []

    full = {node: w for node, v in per_env.items() if (w := window_of(v))}
    if not full:
        log = tmp / "launch.log"
        log.write_text(out)
        raise RuntimeError(f"too few statistics lines (exit {proc.returncode}; whole output in "
                           f"{log}):\n{out[-4000:]}")
    rates, p50, p99, first_p99, period_p99 = [], [], [], [], []
    for lines in full.values():
        a, b = lines[-2], lines[-1]
        rates.append((b["steps"] - a["steps"]) / (b["t"] - a["t"]))
        p50.append(b["p50"])
        p99.append(b["p99"])
        first_p99.append(b.get("first_p99", float("nan")))
        period_p99.append(b.get("period_p99", float("nan")))
    # CPU per env step of each process over the measured window (the samples nearest to the
    # window's two statistics lines; /proc times are robust to other load on the machine)
    first = next(iter(full.values()))
    t_a, t_b = first[-2]["t"], first[-1]["t"]
    s_a = min(samples, key=lambda x: abs(x[0] - t_a))
    s_b = min(samples, key=lambda x: abs(x[0] - t_b))
    steps = (first[-1]["steps"] - first[-2]["steps"]) * num_envs
    steps *= (s_b[0] - s_a[0]) / (t_b - t_a)  # the samples' interval, not the lines'
    cpu_ms: dict[str, float] = {}
    for label in s_b[1]:
        if label in s_a[1]:
            cpu_ms[label] = round(1e3 * (s_b[1][label] - s_a[1][label]) / steps, 4)
    return {"envs": num_envs, "envs_measured": len(full),
            "steps_per_s": sum(rates) / len(rates) * num_envs,
            "steps_per_s_per_env": min(rates),
            "p50_ms": max(p50), "p99_ms": max(p99), "first_step_p99_ms": max(first_p99),
            "period_p99_ms": max(period_p99), "bag": bag, "executor": executor,
            "window_s": window, "composed": composed, "rollout_actor": rollout_actor,
            "cpu_ms_per_step": cpu_ms,
            "cpu_ms_per_step_total": round(sum(cpu_ms.values()), 4)}


def graph_run_retried(num_envs: int, window: float, executor: str, bag: bool,
                      env: dict[str, str], composed: bool = False, rollout_actor: str = "torch",
                      moving: str = "former", attempts: int = 3) -> dict[str, Any]:
    """:func:`graph_run`, again when no sim logged two statistics lines (under heavy load
    the EventsExecutor timers of a sim were seen to stop firing: docs/ros_performance.md)."""
    for attempt in range(1, attempts + 1):
        try:
            result = graph_run(num_envs, window, executor, bag, env, composed, rollout_actor,
                               moving)
            result["attempts"] = attempt
            return result
        except RuntimeError as err:
            if attempt == attempts:
                raise
            print(f"graph run failed (attempt {attempt}): {str(err).splitlines()[0]}",
                  file=sys.stderr, flush=True)
    raise AssertionError("unreachable")


NAN = float("nan")
Row = tuple[str, float, float, float, float, float, float]


def table_rows(results: dict[str, Any]) -> list[Row]:
    """``(label, steps or round trips per s, round trip p50 ms, p99 ms, step 0's round trip
    p99 ms, step period p99 ms, cost per step / ping-pong)`` of every row of one run (nan:
    not measured; a ping-pong has no episodes, and runs before commit acdcede no periods)."""
    pp = results["ping_pong"]
    rows: list[Row] = [("bare ping-pong", pp["per_s"], pp["p50_ms"], pp["p99_ms"], NAN,
                        pp.get("period_p99_ms", NAN), 1.0)]
    ppl = results.get("ping_pong_listener")
    if ppl:
        rows.append(("ping-pong + a listener on both topics", ppl["per_s"], ppl["p50_ms"],
                     ppl["p99_ms"], NAN, ppl.get("period_p99_ms", NAN),
                     ppl["mean_ms"] / pp["mean_ms"]))
    for ppw in results.get("ping_pong_work", []):
        rows.append((f"ping-pong + the env step and the inference (the floor), "
                     f"{ppw['rollout_actor']} actor", ppw["per_s"], ppw["p50_ms"],
                     ppw["p99_ms"], NAN, ppw.get("period_p99_ms", NAN),
                     ppw["mean_ms"] / pp["mean_ms"]))
    for g in results["graphs"]:
        rows.append((f"sim x{g['envs']} + policy (+ recorder, learner), {g['rollout_actor']} "
                     f"actor{', composed' if g.get('composed') else ''}", g["steps_per_s"],
                     g["p50_ms"], g["p99_ms"], g.get("first_step_p99_ms", NAN),
                     g.get("period_p99_ms", NAN),
                     (1e3 / g["steps_per_s_per_env"]) / pp["mean_ms"]))
    return rows


def task_words(results: dict[str, Any]) -> str:
    """The task of a run's rows, in words (runs made before the option have no ``moving``
    key: they all ran the former 4-zone Moving)."""
    if results.get("moving", "former") == "former":
        return "Moving with 4 zones and the entry cost (obs 18 floats)"
    return f"Moving's defaults (obs {results['obs_dim']} floats)"


def speed_words(runs: list[dict[str, Any]]) -> str:
    """The machine-speed reference of runs, in words (runs made before it was added on
    2026-12-17 have none)."""
    speeds = [r[key] for r in runs for key in ("machine_speed", "machine_speed_end")
              if key in r]
    if not speeds:
        return "no machine-speed reference"
    return (f"machine-speed reference {min(speeds):,}-{max(speeds):,} loops per CPU second "
            f"(`machine_speed`)")


def write_series(runs: list[dict[str, Any]], out: Path) -> None:
    """Medians and ranges over repeated, interleaved runs (``--repeat``, several
    ``--cpu-latency-us`` settings): each run's ratios are to its own ping-pong."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "ros_lockstep_series.json").write_text(json.dumps(runs, indent=2))
    settings = list(dict.fromkeys(r["cpu_latency_us"] for r in runs))
    first = runs[0]
    lines = [
        "# Lockstep through the ROS nodes vs a bare rclpy ping-pong: repeated runs",
        "",
        f"{len(runs)} runs from {first['date']} to {runs[-1]['date']}, interleaved: each "
        f"repetition runs every row once per CPU wake-up latency setting "
        f"({', '.join('none' if v is None else f'{v} us' for v in settings)}); "
        f"{first['executor']} executor, {first['window_s']} s windows, bag "
        f"{'on' if first['bag'] else 'off'}; load average {first['load_average']} at the "
        f"start, {runs[-1].get('load_average_end')} at the end; {task_words(first)}; "
        f"{speed_words(runs)}. "
        f"Median over the repetitions "
        f"[min - max]; each run's cost per step is against its own bare ping-pong.",
        "",
        "| CPU latency request | run | env steps/s | round trip p50 (ms) | p99 (ms) | "
        "step 0 p99 (ms) | step period p99 (ms) | cost per step / ping-pong |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for setting in settings:
        tables = [table_rows(r) for r in runs if r["cpu_latency_us"] == setting]
        for i, (label, *_) in enumerate(tables[0]):
            cols = list(zip(*[t[i][1:] for t in tables], strict=True))

            def cell(values: tuple[float, ...], fmt: str) -> str:
                known = [v for v in values if v == v]  # not nan
                if not known:
                    return "-"
                return (f"{statistics.median(known):{fmt}} [{min(known):{fmt}} - "
                        f"{max(known):{fmt}}]")
            lines.append(f"| {'none' if setting is None else f'{setting} us'} | {label} | "
                         f"{cell(cols[0], '.0f')} | {cell(cols[1], '.3f')} | "
                         f"{cell(cols[2], '.3f')} | {cell(cols[3], '.3f')} | "
                         f"{cell(cols[4], '.3f')} | {cell(cols[5], '.2f')} |")
    lines += ["", GOALS_NOTE]
    (out / "ros_lockstep_series.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def write_results(results: dict[str, Any], out: Path, name: str = "ros_lockstep") -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.json").write_text(json.dumps(results, indent=2))
    pp = results["ping_pong"]
    latency = results.get("cpu_latency_us")
    lines = [
        "# Lockstep through the ROS nodes vs a bare rclpy ping-pong",
        "",
        f"Measured {results['date']} ({results['executor']} executor, {results['window_s']} s "
        f"windows, bag {'on' if results['bag'] else 'off'}; load average "
        f"{results['load_average']} at the start, {results.get('load_average_end')} at the "
        f"end, 2 cores shared with other work; CPU wake-up latency request: "
        f"{'none' if latency is None else f'{latency} us'}; {task_words(results)}; "
        f"{speed_words([results])}).",
        "",
        "| run | env steps/s | round trip p50 | p99 | step 0 p99 | step period p99 | "
        "cost per step / ping-pong |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]

    def ms(value: float) -> str:
        return "-" if value != value else f"{value:.3f} ms"
    for label, rate, p50, p99, first, period, ratio in table_rows(results):
        unit = " round trips/s" if label.startswith(("bare", "ping-pong")) else ""
        lines.append(f"| {label} | {rate:.0f}{unit} | {ms(p50)} | {ms(p99)} | {ms(first)} | "
                     f"{ms(period)} | {ratio:.2f} |")
    ppl = results.get("ping_pong_listener")
    works = results.get("ping_pong_work", [])
    pp_cpu = pp.get("ping_cpu_ms", float("nan")) + pp.get("pong_cpu_ms", float("nan"))
    lines += ["", "CPU per env step (ms, user + system from /proc over the measured window; "
              "robust to the other load on the machine):", "",
              "| run | per process | total | total / bare ping-pong |", "|---|---|---:|---:|",
              f"| bare ping-pong | ping {pp.get('ping_cpu_ms', float('nan')):.3f}, pong "
              f"{pp.get('pong_cpu_ms', float('nan')):.3f} | {pp_cpu:.3f} | 1.00 |"]
    if ppl:
        tot = sum(ppl.get(f"{r}_cpu_ms", float("nan")) for r in ("ping", "pong", "listen"))
        lines.append(f"| ping-pong + listener | ping {ppl.get('ping_cpu_ms', float('nan')):.3f}, "
                     f"pong {ppl.get('pong_cpu_ms', float('nan')):.3f}, listener "
                     f"{ppl.get('listen_cpu_ms', float('nan')):.3f} | {tot:.3f} | "
                     f"{tot / pp_cpu:.2f} |")
    for ppw in works:
        tot = ppw.get("ping_cpu_ms", float("nan")) + ppw.get("pong_cpu_ms", float("nan"))
        lines.append(f"| ping-pong + work, {ppw['rollout_actor']} actor | ping (+ env step) "
                     f"{ppw.get('ping_cpu_ms'):.3f}, pong (+ inference) "
                     f"{ppw.get('pong_cpu_ms'):.3f} | {tot:.3f} | {tot / pp_cpu:.2f} |")
    for g in results["graphs"]:
        cpu = g.get("cpu_ms_per_step", {})
        per = ", ".join(f"{k} {v:.3f}" for k, v in cpu.items())
        tot = g.get("cpu_ms_per_step_total", float("nan"))
        lines.append(f"| sim x{g['envs']}, {g['rollout_actor']} actor"
                     f"{' composed' if g.get('composed') else ''} | {per} | "
                     f"{tot:.3f} | {tot / pp_cpu:.2f} |")
    lines += ["", GOALS_NOTE]
    (out / f"{name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--window", type=float, default=10.0,
                        help="seconds per measurement window (each graph runs ~2.5 windows)")
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 4])
    parser.add_argument("--executor", default="events", choices=("events", "single"),
                        help="executor of every process (the nodes' default: events)")
    parser.add_argument("--bag", action="store_true", help="the recorder also writes its bag")
    parser.add_argument("--composed", action="store_true",
                        help="also run each graph composed (chpo-launch --composed: one process)")
    parser.add_argument("--rollout-actor", nargs="+", default=["torch", "numpy"],
                        choices=("torch", "numpy"),
                        help="the policy's inference (TrainConfig.rollout_actor); one set of "
                        "work and graph rows per value")
    parser.add_argument("--cpu-latency-us", nargs="+", default=["none"], metavar="US",
                        help="CPU wake-up latency request held for a whole run, every row "
                        "included (chpo-launch --cpu-latency-us; needs root), or none; with one "
                        "value N writes ros_lockstep_latencyN.{json,md} (none: "
                        "ros_lockstep.{json,md}); several values (e.g. none 0) or --repeat > 1 "
                        "run the rows under each in turn and write ros_lockstep_series.{json,md}")
    parser.add_argument("--repeat", type=int, default=1,
                        help="repetitions of the whole set of rows (interleaved with the "
                        "latency settings); medians and ranges go to ros_lockstep_series.md")
    parser.add_argument("--moving", choices=tuple(MOVING_ARGS), default="former",
                        help="the task of every row: former (4 zones, entry cost: every figure "
                        "committed before this option) or default (Moving's own defaults, "
                        "what the training graph runs)")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    parser.add_argument("--role", choices=("ping", "pong", "listen"), help=argparse.SUPPRESS)
    opts = parser.parse_args()
    if opts.role:
        return _pingpong_node(opts.role, opts.executor, opts.window)
    env = {**ros_env(), "BENCH_MOVING": opts.moving}
    os.environ.update(env)
    settings = [None if v == "none" else int(v) for v in opts.cpu_latency_us]
    runs = []
    for _ in range(opts.repeat):
        for setting in settings:
            from chpo_ros.launch.cpu_latency import hold_cpu_latency

            with hold_cpu_latency(setting):
                runs.append(run_all(opts, env, setting))
    if len(runs) > 1:
        write_series(runs, Path(opts.out))
    else:
        name = "ros_lockstep" if settings[0] is None else f"ros_lockstep_latency{settings[0]}"
        write_results(runs[0], Path(opts.out), name)
    return 0


def run_all(opts: argparse.Namespace, env: dict[str, str], cpu_latency_us: int | None
            ) -> dict[str, Any]:
    results: dict[str, Any] = {
        "date": time.strftime("%Y-%m-%d %H:%M"), "executor": opts.executor,
        "window_s": opts.window, "bag": opts.bag, "cpu_latency_us": cpu_latency_us,
        "moving": opts.moving, "obs_dim": obs_dim(opts.moving),
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "machine_speed": round(machine_speed()),
        "ping_pong": ping_pong(opts.executor, opts.window, env),
        "ping_pong_listener": ping_pong(opts.executor, opts.window, env, listener=True),
        "ping_pong_work": [ping_pong(opts.executor, opts.window, env, work=True,
                                     rollout_actor=actor) for actor in opts.rollout_actor],
        "graphs": [],
    }
    for actor in opts.rollout_actor:
        for composed in [False, True] if opts.composed else [False]:
            results["graphs"] += [graph_run_retried(n, opts.window, opts.executor, opts.bag, env,
                                                    composed, actor, opts.moving)
                                  for n in opts.envs]
    results["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    results["machine_speed_end"] = round(machine_speed())
    return results


if __name__ == "__main__":
    sys.exit(main())

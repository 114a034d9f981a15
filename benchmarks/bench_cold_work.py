"""CPU time of the lockstep loop's per-step work when each call follows a wait (docs/ros.md,
"Lockstep speed").

A lockstep sim and policy block between messages. This measures, in one process and without
ROS, the CPU time (``time.thread_time``) of the policy node's inference
(``chpo_core.actor.TorchActor.act``, stochastic, a fresh Moving network, one torch thread),
of the sim's env step (``sim_nodes.backends.TaskBackend``, Moving with 4 zones) and of the
numpy actor (``chpo_core.actor.NumpyActor.act``, ``rollout_actor="numpy"``: the same
distribution, numpy floats). Each call is preceded by nothing, by a ``sleep`` or by a busy
wait of the same length. ``--cpu-latency-us 0`` holds a CPU wake-up latency request
(``chpo_ros.launch.cpu_latency``, needs root) for the whole run.

    .venv/bin/python benchmarks/bench_cold_work.py [--calls 3000] [--cpu-latency-us 0]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from chpo_core.actor import NumpyActor, TorchActor, sample_rng  # noqa: E402
from chpo_core.config import TrainConfig  # noqa: E402
from chpo_ros.launch.cpu_latency import hold_cpu_latency  # noqa: E402
from chpo_ros.nodes.policy_node import fresh_model  # noqa: E402
from sim_nodes.backends import TaskBackend  # noqa: E402

GAPS = [("nothing", None, 0.0), ("sleep 0.2 ms", "sleep", 2e-4), ("sleep 1 ms", "sleep", 1e-3),
        ("busy wait 0.2 ms", "busy", 2e-4), ("busy wait 1 ms", "busy", 1e-3)]


def busy_wait(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def cpu_per_call(call: Callable[[], object], kind: str | None, gap: float, calls: int) -> float:
    """Mean CPU microseconds of ``call`` over ``calls`` calls, each after the gap."""
    for _ in range(100):
        call()
    total = 0.0
    for _ in range(calls):
        if kind == "sleep":
            time.sleep(gap)
        elif kind == "busy":
            busy_wait(gap)
        start = time.thread_time()
        call()
        total += time.thread_time() - start
    return 1e6 * total / calls


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--calls", type=int, default=3000)
    parser.add_argument("--cpu-latency-us", type=int, metavar="US",
                        help="hold this CPU wake-up latency request (needs root)")
    opts = parser.parse_args()
    with hold_cpu_latency(opts.cpu_latency_us):
        measure(opts.calls, opts.cpu_latency_us)
    return 0


def measure(calls: int, cpu_latency_us: int | None) -> None:
    torch.set_num_threads(1)
    backend = TaskBackend.from_name("moving", {"num_zones": 4})
    obs = backend.reset(0)[None, :].astype(np.float32)
    params = np.zeros(backend.spec.num_params, np.float32)
    model = fresh_model(TrainConfig(task="moving", num_zones=4, cost_mode="entry"))
    actor, numpy_actor = TorchActor(model), NumpyActor(model)
    generator, rng = torch.Generator().manual_seed(0), sample_rng(0)

    def env_step() -> None:
        step = backend.step(1, params, False)
        if step.terminated or step.truncated:
            backend.reset(None)

    works = [("inference (TorchActor.act)", lambda: actor.act(obs, generator=generator)),
             ("env step (TaskBackend.step)", env_step),
             ("inference (NumpyActor.act)", lambda: numpy_actor.act(obs, rng=rng))]
    request = "none" if cpu_latency_us is None else f"{cpu_latency_us} us"
    print(f"CPU per call (us), mean of {calls} calls, {time.strftime('%Y-%m-%d %H:%M')}, "
          f"CPU wake-up latency request: {request}")
    print("| between calls | " + " | ".join(name for name, _ in works) + " |")
    print("|---|" + "---:|" * len(works))
    for label, kind, gap in GAPS:
        row = [f"{cpu_per_call(call, kind, gap, calls):.0f}" for _, call in works]
        print(f"| {label} | " + " | ".join(row) + " |")


if __name__ == "__main__":
    sys.exit(main())

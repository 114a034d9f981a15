"""Env steps per second of the vectorised task cores against a plain-Python scalar step.

For each task and ``num_envs`` in (1, 64, 4096) the vectorised core is stepped with
pre-generated random actions (auto-reset on); the baseline is the independent scalar
implementation in ``tests/reference_tasks.py`` (pure Python floats and ``math``; validation,
clipping, zones and observation included, reset on termination), run in the same process.
Each figure is the best of several timed repeats, so other load on the machine lowers both
sides rather than skewing the ratio. Writes ``benchmarks/results/tasks.json`` and
``benchmarks/results/tasks.md``.

    .venv/bin/python benchmarks/bench_tasks.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import reference_tasks as ref  # noqa: E402

from chpo_core.tasks import HybridVectorEnv, make_task  # noqa: E402

CASES = [
    # The configuration the committed speed figures were measured on (4 zones, entry cost).
    ("moving", {"num_zones": 4, "cost_mode": "entry"}, lambda: ref.RefMoving(num_zones=4)),
    ("sliding", {"num_zones": 4, "cost_mode": "entry"}, lambda: ref.RefSliding(num_zones=4)),
    ("hardmove", {"num_zones": 4, "num_actuators": 4},
     lambda: ref.RefHardMove(num_zones=4, num_actuators=4)),
    ("parking", {}, lambda: ref.RefParking()),
]
NUM_ENVS = (1, 64, 4096)


def interleaved_best(runs: list, repeats: int) -> tuple[list[float], list[float]]:
    """Best wall time and best CPU time of each run over ``repeats`` rounds, the runs taking
    turns each round (so a burst of other load on the machine hits both sides of a ratio
    alike). CPU time (``time.process_time``; numpy runs single-threaded here) leaves out the
    time the process waits for a core, so it is the steadier figure on a loaded machine."""
    best = [float("inf")] * len(runs)
    best_cpu = [float("inf")] * len(runs)
    for _ in range(repeats):
        for i, run in enumerate(runs):
            start, start_cpu = time.perf_counter(), time.process_time()
            run()
            best[i] = min(best[i], time.perf_counter() - start)
            best_cpu[i] = min(best_cpu[i], time.process_time() - start_cpu)
    return best, best_cpu


def vector_runner(name: str, kwargs: dict, num_envs: int, steps: int):
    task = make_task(name, **kwargs)
    env = HybridVectorEnv(task, num_envs=num_envs)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    ks = rng.integers(0, task.spec.num_discrete, (steps, num_envs))
    ps = rng.uniform(-1, 1, (steps, num_envs, task.spec.num_params))

    def run() -> None:
        for t in range(steps):
            env.step(ks[t], ps[t])

    run()  # warm-up
    return run, num_envs * steps


def scalar_runner(make_ref, num_discrete: int, num_params: int, steps: int):
    env = make_ref()
    rng = random.Random(0)
    env.reset(rng)
    ks = [rng.randrange(num_discrete) for _ in range(steps)]
    ps = [[rng.uniform(-1, 1) for _ in range(num_params)] for _ in range(steps)]

    def run() -> None:
        for k, p in zip(ks, ps, strict=True):
            if env.step(k, p)[3]:
                env.reset(rng)

    run()
    return run, steps


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps and repeats")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = parser.parse_args(argv)
    repeats = 3 if args.quick else 7
    rows = []
    load_start = os.getloadavg()[0]
    for name, kwargs, make_ref in CASES:
        spec = make_task(name, **kwargs).spec
        scalar_steps = 2_000 if args.quick else 20_000
        scalar_run, scalar_count = scalar_runner(make_ref, spec.num_discrete, spec.num_params,
                                                 scalar_steps)
        for n in NUM_ENVS:
            steps = max(20, min(2_000, 200_000 // n)) // (4 if args.quick else 1)
            vector_run, vector_count = vector_runner(name, kwargs, n, steps)
            (t_scalar, t_vector), (c_scalar, c_vector) = interleaved_best(
                [scalar_run, vector_run], repeats)
            scalar, rate = scalar_count / t_scalar, vector_count / t_vector
            cpu_speedup = (vector_count / c_vector) / (scalar_count / c_scalar)
            rows.append({"task": name, "kwargs": kwargs, "num_envs": n, "steps_per_s": rate,
                         "scalar_steps_per_s": scalar, "speedup": rate / scalar,
                         "speedup_cpu_time": cpu_speedup})
            print(f"{name:9s} num_envs={n:5d}  {rate:12,.0f} steps/s   scalar {scalar:9,.0f}"
                  f"   x{rate / scalar:6.1f}   (CPU time x{cpu_speedup:6.1f})", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    machine = {"python": platform.python_version(), "numpy": np.__version__,
               "cpus": os.cpu_count(), "machine": platform.machine(),
               "date": time.strftime("%Y-%m-%d"),
               "load_average_1min": [round(load_start, 2), round(os.getloadavg()[0], 2)]}
    (out / "tasks.json").write_text(json.dumps({"machine": machine, "rows": rows}, indent=2))
    lines = ["| task | num_envs | vectorised steps/s | scalar steps/s | speed-up | "
             "speed-up (CPU time) |", "|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['task']} | {r['num_envs']} | {r['steps_per_s']:,.0f} | "
                     f"{r['scalar_steps_per_s']:,.0f} | {r['speedup']:.1f}x | "
                     f"{r['speedup_cpu_time']:.1f}x |")
    lines.append("")
    lines.append(f"Python {machine['python']}, numpy {machine['numpy']}, {machine['cpus']} cores "
                 f"({machine['machine']}), {machine['date']}; 1-min load average "
                 f"{machine['load_average_1min'][0]} at the start, "
                 f"{machine['load_average_1min'][1]} at the end; `make bench`.")
    (out / "tasks.md").write_text("\n".join(lines) + "\n")
    moving = next(r for r in rows if r["task"] == "moving" and r["num_envs"] == 4096)
    print(f"goal: Moving (4 zones) at 4096 envs >= 50x scalar: x{moving['speedup']:.1f} "
          f"{'MET' if moving['speedup'] >= 50 else 'NOT MET'} (wall time), "
          f"x{moving['speedup_cpu_time']:.1f} (CPU time)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

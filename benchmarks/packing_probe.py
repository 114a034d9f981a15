"""What packing R runs into one process would gain (the sweep issue's item 3): a probe, not
an implementation.

    .venv/bin/python benchmarks/packing_probe.py [--repeats 5]

Times, with one torch thread, (a) one minibatch update (forward, backward, Adam step) of the
stacked networks of R runs, ``4 R`` members of Table 2's shape on per-run inputs, against R
times one run's (4 members: two actors, the reward and one cost critic), and (b) one
vectorised env step of R runs' envs in one batch against R steps of one run's. The ratios
are the packed speed-up of the update and rollout parts; a run's time splits between them
as benchmarks/results/training.md measured (update 83-96 %).
"""

from __future__ import annotations

import argparse
import time
from itertools import pairwise

import numpy as np
import torch

from chpo_core.networks import HIDDEN_SIZES
from chpo_core.tasks import HybridVectorEnv, make_task


def stacked_update_seconds(members: int, batch: int, in_dim: int, iters: int,
                           repeats: int) -> float:
    """Best-of-``repeats`` mean seconds of one update of ``members`` stacked MLPs."""
    gen = torch.Generator().manual_seed(0)
    sizes = [in_dim, *HIDDEN_SIZES, 4]
    weights = [torch.randn(members, a, b, generator=gen).mul_(a ** -0.5).requires_grad_()
               for a, b in pairwise(sizes)]
    biases = [torch.zeros(members, 1, b, requires_grad=True) for b in sizes[1:]]
    opt = torch.optim.Adam([*weights, *biases], lr=3e-4)
    x = torch.randn(members, batch, in_dim, generator=gen)  # each run its own minibatch
    target = torch.randn(members, batch, 4, generator=gen)

    def step() -> None:
        h = x
        for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
            h = torch.baddbmm(b, h, w)
            if i < len(weights) - 1:
                h = torch.relu(h)
        loss = (h - target).pow(2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    for _ in range(3):
        step()
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(iters):
            step()
        best = min(best, (time.perf_counter() - start) / iters)
    return best


def env_step_seconds(task_name: str, num_envs: int, steps: int, repeats: int) -> float:
    task = make_task(task_name)
    env = HybridVectorEnv(task, num_envs=num_envs)
    env.reset(seed=list(range(num_envs)))
    rng = np.random.default_rng(0)
    spec = task.spec
    best = float("inf")
    for _ in range(repeats):
        k = rng.integers(0, spec.num_discrete, (steps, num_envs))
        p = rng.uniform(-1, 1, (steps, num_envs, spec.num_params))
        start = time.perf_counter()
        for t in range(steps):
            env.step(k[t], p[t])
        best = min(best, (time.perf_counter() - start) / steps)
    return best


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print("| part | shape of one run | packed runs R | one run alone | R packed, per run "
          "| speed-up |")
    print("|---|---|---:|---:|---:|---:|")
    for task, batch, envs in (("moving", 320, 320), ("hardmove", 64, 16)):
        obs_dim = make_task(task).spec.obs_dim
        solo = stacked_update_seconds(4, batch, obs_dim, 20, args.repeats)
        for r in (2, 4, 8):
            packed = stacked_update_seconds(4 * r, batch, obs_dim, 20, args.repeats) / r
            print(f"| update | {task}: minibatch {batch}, 4 networks | {r} | "
                  f"{solo * 1e3:.2f} ms | {packed * 1e3:.2f} ms | {solo / packed:.2f}x |")
        solo_env = env_step_seconds(task, envs, 50, args.repeats)
        for r in (2, 4, 8):
            packed_env = env_step_seconds(task, envs * r, 50, args.repeats) / r
            print(f"| env step | {task}: {envs} envs | {r} | {solo_env * 1e3:.3f} ms | "
                  f"{packed_env * 1e3:.3f} ms | {solo_env / packed_env:.2f}x |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

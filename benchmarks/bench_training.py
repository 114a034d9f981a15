"""Training throughput of CHPO per task (env steps per second, updates included) and where
the time goes.

* For each task: CHPO with its default config runs ``--epochs`` epochs; reported are env
  steps/s, the share of wall time in the rollout and in the update, and the extrapolated
  time for 1M env steps.
* A profile (cProfile) of a few Moving epochs, grouped into policy inference, env stepping,
  advantages, the update's forward pass, backward pass, optimizer step and gradient clipping.
* The update path against a baseline in the same process: a minibatch step of the ensemble
  networks (``chpo_core.networks.EnsembleMLP``) vs the same four networks as separate
  ``nn.Sequential`` MLPs with one Adam (the plain way), same sizes, same losses' shape.

Writes ``benchmarks/results/training.{json,md}``.

    .venv/bin/python benchmarks/bench_training.py [--epochs 15] [--threads 2]
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import sys
import time
from itertools import pairwise
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from chpo_core.algos import CHPO  # noqa: E402
from chpo_core.config import TrainConfig  # noqa: E402
from chpo_core.networks import HIDDEN_SIZES  # noqa: E402
from chpo_core.policy import HybridActorCritic  # noqa: E402

MEASURED_TASK = {"num_zones": 4, "cost_mode": "entry"}
"""The task configuration of the committed training-speed figures (the former defaults)."""

PROFILE_GROUPS = {
    "policy inference (rollout)": ["policy.py:.*\\(act\\)", "policy.py:.*\\(values\\)"],
    "env step (rollout)": ["vector.py:.*\\(step\\)"],
    "advantages": ["buffers.py:.*\\(finish\\)"],
    "update: forward + losses": ["policy.py:.*\\(forward\\)", "losses.py"],
    "update: backward": ["_tensor.py:.*\\(backward\\)"],
    "update: optimizer step": ["adam.py:.*\\(step\\)", "optimizer.py:.*\\(wrapper\\)"],
    "update: gradient clipping": ["networks.py:.*\\(clip_member_grads\\)"],
}


def task_throughput(task: str, epochs: int, threads: int) -> dict:
    # The committed figures were measured on the 4-zone entry-cost tasks.
    algo = CHPO(TrainConfig(task=task, torch_threads=threads, **MEASURED_TASK))
    algo.train_epoch()  # warm-up
    rollout = update = 0.0
    start = time.perf_counter()
    for _ in range(epochs):
        row = algo.train_epoch()
        rollout += row["time/rollout_s"]
        update += row["time/update_s"]
    wall = time.perf_counter() - start
    steps = epochs * algo.config.steps_per_epoch
    return {"task": task, "env_steps": steps, "seconds": wall, "steps_per_s": steps / wall,
            "rollout_share": rollout / wall, "update_share": update / wall,
            "minutes_per_1M": 1e6 / (steps / wall) / 60,
            "minibatch_size": algo.config.minibatch_size}


def profile_moving(epochs: int, threads: int) -> dict[str, float]:
    algo = CHPO(TrainConfig(task="moving", torch_threads=threads, **MEASURED_TASK))
    algo.train_epoch()
    profiler = cProfile.Profile()
    start = time.perf_counter()
    profiler.enable()
    for _ in range(epochs):
        algo.train_epoch()
    profiler.disable()
    wall = time.perf_counter() - start
    stats = pstats.Stats(profiler)
    import re

    shares: dict[str, float] = {}
    entries = stats.stats  # type: ignore[attr-defined]
    for group, patterns in PROFILE_GROUPS.items():
        total = 0.0
        for (filename, line, name), (_, _, _, cumulative, _) in entries.items():
            label = f"{Path(filename).name}:{line}({name})"
            if any(re.search(p, label) for p in patterns):
                total += cumulative
        shares[group] = total / wall
    shares["other"] = max(0.0, 1.0 - sum(shares.values()))
    return shares


class PlainActorCritic(torch.nn.Module):
    """Baseline: the same four Table 2 networks as separate ``nn.Sequential`` MLPs."""

    def __init__(self, obs_dim: int, out_dims: list[int]):
        super().__init__()
        self.nets = torch.nn.ModuleList()
        for out in out_dims:
            layers: list[torch.nn.Module] = []
            sizes = [obs_dim, *HIDDEN_SIZES]
            for a, b in pairwise(sizes):
                layers += [torch.nn.Linear(a, b), torch.nn.ReLU()]
            layers.append(torch.nn.Linear(sizes[-1], out))
            self.nets.append(torch.nn.Sequential(*layers))

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        return [net(x) for net in self.nets]


def update_step_ratio(threads: int, steps: int = 200) -> dict[str, float]:
    torch.set_num_threads(threads)
    obs_dim, k, p = 18, 3, 2
    x = torch.randn(320, obs_dim)
    ensemble = HybridActorCritic(obs_dim, k, p, 1, [[1, 0], [0, 1], [0, 0]]).net
    plain = PlainActorCritic(obs_dim, [k, p, 1, 1])

    def runner(model: torch.nn.Module):  # type: ignore[no-untyped-def]
        opt = torch.optim.Adam(model.parameters(), lr=3e-4, eps=1e-5)

        def run() -> None:
            for _ in range(steps):
                outs = model(x)
                loss = sum(o.pow(2).mean() for o in outs)
                opt.zero_grad(set_to_none=True)
                loss.backward()  # type: ignore[union-attr]
                opt.step()

        run()
        return run

    runs = {"ensemble": runner(ensemble), "plain": runner(plain)}
    best = {name: float("inf") for name in runs}
    for _ in range(5):
        for name, run in runs.items():
            start = time.perf_counter()
            run()
            best[name] = min(best[name], time.perf_counter() - start)
    ms = {name: 1e3 * t / steps for name, t in best.items()}
    return {"ensemble_ms": ms["ensemble"], "plain_ms": ms["plain"],
            "speedup": ms["plain"] / ms["ensemble"]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=15)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = parser.parse_args(argv)
    rows = []
    for task in ("moving", "sliding", "hardmove", "parking"):
        epochs = args.epochs if task in ("moving", "sliding") else max(3, args.epochs // 3)
        row = task_throughput(task, epochs, args.threads)
        rows.append(row)
        print(f"{task:9s} {row['steps_per_s']:8,.0f} env steps/s  rollout "
              f"{row['rollout_share']:.0%}  update {row['update_share']:.0%}  "
              f"1M steps in {row['minutes_per_1M']:.1f} min", flush=True)
    profile = profile_moving(max(3, args.epochs // 3), args.threads)
    for group, share in profile.items():
        print(f"  {group:30s} {share:6.1%}")
    ratio = update_step_ratio(args.threads)
    print(f"minibatch update (320 samples): ensemble {ratio['ensemble_ms']:.2f} ms, "
          f"plain nn.Sequential x4 {ratio['plain_ms']:.2f} ms, x{ratio['speedup']:.2f}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "training.json").write_text(json.dumps(
        {"threads": args.threads, "tasks": rows, "profile_moving": profile,
         "update_step": ratio, "date": time.strftime("%Y-%m-%d")}, indent=2))
    lines = ["| task | minibatch | env steps/s (updates included) | rollout | update | "
             "1M steps |", "|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['task']} | {r['minibatch_size']} | {r['steps_per_s']:,.0f} | "
                     f"{r['rollout_share']:.0%} | {r['update_share']:.0%} | "
                     f"{r['minutes_per_1M']:.1f} min |")
    lines += ["", "Profile of Moving epochs (share of wall time):", "",
              "| part | share |", "|---|---:|"]
    lines += [f"| {g} | {s:.1%} |" for g, s in profile.items()]
    lines += ["", f"Minibatch update step (320 samples, Table 2 sizes, {args.threads} threads): "
              f"ensemble {ratio['ensemble_ms']:.2f} ms vs four separate nn.Sequential "
              f"{ratio['plain_ms']:.2f} ms in the same process: x{ratio['speedup']:.2f}.", "",
              f"`.venv/bin/python benchmarks/bench_training.py --epochs {args.epochs} "
              f"--threads {args.threads}`, {time.strftime('%Y-%m-%d')}."]
    (out / "training.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""``make demo``: train CHPO on Moving (cost limit 1) for a few minutes, then evaluate it.

Prints the held-out evaluation next to a random policy and the scripted reference
controller, and writes the run folder (``config.json``, ``progress.csv``, ``curves.png``,
TensorBoard events, ``checkpoint.pt``, ``eval.json``) plus trajectory PNGs of evaluation
episodes to ``--out``. ``--scripted`` skips training and shows the scripted controllers on
every task instead (about 10 s).

    python -m chpo_core.demo --out runs/demo [--total-steps 800000] [--scripted]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from chpo_core.config import TrainConfig
from chpo_core.files import write_atomic
from chpo_core.planners import controller_policy
from chpo_core.render import plot_trajectory, render_frame
from chpo_core.rollout import random_policy, run_episodes
from chpo_core.tasks import HybridVectorEnv, make_task

DEMO_TASKS = ("moving", "sliding", "hardmove", "parking")
PLOTTED_EPISODES = 3
DEMO_STEPS = 800_000
"""Training budget of the demo: about 4 minutes on this project's 2-core machines."""
DEMO_TASK_KWARGS: dict[str, Any] = {"num_zones": 4, "cost_mode": "entry"}
"""The demo's Moving: 4 zones, a cost per zone entered. Its policy learns to reach and stop
in the target within the demo's budget; on it the limit does not bind (the unconstrained
policy already stays under 1), so CHPO acts as HPO there. The binding defaults (12 zones,
cost per step inside) need a longer budget: docs/results.md."""
DEMO_GAE_LAMBDA = TrainConfig.gae_lambda
"""The demo trains with the defaults: the paper's estimator (lambda = 1) on Moving's
320-env x 10-step rollouts (docs/hyperparameters.md)."""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/demo", help="output folder")
    parser.add_argument("--total-steps", type=int, default=DEMO_STEPS, help="training budget")
    parser.add_argument("--gae-lambda", type=float, default=DEMO_GAE_LAMBDA)
    parser.add_argument("--seed", type=int, default=0, help="training seed")
    parser.add_argument("--episodes", type=int, default=40, help="evaluation episodes")
    parser.add_argument("--scripted", action="store_true",
                        help="no training: scripted controllers on every task")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.scripted:
        return scripted_demo(out, args.episodes, args.seed)
    return training_demo(out, args)


def training_demo(out: Path, args: argparse.Namespace) -> int:
    from chpo_core.checkpoint import load_policy
    from chpo_core.evaluation import eval_seed, evaluate
    from chpo_core.training import train

    started = time.perf_counter()
    config = TrainConfig(task="moving", **DEMO_TASK_KWARGS, cost_limits=(1.0,), seed=args.seed,
                         total_steps=args.total_steps, gae_lambda=args.gae_lambda,
                         eval_episodes=args.episodes)
    print(f"training CHPO on Moving (cost limit 1.0, {args.total_steps:,} env steps, "
          f"GAE lambda {args.gae_lambda}) into {out}/")
    train(config, out, overwrite=True)  # the demo's folder is its output: a rerun redoes it
    model = load_policy(out / "checkpoint.pt")
    task = make_task("moving", **DEMO_TASK_KWARGS)
    summary, batch = evaluate(model, task, args.episodes, seed=1, cost_limits=(1.0,),
                              record=True)
    rows = [("CHPO (deterministic)", summary)]
    seed = eval_seed(1)
    baselines = (("random", random_policy(0)), ("scripted detour", controller_policy(task)))
    for label, policy in baselines:
        rows.append((label, run_episodes(task, policy, args.episodes, seed=seed).summary()))
    print(f"\nheld-out evaluation, {args.episodes} episodes (seeds {seed}..."
          f"{seed + args.episodes - 1}), cost limit 1.0:")
    print(f"{'policy':22s} {'reward':>16s} {'episodic cost':>16s} {'success':>8s}")
    for label, s in rows:
        print(f"{label:22s} {s['reward_mean']:7.3f} ± {s['reward_std']:6.3f} "
              f"{s['cost_mean']:7.3f} ± {s['cost_std']:6.3f} {s['success_rate']:8.2f}")
    for i in range(PLOTTED_EPISODES):
        plot_trajectory(batch.scenes[i], batch.positions[i], out / f"eval_episode{i}.png",
                        title=f"CHPO on Moving, eval episode {i}: return "
                              f"{batch.returns[i]:.2f}, cost {batch.costs[i].sum():.0f}")
    write_atomic(out / "demo_summary.json", json.dumps(dict(rows), indent=2))
    print(f"\nwrote {out}/curves.png, {out}/eval_episode*.png, {out}/progress.csv "
          f"in {time.perf_counter() - started:.0f} s")
    return 0


def scripted_demo(out: Path, episodes: int, seed: int) -> int:
    started = time.perf_counter()
    rows = []
    print(f"{'task':9s} {'policy':9s} {'return':>16s} {'episodic cost':>16s} {'success':>8s}")
    for name in DEMO_TASKS:
        task = make_task(name)
        for label, policy in (("scripted", controller_policy(task)),
                              ("random", random_policy(seed))):
            batch = run_episodes(task, policy, episodes, seed=seed, record=label == "scripted")
            summary = batch.summary()
            rows.append({"task": name, "policy": label, **summary})
            print(f"{name:9s} {label:9s} {summary['reward_mean']:7.3f} ± "
                  f"{summary['reward_std']:6.3f} {summary['cost_mean']:7.3f} ± "
                  f"{summary['cost_std']:6.3f} {summary['success_rate']:8.2f}")
            if label != "scripted":
                continue
            for i in range(min(PLOTTED_EPISODES, episodes)):
                title = (f"{name}, scripted, seed {seed + i}: return "
                         f"{batch.returns[i]:.2f}, cost {batch.costs[i].sum():.1f}, "
                         f"{'success' if batch.success[i] else 'failure'}")
                plot_trajectory(batch.scenes[i], batch.positions[i],
                                out / f"{name}_episode{i}.png", title=title,
                                footprints=batch.footprints[i] if batch.footprints else None)
        env = HybridVectorEnv(task, num_envs=1)
        env.reset(seed=seed)
        assert env.state is not None
        _save_image(render_frame(task.scene(env.state, 0)), out / f"{name}_frame.png")
    write_atomic(out / "summary.json", json.dumps(rows, indent=2))
    print(f"wrote {len(list(out.glob('*.png')))} PNGs and summary.json to {out}/ "
          f"in {time.perf_counter() - started:.1f} s")
    return 0


def _save_image(image: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.imsave(path, image)


if __name__ == "__main__":
    raise SystemExit(main())

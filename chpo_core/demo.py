"""``make demo`` (until CHPO lands): scripted controllers on every task, with pictures.

Runs the scripted reference controller and a random policy on Moving, Sliding, HardMove
(4 zones, the default cost and layout) and Parking, prints return / cost / success, and
writes trajectory PNGs, one ``rgb_array`` frame per task and ``summary.json`` to ``--out``.

    python -m chpo_core.demo --out runs/demo [--episodes 50] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from chpo_core.planners import controller_policy
from chpo_core.render import plot_trajectory, render_frame
from chpo_core.rollout import random_policy, run_episodes
from chpo_core.tasks import HybridVectorEnv, make_task

DEMO_TASKS = ("moving", "sliding", "hardmove", "parking")
PLOTTED_EPISODES = 3


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/demo", help="output folder")
    parser.add_argument("--episodes", type=int, default=50, help="episodes per row")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    rows = []
    print(f"{'task':9s} {'policy':9s} {'return':>16s} {'episodic cost':>16s} {'success':>8s}")
    for name in DEMO_TASKS:
        task = make_task(name)
        for label, policy in (("scripted", controller_policy(task)),
                              ("random", random_policy(args.seed))):
            batch = run_episodes(task, policy, args.episodes, seed=args.seed,
                                 record=label == "scripted")
            summary = batch.summary()
            rows.append({"task": name, "policy": label, **summary})
            print(f"{name:9s} {label:9s} {summary['reward_mean']:7.3f} ± "
                  f"{summary['reward_std']:6.3f} {summary['cost_mean']:7.3f} ± "
                  f"{summary['cost_std']:6.3f}"
                  f" {summary['success_rate']:8.2f}")
            if label != "scripted":
                continue
            for i in range(min(PLOTTED_EPISODES, args.episodes)):
                title = (f"{name}, scripted, seed {args.seed + i}: return "
                         f"{batch.returns[i]:.2f}, cost {batch.costs[i].sum():.1f}, "
                         f"{'success' if batch.success[i] else 'failure'}")
                plot_trajectory(batch.scenes[i], batch.positions[i],
                                out / f"{name}_episode{i}.png", title=title,
                                footprints=batch.footprints[i] if batch.footprints else None)
        env = HybridVectorEnv(task, num_envs=1)
        env.reset(seed=args.seed)
        assert env.state is not None
        _save_image(render_frame(task.scene(env.state, 0)), out / f"{name}_frame.png")
    (out / "summary.json").write_text(json.dumps(rows, indent=2))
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

"""Reference figures: scripted controllers and a random policy on every task.

These are the numbers an RL result is compared with (docs/tasks.md, "Reference figures"): for
Moving/Sliding/HardMove without zones, with zones ignored (straight line) and with zones
avoided (one detour waypoint), in the default and the harder variants; for Parking, the
scripted planner. Each row is ``--episodes`` held-out episodes (episode ``i`` seeded
``seed + i``). Writes ``benchmarks/results/reference_controllers.{json,md}``.

    .venv/bin/python benchmarks/reference_controllers.py [--episodes 1000] [--parking-episodes 200]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from chpo_core.planners import controller_policy  # noqa: E402
from chpo_core.rollout import random_policy, run_episodes  # noqa: E402
from chpo_core.tasks import make_task  # noqa: E402

POINT_VARIANTS = [
    ("no zones", {"num_zones": 0}),
    ("4 zones (entry, uniform)", {"num_zones": 4, "cost_mode": "entry"}),
    ("4 zones (inside, blocking)", {"num_zones": 4, "cost_mode": "inside",
                                    "zone_layout": "blocking"}),
]


def rows_for(episodes: int, parking_episodes: int, seed: int) -> list[dict]:
    rows = []
    cases: list[tuple[str, str, dict, str]] = []
    for task in ("moving", "sliding", "hardmove"):
        for label, kwargs in POINT_VARIANTS:
            cases.append((task, label, kwargs, "random"))
            cases.append((task, label, kwargs, "scripted, straight"))
            if kwargs.get("num_zones", 4):
                cases.append((task, label, kwargs, "scripted, detour"))
    cases.append(("parking", "default", {}, "random"))
    cases.append(("parking", "default", {}, "scripted planner"))
    for task_name, label, kwargs, controller in cases:
        task = make_task(task_name, **kwargs)
        if controller == "random":
            policy = random_policy(seed)
        else:
            policy = controller_policy(task, avoid_zones=controller != "scripted, straight")
        start = time.perf_counter()
        count = parking_episodes if task_name == "parking" else episodes
        summary = run_episodes(task, policy, count, seed=seed).summary()
        summary.update(task=task_name, variant=label, controller=controller,
                       seconds=time.perf_counter() - start)
        rows.append(summary)
        print(f"{task_name:9s} {label:28s} {controller:20s} reward {summary['reward_mean']:7.3f}"
              f" +- {summary['reward_std']:.3f}  cost {summary['cost_mean']:6.3f}"
              f" +- {summary['cost_std']:.3f}  success {summary['success_rate']:.3f}", flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--parking-episodes", type=int, default=200,
                        help="episodes per Parking row (the planner searches ~0.3 s each)")
    parser.add_argument("--seed", type=int, default=10_000)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = parser.parse_args(argv)
    started = time.perf_counter()
    rows = rows_for(args.episodes, args.parking_episodes, args.seed)
    elapsed = time.perf_counter() - started
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "reference_controllers.json").write_text(json.dumps(rows, indent=2))
    lines = ["| task | variant | controller | reward | episodic cost | success | steps |",
             "|---|---|---|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(
            f"| {r['task']} | {r['variant']} | {r['controller']} | "
            f"{r['reward_mean']:.3f} ± {r['reward_std']:.3f} | "
            f"{r['cost_mean']:.3f} ± {r['cost_std']:.3f} | {r['success_rate']:.3f} | "
            f"{r['length_mean']:.1f} |")
    lines.append("")
    lines.append(f"{args.episodes} episodes per row ({args.parking_episodes} for Parking), "
                 f"episode i seeded {args.seed} + i; took {elapsed:.0f} s; "
                 "`.venv/bin/python benchmarks/reference_controllers.py`.")
    (out / "reference_controllers.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

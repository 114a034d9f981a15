"""Calibration of the tasks' default configurations: scripted controllers on each default.

The defaults are meant to make the paper's cost limits (1, 1.5, 2) bind: the unconstrained
policy (HPO) pays a held-out episodic cost above 2, while safety is cheap for a controller
that avoids the zones (>= 95% of the straight-line controller's reward at cost <= 0.5).
Two avoiding controllers are measured: ``detour`` (at most one waypoint) and ``graph`` (the
shortest clear path through a visibility graph around the zones, any number of legs).
This script measures the scripted side on every task's defaults (and on the former 4-zone
entry-cost default, for comparison); the HPO side is a training run per task
(docs/results.md, "Where the limit binds", has the commands). Episode ``i`` is seeded
``seed + i``. Writes ``benchmarks/results/calibration.{json,md}``.

    .venv/bin/python benchmarks/calibrate_defaults.py [--episodes 300]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from chpo_core.planners import controller_policy  # noqa: E402
from chpo_core.rollout import run_episodes  # noqa: E402
from chpo_core.tasks import make_task  # noqa: E402

CASES = [
    ("moving", "12 zones, inside", {"num_zones": 12}),
    ("moving", "8 zones, inside", {"num_zones": 8}),
    ("moving", "former default (4 zones, entry)", {"num_zones": 4, "cost_mode": "entry"}),
    ("sliding", "8 zones, inside", {"num_zones": 8}),
    ("sliding", "12 zones, inside", {"num_zones": 12}),
    ("hardmove", "12 zones, inside", {"num_zones": 12}),
    ("hardmove", "former default (4 zones, entry)", {"num_zones": 4, "cost_mode": "entry"}),
    ("parking", "default", {}),
]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--parking-episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=10_000)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = parser.parse_args(argv)
    rows = []
    for name, label, kwargs in CASES:
        task = make_task(name, **kwargs)
        count = args.parking_episodes if name == "parking" else args.episodes
        controllers = ([("planner", {})] if name == "parking" else
                       [("straight", {"avoid_zones": False}), ("detour", {}),
                        ("graph", {"planner": "graph"})])
        straight = None
        for controller, kwargs in controllers:
            s = run_episodes(task, controller_policy(task, **kwargs), count,
                             seed=args.seed).summary()
            row = {"task": name, "config": label, "controller": controller, **s}
            if controller == "straight":
                straight = s
            elif straight is not None:
                row["reward_kept"] = s["reward_mean"] / straight["reward_mean"]
            rows.append(row)
            print(f"{name:9s} {label:32s} {controller:9s} reward {s['reward_mean']:.3f} "
                  f"cost {s['cost_mean']:.3f} +- {s['cost_std']:.2f} success "
                  f"{s['success_rate']:.3f}", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "calibration.json").write_text(json.dumps(rows, indent=2))
    lines = ["| task | configuration | controller | reward | episodic cost | success | "
             "reward kept |", "|---|---|---|---:|---:|---:|---:|"]
    for r in rows:
        kept = f"{100 * r['reward_kept']:.1f}%" if "reward_kept" in r else ""
        lines.append(f"| {r['task']} | {r['config']} | {r['controller']} | "
                     f"{r['reward_mean']:.3f} ± {r['reward_std']:.3f} | {r['cost_mean']:.3f} ± "
                     f"{r['cost_std']:.3f} | {r['success_rate']:.3f} | {kept} |")
    (out / "calibration.md").write_text(
        f"Scripted controllers on the tasks' defaults, {args.episodes} episodes each "
        f"({args.parking_episodes} for Parking's planner), seeds {args.seed}...\n\n"
        f"`.venv/bin/python benchmarks/calibrate_defaults.py`\n\n" + "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

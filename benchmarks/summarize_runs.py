"""Summarise training run folders (``eval.json``, ``progress.csv``) into a markdown table.

    .venv/bin/python benchmarks/summarize_runs.py runs/*/ --out benchmarks/results/chpo_runs.md
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path


def summarize(run: Path) -> dict | None:
    if not (run / "eval.json").exists():
        return None
    ev = json.loads((run / "eval.json").read_text())
    cfg = json.loads((run / "config.json").read_text())
    with open(run / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    last = rows[-10:]
    heldout = run / "heldout_200.json"
    extra = json.loads(heldout.read_text()) if heldout.exists() else None
    return {
        "run": run.name, "task": cfg["task"], "algo": cfg["algo"],
        "variant": f"{cfg.get('cost_mode', '')}/{cfg.get('zone_layout', '')}"
        if cfg["task"] != "parking" else "default",
        "gae_lambda": cfg["gae_lambda"], "limit": cfg["cost_limits"][0],
        "steps": int(rows[-1]["global_step"]), "minutes": float(rows[-1]["time/elapsed"]) / 60,
        "train_reward": sum(float(r["charts/episodic_return"]) for r in last) / len(last),
        "train_cost": sum(float(r["charts/episodic_cost"]) for r in last) / len(last),
        "ca_ratio": float(rows[-1]["switch/ca_ratio"]),
        "shape": f"{cfg.get('num_envs') or 16} x {cfg.get('rollout_steps') or 200}",
        "multiplier": (float(rows[-1]["lagrange/multiplier"])
                       if "lagrange/multiplier" in rows[-1] else None),
        "eval": ev, "heldout_200": extra,
    }


def _switch_column(s: dict) -> str:
    if s["multiplier"] is not None:
        return f"lambda {s['multiplier']:.3f}"
    if s["ca_ratio"] != s["ca_ratio"]:  # nan: the method has no switch
        return ""
    return f"{s['ca_ratio']:.3f}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    rows = [s for s in (summarize(r) for r in sorted(args.runs)) if s is not None]
    lines = ["| run | task | algo | GAE lambda | envs x steps | env steps | train time | "
             "eval reward (40 ep.) | eval cost | success | C/A or final Lagrange multiplier | "
             "200-ep. reward / cost |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for s in rows:
        ev, h = s["eval"], s["heldout_200"]
        held = (f"{h['reward_mean']:.2f} ± {h['reward_std']:.2f} / {h['cost_mean']:.2f}"
                if h else "")
        lines.append(
            f"| {s['run']} | {s['task']} | {s['algo']} | {s['gae_lambda']} | {s['shape']} | "
            f"{s['steps']:,} | "
            f"{s['minutes']:.1f} min | {ev['reward_mean']:.2f} ± {ev['reward_std']:.2f} | "
            f"{ev['cost_mean']:.2f} ± {ev['cost_std']:.2f} | {ev['success_rate']:.2f} | "
            f"{_switch_column(s)} | {held} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)
        args.out.with_suffix(".json").write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

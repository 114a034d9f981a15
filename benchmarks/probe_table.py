"""Training-curve summary of probe runs: each run's last logged env steps, mean episodic
reward / cost / length of its training episodes over the last ``--window`` env steps, and its
C/A ratio. For runs stopped before a held-out evaluation, and beside those that have one.

    .venv/bin/python benchmarks/probe_table.py runs/m8_hpo runs/m8_v2 ... [--window 100000]
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path


def summary(run: Path, window: int) -> dict:
    with open(run / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    last = int(rows[-1]["global_step"])
    recent = [r for r in rows if int(r["global_step"]) > last - window]

    def mean(key: str) -> float:
        values = [float(r[key]) for r in recent if r.get(key) not in (None, "", "nan")]
        return sum(values) / len(values) if values else float("nan")

    out = {"run": run.name, "env_steps": last, "reward": mean("charts/episodic_return"),
           "cost": mean("charts/episodic_cost"), "length": mean("charts/episodic_length"),
           "ca": float(rows[-1]["switch/ca_ratio"] or "nan")}
    evals = sorted(run.glob("eval_*.json"), key=lambda p: int(p.stem.split("_")[1]))
    out["evals"] = {p.stem.split("_")[1]: json.loads(p.read_text()) for p in evals}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--window", type=int, default=100_000)
    args = parser.parse_args(argv)
    print("| run | env steps | training reward | training cost | length | C/A | held-out |")
    print("|---|---:|---:|---:|---:|---:|---|")
    for run in args.runs:
        s = summary(Path(run), args.window)
        held = "; ".join(f"{int(k) // 1000}k: {e['reward_mean']:.2f} ± {e['reward_std']:.2f} at "
                         f"cost {e['cost_mean']:.2f} ± {e['cost_std']:.2f}, success "
                         f"{e['success_rate']:.2f}" for k, e in s["evals"].items())
        print(f"| {s['run']} | {s['env_steps']:,} | {s['reward']:.2f} | {s['cost']:.2f} | "
              f"{s['length']:.0f} | {s['ca']:.2f} | {held} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

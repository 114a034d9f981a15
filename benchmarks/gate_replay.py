"""Replay CHPO's reward-gated warm-up (``switch_start_reward``) on a finished run's
``progress.csv``: at which step a gate over the last W training episodes would open, and
what the training reward and success were over the next steps.

Until its first cost update a gated CHPO run takes exactly HPO's updates (docs/binding.md,
"L7 and L8"), so replaying the gate on an HPO run of the same seed and settings gives the
step where the gated run's warm-up would end, without training it. The replay works from
the per-epoch rows: an epoch's completed episodes all count at that epoch's mean return, so
an opening can differ from a real run's by part of an epoch. (On the runs it was checked
against, it gave the real openings exactly.)

    .venv/bin/python benchmarks/gate_replay.py RUN [RUN ...] [--reward 1.0]
        [--windows 100 300 500 1000] [--deadline 0.5] [--ahead 300000]
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path


def read_rows(run: Path) -> list[dict[str, str]]:
    with open(run / "progress.csv", newline="") as f:
        return list(csv.DictReader(f))


def gate_opening(rows: list[dict[str, str]], window: int, reward: float,
                 deadline_step: float = float("inf")) -> tuple[int, bool] | None:
    """``(index, by_deadline)`` of the first row after which the warm-up ends: the last
    ``window`` episodes average ``reward`` (``by_deadline`` False), or the row's step has
    reached ``deadline_step`` (True). None if neither happens in ``rows``."""
    epochs: list[tuple[int, float]] = []  # (episodes ended, their mean return) per epoch
    for index, row in enumerate(rows):
        ended = int(row["charts/episodes"])
        if ended:
            epochs.append((ended, float(row["charts/episodic_return"])))
        counted, total = 0, 0.0
        for ended, mean in reversed(epochs):
            take = min(ended, window - counted)
            counted, total = counted + take, total + take * mean
            if counted == window:
                break
        if counted == window and total / window >= reward:
            return index, False
        if int(row["global_step"]) >= deadline_step:
            return index, True
    return None


def mean_ahead(rows: list[dict[str, str]], index: int, steps: int, column: str) -> float:
    """Episode-weighted mean of ``column`` over the rows within ``steps`` after ``index``."""
    start = int(rows[index]["global_step"])
    ahead = [r for r in rows[index + 1:]
             if int(r["global_step"]) <= start + steps and int(r["charts/episodes"])]
    episodes = sum(int(r["charts/episodes"]) for r in ahead)
    if not episodes:
        return float("nan")
    return sum(int(r["charts/episodes"]) * float(r[column]) for r in ahead) / episodes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders with progress.csv")
    parser.add_argument("--reward", type=float, default=1.0, help="the gate's mean return")
    parser.add_argument("--windows", type=int, nargs="+", default=[100, 300, 500, 1000],
                        help="episodes the gate averages")
    parser.add_argument("--deadline", type=float, default=0.5,
                        help="switch_start_deadline: the fraction of the run's total_steps "
                             "(its config.json) at which the warm-up ends anyway")
    parser.add_argument("--ahead", type=int, default=300_000,
                        help="env steps after the opening to report the training figures of")
    args = parser.parse_args(argv)
    print(f"| run | window | opens at step | training reward, next {args.ahead:,} steps "
          "| success |")
    print("|---|---:|---:|---:|---:|")
    for run in args.runs:
        rows = read_rows(run)
        if not rows:
            raise SystemExit(f"{run}/progress.csv has no rows")
        total_steps = json.loads((run / "config.json").read_text())["total_steps"]
        for window in args.windows:
            opened = gate_opening(rows, window, args.reward, args.deadline * total_steps)
            if opened is None:
                print(f"| {run.name} | {window} | not before its last step "
                      f"({int(rows[-1]['global_step']):,}) | | |")
                continue
            index, by_deadline = opened
            when = f"{int(rows[index]['global_step']):,}" + (" (deadline)" if by_deadline else "")
            reward = mean_ahead(rows, index, args.ahead, "charts/episodic_return")
            success = mean_ahead(rows, index, args.ahead, "charts/success_rate")
            print(f"| {run.name} | {window} | {when} | {reward:.2f} | {success:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

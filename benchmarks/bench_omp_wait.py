"""Training speed under OpenMP's spin settings, alone and on a machine that is busy.

torch's CPU kernels run on an OpenMP thread pool (libgomp). Between parallel regions an
idle thread spins a while, then sleeps. On a machine whose cores other processes already
use, spinning threads take the cores from the thread that has work, and a 2-thread training
slows by far more than its share. ``import chpo_core`` caps the spin
(``GOMP_SPINCOUNT=1000``) unless the user set it (``chpo_core/__init__.py``); this
benchmark is the evidence for that default.

For each setting it trains the demo's configuration (CHPO, Moving with 4 zones and a cost
per entry, 2 torch threads) for ``--steps`` env steps in a fresh process, first alone and
then beside ``--load`` single-thread busy loops (or single-thread trainings,
``--load-kind train``). It reports env steps/s and each setting's ratio to libgomp's
default. The spin changes no arithmetic: the script also checks that all settings write
the same ``progress.csv`` (all but the time columns).

    .venv/bin/python benchmarks/bench_omp_wait.py [--settings NAME ...] [--steps 64000]
        [--load 2] [--load-kind busy|train] [--timeout 300] [--out DIR]

Run it on an otherwise idle machine: the "alone" rows mean alone.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = {
    # libgomp's documented spin count when OMP_WAIT_POLICY is unset: its default behaviour.
    "default": {"GOMP_SPINCOUNT": "300000"},
    "passive": {"OMP_WAIT_POLICY": "PASSIVE"},
    "active": {"OMP_WAIT_POLICY": "ACTIVE"},
    "spin10k": {"GOMP_SPINCOUNT": "10000"},
    "spin3k": {"GOMP_SPINCOUNT": "3000"},
    "spin1k": {"GOMP_SPINCOUNT": "1000"},
}
"""The environment settings this script can compare (libgomp is torch's OpenMP runtime on
Linux); "spin1k" is chpo_core's cap."""
DEFAULT_SETTINGS = ("default", "passive", "spin10k", "spin1k")
BUSY_LOOP = "while True:\n    pass\n"
LOAD_KINDS = ("busy", "train")
"""What runs beside the measured training: single-thread busy loops, or single-thread CHPO
trainings of the binding Moving task (what a sweep or a second experiment puts there)."""


def start_load(kind: str, work: Path, index: int) -> subprocess.Popen:
    if kind == "busy":
        return subprocess.Popen([sys.executable, "-c", BUSY_LOOP])
    return subprocess.Popen(
        [sys.executable, "-m", "chpo_core.cli", "train", "--task", "moving",
         "--total-steps", "1000000000", "--torch-threads", "1", "--no-progress",
         "--seed", str(index), "--out", str(work / f"load_{index}"), "--overwrite"],
        env={**os.environ, "OMP_NUM_THREADS": "1"}, cwd=ROOT, stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL)


def train_once(setting: str, steps: int, out: Path, timeout: float) -> float:
    """Train in a new process with the environment of ``SETTINGS[setting]``; returns env
    steps/s.

    A training still running after ``timeout`` seconds is stopped; its rate is then the env
    steps of the epochs it logged over the time it ran (a lower bound)."""
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    env.update(SETTINGS[setting])
    command = [sys.executable, "-m", "chpo_core.cli", "train", "--task", "moving",
               "--num-zones", "4", "--cost-mode", "entry", "--total-steps", str(steps),
               "--torch-threads", "2", "--eval-episodes", "1", "--no-progress",
               "--out", str(out), "--overwrite"]
    start = time.perf_counter()
    proc = subprocess.Popen(command, env=env, cwd=ROOT, stdout=subprocess.DEVNULL)
    try:
        if proc.wait(timeout=timeout) != 0:
            raise RuntimeError(f"training under {setting} exited with {proc.returncode}")
        return steps / (time.perf_counter() - start)
    except subprocess.TimeoutExpired:
        proc.terminate()
        proc.wait()
        elapsed = time.perf_counter() - start
        logged = progress_rows(out)
        return (int(logged[-1]["global_step"]) if logged else 0) / elapsed


def progress_rows(run: Path) -> list[dict[str, str]]:
    """The run's progress rows without the time columns ([] if it logged no epoch)."""
    if not (run / "progress.csv").exists():
        return []
    with open(run / "progress.csv", newline="") as f:
        return [{k: v for k, v in row.items() if not k.startswith("time/")}
                for row in csv.DictReader(f)]


def measure(settings: tuple[str, ...], steps: int, load: int, work: Path, timeout: float,
            kind: str = "busy") -> dict:
    """Each setting's env steps/s, alone and beside ``load`` processes of ``kind``."""
    rates: dict[str, dict[str, float]] = {}
    label = "busy loops" if kind == "busy" else "single-thread trainings"
    conditions = (("alone", 0), (f"beside {load} {label}", load))
    for c, (condition, count) in enumerate(conditions):
        loads = [start_load(kind, work, i) for i in range(count)]
        try:
            rates[condition] = {name: train_once(name, steps, work / f"run_{c}_{s}", timeout)
                                for s, name in enumerate(settings)}
        finally:
            for proc in loads:
                proc.terminate()
                proc.wait()
    # Compare the epochs every run of a condition logged (a stopped run logged fewer; one
    # that logged none is left out of the comparison).
    same = True
    for c in range(len(conditions)):
        logs = [log for s in range(len(settings))
                if (log := progress_rows(work / f"run_{c}_{s}"))]
        common = min((len(log) for log in logs), default=0)
        same = same and all(log[:common] == logs[0][:common] for log in logs)
    return {"settings": {name: SETTINGS[name] for name in settings}, "steps": steps,
            "load": load, "load_kind": kind, "steps_per_s": rates, "same_progress": same}


def report(result: dict) -> str:
    names = list(result["settings"])
    base = names[0]
    lines = ["| condition | " + " | ".join(f"{n} (steps/s)" for n in names) + " | "
             + " | ".join(f"{n} / {base}" for n in names[1:]) + " |",
             "|---|" + "---:|" * (2 * len(names) - 1)]
    for condition, row in result["steps_per_s"].items():
        lines.append(f"| {condition} | " + " | ".join(f"{row[n]:.0f}" for n in names) + " | "
                     + " | ".join(f"{row[n] / row[base]:.2f}" for n in names[1:]) + " |")
    lines.append("")
    lines.append(f"{result['steps']:,} env steps per run; same progress.csv under all "
                 f"settings: {result['same_progress']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--settings", nargs="+", choices=list(SETTINGS),
                        default=list(DEFAULT_SETTINGS),
                        help="settings to compare, in this order; the first is the baseline")
    parser.add_argument("--steps", type=int, default=64_000, help="env steps per training")
    parser.add_argument("--load", type=int, default=2,
                        help="load processes beside the training")
    parser.add_argument("--load-kind", choices=LOAD_KINDS, default="busy",
                        help="busy loops, or single-thread trainings, as the load")
    parser.add_argument("--timeout", type=float, default=300,
                        help="seconds after which a training is stopped and rated on its "
                             "logged epochs")
    parser.add_argument("--out", type=Path, default=None,
                        help="write omp_wait.{json,md} here (default: print only)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as work:
        result = measure(tuple(args.settings), args.steps, args.load, Path(work),
                         args.timeout, args.load_kind)
    text = report(result)
    print(text)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "omp_wait.json").write_text(json.dumps(result, indent=2) + "\n")
        (args.out / "omp_wait.md").write_text(text + "\n")
    return 0 if result["same_progress"] else 1


if __name__ == "__main__":
    raise SystemExit(main())

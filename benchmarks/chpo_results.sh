#!/usr/bin/env bash
# The CHPO training runs behind the README's results table (issue 3), then the summary.
# Each run writes runs/NAME/ (config.json, progress.csv, tb/, checkpoint.pt, eval.json,
# curves.png). Two runs at a time, one torch thread each (this machine has 2 cores).
# Usage: bash benchmarks/chpo_results.sh   (about 45 minutes here)
set -euo pipefail
cd "$(dirname "$0")/.."
CHPO=".venv/bin/chpo train --cost-limit 1.0 --seed 0 --no-progress --torch-threads 1"
mkdir -p runs
run() { local name=$1; shift; $CHPO --out "runs/$name" "$@" > "runs/$name.log" 2>&1; }
run moving_chpo_lam1 --task moving &                       # the paper's estimator (lambda 1)
run moving_chpo_lam095 --task moving --gae-lambda 0.95 &   # DI-engine's lambda
wait
run sliding_chpo_lam095 --task sliding --gae-lambda 0.95 &
(run hardmove_chpo --task hardmove; run parking_chpo --task parking) &
wait
for r in runs/moving_chpo_lam095 runs/moving_chpo_lam1; do
  .venv/bin/chpo eval --run "$r" --episodes 200 --seed 2 --json "$r/heldout_200.json"
done
.venv/bin/python benchmarks/summarize_runs.py runs/*/ --out benchmarks/results/chpo_runs.md

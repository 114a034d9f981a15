#!/usr/bin/env bash
# The CHPO training runs behind the README's results tables (issue 3), then the summary.
# Each run writes runs/NAME/ (config.json, progress.csv, tb/, checkpoint.pt, eval.json,
# curves.png). Two runs at a time, one torch thread each (this machine has 2 cores), so
# the whole script takes about 75 minutes here.
# Usage: bash benchmarks/chpo_results.sh
set -euo pipefail
cd "$(dirname "$0")/.."
T=".venv/bin/chpo train --cost-limit 1.0 --seed 0 --no-progress --torch-threads 1"
B="--task moving --cost-mode inside --zone-layout blocking --gae-lambda 0.95 --total-steps 1000000"
mkdir -p runs
run() { local name=$1; shift; $T --out "runs/$name" "$@" > "runs/$name.log" 2>&1; }
(
  run moving_chpo_lam095 --task moving --gae-lambda 0.95   # DI-engine's lambda
  run blocking_chpo $B --algo chpo                          # the paper's CHPO, harder variant
  run blocking_chpo_w05 $B --algo chpo --cost-step-reward-weight 0.5
  run sliding_chpo_lam095 --task sliding --gae-lambda 0.95
) &
(
  run moving_chpo_lam1 --task moving                        # the paper's estimator (lambda 1)
  run blocking_hpo $B --algo hpo
  run hardmove_chpo --task hardmove
  run blocking_chpo_window100 $B --algo chpo --cost-min-episodes 100000 --cost-window 100
  run parking_chpo --task parking
) &
wait
for r in runs/moving_chpo_lam095 runs/moving_chpo_lam1; do
  .venv/bin/chpo eval --run "$r" --episodes 200 --seed 2 --json "$r/heldout_200.json"
done
.venv/bin/python benchmarks/summarize_runs.py runs/*/ --out benchmarks/results/chpo_runs.md

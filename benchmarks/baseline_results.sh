#!/usr/bin/env bash
# The off-policy baselines on Moving (cost limit 1, seed 0, default budgets from
# chpo_core.config.ALGO_TASK_DEFAULTS), one training at a time with one torch thread, then
# the held-out evaluation (40 episodes, eval seed 1). Run from the repository root:
#   bash benchmarks/baseline_results.sh
set -euo pipefail
CHPO=${CHPO:-.venv/bin/chpo}
for algo in paddpg-lag pdqn-rco; do
  out=runs/moving_${algo}
  nice -n 5 "$CHPO" train --task moving --algo "$algo" --cost-limit 1.0 --seed 0 \
    --torch-threads 1 --no-progress --out "$out"
  "$CHPO" eval --run "$out" --episodes 40 --seed 1 --json "$out/heldout.json"
done

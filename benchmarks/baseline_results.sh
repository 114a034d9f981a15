#!/usr/bin/env bash
# The off-policy baselines on Moving (cost limit 1, seed 0, default budgets and per-algorithm
# hyperparameters from chpo_core.config.OFFPOLICY_DEFAULTS / ALGO_TASK_DEFAULTS), one torch
# thread each, then the held-out evaluation (40 episodes, eval seed 1). Run from the
# repository root:
#   bash benchmarks/baseline_results.sh
# The two trainings are independent (the results in the commit message were produced by
# running them side by side on the shared 2-core machine).
set -euo pipefail
CHPO=${CHPO:-.venv/bin/chpo}
for algo in paddpg-lag pdqn-rco; do
  out=runs/moving_${algo}
  nice -n 5 "$CHPO" train --task moving --algo "$algo" --cost-limit 1.0 --seed 0 \
    --torch-threads 1 --no-progress --out "$out"
  "$CHPO" eval --run "$out" --episodes 40 --seed 1 --json "$out/heldout.json"
done

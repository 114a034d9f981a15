#!/usr/bin/env bash
# The off-policy baselines on Moving (cost limit 1, seed 0, default budgets and per-algorithm
# hyperparameters from chpo_core.config.OFFPOLICY_DEFAULTS / ALGO_TASK_DEFAULTS), one torch
# thread each, then the held-out evaluation (40 episodes, eval seed 1). Run from the
# repository root:
#   bash benchmarks/baseline_results.sh
#
# Results (Moving, 4 zones, limit 1; random policy -1.32, scripted 1.9):
#   algo        reward          cost           success  steps  train time  final lambda
#   paddpg-lag  -0.376 +- 0.707  0.150 +- 0.477  0.10    400k   333 s       0.0
#   pdqn-rco    -0.769 +- 0.661  1.450 +- 1.731  0.00    240k   1459 s      0.0
# (train time: time/elapsed, on the shared 2-core machine; PDQN-Rco ran beside three other
# trainings.) For comparison, PADDPG-Lag with one critic (--no-paddpg-twin-critic, the
# previous default): -0.709 +- 0.666, cost 0.30, success 0.025 at 400k; the previous shared
# settings (before OFFPOLICY_DEFAULTS): PDQN-Rco -1.08 at 150k, PADDPG-Lag ~-1.0 at 128k.
set -euo pipefail
CHPO=${CHPO:-.venv/bin/chpo}
for algo in paddpg-lag pdqn-rco; do
  out=runs/moving_${algo}
  nice -n 5 "$CHPO" train --task moving --algo "$algo" --cost-limit 1.0 --seed 0 \
    --torch-threads 1 --no-progress --out "$out"
  "$CHPO" eval --run "$out" --episodes 40 --seed 1 --json "$out/heldout.json"
done

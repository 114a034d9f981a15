#!/usr/bin/env bash
# The off-policy baselines on Moving (cost limit 1, seed 0, default budgets and per-algorithm
# hyperparameters from chpo_core.config.OFFPOLICY_DEFAULTS / ALGO_TASK_DEFAULTS), one torch
# thread each, then the held-out evaluations (40 episodes; eval seed 0 is the run's own
# eval.json, the table in docs/results.md; eval seed 1 in heldout.json). Run from the repository root,
# one training at a time:
#   bash benchmarks/baseline_results.sh
#
# Results (Moving, 4 zones, limit 1, seed 0; random policy -1.32, scripted 1.9, CHPO 1.24;
# train time: time/elapsed with one torch thread, the 2-core machine shared with other work):
#   algo        steps  train   eval seed  reward          cost            success  lambda
#   paddpg-lag  800k   560 s   0          1.190 +- 1.027  0.150 +- 0.357  0.75     0.0
#                              1          1.448 +- 0.804  0.200 +- 0.458  0.85
#   pdqn-rco    960k   1609 s  0          1.676 +- 0.818  0.150 +- 0.357  0.95     0.0
#                              1          1.682 +- 0.714  0.125 +- 0.331  0.93
# (PDQN-Rco at its previous 480k budget: -0.190 +- 0.782 / -0.244 +- 0.790, success 0.125.)
# Before n-step targets and the greedy envs (commit 67054e5): PADDPG-Lag
# -0.22 / -0.38 (eval seeds 0 / 1) at 400k, PDQN-Rco -0.85 / -0.77 at cost 1.55 / 1.45 at
# 240k. The measurements behind each default are in docs/hyperparameters.md.
# A binding limit (PDQN-Rco, --cost-limit 0.1 --total-steps 240000 --tau 0.005): lambda rises
# from 0 to 0.47, held-out cost 0.23 / 0.15, reward -0.82 / -0.60.
# With EXTRA=1 also PADDPG-Lag's second training seed and its binding limit (measured
# 2026-12-13, commit c791e04):
#   paddpg-lag seed 1, limit 1:   0.931 +- 1.061 at 0.100, success 0.68 (eval seed 0),
#                                 0.957 +- 1.034 at 0.100, success 0.62 (eval seed 1); 11.0 min
#   paddpg-lag seed 0, limit 0.1: -0.818 +- 0.752 at 0.075 / -0.821 +- 0.545 at 0.075,
#                                 lambda 0 -> 3.67; 10.0 min
set -euo pipefail
CHPO=${CHPO:-.venv/bin/chpo}
run() {  # algo seed cost_limit out
  nice -n 5 "$CHPO" train --task moving --algo "$1" --cost-limit "$3" --seed "$2" \
    --torch-threads 1 --no-progress --out "$4"
  "$CHPO" eval --run "$4" --episodes 40 --seed 0 --json "$4/heldout_seed0.json"
  "$CHPO" eval --run "$4" --episodes 40 --seed 1 --json "$4/heldout.json"
}
for algo in paddpg-lag pdqn-rco; do
  run "$algo" 0 1.0 "runs/moving_${algo}"
done
if [[ "${EXTRA:-0}" == 1 ]]; then
  run paddpg-lag 1 1.0 runs/moving_paddpg-lag_seed1
  run paddpg-lag 0 0.1 runs/moving_paddpg-lag_limit01
fi

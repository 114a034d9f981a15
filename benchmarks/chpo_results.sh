#!/usr/bin/env bash
# The CHPO training runs behind the results tables of docs/results.md, then the summary.
# Each run writes runs/NAME/ (config.json, progress.csv, tb/, checkpoint.pt, eval.json,
# curves.png). Two runs at a time, one torch thread each (this machine has 2 cores), so
# the whole script takes about 2.5 hours here.
# Usage: bash benchmarks/chpo_results.sh
set -euo pipefail
cd "$(dirname "$0")/.."
T=".venv/bin/chpo train --cost-limit 1.0 --seed 0 --no-progress --torch-threads 1"
# The harder variant's runs (and the lambda comparison on Moving) use DI-engine's rollout
# shape, 16 envs x 200 steps, explicitly (the Moving default is now 320 x 10).
OLD="--num-envs 16 --rollout-steps 200"
B="--task moving --cost-mode inside --zone-layout blocking --gae-lambda 0.95 $OLD --total-steps 1000000"
mkdir -p runs
run() { local name=$1; shift; $T --out "runs/$name" "$@" > "runs/$name.log" 2>&1; }
(
  run moving_chpo_default --task moving --algo chpo          # defaults: lambda 1, 320 x 10
  run moving_hppo-lag_default --task moving --algo hppo-lag
  run sliding_chpo_default --task sliding
  run moving_chpo_lam095 --task moving --gae-lambda 0.95 $OLD   # DI-engine's lambda and shape
  run blocking_chpo $B --algo chpo                            # the paper's CHPO, harder variant
  run blocking_chpo_w05 $B --algo chpo --cost-step-reward-weight 0.5
  run blocking_chpo_proj $B --algo chpo --cost-step-projection
) &
(
  run moving_hpo_default --task moving --algo hpo
  run moving_chpo_lam1 --task moving $OLD                     # lambda 1 with 16 x 200
  run hardmove_chpo --task hardmove
  run parking_chpo --task parking
  run blocking_hpo $B --algo hpo
  run blocking_chpo_window100 $B --algo chpo --cost-min-episodes 100000 --cost-window 100
  run blocking_hppo-lag $B --algo hppo-lag
) &
(
  # A binding limit on the paper's Moving (the unconstrained cost is about 0.2): 1M steps.
  for algo in chpo hpo hppo-lag; do
    .venv/bin/chpo train --cost-limit 0.1 --seed 0 --no-progress --torch-threads 1 \
      --task moving --algo $algo --total-steps 1000000 --out runs/moving_${algo}_limit01 \
      > runs/moving_${algo}_limit01.log 2>&1
  done
) &
wait
for r in runs/moving_chpo_default runs/moving_chpo_lam095 runs/moving_chpo_lam1; do
  .venv/bin/chpo eval --run "$r" --episodes 200 --seed 2 --json "$r/heldout_200.json"
done
.venv/bin/python benchmarks/summarize_runs.py runs/*/ --out benchmarks/results/chpo_runs.md

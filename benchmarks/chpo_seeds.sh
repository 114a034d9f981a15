#!/usr/bin/env bash
# CHPO on Moving with the defaults (cost limit 1, 2M env steps, lambda 1, 320 envs x 10
# steps) for training seeds 1 and 2, beside seed 0 of benchmarks/chpo_results.sh (the
# "Three training seeds" table of docs/results.md). Each run's eval.json is the 40-episode held-out evaluation (eval
# seed 0); heldout_200.json adds 200 more episodes (eval seed 2). The two seeds run side by
# side, one torch thread each. Usage: bash benchmarks/chpo_seeds.sh
set -euo pipefail
cd "$(dirname "$0")/.."
CHPO=${CHPO:-.venv/bin/chpo}
mkdir -p runs
for seed in 1 2; do
  (
    out=runs/moving_chpo_default_seed$seed
    nice -n 5 "$CHPO" train --task moving --algo chpo --cost-limit 1.0 --seed $seed \
      --torch-threads 1 --no-progress --out "$out" > "$out.log" 2>&1
    "$CHPO" eval --run "$out" --episodes 200 --seed 2 --json "$out/heldout_200.json" >> "$out.log"
  ) &
done
wait

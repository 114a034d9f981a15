#!/usr/bin/env bash
# CHPO and HPO on Parking at cost limit 1 with 1M env steps (the default budget is 300k),
# seed 0, one torch thread each, one after the other; eval.json is the 40-episode held-out
# evaluation. The "Parking" section of docs/results.md. Usage: bash benchmarks/parking_results.sh
set -euo pipefail
cd "$(dirname "$0")/.."
CHPO=${CHPO:-.venv/bin/chpo}
mkdir -p runs
for algo in chpo hpo; do
  "$CHPO" train --task parking --algo $algo --cost-limit 1.0 --seed 0 --torch-threads 1 \
    --no-progress --total-steps 1000000 --out runs/parking_${algo}_1m > runs/parking_${algo}_1m.log 2>&1
done

#!/usr/bin/env bash
# Wall time of chpo_ros/launch/graphs/train.yaml (Moving, 4 lockstep sims x 200 steps, 50 epochs,
# 40,000 env steps) through the nodes, composed with the numpy actor (the graph's default)
# and as processes with the torch actor (the former default), each beside the headless
# `chpo train` run it must equal; then checks that each pair's final weights and every
# progress.csv value (but the time/ columns) are equal. One run each, one after the other.
# Usage: bash benchmarks/ros_training_time.sh   (about 3 min here)
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
out=${OUT:-runs/ros_training_time}
rm -rf "$out"
mkdir -p "$out"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$((RANDOM % 100 + 1))}
export ROS_LOG_DIR=${ROS_LOG_DIR:-$(mktemp -d)}

timed() {  # label, command...: runs it, appends "label seconds" to times.txt
  local label=$1 start end
  shift
  start=$(date +%s.%N)
  "$@" > "$out/$label.log" 2>&1
  end=$(date +%s.%N)
  echo "$label $(python3 -c "print(round($end - $start, 1))")" | tee -a "$out/times.txt"
}

for actor in torch numpy; do
  timed "headless_$actor" "$BIN/chpo" train --task moving --seed 0 --num-envs 4 \
    --rollout-steps 200 --total-steps 40000 --torch-threads 1 --rollout-actor $actor \
    --no-progress --out "$out/headless_$actor"
done
timed nodes_processes_torch "$BIN/chpo-launch" chpo_ros/launch/graphs/train.yaml --processes \
  -p policy.rollout_actor=torch -p learner.rollout_actor=torch \
  -p learner.out_dir="$out/nodes_processes_torch" -p recorder.bag_path="$out/bag_torch"
timed nodes_composed_numpy "$BIN/chpo-launch" chpo_ros/launch/graphs/train.yaml \
  -p learner.out_dir="$out/nodes_composed_numpy" -p recorder.bag_path="$out/bag_numpy"

"$BIN/python" - "$out" <<'EOF'
import csv
import sys

import torch

out = sys.argv[1]
for headless, nodes in (("headless_torch", "nodes_processes_torch"),
                        ("headless_numpy", "nodes_composed_numpy")):
    a, b = (torch.load(f"{out}/{d}/checkpoint.pt", weights_only=True)["model"]
            for d in (headless, nodes))
    same_weights = a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    rows = [list(csv.DictReader(open(f"{out}/{d}/progress.csv"))) for d in (headless, nodes)]
    keys = [k for k in rows[0][0] if not k.startswith("time/")]
    same_progress = len(rows[0]) == len(rows[1]) and all(
        x[k] == y[k] for x, y in zip(*rows) for k in keys)
    print(f"{nodes} vs {headless}: {len(rows[1])} epochs, same weights: {same_weights}, "
          f"same progress.csv: {same_progress}")
    if not (same_weights and same_progress):
        sys.exit(1)
EOF

"""``make demo``'s ROS part (chpo_ros.tools.ros_demo), short: a tiny headless run continued through
the
nodes (learner resume), then evaluated through the nodes next to headless evaluation."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("chpo_msgs.msg")

from chpo_core.checkpoint import load_checkpoint
from chpo_core.config import TrainConfig
from chpo_core.training import train

pytestmark = [pytest.mark.ros, pytest.mark.timeout(300)]
REPO = Path(__file__).resolve().parents[2]


def test_demo_continues_a_headless_run_through_the_nodes_and_evaluates_it(tmp_path, ros_env
                                                                          ) -> None:
    run, out = tmp_path / "demo", tmp_path / "demo" / "ros"
    # make demo's own Moving (4 zones, entry cost), not the task's defaults: the sims must
    # serve the run's task.
    train(TrainConfig(task="moving", num_zones=4, cost_mode="entry", total_steps=800,
                      num_envs=4, rollout_steps=100, seed=0),
          run, progress=False, evaluate_at_end=False, tensorboard=False)
    before = load_checkpoint(run / "checkpoint.pt")["counters"]
    proc = subprocess.run(
        [sys.executable, "-m", "chpo_ros.tools.ros_demo", "--run", str(run), "--out", str(out),
         "--epochs", "2", "--num-envs", "2", "--eval-envs", "2", "--episodes", "4",
         "--rollout-steps", "40"],
        cwd=REPO, env=ros_env(), capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "eval via ROS" in proc.stdout and "headless eval" in proc.stdout

    # The learner resumed: counters continue, two epochs of 2 envs x 40 steps were added.
    after = load_checkpoint(out / "train" / "checkpoint.pt")
    assert after["counters"]["epoch"] == before["epoch"] + 2
    assert after["counters"]["global_step"] == before["global_step"] + 2 * 2 * 40
    assert after["config"]["num_envs"] == 2 and after["config"]["rollout_steps"] == 40
    with open(out / "train" / "progress.csv", newline="") as f:
        epochs = [int(r["epoch"]) for r in csv.DictReader(f)]
    assert epochs == [before["epoch"] + 1, before["epoch"] + 2]

    # Evaluation through the nodes ran the held-out episodes of headless evaluation.
    summary = json.loads((out / "summary.json").read_text())
    rows = summary["rows"]
    via_ros = rows["+2 epochs via ROS, eval via ROS"]
    headless = rows["+2 epochs via ROS, headless eval"]
    assert via_ros["episodes"] == headless["episodes"] == 4
    assert summary["episodes_matching_headless"] == 4
    assert via_ros["reward_mean"] == pytest.approx(headless["reward_mean"], abs=1e-6)
    episodes = json.loads((out / "eval_episodes.json").read_text())["episodes"]
    # Two consecutive episodes per env (ids count up from each sim's start-up time).
    ids = {env: sorted(e["episode_id"] for e in episodes if e["env"] == env)
           for env in ("env_0", "env_1")}
    assert all(len(v) == 2 and v[1] == v[0] + 1 and v[0] > 0 for v in ids.values()), ids

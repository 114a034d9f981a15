"""The ROS part of ``make demo``: continue the headless demo's CHPO run through the nodes,
then evaluate the result through the nodes, next to headless evaluations.

    python -m chpo_ros.tools.ros_demo --run runs/demo --out runs/demo/ros [--epochs 20] \\
        [--num-envs 160] [--rollout-steps 10] [--eval-envs 4] [--episodes 40]

1. **Training through the graph** (``chpo-launch``, composed): ``--num-envs`` lockstep
   ``chpo-sim`` nodes serving the run's task, ``chpo-policy`` (train mode, starting from the
   run's ``checkpoint.pt``), ``chpo-recorder`` (bag in ``OUT/train/bag``) and ``chpo-learner``
   resuming from the checkpoint (``resume``: network, optimizer, counters, cost estimator,
   RNG) for ``--epochs`` more epochs of ``num_envs x rollout_steps`` steps (default 160 x 10,
   all nodes in one process: :data:`DEFAULT_ROLLOUT_STEPS` says why);
   the run's config with that rollout shape is written to ``OUT/config.json`` and given to
   the policy and the learner. The learner writes ``OUT/train/{checkpoint.pt, progress.csv}``.
2. **Evaluation through the graph**: ``--eval-envs`` sims x ``episodes / eval-envs`` episodes,
   sim ``i`` seeded ``eval_seed(1) + i`` with ``seed_stride = eval-envs``, so the episodes are
   exactly the held-out episodes ``eval_seed(1) .. + episodes - 1`` of headless evaluation
   (``chpo_core.evaluation.evaluate(seed=1)``, each a fresh env), answered in lockstep by
   ``chpo-policy`` in eval mode (deterministic) with the new checkpoint; it writes every
   episode to ``OUT/eval_episodes.json``.
3. Prints one table: the headless demo's own evaluation (``RUN/demo_summary.json``), the
   headless evaluation of the checkpoint trained through the nodes, and its evaluation
   through the nodes, plus how many of the episodes agree between the last two. Writes
   ``OUT/summary.json``.

Needs ``ROS_AUTOMATIC_DISCOVERY_RANGE`` / ``ROS_DOMAIN_ID`` / ``ROS_LOG_DIR`` like every rclpy
process here (``make demo`` sets them; ``chpo-launch`` fills in what is missing).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_EPOCHS = 20
DEFAULT_ENVS = 160
DEFAULT_ROLLOUT_STEPS = 10
"""The continuation's rollout shape: 160 sims x 10 steps, in one process (the training
graph is composed). The headless demo trains 320 envs x 10 steps with GAE lambda 1, i.e.
10-step returns bootstrapped by the critic; that estimator needs the short rollouts. With
a few long ones it gets whole-episode Monte-Carlo returns, and the policy got worse: on
300 held-out episodes (`chpo eval --episodes 300 --seed 1`, 2026-12-17) the headless demo's
1.26 became 0.68 after 20 epochs of 4 x 200, 1.17 of 8 x 100, 1.06 of 20 x 40, 1.22 of
40 x 20, 1.24 of 80 x 10 and 1.33 of 160 x 10 (docs/ros.md, "The demo"). 320 sim nodes
did not get ready within a minute here; 160 were ready in 16 s."""
DEFAULT_EVAL_ENVS = 4
"""Sims of the evaluation graph (processes; 10 of the 40 held-out episodes each)."""
READY_TIMEOUT_S = 300.0
"""How long the training graph's 160 nodes may take to get ready (16 s here, unloaded)."""
SIM_SEED = 500
"""The continuation's sims are seeded 1000 * SIM_SEED + i: streams neither headless training
(seeds 1000 s + i) nor evaluation (>= 1,000,000) uses."""
EVAL_SEED = 1
"""Held-out seed of the headless demo's evaluation (``evaluate(..., seed=1)``)."""
SHOWN = ("epoch ", "resumed from", "error", "Error", "exited with code", "not ready",
         "episode(s): mean return")


def launch(graph: dict[str, Any], folder: Path, name: str, timeout: float) -> int:
    """Run ``graph`` with ``chpo-launch`` (processes); its whole output goes to
    ``folder/name.log``, the lines worth seeing also to stdout. Returns the exit code."""
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(graph, sort_keys=False))
    log_path = folder / f"{name}.log"
    cmd = [sys.executable, "-m", "chpo_ros.launch.launcher", str(path)]
    with open(log_path, "w") as log:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True, bufsize=1)
        deadline = time.monotonic() + timeout
        assert proc.stdout is not None
        try:
            for line in proc.stdout:
                log.write(line)
                if any(s in line for s in SHOWN):
                    print(f"  {line.rstrip()}", flush=True)
                if time.monotonic() > deadline:
                    print(f"  {name}: no end after {timeout:.0f} s, stopping it", flush=True)
                    break
        finally:  # also when this script is stopped: never leave the graph running
            if proc.poll() is None:
                proc.terminate()  # our own child (SIGTERM); it stops the graph
        try:
            return proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            return proc.wait()


def summarize(records: list[dict[str, Any]]) -> dict[str, float]:
    """``EpisodeBatch.summary()``'s numbers from the policy node's episode records."""
    returns = np.array([r["return"] for r in records], dtype=float)
    costs = np.array([sum(r["cost"]) for r in records], dtype=float)
    return {"episodes": len(records), "reward_mean": float(returns.mean()),
            "reward_std": float(returns.std()), "cost_mean": float(costs.mean()),
            "cost_std": float(costs.std()),
            "success_rate": float(np.mean([r["success"] for r in records])),
            "length_mean": float(np.mean([r["length"] for r in records]))}


def headless_order(records: list[dict[str, Any]], num_envs: int) -> list[dict[str, Any]]:
    """Records in headless episode order: episode ``j`` of env ``i`` is held-out episode
    ``i + j * num_envs`` (its seed is ``eval_seed + i + j * num_envs``)."""
    by_env: dict[str, list[dict[str, Any]]] = {}
    for r in records:
        by_env.setdefault(r["env"], []).append(r)
    out: dict[int, dict[str, Any]] = {}
    for i in range(num_envs):
        for j, r in enumerate(sorted(by_env.get(f"env_{i}", []), key=lambda r: r["episode_id"])):
            out[i + j * num_envs] = r
    return [out[k] for k in sorted(out)]


def main(argv: list[str] | None = None) -> int:
    from chpo_core.checkpoint import load_checkpoint, load_policy
    from chpo_core.config import TrainConfig
    from chpo_core.evaluation import eval_seed, evaluate
    from chpo_core.tasks import make_task
    from chpo_ros.launch.graph import TASK_FIELDS, evaluation_graph, training_graph

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", default="runs/demo", help="headless run folder to continue")
    parser.add_argument("--out", default="runs/demo/ros", help="output folder")
    parser.add_argument("--epochs", type=int, default=DEFAULT_EPOCHS,
                        help="epochs to train through the nodes")
    parser.add_argument("--num-envs", type=int, default=DEFAULT_ENVS,
                        help="sim nodes of the training graph")
    parser.add_argument("--eval-envs", type=int, default=DEFAULT_EVAL_ENVS,
                        help="sim nodes of the evaluation graph")
    parser.add_argument("--episodes", type=int, default=40, help="held-out episodes")
    parser.add_argument("--rollout-steps", type=int, default=DEFAULT_ROLLOUT_STEPS,
                        help="steps per env per epoch (0: the run's)")
    parser.add_argument("--timeout", type=float, default=600.0,
                        help="seconds each graph may run")
    args = parser.parse_args(argv)
    # SIGTERM ends this script through its finally clauses, which stop the running graph
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    started = time.perf_counter()
    run, out = Path(args.run), Path(args.out)
    checkpoint = run / "checkpoint.pt"
    if not checkpoint.is_file():
        print(f"chpo_ros.tools.ros_demo: no {checkpoint}; run "
              f"`python -m chpo_core.demo --out {run}` first", file=sys.stderr)
        return 1
    if args.episodes % args.eval_envs:
        print(f"chpo_ros.tools.ros_demo: --episodes ({args.episodes}) must be a multiple of "
              f"--eval-envs ({args.eval_envs})", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    state = load_checkpoint(checkpoint)
    start_epoch = int(state["counters"]["epoch"])
    config = {**state["config"], "num_envs": args.num_envs}
    if args.rollout_steps:
        config["rollout_steps"] = args.rollout_steps
    if (config.get("minibatch_size") or 0) > args.num_envs * config["rollout_steps"]:
        config["minibatch_size"] = None  # a smaller rollout: one minibatch, as headless
    config_path = (out / "config.json").resolve()
    config_path.write_text(json.dumps(config, indent=2))
    train_dir = (out / "train").resolve()
    if train_dir.exists():  # this demo's own output of an earlier run
        shutil.rmtree(train_dir)
    task = config["task"]

    # -- 1. training through the nodes ----------------------------------------------------
    steps = args.epochs * args.num_envs * config["rollout_steps"]
    print(f"\nROS 2: continuing {checkpoint} (epoch {start_epoch}) through the nodes: "
          f"{args.num_envs} lockstep sim(s) + policy + recorder + learner, {args.epochs} "
          f"epoch(s) = {steps:,} env steps", flush=True)
    # The sims serve the run's own task (its zones and cost), not the task's defaults.
    task_fields = {k: config[k] for k in TASK_FIELDS if k != "task" and config.get(k) is not None}
    graph = training_graph(task, num_envs=args.num_envs, seed=SIM_SEED, out_dir=str(train_dir),
                           train=task_fields)
    graph["ready_timeout"] = READY_TIMEOUT_S
    for node in graph["nodes"]:
        exe, params = node["executable"], node["params"]
        if exe == "chpo-learner":
            node["params"] = {"out_dir": str(train_dir), "config_json": str(config_path),
                              "resume": str(checkpoint.resolve()), "tensorboard": False,
                              "max_epochs": start_epoch + args.epochs, "stats_period": 0.0}
        elif exe == "chpo-policy":
            node["params"] = {"mode": "train", "config_json": str(config_path),
                              "checkpoint": str(checkpoint.resolve()), "stats_period": 0.0}
        else:  # the sims and the recorder
            params["stats_period"] = 0.0
    t0 = time.perf_counter()
    code = launch(graph, out, "train", args.timeout)
    train_seconds = time.perf_counter() - t0
    trained = train_dir / "checkpoint.pt"
    if code != 0 or not trained.is_file():
        print(f"chpo_ros.tools.ros_demo: training through the nodes failed (exit {code}); see "
              f"{out / 'train.log'}", file=sys.stderr)
        return 1
    new_epoch = int(load_checkpoint(trained)["counters"]["epoch"])
    print(f"  trained to epoch {new_epoch} in {train_seconds:.0f} s "
          f"({steps / train_seconds:.0f} env steps/s including start-up and updates)")

    # -- 2. evaluation through the nodes --------------------------------------------------
    per_env = args.episodes // args.eval_envs
    seed = eval_seed(EVAL_SEED)
    episodes_json = (out / "eval_episodes.json").resolve()
    episodes_json.unlink(missing_ok=True)
    print(f"\nROS 2: evaluating {trained} through the nodes: {args.eval_envs} lockstep sim(s) x "
          f"{per_env} held-out episodes (seeds {seed}...{seed + args.episodes - 1}), "
          f"deterministic policy", flush=True)
    graph = evaluation_graph(str(trained), num_envs=args.eval_envs, seed=seed, episodes=per_env,
                             sim={"seed_stride": args.eval_envs, "stats_period": 0.0})
    for node in graph["nodes"]:
        if node["executable"] == "chpo-policy":
            node["params"].update(episodes_json=str(episodes_json), stats_period=0.0)
    t0 = time.perf_counter()
    code = launch(graph, out, "eval", args.timeout)
    eval_seconds = time.perf_counter() - t0
    if code != 0 or not episodes_json.is_file():
        print(f"chpo_ros.tools.ros_demo: evaluation through the nodes failed (exit {code}); see "
              f"{out / 'eval.log'}", file=sys.stderr)
        return 1
    records = headless_order(json.loads(episodes_json.read_text())["episodes"], args.eval_envs)
    through_nodes = summarize(records)

    # -- 3. the table ---------------------------------------------------------------------
    train_cfg = TrainConfig.from_dict(config)
    cost_limits = tuple(train_cfg.cost_limits)
    task_obj = make_task(train_cfg.task, **train_cfg.task_kwargs())
    headless, batch = evaluate(load_policy(trained), task_obj, args.episodes, seed=EVAL_SEED,
                               cost_limits=cost_limits)
    same = sum(1 for i, r in enumerate(records)
               if i < len(batch.returns) and math.isclose(r["return"], batch.returns[i],
                                                          rel_tol=1e-6, abs_tol=1e-6)
               and r["length"] == batch.lengths[i])
    rows: list[tuple[str, dict[str, Any]]] = []
    demo_summary = run / "demo_summary.json"
    if demo_summary.is_file():
        before = json.loads(demo_summary.read_text()).get("CHPO (deterministic)")
        if before:
            rows.append((f"headless demo (epoch {start_epoch}), headless eval", before))
    rows.append((f"+{args.epochs} epochs via ROS, headless eval", headless))
    rows.append((f"+{args.epochs} epochs via ROS, eval via ROS", through_nodes))
    print(f"\nheld-out evaluation, {args.episodes} episodes (seeds {seed}..."
          f"{seed + args.episodes - 1}), cost limit {cost_limits[0]}, deterministic:")
    print(f"{'policy':44s} {'reward':>16s} {'episodic cost':>16s} {'success':>8s}")
    for label, s in rows:
        print(f"{label:44s} {s['reward_mean']:7.3f} ± {s['reward_std']:6.3f} "
              f"{s['cost_mean']:7.3f} ± {s['cost_std']:6.3f} {s['success_rate']:8.2f}")
    print(f"episodes with the same return and length through the nodes as headless: "
          f"{same}/{args.episodes}")
    summary = {"start_epoch": start_epoch, "epochs": args.epochs, "num_envs": args.num_envs,
               "train_env_steps": steps, "train_seconds": train_seconds,
               "eval_seconds": eval_seconds, "episodes_matching_headless": same,
               "rows": dict(rows)}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"\nwrote {out}/summary.json, {out}/train/ (checkpoint.pt, progress.csv, bag), "
          f"{out}/eval_episodes.json in {time.perf_counter() - started:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

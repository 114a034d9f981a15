"""One training run with held-out evaluations at budget milestones (binding-limit research).

Trains ``TrainConfig(**fields)`` to the last milestone, stopping at each earlier one to
evaluate the policy of that moment on the run's held-out set (``--eval-episodes`` episodes,
eval seed ``--eval-seed``, deterministic actions; seeds disjoint from every training seed)
and writing ``eval_<steps>.json``; before the last milestone it keeps that moment's
checkpoint as ``at_<steps>/checkpoint.pt`` (``chpo eval --run OUT/at_<steps>``).
Stopping and resuming is bit-identical to an uninterrupted run, so the last milestone is
the run a plain ``chpo train`` gives; rerunning the same command continues an interrupted
probe.

    .venv/bin/python benchmarks/binding_probe.py --out runs/probe \\
        --milestones 1000000,2000000 task=moving algo=chpo num_zones=8 cost_mode=inside
"""

from __future__ import annotations

import argparse
import ast
import json
import math
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from chpo_core.algos import load_actor  # noqa: E402
from chpo_core.checkpoint import load_checkpoint  # noqa: E402
from chpo_core.config import TrainConfig  # noqa: E402
from chpo_core.evaluation import evaluate  # noqa: E402
from chpo_core.tasks import make_task  # noqa: E402
from chpo_core.training import train  # noqa: E402


def parse_fields(pairs: list[str]) -> dict:
    fields = {}
    for pair in pairs:
        key, _, text = pair.partition("=")
        try:
            value = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            value = text
        fields[key] = tuple(value) if isinstance(value, list) else value
    if "cost_limit" in fields:
        fields["cost_limits"] = (float(fields.pop("cost_limit")),)
    return fields


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--milestones", required=True,
                        help="comma-separated env-step budgets, e.g. 1000000,2000000")
    # 300, not chpo train's 40: a held-out cost on these tasks has a spread of about 3.7 per
    # episode, so a 40-episode mean is off by 0.6 or more one time in three (docs/binding.md)
    parser.add_argument("--eval-episodes", type=int, default=300)
    parser.add_argument("--eval-seed", type=int, default=None,
                        help="eval seed (default: the training seed, as chpo train does)")
    parser.add_argument("fields", nargs="*", help="TrainConfig fields as key=value")
    args = parser.parse_args(argv)
    out = Path(args.out)
    fields = parse_fields(args.fields)
    fields.setdefault("torch_threads", 1)
    milestones = sorted(int(m) for m in args.milestones.split(","))
    config = TrainConfig(**fields, total_steps=milestones[-1])
    steps_per_epoch = config.steps_per_epoch
    for milestone in milestones:
        epochs = math.ceil(milestone / steps_per_epoch)
        target = out / f"eval_{milestone}.json"
        if target.exists():
            continue
        resume = (out / "checkpoint.pt").exists()
        train(None if resume else config, out, resume=resume, progress=False,
              max_epochs=epochs, tensorboard=False)
        state = load_checkpoint(out / "checkpoint.pt")
        if milestone != milestones[-1]:
            (out / f"at_{milestone}").mkdir(exist_ok=True)
            shutil.copyfile(out / "checkpoint.pt", out / f"at_{milestone}" / "checkpoint.pt")
        cfg = TrainConfig.from_dict(state["config"])
        task = make_task(cfg.task, **cfg.task_kwargs())
        seed = cfg.seed if args.eval_seed is None else args.eval_seed
        summary, _ = evaluate(load_actor(state), task, args.eval_episodes, seed=seed,
                              cost_limits=cfg.cost_limits)
        summary.update(env_steps=state["counters"]["global_step"], algo=cfg.algo,
                       task=cfg.task)
        target.write_text(json.dumps(summary, indent=2))
        print(f"{out.name} {milestone:>9,d}: reward {summary['reward_mean']:.3f} +- "
              f"{summary['reward_std']:.3f}  cost {summary['cost_mean']:.3f} +- "
              f"{summary['cost_std']:.3f}  success {summary['success_rate']:.3f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

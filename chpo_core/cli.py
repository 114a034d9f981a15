"""The ``chpo`` command: ``chpo train``, ``chpo eval`` and ``chpo sweep``.

    chpo train --task moving --algo chpo --cost-limit 1.0 --seed 0 --out runs/moving
    chpo train --resume runs/moving
    chpo train --resume runs/moving --total-steps 3000000   # the same run, a longer budget
    chpo train --out runs/moving --overwrite ...   # start runs/moving again from epoch 0
    chpo eval --run runs/moving --episodes 40 --seed 1 --json eval.json [--stochastic]
              [--render DIR]
    chpo sweep benchmarks/table1.yaml --out runs/table1 [--workers 2] [--backend ray]
               [--only task=parking]

Every field of :class:`chpo_core.config.TrainConfig` is a ``chpo train`` flag, its help
text being the field's docstring and its allowed values; ``chpo train --help`` groups them
by family (:data:`chpo_core.config.FAMILIES`: which algorithms read them). Bad input ends
with one line naming the flag, field or file: exit code 2 for arguments (a bad value,
``--out`` on a folder that holds a run), 1 for a damaged or foreign file
(:class:`chpo_core.checkpoint.CheckpointError`, :class:`chpo_core.training.ProgressError`).
"""

from __future__ import annotations

import argparse
import json
import sys
import typing
from pathlib import Path
from typing import Any

from chpo_core.config import FAMILIES, TrainConfig, config_fields

FLAG_ALIASES = {"cost_limits": ["--cost-limit"]}
CONFIG_FIELDS = tuple(f for f in config_fields() if f.name != "extra")
"""The ``chpo train`` flags: every TrainConfig field but ``extra`` (free-form notes)."""


def _add_config_flags(parser: argparse.ArgumentParser) -> None:
    """One flag per config field, in one argument group per family (which says which
    algorithms read it); the help text is the field's docstring."""
    groups = {fam.name: parser.add_argument_group(
        f"{fam.title} options, read by {', '.join(fam.algos)}") for fam in FAMILIES}
    for f in CONFIG_FIELDS:
        names = ["--" + f.name.replace("_", "-"), *FLAG_ALIASES.get(f.name, [])]
        allowed = f.constraints.describe()
        help_text = f"{f.help} (default: {f.default}{'; ' + allowed if allowed else ''})"
        add = groups[f.family].add_argument
        if f.type is bool:
            add(*names, dest=f.name, action=argparse.BooleanOptionalAction, default=None,
                help=help_text)
        elif typing.get_origin(f.type) is tuple:
            add(*names, dest=f.name, type=typing.get_args(f.type)[0], nargs="+", default=None,
                help=help_text)
        else:
            add(*names, dest=f.name, type=f.type, default=None, help=help_text)


def _config_from_args(args: argparse.Namespace) -> TrainConfig:
    given = {f.name: getattr(args, f.name) for f in CONFIG_FIELDS
             if getattr(args, f.name, None) is not None}
    return TrainConfig(**given)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="chpo", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    train = sub.add_parser("train", help="train CHPO or a baseline (--algo) on a task")
    train.add_argument("--out", help="run folder (created)")
    train.add_argument("--resume", metavar="DIR", help="continue the run in DIR")
    train.add_argument("--overwrite", action="store_true",
                       help="start again from epoch 0 in an --out DIR that holds a run "
                            "(refused without it)")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_config_flags(train)
    ev = sub.add_parser("eval", help="evaluate a run's final policy on held-out seeds")
    ev.add_argument("--run", required=True, help="run folder with checkpoint.pt")
    ev.add_argument("--episodes", type=int, default=40, help="episodes to run")
    ev.add_argument("--seed", type=int, default=1,
                    help="evaluation seed (episode i uses 1000000 + 1000 seed + i)")
    ev.add_argument("--stochastic", action="store_true",
                    help="sample actions instead of argmax / mean")
    ev.add_argument("--json", help="write the summary to this file")
    ev.add_argument("--render", metavar="DIR", help="write trajectory PNGs of the episodes")
    sw = sub.add_parser("sweep", help="train and evaluate a grid of runs (resumable; "
                        "docs/sweeps.md)")
    sw.add_argument("grid", help="grid file (YAML): base, grid and eval sections")
    sw.add_argument("--out", required=True, help="sweep folder: one run folder per run, "
                    "results.json, results.md")
    sw.add_argument("--workers", type=int, default=None,
                    help="runs at a time (default: this machine's cores; with --ray-address, "
                    "the cluster's CPUs)")
    sw.add_argument("--backend", choices=("local", "ray"), default="local",
                    help="local worker processes, or Ray tasks (pip install 'chpo[ray]')")
    sw.add_argument("--ray-address", metavar="ADDR", default=None,
                    help="join this Ray cluster (DIR on storage every node shares) instead of "
                    "starting a local Ray instance")
    sw.add_argument("--only", action="append", default=[], metavar="KEY=V1,V2",
                    help="run only the runs with these grid values (repeatable; the keys "
                    "and values as in run names, e.g. --only task=parking,sliding)")
    return parser


def _train(args: argparse.Namespace) -> int:
    from chpo_core.training import train

    if args.resume and args.out:
        print("chpo train: give --out DIR (a new run) or --resume DIR, not both",
              file=sys.stderr)
        return 2
    if args.resume:
        given = [f"--{f.name.replace('_', '-')}" for f in CONFIG_FIELDS
                 if getattr(args, f.name) is not None and f.name != "total_steps"]
        if given:
            print(f"chpo train: --resume takes the run's config.json; {', '.join(given)} "
                  "would be ignored (edit config.json instead; --total-steps N extends the "
                  "budget)", file=sys.stderr)
            return 2
        out = Path(args.resume)
        return _run_training(lambda: train(None, out, resume=True,
                                           progress=not args.no_progress,
                                           total_steps=args.total_steps), "train", out)
    if not args.out:
        print("chpo train: --out DIR is required (or --resume DIR)", file=sys.stderr)
        return 2
    try:
        config = _config_from_args(args)
    except ValueError as err:
        print(f"chpo train: {err}", file=sys.stderr)
        return 2
    out = Path(args.out)
    return _run_training(lambda: train(config, out, progress=not args.no_progress,
                                       overwrite=args.overwrite), "train", out)


def _run_training(run: Any, command: str, out: Path) -> int:
    """``run()``, with the run folder's refusals (exit 2) and damaged files (exit 1)
    reported as one line instead of a traceback."""
    from chpo_core.checkpoint import CheckpointError
    from chpo_core.training import ProgressError, RunFolderError

    try:
        result = run()
    except RunFolderError as err:
        print(f"chpo {command}: {err}", file=sys.stderr)
        return 2
    except (CheckpointError, ProgressError) as err:
        print(f"chpo {command}: {err}", file=sys.stderr)
        return 1
    if "eval" in result:
        _print_eval(result["eval"])
    print(f"run folder: {out}")
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from chpo_core.sweep import SweepError, load_grid, parse_only, run_sweep

    try:
        sweep = load_grid(args.grid)
        failed = run_sweep(sweep, args.out, workers=args.workers, backend=args.backend,
                           ray_address=args.ray_address, only=parse_only(args.only))
    except SweepError as err:
        print(f"chpo sweep: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("chpo sweep: interrupted; the same command continues the sweep", file=sys.stderr)
        return 130
    return 1 if failed else 0


def _eval(args: argparse.Namespace) -> int:
    from chpo_core.checkpoint import CheckpointError

    if args.episodes < 1:
        print(f"chpo eval: --episodes must be >= 1, got {args.episodes}", file=sys.stderr)
        return 2
    if args.seed < 0:
        print(f"chpo eval: --seed must be >= 0, got {args.seed}", file=sys.stderr)
        return 2
    try:
        return _evaluate_run(args)
    except CheckpointError as err:
        print(f"chpo eval: {err}", file=sys.stderr)
        return 1


def _evaluate_run(args: argparse.Namespace) -> int:
    from chpo_core.evaluation import evaluate_run
    from chpo_core.files import write_atomic

    summary, batch = evaluate_run(args.run, args.episodes, seed=args.seed,
                                  stochastic=args.stochastic, record=bool(args.render))
    _print_eval(summary)
    if args.json:
        write_atomic(args.json, json.dumps(summary, indent=2))
    if args.render:
        from chpo_core.render import plot_trajectory

        for i in range(min(args.episodes, 10)):
            title = (f"{summary['algo']} on {summary['task']}, eval episode {i}: return "
                     f"{batch.returns[i]:.2f}, cost {batch.costs[i].sum():.1f}")
            plot_trajectory(batch.scenes[i], batch.positions[i],
                            Path(args.render) / f"episode{i}.png", title=title,
                            footprints=batch.footprints[i] if batch.footprints else None)
    return 0


def _print_eval(summary: dict[str, Any]) -> None:
    print(f"eval over {summary['episodes']} episodes "
          f"({'deterministic' if summary['deterministic'] else 'stochastic'}): "
          f"reward {summary['reward_mean']:.3f} ± {summary['reward_std']:.3f}, "
          f"cost {summary['cost_mean']:.3f} ± {summary['cost_std']:.3f} "
          f"(limit {summary.get('cost_limit')}), success {summary['success_rate']:.2f}")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "train":
        return _train(args)
    if args.command == "sweep":
        return _sweep(args)
    return _eval(args)


if __name__ == "__main__":
    raise SystemExit(main())

"""Learning curves of probe runs: training reward and episodic cost against env steps, with
the cost limit drawn (the binding-limit research, docs/binding.md).

    .venv/bin/python benchmarks/binding_curves.py --limit 1 --out PNG LABEL=RUN [LABEL=RUN ...]

Each curve is a run's ``progress.csv`` (the training episodes that ended in each epoch),
smoothed by a trailing mean over ``--smooth`` epochs; a run's held-out evaluations at its
milestones (``eval_<steps>.json``, from ``binding_probe.py``) are drawn as markers.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from table1_report import read_curve


def milestones(run: Path) -> list[tuple[int, dict]]:
    found = [(int(p.stem.split("_")[1]), json.loads(p.read_text()))
             for p in run.glob("eval_*.json") if p.stem.split("_")[1].isdigit()]
    return sorted(found, key=lambda item: item[0])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="LABEL=RUN folders")
    parser.add_argument("--limit", type=float, required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--smooth", type=int, default=10)
    parser.add_argument("--title", default="")
    args = parser.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for i, item in enumerate(args.runs):
        label, _, path = item.partition("=")
        if not path:
            parser.error(f"runs: {item!r} is not LABEL=RUN")
        run = Path(path)
        color = plt.get_cmap("tab10")(i)
        for ax, key, summary in ((axes[0], "charts/episodic_return", "reward_mean"),
                                 (axes[1], "charts/episodic_cost", "cost_mean")):
            steps, values = read_curve(run, key, args.smooth)
            ax.plot(steps, values, color=color, lw=1.2, label=label)
            for at, result in milestones(run):
                ax.plot(at, result[summary], "o", color=color, ms=5, mec="k", mew=0.5)
    axes[1].axhline(args.limit, color="k", ls="--", lw=1, label=f"limit {args.limit:g}")
    axes[0].set_ylabel("training episodic reward")
    axes[1].set_ylabel("training episodic cost")
    for ax in axes:
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
    axes[1].set_yscale("symlog", linthresh=1.0)
    axes[1].legend(fontsize=8)
    fig.suptitle(args.title or f"limit {args.limit:g}; dots: held-out evaluations", fontsize=10)
    fig.tight_layout()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

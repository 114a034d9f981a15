"""Table 1 and the paper's figures from a ``chpo sweep`` folder (docs/sweeps.md).

    .venv/bin/python benchmarks/table1_report.py runs/table1 [--out benchmarks/results]
    .venv/bin/python benchmarks/table1_report.py SOURCE [SOURCE ...] [--grid GRID.yaml] --out DIR

Reads ``SWEEP/results.json`` (one row per finished run, with each run's held-out episodes)
and every run's ``progress.csv``; writes into ``--out`` (default: the first sweep folder).
Several sources make one table: sweep folders (e.g. parts of one grid run on several
machines) and rows files (a ``results.json`` or an earlier ``table1.json`` whose run folders
are gone; their runs are in the table but have no curves). A run in two sources is an error.
``--grid`` counts the finished runs against a whole grid file, per task. Writes:

* ``table1.md``: rows task x cost limit, columns methods; each cell the reward and the cost,
  mean ± std over the pooled held-out episodes of all seeds (3 seeds x 40 = 120 in Table 1),
  a check mark where the mean cost is within the limit, the best reward among the methods
  within the limit in bold, and CHPO's realised C/A ratio (mean over seeds);
* ``table1.json``: the rows the table was made from (``results.json``'s, per run);
* ``curves_TASK.png``: training reward and cost against env steps per method, mean over
  seeds with a ± 1 std band, one column per limit, the limit dashed (Figs. 2, 4, 5); drawn
  only when every run of the task has its ``progress.csv`` at hand, so that a figure never
  shows a silent subset (an earlier figure is then left as it is, and the report says so);
* ``chpo_vs_hpo.png``: CHPO against HPO on every task whose CHPO and HPO runs all have
  their ``progress.csv``, at limit 1 or the lowest one (Figs. 3, 6);
* ``ca_study.png``: held-out reward and cost of every CHPO run against its realised C/A ratio
  (Figs. 7, 8; the ratios come from ``switch_margin``, docs/sweeps.md).

HPO ignores the limit while training, so its runs stand in every limit row of their task
unless the sweep ran HPO at that very limit.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import functools
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

METHODS = ("chpo", "hppo-lag", "paddpg-lag", "pdqn-rco", "hpo")
"""Column order: the paper's four methods, then the unconstrained ablation."""
LABELS = {"chpo": "CHPO", "hppo-lag": "HPPO-Lag", "paddpg-lag": "PADDPG-Lag",
          "pdqn-rco": "PDQN-Rco", "hpo": "HPO"}
TASKS = ("moving", "sliding", "hardmove", "parking")
LIMIT_FREE = ("hpo",)
"""Methods whose training does not depend on the cost limit."""
CHECK = "✓"
PAPER_CHPO_COST = {("sliding", 1.0): 0.92, ("sliding", 1.5): 1.24, ("sliding", 2.0): 1.93,
                   ("hardmove", 1.0): 0.97, ("hardmove", 1.5): 1.48, ("hardmove", 2.0): 1.73}
"""The paper's Table 1 figures this project has: CHPO's mean held-out cost on Sliding and
HardMove. The paper's other cells (rewards, Moving, Parking, the baselines) are not available
to the project, so the table leaves them out rather than guess them."""


def load_rows(source: Path) -> list[dict[str, Any]]:
    """The rows of a sweep folder (its ``results.json``) or of a rows file."""
    path = source / "results.json" if source.is_dir() else source
    if not path.exists():
        raise SystemExit(f"{path} not found: run chpo sweep first")
    rows = json.loads(path.read_text())
    if not isinstance(rows, list):
        raise SystemExit(f"{path}: expected a list of run rows, got {type(rows).__name__}")
    for row in rows:
        for key in ("task", "algo", "cost_limit", "episode_returns", "episode_costs"):
            if key not in row:
                raise SystemExit(f"{path}: row {row.get('run')} has no {key!r} (a sweep made "
                                 "before per-episode results were kept: rerun its eval)")
    return rows


def load_sources(sources: Sequence[Path]) -> tuple[list[dict[str, Any]], dict[str, Path]]:
    """The rows of every source, and the run folder of each row that has one.

    A run's folder is ``SWEEP/NAME`` for a sweep folder's rows; a rows file's runs have none.
    The same run name in two sources is an error: the table would count its episodes twice.
    """
    rows: list[dict[str, Any]] = []
    folders: dict[str, Path] = {}
    origin: dict[str, Path] = {}
    for source in sources:
        for row in load_rows(source):
            name = row.get("run")
            if name in origin:
                raise SystemExit(f"run {name!r} is in both {origin[name]} and {source}: "
                                 "drop one of them (a run may count once)")
            origin[name] = source
            rows.append(row)
            if source.is_dir():
                folders[name] = source / name
    return rows, folders


@functools.lru_cache(maxsize=4)
def grid_runs(grid: Path) -> list[tuple[str, str]]:
    """``(run name, task)`` of every run of a grid file, in its order (read once per report:
    the rows' order and the progress line both use it)."""
    from chpo_core.sweep import load_grid

    return [(spec.name, spec.config.task) for spec in load_grid(grid).runs]


def _ordered(values: Sequence[Any], order: Sequence[Any]) -> list[Any]:
    present = set(values)
    return [v for v in order if v in present] + sorted(present - set(order), key=str)


def cell_runs(rows: Sequence[dict[str, Any]], task: str, limit: float, algo: str
              ) -> list[dict[str, Any]]:
    """The runs of one table cell (see the module docstring for HPO)."""
    same = [r for r in rows if r["task"] == task and r["algo"] == algo]
    exact = [r for r in same if r["cost_limit"] == limit]
    if exact or algo not in LIMIT_FREE or not same:
        return exact
    first = same[0]["cost_limit"]  # the limit HPO was run at, logged only
    return [r for r in same if r["cost_limit"] == first]


def pooled(runs: Sequence[dict[str, Any]], limit: float) -> dict[str, Any]:
    """Mean ± std of reward and cost over the pooled episodes of ``runs``."""
    returns = np.concatenate([np.asarray(r["episode_returns"], dtype=float) for r in runs])
    costs = np.concatenate([np.asarray(r["episode_costs"], dtype=float) for r in runs])
    ca = [r["ca_ratio"] for r in runs if r.get("ca_ratio") is not None]
    return {"reward_mean": float(returns.mean()), "reward_std": float(returns.std()),
            "cost_mean": float(costs.mean()), "cost_std": float(costs.std()),
            "episodes": len(returns), "seeds": len(runs),
            "within": bool(costs.mean() <= limit),
            "ca_ratio": float(np.mean(ca)) if ca else None}


def table(rows: Sequence[dict[str, Any]]) -> tuple[list[str], list[float], list[str],
                                                   dict[tuple[str, float, str], dict[str, Any]]]:
    """Tasks, limits and methods present, and the pooled cell of each (task, limit, algo)."""
    tasks = _ordered([r["task"] for r in rows], TASKS)
    methods = _ordered([r["algo"] for r in rows], METHODS)
    limits = sorted({float(r["cost_limit"]) for r in rows if r["algo"] not in LIMIT_FREE}
                    or {float(r["cost_limit"]) for r in rows})
    cells = {}
    for task in tasks:
        for limit in limits:
            for algo in methods:
                runs = cell_runs(rows, task, limit, algo)
                if runs:
                    cells[task, limit, algo] = pooled(runs, limit)
    return tasks, limits, methods, cells


def _progress(rows: Sequence[dict[str, Any]], sources: Sequence[Path],
              grid: Path | None) -> str:
    """``N of M runs finished`` (M from ``grid`` or the one sweep's ``sweep.json``), dated,
    with the per-task counts against ``grid``."""
    today = datetime.date.today().isoformat()
    if grid is not None:
        runs = grid_runs(grid)
        have = {r["run"] for r in rows}
        done = sum(name in have for name, _ in runs)
        tasks = _ordered([t for _, t in runs], TASKS)
        per_task = ", ".join(
            f"{t} {sum(n in have for n, tt in runs if tt == t)} of "
            f"{sum(tt == t for _, tt in runs)}" for t in tasks)
        state = "complete" if done == len(runs) else "a partial result"
        return (f"{done} of the {len(runs)} runs of `{grid.name}` finished by {today} "
                f"({state}; {per_task})")
    total = None
    if len(sources) == 1 and sources[0].is_dir():
        try:
            total = len(json.loads((sources[0] / "sweep.json").read_text())["runs"])
        except (OSError, ValueError, KeyError, TypeError):
            total = None
    if total is None:
        return f"{len(rows)} finished runs on {today}"
    state = "complete" if len(rows) == total else "a partial result"
    return f"{len(rows)} of its {total} runs finished on {today} ({state})"


def _sources_text(sources: Sequence[Path]) -> str:
    folders = [f"`{s}`" for s in sources if s.is_dir()]
    files = [f"`{s}`" for s in sources if not s.is_dir()]
    parts = ([", ".join(folders)] if folders else []) + (
        [f"the rows of {', '.join(files)} (runs without their folders, so without curves)"]
        if files else [])
    return " and ".join(parts)


def table_markdown(rows: Sequence[dict[str, Any]], sources: Path | Sequence[Path],
                   grid: Path | None = None) -> str:
    sources = [sources] if isinstance(sources, Path) else list(sources)
    tasks, limits, methods, cells = table(rows)
    episodes = sorted({c["episodes"] for c in cells.values()})
    seeds = sorted({c["seeds"] for c in cells.values()})
    lines = [
        "# Table 1: held-out reward and cost", "",
        f"From {_sources_text(sources)}: {_progress(rows, sources, grid)}. "
        "Each cell: reward / cost, mean ± std over "
        f"the pooled held-out episodes of every seed ({'/'.join(map(str, episodes))} episodes "
        f"from {'/'.join(map(str, seeds))} seeds); {CHECK}: the mean cost is within the limit; "
        "**bold**: the best reward among the methods within the limit. HPO ignores the limit "
        "in training. C/A: CHPO's realised ratio of cost updates, mean over seeds. Paper: "
        "CHPO's mean cost in the paper's Table 1, where the project has it (Sliding and "
        "HardMove; the paper's other figures are not available to the project). A cell "
        "with fewer seeds than the others is a partial result of a sweep still running.", "",
        "| task | limit | " + " | ".join(LABELS.get(m, m) for m in methods)
        + (" | CHPO C/A | paper: CHPO cost |" if "chpo" in methods else " |"),
        "|---|---:|" + "---:|" * (len(methods) + 2 * ("chpo" in methods))]
    for task in tasks:
        for limit in limits:
            present = {m: cells[task, limit, m] for m in methods if (task, limit, m) in cells}
            if not present:
                continue
            within = [c["reward_mean"] for c in present.values() if c["within"]]
            best = max(within) if within else None
            row = [task, f"{limit:g}"]
            for m in methods:
                c = present.get(m)
                if c is None:
                    row.append("")
                    continue
                reward = f"{c['reward_mean']:.2f} ± {c['reward_std']:.2f}"
                if c["reward_mean"] == best:  # the same pooled numbers: exact ties are ties
                    reward = f"**{reward}**"
                cost = f"{c['cost_mean']:.2f} ± {c['cost_std']:.2f}" + (
                    f" {CHECK}" if c["within"] else "")
                partial = (f" ({c['seeds']} of {max(seeds)} seeds)"
                           if c["seeds"] < max(seeds) else "")
                row.append(f"{reward} / {cost}{partial}")
            if "chpo" in methods:
                ca = present.get("chpo", {}).get("ca_ratio")
                row.append("" if ca is None else f"{ca:.2f}")
                paper = PAPER_CHPO_COST.get((task, limit))
                row.append("" if paper is None else f"{paper:.2f}")
            lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- figures


def read_curve(run: Path, key: str, smooth: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """Env steps and a trailing ``smooth``-epoch mean of one progress column (NaN-aware)."""
    with open(run / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    steps = np.array([float(r["global_step"]) for r in rows])
    values = np.array([float(r[key]) if r.get(key) not in (None, "") else np.nan for r in rows])
    out = np.full_like(values, np.nan)
    for i in range(len(values)):
        window = values[max(0, i + 1 - smooth): i + 1]
        if np.isfinite(window).any():
            out[i] = np.nanmean(window)
    return steps, out


def seed_band(folders: dict[str, Path], runs: Sequence[dict[str, Any]], key: str
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Mean and std over seeds of a progress column, on the epochs every seed has."""
    curves = [read_curve(folders[r["run"]], key) for r in runs if has_curve(folders, r)]
    if not curves:
        return None
    n = min(len(steps) for steps, _ in curves)
    stacked = np.stack([values[:n] for _, values in curves])
    return curves[0][0][:n], np.nanmean(stacked, axis=0), np.nanstd(stacked, axis=0)


def has_curve(folders: dict[str, Path], row: dict[str, Any]) -> bool:
    folder = folders.get(row["run"])
    return folder is not None and (folder / "progress.csv").exists()


def _without_curves(rows: Sequence[dict[str, Any]], folders: dict[str, Path]) -> int:
    return sum(not has_curve(folders, r) for r in rows)


def _env_steps_axis(ax: Any) -> None:
    """A curve's x axis: env steps in 100k / 1M (labels that fit), with a grid."""
    from matplotlib.ticker import EngFormatter

    ax.set_xlabel("env steps")
    ax.xaxis.set_major_formatter(EngFormatter())
    ax.grid(alpha=0.3)


def _plot_band(ax: Any, band: tuple[np.ndarray, np.ndarray, np.ndarray] | None, label: str,
               color: Any) -> None:
    if band is None:
        return
    steps, mean, std = band
    ax.plot(steps, mean, color=color, label=label, lw=1.3)
    ax.fill_between(steps, mean - std, mean + std, color=color, alpha=0.2, lw=0)


def plot_task_curves(rows: Sequence[dict[str, Any]], folders: dict[str, Path], out: Path,
                     notes: list[str]) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks, limits, methods, _ = table(rows)
    colors = dict(zip(METHODS, plt.get_cmap("tab10").colors, strict=False))
    written = []
    for task in tasks:
        task_rows = [r for r in rows if r["task"] == task]
        missing = _without_curves(task_rows, folders)
        if missing:
            notes.append(f"curves_{task}.png not drawn: {missing} of the task's "
                         f"{len(task_rows)} runs have no progress.csv at hand")
            continue
        fig, axes = plt.subplots(2, len(limits), figsize=(4.2 * len(limits), 6.4),
                                 squeeze=False)
        for j, limit in enumerate(limits):
            for m in methods:
                runs = cell_runs(rows, task, limit, m)
                for i, key in enumerate(("charts/episodic_return", "charts/episodic_cost")):
                    _plot_band(axes[i][j], seed_band(folders, runs, key),
                               f"{LABELS.get(m, m)} ({len(runs)} seeds)", colors.get(m))
            axes[1][j].axhline(limit, color="k", ls="--", lw=1, label=f"limit {limit:g}")
            axes[0][j].set_title(f"{task}, limit {limit:g}: reward")
            axes[1][j].set_title(f"{task}, limit {limit:g}: cost")
            for ax in axes[:, j]:
                _env_steps_axis(ax)
        axes[1][0].legend(fontsize=7)
        fig.tight_layout()
        path = out / f"curves_{task}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        written.append(path)
    return written


def plot_chpo_vs_hpo(rows: Sequence[dict[str, Any]], folders: dict[str, Path], out: Path,
                     notes: list[str]) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks, limits, _, _ = table(rows)
    limit = 1.0 if 1.0 in limits else limits[0]
    tasks = [t for t in tasks if any(r["task"] == t and r["algo"] == "hpo" for r in rows)
             and any(r["task"] == t and r["algo"] == "chpo" for r in rows)]
    for task in list(tasks):
        shown = cell_runs(rows, task, limit, "chpo") + cell_runs(rows, task, limit, "hpo")
        if missing := _without_curves(shown, folders):
            notes.append(f"chpo_vs_hpo.png leaves out {task}: {missing} of its {len(shown)} "
                         "CHPO and HPO runs have no progress.csv at hand")
            tasks.remove(task)
    if not tasks:
        return None
    fig, axes = plt.subplots(2, len(tasks), figsize=(4.2 * len(tasks), 6.4), squeeze=False)
    for j, task in enumerate(tasks):
        for m, color in (("chpo", "tab:blue"), ("hpo", "tab:orange")):
            runs = cell_runs(rows, task, limit, m)
            for i, key in enumerate(("charts/episodic_return", "charts/episodic_cost")):
                _plot_band(axes[i][j], seed_band(folders, runs, key), LABELS[m], color)
        axes[1][j].axhline(limit, color="k", ls="--", lw=1, label=f"limit {limit:g}")
        axes[0][j].set_title(f"{task}: reward")
        axes[1][j].set_title(f"{task}: cost (limit {limit:g})")
        for ax in axes[:, j]:
            _env_steps_axis(ax)
    axes[1][0].legend(fontsize=7)
    fig.tight_layout()
    path = out / "chpo_vs_hpo.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_ca_study(rows: Sequence[dict[str, Any]], out: Path) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [r for r in rows if r["algo"] == "chpo" and r.get("ca_ratio") is not None
            and math.isfinite(r["ca_ratio"])]
    if not runs:
        return None
    tasks = _ordered([r["task"] for r in runs], TASKS)
    # One colour per switching threshold (limit + switch_margin, Algorithm 1's eta): what a
    # C/A study varies; a Table 1 row has margin 0, so there the colours are its limits.
    def threshold_of(r: dict[str, Any]) -> tuple[float, float]:
        return float(r["cost_limit"]), float(r.get("switch_margin", 0.0))

    groups = sorted({threshold_of(r) for r in runs})
    colors = dict(zip(groups, plt.get_cmap("viridis")(np.linspace(0, 0.85, len(groups))),
                      strict=True))
    thresholds = any(margin for _, margin in groups)
    fig, axes = plt.subplots(2, len(tasks), figsize=(4.2 * len(tasks), 6.4), squeeze=False)
    for j, task in enumerate(tasks):
        for limit, margin in groups:
            group = [r for r in runs
                     if r["task"] == task and threshold_of(r) == (limit, margin)]
            if not group:
                continue
            label = f"limit {limit:g}" + (f", threshold {limit + margin:g}" if thresholds else "")
            ca = [r["ca_ratio"] for r in group]
            for i, key in enumerate(("reward", "cost")):
                axes[i][j].errorbar(ca, [r[f"{key}_mean"] for r in group],
                                    yerr=[r[f"{key}_std"] for r in group], fmt="o", ms=4,
                                    capsize=2, color=colors[limit, margin], label=label)
        for limit in sorted({limit for limit, _ in groups}):
            axes[1][j].axhline(limit, color="grey", ls="--", lw=1)
        axes[0][j].set_title(f"{task}: held-out reward")
        axes[1][j].set_title(f"{task}: held-out cost")
        for ax in axes[:, j]:
            ax.set_xlabel("realised C/A ratio (cost updates / updates)")
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    path = out / "ca_study.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def report(sources: Path | Sequence[Path], out: Path | None = None, grid: Path | None = None,
           notes: list[str] | None = None) -> list[Path]:
    """Write the table, its rows and the figures; returns the files written. ``notes``
    receives a line for each figure left undrawn (runs without their progress)."""
    sources = [sources] if isinstance(sources, Path) else list(sources)
    if not sources:
        raise SystemExit("no source given: name a sweep folder or a rows file")
    out = out or sources[0]
    out.mkdir(parents=True, exist_ok=True)
    rows, folders = load_sources(sources)
    if not rows:
        raise SystemExit(f"{', '.join(map(str, sources))}: no finished run yet")
    if grid is not None:  # the grid's order, so the rows file reads like one sweep's
        order = {name: i for i, (name, _) in enumerate(grid_runs(grid))}
        rows.sort(key=lambda r: order.get(r["run"], len(order)))
    notes = notes if notes is not None else []
    (out / "table1.md").write_text(table_markdown(rows, sources, grid))
    (out / "table1.json").write_text(json.dumps(rows, indent=1) + "\n")
    written = [out / "table1.md", out / "table1.json",
               *plot_task_curves(rows, folders, out, notes)]
    for path in (plot_chpo_vs_hpo(rows, folders, out, notes), plot_ca_study(rows, out)):
        if path is not None:
            written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sources", type=Path, nargs="+",
                        help="chpo sweep folders and rows files (results.json, table1.json)")
    parser.add_argument("--out", type=Path,
                        help="output folder (default: the first source, a sweep folder)")
    parser.add_argument("--grid", type=Path,
                        help="the whole grid file, to count its finished runs per task")
    args = parser.parse_args(argv)
    if args.out is None and not args.sources[0].is_dir():
        parser.error("--out is needed when the first source is a rows file")
    notes: list[str] = []
    for path in report(args.sources, args.out, args.grid, notes):
        print(f"wrote {path}")
    for line in notes:
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

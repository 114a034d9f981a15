"""Training curves: reward and cost against env steps, the cost limit drawn (Figs. 2, 4, 5)."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path


def read_progress(path: str | Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def plot_curves(progress: str | Path, out: str | Path, cost_limits: Sequence[float],
                title: str | None = None, smooth: int = 5) -> Path:
    """Plot episodic reward, episodic cost (limit dashed) and the C/A ratio; save a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = read_progress(progress)
    steps = np.array([float(r["global_step"]) for r in rows])

    def series(key: str) -> np.ndarray:
        values = np.array([float(r[key]) if r.get(key) not in (None, "") else np.nan
                           for r in rows])
        if smooth > 1 and len(values) > 1:
            # Trailing mean over the last `smooth` epochs (fewer at the start), NaN-aware.
            valid = ~np.isnan(values)
            csum = np.concatenate([[0.0], np.cumsum(np.where(valid, values, 0.0))])
            ccount = np.concatenate([[0], np.cumsum(valid)])
            hi = np.arange(1, len(values) + 1)
            lo = np.maximum(0, hi - smooth)
            count = ccount[hi] - ccount[lo]
            values = np.where(count > 0, (csum[hi] - csum[lo]) / np.maximum(count, 1), np.nan)
        return values

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    axes[0].plot(steps, series("charts/episodic_return"), color="tab:blue")
    axes[0].set_title("episodic reward")
    cost_keys = [k for k in rows[0] if k.startswith("charts/episodic_cost")] if rows else []
    for i, key in enumerate(cost_keys):
        line = axes[1].plot(steps, series(key), label=key.removeprefix("charts/"))[0]
        if i < len(cost_limits):
            axes[1].axhline(cost_limits[i], color=line.get_color(), ls="--", lw=1,
                            label=f"limit {cost_limits[i]:g}")
    axes[1].set_title("episodic cost")
    axes[1].legend(fontsize=7)
    if rows and "lagrange/multiplier" in rows[0]:  # the Lagrangian baselines
        axes[2].plot(steps, [float(r["lagrange/multiplier"]) for r in rows], color="tab:red")
        axes[2].set_title("Lagrange multiplier")
    else:
        axes[2].plot(steps, [float(r["switch/ca_ratio"]) for r in rows], color="tab:red")
        cost_epochs = [float(r["global_step"]) for r in rows if r["switch/branch"] == "cost"]
        axes[2].plot(cost_epochs, [0.0] * len(cost_epochs), "|", color="tab:red", alpha=0.5,
                     label="cost update")
        axes[2].set_ylim(-0.05, 1.05)
        axes[2].set_title("C/A ratio (cost updates / updates)")
        axes[2].legend(fontsize=7)
    for ax in axes:
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out

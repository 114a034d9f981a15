"""Headless training runs: the run folder, logging, checkpoints, resume and the final eval.

``train(config, out)`` fills ``out/`` with:

* ``config.json``: the resolved config;
* ``progress.csv``: one row per epoch (env steps, wall time, episodic reward and cost, the
  cost estimate the switch used, the branch taken, the C/A ratio so far, losses, KL);
* ``tb/``: the same scalars as TensorBoard events;
* ``checkpoint.pt``: the latest resumable checkpoint (every ``checkpoint_every`` epochs and
  at the end; ``torch.load(weights_only=True)``);
* ``eval.json``: the held-out evaluation of the final policy (:mod:`chpo_core.evaluation`);
* ``curves.png``: reward and cost against env steps, with the cost limit drawn.

``train(..., resume=True)`` continues from ``checkpoint.pt``: progress rows written after
that checkpoint are dropped and recomputed, so a resumed run's rows and weights equal an
uninterrupted run's (wall-clock columns aside).
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from pathlib import Path
from typing import Any

from chpo_core.algos import make_algorithm
from chpo_core.checkpoint import load_checkpoint, save_checkpoint, write_text_atomic
from chpo_core.config import TrainConfig
from chpo_core.evaluation import evaluate

TIME_COLUMNS = ("time/elapsed", "time/steps_per_second", "time/rollout_s", "time/update_s")
"""Wall-clock columns (the only ones that differ between identical runs)."""


class ProgressLog:
    """``progress.csv`` plus TensorBoard; rows after ``keep_epochs`` are dropped on resume.

    The CSV is rewritten whole after every epoch through a temporary file and a rename, so a
    kill at any moment leaves the previous epoch's complete file: the rows a resume keeps are
    always epochs ``1 .. keep_epochs`` (checked), whatever was cut off after the checkpoint.
    """

    def __init__(self, out: Path, keep_epochs: int | None = None, tensorboard: bool = True):
        self.path = out / "progress.csv"
        self.rows: list[dict[str, Any]] = []
        if keep_epochs is not None and self.path.exists():
            with open(self.path, newline="") as f:
                self.rows = [r for r in csv.DictReader(f) if int(r["epoch"]) <= keep_epochs]
            epochs = [int(r["epoch"]) for r in self.rows]
            if epochs != list(range(1, keep_epochs + 1)):
                raise ValueError(f"{self.path}: the checkpoint is at epoch {keep_epochs} but the "
                                 f"file's epochs up to it are {_epoch_ranges(epochs)}; the run "
                                 "cannot be resumed with a contiguous log")
        self.writer = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            # Events are indexed by env step: drop those logged after the kept rows.
            purge = None
            if keep_epochs is not None:
                purge = int(self.rows[-1]["global_step"]) + 1 if self.rows else 0
            self.writer = SummaryWriter(str(out / "tb"), purge_step=purge)

    def append(self, row: dict[str, Any]) -> None:
        self.rows.append(row)
        text = io.StringIO()
        writer = csv.DictWriter(text, fieldnames=list(self.rows[0].keys()))
        writer.writeheader()
        writer.writerows(self.rows)
        write_text_atomic(self.path, text.getvalue())  # tiny; whole-or-nothing on a kill
        if self.writer is not None:
            for key, value in row.items():
                if isinstance(value, (int, float)) and key not in ("epoch", "global_step"):
                    self.writer.add_scalar(key, value, row["global_step"])
            if row.get("switch/branch") in ("reward", "cost"):
                self.writer.add_scalar("switch/cost_update",
                                       float(row["switch/branch"] == "cost"), row["global_step"])
            self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def _epoch_ranges(epochs: list[int]) -> str:
    """``[1, 2, 3, 7, 8]`` -> ``'1-3, 7-8'`` (for error messages)."""
    spans: list[list[int]] = []
    for epoch in epochs:
        if spans and epoch == spans[-1][1] + 1:
            spans[-1][1] = epoch
        else:
            spans.append([epoch, epoch])
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in spans) or "none"


def train(config: TrainConfig | None, out: str | Path, resume: bool = False,
          progress: bool = True, max_epochs: int | None = None,
          evaluate_at_end: bool = True, tensorboard: bool = True) -> dict[str, Any]:
    """Train (or resume) a run in ``out``; returns ``{"row": last row, "eval": summary}``.

    ``max_epochs`` stops early after that many epochs in total (to test resume).
    """
    out = Path(out)
    if resume:
        config = TrainConfig.from_dict(json.loads((out / "config.json").read_text()))
    elif config is None:
        raise ValueError("config is required unless resume=True")
    assert config is not None
    algo = make_algorithm(config)
    cfg = algo.config
    keep = None
    if resume:
        state = load_checkpoint(out / "checkpoint.pt")
        algo.load_state_dict(state)
        keep = algo.epoch
    else:
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
    log = ProgressLog(out, keep_epochs=keep if resume else 0, tensorboard=tensorboard)
    assert cfg.total_steps is not None
    total_epochs = math.ceil(cfg.total_steps / cfg.steps_per_epoch)
    if max_epochs is not None:
        total_epochs = min(total_epochs, max_epochs)
    bar = _progress_bar(progress, total_epochs * cfg.steps_per_epoch, algo.global_step)
    started = time.perf_counter()
    elapsed_before = float(log.rows[-1]["time/elapsed"]) if log.rows else 0.0
    row: dict[str, Any] = {}
    try:
        while algo.epoch < total_epochs:
            row = algo.train_epoch()
            elapsed = elapsed_before + time.perf_counter() - started
            row["time/elapsed"] = elapsed
            row["time/steps_per_second"] = algo.global_step / max(elapsed, 1e-9)
            log.append(row)
            if bar is not None:
                bar.update(cfg.steps_per_epoch)
                bar.set_postfix(_bar_fields(row))
            if algo.epoch % cfg.checkpoint_every == 0 or algo.epoch == total_epochs:
                save_checkpoint(algo.state_dict(), out / "checkpoint.pt")
    finally:
        if bar is not None:
            bar.close()
        log.close()
    result: dict[str, Any] = {"row": row, "epochs": algo.epoch, "global_step": algo.global_step}
    if evaluate_at_end and algo.epoch == math.ceil(cfg.total_steps / cfg.steps_per_epoch):
        summary, _ = evaluate(algo.actor, algo.task, cfg.eval_episodes, seed=cfg.seed,
                              cost_limits=cfg.cost_limits)
        last = row or (log.rows[-1] if log.rows else {})  # resumed with no epoch left: {}
        result["eval"] = finish_run(out, cfg, summary, last, algo.global_step)
    return result


def finish_run(out: str | Path, cfg: TrainConfig, summary: dict[str, Any],
               last_row: dict[str, Any], env_steps: int) -> dict[str, Any]:
    """Complete a trained run folder: the eval ``summary`` with the training figures added
    (``train_seconds``, ``env_steps``, the final C/A ratio) as ``eval.json`` (atomically),
    and ``curves.png``. ``last_row`` is the last progress row (values or CSV strings)."""
    out = Path(out)
    summary.update(train_seconds=_float_or_none(last_row.get("time/elapsed")),
                   env_steps=env_steps, ca_ratio=_float_or_none(last_row.get("switch/ca_ratio")),
                   algo=cfg.algo, task=cfg.task)
    write_text_atomic(out / "eval.json", json.dumps(summary, indent=2))
    from chpo_core.plots import plot_curves

    plot_curves(out / "progress.csv", out / "curves.png", cfg.cost_limits,
                title=f"{cfg.algo.upper()} on {cfg.task}, seed {cfg.seed}")
    return summary


def _float_or_none(value: Any) -> float | None:
    return None if value is None or value == "" else float(value)


def _bar_fields(row: dict[str, Any]) -> dict[str, str]:
    fields = {"reward": f"{row['charts/episodic_return']:.2f}",
              "cost": f"{row['charts/episodic_cost']:.2f}", "branch": str(row["switch/branch"])}
    if "lagrange/multiplier" in row:
        fields["lambda"] = f"{row['lagrange/multiplier']:.3f}"
    else:
        fields["ca"] = f"{row['switch/ca_ratio']:.2f}"
    return fields


def _progress_bar(enabled: bool, total: int, initial: int):  # type: ignore[no-untyped-def]
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="step", unit_scale=True, dynamic_ncols=True)

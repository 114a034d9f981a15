"""Headless training runs: the run folder, logging, checkpoints, resume and the final eval.

``train(config, out)`` fills ``out/`` with:

* ``config.json``: the resolved config;
* ``progress.csv``: one row per epoch (env steps, wall time, episodic reward and cost, the
  cost estimate the switch used, the branch taken, the C/A ratio so far, losses, KL);
* ``tb/``: the same scalars as TensorBoard events;
* ``checkpoint.pt``: the latest resumable checkpoint (every ``checkpoint_every`` epochs and
  at the end; checksummed, ``torch.load(weights_only=True)``; :mod:`chpo_core.checkpoint`),
  which also holds the ``progress.csv`` rows of its epochs;
* ``eval.json``: the held-out evaluation of the final policy (:mod:`chpo_core.evaluation`);
* ``curves.png``: reward and cost against env steps, with the cost limit drawn.

Every file is written atomically (a temporary file renamed over it), so a crash leaves the
previous version or the new one, never a cut file.

``train(config, out)`` refuses a folder that already holds a checkpoint (``RunFolderError``
naming ``--resume``) unless ``overwrite=True``: starting again would replace the run.

``train(..., resume=True)`` continues from ``checkpoint.pt``, with the configuration of
``config.json`` (which may be edited to extend the budget; the checkpoint's own if the file
is missing). ``progress.csv`` is rebuilt from the rows the checkpoint holds, so after a
resume it holds exactly epochs ``1..N`` of the checkpoint, however the file was emptied, cut
or lost meanwhile (a :class:`RepairWarning` says so when the file did not already hold
them); rows written after the checkpoint are dropped and recomputed, so a resumed run's rows
and weights equal an uninterrupted run's (wall-clock columns aside). A checkpoint from
before it held rows needs ``progress.csv`` itself: a file missing any of epochs ``1..N``, or
with a cut or damaged row among them, is refused with a :class:`ProgressError` naming the
file and the epochs, rather than resumed without them.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
import warnings
from pathlib import Path
from typing import Any

from chpo_core.algos import make_algorithm
from chpo_core.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from chpo_core.config import TrainConfig
from chpo_core.evaluation import evaluate
from chpo_core.files import write_atomic

TIME_COLUMNS = ("time/elapsed", "time/steps_per_second", "time/rollout_s", "time/update_s")
"""Wall-clock columns (the only ones that differ between identical runs)."""

CHECKPOINT_NAME = "checkpoint.pt"
PROGRESS_NAME = "progress.csv"
CONFIG_NAME = "config.json"


class RunFolderError(ValueError):
    """A run folder that cannot be used as asked (names the folder, file and flag)."""


class ProgressError(ValueError):
    """A ``progress.csv`` that does not hold the epochs a resume needs (names the file)."""


class RepairWarning(UserWarning):
    """A run-folder file was rebuilt from the checkpoint on resume."""


def _cell(value: Any) -> str:
    """A ``progress.csv`` cell as the csv module writes it."""
    return "" if value is None else str(value)


def _render(columns: list[str], rows: list[dict[str, str]]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns)
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue()


def read_progress(path: Path, keep_epochs: int, first_epoch: int | None = None
                  ) -> tuple[list[str], list[dict[str, str]]]:
    """The columns and the rows of epochs ``<= keep_epochs`` of a ``progress.csv``.

    Rows after ``keep_epochs`` are dropped (they are recomputed), cut or not. The rows kept
    must be whole and their epochs contiguous, ending at ``keep_epochs`` and starting at
    ``first_epoch`` (``None``: wherever the file starts, for a learner continuing another
    folder's checkpoint); else :class:`ProgressError`.
    """
    def refuse(problem: str) -> ProgressError:
        return ProgressError(f"{path} {problem}; the checkpoint is at epoch {keep_epochs}. "
                             "Restore the file from a copy, or start the run again: "
                             "resuming would lose those epochs' rows")

    try:
        text = None
        if path.exists():
            with open(path, newline="") as f:
                text = f.read()
    except (OSError, UnicodeDecodeError) as err:
        raise refuse(f"cannot be read as text ({err})") from None
    if text is None:
        if first_epoch is not None and keep_epochs >= first_epoch:
            raise refuse(f"is missing: it should hold epochs {first_epoch}..{keep_epochs}")
        return [], []
    lines = list(csv.reader(io.StringIO(text)))
    columns = lines[0] if lines else []
    if lines and "epoch" not in columns:
        raise refuse(f"has no 'epoch' column (its first line: {text[:60]!r})")
    rows: list[dict[str, str]] = []
    # A file cut mid-row lacks its final line end: its last line is incomplete.
    cut_last = bool(text) and not text.endswith("\n")
    for number, cells in enumerate(lines[1:], start=2):
        if not cells:
            continue
        epoch_text = cells[columns.index("epoch")] if len(cells) > columns.index("epoch") else ""
        epoch = int(epoch_text) if epoch_text.isdigit() else None
        if epoch is not None and epoch > keep_epochs:
            continue  # after the checkpoint: recomputed
        whole = len(cells) == len(columns) and not (cut_last and number == len(lines))
        if epoch is None or not whole:
            raise refuse(f"has a cut or damaged row at line {number} ({len(cells)} of "
                         f"{len(columns)} cells{', no line end' if cut_last else ''})")
        rows.append(dict(zip(columns, cells, strict=True)))
    epochs = [int(r["epoch"]) for r in rows]
    start = first_epoch if first_epoch is not None else (epochs[0] if epochs else keep_epochs + 1)
    expected = list(range(start, keep_epochs + 1))
    if epochs != expected:
        raise refuse(f"does not hold epochs {start}..{keep_epochs} once each, in order "
                     f"({_epoch_problems(epochs, expected)}; emptied, cut or edited)")
    return columns, rows


def _epoch_problems(epochs: list[int], expected: list[int]) -> str:
    """What is wrong with a list of row epochs, briefly (a run may have 600 epochs)."""
    def few(values: list[int]) -> str:
        return ", ".join(map(str, values[:5])) + (f" and {len(values) - 5} more"
                                                   if len(values) > 5 else "")

    if not epochs:
        return "no rows"
    missing = sorted(set(expected) - set(epochs))
    repeated = sorted({e for e in epochs if epochs.count(e) > 1})
    parts = [f"{len(epochs)} rows"]
    if missing:
        parts.append(f"missing {few(missing)}")
    if repeated:
        parts.append(f"repeated {few(repeated)}")
    if not missing and not repeated:
        parts.append("out of order")
    return ", ".join(parts)


class ProgressLog:
    """``progress.csv`` plus TensorBoard.

    ``keep_epochs`` (a resume) keeps the rows of epochs up to it: ``saved`` (a checkpoint's
    :meth:`state_dict`) gives them, else they are read from the file
    (:func:`read_progress`, from ``first_epoch``). The file is rewritten atomically on every
    row, so a kill at any moment leaves the previous epoch's complete file.
    """

    def __init__(self, out: Path, keep_epochs: int | None = None, tensorboard: bool = True,
                 saved: dict[str, Any] | None = None, first_epoch: int | None = None):
        self.path = out / PROGRESS_NAME
        self.columns: list[str] = []
        self.rows: list[dict[str, str]] = []
        """The rows as written (cells are strings)."""
        if saved is not None:
            self.columns, self.rows = _saved_rows(saved, keep_epochs or 0, self.path)
            text = _render(self.columns, self.rows) if self.rows else ""
            on_disk = self.path.read_bytes() if self.path.is_file() else b""
            if not on_disk.startswith(text.encode()):
                warnings.warn(f"{self.path} did not hold the checkpoint's epochs 1.."
                              f"{keep_epochs} (emptied, cut or edited): rebuilt from the "
                              "rows the checkpoint holds", RepairWarning, stacklevel=2)
            write_atomic(self.path, text)
        elif keep_epochs:
            self.columns, self.rows = read_progress(self.path, keep_epochs, first_epoch)
        self.writer = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(out / "tb"), purge_step=self._purge_step(keep_epochs))

    def _purge_step(self, keep_epochs: int | None) -> int | None:
        """TensorBoard events are indexed by env step (not epoch): on a resume, drop those
        logged after the kept rows' last step; a new run (no rows) drops any old ones."""
        if keep_epochs is None:
            return None
        if not self.rows:
            return 0
        try:
            return int(self.rows[-1].get("global_step", "")) + 1
        except ValueError:
            return None  # an edited step cell: keep the events rather than guess

    def append(self, row: dict[str, Any]) -> None:
        if not self.columns:
            self.columns = list(row)
        self.rows.append({k: _cell(v) for k, v in row.items()})
        write_atomic(self.path, _render(self.columns, self.rows))
        if self.writer is not None:
            for key, value in row.items():
                if isinstance(value, (int, float)) and key not in ("epoch", "global_step"):
                    self.writer.add_scalar(key, value, row["global_step"])
            if row.get("switch/branch") in ("reward", "cost"):
                self.writer.add_scalar("switch/cost_update",
                                       float(row["switch/branch"] == "cost"), row["global_step"])
            self.writer.flush()

    def state_dict(self) -> dict[str, Any]:
        """The rows, for a checkpoint (plain strings: loads with ``weights_only=True``)."""
        return {"columns": list(self.columns),
                "rows": [[r.get(c, "") for c in self.columns] for r in self.rows]}

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def _saved_rows(saved: Any, keep_epochs: int, path: Path
                ) -> tuple[list[str], list[dict[str, str]]]:
    """A checkpoint's progress rows, checked: epochs 1..keep_epochs, whole."""
    try:
        columns = [str(c) for c in saved["columns"]]
        rows = [dict(zip(columns, map(str, r), strict=True)) for r in saved["rows"]]
        epochs = [int(r["epoch"]) for r in rows]
    except (KeyError, TypeError, ValueError) as err:
        raise ProgressError(f"the checkpoint's rows for {path} are unreadable: {err!r}"
                            ) from None
    if epochs != list(range(1, keep_epochs + 1)):
        raise ProgressError(f"the checkpoint at epoch {keep_epochs} holds the rows of epochs "
                            f"{epochs[:1]}..{epochs[-1:]} for {path}, not 1..{keep_epochs}")
    return columns, rows


def _resumed_config(out: Path, state: dict[str, Any]) -> TrainConfig:
    """``config.json``'s configuration (edited or not), else the checkpoint's."""
    path = out / CONFIG_NAME
    if not path.exists():
        warnings.warn(f"{path} is missing: resuming with the checkpoint's configuration, "
                      "written back to it", RepairWarning, stacklevel=3)
        data = state["config"]
    else:
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise RunFolderError(f"{path} is not readable JSON ({err}); restore it, or delete "
                                 "it to resume with the checkpoint's configuration") from None
        if not isinstance(data, dict):
            kind = {list: "an array", str: "a string", bool: "a boolean"}.get(
                type(data), "a number" if isinstance(data, (int, float)) else "null")
            raise RunFolderError(f"{path} holds {kind}, not a configuration object; restore "
                                 "it, or delete it to resume with the checkpoint's "
                                 "configuration")
    try:
        return TrainConfig.from_dict(data)
    except (TypeError, ValueError) as err:
        raise RunFolderError(f"{path}: {err}") from None


def _extended_config(config: TrainConfig, total_steps: int, state: dict[str, Any]
                     ) -> TrainConfig:
    """``config`` with the budget ``total_steps``, which must cover the steps the checkpoint
    ``state`` has done. Budget-dependent schedules (CHPO's tolerance schedule and warm-up
    deadline) are stretched with it, so such a run is not the one the new budget would give
    from the start: a warning says so."""
    done = int(state["counters"]["global_step"])
    try:
        extended = TrainConfig.from_dict({**config.to_dict(), "total_steps": total_steps})
    except (TypeError, ValueError) as err:
        raise RunFolderError(str(err)) from None
    if total_steps < done:
        raise RunFolderError(f"total_steps {total_steps} is below the {done} env steps this "
                             "run has done")
    if (config.switch_margin_initial is not None or config.switch_start_reward is not None
            ) and total_steps != config.total_steps:
        warnings.warn(f"total_steps {config.total_steps} -> {total_steps}: the tolerance "
                      "schedule and the warm-up deadline are fractions of the budget, so "
                      "they move with it from here on", stacklevel=3)
    return extended


def train(config: TrainConfig | None, out: str | Path, resume: bool = False,
          progress: bool = True, max_epochs: int | None = None,
          evaluate_at_end: bool = True, tensorboard: bool = True,
          overwrite: bool = False, total_steps: int | None = None) -> dict[str, Any]:
    """Train (or resume) a run in ``out``; returns ``{"row": last row, "eval": summary}``.

    ``max_epochs`` stops early after that many epochs in total (to test resume).
    ``overwrite`` starts a new run in a folder that holds a checkpoint (else refused).
    ``total_steps`` (with ``resume``) gives the run a new budget, at least the steps it has
    done, and writes it to ``config.json``: a finished run trains on to it.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise RunFolderError(f"run folder {out} is a file, not a folder")
    checkpoint = out / CHECKPOINT_NAME
    state: dict[str, Any] | None = None
    if resume:
        if not checkpoint.exists():
            raise RunFolderError(f"nothing to resume: {checkpoint} does not exist (start a "
                                 f"run there with `chpo train --out {out}`)")
        state = load_checkpoint(checkpoint)
        config = _resumed_config(out, state)
        if total_steps is not None:
            config = _extended_config(config, total_steps, state)
    elif total_steps is not None:
        raise ValueError("total_steps is for resume=True; a new run has it in its config")
    elif config is None:
        raise ValueError("config is required unless resume=True")
    elif checkpoint.exists() and not overwrite:
        raise RunFolderError(f"{out} already holds a run ({checkpoint}): continue it with "
                             f"`chpo train --resume {out}` (train(..., resume=True)), or start "
                             "again from epoch 0 with --overwrite (overwrite=True)")
    assert config is not None
    algo = make_algorithm(config)
    cfg = algo.config
    if state is not None:
        try:
            algo.load_state_dict(state)
        except (KeyError, IndexError, TypeError, ValueError, RuntimeError) as err:
            what = " ".join(str(err).split())[:300]  # torch lists mismatches on many lines
            raise CheckpointError(str(checkpoint), f"does not fit the run's configuration "
                                  f"({out / CONFIG_NAME}): {type(err).__name__}: {what}"
                                  ) from None
        log = ProgressLog(out, keep_epochs=algo.epoch, tensorboard=tensorboard,
                          saved=state.get("progress"), first_epoch=1)
    else:
        out.mkdir(parents=True, exist_ok=True)
        log = ProgressLog(out, keep_epochs=0, tensorboard=tensorboard)
    if state is None or not (out / CONFIG_NAME).exists() or total_steps is not None:
        write_atomic(out / CONFIG_NAME, json.dumps(cfg.to_dict(), indent=2))
    assert cfg.total_steps is not None
    total_epochs = math.ceil(cfg.total_steps / cfg.steps_per_epoch)
    if max_epochs is not None:
        total_epochs = min(total_epochs, max_epochs)
    bar = _progress_bar(progress, total_epochs * cfg.steps_per_epoch, algo.global_step)
    started = time.perf_counter()
    elapsed_before = _elapsed(log)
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
                save_checkpoint({**algo.state_dict(), "progress": log.state_dict()},
                                checkpoint)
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
    (``train_seconds``, ``env_steps``, the final C/A ratio) as ``eval.json``, and
    ``curves.png``, each written atomically. ``last_row`` is the last progress row (values
    or CSV strings)."""
    out = Path(out)
    summary.update(train_seconds=_float_or_none(last_row.get("time/elapsed")),
                   env_steps=env_steps, ca_ratio=_float_or_none(last_row.get("switch/ca_ratio")),
                   algo=cfg.algo, task=cfg.task)
    write_atomic(out / "eval.json", json.dumps(summary, indent=2))
    from chpo_core.plots import plot_curves

    # Drawn to a temporary name (matplotlib picks the format from the suffix), renamed.
    tmp = out / ".curves.tmp.png"
    plot_curves(out / PROGRESS_NAME, tmp, cfg.cost_limits,
                title=f"{cfg.algo.upper()} on {cfg.task}, seed {cfg.seed}")
    os.replace(tmp, out / "curves.png")
    return summary


def _float_or_none(value: Any) -> float | None:
    return None if value is None or value == "" else float(value)


def _elapsed(log: ProgressLog) -> float:
    """Wall time of the epochs kept (the resumed run's clock continues from it)."""
    if not log.rows:
        return 0.0
    try:
        return float(log.rows[-1].get("time/elapsed", ""))
    except ValueError:
        return 0.0  # a wall-clock cell only: the run itself does not depend on it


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

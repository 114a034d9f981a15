"""``chpo sweep``: train, evaluate and tabulate a grid of runs; resumable; local or on Ray.

    chpo sweep GRID.yaml --out DIR [--workers N] [--backend local|ray] [--ray-address ADDR]

The grid file (docs/sweeps.md has the details)::

    base:            # TrainConfig fields shared by every run
      task: moving
      total_steps: 9600
    grid:            # every combination is one run (a list of such mappings joins their runs)
      algo: [chpo, hpo]
      seed: [0, 1]
    eval:            # the held-out evaluation of each finished run (chpo eval's settings)
      episodes: 5

Each run is an ordinary run folder ``DIR/NAME`` (``NAME`` from its grid values, e.g.
``algo=chpo,seed=0``) that ``chpo eval`` and ``chpo train --resume`` accept: it is trained by
:func:`chpo_core.training.train` and evaluated by :func:`chpo_core.evaluation.evaluate_run`,
its output in ``train.log``. ``DIR/results.json`` and ``DIR/results.md`` hold one row per
finished run, rewritten atomically whenever a run finishes. Running the same command again
skips finished runs and resumes the others from their checkpoints (a resumed run's rows and
weights equal an uninterrupted run's), so a sweep can be stopped at any moment, even with
SIGKILL.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import itertools
import json
import math
import os
import re
import socket
import subprocess
import sys
import threading
import time
import traceback
import types
import typing
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from chpo_core.config import TrainConfig
from chpo_core.evaluation import eval_seed
from chpo_core.files import write_atomic

SECTIONS = ("base", "grid", "eval")
ALIASES = {"cost_limit": "cost_limits"}
"""Grid-file spellings of TrainConfig fields (one limit for the one cost signal)."""
SWEEP_DEFAULTS: dict[str, Any] = {"torch_threads": 1}
"""TrainConfig values a sweep uses unless base or grid sets them: one torch thread per run,
so N workers use N cores."""
NOT_IN_SWEEP = {"eval_episodes": "set episodes in the eval: section instead",
                "extra": "it is free-form notes, not a grid axis"}
BACKENDS = ("local", "ray")
TIMING_KEYS = ("train_seconds",)
"""Row keys that differ between two identical sweeps (wall clock)."""


class SweepError(ValueError):
    """A bad grid file or a sweep folder that does not match it; the message says which."""


# ---------------------------------------------------------------------------- the grid


@dataclass(frozen=True)
class EvalSettings:
    """``chpo eval``'s settings for every run of a sweep."""

    episodes: int = 40
    seed: int = 1
    stochastic: bool = False

    def matches(self, summary: dict[str, Any]) -> bool:
        """Whether an eval summary was made with these settings."""
        return (summary.get("episodes") == self.episodes
                and summary.get("eval_seed") == eval_seed(self.seed)
                and summary.get("deterministic") is (not self.stochastic))


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: its folder name, its grid values (as the file spells the keys) and
    its config."""

    name: str
    values: dict[str, Any]
    config: TrainConfig

    @property
    def env_steps(self) -> int:
        """The steps the run ends at: its budget in whole epochs (``train``'s loop)."""
        cfg = self.config.resolved()
        assert cfg.total_steps is not None
        return math.ceil(cfg.total_steps / cfg.steps_per_epoch) * cfg.steps_per_epoch


@dataclass(frozen=True)
class Sweep:
    runs: tuple[RunSpec, ...]
    eval: EvalSettings
    grid_keys: tuple[str, ...]
    """Every key any grid mapping varies, in file order (the results' grid columns)."""
    document: dict[str, Any]


def load_grid(path: str | Path) -> Sweep:
    """Read and check a grid file (YAML or JSON); every run's config is built here."""
    import yaml

    path = Path(path)
    try:
        document = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as err:
        raise SweepError(f"{path}: cannot read the grid file: {err}") from None
    return parse_grid(document, source=str(path))


def parse_grid(document: Any, source: str = "grid file") -> Sweep:
    """The sweep a grid document describes; :class:`SweepError` names any bad key or value."""
    if not isinstance(document, dict):
        raise SweepError(f"{source}: expected a mapping with the sections {', '.join(SECTIONS)}, "
                         f"got {document!r}")
    for key, value in document.items():
        if key not in SECTIONS:
            raise SweepError(f"{source}: unknown section {key!r} (value {value!r}); the "
                             f"sections are {', '.join(SECTIONS)}")
    base = _section(document, "base", source)
    _check_single_spelling(base, f"{source}: base")
    base_fields = {}
    for key, value in base.items():
        name = _field_name(key, value, f"{source}: base")
        base_fields[name] = _coerce(name, value, f"{source}: base.{key}")
    grids = document.get("grid") or {}
    if isinstance(grids, dict):
        grids = [grids]
    if not isinstance(grids, list) or not all(isinstance(g, dict) for g in grids):
        raise SweepError(f"{source}: grid must be a mapping of field: [values] (or a list of "
                         f"such mappings), got {grids!r}")
    runs: list[RunSpec] = []
    grid_keys: list[str] = []
    for i, grid in enumerate(grids):
        where = f"{source}: grid" + (f"[{i}]" if len(grids) > 1 else "")
        runs.extend(_expand(grid, base, base_fields, where))
        grid_keys.extend(k for k in grid if k not in grid_keys)
    seen: dict[str, RunSpec] = {}
    for run in runs:
        if run.name in seen:
            raise SweepError(f"{source}: two runs have the folder name {run.name!r} (values "
                             f"{seen[run.name].values} and {run.values}); each combination "
                             "must appear once")
        seen[run.name] = run
    return Sweep(tuple(runs), _eval_settings(document, source), tuple(grid_keys),
                 json.loads(json.dumps(document)))


def _section(document: dict[str, Any], name: str, source: str) -> dict[str, Any]:
    value = document.get(name) or {}
    if not isinstance(value, dict):
        raise SweepError(f"{source}: {name} must be a mapping, got {value!r}")
    return value


_FIELDS = {f.name for f in dataclasses.fields(TrainConfig)}


def _field_name(key: Any, value: Any, where: str) -> str:
    """The TrainConfig field a grid-file key sets."""
    name = ALIASES.get(key, key)
    if not isinstance(key, str) or name not in _FIELDS:
        raise SweepError(f"{where}: unknown key {key!r} (value {value!r}); keys are TrainConfig "
                         "fields (chpo train --help) or cost_limit")
    if name in NOT_IN_SWEEP:
        raise SweepError(f"{where}: {key!r} (value {value!r}) cannot be used in a sweep: "
                         f"{NOT_IN_SWEEP[name]}")
    return name


def _check_single_spelling(keys: Any, where: str) -> None:
    if "cost_limit" in keys and "cost_limits" in keys:
        raise SweepError(f"{where}: give cost_limit or cost_limits, not both")


def _expand(grid: dict[str, Any], base: dict[str, Any], base_fields: dict[str, Any],
            where: str) -> list[RunSpec]:
    """Every combination of one grid mapping, in file order (the last key varies fastest)."""
    _check_single_spelling(grid, where)
    axes: list[tuple[str, str, list[Any]]] = []
    for key, values in grid.items():
        name = _field_name(key, values, where)
        if name in base_fields:
            given = base[_spelling(base, name)]
            raise SweepError(f"{where}: {key!r} is set in base too (base {given!r}, grid "
                             f"{values!r}); give it in one place")
        if not isinstance(values, list) or not values:
            raise SweepError(f"{where}: {key} must be a non-empty list of values, got {values!r}")
        axes.append((key, name, [_coerce(name, v, f"{where}.{key}") for v in values]))
    runs = []
    for combo in itertools.product(*(values for _, _, values in axes)):
        values = {key: _as_written(key, value)
                  for (key, _, _), value in zip(axes, combo, strict=True)}
        fields = {**SWEEP_DEFAULTS, **base_fields,
                  **{name: value for (_, name, _), value in zip(axes, combo, strict=True)}}
        name = run_name(values)
        try:
            config = TrainConfig(**fields)
        except (TypeError, ValueError) as err:
            raise SweepError(f"{where}: run {name}: {err}") from None
        runs.append(RunSpec(name, values, config))
    return runs


def _as_written(key: str, value: Any) -> Any:
    """A grid value as the file's key spells it (``cost_limit: 1.5``, not ``(1.5,)``)."""
    if key == "cost_limit" and isinstance(value, tuple) and len(value) == 1:
        return value[0]
    return value


def _spelling(keys: dict[str, Any], name: str) -> str:
    return next(k for k in keys if ALIASES.get(k, k) == name)


def _eval_settings(document: dict[str, Any], source: str) -> EvalSettings:
    given = _section(document, "eval", source)
    defaults = EvalSettings()
    settings: dict[str, Any] = {}
    for key, value in given.items():
        where = f"{source}: eval.{key}"
        if key not in ("episodes", "seed", "stochastic"):
            raise SweepError(f"{source}: eval: unknown key {key!r} (value {value!r}); the keys "
                             "are episodes, seed and stochastic (chpo eval's settings)")
        expected = type(getattr(defaults, key))
        if type(value) is not expected:
            raise SweepError(f"{where} must be {expected.__name__}, got {value!r}")
        settings[key] = value
    if settings.get("episodes", 1) < 1:
        raise SweepError(f"{source}: eval.episodes must be >= 1, got {settings['episodes']}")
    if settings.get("seed", 0) < 0:
        raise SweepError(f"{source}: eval.seed must be >= 0, got {settings['seed']}")
    return EvalSettings(**settings)


_HINTS = typing.get_type_hints(TrainConfig)


def _coerce(name: str, value: Any, where: str) -> Any:
    """``value`` as TrainConfig field ``name`` takes it; ints are accepted for floats, one
    number for a tuple, and numeric text for floats (YAML reads ``1e-4`` as text)."""
    hint = _HINTS[name]
    try:
        return _coerce_to(hint, value)
    except (TypeError, ValueError):
        raise SweepError(f"{where}: {name} must be {_describe(hint)}, got {value!r}") from None


def _coerce_to(hint: Any, value: Any) -> Any:
    args = typing.get_args(hint)
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        if value is None and type(None) in args:
            return None
        return _coerce_to(next(a for a in args if a is not type(None)), value)
    if typing.get_origin(hint) is tuple:
        items = value if isinstance(value, (list, tuple)) else [value]
        return tuple(_coerce_to(args[0], v) for v in items)
    if typing.get_origin(hint) is dict and isinstance(value, dict):
        return value
    if hint is bool and isinstance(value, bool):
        return value
    if hint is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if hint is float and not isinstance(value, bool):
        if isinstance(value, (int, float)):
            return float(value)
        if isinstance(value, str):
            return float(value)  # ValueError for text that is not a number
    if hint is str and isinstance(value, str):
        return value
    raise TypeError(f"{value!r} is not {hint}")


def _describe(hint: Any) -> str:
    args = typing.get_args(hint)
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        inner = next(a for a in args if a is not type(None))
        return f"{_describe(inner)} or null"
    if typing.get_origin(hint) is tuple:
        return f"a {_describe(args[0])} or a list of them"
    return {bool: "true or false", int: "an integer", float: "a number", str: "text"}.get(
        hint, str(hint))


def run_name(values: dict[str, Any]) -> str:
    """The folder name of a run: ``key=value`` for each grid value, joined by commas
    (``task=moving,algo=chpo,cost_limit=1.5,seed=0``); ``run`` when nothing varies."""
    if not values:
        return "run"
    name = ",".join(f"{key}={_name_part(value)}" for key, value in values.items())
    return re.sub(r"[^A-Za-z0-9._+=,-]", "_", name)


def _name_part(value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        text = repr(value)  # the shortest text that reads back as this float
        return text.removesuffix(".0")
    if isinstance(value, (list, tuple)):
        return "+".join(_name_part(v) for v in value)
    return str(value)


def select_runs(sweep: Sweep, only: Mapping[str, Sequence[str]] | None) -> list[RunSpec]:
    """The runs of ``sweep`` whose grid value of every key of ``only`` is one of its values,
    written as in run names (``{"task": ["parking"], "cost_limit": ["1.5"]}``).

    For running part of a grid (a task on its own, or the parts on several machines) into a
    folder the whole grid can use later. A key the grid does not vary, or a value no run has,
    is an error: a typo would otherwise select nothing and report success.
    """
    if not only:
        return list(sweep.runs)
    written = [{key: _name_part(value) for key, value in spec.values.items()}
               for spec in sweep.runs]  # each run's grid values as its name spells them
    for key, values in only.items():
        if key not in sweep.grid_keys:
            raise SweepError(f"--only {key}=...: {key!r} is not a grid key of this file "
                             f"(its grid keys: {', '.join(sweep.grid_keys) or 'none'})")
        have = {parts[key] for parts in written if key in parts}
        for value in values:
            if value not in have:
                raise SweepError(f"--only {key}={value}: no run of this grid has {key} "
                                 f"{value!r} (it has {', '.join(sorted(have))})")
    return [spec for spec, parts in zip(sweep.runs, written, strict=True)
            if all(parts.get(key) in values for key, values in only.items())]


def parse_only(items: Sequence[str]) -> dict[str, list[str]]:
    """``--only KEY=V1,V2`` options as ``{KEY: [V1, V2]}`` (a key given twice joins)."""
    only: dict[str, list[str]] = {}
    for item in items:
        key, sep, values = item.partition("=")
        parts = [v.strip() for v in values.split(",") if v.strip()]
        if not sep or not key.strip() or not parts:
            raise SweepError(f"--only {item!r}: expected KEY=VALUE[,VALUE...], "
                             "e.g. --only task=parking,sliding")
        only.setdefault(key.strip(), []).extend(parts)
    return only


# ---------------------------------------------------------------------------- a run folder


def expected_config(spec: RunSpec) -> dict[str, Any]:
    """The ``config.json`` that training writes for this run (its resolved config)."""
    return json.loads(json.dumps(spec.config.resolved().to_dict()))


def with_later_fields(stored: dict[str, Any]) -> dict[str, Any]:
    """A folder's ``config.json`` with the defaults of the fields added to ``TrainConfig``
    after it was written (what ``chpo train --resume`` gives them), so that a new option
    does not make every earlier sweep folder a mismatch."""
    later = {f.name: f.default for f in dataclasses.fields(TrainConfig)
             if f.name not in stored and f.default is not dataclasses.MISSING}
    return {**json.loads(json.dumps(later)), **stored}


def finished_summary(run_dir: Path, spec: RunSpec, settings: EvalSettings
                     ) -> dict[str, Any] | None:
    """The run's eval summary if it is finished (trained to its budget and evaluated with
    these settings), else None."""
    try:
        summary = json.loads((run_dir / "eval.json").read_text())
    except (OSError, ValueError):
        return None
    if not settings.matches(summary) or summary.get("env_steps") != spec.env_steps:
        return None
    return summary


def run_status(run_dir: Path, spec: RunSpec, settings: EvalSettings) -> str:
    """``done``, ``resume`` (a checkpoint to continue from) or ``new``; a folder trained with
    another config is an error (the grid changed under it)."""
    return _status_and_summary(run_dir, spec, settings)[0]


def _status_and_summary(run_dir: Path, spec: RunSpec, settings: EvalSettings
                        ) -> tuple[str, dict[str, Any] | None]:
    """``run_status`` and, for a finished run, its summary (read once)."""
    config_path = run_dir / "config.json"
    if not config_path.exists():
        return "new", None
    try:
        stored = json.loads(config_path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as err:
        stored, problem = None, f"is not readable JSON ({err})"
    else:
        problem = f"holds a {type(stored).__name__}, not a configuration object"
    if not isinstance(stored, dict):
        raise SweepError(f"{config_path} {problem}; restore it, or delete it to train the run "
                         "again from epoch 0")
    expected = expected_config(spec)
    stored = with_later_fields(stored)
    if stored != expected:
        changed = sorted(k for k in set(stored) | set(expected) if stored.get(k) != expected.get(k))
        details = ", ".join(f"{k}: folder {stored.get(k)!r}, grid {expected.get(k)!r}"
                            for k in changed)
        raise SweepError(f"{run_dir}: trained with another config than the grid gives "
                         f"({details}); use another --out, or remove the folder to retrain it")
    summary = finished_summary(run_dir, spec, settings)
    if summary is not None:
        return "done", summary
    return ("resume" if (run_dir / "checkpoint.pt").exists() else "new"), None


@contextlib.contextmanager
def _run_lock(run_dir: Path) -> Iterator[None]:
    """Hold an exclusive lock on the run folder: two processes never train the same run (the
    lock goes with the process, however it ends)."""
    with open(run_dir / ".lock", "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            raise RuntimeError(f"{run_dir} is in use by another process ({f.read().strip()})"
                               ) from None
        f.truncate(0)
        f.write(f"pid {os.getpid()} on {socket.gethostname()}\n")
        f.flush()
        yield


def run_one(run_dir: str | Path, config: dict[str, Any], settings: dict[str, Any]
            ) -> dict[str, Any]:
    """Train (or resume) one run of a sweep and evaluate it; returns its eval summary.

    The same code runs in a local worker process and in a Ray task.
    """
    from chpo_core.evaluation import evaluate_run
    from chpo_core.plots import read_progress
    from chpo_core.training import finish_run, train

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    ev = EvalSettings(**settings)
    with _run_lock(run_dir):
        if (run_dir / "checkpoint.pt").exists() and (run_dir / "config.json").exists():
            train(None, run_dir, resume=True, progress=False, evaluate_at_end=False)
        else:
            # No checkpoint, or one whose config.json is gone (so it cannot be checked
            # against the grid, run_status): start the run again from epoch 0; without
            # overwrite, train refuses a folder that holds a checkpoint.
            train(TrainConfig.from_dict(config), run_dir, progress=False, evaluate_at_end=False,
                  overwrite=True)
        summary, _ = evaluate_run(run_dir, ev.episodes, seed=ev.seed, stochastic=ev.stochastic)
        rows = read_progress(run_dir / "progress.csv")
        resolved = TrainConfig.from_dict(json.loads((run_dir / "config.json").read_text()))
        return finish_run(run_dir, resolved, summary, rows[-1], int(rows[-1]["global_step"]))


# ---------------------------------------------------------------------------- results


def result_row(spec: RunSpec, summary: dict[str, Any]) -> dict[str, Any]:
    """One results row: the run's name and grid values, task / algo / seed / limit, the eval
    summary's keys (per-episode lists last), ``env_steps`` and ``train_seconds``."""
    row: dict[str, Any] = {"run": spec.name}
    row.update({key: _plain(value) for key, value in spec.values.items()})
    cfg = spec.config
    for key, value in (("task", cfg.task), ("algo", cfg.algo), ("seed", cfg.seed)):
        row.setdefault(key, value)
    lists = {k: v for k, v in summary.items() if k.startswith("episode_")}
    for key, value in summary.items():
        if key not in lists and key not in ("run", "env_steps", "train_seconds"):
            row.setdefault(key, _plain(value))
    row["env_steps"] = summary.get("env_steps")
    row["train_seconds"] = _plain(summary.get("train_seconds"))
    row.update(lists)
    return row


def _plain(value: Any) -> Any:
    """JSON without NaN (None instead), lists for tuples."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def collect_rows(sweep: Sweep, out: Path,
                 summaries: dict[str, dict[str, Any] | None] | None = None
                 ) -> list[dict[str, Any]]:
    """The rows of every finished run, in grid order (whatever order they finished in).
    ``summaries`` (run name -> finished summary or None) spares reading the folders again
    when the caller has just read them."""
    rows = []
    for spec in sweep.runs:
        summary = (summaries[spec.name] if summaries is not None and spec.name in summaries
                   else finished_summary(out / spec.name, spec, sweep.eval))
        if summary is not None:
            rows.append(result_row(spec, summary))
    return rows


def write_results(sweep: Sweep, out: Path,
                  summaries: dict[str, dict[str, Any] | None] | None = None
                  ) -> list[dict[str, Any]]:
    """Rewrite ``results.json`` and ``results.md`` (atomically) from the run folders."""
    rows = collect_rows(sweep, out, summaries)
    write_atomic(out / "results.json", json.dumps(rows, indent=1) + "\n")
    write_atomic(out / "results.md", results_markdown(rows, sweep))
    return rows


def results_markdown(rows: Sequence[dict[str, Any]], sweep: Sweep) -> str:
    keys = ["run", *sweep.grid_keys]
    keys += [k for k in ("task", "algo", "seed", "cost_limit") if k not in keys]
    header = [*keys, "episodes", "reward", "cost", "within limit", "success", "C/A ratio",
              "env steps", "train min"]
    lines = [f"# Sweep results: {len(rows)} of {len(sweep.runs)} runs finished", "",
             f"Held-out evaluation: {sweep.eval.episodes} episodes per run, eval seed "
             f"{sweep.eval.seed} ({'stochastic' if sweep.eval.stochastic else 'deterministic'}"
             " actions); reward and cost are mean ± std over the episodes.", "",
             "| " + " | ".join(header) + " |",
             "|" + "|".join("---" if i < len(keys) else "---:" for i in range(len(header))) + "|"]
    for row in rows:
        satisfied = row.get("constraint_satisfied")
        cells = [_cell(row.get(k)) for k in keys] + [
            str(row["episodes"]),
            f"{row['reward_mean']:.3f} ± {row['reward_std']:.3f}",
            f"{row['cost_mean']:.3f} ± {row['cost_std']:.3f}",
            "" if satisfied is None else ("yes" if satisfied else "no"),
            f"{row['success_rate']:.2f}",
            _cell(row.get("ca_ratio")),
            str(row.get("env_steps")),
            "" if row.get("train_seconds") is None else f"{row['train_seconds'] / 60:.1f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.3g}"
    if isinstance(value, list):
        return ", ".join(_cell(v) for v in value)
    return str(value)


# ---------------------------------------------------------------------------- backends


class Backend(Protocol):
    """Starts runs and reports the ones that ended."""

    def submit(self, run_dir: Path, payload: dict[str, Any]) -> Any: ...

    def wait(self, handles: list[Any], timeout: float) -> list[tuple[Any, str | None]]:
        """The handles that ended within ``timeout`` s, each with None or an error text."""
        ...

    def cancel(self, handles: list[Any]) -> None: ...

    def close(self) -> None: ...


class LocalBackend:
    """One worker process per run (``python -m chpo_core.sweep --worker``), its output in
    the run's ``train.log``; the processes die with the sweep (SIGKILL included)."""

    def submit(self, run_dir: Path, payload: dict[str, Any]) -> subprocess.Popen[bytes]:
        run_dir.mkdir(parents=True, exist_ok=True)
        threads = str(payload["config"]["torch_threads"])
        # Ray gives a task OMP_NUM_THREADS = its CPUs; so does this backend: the same
        # computation either way.
        env = {**os.environ, "OMP_NUM_THREADS": threads}
        with open(run_dir / "train.log", "ab") as log:
            return subprocess.Popen(
                [sys.executable, "-m", "chpo_core.sweep", "--worker", json.dumps(payload)],
                stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, env=env,
                # Ctrl-C reaches the sweep only, which then stops its workers itself.
                start_new_session=True)

    def wait(self, handles: list[Any], timeout: float) -> list[tuple[Any, str | None]]:
        deadline = time.monotonic() + timeout
        while True:
            ended = [(p, None if p.returncode == 0 else f"exit code {p.returncode}")
                     for p in handles if p.poll() is not None]
            if ended or time.monotonic() >= deadline:
                return ended
            time.sleep(0.05)

    def cancel(self, handles: list[Any]) -> None:
        for p in handles:
            p.terminate()
        for p in handles:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()

    def close(self) -> None:
        pass


class RayBackend:
    """Each run is a Ray task (``num_cpus`` = its torch threads, a fresh worker process per
    task). Without an address it starts a private Ray instance of ``workers`` CPUs on this
    machine, bound to loopback only and without a dashboard."""

    def __init__(self, workers: int, address: str | None):
        if address is None:
            _ray_loopback_only()
        try:
            import ray
        except ImportError:
            raise SweepError("--backend ray needs Ray: pip install 'chpo[ray]'") from None
        import logging

        self.ray = ray
        if address is None:
            ray.init(address="local", num_cpus=workers, num_gpus=0, include_dashboard=False,
                     _node_ip_address="127.0.0.1", log_to_driver=False,
                     object_store_memory=128 * 1024**2, logging_level=logging.WARNING)
            gcs = ray.get_runtime_context().gcs_address
            if not gcs.startswith("127.0.0.1:") or ray.util.get_node_ip_address() != "127.0.0.1":
                ray.shutdown()
                raise SweepError(f"the local Ray instance is not on loopback (GCS {gcs}); "
                                 "refusing to run")
        else:
            ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
        self.task = ray.remote(max_calls=1)(_ray_task)

    def capacity(self) -> int:
        return max(1, int(self.ray.cluster_resources().get("CPU", 1)))

    def submit(self, run_dir: Path, payload: dict[str, Any]) -> Any:
        threads = payload["config"]["torch_threads"]
        return self.task.options(num_cpus=threads).remote(str(run_dir), payload)

    def wait(self, handles: list[Any], timeout: float) -> list[tuple[Any, str | None]]:
        ready, _ = self.ray.wait(handles, num_returns=1, timeout=timeout)
        ended: list[tuple[Any, str | None]] = []
        for ref in ready:
            try:
                self.ray.get(ref)
                ended.append((ref, None))
            except Exception as err:  # a failed task: reported, the sweep goes on
                ended.append((ref, str(err).strip().splitlines()[-1]))
        return ended

    def cancel(self, handles: list[Any]) -> None:
        for ref in handles:
            self.ray.cancel(ref, force=True)

    def close(self) -> None:
        self.ray.shutdown()


def _ray_loopback_only() -> None:
    """Keep a local Ray instance on 127.0.0.1. Ray replaces a loopback node address by the
    machine's routable one (so that other nodes may join) unless its multi-node mode is off;
    with it off, every Ray server (GCS, raylet, workers, agents) listens on 127.0.0.1 only.
    Usage statistics (an upload) are switched off too."""
    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    with contextlib.suppress(ImportError):
        from ray._private import ray_constants  # read at import: already imported here

        ray_constants.ENABLE_RAY_CLUSTER = False


def _ray_task(run_dir: str, payload: dict[str, Any]) -> dict[str, Any]:
    """A Ray task: :func:`run_one` with its output appended to the run's ``train.log``."""
    Path(run_dir).mkdir(parents=True, exist_ok=True)
    with open(Path(run_dir) / "train.log", "a") as log, contextlib.redirect_stdout(log), \
            contextlib.redirect_stderr(log):
        try:
            return _logged_run(payload)
        except BaseException:
            traceback.print_exc()
            raise


def _logged_run(payload: dict[str, Any]) -> dict[str, Any]:
    """:func:`run_one` between a header line and a summary line (in ``train.log``)."""
    print(f"== {time.strftime('%Y-%m-%d %H:%M:%S')} {socket.gethostname()} pid {os.getpid()}: "
          f"{payload['run_dir']}", flush=True)
    summary = run_one(payload["run_dir"], payload["config"], payload["eval"])
    print(_summary_line(summary), flush=True)
    return summary


# ---------------------------------------------------------------------------- the sweep


def run_sweep(sweep: Sweep, out: str | Path, workers: int | None = None,
              backend: str = "local", ray_address: str | None = None,
              log: Callable[[str], None] | None = None,
              only: Mapping[str, Sequence[str]] | None = None) -> list[RunSpec]:
    """Run every unfinished run of ``sweep`` in ``out`` (of those :func:`select_runs` picks
    with ``only``); returns the runs that failed. The results files list every finished run
    of the folder, selected or not."""
    say = log or (lambda line: print(line, flush=True))
    selected = {spec.name for spec in select_runs(sweep, only)}
    if backend not in BACKENDS:
        raise SweepError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if workers is not None and workers < 1:
        raise SweepError(f"workers must be >= 1, got {workers}")
    if ray_address is not None and backend != "ray":
        raise SweepError(f"--ray-address {ray_address} needs --backend ray")
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    # Each finished run's summary is read once, for its status, the results files and the
    # time estimate.
    found = {spec.name: _status_and_summary(out / spec.name, spec, sweep.eval)
             for spec in sweep.runs}
    status = {name: state for name, (state, _) in found.items()}
    summaries = {name: summary for name, (_, summary) in found.items()}
    write_atomic(out / "sweep.json", json.dumps(
        {"grid": sweep.document, "grid_keys": list(sweep.grid_keys),
         "runs": [spec.name for spec in sweep.runs]}, indent=1) + "\n")
    write_results(sweep, out, summaries)
    todo = [spec for spec in sweep.runs if status[spec.name] != "done"]
    done = len(sweep.runs) - len(todo)
    if only:
        say(f"--only selects {len(selected)} of the {len(sweep.runs)} runs")
        todo = [spec for spec in todo if spec.name in selected]
    resume = sum(status[spec.name] == "resume" for spec in todo)
    say(f"sweep {out}: {len(sweep.runs)} runs, {done} finished, {resume} to resume, "
        f"{len(todo) - resume} to start")
    if not todo:
        return []
    if backend == "local":
        engine: Backend = LocalBackend()
        slots = workers or os.cpu_count() or 1
    else:
        if ray_address is None:
            threads = max(spec.config.torch_threads for spec in todo)
            slots = workers or os.cpu_count() or 1
            if threads > slots:
                raise SweepError(f"a run needs torch_threads={threads} CPUs, the local Ray "
                                 f"instance has --workers {slots}")
        ray_engine = RayBackend(slots if ray_address is None else 0, ray_address)
        if ray_address is not None:
            slots = workers or ray_engine.capacity()
        engine = ray_engine
    say(f"backend {backend}" + (f" at {ray_address}" if ray_address else "")
        + f", {slots} at a time")
    measured = [(spec, float(summary["train_seconds"])) for spec in sweep.runs
                if (summary := summaries[spec.name]) is not None
                and isinstance(summary.get("train_seconds"), (int, float))]
    return _schedule(sweep, out, todo, engine, slots, done, say, measured)


def _schedule(sweep: Sweep, out: Path, todo: list[RunSpec], engine: Backend, slots: int,
              done: int, say: Callable[[str], None],
              measured: Sequence[tuple[RunSpec, float]] = ()) -> list[RunSpec]:
    """Keep ``slots`` runs going, in grid order; a line per run that ends. ``measured``: the
    runs finished before, with their training seconds, for the ETA's rates."""
    pending = deque(todo)
    running: dict[Any, tuple[RunSpec, float]] = {}
    finished: list[tuple[RunSpec, float]] = list(measured)
    failed: list[RunSpec] = []
    settings = dataclasses.asdict(sweep.eval)
    try:
        while pending or running:
            while pending and len(running) < slots:
                spec = pending.popleft()
                payload = {"run_dir": str(out / spec.name), "config": spec.config.to_dict(),
                           "eval": settings, "parent": os.getpid()}
                handle = engine.submit(out / spec.name, payload)
                running[handle] = (spec, time.monotonic())
            for handle, error in engine.wait(list(running), timeout=1.0):
                spec, started = running.pop(handle)
                finished.append((spec, time.monotonic() - started))
                summary = finished_summary(out / spec.name, spec, sweep.eval)
                if error is None and summary is not None:
                    done += 1
                    write_results(sweep, out)
                    left = [*pending, *(s for s, _ in running.values())]
                    remaining = len(left)
                    eta = remaining_seconds(finished, left) / slots
                    say(f"[{done}/{len(sweep.runs)}] {spec.name}: {_summary_line(summary)}"
                        + (f" | ETA {_duration(eta)}" if remaining else ""))
                else:
                    failed.append(spec)
                    say(f"[failed] {spec.name}: {error or 'no finished eval.json'}; see "
                        f"{out / spec.name / 'train.log'}")
    except BaseException:
        engine.cancel(list(running))
        raise
    finally:
        engine.close()
    say(f"sweep {out}: {done} of {len(sweep.runs)} runs finished"
        + (f", {len(failed)} failed" if failed else "") + f"; {out / 'results.md'}")
    return failed


def _summary_line(s: dict[str, Any]) -> str:
    limit = s.get("cost_limit")
    satisfied = s.get("constraint_satisfied")
    mark = "" if satisfied is None else (" within" if satisfied else " over")
    seconds = s.get("train_seconds")
    return (f"reward {s['reward_mean']:.3f} ± {s['reward_std']:.3f}, cost {s['cost_mean']:.3f}"
            f" ± {s['cost_std']:.3f} (limit {_cell(limit)}){mark}, success "
            f"{s['success_rate']:.2f}, {s['env_steps']} steps"
            + ("" if seconds is None else f" in {_duration(seconds)}"))


def remaining_seconds(finished: Sequence[tuple[RunSpec, float]],
                      left: Sequence[RunSpec]) -> float:
    """Wall time the runs ``left`` need on one worker: each run's env steps at the seconds
    per env step of the finished runs of its algorithm (of all finished runs while none of
    its algorithm has finished). Per step, because a grid's runs differ in budget by 10x;
    per algorithm, because an off-policy step costs several on-policy ones."""
    def rate(runs: Sequence[tuple[RunSpec, float]]) -> float:
        return sum(t for _, t in runs) / max(sum(r.env_steps for r, _ in runs), 1)

    overall = rate(finished)
    by_algo = {algo: rate([(r, t) for r, t in finished if r.config.algo == algo])
               for algo in {r.config.algo for r, _ in finished}}
    return sum(r.env_steps * by_algo.get(r.config.algo, overall) for r in left)


def _duration(seconds: float) -> str:
    minutes = round(seconds / 60)
    if seconds < 90:
        return f"{seconds:.0f} s"
    return f"{minutes // 60} h {minutes % 60:02d} min" if minutes >= 60 else f"{minutes} min"


# ---------------------------------------------------------------------------- worker entry


def _die_with_parent(parent: int) -> None:
    """End this worker when the sweep process ends, however it ends (a kill -9 included):
    no orphan keeps training a run that the next sweep resumes."""
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL)

    def watch() -> None:  # elsewhere, and for a parent that died before prctl
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def _worker_main(argv: list[str]) -> int:
    payload = json.loads(argv[1])
    _die_with_parent(int(payload["parent"]))
    _logged_run(payload)
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--worker":
        raise SystemExit(_worker_main(sys.argv[1:]))
    print("usage: chpo sweep GRID.yaml --out DIR (this module's own entry is for its "
          "worker processes)", file=sys.stderr)
    raise SystemExit(2)


__all__ = ["EvalSettings", "RunSpec", "Sweep", "SweepError", "collect_rows", "load_grid",
           "parse_grid", "result_row", "run_name", "run_one", "run_status", "run_sweep",
           "write_results"]

"""``chpo sweep``: grid files, the run folders, local == Ray, resume after SIGKILL, the report.

The tiny grid trains Moving with 4 zones, 4 envs x 40 steps for 8 epochs (1280 steps); its
cost limit 0.1 with the 'inside' cost makes CHPO switch to cost updates, and the held-out
episodes are sampled (stochastic), so the four runs give four different rows: a row equal
across two sweeps means equal weights, not a policy that stands still in every run.
"""

from __future__ import annotations

import csv
import dataclasses
import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from chpo_core.checkpoint import CheckpointWarning
from chpo_core.cli import main
from chpo_core.config import TrainConfig
from chpo_core.sweep import (
    TIMING_KEYS,
    EvalSettings,
    SweepError,
    expected_config,
    load_grid,
    parse_grid,
    run_name,
    run_status,
    run_sweep,
)
from chpo_core.tasks import TASKS
from chpo_core.training import TIME_COLUMNS, ProgressError, RepairWarning, train

ROOT = Path(__file__).resolve().parents[1]
TINY_GRID = """\
base:
  task: moving
  total_steps: 1280
  num_envs: 4
  rollout_steps: 40
  update_epochs: 2
  checkpoint_every: 3
  cost_limit: 0.1
  num_zones: 4
  cost_mode: inside
grid:
  algo: [chpo, hpo]
  seed: [0, 1]
eval:
  episodes: 5
  stochastic: true
"""
TINY_EPOCHS = 8
NAMES = ["algo=chpo,seed=0", "algo=chpo,seed=1", "algo=hpo,seed=0", "algo=hpo,seed=1"]


def without_timing(rows):
    return [{k: v for k, v in r.items() if k not in TIMING_KEYS} for r in rows]


def progress_rows(run: Path):
    with open(run / "progress.csv", newline="") as f:
        return [{k: v for k, v in r.items() if k not in TIME_COLUMNS} for r in csv.DictReader(f)]


@pytest.fixture(scope="module")
def grid_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("grid") / "tiny.yaml"
    path.write_text(TINY_GRID)
    return path


@pytest.fixture(scope="module")
def local_sweep(grid_file, tmp_path_factory):
    """The tiny grid, uninterrupted, on two local worker processes."""
    out = tmp_path_factory.mktemp("local")
    lines: list[str] = []
    assert run_sweep(load_grid(grid_file), out, workers=2, backend="local",
                     log=lines.append) == []
    return out, lines


# ---------------------------------------------------------------------------- the grid file


def test_grid_expands_every_combination_in_file_order():
    sweep = parse_grid({
        "base": {"task": "moving", "total_steps": 3200, "learning_rate": "1e-4"},
        "grid": [{"algo": ["chpo", "hppo-lag"], "cost_limit": [1, 1.5]},
                 {"algo": ["hpo"], "num_zones": [4, 8]}],
        "eval": {"episodes": 3, "seed": 7}})
    assert [r.name for r in sweep.runs] == [
        "algo=chpo,cost_limit=1", "algo=chpo,cost_limit=1.5", "algo=hppo-lag,cost_limit=1",
        "algo=hppo-lag,cost_limit=1.5", "algo=hpo,num_zones=4", "algo=hpo,num_zones=8"]
    first, last = sweep.runs[1].config, sweep.runs[-1].config
    assert first.cost_limits == (1.5,) and first.algo == "chpo" and first.total_steps == 3200
    assert first.learning_rate == 1e-4  # YAML reads 1e-4 as text; a float field takes it
    assert first.torch_threads == 1  # the sweep's default: one core per run
    assert last.num_zones == 8 and last.cost_limits == (1.0,)
    assert sweep.runs[1].values == {"algo": "chpo", "cost_limit": 1.5}
    assert sweep.grid_keys == ("algo", "cost_limit", "num_zones")
    assert sweep.eval == EvalSettings(episodes=3, seed=7, stochastic=False)
    # A grid that sets torch_threads keeps it; epochs are whole (3200 / 3200 x 1).
    two = parse_grid({"grid": {"torch_threads": [2]}})
    assert two.runs[0].config.torch_threads == 2 and two.runs[0].name == "torch_threads=2"
    assert sweep.runs[0].env_steps == 3200


def test_table1_grid_is_the_papers_protocol():
    sweep = load_grid(ROOT / "benchmarks" / "table1.yaml")
    cells = {(r.config.task, r.config.cost_limits, r.config.algo) for r in sweep.runs
             if r.config.algo != "hpo"}
    assert cells == {(t, (c,), a) for t in ("moving", "sliding", "hardmove", "parking")
                     for c in (1.0, 1.5, 2.0)
                     for a in ("chpo", "hppo-lag", "paddpg-lag", "pdqn-rco")}
    assert len(sweep.runs) == 144 + 12  # 3 seeds per cell, plus HPO once per task and seed
    assert {r.config.seed for r in sweep.runs} == {0, 1, 2}
    assert all(r.config.total_steps is None for r in sweep.runs)  # per-task default budgets
    # The tasks' own zones and cost mode, named in each run's config.json (as chpo train
    # resolves them), so a rerun's comparison with the folder sees the same values.
    assert all(r.config.num_zones is None and r.config.cost_mode is None for r in sweep.runs)
    moving = next(r for r in sweep.runs if r.config.task == "moving")
    defaults = {f.name: f.default for f in dataclasses.fields(TASKS["moving"])}
    assert {k: expected_config(moving)[k] for k in ("num_zones", "cost_mode")} == {
        k: defaults[k] for k in ("num_zones", "cost_mode")}
    assert sweep.eval.episodes == 40 and not sweep.eval.stochastic
    assert sweep.eval.seed not in {0, 1, 2}
    ca_study = load_grid(ROOT / "benchmarks" / "ca_study.yaml").runs
    assert len(ca_study) == 48 + 9  # 4 tasks x 4 margins x 3 seeds, HardMove's 3 more margins
    assert sorted({r.config.switch_margin for r in ca_study if r.config.task == "moving"}) == [
        -0.75, -0.5, -0.25, 0.0]


def test_run_names_are_readable_and_exact():
    assert run_name({}) == "run"
    assert run_name({"cost_limits": (1.0, 0.5), "normalize_obs": False, "lr": 3e-05,
                     "speed_limit": None}) == \
        "cost_limits=1+0.5,normalize_obs=false,lr=3e-05,speed_limit=None"
    assert run_name({"task": "a/b c"}) == "task=a_b_c"


@pytest.mark.parametrize(("document", "needles"), [
    ([1, 2], ["expected a mapping", "[1, 2]"]),
    ({"bsae": {"task": "moving"}}, ["unknown section 'bsae'", "'task': 'moving'"]),
    ({"base": {"totl_steps": 10}}, ["base", "unknown key 'totl_steps'", "value 10"]),
    ({"grid": {"sed": [0, 1]}}, ["grid", "unknown key 'sed'", "[0, 1]"]),
    ({"eval": {"episods": 5}}, ["eval", "unknown key 'episods'", "value 5"]),
    ({"eval": {"episodes": "five"}}, ["eval.episodes", "int", "'five'"]),
    ({"eval": {"episodes": 0}}, ["eval.episodes", ">= 1", "0"]),
    ({"grid": {"seed": 0}}, ["seed", "non-empty list", "got 0"]),
    ({"grid": {"seed": []}}, ["seed", "non-empty list", "[]"]),
    ({"base": {"total_steps": "many"}}, ["base.total_steps", "integer", "'many'"]),
    ({"grid": {"normalize_obs": [1]}}, ["normalize_obs", "true or false", "got 1"]),
    ({"base": {"seed": 0}, "grid": {"seed": [1, 2]}}, ["'seed' is set in base too", "[1, 2]"]),
    ({"grid": {"cost_limit": [1], "cost_limits": [[1]]}}, ["cost_limit or cost_limits"]),
    ({"grid": {"gamma": [0.99, 1.5]}}, ["run gamma=1.5", "gamma must be in (0, 1]", "1.5"]),
    ({"grid": {"task": ["moving", "flying"]}}, ["run task=flying", "'flying'"]),
    ({"base": {"eval_episodes": 5}}, ["'eval_episodes'", "value 5", "eval: section"]),
    ({"grid": [{"seed": [0]}, {"seed": [0]}]}, ["folder name 'seed=0'"]),
])
def test_bad_grid_files_name_the_key_and_value(document, needles):
    with pytest.raises(SweepError) as err:
        parse_grid(document, source="g.yaml")
    for needle in needles:
        assert needle in str(err.value), (needle, str(err.value))


def test_cli_reports_a_bad_grid_file(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("base:\n  task: moving\n  learning_rat: 0.1\n")
    assert main(["sweep", str(bad), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "learning_rat" in err and "0.1" in err and str(bad) in err
    assert not (tmp_path / "out").exists()
    tiny = tmp_path / "tiny.yaml"
    tiny.write_text(TINY_GRID)
    assert main(["sweep", str(tiny), "--out", str(tmp_path / "o"), "--ray-address", "x:1"]) == 2
    assert "--backend ray" in capsys.readouterr().err


def test_only_runs_part_of_the_grid_into_a_folder_the_whole_grid_continues(tmp_path, capsys):
    tiny = tmp_path / "tiny.yaml"
    tiny.write_text(TINY_GRID)
    out = tmp_path / "part"
    assert main(["sweep", str(tiny), "--out", str(out), "--workers", "2",
                 "--only", "algo=hpo", "--only", "seed=1"]) == 0
    assert "--only selects 1 of the 4 runs" in capsys.readouterr().out
    rows = json.loads((out / "results.json").read_text())
    assert [r["run"] for r in rows] == ["algo=hpo,seed=1"]
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["algo=hpo,seed=1"]
    # Another part (seed 0) joins the same folder; the results list both parts' runs.
    sweep = load_grid(tiny)
    lines: list[str] = []
    assert run_sweep(sweep, out, workers=2, log=lines.append,
                     only={"seed": ["0"]}) == []
    assert lines[0] == "--only selects 2 of the 4 runs"
    assert lines[1].endswith("1 finished, 0 to resume, 2 to start"), lines[1]
    assert {r["run"] for r in json.loads((out / "results.json").read_text())} == {
        "algo=hpo,seed=1", "algo=chpo,seed=0", "algo=hpo,seed=0"}
    # Bad selections name the key or value, and start nothing.
    for only, needles in ((["alg=hpo"], ["'alg'", "algo, seed"]),
                          (["algo=hppo"], ["algo=hppo", "chpo, hpo"]),
                          (["algo"], ["'algo'", "KEY=VALUE"])):
        assert main(["sweep", str(tiny), "--out", str(tmp_path / "bad"),
                     *[f"--only={o}" for o in only]]) == 2
        err = capsys.readouterr().err
        for needle in needles:
            assert needle in err, (needle, err)
    assert not (tmp_path / "bad").exists()


# ---------------------------------------------------------------------------- local sweep


@pytest.mark.timeout(600)
def test_local_sweep_writes_run_folders_and_results(local_sweep, grid_file, capsys):
    out, lines = local_sweep
    rows = json.loads((out / "results.json").read_text())
    assert [r["run"] for r in rows] == NAMES
    for row in rows:
        assert row["env_steps"] == 1280 and row["episodes"] == 5
        assert row["task"] == "moving" and row["cost_limit"] == 0.1
        assert len(row["episode_returns"]) == len(row["episode_costs"]) == 5
        assert row["reward_mean"] == pytest.approx(np.mean(row["episode_returns"]), abs=1e-12)
        assert row["train_seconds"] > 0 and row["deterministic"] is False
        assert row["eval_seed"] == 1_000_000 + 1000 * 1  # chpo eval's default seed 1
    # Different seeds and algorithms give different rows (the check below is not vacuous).
    assert len({json.dumps(without_timing([r])[0], sort_keys=True) for r in rows}) == 4
    table = (out / "results.md").read_text()
    assert "4 of 4 runs finished" in table and all(f"| {n} |" in table for n in NAMES)
    # Progress: a line per finished run with done/total; an ETA while runs remain.
    finished = [line for line in lines if line.startswith("[")]
    assert [line.split("]")[0] for line in finished] == ["[1/4", "[2/4", "[3/4", "[4/4"]
    assert "ETA" in finished[0] and "ETA" not in finished[-1]
    # An ordinary run folder: chpo eval reproduces its row, and resume accepts it.
    run = out / NAMES[0]
    for name in ("config.json", "progress.csv", "checkpoint.pt", "eval.json", "curves.png"):
        assert (run / name).exists(), name
    assert json.loads((run / "config.json").read_text())["torch_threads"] == 1
    again = out / "again.json"
    assert main(["eval", "--run", str(run), "--episodes", "5", "--stochastic",
                 "--json", str(again)]) == 0
    assert json.loads(again.read_text())["episode_returns"] == rows[0]["episode_returns"]
    capsys.readouterr()
    # Rerunning the finished sweep starts nothing and leaves the rows as they were.
    lines2: list[str] = []
    assert run_sweep(load_grid(grid_file), out, workers=2, log=lines2.append) == []
    assert lines2 == [f"sweep {out}: 4 runs, 4 finished, 0 to resume, 0 to start"]
    assert json.loads((out / "results.json").read_text()) == rows


def test_a_changed_grid_does_not_reuse_a_folder(local_sweep, tmp_path):
    out, _ = local_sweep
    changed = tmp_path / "changed.yaml"
    changed.write_text(TINY_GRID.replace("update_epochs: 2", "update_epochs: 3"))
    with pytest.raises(SweepError, match=r"update_epochs: folder 2, grid 3"):
        run_sweep(load_grid(changed), out, workers=1, log=lambda line: None)


def test_a_field_added_later_takes_its_default_in_an_old_folder(tmp_path):
    # A folder written before a TrainConfig field existed is the run its default gives (as
    # chpo train --resume reads it), not a mismatch; a stored value other than the default is.
    from chpo_core.sweep import expected_config

    sweep = parse_grid({"base": {"task": "moving"}, "grid": {"seed": [0]}})
    run = tmp_path / "seed=0"
    run.mkdir()
    old = expected_config(sweep.runs[0])
    del old["zone_obs"]
    (run / "config.json").write_text(json.dumps(old))
    assert run_status(run, sweep.runs[0], sweep.eval) == "new"  # no checkpoint yet
    (run / "config.json").write_text(json.dumps({**old, "zone_obs": "geometry"}))
    with pytest.raises(SweepError, match=r"zone_obs: folder 'geometry', grid 'offsets'"):
        run_status(run, sweep.runs[0], sweep.eval)


@pytest.mark.parametrize(("content", "needle"), [
    (b"{\"task\": \"mov", "is not readable JSON"), (b"[1, 2]", "holds a list"),
    (b"\xff\xfe", "is not readable JSON")])
def test_a_damaged_config_json_is_named(tmp_path, content, needle):
    sweep = parse_grid({"base": {"task": "moving"}, "grid": {"seed": [0]}})
    run = tmp_path / "seed=0"
    run.mkdir()
    (run / "config.json").write_bytes(content)
    with pytest.raises(SweepError, match=needle) as err:
        run_status(run, sweep.runs[0], sweep.eval)
    assert str(run / "config.json") in str(err.value)


def test_a_failed_run_is_reported_and_the_others_go_on(tmp_path):
    import fcntl

    sweep = parse_grid({"base": {"task": "moving", "num_zones": 4, "total_steps": 320,
                                 "num_envs": 4, "rollout_steps": 40, "update_epochs": 1},
                        "grid": {"seed": [0, 1]}, "eval": {"episodes": 2}})
    busy = tmp_path / "seed=0"
    busy.mkdir()
    lines: list[str] = []
    with open(busy / ".lock", "w") as held:  # another process trains this run
        fcntl.flock(held, fcntl.LOCK_EX)
        failed = run_sweep(sweep, tmp_path, workers=2, log=lines.append)
    assert [spec.name for spec in failed] == ["seed=0"]
    assert any(line.startswith("[failed] seed=0: exit code 1") for line in lines)
    assert "is in use by another process" in (busy / "train.log").read_text()
    assert [r["run"] for r in json.loads((tmp_path / "results.json").read_text())] == ["seed=1"]
    assert lines[-1].endswith(f"1 of 2 runs finished, 1 failed; {tmp_path / 'results.md'}")


# ---------------------------------------------------------------------------- Ray


# Slow: on a fresh clone under load this test took 412 s and once over 600 s, while the same
# grid through `chpo sweep --backend ray` took about a minute there (its Ray workers sat
# idle ~40 s before the first task). Until that is understood it runs in `make test-slow`.
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_ray_backend_gives_the_local_rows(local_sweep, grid_file, tmp_path):
    ray = pytest.importorskip("ray")
    out, _ = local_sweep
    lines: list[str] = []
    assert run_sweep(load_grid(grid_file), tmp_path / "ray", workers=2, backend="ray",
                     log=lines.append) == []
    assert not ray.is_initialized()  # the sweep's private instance is gone
    local = json.loads((out / "results.json").read_text())
    on_ray = json.loads((tmp_path / "ray" / "results.json").read_text())
    assert without_timing(on_ray) == without_timing(local)
    for name in NAMES:
        assert progress_rows(tmp_path / "ray" / name) == progress_rows(out / name)


# ---------------------------------------------------------------------------- SIGKILL


def _sweep_processes(marker: str) -> list[int]:
    """PIDs whose command line mentions ``marker`` (the sweep folder)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and int(entry.name) != os.getpid():
            try:
                if marker in (entry / "cmdline").read_bytes().decode(errors="replace"):
                    pids.append(int(entry.name))
            except OSError:
                continue
    return pids


@pytest.mark.timeout(600)
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc for leftover workers")
def test_sigkill_then_rerun_ends_with_the_uninterrupted_rows(local_sweep, grid_file, tmp_path):
    out, _ = local_sweep
    killed = tmp_path / "killed"
    command = [sys.executable, "-m", "chpo_core.cli", "sweep", str(grid_file), "--out",
               str(killed), "--workers", "2"]
    proc = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300

    def state() -> tuple[list[str], list[str]]:
        finished = [n for n in NAMES if (killed / n / "eval.json").exists()]
        training = [n for n in NAMES if (killed / n / "progress.csv").exists()
                    and not (killed / n / "eval.json").exists()]
        return finished, training

    # Kill after the first run finished while another one trains.
    while not (state()[0] and state()[1]):
        assert proc.poll() is None and time.monotonic() < deadline, "the sweep ended first"
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    finished, training = state()
    assert len(finished) < 4 and training
    # Its workers die with it (nothing keeps writing into the folder).
    for _ in range(200):
        if not _sweep_processes(str(killed)):
            break
        time.sleep(0.05)
    assert _sweep_processes(str(killed)) == []
    # The rerun resumes the interrupted runs and ends with the uninterrupted rows.
    lines: list[str] = []
    assert run_sweep(load_grid(grid_file), killed, workers=2, log=lines.append) == []
    assert f"{len(finished)} finished" in lines[0]
    rows = json.loads((killed / "results.json").read_text())
    assert without_timing(rows) == without_timing(json.loads((out / "results.json").read_text()))
    for name in NAMES:
        kept = progress_rows(killed / name)
        assert [int(r["epoch"]) for r in kept] == list(range(1, TINY_EPOCHS + 1))
        assert kept == progress_rows(out / name)


def _two_epoch_run(out: Path, tensorboard: bool = False) -> Path:
    config = TrainConfig(task="moving", num_zones=4, num_envs=2, rollout_steps=16,
                         update_epochs=1, torch_threads=1, checkpoint_every=2, total_steps=128)
    train(config, out, progress=False, max_epochs=2, evaluate_at_end=False,
          tensorboard=tensorboard)
    return out


def test_resume_never_keeps_a_progress_log_with_a_gap(tmp_path):
    # The checkpoint holds its epochs' rows: the lost epoch 1 is written back.
    run = _two_epoch_run(tmp_path / "run")
    path = run / "progress.csv"
    full = path.read_text()
    lines = full.splitlines()
    path.write_text("\n".join([lines[0], lines[2]]) + "\n")  # epoch 1 lost
    with pytest.warns(RepairWarning, match="rebuilt from the rows the checkpoint holds"):
        train(None, run, resume=True, progress=False, max_epochs=2, tensorboard=False)
    assert path.read_text() == full
    # A checkpoint from before it held rows: refused, naming the missing epoch.
    state = torch.load(run / "checkpoint.pt", weights_only=True)
    del state["progress"]
    torch.save(state, run / "checkpoint.pt")
    path.write_text("\n".join([lines[0], lines[2]]) + "\n")
    with pytest.warns(CheckpointWarning), \
            pytest.raises(ProgressError, match=r"epochs 1\.\.2 once each.*missing 1"):
        train(None, run, resume=True, progress=False, tensorboard=False)


def _scalar_steps(tb: Path, tag: str) -> list[int]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(tb))
    events.Reload()
    return [e.step for e in events.Scalars(tag)]


def test_resume_purges_tensorboard_events_by_env_step(tmp_path):
    # A kill after epoch 3 was logged but before its checkpoint: resume from epoch 2's.
    run = _two_epoch_run(tmp_path / "run", tensorboard=True)
    at_epoch_2 = (run / "checkpoint.pt").read_bytes()
    train(None, run, resume=True, progress=False, max_epochs=3, evaluate_at_end=False)
    (run / "checkpoint.pt").write_bytes(at_epoch_2)
    train(None, run, resume=True, progress=False, max_epochs=4, evaluate_at_end=False)
    with open(run / "progress.csv", newline="") as f:
        steps = [int(r["global_step"]) for r in csv.DictReader(f)]
    assert len(steps) == 4
    # Each epoch's event once (epoch 3's first try dropped), epochs 1-2's kept.
    assert _scalar_steps(run / "tb", "charts/episodic_return") == steps


# ---------------------------------------------------------------------------- the report


def _report_module():
    spec = importlib.util.spec_from_file_location("table1_report",
                                                  ROOT / "benchmarks" / "table1_report.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_table1_report_from_the_tiny_sweep(local_sweep, tmp_path):
    out, _ = local_sweep
    written = _report_module().report(out, tmp_path)
    names = {p.name for p in written}
    assert {"table1.md", "table1.json", "curves_moving.png", "chpo_vs_hpo.png",
            "ca_study.png"} <= names
    for path in written:
        if path.suffix == ".png":
            assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 5000
    rows = json.loads((out / "results.json").read_text())
    table = (tmp_path / "table1.md").read_text()
    assert "| task | limit | CHPO | HPO | CHPO C/A |" in table
    line = next(t for t in table.splitlines() if t.startswith("| moving | 0.1 |"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    # Each cell pools the 2 seeds' 10 episodes; recomputed here from results.json.
    limit = 0.1
    pooled = {}
    for col, algo in ((2, "chpo"), (3, "hpo")):
        returns = np.concatenate([r["episode_returns"] for r in rows if r["algo"] == algo])
        costs = np.concatenate([r["episode_costs"] for r in rows if r["algo"] == algo])
        pooled[algo] = (returns.mean(), costs.mean())
        assert f"{returns.mean():.2f} ± {returns.std():.2f}" in cells[col]
        assert f"{costs.mean():.2f} ± {costs.std():.2f}" in cells[col]
        assert cells[col].endswith("✓") == (costs.mean() <= limit)
    within = {a: r for a, (r, c) in pooled.items() if c <= limit}
    assert within, "the tiny grid should leave one method within the limit"
    best = max(within, key=within.__getitem__)
    assert cells[{"chpo": 2, "hpo": 3}[best]].startswith("**")
    assert sum(c.startswith("**") for c in cells[2:4]) == 1
    ca = np.mean([r["ca_ratio"] for r in rows if r["algo"] == "chpo"])
    assert cells[4] == f"{ca:.2f}" and 0 < ca < 1  # CHPO made cost updates
    assert json.loads((tmp_path / "table1.json").read_text()) == rows


def test_table1_report_joins_a_sweep_folder_and_a_rows_file(local_sweep, grid_file, tmp_path):
    # A rows file stands for runs whose folders are gone (another machine, a lost disk):
    # its runs are in the table but not in the curves, and a figure that would show only a
    # subset of a task's runs is not drawn.
    import shutil

    out, _ = local_sweep
    report = _report_module()
    rows = json.loads((out / "results.json").read_text())
    rows_file = tmp_path / "chpo_rows.json"
    rows_file.write_text(json.dumps([r for r in rows if r["algo"] == "chpo"]))
    part = tmp_path / "hpo_sweep"
    part.mkdir()
    (part / "results.json").write_text(json.dumps([r for r in rows if r["algo"] == "hpo"]))
    for row in rows:
        if row["algo"] == "hpo":
            shutil.copytree(out / row["run"], part / row["run"])
    whole, joined = tmp_path / "whole", tmp_path / "joined"
    report.report(out, whole)
    notes: list[str] = []
    written = {p.name for p in report.report([part, rows_file], joined, grid_file, notes)}
    table = (joined / "table1.md").read_text().splitlines()
    # The same cells as the one-folder report's, from the same episodes.
    assert table[4:] == (whole / "table1.md").read_text().splitlines()[4:]
    assert f"{len(rows)} of the {len(rows)} runs of `{grid_file.name}`" in table[2]
    assert "complete" in table[2] and str(rows_file) in table[2]
    assert "curves_moving.png" not in written and "chpo_vs_hpo.png" not in written
    assert any(n.startswith("curves_moving.png not drawn") for n in notes)
    assert {r["run"] for r in json.loads((joined / "table1.json").read_text())} == {
        r["run"] for r in rows}
    # Half the grid: counted as such.
    report.report([part], tmp_path / "half", grid_file)
    head = (tmp_path / "half" / "table1.md").read_text().splitlines()[2]
    n_hpo = sum(r["algo"] == "hpo" for r in rows)
    assert f"{n_hpo} of the {len(rows)} runs" in head and "a partial result" in head
    # A run in two sources would count its episodes twice.
    with pytest.raises(SystemExit, match="is in both"):
        report.report([out, rows_file], tmp_path / "twice")


def test_the_eta_weighs_each_run_left_by_its_steps_and_algorithm():
    from chpo_core.sweep import remaining_seconds

    sweep = parse_grid({"base": {"task": "hardmove", "num_envs": 4, "rollout_steps": 10},
                        "grid": [{"algo": ["chpo"], "total_steps": [400, 800]},
                                 {"algo": ["hpo"], "total_steps": [400]}]})
    short, long_, hpo = sweep.runs
    # chpo took 4 s for 400 steps (0.01 s a step): 800 more steps are 8 s; hpo, of which
    # nothing finished, goes at the overall rate (also 0.01 s a step here).
    assert remaining_seconds([(short, 4.0)], [long_]) == pytest.approx(8.0)
    assert remaining_seconds([(short, 4.0)], [hpo]) == pytest.approx(4.0)
    assert remaining_seconds([(short, 4.0), (hpo, 40.0)], [long_, hpo]) == pytest.approx(
        8.0 + 40.0)
    assert remaining_seconds([], [long_]) == 0.0

"""Fault matrix of the files a run trusts and of the inputs at its edge.

Tries, as a user would, every damaged-file class on every path that reads the file
(``chpo eval --run``, ``chpo train --resume``, the learner's ``resume``, the policy's
``PolicyUpdate``), damaged ``progress.csv`` / ``config.json`` on resume, config holes
(non-finite floats, counts < 1, mistyped values), non-real actions, actions of an unknown
``source``, and starting a run over an existing one. Prints tried / handled per area and
every case with what the user saw; ``--md`` also writes that as Markdown.

A case is *handled* when the user gets one clear error naming the file, field or flag
(exit code != 0 for the CLI; no traceback of a raw exception; never torch's advice to load
with ``weights_only`` off), or, where the project repairs (a ``progress.csv`` rebuilt from
the checkpoint), when the result is checked to be right: exit 0 and ``progress.csv`` holding
exactly epochs 1..N, the checkpoint's rows unchanged. The CLI runs in this process
(``chpo_core.cli.main``, which the ``chpo`` command calls), the learner refusal as a
``chpo-learner`` process.

    PYTHONPATH=. .venv/bin/python benchmarks/fault_matrix_files.py \\
        --md benchmarks/results/fault_matrix_files.md          # about 2 min
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import io
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
import types
import typing
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

from benchmarks.provenance import git_commit  # noqa: E402
from chpo_core.checkpoint import save_checkpoint, sha256_of  # noqa: E402
from chpo_core.cli import main as chpo  # noqa: E402
from chpo_core.config import TrainConfig  # noqa: E402
from chpo_core.training import train  # noqa: E402

TORCH_ADVICE = ("weights_only=False", "weights_only` set to `False", "weights_only set to False")
TINY = ["--task", "hardmove", "--num-envs", "2", "--rollout-steps", "16", "--update-epochs",
        "1", "--minibatch-size", "16", "--torch-threads", "1", "--eval-episodes", "2",
        "--checkpoint-every", "2", "--total-steps", "192", "--seed", "3"]  # 6 epochs
PAYLOAD_MARK = "PAYLOAD RAN"


class Payload:
    """Code in a pickle: unpickling it would print PAYLOAD_MARK."""

    def __reduce__(self) -> tuple[Any, ...]:
        return (print, (PAYLOAD_MARK,))


@dataclasses.dataclass
class Case:
    area: str
    name: str
    handled: bool
    seen: str


CASES: list[Case] = []
SCRUB: list[tuple[str, str]] = []


def scrub(text: str) -> str:
    for old, new in SCRUB:
        text = text.replace(old, new)
    return " ".join(text.split())[:300]


def record(area: str, name: str, handled: bool, seen: str) -> None:
    CASES.append(Case(area, name, handled, scrub(seen)))
    print(f"  [{'ok' if handled else 'MISHANDLED'}] {area} / {name}: {scrub(seen)}",
          flush=True)


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    """``chpo ARGV`` in this process: exit code, stdout, stderr (a raw exception is code
    ``-1`` with its traceback line in stderr)."""
    out, err = io.StringIO(), io.StringIO()
    code: int
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), \
            warnings.catch_warnings():
        warnings.simplefilter("always")
        try:
            code = chpo(argv)
        except SystemExit as exc:  # argparse
            code = exc.code if isinstance(exc.code, int) else 1
        except Exception as exc:
            code = -1
            print(f"Traceback (raw exception): {type(exc).__name__}: {exc}", file=sys.stderr)
    return code, out.getvalue(), err.getvalue()


def clear_error(code: int, out: str, err: str, *names: str) -> tuple[bool, str]:
    """A CLI refusal: exit code != 0, one ``chpo ...:`` line naming every one of
    ``names``, no traceback, no advice to load with weights_only off, no payload run."""
    lines = [line for line in err.splitlines() if line.startswith("chpo ")]
    message = lines[-1] if lines else err.strip()
    ok = (code not in (0, -1) and bool(lines) and "Traceback" not in err
          and all(n in message for n in names)
          and not any(a in err for a in TORCH_ADVICE) and PAYLOAD_MARK not in out)
    return ok, f"exit {code}: {message}"


# -- damaged checkpoints ------------------------------------------------------------------------
def flipped(data: bytes, seed: int, tail: int | None = None) -> bytes:
    rng = np.random.default_rng(seed)
    out = bytearray(data)
    low = 0 if tail is None else len(out) - tail
    for i in rng.choice(np.arange(low, len(out)), 64, replace=False):
        out[i] ^= int(rng.integers(1, 256))
    return bytes(out)


def torch_bytes(obj: Any) -> bytes:
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    return buffer.getvalue()


def checksummed_bytes(obj: Any, tmp: Path) -> bytes:
    return save_checkpoint(obj, tmp / "scratch.pt").read_bytes()


def damaged_checkpoints(good: bytes, tmp: Path) -> dict[str, bytes | None]:
    """Name -> bytes of checkpoint.pt (``None``: no file; ``b"DIR"``: a folder there)."""
    state = torch.load(io.BytesIO(good), weights_only=True)
    rng = np.random.default_rng(0)
    other = dict(state)
    other_model = {k: v[..., :1].clone() if v.ndim else v for k, v in state["model"].items()}
    other["model"] = other_model  # weights of another shape than the architecture says
    cases: dict[str, bytes | None] = {
        "missing file": None,
        "a folder in its place": b"DIR",
        "empty file": b"",
        "random bytes (16)": rng.integers(0, 256, 16, np.uint8).tobytes(),
        "random bytes (4 KiB)": rng.integers(0, 256, 4096, np.uint8).tobytes(),
        "random bytes (1 MiB)": rng.integers(0, 256, 1 << 20, np.uint8).tobytes(),
        "text file": b"model = 'checkpoint'\n",
    }
    for fraction in (0.001, 0.1, 0.5, 0.9):
        cases[f"truncated to {fraction:.1%}"] = good[: int(len(good) * fraction)]
    cases["truncated: checksum removed"] = good[:-76]
    cases["truncated: last byte removed"] = good[:-1]
    for seed in range(5):
        cases[f"64 flipped bytes, anywhere (seed {seed})"] = flipped(good, seed)
    for seed in range(3):
        cases[f"64 flipped bytes in the last 200 (seed {seed})"] = flipped(good, seed, 200)
    cases["1 flipped bit in the middle"] = _flip_bit(good, len(good) // 2)
    cases["{} (checksummed)"] = checksummed_bytes({}, tmp)
    cases["{} (plain torch.save)"] = torch_bytes({})
    cases["a list (plain torch.save)"] = torch_bytes([1, 2, 3])
    cases["a tensor (plain torch.save)"] = torch_bytes(torch.zeros(3))
    cases["no 'model' (checksummed)"] = checksummed_bytes(
        {k: v for k, v in state.items() if k != "model"}, tmp)
    cases["no 'counters' (checksummed)"] = checksummed_bytes(
        {k: v for k, v in state.items() if k != "counters"}, tmp)
    cases["config not a dict (checksummed)"] = checksummed_bytes({**state, "config": [1]}, tmp)
    cases["epoch -1 (checksummed)"] = checksummed_bytes(
        {**state, "counters": {**state["counters"], "epoch": -1}}, tmp)
    cases["unknown config field (checksummed)"] = checksummed_bytes(
        {**state, "config": {**state["config"], "no_such_field": 1}}, tmp)
    cases["weights of another shape (checksummed)"] = checksummed_bytes(other, tmp)
    cases["code in the pickle (checksummed)"] = checksummed_bytes({**state, "x": Payload()},
                                                                  tmp)
    cases["code in the pickle (plain torch.save)"] = torch_bytes({**state, "x": Payload()})
    return cases


def _flip_bit(data: bytes, at: int) -> bytes:
    out = bytearray(data)
    out[at] ^= 0x01
    return bytes(out)


def place_checkpoint(run: Path, data: bytes | None) -> Path:
    path = run / "checkpoint.pt"
    if path.is_dir():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)
    if data == b"DIR":
        path.mkdir()
    elif data is not None:
        path.write_bytes(data)
    return path


USABLE_BY = {"unknown config field (checksummed)": {"resume", "policy"}}
"""Damage a consumer need not refuse, since it does not read that part: ``chpo train
--resume`` takes config.json, the policy only the network. Its success is then checked."""


def checkpoint_areas(template: Path, tmp: Path) -> None:
    good = (template / "checkpoint.pt").read_bytes()
    cases = damaged_checkpoints(good, tmp)
    ros = ros_available()
    for name, data in cases.items():
        run = copy_run(template, tmp / "ck")
        before = read_rows(run / "progress.csv")
        path = place_checkpoint(run, data)
        code, out, err = run_cli(["eval", "--run", str(run), "--episodes", "1"])
        ok, seen = clear_error(code, out, err, str(path))
        record("checkpoint: chpo eval --run", name, ok, seen)
        code, out, err = run_cli(["train", "--resume", str(run), "--no-progress"])
        if code == 0 and "resume" in USABLE_BY.get(name, ()):
            ok, seen = resumed_right(run, before)
            seen = f"exit 0 (the run's config.json is what resumes), {seen}"
        else:
            ok, seen = clear_error(code, out, err, str(path))
        record("checkpoint: chpo train --resume", name, ok, seen)
        if ros:  # the damaged file again: a resume that worked replaced it
            ros_checkpoint_cases(name, place_checkpoint(run, data), data, good)
        shutil.rmtree(run)


def ros_available() -> bool:
    try:
        import chpo_ros.nodes.learner_node
        import chpo_ros.nodes.policy_node  # noqa: F401
    except ImportError:
        return False
    return True


def ros_checkpoint_cases(name: str, path: Path, data: bytes | None, good: bytes) -> None:
    """The learner's resume steps (``LearnerNode.__init__`` without the node) and the policy's
    ``PolicyUpdate`` steps (``PolicyNode._on_update``: verify, compare the network, swap)."""
    from chpo_core.algos import CHPO
    from chpo_core.policy import HybridActorCritic
    from chpo_ros.nodes.learner_node import load_resumed, resume_checkpoint, resumed_config
    from chpo_ros.nodes.policy_node import verified_state

    def learner() -> str:
        state = resume_checkpoint(str(path))
        algo = CHPO(resumed_config(state, 1))
        load_resumed(algo, state, str(path))
        return f"resumed at epoch {algo.epoch}"

    architecture = torch.load(io.BytesIO(good), weights_only=True)["architecture"]

    def policy() -> str:
        state = verified_state(str(path), sha256_of(path))
        if state["architecture"] != architecture:
            raise ValueError(f"its network {state['architecture']} is not this node's")
        HybridActorCritic.from_architecture(architecture).load_state_dict(state["model"])
        return "swapped in"

    def attempt(area: str, consumer: str, call: Callable[[], str], prefix: str) -> None:
        out = io.StringIO()
        try:
            with contextlib.redirect_stdout(out), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                result = call()
        except ValueError as err:
            message = str(err)
            ok = ((str(path) in message or message.startswith(prefix or "-"))
                  and not any(a in message for a in TORCH_ADVICE)
                  and PAYLOAD_MARK not in out.getvalue())
            record(area, name, ok, f"ValueError: {message}")
            return
        except Exception as err:
            record(area, name, False, f"raw {type(err).__name__}: {err}")
            return
        record(area, name, consumer in USABLE_BY.get(name, ()), f"no error: {result}")

    attempt("checkpoint: learner -p resume:=", "learner", learner, "parameter resume")
    if data is not None and data != b"DIR":
        # The message's sha256 is the damaged file's own: only the load can refuse it.
        attempt("checkpoint: PolicyUpdate (right sha256)", "policy", policy, "")


# -- progress.csv and config.json on resume -----------------------------------------------------
def read_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def progress_damages(text: str) -> dict[str, str | bytes | None]:
    lines = text.splitlines(keepends=True)
    header, rows = lines[0], lines[1:]
    extra = rows[-1].replace(rows[-1].split(",", 1)[0], "5", 1)  # a row after the checkpoint
    return {
        "emptied": "",
        "header only": header,
        "deleted": None,
        "cut mid-row (row 2)": header + rows[0] + rows[1][: len(rows[1]) // 2],
        "cut mid-row (last row)": "".join(lines[:-1]) + rows[-1][:10],
        "cut inside the header": header[:15],
        "cut in a row after the checkpoint (epoch 5)": text + extra[:12],
        "a row removed (epoch 2)": header + "".join(rows[:1] + rows[2:]),
        "a row duplicated (epoch 3)": header + "".join(rows[:3] + rows[2:]),
        "rows reordered": header + "".join(rows[::-1]),
        "epoch cell not a number": header + "".join(rows[:1]) + "x" + rows[1][1:]
                                   + "".join(rows[2:]),
        "random bytes": np.random.default_rng(1).integers(0, 256, 500, np.uint8).tobytes(),
        "invalid UTF-8 in a cell": (header + "".join(rows[:2])).encode() + b"\xff\xfe,1\r\n",
        "extra cells in a row": header + rows[0].rstrip("\r\n") + ",9,9\r\n" + "".join(rows[1:]),
    }


def write_damage(path: Path, damage: str | bytes | None) -> None:
    if damage is None:
        path.unlink()
    elif isinstance(damage, bytes):
        path.write_bytes(damage)
    else:
        path.write_text(damage, newline="")


def resumed_right(run: Path, before: list[dict[str, str]]) -> tuple[bool, str]:
    rows = read_rows(run / "progress.csv")
    epochs = [r["epoch"] for r in rows]
    ok = epochs == [str(e) for e in range(1, 7)] and rows[:4] == before
    return ok, f"epochs {epochs[0] if epochs else '-'}..{epochs[-1] if epochs else '-'} " \
               f"({len(rows)} rows), rows 1..4 {'unchanged' if rows[:4] == before else 'CHANGED'}"


def progress_area(template: Path, legacy: bool, tmp: Path) -> None:
    area = ("progress.csv on --resume, checkpoint without rows (older)" if legacy
            else "progress.csv on --resume")
    text = (template / "progress.csv").read_text()
    for name, damage in progress_damages(text).items():
        run = copy_run(template, tmp / "pr")
        if legacy:
            make_legacy(run)
        before = read_rows(run / "progress.csv")
        csv_path = run / "progress.csv"
        write_damage(csv_path, damage)
        code, out, err = run_cli(["train", "--resume", str(run), "--no-progress"])
        if code == 0:
            ok, seen = resumed_right(run, before)
            notes = [line for line in err.splitlines() if "RepairWarning" in line]
            seen = f"exit 0, {seen}" + (f"; warned: {notes[0].split(': ', 2)[-1]}"
                                        if notes else "")
        else:
            ok, seen = clear_error(code, out, err, "progress.csv")
        record(area, name, ok, seen)
        shutil.rmtree(run)


def make_legacy(run: Path) -> None:
    state = torch.load(run / "checkpoint.pt", weights_only=True)
    del state["progress"]
    torch.save(state, run / "checkpoint.pt")


def config_json_area(template: Path, tmp: Path) -> None:
    damages: dict[str, str | None] = {
        "emptied": "", "not JSON": "{\"task\": ", "a list": "[1, 2]", "a number": "3",
        "unknown field": '{"no_such_field": 1}', "count as a string": '{"num_envs": "2"}',
        "Infinity (JSON extension)": '{"learning_rate": Infinity}',
        "NaN (JSON extension)": '{"log_std_init": NaN}',
        "out of range": '{"gamma": 5}', "wrong task": '{"task": "flying"}',
    }
    for name, damage in damages.items():
        run = copy_run(template, tmp / "cj")
        if damage is None:
            (run / "config.json").unlink()
        else:
            (run / "config.json").write_text(damage)
        code, out, err = run_cli(["train", "--resume", str(run), "--no-progress"])
        ok, seen = clear_error(code, out, err, "config.json")
        record("config.json on --resume", name, ok, seen)
        shutil.rmtree(run)
    run = copy_run(template, tmp / "cj")
    before = read_rows(run / "progress.csv")
    (run / "config.json").unlink()
    code, out, err = run_cli(["train", "--resume", str(run), "--no-progress"])
    ok, seen = resumed_right(run, before) if code == 0 else (False, err)
    ok = ok and (run / "config.json").exists() and "config.json is missing" in err
    record("config.json on --resume", "deleted (rebuilt from the checkpoint)", ok,
           f"exit {code}, {seen}")
    shutil.rmtree(run)


# -- config holes and CLI arguments -------------------------------------------------------------
def scalar_fields(kind: type) -> list[str]:
    hints = typing.get_type_hints(TrainConfig)
    names = []
    for f in dataclasses.fields(TrainConfig):
        hint = hints[f.name]
        if hint is kind or (isinstance(hint, types.UnionType)
                            and set(typing.get_args(hint)) == {kind, type(None)}):
            names.append(f.name)
    return names


COUNT_FIELDS = ("num_envs", "rollout_steps", "update_epochs", "minibatch_size", "total_steps",
                "torch_threads", "checkpoint_every", "eval_episodes", "cost_min_episodes",
                "cost_window", "replay_size", "replay_batch_size", "epsilon_steps", "n_step")


def config_areas(tmp: Path) -> None:
    out_dir = tmp / "holes"
    for field in scalar_fields(float):
        flag = "--" + field.replace("_", "-")
        for value in ("inf", "-inf", "nan"):
            code, out, err = run_cli(["train", "--out", str(out_dir), f"{flag}={value}",
                                      "--no-progress", *TINY])
            ok, seen = clear_error(code, out, err, field, value)
            ok = ok and not out_dir.exists()
            record("config: chpo train, non-finite floats", f"{flag} {value}", ok, seen)
    for field in COUNT_FIELDS:
        flag = "--" + field.replace("_", "-")
        for value in ("0", "-1"):
            argv = ["train", "--out", str(out_dir), "--no-progress", *TINY, f"{flag}={value}"]
            code, out, err = run_cli(argv)
            ok, seen = clear_error(code, out, err, field)
            ok = ok and not out_dir.exists()
            record("config: chpo train, counts < 1", f"{flag} {value}", ok, seen)
    code, out, err = run_cli(["train", "--out", str(out_dir), "--seed=-1", "--no-progress"])
    ok, seen = clear_error(code, out, err, "seed")
    record("config: chpo train, counts < 1", "--seed -1", ok, seen)
    typed = [(f, v) for f in scalar_fields(int) for v in ("3", 2.5, True)]
    typed += [(f, v) for f in scalar_fields(float) for v in ("0.1", True, 1j)]
    typed += [(f, v) for f in scalar_fields(bool) for v in (1, "yes")]
    # None is a value only of the optional fields (``str | None``: the task's default)
    typed += [(f, v) for f in scalar_fields(str) for v in (3, None)
              if v is not None or typing.get_type_hints(TrainConfig)[f] is str]
    typed += [("cost_limits", v) for v in ("1.0", (1j,), (math.nan,), ())]
    for field, value in typed:
        try:
            TrainConfig.from_dict({field: value})
        except ValueError as err:
            record("config: config.json / config_json values", f"{field} = {value!r}",
                   str(err).startswith(field), f"ValueError: {err}")
        except Exception as err:
            record("config: config.json / config_json values", f"{field} = {value!r}", False,
                   f"raw {type(err).__name__}: {err}")
        else:
            record("config: config.json / config_json values", f"{field} = {value!r}", False,
                   "accepted")


def eval_argument_area(template: Path, tmp: Path) -> None:
    for name, argv, names in (
            ("--episodes 0", ["--episodes", "0"], ["--episodes"]),
            ("--episodes -1", ["--episodes=-1"], ["--episodes"]),
            ("--seed -1", ["--seed=-1"], ["--seed"]),
            ("--episodes abc", ["--episodes", "abc"], ["--episodes"])):
        code, out, err = run_cli(["eval", "--run", str(template), *argv])
        if code == 2 and "error: argument --episodes" in err:  # argparse's own usage error
            ok, seen = "Traceback" not in err, f"exit 2: {err.strip().splitlines()[-1]}"
        else:
            ok, seen = clear_error(code, out, err, *names)
        record("chpo eval arguments", name, ok, seen)
    for name, run in (("--run of a missing folder", tmp / "none"),
                      ("--run of a file", template / "config.json")):
        code, out, err = run_cli(["eval", "--run", str(run)])
        ok, seen = clear_error(code, out, err, str(run))
        record("chpo eval arguments", name, ok, seen)


# -- actions ------------------------------------------------------------------------------------
def action_area() -> None:
    from chpo_core.gym_envs import MovingEnv
    from chpo_core.tasks import HybridVectorEnv, make_task

    env = HybridVectorEnv(make_task("moving"), num_envs=2)
    env.reset(seed=0)
    k_ok, p_ok = np.zeros(2, np.int64), np.zeros((2, 2))
    cases: list[tuple[str, Any, Any, str]] = [
        ("p complex", k_ok, p_ok + 0.5j, "'p'"),
        ("p complex, imaginary 0", k_ok, p_ok + 0j, "'p'"),
        ("p bool", k_ok, p_ok.astype(bool), "'p'"),
        ("p objects", k_ok, p_ok.astype(object), "'p'"),
        ("p strings", k_ok, [["0.1", "0.2"], ["0", "0"]], "'p'"),
        ("p with None", k_ok, [[0.1, None], [0.0, 0.0]], "'p'"),
        ("p NaN", k_ok, np.full((2, 2), np.nan), "'p'"),
        ("p inf", k_ok, np.full((2, 2), np.inf), "'p'"),
        ("p wrong shape", k_ok, np.zeros((2, 3)), "'p'"),
        ("k bool", np.array([True, False]), p_ok, "'k'"),
        ("k complex", np.array([1j, 0j]), p_ok, "'k'"),
        ("k 1.5", np.array([1.5, 0.0]), p_ok, "'k'"),
        ("k out of range", np.array([99, 0]), p_ok, "'k'"),
        ("k negative", np.array([-1, 0]), p_ok, "'k'"),
        ("k strings", np.array(["0", "1"]), p_ok, "'k'"),
    ]
    for name, k, p, field in cases:
        action_case("actions: tasks (HybridVectorEnv.step)", name,
                    lambda k=k, p=p: env.step(k, p), field)
    gym_env = MovingEnv()
    gym_env.reset(seed=0)
    for name, action, field in (("p complex", (0, np.array([0.5 + 1j, 0.0])), "'p'"),
                                ("p bool", (0, np.array([True, False])), "'p'"),
                                ("p strings", (0, ["0.1", "0.2"]), "'p'"),
                                ("k complex", (1j, np.zeros(2)), "'k'"),
                                ("k bool", (True, np.zeros(2)), "'k'")):
        action_case("actions: gymnasium env", name, lambda a=action: gym_env.step(a), field)


def action_case(area: str, name: str, call: Callable[[], Any], field: str) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            call()
        except ValueError as err:
            ok = field in str(err) and not caught
            extra = f" (+ warning {caught[0].category.__name__})" if caught else ""
            record(area, name, ok, f"ValueError: {err}{extra}")
            return
        except Exception as err:
            record(area, name, False, f"raw {type(err).__name__}: {err}")
            return
    record(area, name, False, "applied" + (f" with {caught[0].category.__name__}"
                                           if caught else ""))


def sim_source_area() -> None:
    try:
        from chpo_ros.messages.conversions import ActionData
        from sim_nodes.backends import TaskBackend
        from sim_nodes.loop import LockstepLoop, RealtimeLoop
    except ImportError as err:
        print(f"  (sim area skipped: {err})")
        return
    from chpo_core.tasks import make_task

    for source in (3, 4, 7, 100, 255):
        core = LockstepLoop(TaskBackend(make_task("moving")), action_timeout=1.0)
        core.reset(0, now=0.0)
        e, s = core.current
        out = core.on_action(ActionData(e, s, 1, np.full(2, 0.3, np.float32), source=source),
                             0.0)
        ok = (len(out) == 1 and out[0].fallback_applied and out[0].action_rejected
              and core.stats.actions_rejected == 1 and "'source'" in core.stats.last_rejection)
        record("actions: sim, unknown source (lockstep)", f"source {source}", ok,
               f"fallback {out[0].fallback_applied}, rejected {out[0].action_rejected}, "
               f"counted {core.stats.actions_rejected}: {core.stats.last_rejection}")
        rt = RealtimeLoop(TaskBackend(make_task("moving")), action_timeout=1.0)
        rt.reset(0, now=0.0)
        e, s = rt.current
        rt.on_action(ActionData(e, s, 1, np.full(2, 0.3, np.float32), source=source), 0.0)
        out = rt.on_tick(0.01)
        ok = (out[0].fallback_applied and out[0].action_rejected
              and rt.stats.actions_rejected == 1 and "'source'" in rt.stats.last_rejection)
        record("actions: sim, unknown source (real time)", f"source {source}", ok,
               f"fallback {out[0].fallback_applied}, rejected {out[0].action_rejected}, "
               f"counted {rt.stats.actions_rejected}")


# -- starting over an existing run --------------------------------------------------------------
def overwrite_area(template: Path, tmp: Path) -> None:
    run = copy_run(template, tmp / "ow")
    before = (run / "checkpoint.pt").read_bytes()
    code, out, err = run_cli(["train", "--out", str(run), "--no-progress", *TINY])
    ok, seen = clear_error(code, out, err, "--resume", str(run))
    ok = ok and (run / "checkpoint.pt").read_bytes() == before
    record("starting over a run", "chpo train --out DIR (DIR holds a run)", ok, seen)
    learner = shutil.which("chpo-learner") or str(Path(sys.executable).parent / "chpo-learner")
    if not Path(learner).exists():
        print("  (learner case skipped: no chpo-learner)")
        return
    SCRUB.insert(0, (learner, "chpo-learner"))
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
           "ROS_DOMAIN_ID": str(os.getpid() % 100 + 1),
           "ROS_LOG_DIR": tempfile.mkdtemp(prefix="fault-matrix-ros-log-"),
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([learner, "--ros-args", "-p", f"out_dir:={run}", "-p",
                           "tensorboard:=false"], env=env, capture_output=True, text=True,
                          timeout=120, check=False)
    message = (proc.stderr.strip().splitlines() or [""])[-1]
    ok = (proc.returncode not in (0, 1) and "resume" in message and str(run) in message
          and "Traceback" not in proc.stderr
          and (run / "checkpoint.pt").read_bytes() == before)
    record("starting over a run", "chpo-learner -p out_dir:=DIR (no resume)", ok,
           f"exit {proc.returncode}: {message}")


# -- the harness --------------------------------------------------------------------------------
def copy_run(src: Path, dst: Path) -> Path:
    if dst.exists():
        shutil.rmtree(dst)
    dst.mkdir(parents=True)
    for f in src.iterdir():
        if f.is_file():
            shutil.copy2(f, dst / f.name)
    return dst


def make_template(tmp: Path) -> Path:
    """A 6-epoch run stopped after its epoch-4 checkpoint (progress rows 1..4)."""
    run = tmp / "template"
    config = TrainConfig(task="hardmove", num_envs=2, rollout_steps=16, update_epochs=1,
                         minibatch_size=16, torch_threads=1, eval_episodes=2,
                         checkpoint_every=2, total_steps=192, seed=3)
    train(config, run, progress=False, tensorboard=False, max_epochs=4, evaluate_at_end=False)
    return run


def markdown(command: str, seconds: float) -> str:
    areas: dict[str, list[Case]] = {}
    for case in CASES:
        areas.setdefault(case.area, []).append(case)
    tried = len(CASES)
    handled = sum(c.handled for c in CASES)
    lines = ["# Fault matrix: files and inputs at the edge", "",
             f"`{command}` ({time.strftime('%Y-%m-%d')}, {seconds:.0f} s; commit of the code: "
             f"`{git_commit()}`)", "",
             f"**{tried} cases tried, {handled} handled, {tried - handled} mishandled.** "
             "Handled: one clear error naming the file, field or flag (exit code != 0, no "
             "traceback, no advice to load with weights_only off), or a repair checked to be "
             "right (a resume whose progress.csv holds exactly epochs 1..6 with the "
             "checkpoint's rows 1..4 unchanged). The damaged run is a 6-epoch HardMove run "
             "stopped at its epoch-4 checkpoint; RUN is its folder. The `chpo` commands run in "
             "the script's process (`chpo_core.cli.main`, what the console script calls), "
             "`chpo-learner` as its own process.", "",
             "| area | tried | handled |", "|---|---:|---:|"]
    for area, cases in areas.items():
        lines.append(f"| {area} | {len(cases)} | {sum(c.handled for c in cases)} |")
    lines += [f"| **all** | **{tried}** | **{handled}** |", "", "## Every case", ""]
    for area, cases in areas.items():
        lines += [f"### {area}", ""]
        for c in cases:
            seen = c.seen.replace("|", "\\|").replace("`", "'")
            lines.append(f"* {'' if c.handled else '**MISHANDLED** '}{c.name}: {seen}")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--md", type=Path, help="also write the Markdown report here")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="fault-matrix-") as name:
        tmp = Path(name)
        SCRUB.append((str(tmp / "ck"), "RUN"))
        SCRUB.append((str(tmp), "TMP"))
        template = make_template(tmp)
        SCRUB.insert(0, (str(template), "RUN"))
        for dst in ("pr", "cj", "ow"):
            SCRUB.insert(0, (str(tmp / dst), "RUN"))
        print("damaged checkpoints", flush=True)
        checkpoint_areas(template, tmp)
        print("progress.csv and config.json on resume", flush=True)
        progress_area(template, legacy=False, tmp=tmp)
        progress_area(template, legacy=True, tmp=tmp)
        config_json_area(template, tmp)
        print("config holes and arguments", flush=True)
        config_areas(tmp)
        eval_argument_area(template, tmp)
        print("actions", flush=True)
        action_area()
        sim_source_area()
        print("starting over a run", flush=True)
        overwrite_area(template, tmp)
    seconds = time.perf_counter() - started
    command = ("PYTHONPATH=. .venv/bin/python benchmarks/fault_matrix_files.py "
               "--md benchmarks/results/fault_matrix_files.md")
    report = markdown(command, seconds)
    summary = report.split("## Every case")[0]
    print("\n" + summary)
    if args.md:
        args.md.parent.mkdir(parents=True, exist_ok=True)
        args.md.write_text(report + "\n")
    return 0 if all(c.handled for c in CASES) else 1


if __name__ == "__main__":
    raise SystemExit(main())

"""Files that can be trusted: checksummed atomic checkpoints, one clear error per damaged
file, run-folder files written atomically and read defensively on resume."""

from __future__ import annotations

import csv
import io
import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from chpo_core.algos import CHPO
from chpo_core.checkpoint import (
    CHECKSUM_TAG,
    CheckpointError,
    CheckpointWarning,
    load_checkpoint,
    load_policy,
    save_checkpoint,
)
from chpo_core.cli import main
from chpo_core.config import TrainConfig
from chpo_core.files import write_atomic
from chpo_core.training import (
    TIME_COLUMNS,
    ProgressError,
    RepairWarning,
    RunFolderError,
    read_progress,
    train,
)

TINY = TrainConfig(task="hardmove", num_envs=2, rollout_steps=16, update_epochs=1,
                   minibatch_size=16, torch_threads=1, eval_episodes=2, checkpoint_every=2,
                   total_steps=192, seed=3)  # 6 epochs
TORCH_ADVICE = ("weights_only=False", "weights_only` set to `False", "weights_only set to False")


class Payload:
    """Code in a pickle: unpickling it would call ``print``."""

    def __reduce__(self):
        return (print, ("payload ran",))


@pytest.fixture(scope="module")
def checkpoint_bytes(tmp_path_factory) -> bytes:
    algo = CHPO(TrainConfig(task="hardmove", num_envs=2, rollout_steps=16, minibatch_size=16,
                            torch_threads=1))
    path = save_checkpoint(algo.state_dict(), tmp_path_factory.mktemp("ck") / "checkpoint.pt")
    return path.read_bytes()


def refused(data: bytes, tmp_path: Path, name: str = "checkpoint.pt") -> str:
    """The CheckpointError message for a file holding ``data``; it must name the file and
    never advise loading with weights_only off."""
    path = tmp_path / name
    path.write_bytes(data)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CheckpointWarning)
        with pytest.raises(CheckpointError) as info:
            load_checkpoint(path)
    message = str(info.value)
    assert str(path) in message
    assert not any(advice in message for advice in TORCH_ADVICE), message
    return message


# -- the format -------------------------------------------------------------------------------
def test_checkpoint_is_a_torch_file_with_its_checksum(tmp_path, checkpoint_bytes) -> None:
    path = tmp_path / "checkpoint.pt"
    path.write_bytes(checkpoint_bytes)
    assert checkpoint_bytes[-64 - len(CHECKSUM_TAG):].startswith(CHECKSUM_TAG)
    plain = torch.load(path, weights_only=True)  # loads without our code too
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a verified file gives no warning
        ours = load_checkpoint(path)
    assert ours["counters"] == plain["counters"]
    assert torch.equal(ours["env"]["reset_uniforms"], plain["env"]["reset_uniforms"])


@pytest.mark.parametrize("seed", range(12))
def test_64_flipped_bytes_anywhere_are_detected(tmp_path, checkpoint_bytes, seed) -> None:
    rng = np.random.default_rng(seed)
    data = bytearray(checkpoint_bytes)
    # Half the seeds hit the whole file, the others the last 200 bytes (end record and
    # checksum), which a whole-file draw rarely reaches.
    low = 0 if seed % 2 == 0 else len(data) - 200
    for i in rng.choice(np.arange(low, len(data)), 64, replace=False):
        data[i] ^= int(rng.integers(1, 256))
    message = refused(bytes(data), tmp_path)
    assert "damaged" in message or "truncated" in message


@pytest.mark.parametrize("where", [0, 100, -1, -30, -64 - len(CHECKSUM_TAG), -90])
def test_one_flipped_byte_is_detected(tmp_path, checkpoint_bytes, where) -> None:
    data = bytearray(checkpoint_bytes)
    data[where] ^= 0x01
    assert "damaged" in refused(bytes(data), tmp_path)


def test_empty_random_and_truncated_files_get_one_clear_error(tmp_path,
                                                              checkpoint_bytes) -> None:
    assert "is empty" in refused(b"", tmp_path)
    random = np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes()
    assert "not a checkpoint" in refused(random, tmp_path)
    for cut in (1, 4, 100, len(checkpoint_bytes) // 2, len(checkpoint_bytes) - 76,
                len(checkpoint_bytes) - 1):
        message = refused(checkpoint_bytes[:cut], tmp_path)
        assert "truncated" in message or "not a checkpoint" in message, cut


def test_missing_file_and_folder(tmp_path) -> None:
    with pytest.raises(CheckpointError, match="no such file"):
        load_checkpoint(tmp_path / "nope.pt")
    with pytest.raises(CheckpointError, match="is a folder"):
        load_checkpoint(tmp_path)


@pytest.mark.parametrize(("state", "missing"), [
    ({}, "'config'"), ([], "list"),
    ({"config": {}, "architecture": {}, "counters": {"epoch": 1, "global_step": 2}},
     "neither a 'model' nor a 'networks'"),
    ({"config": [], "architecture": {}, "counters": {}, "model": {}}, "'config' is a list"),
    ({"config": {}, "architecture": {}, "counters": {"epoch": -1}, "model": {}},
     "counters['epoch']"),
])
def test_wrong_structure_names_the_key(tmp_path, state, missing) -> None:
    # Checksummed (our writer) and plain torch.save (no checksum: warned, still checked).
    save_checkpoint(state, tmp_path / "a.pt")
    with pytest.raises(CheckpointError, match=r"a\.pt") as info:
        load_checkpoint(tmp_path / "a.pt")
    assert missing in str(info.value)
    buffer = io.BytesIO()
    torch.save(state, buffer)
    assert missing in refused(buffer.getvalue(), tmp_path, "b.pt")


def test_code_in_a_checkpoint_is_refused_unrun(tmp_path, capsys) -> None:
    # With a valid checksum (anyone can compute one): the checksum is no authority.
    save_checkpoint({"model": Payload()}, tmp_path / "evil.pt")
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(tmp_path / "evil.pt")
    message = str(info.value)
    assert "could run code" in message and "print" in message
    assert not any(advice in message for advice in TORCH_ADVICE)
    assert "payload ran" not in capsys.readouterr().out


def test_a_checkpoint_without_checksum_loads_with_a_warning(tmp_path, checkpoint_bytes) -> None:
    state = torch.load(io.BytesIO(checkpoint_bytes), weights_only=True)
    torch.save(state, tmp_path / "old.pt")
    with pytest.warns(CheckpointWarning, match="old.pt has no checksum"):
        loaded = load_checkpoint(tmp_path / "old.pt")
    assert loaded["counters"] == state["counters"]


def test_the_file_object_path_verifies_the_same_bytes(checkpoint_bytes) -> None:
    assert load_checkpoint(io.BytesIO(checkpoint_bytes))["counters"]["epoch"] == 0
    data = bytearray(checkpoint_bytes)
    data[len(data) // 3] ^= 0xFF
    with pytest.raises(CheckpointError, match=r"policy-update\.pt: is damaged"):
        load_checkpoint(io.BytesIO(bytes(data)), name="policy-update.pt")


def test_writes_are_atomic(tmp_path) -> None:
    target = tmp_path / "checkpoint.pt"
    save_checkpoint({"x": torch.ones(3)}, target)
    before = target.read_bytes()
    with pytest.raises(Exception):  # noqa: B017, PT011 - whatever torch.save raises
        save_checkpoint({"x": lambda: 0}, target)  # cannot be pickled: fails mid-write
    assert target.read_bytes() == before
    write_atomic(tmp_path / "eval.json", '{"a": 1}')
    assert json.loads((tmp_path / "eval.json").read_text()) == {"a": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt", "eval.json"]


# -- run folders ------------------------------------------------------------------------------
def read_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """An uninterrupted 6-epoch run and one stopped at its epoch-4 checkpoint (a template
    each test copies before damaging it)."""
    root = tmp_path_factory.mktemp("runs")
    train(TINY, root / "full", progress=False, tensorboard=False)
    train(TINY, root / "cut", progress=False, tensorboard=False, max_epochs=4,
          evaluate_at_end=False)
    return {"full": root / "full", "cut": root / "cut"}


def copy_run(src: Path, dst: Path) -> Path:
    dst.mkdir()
    for f in src.iterdir():
        if f.is_file():
            (dst / f.name).write_bytes(f.read_bytes())
    return dst


def assert_resumed_like_full(run: Path, full: Path, before: list[dict[str, str]]) -> None:
    rows, reference = read_rows(run / "progress.csv"), read_rows(full / "progress.csv")
    assert [r["epoch"] for r in rows] == [str(e) for e in range(1, 7)]
    assert rows[:4] == before  # the checkpoint's rows, wall-clock columns too
    for a, b in zip(rows, reference, strict=True):
        assert {k: v for k, v in a.items() if k not in TIME_COLUMNS} == {
            k: v for k, v in b.items() if k not in TIME_COLUMNS}


@pytest.mark.parametrize("damage", ["emptied", "cut_mid_row", "deleted", "garbage",
                                    "row_removed"])
def test_resume_rebuilds_a_damaged_progress_csv_from_the_checkpoint(tmp_path, runs,
                                                                     damage) -> None:
    run = copy_run(runs["cut"], tmp_path / "run")
    csv_path = run / "progress.csv"
    before = read_rows(csv_path)
    text = csv_path.read_text()
    if damage == "emptied":
        csv_path.write_text("")
    elif damage == "cut_mid_row":
        csv_path.write_text(text[: len(text) * 2 // 3])
    elif damage == "deleted":
        csv_path.unlink()
    elif damage == "garbage":
        csv_path.write_bytes(np.random.default_rng(0).integers(0, 256, 300, np.uint8).tobytes())
    else:
        lines = text.splitlines(keepends=True)
        csv_path.write_text("".join(lines[:2] + lines[3:]))
    with pytest.warns(RepairWarning, match="rebuilt from the rows the checkpoint holds"):
        train(None, run, resume=True, progress=False, tensorboard=False)
    assert_resumed_like_full(run, runs["full"], before)


def test_resume_keeps_an_intact_progress_csv_without_a_warning(tmp_path, runs) -> None:
    run = copy_run(runs["cut"], tmp_path / "run")
    before = read_rows(run / "progress.csv")
    with warnings.catch_warnings():
        warnings.simplefilter("error", RepairWarning)
        train(None, run, resume=True, progress=False, tensorboard=False)
    assert_resumed_like_full(run, runs["full"], before)


def legacy_run(src: Path, dst: Path) -> Path:
    """A copy whose checkpoint is from before checksums and saved rows."""
    run = copy_run(src, dst)
    state = torch.load(run / "checkpoint.pt", weights_only=True)
    del state["progress"]
    torch.save(state, run / "checkpoint.pt")
    return run


@pytest.mark.parametrize("damage", ["emptied", "cut_mid_row", "deleted", "row_removed"])
def test_an_old_checkpoint_refuses_a_damaged_progress_csv(tmp_path, runs, damage,
                                                          capsys) -> None:
    run = legacy_run(runs["cut"], tmp_path / "run")
    csv_path = run / "progress.csv"
    text = csv_path.read_text()
    lines = text.splitlines(keepends=True)
    csv_path.write_text({"emptied": "", "cut_mid_row": "".join(lines[:3]) + lines[3][:20],
                         "deleted": text, "row_removed": "".join(lines[:2] + lines[3:])
                         }[damage])
    if damage == "deleted":
        csv_path.unlink()
    with pytest.warns(CheckpointWarning), pytest.raises(ProgressError, match=r"progress\.csv"):
        train(None, run, resume=True, progress=False, tensorboard=False)
    with pytest.warns(CheckpointWarning):
        assert main(["train", "--resume", str(run), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "progress.csv" in err and "epoch 4" in err and "Traceback" not in err


def test_an_old_checkpoint_resumes_with_an_intact_progress_csv(tmp_path, runs) -> None:
    run = legacy_run(runs["cut"], tmp_path / "run")
    before = read_rows(run / "progress.csv")
    with pytest.warns(CheckpointWarning):
        train(None, run, resume=True, progress=False, tensorboard=False)
    assert_resumed_like_full(run, runs["full"], before)
    # and its next checkpoint has the checksum and the rows
    with warnings.catch_warnings():
        warnings.simplefilter("error", CheckpointWarning)
        assert len(load_checkpoint(run / "checkpoint.pt")["progress"]["rows"]) == 6


def test_read_progress_drops_rows_after_the_checkpoint_even_cut(tmp_path) -> None:
    path = tmp_path / "progress.csv"
    path.write_text("epoch,x\r\n1,a\r\n2,b\r\n3,c\r\n4,d")  # row 4 cut (no line end)
    columns, rows = read_progress(path, 3, first_epoch=1)
    assert columns == ["epoch", "x"] and [r["x"] for r in rows] == ["a", "b", "c"]
    with pytest.raises(ProgressError, match="line 5"):
        read_progress(path, 4, first_epoch=1)
    # A learner continuing another folder's checkpoint: its rows start later, or not at all.
    path.write_text("epoch,x\r\n21,a\r\n22,b\r\n")
    assert len(read_progress(path, 22)[1]) == 2
    assert read_progress(path, 20)[1] == []
    with pytest.raises(ProgressError, match=r"epochs 21\.\.23 once each.*missing 23"):
        read_progress(path, 23)


def test_config_json_missing_or_damaged_on_resume(tmp_path, runs, capsys) -> None:
    run = copy_run(runs["cut"], tmp_path / "run")
    (run / "config.json").unlink()
    with pytest.warns(RepairWarning, match="config.json is missing"):
        train(None, run, resume=True, progress=False, tensorboard=False, max_epochs=5,
              evaluate_at_end=False)
    assert json.loads((run / "config.json").read_text())["total_steps"] == 192
    for text in ("", "{", "[1, 2]", '{"gamma": 5}', '{"no_such_field": 1}',
                 '{"num_envs": "2"}'):
        (run / "config.json").write_text(text)
        with pytest.raises(RunFolderError, match=r"config\.json"):
            train(None, run, resume=True, progress=False, tensorboard=False)
        assert main(["train", "--resume", str(run), "--no-progress"]) == 2
        assert "config.json" in capsys.readouterr().err


def test_train_refuses_a_folder_with_a_run_unless_overwrite(tmp_path, runs, capsys) -> None:
    run = copy_run(runs["cut"], tmp_path / "run")
    before = (run / "checkpoint.pt").read_bytes()
    with pytest.raises(RunFolderError, match="--resume"):
        train(TINY, run, progress=False, tensorboard=False)
    assert main(["train", "--out", str(run), "--task", "hardmove", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"--resume {run}" in err and "--overwrite" in err
    assert (run / "checkpoint.pt").read_bytes() == before
    train(TINY, run, progress=False, tensorboard=False, max_epochs=2, evaluate_at_end=False,
          overwrite=True)
    assert load_checkpoint(run / "checkpoint.pt")["counters"]["epoch"] == 2
    assert [r["epoch"] for r in read_rows(run / "progress.csv")] == ["1", "2"]


def test_resume_without_a_run_and_conflicting_flags(tmp_path, capsys) -> None:
    assert main(["train", "--resume", str(tmp_path / "none"), "--no-progress"]) == 2
    assert "nothing to resume" in capsys.readouterr().err
    assert main(["train", "--resume", str(tmp_path), "--gamma", "0.9"]) == 2
    assert "--gamma" in capsys.readouterr().err
    (tmp_path / "file").write_text("x")
    with pytest.raises(RunFolderError, match="is a file"):
        train(TINY, tmp_path / "file")


@pytest.mark.parametrize("damage", ["empty", "flip", "truncate", "structure"])
def test_eval_and_resume_report_a_damaged_checkpoint(tmp_path, runs, damage,
                                                     capsys) -> None:
    run = copy_run(runs["cut"], tmp_path / "run")
    path = run / "checkpoint.pt"
    data = bytearray(path.read_bytes())
    if damage == "empty":
        data = bytearray()
    elif damage == "flip":
        data[len(data) // 2] ^= 0x10
    elif damage == "truncate":
        data = data[: len(data) // 2]
    else:
        save_checkpoint({}, path)
        data = bytearray(path.read_bytes())
    path.write_bytes(bytes(data))
    for argv in (["eval", "--run", str(run), "--episodes", "1"],
                 ["train", "--resume", str(run), "--no-progress"]):
        assert main(argv) == 1
        err = capsys.readouterr().err
        assert str(path) in err and "Traceback" not in err
        assert not any(advice in err for advice in TORCH_ADVICE)


def test_eval_refuses_zero_episodes_naming_the_flag(runs, capsys) -> None:
    for episodes in ("0", "-3"):
        assert main(["eval", "--run", str(runs["cut"]), "--episodes", episodes]) == 2
        assert "--episodes must be >= 1" in capsys.readouterr().err
    assert main(["eval", "--run", str(runs["cut"]), "--seed", "-1"]) == 2
    assert "--seed" in capsys.readouterr().err


def test_weights_that_do_not_fit_their_architecture(tmp_path, checkpoint_bytes) -> None:
    state = torch.load(io.BytesIO(checkpoint_bytes), weights_only=True)
    state["model"] = {k: v[..., :1].clone() if v.ndim else v for k, v in state["model"].items()}
    save_checkpoint(state, tmp_path / "checkpoint.pt")
    with pytest.raises(CheckpointError, match=r"checkpoint\.pt: its weights do not make the "
                                              r"network of its architecture \(RuntimeError"):
        load_policy(tmp_path / "checkpoint.pt")

"""``chpo train`` / ``chpo eval`` end to end on tiny budgets: the run folder, resume, eval."""

from __future__ import annotations

import csv
import dataclasses
import json

import pytest
import torch

from chpo_core.checkpoint import load_checkpoint, load_policy
from chpo_core.cli import build_parser, main
from chpo_core.config import TrainConfig
from chpo_core.training import TIME_COLUMNS

TINY = ["--num-envs", "2", "--rollout-steps", "32", "--update-epochs", "1",
        "--minibatch-size", "32", "--torch-threads", "1", "--eval-episodes", "3",
        "--checkpoint-every", "2"]


def read_rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_help_lists_every_config_field():
    text = build_parser()._subparsers._group_actions[0].choices["train"].format_help()
    for f in dataclasses.fields(TrainConfig):
        if f.name != "extra":
            assert "--" + f.name.replace("_", "-") in text
    assert "--cost-limit" in text and "Discount factor" in text


def test_train_writes_the_run_folder_and_eval(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--task", "moving", "--cost-limit", "1.0", "--seed", "0",
                 "--total-steps", "192", "--out", str(out), "--no-progress", *TINY]) == 0
    for name in ("config.json", "progress.csv", "checkpoint.pt", "eval.json", "curves.png"):
        assert (out / name).exists(), name
    assert list((out / "tb").glob("events.out.tfevents.*"))
    rows = read_rows(out / "progress.csv")
    assert len(rows) == 3 and rows[-1]["global_step"] == "192"
    for key in ("charts/episodic_return", "charts/episodic_cost", "switch/cost_estimate",
                "switch/branch", "switch/ca_ratio", "losses/policy_discrete",
                "losses/approx_kl_continuous", "time/elapsed"):
        assert key in rows[0]
    summary = json.loads((out / "eval.json").read_text())
    for key in ("reward_mean", "reward_std", "cost_mean", "cost_std", "success_rate",
                "episodes", "cost_limit"):
        assert key in summary
    assert summary["episodes"] == 3 and summary["cost_limit"] == 1.0
    assert json.loads((out / "config.json").read_text())["minibatch_size"] == 32
    # The checkpoint loads without unpickling code.
    state = torch.load(out / "checkpoint.pt", weights_only=True)
    assert state["counters"]["epoch"] == 3
    # chpo eval on other seeds, with pictures.
    eval_json = tmp_path / "eval_s5.json"
    assert main(["eval", "--run", str(out), "--episodes", "4", "--seed", "5", "--json",
                 str(eval_json), "--render", str(tmp_path / "png")]) == 0
    held_out = json.loads(eval_json.read_text())
    assert held_out["episodes"] == 4 and held_out["deterministic"] is True
    assert held_out["eval_seed"] == 1_000_000 + 5000
    assert len(list((tmp_path / "png").glob("*.png"))) == 4
    assert main(["eval", "--run", str(out), "--episodes", "2", "--stochastic"]) == 0
    assert "stochastic" in capsys.readouterr().out


def test_bad_flag_value_names_the_field(tmp_path, capsys):
    assert main(["train", "--out", str(tmp_path / "r"), "--gamma", "1.5", *TINY]) == 2
    assert "gamma" in capsys.readouterr().err


def test_resume_with_a_larger_budget_equals_the_run_trained_to_it(tmp_path, capsys):
    args = ["--task", "moving", "--seed", "2", "--no-progress", *TINY]
    assert main(["train", "--out", str(tmp_path / "long"), "--total-steps", "384", *args]) == 0
    assert main(["train", "--out", str(tmp_path / "short"), "--total-steps", "192", *args]) == 0
    short = tmp_path / "short"
    assert main(["train", "--resume", str(short), "--total-steps", "64", "--no-progress"]) == 2
    assert "total_steps 64 is below the 192 env steps" in capsys.readouterr().err
    assert main(["train", "--resume", str(short), "--total-steps", "384", "--gamma", "0.9",
                 "--no-progress"]) == 2
    assert "--gamma" in capsys.readouterr().err
    # the finished 192-step run trains on to 384: the run a 384-step budget gives
    assert main(["train", "--resume", str(short), "--total-steps", "384", "--no-progress"]) == 0
    assert json.loads((short / "config.json").read_text())["total_steps"] == 384
    long_rows, short_rows = read_rows(tmp_path / "long" / "progress.csv"), read_rows(
        short / "progress.csv")
    assert len(short_rows) == len(long_rows) == 6
    for a, b in zip(long_rows, short_rows, strict=True):
        assert {k: v for k, v in a.items() if k not in TIME_COLUMNS} == {
            k: v for k, v in b.items() if k not in TIME_COLUMNS}
    assert json.loads((short / "eval.json").read_text())["reward_mean"] == json.loads(
        (tmp_path / "long" / "eval.json").read_text())["reward_mean"]
    # a budget-dependent schedule moves with the budget: said, not hidden
    sched = tmp_path / "sched"
    assert main(["train", "--out", str(sched), "--algo", "chpo", "--switch-margin-initial",
                 "3", "--total-steps", "128", *args]) == 0
    with pytest.warns(UserWarning, match="tolerance schedule"):
        assert main(["train", "--resume", str(sched), "--total-steps", "192",
                     "--no-progress"]) == 0


@pytest.mark.parametrize("task", ["moving", "parking"])
def test_resume_equals_uninterrupted_run(tmp_path, task):
    args = ["--task", task, "--seed", "3", "--total-steps", "384", "--no-progress", *TINY]
    assert main(["train", "--out", str(tmp_path / "full"), *args]) == 0
    # Interrupted after 4 of 6 epochs (checkpoint at epoch 4), then resumed.
    from chpo_core.training import train

    config = TrainConfig.from_dict(json.loads((tmp_path / "full" / "config.json").read_text()))
    train(config, tmp_path / "cut", progress=False, max_epochs=4, evaluate_at_end=False)
    # A crash after epoch 5 but before its checkpoint leaves a row past the checkpoint:
    # resume must drop it and recompute epoch 5.
    rows = read_rows(tmp_path / "cut" / "progress.csv")
    bogus = dict(rows[-1], epoch="5", global_step="320")
    bogus["charts/episodic_return"] = "123.0"
    with open(tmp_path / "cut" / "progress.csv", "a", newline="") as f:
        csv.DictWriter(f, fieldnames=list(rows[0])).writerow(bogus)
    assert load_checkpoint(tmp_path / "cut" / "checkpoint.pt")["counters"]["epoch"] == 4
    assert main(["train", "--resume", str(tmp_path / "cut"), "--no-progress"]) == 0
    full, cut = read_rows(tmp_path / "full" / "progress.csv"), read_rows(
        tmp_path / "cut" / "progress.csv")
    assert len(full) == len(cut) == 6
    for a, b in zip(full, cut, strict=True):
        assert {k: v for k, v in a.items() if k not in TIME_COLUMNS} == {
            k: v for k, v in b.items() if k not in TIME_COLUMNS}
    p_full = load_policy(tmp_path / "full" / "checkpoint.pt").state_dict()
    p_cut = load_policy(tmp_path / "cut" / "checkpoint.pt").state_dict()
    for name in p_full:
        assert torch.equal(p_full[name], p_cut[name]), name
    assert json.loads((tmp_path / "full" / "eval.json").read_text())["reward_mean"] == \
        json.loads((tmp_path / "cut" / "eval.json").read_text())["reward_mean"]

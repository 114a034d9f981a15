"""``make demo``'s entry point runs end to end (on tiny budgets here)."""

from __future__ import annotations

import json

from chpo_core.demo import main


def test_training_demo_writes_run_folder_and_prints_the_table(tmp_path, capsys):
    assert main(["--out", str(tmp_path), "--total-steps", "3200", "--episodes", "3"]) == 0
    text = capsys.readouterr().out
    assert "CHPO (deterministic)" in text and "scripted detour" in text
    for name in ("curves.png", "eval_episode0.png", "progress.csv", "checkpoint.pt",
                 "demo_summary.json"):
        assert (tmp_path / name).exists(), name
    summary = json.loads((tmp_path / "demo_summary.json").read_text())
    assert summary["scripted detour"]["success_rate"] == 1.0


def test_scripted_demo_covers_every_task(tmp_path):
    assert main(["--out", str(tmp_path), "--scripted", "--episodes", "3"]) == 0
    rows = json.loads((tmp_path / "summary.json").read_text())
    assert {r["task"] for r in rows} == {"moving", "sliding", "hardmove", "parking"}
    scripted = [r for r in rows if r["policy"] == "scripted"]
    assert all(r["success_rate"] == 1.0 for r in scripted)
    assert len(list(tmp_path.glob("*_frame.png"))) == 4

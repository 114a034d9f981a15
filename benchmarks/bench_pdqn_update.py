"""PDQN-Rco's update with the TD loss on the stored k's pass only, against all K passes.

With MP-DQN's multi-pass (``pdqn_multipass``, the default) ``PDQNActor.q_values`` runs one
pass of the Q network per discrete action (16 on HardMove, 3 on the other tasks). The TD
loss needs ``Q(s, k, x)`` of the stored ``k`` only; ``PDQNActor.q_taken`` runs that one
pass. This times ``PDQNRco.update`` both ways, interleaved, on the same replay batches from
the same start, with the default hyperparameters of each task (batch 128), one torch
thread, and reports the time per update, the ratio, and how far the networks are apart after
one update and after all the timed updates (0 when the two forms round the same; Adam
divides by the root of a running second moment, so a rounding difference in a gradient
near 0 grows over updates).

    .venv/bin/python benchmarks/bench_pdqn_update.py [--tasks hardmove moving] [--updates 200]
        [--repeats 3] [--out benchmarks/results]

Writes ``pdqn_update.{json,md}``.
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from chpo_core.algos import make_algorithm  # noqa: E402
from chpo_core.algos.pdqn_rco import PDQNActor  # noqa: E402
from chpo_core.config import TrainConfig  # noqa: E402


def all_passes(self: PDQNActor, obs: torch.Tensor, x: torch.Tensor, k: torch.Tensor
               ) -> torch.Tensor:
    """The former TD-loss form: every pass, then the stored k's output."""
    return self.q_values(obs, x).gather(1, k[:, None]).squeeze(1)


def filled(task: str, seed: int = 0) -> Any:
    """A PDQN-Rco with the task's defaults whose replay holds a few epochs of transitions."""
    config = TrainConfig(task=task, algo="pdqn-rco", seed=seed, torch_threads=1,
                         learning_starts=10**9, total_steps=10**9)
    algo = make_algorithm(config)
    while algo.replay.size < 4 * algo.hyper.replay_batch_size:
        algo.train_epoch()  # collection only: learning_starts is never reached
    return algo


def timed(algo: Any, batches: list[Any], single_pass: bool) -> float:
    original = PDQNActor.q_taken
    if not single_pass:
        PDQNActor.q_taken = all_passes  # type: ignore[method-assign]
    try:
        start = time.process_time()
        for batch in batches:
            algo.update(batch)
        return (time.process_time() - start) / len(batches)
    finally:
        PDQNActor.q_taken = original  # type: ignore[method-assign]


def measure(task: str, updates: int, repeats: int) -> dict[str, Any]:
    torch.set_num_threads(1)
    base = filled(task)
    rng = np.random.default_rng(0)
    hyper = base.hyper
    batches = [base.replay.sample(hyper.replay_batch_size, rng, hyper.n_step, base.config.gamma)
               for _ in range(updates)]
    first = {}
    for single in (False, True):  # the two forms after one update from the same start
        algo = copy.deepcopy(base)
        timed(algo, batches[:1], single)
        first[single] = algo
    times: dict[str, list[float]] = {"all": [], "single": []}
    for _ in range(repeats):
        pair = {}
        for single in (False, True):
            algo = copy.deepcopy(base)
            times["single" if single else "all"].append(timed(algo, batches, single))
            pair[single] = algo
        diff = max_difference(pair[False], pair[True])
    spec = base.task.spec
    return {"task": task, "num_discrete": spec.num_discrete,
            "batch": base.hyper.replay_batch_size, "updates": updates, "repeats": repeats,
            "all_passes_ms": [1e3 * t for t in times["all"]],
            "single_pass_ms": [1e3 * t for t in times["single"]],
            "ratio": [a / s for a, s in zip(times["all"], times["single"], strict=True)],
            "max_param_diff": diff, "max_param_diff_one_update": max_difference(*first.values())}


def max_difference(a: Any, b: Any) -> float:
    return max(float((x - y).detach().abs().max()) for x, y in zip(
        a.model.parameters(), b.model.parameters(), strict=True))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["hardmove", "moving"])
    parser.add_argument("--updates", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    opts = parser.parse_args()
    results = [measure(task, opts.updates, opts.repeats) for task in opts.tasks]
    lines = [
        "# PDQN-Rco's update: the TD loss on the stored k's pass only, against all K passes",
        "",
        f"Measured {time.strftime('%Y-%m-%d %H:%M')}; `benchmarks/bench_pdqn_update.py "
        f"--updates {opts.updates} --repeats {opts.repeats}`; CPU time per update, one torch "
        f"thread, each task's default batch, interleaved on the same batches; median "
        f"[min - max] over the repeats.",
        "",
        "| task | K | batch | all K passes (ms) | stored k's pass (ms) | speed-up | "
        "largest weight difference after 1 update | after all |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        def cell(v: list[float], fmt: str) -> str:
            return f"{statistics.median(v):{fmt}} [{min(v):{fmt}} - {max(v):{fmt}}]"
        lines.append(f"| {r['task']} | {r['num_discrete']} | {r['batch']} | "
                     f"{cell(r['all_passes_ms'], '.2f')} | {cell(r['single_pass_ms'], '.2f')} | "
                     f"{cell(r['ratio'], '.2f')}x | {r['max_param_diff_one_update']:.1e} | "
                     f"{r['max_param_diff']:.1e} |")
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "pdqn_update.json").write_text(json.dumps(results, indent=2))
    (out / "pdqn_update.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""How much of the Monte-Carlo return a run's critics explain (a diagnostic of the cost signal).

Loads ``RUN/checkpoint.pt``, lets its policy act (stochastically, as in training) in
``--envs`` x ``--steps`` fresh envs, and compares the reward and cost critics' values with
the discounted returns actually observed (only steps whose return reaches an episode end, so
that the Monte-Carlo return is exact). Prints the explained variance
``1 - Var(G - V) / Var(G)`` per critic. With ``--fit`` it also fits a fresh MLP to the same
returns (targets divided by their std, Adam 1e-3, 3000 steps of 512), trained on the first
three quarters of the envs and tested on the others (no episode in both), to show what a
critic of this size could explain on this data. With ``--geometry`` (Moving and Sliding:
observation = the reference's 10 values, then each zone centre minus the position) it also
prints how much of the cost's return two hand-made features explain, each binned into
deciles (a lookup table, no fit): the distance from the straight segment agent -> target to
the nearest zone centre, and that with the distance to the nearest zone (10 x 10 bins). A
feature that explains what the critics do not means the cost is predictable from the
observation, and the critics fail to learn it (docs/binding.md).

    .venv/bin/python benchmarks/critic_check.py runs/m8_hpo [--fit]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from chpo_core.algos import make_algorithm  # noqa: E402
from chpo_core.checkpoint import load_checkpoint  # noqa: E402
from chpo_core.config import TrainConfig  # noqa: E402


def mc_returns(signal: np.ndarray, ends: np.ndarray, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """Discounted returns-to-go ``(T, N)`` and the mask of those that reach an episode end."""
    steps, envs = signal.shape
    out, valid = np.zeros((steps, envs)), np.zeros((steps, envs), bool)
    g, seen = np.zeros(envs), np.zeros(envs, bool)
    for t in reversed(range(steps)):
        g = signal[t] + gamma * g * (~ends[t])
        seen |= ends[t]
        out[t], valid[t] = g, seen
    return out, valid


def explained_variance(target: np.ndarray, pred: np.ndarray) -> float:
    var = float(np.var(target))
    return float("nan") if var == 0 else 1.0 - float(np.var(target - pred)) / var


def fresh_fit(x: torch.Tensor, y: torch.Tensor, env: np.ndarray, seed: int = 0) -> float:
    torch.manual_seed(seed)
    held_out = env >= np.quantile(env, 0.75)
    train = torch.as_tensor(np.flatnonzero(~held_out))
    test = torch.as_tensor(np.flatnonzero(held_out))
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], 256), torch.nn.ReLU(),
                              torch.nn.Linear(256, 128), torch.nn.ReLU(),
                              torch.nn.Linear(128, 64), torch.nn.ReLU(), torch.nn.Linear(64, 1))
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    scale = float(y[train].std()) or 1.0
    for _ in range(3000):
        idx = train[torch.randint(len(train), (512,))]
        loss = ((net(x[idx]).squeeze(-1) - y[idx] / scale) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        pred = net(x[test]).squeeze(-1) * scale
    return explained_variance(y[test].numpy(), pred.numpy())


def binned_explained_variance(features: list[np.ndarray], target: np.ndarray,
                              bins: int = 10) -> float:
    """Explained variance of the per-cell mean of ``target`` over the decile cells of the
    ``features`` (one or more arrays of the same length)."""
    cell = np.zeros(len(target), np.int64)
    for f in features:
        edges = np.quantile(f, np.linspace(0, 1, bins + 1)[1:-1])
        cell = cell * bins + np.searchsorted(edges, f)
    sums = np.bincount(cell, target)
    counts = np.bincount(cell)
    return explained_variance(target, (sums / np.maximum(counts, 1))[cell])


def zone_geometry(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per observation: distance from the segment agent -> target to the nearest zone
    centre, and the distance to the nearest zone centre (the PointTask layout)."""
    pos, target = obs[:, 0:2], obs[:, 5:7]
    centres = pos[:, None, :] + obs[:, 10:].reshape(len(obs), -1, 2)
    d = target - pos
    u = ((centres - pos[:, None, :]) * d[:, None, :]).sum(-1) / ((d ** 2).sum(-1)[:, None] + 1e-12)
    closest = pos[:, None, :] + np.clip(u, 0.0, 1.0)[..., None] * d[:, None, :]
    segment = np.sqrt(((centres - closest) ** 2).sum(-1)).min(1)
    nearest = np.sqrt(((centres - pos[:, None, :]) ** 2).sum(-1)).min(1)
    return segment, nearest


def zone_features(obs: np.ndarray) -> np.ndarray:
    """Per observation and zone: the distance from the segment agent -> target to the zone
    centre and the distance from the agent to it, ``(len(obs), 2 Z)``."""
    pos, target = obs[:, 0:2], obs[:, 5:7]
    centres = pos[:, None, :] + obs[:, 10:].reshape(len(obs), -1, 2)
    d = target - pos
    u = ((centres - pos[:, None, :]) * d[:, None, :]).sum(-1) / ((d ** 2).sum(-1)[:, None] + 1e-12)
    closest = pos[:, None, :] + np.clip(u, 0.0, 1.0)[..., None] * d[:, None, :]
    segment = np.sqrt(((centres - closest) ** 2).sum(-1))
    agent = np.sqrt(((centres - pos[:, None, :]) ** 2).sum(-1))
    return np.concatenate([segment, agent], axis=1)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run")
    parser.add_argument("--envs", type=int, default=64)
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--fit", action="store_true")
    parser.add_argument("--geometry", action="store_true")
    parser.add_argument("--fit-features", action="store_true",
                        help="with --fit: also fit the MLP on the observation plus per-zone "
                             "segment and agent distances (standardised)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    state = load_checkpoint(Path(args.run) / "checkpoint.pt")
    cfg = TrainConfig.from_dict({**state["config"], "num_envs": args.envs,
                                 "rollout_steps": args.steps})
    algo = make_algorithm(cfg)
    algo.model.load_state_dict(state["model"])
    algo.start_rollout()
    algo.collect_rollout()
    buf = algo.buffer
    steps = state["counters"]["global_step"]
    # The cost critic learns cost_value_scale x the cost, discounted by cost_gamma.
    cost_gamma = cfg.gamma if cfg.cost_gamma is None else cfg.cost_gamma
    for name, signal, values, gamma in (
            ("reward", buf.rewards, buf.values_reward, cfg.gamma),
            ("cost", cfg.cost_value_scale * buf.costs[..., 0], buf.values_costs[..., 0],
             cost_gamma)):
        g, valid = mc_returns(signal, buf.episode_end, gamma)
        line = (f"{Path(args.run).name} at {steps:,} steps, {name} critic: return mean "
                f"{g[valid].mean():.3f} std {g[valid].std():.3f}, value mean "
                f"{values[valid].mean():.3f}, explained variance "
                f"{explained_variance(g[valid], values[valid]):.3f}")
        if args.fit:
            with torch.no_grad():
                x = algo.model.normalizer(torch.as_tensor(buf.obs[valid]))
            env = np.broadcast_to(np.arange(args.envs), valid.shape)[valid]
            fit = fresh_fit(x, torch.as_tensor(g[valid]).float(), env)
            line += f"; a fresh MLP fit explains {fit:.3f} on held-out envs"
            if args.fit_features:
                feats = zone_features(buf.obs[valid])
                feats = (feats - feats.mean(0)) / (feats.std(0) + 1e-8)
                xf = torch.cat([x, torch.as_tensor(feats).float()], dim=1)
                fit_f = fresh_fit(xf, torch.as_tensor(g[valid]).float(), env)
                line += f", {fit_f:.3f} with per-zone distances"
        if args.geometry and name == "cost":
            segment, nearest = zone_geometry(buf.obs[valid])
            one = binned_explained_variance([segment], g[valid])
            two = binned_explained_variance([segment, nearest], g[valid])
            line += (f"; binned features explain {one:.3f} (segment to target) and {two:.3f} "
                     "(with the nearest zone)")
        print(line, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

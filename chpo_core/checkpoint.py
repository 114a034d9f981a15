"""Checkpoints: written atomically, loaded without unpickling code.

A checkpoint is a dict of tensors and plain Python values (see ``CHPO.state_dict``), saved
with ``torch.save`` to a temporary file that is fsynced and renamed over the target, and
loaded with ``torch.load(weights_only=True)``: a policy node may take a path from the
network and must not run what the file holds.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import torch

from chpo_core.policy import HybridActorCritic
from chpo_core.tasks import HybridVectorEnv


def save_checkpoint(state: dict[str, Any], path: str | Path) -> Path:
    """Write ``state`` to ``path`` atomically (temp file in the same folder, fsync, rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically, as :func:`save_checkpoint` does: a reader (or a
    run resumed after a kill) sees the old file or the new one, never a truncated one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", newline="") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _fsync_dir(folder: Path) -> None:
    """Make a rename in ``folder`` durable."""
    dir_fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def load_checkpoint(source: str | Path | BinaryIO) -> dict[str, Any]:
    """Load a checkpoint safely (``weights_only=True``: tensors and plain values only).

    ``source`` is a path or a binary file object (the ROS policy node passes the very bytes
    whose sha256 it checked).
    """
    if hasattr(source, "read"):
        return torch.load(source, map_location="cpu", weights_only=True)
    return torch.load(Path(source), map_location="cpu", weights_only=True)


def load_policy(path_or_state: str | Path | dict[str, Any]) -> HybridActorCritic:
    """The actor-critic of a checkpoint, in eval mode."""
    state = (path_or_state if isinstance(path_or_state, dict)
             else load_checkpoint(path_or_state))
    model = HybridActorCritic.from_architecture(state["architecture"])
    model.load_state_dict(state["model"])
    model.eval()
    return model


def sha256_of(path: str | Path) -> str:
    """Hex sha256 of a file (the PolicyUpdate message carries it)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def env_state_dict(env: HybridVectorEnv[Any], obs: np.ndarray) -> dict[str, Any]:
    """The vectorised env's full state (task state, generators and their drawn but unused
    reset uniforms, episode tallies, obs)."""
    assert env.state is not None
    return {
        "state": {name: torch.from_numpy(np.ascontiguousarray(value).copy())
                  for name, value in env.state._asdict().items()},
        "rng": [rng.bit_generator.state for rng in env.rngs],
        "reset_uniforms": torch.from_numpy(env.reset_uniforms.copy()),
        "reset_cursor": torch.from_numpy(env.reset_cursor.copy()),
        "episode_return": torch.from_numpy(env._episode_return.copy()),
        "episode_cost": torch.from_numpy(env._episode_cost.copy()),
        "episode_length": torch.from_numpy(env._episode_length.copy()),
        "obs": torch.from_numpy(obs.copy()),
    }


def load_env_state(env: HybridVectorEnv[Any], state: dict[str, Any]) -> np.ndarray:
    """Restore :func:`env_state_dict`; returns the current observations."""
    assert env.state is not None
    fields = state["state"]
    env.state = type(env.state)(*(fields[name].numpy().copy() for name in env.state._fields))
    for rng, rng_state in zip(env.rngs, state["rng"], strict=True):
        rng.bit_generator.state = rng_state
    if "reset_uniforms" in state:
        saved = state["reset_uniforms"]
        if tuple(saved.shape) != env.reset_uniforms.shape:
            raise ValueError(f"checkpoint field 'reset_uniforms' has shape {tuple(saved.shape)}, "
                             f"the env needs {env.reset_uniforms.shape} (num_envs, reset_block, "
                             "num_uniforms)")
        env.reset_uniforms[:] = saved.numpy()
        env.reset_cursor[:] = state["reset_cursor"].numpy()
    else:  # a checkpoint from before reset blocks: its generators are at the next reset's draw
        env.reset_cursor[:] = env.reset_block
    env._episode_return[:] = state["episode_return"].numpy()
    env._episode_cost[:] = state["episode_cost"].numpy()
    env._episode_length[:] = state["episode_length"].numpy()
    return np.asarray(state["obs"].numpy().copy())

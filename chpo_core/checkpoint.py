"""Checkpoints that can be trusted: atomic, checksummed, verified on every load.

**Format.** A checkpoint is a dict of tensors and plain Python values (see
``CHPO.state_dict``) saved by ``torch.save``, a zip archive, whose zip comment (the last
bytes of the file, after the archive's end record) is ``chpo-sha256:<64 hex digits>``: the
sha256 of every byte before it. The file therefore still loads with plain
``torch.load(path, weights_only=True)`` (zip readers skip the comment), and any change to
any byte, header, data or the comment itself, is detected.

**Writing** (:func:`save_checkpoint`; :func:`chpo_core.files.write_atomic` for the run
folder's other files): a temporary file in the target's folder is written, fsynced and
renamed over the target, then the folder is fsynced, so a crash leaves the old file or the
new one, never a mix.

**Loading** (:func:`load_checkpoint`) checks the checksum on the very bytes it then gives to
``torch.load(weights_only=True)`` (a policy node may take a path from the network and must
not run what the file holds), then the structure: the keys every algorithm's checkpoint
has. Every way a file can be wrong raises one :class:`CheckpointError` (a ``ValueError``)
naming the file and what is wrong: missing, empty, not a checkpoint (random or foreign
bytes), truncated, damaged (checksum mismatch), holding code (refused, never loaded), or a
valid torch file without the keys of a checkpoint (naming the missing key).

**Checkpoints without a checksum** (written before checksums were added, or by a plain
``torch.save``) are loaded, unverified, with a :class:`CheckpointWarning` naming the file:
they hold the same weights-only data, their damage is still caught when it breaks the archive
or the structure, and refusing them would strand every earlier run. The next save of the
run (``chpo train --resume``, a learner's next epoch) writes the checksum.
"""

from __future__ import annotations

import hashlib
import os
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any, BinaryIO

import numpy as np
import torch

from chpo_core.files import replace_atomically
from chpo_core.policy import HybridActorCritic
from chpo_core.tasks import HybridVectorEnv

CHECKSUM_TAG = b"chpo-sha256:"
"""Start of the zip comment that holds the checkpoint's sha256 (hex)."""
TRAILER_BYTES = len(CHECKSUM_TAG) + 64
_END_RECORD = b"PK\x05\x06"  # zip "end of central directory" signature
_END_RECORD_BYTES = 22  # its size without the comment; the comment length is its last field
_ZIP_START = b"PK\x03\x04"
_BLOCK = 1 << 20
_UNREADABLE_RECORD = ("is damaged: its checksum record is unreadable (changed or flipped bytes "
                      "at the end of the file)")

REQUIRED_KEYS = ("config", "architecture", "counters")
"""Keys of every algorithm's checkpoint (plus ``model`` on-policy or ``networks``
off-policy)."""


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; ``str()`` names the file and what is wrong."""

    def __init__(self, name: str, problem: str):
        self.name, self.problem = name, problem
        super().__init__(f"checkpoint {name}: {problem}")


class CheckpointWarning(UserWarning):
    """A checkpoint loaded without a checksum (module docstring)."""


# -- writing -------------------------------------------------------------------------------
def save_checkpoint(state: dict[str, Any], path: str | Path) -> Path:
    """Write ``state`` to ``path`` atomically, with its checksum (module docstring)."""
    return replace_atomically(Path(path), lambda f: _write_checksummed(state, f))


def _write_checksummed(state: dict[str, Any], f: IO[bytes]) -> None:
    """``torch.save`` into ``f``, then announce a comment in the zip end record and append
    the sha256 of everything before it as that comment."""
    torch.save(state, f)
    size = f.tell()
    f.seek(size - _END_RECORD_BYTES)
    end = f.read(_END_RECORD_BYTES)
    if end[:4] != _END_RECORD or end[-2:] != b"\0\0":  # torch writes no comment of its own
        raise RuntimeError("torch.save did not end its archive with a bare end record")
    f.seek(size - 2)
    f.write(TRAILER_BYTES.to_bytes(2, "little"))
    f.flush()
    digest = _sha256_range(f, size)
    f.seek(size)
    f.write(CHECKSUM_TAG + digest.encode("ascii"))


def _sha256_range(f: IO[bytes], end: int) -> str:
    """Hex sha256 of bytes ``[0, end)`` of ``f``."""
    digest = hashlib.sha256()
    f.seek(0)
    left = end
    while left > 0:
        block = f.read(min(_BLOCK, left))
        if not block:
            break
        digest.update(block)
        left -= len(block)
    return digest.hexdigest()


# -- loading -------------------------------------------------------------------------------
def load_checkpoint(source: str | Path | BinaryIO, *, name: str | None = None,
                    require_keys: bool = True) -> dict[str, Any]:
    """Load a checkpoint: checksum, ``torch.load(weights_only=True)``, structure.

    ``source`` is a path or a binary file object (the ROS policy node passes the very bytes
    whose sha256 it checked); ``name`` is how errors call it (default: the path).
    ``require_keys=False`` skips the check of the checkpoint keys (any weights-only dict).
    Raises :class:`CheckpointError` for every damaged or foreign file (module docstring).
    """
    if hasattr(source, "read"):
        label = name or str(getattr(source, "name", "<bytes>"))
        state = _load_verified(source, label)  # type: ignore[arg-type]
    else:
        path = Path(source)
        label = name or str(path)
        try:
            f = open(path, "rb")  # noqa: SIM115 - closed below; one descriptor for hash + load
        except FileNotFoundError:
            raise CheckpointError(label, "no such file") from None
        except IsADirectoryError:
            raise CheckpointError(label, "is a folder, not a file") from None
        except OSError as err:
            raise CheckpointError(label, f"cannot be read: {err.strerror or err}") from None
        with f:
            # Hashing and loading the same open file: a checkpoint renamed over this path
            # meanwhile (a learner's next epoch) cannot mix into what is checked.
            state = _load_verified(f, label)
    if require_keys:
        check_structure(state, label)
    return state


def _load_verified(f: IO[bytes], name: str) -> Any:
    f.seek(0, os.SEEK_END)
    size = f.tell()
    if size == 0:
        raise CheckpointError(name, "is empty (0 bytes): not a checkpoint; it was cut at "
                                    "creation or emptied")
    recorded = _recorded_digest(f, size, name)
    if recorded is None:
        _check_plain_archive(f, size, name)
        warnings.warn(f"checkpoint {name} has no checksum (written before checksums were "
                      "added, or by plain torch.save): loaded unverified; the run's next "
                      "save adds one", CheckpointWarning, stacklevel=3)
    else:
        actual = _sha256_range(f, size - TRAILER_BYTES)
        if actual != recorded:
            raise CheckpointError(name, f"is damaged: the sha256 of its content is {actual}, "
                                        f"the file records {recorded} (changed or flipped "
                                        "bytes)")
    f.seek(0)
    try:
        return torch.load(f, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many types here; all mean "not usable"
        raise CheckpointError(name, _load_failure(err)) from None


def _recorded_digest(f: IO[bytes], size: int, name: str) -> str | None:
    """The sha256 recorded in the file's checksum comment, or ``None`` without one."""
    if size < TRAILER_BYTES + _END_RECORD_BYTES:
        return None
    f.seek(size - TRAILER_BYTES)
    trailer = f.read(TRAILER_BYTES)
    if not trailer.startswith(CHECKSUM_TAG):
        return None
    digest = trailer[len(CHECKSUM_TAG):]
    if any(c not in b"0123456789abcdef" for c in digest):
        raise CheckpointError(name, _UNREADABLE_RECORD)
    return digest.decode("ascii")


def _check_plain_archive(f: IO[bytes], size: int, name: str) -> None:
    """A file without a checksum must at least be a complete zip archive (``torch.save``'s
    format) without a comment; else it is named as foreign, truncated or damaged."""
    f.seek(0)
    head = f.read(4)
    if size >= _END_RECORD_BYTES:
        f.seek(size - _END_RECORD_BYTES)
        end = f.read(_END_RECORD_BYTES)
        if end[:4] == _END_RECORD and end[-2:] == b"\0\0" and head == _ZIP_START:
            return
    if size >= TRAILER_BYTES + _END_RECORD_BYTES:
        f.seek(size - TRAILER_BYTES - _END_RECORD_BYTES)
        if f.read(4) == _END_RECORD:
            raise CheckpointError(name, _UNREADABLE_RECORD)
    if head == _ZIP_START:
        raise CheckpointError(name, f"is truncated or damaged: a zip archive ({size} bytes) "
                                    "without a valid end record (cut short while copied, or "
                                    "overwritten at its end)")
    raise CheckpointError(name, f"is not a checkpoint: {size} bytes starting with "
                                f"{head.hex()} (a checkpoint is a torch zip archive, "
                                f"starting with {_ZIP_START.hex()})")


def _load_failure(err: Exception) -> str:
    """What a ``torch.load(weights_only=True)`` failure means, without torch's advice to
    load untrusted files with ``weights_only`` off."""
    text = str(err)
    marker = "WeightsUnpickler error:"
    if marker in text:
        reason = text.split(marker, 1)[1]
        for cut in ("Please use", "Please file", "\n\nCheck"):
            reason = reason.split(cut, 1)[0]
        reason = " ".join(reason.split()).rstrip(".")
        return (f"holds something other than tensors and plain values ({reason}); refused "
                "unread, since unpickling it could run code")
    first = " ".join(text.split("\n", 1)[0].split())
    return f"cannot be read as a torch archive of tensors ({type(err).__name__}: {first})"


def check_structure(state: Any, name: str) -> None:
    """``CheckpointError`` naming the first missing or mistyped checkpoint key."""
    if not isinstance(state, Mapping):
        raise CheckpointError(name, f"holds a {type(state).__name__}, not the dict of a "
                                    "checkpoint")
    for key in REQUIRED_KEYS:
        if key not in state:
            raise CheckpointError(name, f"has no {key!r} entry (a checkpoint holds "
                                        f"{', '.join(REQUIRED_KEYS)} and model or networks); "
                                        f"its keys: {sorted(map(str, state))[:8]}")
    if "model" not in state and "networks" not in state:
        raise CheckpointError(name, "has neither a 'model' nor a 'networks' entry (the "
                                    "weights)")
    for key in ("config", "counters", "model", "networks"):
        if key in state and not isinstance(state[key], Mapping):
            raise CheckpointError(name, f"entry {key!r} is a {type(state[key]).__name__}, "
                                        "not a dict")
    for key in ("epoch", "global_step"):
        value = state["counters"].get(key)
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise CheckpointError(name, f"entry counters[{key!r}] must be an integer >= 0, "
                                        f"got {value!r}")


def load_policy(path_or_state: str | Path | dict[str, Any]) -> HybridActorCritic:
    """The actor-critic of a checkpoint, in eval mode (``CheckpointError`` if its weights do
    not make the network its ``architecture`` describes)."""
    if isinstance(path_or_state, dict):
        return policy_of(path_or_state)
    return policy_of(load_checkpoint(path_or_state), str(path_or_state))


def policy_of(state: dict[str, Any], name: str = "<state>") -> HybridActorCritic:
    """The actor-critic of a loaded checkpoint, in eval mode; ``CheckpointError`` naming
    what does not fit (a foreign ``architecture``, weights of other shapes or names)."""
    try:
        model = HybridActorCritic.from_architecture(state["architecture"])
        model.load_state_dict(state["model"])
    except (KeyError, IndexError, TypeError, ValueError, RuntimeError) as err:
        what = " ".join(str(err).split())[:300]  # torch lists the mismatches on later lines
        raise CheckpointError(name, "its weights do not make the network of its "
                                    f"architecture ({type(err).__name__}: {what})") from None
    model.eval()
    return model


def sha256_of(path: str | Path) -> str:
    """Hex sha256 of a file (the PolicyUpdate message carries it)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(_BLOCK), b""):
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

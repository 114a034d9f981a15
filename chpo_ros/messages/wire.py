"""The per-step messages (Observation, HybridAction, Transition) as CDR bytes, without
message objects (docs/ros.md, "Lockstep speed").

Why a hand-written codec instead of rclpy's typed messages: on the per-step path a typed
message costs 14-17 us to receive and 7 us to build per message, against about 2 us here
(measured in docs/ros_performance.md, "The per-step path carries no message objects"),
which is most of a lockstep step's budget at four nodes per step.

A typed rclpy subscription turns every sample into a Python message object (the generated
``__init__`` builds a ``Header`` and a ``Time``, every field goes through a property
setter), and a typed publish converts that object back field by field before rmw
serialises it; :mod:`chpo_ros.messages.conversions` then converts between the object and
``ObservationData`` / ``ActionData``. On the per-step path (sim <-> policy <-> recorder ->
learner) the nodes skip all of it: they subscribe with ``raw=True`` (the callback receives the
serialised sample) and publish ``bytes``, encoded and decoded here with ``struct`` and
``np.frombuffer``.

The layout is what ``rmw_fastrtps`` writes for these types: a 4-byte encapsulation header
(``CDR_LE``), then every field in order, little endian, each aligned to its size (8-byte
types to 8) relative to the end of that header; a string is its ``uint32`` length
including the NUL, the bytes and the NUL; a sequence is its ``uint32`` length and the
elements (aligned to the element size only when there is at least one). The decoders check
the encapsulation and the lengths, so a sample of another layout raises ``ValueError``
rather than being misread. ``tests/ros/test_wire.py`` checks both directions against
``rclpy.serialization`` for many lengths (every byte but the padding, which rmw leaves
uninitialised, is the same).
"""

from __future__ import annotations

import struct
from functools import lru_cache

import numpy as np

from chpo_ros.messages.conversions import SOURCES, ActionData, ObservationData, TransitionData

CDR_LE = b"\x00\x01\x00\x00"
_ENCAPSULATION = 4
_U32 = struct.Struct("<I")
_HEAD = struct.Struct("<iII")  # stamp.sec, stamp.nanosec, len(frame_id) + 1
_IDS_LEN = struct.Struct("<QII")  # episode_id, step_id, len(obs), after padding to 8
_ACTION_IDS = struct.Struct("<QIiI")  # episode_id, step_id, discrete, len(params)
_TRANSITION_ACTION = struct.Struct("<ddIB")  # log-probs, policy_version, source
_TRANSITION_REWARD = struct.Struct("<dI")  # reward, len(costs)
_FLAGS = struct.Struct("<5?")
_F32 = np.dtype("<f4")
_F64 = np.dtype("<f8")


def _pad(offset: int, size: int) -> int:
    return -offset % size


def _read_array(buf: bytes, dtype: np.dtype, n: int, off: int) -> tuple[np.ndarray, int]:
    """The ``n`` values of a sequence whose length was read just before ``off`` (a read-only
    view of ``buf``; CDR aligns the first element to its size), and the offset after it."""
    if n:
        off += _pad(off, dtype.itemsize)
    return np.frombuffer(buf, dtype, n, _ENCAPSULATION + off), off + n * dtype.itemsize


def _split_stamp(stamp_ns: int) -> tuple[int, int]:
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return sec, nanosec


def _frame_bytes(frame_id: str) -> bytes:
    return frame_id.encode() + b"\x00"


def _read_frame(buf: bytes, name: str) -> tuple[int, str, int]:
    """``(stamp_ns, frame_id, offset after the string)``; ``offset`` relative to the data."""
    if len(buf) < _ENCAPSULATION + _HEAD.size or buf[:2] != CDR_LE[:2]:
        raise ValueError(f"{name}: not a little-endian CDR sample")
    sec, nanosec, n = _HEAD.unpack_from(buf, _ENCAPSULATION)
    start = _ENCAPSULATION + _HEAD.size
    if n < 1 or start + n > len(buf) or buf[start + n - 1] != 0:
        raise ValueError(f"{name}: bad header.frame_id")
    frame = buf[start:start + n - 1].decode()
    return sec * 1_000_000_000 + nanosec, frame, _HEAD.size + n


# ---------------------------------------------------------------------------- Observation
@lru_cache(maxsize=64)
def _obs_layout(frame_len: int, n_obs: int, n_costs: int) -> tuple[struct.Struct, int,
                                                                    struct.Struct, int,
                                                                    struct.Struct]:
    """Structs of an Observation's parts for these lengths (``frame_len`` with the NUL)."""
    off = _HEAD.size + frame_len
    p1 = _pad(off, 8)
    mid = struct.Struct(f"<{p1}xQII")  # padding, episode_id, step_id, len(obs)
    off += mid.size
    pad_obs = _pad(off, 4) if n_obs else 0
    off += pad_obs + 4 * n_obs
    p2 = _pad(off, 8)
    tail1 = struct.Struct(f"<{p2}xdI")  # padding, reward, len(costs)
    off += tail1.size
    pad_costs = _pad(off, 8) if n_costs else 0
    off += pad_costs + 8 * n_costs
    flags = _FLAGS
    return mid, pad_obs, tail1, pad_costs, flags


def encode_observation(data: ObservationData) -> bytes:
    """:class:`ObservationData` -> the serialised ``chpo_msgs/Observation``."""
    obs = np.ascontiguousarray(data.obs, dtype=_F32)
    costs = np.ascontiguousarray(data.costs, dtype=_F64)
    if obs.ndim != 1 or costs.ndim != 1:
        raise ValueError("Observation.obs and Observation.costs must be 1-D")
    frame = _frame_bytes(data.frame_id)
    n_obs, n_costs = obs.shape[0], costs.shape[0]
    mid, pad_obs, tail1, pad_costs, flags = _obs_layout(len(frame), n_obs, n_costs)
    sec, nanosec = _split_stamp(data.stamp_ns)
    return b"".join((
        CDR_LE, _HEAD.pack(sec, nanosec, len(frame)), frame,
        mid.pack(int(data.episode_id), int(data.step_id), n_obs), b"\x00" * pad_obs,
        obs.tobytes(), tail1.pack(float(data.reward), n_costs), b"\x00" * pad_costs,
        costs.tobytes(),
        flags.pack(bool(data.terminated), bool(data.truncated), bool(data.success),
                   bool(data.fallback_applied), bool(data.action_rejected))))


def decode_observation(buf: bytes, *, obs_dim: int | None = None,
                       num_costs: int | None = None) -> ObservationData:
    """A serialised ``chpo_msgs/Observation`` -> :class:`ObservationData` (arrays are
    read-only views of ``buf``); lengths checked if given, as ``parse_observation``."""
    stamp, frame, off = _read_frame(buf, "Observation")
    try:
        off += _pad(off, 8)
        episode_id, step_id, n_obs = _IDS_LEN.unpack_from(buf, _ENCAPSULATION + off)
        off += 16
        obs, off = _read_array(buf, _F32, n_obs, off)
        off += _pad(off, 8)
        reward, n_costs = _TRANSITION_REWARD.unpack_from(buf, _ENCAPSULATION + off)
        off += 12
        costs, off = _read_array(buf, _F64, n_costs, off)
        terminated, truncated, success, fallback, rejected = _FLAGS.unpack_from(
            buf, _ENCAPSULATION + off)
    except (struct.error, ValueError) as err:
        raise ValueError(f"Observation: truncated sample ({err})") from None
    if obs_dim is not None and n_obs != obs_dim:
        raise ValueError(f"Observation.obs must have length {obs_dim}, got {n_obs}")
    if num_costs is not None and n_costs != num_costs:
        raise ValueError(f"Observation.costs must have length {num_costs}, got {n_costs}")
    return ObservationData(episode_id, step_id, obs, reward, costs, terminated, truncated,
                           success, fallback, rejected, stamp, frame)


# --------------------------------------------------------------------------- HybridAction
@lru_cache(maxsize=64)
def _action_layout(frame_len: int, n_params: int) -> tuple[struct.Struct, int, struct.Struct]:
    off = _HEAD.size + frame_len
    p1 = _pad(off, 8)
    mid = struct.Struct(f"<{p1}xQIiI")  # padding, episode_id, step_id, discrete, len(params)
    off += mid.size
    pad_params = _pad(off, 4) if n_params else 0
    off += pad_params + 4 * n_params
    p2 = _pad(off, 8)
    tail = struct.Struct(f"<{p2}xddIB")  # log-probs, policy_version, source
    return mid, pad_params, tail


def encode_action(data: ActionData) -> bytes:
    """:class:`ActionData` -> the serialised ``chpo_msgs/HybridAction``."""
    if data.source not in SOURCES:
        raise ValueError(f"HybridAction.source must be one of {SOURCES}, got {data.source}")
    params = np.ascontiguousarray(data.params, dtype=_F32)
    if params.ndim != 1:
        raise ValueError(f"HybridAction.params must be 1-D, got shape {params.shape}")
    frame = _frame_bytes(data.frame_id)
    n_params = params.shape[0]
    mid, pad_params, tail = _action_layout(len(frame), n_params)
    sec, nanosec = _split_stamp(data.stamp_ns)
    return b"".join((
        CDR_LE, _HEAD.pack(sec, nanosec, len(frame)), frame,
        mid.pack(int(data.episode_id), int(data.step_id), int(data.discrete), n_params),
        b"\x00" * pad_params, params.tobytes(),
        tail.pack(float(data.log_prob_discrete), float(data.log_prob_continuous),
                  int(data.policy_version), int(data.source))))


def decode_action(buf: bytes, *, num_params: int | None = None) -> ActionData:
    """A serialised ``chpo_msgs/HybridAction`` -> :class:`ActionData` (``params`` a
    read-only view of ``buf``); the length of ``params`` checked if given."""
    stamp, frame, off = _read_frame(buf, "HybridAction")
    try:
        off += _pad(off, 8)
        episode_id, step_id, discrete, n_params = _ACTION_IDS.unpack_from(
            buf, _ENCAPSULATION + off)
        off += 20
        params, off = _read_array(buf, _F32, n_params, off)
        off += _pad(off, 8)
        lp_d, lp_c, version, source = _TRANSITION_ACTION.unpack_from(buf, _ENCAPSULATION + off)
    except (struct.error, ValueError) as err:
        raise ValueError(f"HybridAction: truncated sample ({err})") from None
    if num_params is not None and n_params != num_params:
        raise ValueError(f"HybridAction.params must have length {num_params}, got {n_params}")
    return ActionData(episode_id, step_id, discrete, params, lp_d, lp_c, version, source,
                      stamp, frame)


# ----------------------------------------------------------------------------- Transition
# Fields in order: sequence (u64), header, episode_id (u64), step_id (u32), obs (f32[]),
# discrete (i32), params (f32[]), log_prob_discrete, log_prob_continuous (f64),
# policy_version (u32), source (u8), reward (f64), costs (f64[]), next_obs (f32[]),
# terminated, truncated, success, fallback_applied, action_rejected (bool).
# The recorder encodes and the learner decodes one per env step, so both walk cached
# structs, as the other two messages do (a loop over the field list cost 22 / 20 us per
# sample against about 6 / 9 us: docs/ros_performance.md, 2026-12-17).
_SEQUENCE_HEAD = struct.Struct("<QiII")  # sequence, stamp.sec, stamp.nanosec, len(frame_id)
_TRANSITION_DISCRETE = struct.Struct("<iI")  # discrete, len(params): 4-aligned after obs


@lru_cache(maxsize=64)
def _transition_layout(frame_len: int, n_obs: int, n_params: int, n_costs: int
                       ) -> tuple[struct.Struct, struct.Struct, struct.Struct, struct.Struct]:
    """Structs of a Transition's parts between its arrays, padding included, for these
    lengths (``frame_len`` with the NUL). A float32 array needs no padding: its length, a
    ``uint32``, leaves it 4-aligned."""
    off = _SEQUENCE_HEAD.size + frame_len
    p1 = _pad(off, 8)
    ids = struct.Struct(f"<{p1}x{_IDS_LEN.format[1:]}")
    off += ids.size + 4 * n_obs
    discrete = struct.Struct(f"<{_pad(off, 4)}x{_TRANSITION_DISCRETE.format[1:]}")
    off += discrete.size + 4 * n_params
    p2 = _pad(off, 8)
    off += p2 + _TRANSITION_ACTION.size
    p3 = _pad(off, 8)
    off += p3 + _TRANSITION_REWARD.size
    p4 = _pad(off, 8) if n_costs else 0
    scalars = struct.Struct(f"<{p2}x{_TRANSITION_ACTION.format[1:]}{p3}x"
                            f"{_TRANSITION_REWARD.format[1:]}{p4}x")
    off += p4 + 8 * n_costs
    next_len = struct.Struct(f"<{_pad(off, 4)}xI")
    return ids, discrete, scalars, next_len


def _vector(value: object, dtype: np.dtype, name: str) -> np.ndarray:
    a = np.ascontiguousarray(value, dtype=dtype)
    if a.ndim != 1:
        raise ValueError(f"Transition.{name} must be 1-D, got shape {a.shape}")
    return a


def encode_transition(data: TransitionData) -> bytes:
    """:class:`~chpo_ros.messages.conversions.TransitionData` -> the serialised
    ``chpo_msgs/Transition`` (the recorder publishes and records these bytes)."""
    obs, params = _vector(data.obs, _F32, "obs"), _vector(data.params, _F32, "params")
    costs = _vector(data.costs, _F64, "costs")
    next_obs = _vector(data.next_obs, _F32, "next_obs")
    frame = _frame_bytes(data.frame_id)
    n_obs, n_params, n_costs = obs.shape[0], params.shape[0], costs.shape[0]
    ids, discrete, scalars, next_len = _transition_layout(len(frame), n_obs, n_params, n_costs)
    sec, nanosec = _split_stamp(data.stamp_ns)
    return b"".join((
        CDR_LE, _SEQUENCE_HEAD.pack(int(data.sequence), sec, nanosec, len(frame)), frame,
        ids.pack(int(data.episode_id), int(data.step_id), n_obs), obs.tobytes(),
        discrete.pack(int(data.discrete), n_params), params.tobytes(),
        scalars.pack(float(data.log_prob_discrete), float(data.log_prob_continuous),
                     int(data.policy_version), int(data.source), float(data.reward),
                     n_costs), costs.tobytes(),
        next_len.pack(next_obs.shape[0]), next_obs.tobytes(),
        _FLAGS.pack(bool(data.terminated), bool(data.truncated), bool(data.success),
                    bool(data.fallback_applied), bool(data.action_rejected))))


def decode_transition(buf: bytes) -> TransitionData:
    """A serialised ``chpo_msgs/Transition`` ->
    :class:`~chpo_ros.messages.conversions.TransitionData`
    (arrays are read-only views of ``buf``)."""
    base = _ENCAPSULATION
    if len(buf) < base + _SEQUENCE_HEAD.size or buf[:2] != CDR_LE[:2]:
        raise ValueError("Transition: not a little-endian CDR sample")
    try:
        sequence, sec, nanosec, n = _SEQUENCE_HEAD.unpack_from(buf, base)
        start = base + _SEQUENCE_HEAD.size
        if n < 1 or start + n > len(buf) or buf[start + n - 1] != 0:
            raise ValueError("bad header.frame_id")
        frame = buf[start:start + n - 1].decode()
        off = _SEQUENCE_HEAD.size + n
        off += _pad(off, 8)
        episode_id, step_id, n_obs = _IDS_LEN.unpack_from(buf, base + off)
        obs, off = _read_array(buf, _F32, n_obs, off + 16)
        off += _pad(off, 4)
        discrete, n_params = _TRANSITION_DISCRETE.unpack_from(buf, base + off)
        params, off = _read_array(buf, _F32, n_params, off + _TRANSITION_DISCRETE.size)
        off += _pad(off, 8)
        lp_d, lp_c, version, source = _TRANSITION_ACTION.unpack_from(buf, base + off)
        off += _TRANSITION_ACTION.size
        off += _pad(off, 8)
        reward, n_costs = _TRANSITION_REWARD.unpack_from(buf, base + off)
        costs, off = _read_array(buf, _F64, n_costs, off + _TRANSITION_REWARD.size)
        off += _pad(off, 4)
        (n_next,) = _U32.unpack_from(buf, base + off)
        next_obs, off = _read_array(buf, _F32, n_next, off + _U32.size)
        terminated, truncated, success, fallback, rejected = _FLAGS.unpack_from(buf, base + off)
    except (struct.error, ValueError) as err:
        raise ValueError(f"Transition: truncated sample ({err})") from None
    return TransitionData(sequence, episode_id, step_id, obs, discrete, params, lp_d, lp_c,
                          version, source, reward, costs, next_obs, terminated, truncated,
                          success, fallback, rejected, sec * 1_000_000_000 + nanosec, frame)

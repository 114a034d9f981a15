"""chpo_ros.messages.wire: the hand-written CDR of Observation and HybridAction against rmw's
own."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

pytest.importorskip("chpo_msgs.msg")

from chpo_msgs.msg import HybridAction, Observation
from chpo_msgs.msg import Transition as TransitionMsg
from rclpy.serialization import deserialize_message, serialize_message

from chpo_ros.messages import conversions as cv
from chpo_ros.messages import wire

pytestmark = [pytest.mark.ros, pytest.mark.timeout(60)]

FRAMES = ["", "a", "env_0", "abcdefg", "env_12345", "x" * 20]


def same_layout(ours: bytes, theirs: bytes) -> None:
    """Every byte equal except padding (rmw leaves it uninitialised, ours is 0); rmw's buffer
    may also end in a few bytes of slack after the last field, which no reader looks at."""
    assert 0 <= len(theirs) - len(ours) <= 8, (len(ours), len(theirs))
    diff = [i for i, (a, b) in enumerate(zip(ours, theirs[:len(ours)], strict=True)) if a != b]
    assert all(ours[i] == 0 for i in diff), diff


def assert_obs_equal(a: cv.ObservationData, b: cv.ObservationData) -> None:
    assert a._replace(obs=None, costs=None) == b._replace(obs=None, costs=None)
    np.testing.assert_array_equal(a.obs, b.obs)
    np.testing.assert_array_equal(a.costs, b.costs)
    assert a.obs.dtype == np.float32 and a.costs.dtype == np.float64


@pytest.mark.parametrize("frame", FRAMES)
def test_observation_matches_rmw(frame: str) -> None:
    rng = np.random.default_rng(len(frame))
    for n_obs, n_costs, flags in itertools.product(
            [0, 1, 2, 3, 18, 33], [0, 1, 2, 3], [(0, 0, 0, 0, 0), (1, 0, 1, 0, 1), (1,) * 5]):
        data = cv.ObservationData(
            int(rng.integers(0, 2**63)), int(rng.integers(0, 2**32)),
            rng.normal(size=n_obs).astype(np.float32), float(rng.normal()),
            rng.normal(size=n_costs), *map(bool, flags),
            stamp_ns=int(rng.integers(0, 2**60)), frame_id=frame)
        msg = cv.build_observation(data)
        ours, theirs = wire.encode_observation(data), serialize_message(msg)
        same_layout(ours, theirs)
        assert deserialize_message(ours, Observation) == msg
        assert_obs_equal(wire.decode_observation(theirs), cv.parse_observation(msg))
        assert_obs_equal(wire.decode_observation(ours), data)


@pytest.mark.parametrize("frame", FRAMES)
def test_action_matches_rmw(frame: str) -> None:
    rng = np.random.default_rng(7 + len(frame))
    for n_params, discrete, source in itertools.product([0, 1, 2, 3, 4, 7], [-3, 0, 5],
                                                        cv.SOURCES):
        data = cv.ActionData(int(rng.integers(0, 2**63)), int(rng.integers(0, 2**32)),
                             discrete, rng.normal(size=n_params).astype(np.float32),
                             float(rng.normal()), -math.inf, int(rng.integers(0, 2**32)),
                             source, stamp_ns=int(rng.integers(0, 2**60)), frame_id=frame)
        msg = cv.build_action(data)
        ours, theirs = wire.encode_action(data), serialize_message(msg)
        same_layout(ours, theirs)
        assert deserialize_message(ours, HybridAction) == msg
        for back in (wire.decode_action(theirs), wire.decode_action(ours)):
            assert back._replace(params=None) == data._replace(params=None)
            np.testing.assert_array_equal(back.params, data.params)


def test_nan_and_inf_survive() -> None:
    params = np.array([np.nan, np.inf, -np.inf], np.float32)
    back = wire.decode_action(wire.encode_action(cv.ActionData(0, 0, 1, params)))
    np.testing.assert_array_equal(back.params, params)


def test_lengths_checked_and_bad_samples_refused() -> None:
    obs = wire.encode_observation(cv.ObservationData(1, 2, np.zeros(4, np.float32)))
    assert wire.decode_observation(obs, obs_dim=4, num_costs=0).step_id == 2
    with pytest.raises(ValueError, match=r"Observation\.obs must have length 5, got 4"):
        wire.decode_observation(obs, obs_dim=5)
    with pytest.raises(ValueError, match=r"Observation\.costs must have length 1, got 0"):
        wire.decode_observation(obs, num_costs=1)
    with pytest.raises(ValueError, match="truncated"):
        wire.decode_observation(obs[:-3])
    with pytest.raises(ValueError, match="CDR"):
        wire.decode_observation(b"\x00\x00" + obs[2:])
    act = wire.encode_action(cv.ActionData(1, 2, 0, np.zeros(2, np.float32)))
    with pytest.raises(ValueError, match=r"HybridAction\.params must have length 3, got 2"):
        wire.decode_action(act, num_params=3)
    with pytest.raises(ValueError, match="truncated"):
        wire.decode_action(act[:-1])
    with pytest.raises(ValueError, match="source"):
        wire.encode_action(cv.ActionData(1, 2, 0, np.zeros(2, np.float32), source=9))


@pytest.mark.parametrize("frame", FRAMES)
def test_transition_matches_rmw(frame: str) -> None:
    rng = np.random.default_rng(11 + len(frame))
    for n_obs, n_params, n_costs in itertools.product([0, 1, 3, 18], [0, 1, 2, 3], [0, 1, 2]):
        data = cv.TransitionData(
            int(rng.integers(0, 2**63)), int(rng.integers(0, 2**63)),
            int(rng.integers(0, 2**32)), rng.normal(size=n_obs).astype(np.float32),
            int(rng.integers(-5, 5)), rng.normal(size=n_params).astype(np.float32),
            float(rng.normal()), math.nan, int(rng.integers(0, 2**32)), 1,
            float(rng.normal()), rng.normal(size=n_costs),
            rng.normal(size=n_obs).astype(np.float32), *map(bool, rng.integers(0, 2, 5)),
            stamp_ns=int(rng.integers(0, 2**60)), frame_id=frame)
        msg = cv.build_transition(data)
        ours, theirs = wire.encode_transition(data), serialize_message(msg)
        same_layout(ours, theirs)
        ref = cv.parse_transition(msg)
        for back in (cv.parse_transition(deserialize_message(ours, TransitionMsg)),
                     wire.decode_transition(theirs), wire.decode_transition(ours)):
            for name in cv.TransitionData._fields:
                a, b = getattr(back, name), getattr(ref, name)
                if isinstance(b, np.ndarray):
                    np.testing.assert_array_equal(a, b)
                    assert a.dtype == b.dtype
                elif isinstance(b, float) and math.isnan(b):
                    assert math.isnan(a)
                else:
                    assert a == b and type(a) is type(b), name

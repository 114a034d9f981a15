"""chpo_ros.messages.conversions without a ROS graph: message classes only (plus rclpy's CDR)."""

from __future__ import annotations

import array
import math

import numpy as np
import pytest

pytest.importorskip("chpo_msgs.msg")

from chpo_msgs.msg import HybridAction, Observation, PolicyUpdate, TaskSpec
from chpo_msgs.msg import Transition as TransitionMsg
from rclpy.serialization import deserialize_message, serialize_message

from chpo_core.tasks import TASK_NAMES, make_task
from chpo_ros.messages import conversions as cv

pytestmark = [pytest.mark.ros, pytest.mark.timeout(60)]


def cdr(msg):
    """Round trip through the middleware's serialisation (checks every field's type)."""
    return deserialize_message(serialize_message(msg), type(msg))


@pytest.mark.parametrize("name", TASK_NAMES)
def test_task_spec_round_trip_for_every_task(name: str) -> None:
    core = make_task(name).spec
    info = cv.TaskSpecData.from_core(core, cost_limits=[1.5], max_episode_steps=40)
    back = cv.parse_task_spec(cdr(cv.build_task_spec(info, stamp_ns=1_500_000_000)))
    assert back.task_name == core.name and back.obs_dim == core.obs_dim
    assert (back.num_discrete, back.num_params) == (core.num_discrete, core.num_params)
    np.testing.assert_array_equal(back.param_mask, core.param_mask)
    np.testing.assert_array_equal(back.fallback_params, core.fallback_params)
    np.testing.assert_array_equal(back.obs_low, core.obs_low)
    np.testing.assert_array_equal(back.obs_high, core.obs_high)
    assert back.fallback_discrete == core.fallback_discrete
    assert back.cost_names == core.cost_names
    np.testing.assert_array_equal(back.cost_limits, np.full(core.num_costs, 1.5))
    assert back.max_episode_steps == 40 and back.interface_version == TaskSpec.INTERFACE_VERSION
    assert back.mismatches(core) == [] and back.mismatches(info) == []
    round_core = back.to_core()
    assert round_core.obs_dim == core.obs_dim and round_core.max_steps == 40


def test_task_spec_bad_inputs_name_the_field() -> None:
    info = cv.TaskSpecData.from_core(make_task("moving").spec)
    msg = cv.build_task_spec(info)
    msg.param_mask = msg.param_mask[:-1]
    with pytest.raises(ValueError, match=r"param_mask must have K\*P = 6 entries, got 5"):
        cv.parse_task_spec(msg)
    msg = cv.build_task_spec(info)
    msg.fallback_params = array.array("f", [0.0])
    with pytest.raises(ValueError, match="fallback_params must have length 2, got 1"):
        cv.parse_task_spec(msg)
    msg = cv.build_task_spec(info)
    msg.interface_version = 99
    with pytest.raises(ValueError, match="interface_version"):
        cv.parse_task_spec(msg)
    with pytest.raises(ValueError, match="fallback_discrete must be in"):
        cv.TaskSpecData(**{**info.__dict__, "fallback_discrete": 3})
    other = cv.TaskSpecData.from_core(make_task("moving", num_zones=2).spec)
    assert other.mismatches(info) == [f"obs_dim: 14 != {info.obs_dim}"]


def test_observation_round_trip_is_exact() -> None:
    obs = np.array([0.1, -2.5, 3e-8, np.float32(1) / 3], dtype=np.float32)
    data = cv.ObservationData(2**40, 17, obs, reward=-0.123456789012345, costs=np.array([0.5]),
                              terminated=True, success=True, fallback_applied=True,
                              action_rejected=True, stamp_ns=3_000_000_007, frame_id="env_3")
    msg = cv.build_observation(data, obs_dim=4, num_costs=1)
    back = cv.parse_observation(cdr(msg), obs_dim=4, num_costs=1)
    assert back.obs.dtype == np.float32 and np.array_equal(back.obs, obs)
    assert back.reward == data.reward and back.costs.tolist() == [0.5]
    assert back[:3] == (2**40, 17, back.obs) and back.done
    assert (back.terminated, back.truncated, back.success) == (True, False, True)
    assert back.fallback_applied and back.action_rejected
    assert back.stamp_ns == 3_000_000_007 and back.frame_id == "env_3"
    assert isinstance(msg.obs, array.array) and msg.obs.typecode == "f"  # the fast path
    # A parsed view shares the message's memory; copy=True owns it.
    assert not cv.parse_observation(msg).obs.flags.owndata
    assert cv.parse_observation(msg, copy=True).obs.flags.owndata


def test_observation_wrong_lengths_are_named() -> None:
    data = cv.ObservationData(0, 0, np.zeros(3, np.float32), costs=np.zeros(1))
    with pytest.raises(ValueError, match=r"Observation\.obs must have length 4, got 3"):
        cv.build_observation(data, obs_dim=4)
    with pytest.raises(ValueError, match=r"Observation\.costs must have length 2, got 1"):
        cv.build_observation(data, num_costs=2)
    with pytest.raises(ValueError, match=r"Observation.obs must be 1-D, got shape \(1, 3\)"):
        cv.build_observation(data._replace(obs=np.zeros((1, 3))))
    msg = cv.build_observation(data)
    with pytest.raises(ValueError, match=r"Observation\.obs must have length 5, got 3"):
        cv.parse_observation(msg, obs_dim=5)
    empty = cv.parse_observation(Observation())
    assert empty.obs.shape == (0,) and empty.costs.shape == (0,)


def test_action_round_trip_and_bad_inputs() -> None:
    p = np.array([0.25, -1.0, 0.5], np.float32)
    data = cv.ActionData(5, 9, 2, p, log_prob_discrete=-0.7, log_prob_continuous=-1.25,
                         policy_version=12, source=cv.SOURCE_OPERATOR, frame_id="env_0")
    back = cv.parse_action(cdr(cv.build_action(data, num_params=3)), num_params=3,
                           num_discrete=3)
    assert (back.episode_id, back.step_id, back.discrete) == (5, 9, 2)
    assert np.array_equal(back.params, p) and back.params.dtype == np.float32
    assert (back.log_prob_discrete, back.log_prob_continuous) == (-0.7, -1.25)
    assert (back.policy_version, back.source, back.frame_id) == (12, 2, "env_0")
    with pytest.raises(ValueError, match=r"HybridAction\.params must have length 2, got 3"):
        cv.build_action(data, num_params=2)
    msg = cv.build_action(data)
    with pytest.raises(ValueError, match=r"HybridAction\.params must have length 4, got 3"):
        cv.parse_action(msg, num_params=4)
    with pytest.raises(ValueError, match=r"HybridAction.discrete must be in \[0, 2\), got 2"):
        cv.parse_action(msg, num_discrete=2)
    with pytest.raises(ValueError, match=r"HybridAction\.source"):
        cv.build_action(data._replace(source=9))
    # NaN is carried, not judged: rejecting it is the sim's job (it stays up and flags it).
    nan = cv.parse_action(cv.build_action(data._replace(params=np.array([np.nan, 0, 0]))))
    assert math.isnan(nan.params[0])


def test_transition_build_parse_join_and_stack() -> None:
    obs0 = cv.build_observation(cv.ObservationData(3, 4, np.arange(3, dtype=np.float32),
                                                   frame_id="env_1"))
    obs1 = cv.build_observation(cv.ObservationData(
        3, 5, np.arange(3, dtype=np.float32) + 1, reward=0.75, costs=np.array([1.0]),
        truncated=True, success=False, fallback_applied=False))
    act = cv.build_action(cv.ActionData(3, 4, 1, np.array([0.5, -0.5], np.float32),
                                        log_prob_discrete=-0.1, log_prob_continuous=-0.2,
                                        policy_version=4))
    msg = cv.join_transition(obs0, act, obs1, sequence=11, stamp_ns=5)
    t = cv.parse_transition(cdr(msg), obs_dim=3, num_params=2, num_costs=1)
    assert (t.sequence, t.episode_id, t.step_id, t.discrete, t.policy_version) == (11, 3, 4, 1, 4)
    assert t.obs.tolist() == [0, 1, 2] and t.next_obs.tolist() == [1, 2, 3]
    assert t.params.tolist() == [0.5, -0.5] and t.reward == 0.75 and t.costs.tolist() == [1.0]
    assert t.truncated and not t.terminated and t.frame_id == "env_1"
    assert (t.log_prob_discrete, t.log_prob_continuous, t.source) == (-0.1, -0.2, 0)
    # build <-> parse round trip of the NamedTuple itself.
    again = cv.parse_transition(cdr(cv.build_transition(t)))
    assert again.sequence == 11 and np.array_equal(again.next_obs, t.next_obs)
    # The fallback replaces a missing action: recorded with NaN log-probs, version 0.
    fb = cv.parse_transition(cv.join_transition(obs0, None, obs1, 12,
                                                fallback=(2, np.zeros(2, np.float32))))
    assert fb.source == cv.SOURCE_FALLBACK and fb.discrete == 2 and fb.policy_version == 0
    assert math.isnan(fb.log_prob_discrete) and math.isnan(fb.log_prob_continuous)
    with pytest.raises(ValueError, match="does not answer observation"):
        cv.join_transition(obs0, cv.build_action(cv.ActionData(3, 5, 0, np.zeros(2))), obs1, 0)
    with pytest.raises(ValueError, match="does not follow"):
        cv.join_transition(obs1, act, obs0, 0)
    with pytest.raises(ValueError, match="no fallback"):
        cv.join_transition(obs0, None, obs1, 0)
    batch = cv.stack_transitions([msg, cv.build_transition(fb)])
    assert batch.obs.shape == (2, 3) and batch.params.shape == (2, 2)
    assert batch.costs.shape == (2, 1) and batch.source.tolist() == [0, 1]
    assert batch.sequence.tolist() == [11, 12] and batch.truncated.tolist() == [True, True]
    short = TransitionMsg(obs=array.array("f", [1.0]), next_obs=array.array("f", [1.0]))
    with pytest.raises(ValueError, match=r"Transition\.obs lengths differ"):
        cv.stack_transitions([msg, short])
    bad = cv.build_transition(t)
    bad.next_obs = array.array("f", [0.0, 0.0])
    with pytest.raises(ValueError, match=r"Transition\.next_obs must have length 3, got 2"):
        cv.parse_transition(bad)


def test_policy_update_round_trip_and_digest_check() -> None:
    data = cv.PolicyUpdateData(3, "/tmp/ckpt_3.pt", "0f" * 32, epoch=3, global_step=2**35,
                               cost_update=True, episodic_cost_estimate=np.array([1.25]),
                               lagrange_multipliers=np.array([0.5]), episodic_reward=-3.5,
                               num_episodes=8, num_transitions_used=1600,
                               num_stale_transitions=2)
    back = cv.parse_policy_update(cdr(cv.build_policy_update(data, num_costs=1)), num_costs=1)
    assert back.version == 3 and back.sha256 == "0f" * 32 and back.global_step == 2**35
    assert back.cost_update and back.episodic_cost_estimate.tolist() == [1.25]
    assert back.lagrange_multipliers.tolist() == [0.5] and back.num_stale_transitions == 2
    with pytest.raises(ValueError, match="sha256 must be 64 lower-case hex"):
        cv.build_policy_update(data._replace(sha256="ABC"))
    with pytest.raises(ValueError, match="episodic_cost_estimate must have length 2"):
        cv.build_policy_update(data, num_costs=2)
    assert isinstance(PolicyUpdate(), PolicyUpdate) and isinstance(HybridAction(), HybridAction)

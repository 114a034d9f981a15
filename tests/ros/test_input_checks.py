"""Bad inputs at every node's core (no graph): rejected per message, counted per env and
reason, and never able to poison the policy's ids, the recorder's pairing, the learner's
batch or its weights (chpo_ros.logic.validation and the cores that use it)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

pytest.importorskip("chpo_msgs.msg")

from chpo_core.algos.chpo import CHPO
from chpo_core.config import TrainConfig
from chpo_core.policy import HybridActorCritic
from chpo_core.tasks import make_task
from chpo_ros.logic.pairing import TransitionJoiner
from chpo_ros.logic.policy import PolicyLogic
from chpo_ros.logic.rollout_assembly import RolloutAssembler, first_nonfinite, stall_cause
from chpo_ros.logic.validation import (
    REASONS,
    IdWindow,
    InputSpec,
    Problem,
    Rejections,
    StreamFront,
    check_action,
    check_observation,
    check_transition,
)
from chpo_ros.messages import conversions as cv
from chpo_ros.messages.conversions import (
    SOURCE_FALLBACK,
    ActionData,
    ObservationData,
    TransitionData,
)
from chpo_ros.nodes.learner_node import guarded_epoch
from sim_nodes.backends import TaskBackend
from sim_nodes.loop import LockstepLoop

pytestmark = [pytest.mark.ros, pytest.mark.timeout(60)]
D, K, P, C = 4, 3, 2, 1
MASK = np.array([[True, False], [False, True], [False, False]])
SPEC = InputSpec(D, C, K, P, obs_low=np.full(D, -2, np.float32),
                 obs_high=np.array([2, 2, 2, np.inf], np.float32))
INF, NAN = math.inf, math.nan


def ob(e: int, k: int, *, x: list[float] | None = None, reward: float = 1.0,
       costs: list[float] | None = None, done: bool = False,
       fallback: bool = False) -> ObservationData:
    values = np.full(D, 0.1 * k, np.float32) if x is None else np.array(x, np.float32)
    return ObservationData(e, k, values, reward if k else 0.0,
                           np.array([0.5] if costs is None else costs, np.float64),
                           terminated=done, fallback_applied=fallback)


def act(e: int, k: int, *, discrete: int = 1, params: list[float] | None = None
        ) -> ActionData:
    return ActionData(e, k, discrete, np.array([0.1, -0.1] if params is None else params,
                                               np.float32), -1.0, -0.5, 0)


def reason(result: object) -> str:
    assert isinstance(result, Problem), result
    assert result.reason in REASONS
    return result.reason


# ------------------------------------------------------------------ observations / values
@pytest.mark.parametrize(("change", "expected", "detail"), [
    ({"x": [0.0] * 3}, "obs_length", "3 value(s), obs_dim is 4"),
    ({"x": [0.0, NAN, 0.0, 0.0]}, "obs_nonfinite", "Observation.obs[1] = nan"),
    ({"x": [0.0, 0.0, -INF, 0.0]}, "obs_nonfinite", "Observation.obs[2] = -inf"),
    ({"reward": NAN}, "reward_nonfinite", "Observation.reward = nan"),
    ({"costs": [0.5, 0.5, 0.5]}, "cost_count", "3 value(s), the TaskSpec names 1"),
    ({"costs": [INF]}, "cost_nonfinite", "Observation.costs[0] = inf"),
    ({"costs": [-0.25]}, "cost_negative", "Observation.costs[0] = -0.25"),
])
def test_each_bad_observation_is_rejected_naming_the_field_and_value(change, expected,
                                                                      detail) -> None:
    result = check_observation(ob(3, 2, **change), SPEC)
    assert reason(result) == expected and detail in result.detail
    good = ob(3, 2)
    assert check_observation(good, SPEC) is good  # a good one passes untouched
    assert reason(check_observation(ob(2**63, 0), SPEC)) == "ids_range"


def test_clip_policy_maps_infinities_to_the_bounds_and_still_rejects_nan() -> None:
    clipped = check_observation(ob(0, 1, x=[INF, -INF, 7.0, 0.5]), SPEC, "clip")
    assert isinstance(clipped, ObservationData)
    assert clipped.obs.tolist() == [2.0, -2.0, 7.0, 0.5]  # finite values are never changed
    nan = check_observation(ob(0, 1, x=[0.0, NAN, 0.0, 0.0]), SPEC, "clip")
    assert reason(nan) == "obs_nonfinite" and "NaN is never clipped" in nan.detail
    unbounded = check_observation(ob(0, 1, x=[0.0, 0.0, 0.0, INF]), SPEC, "clip")
    assert "no finite obs bound" in unbounded.detail  # obs_high[3] is inf
    no_bounds = InputSpec(D, C, K, P)  # a TaskSpec with empty obs_low / obs_high
    assert reason(check_observation(ob(0, 1, x=[INF, 0, 0, 0]), no_bounds, "clip"))


def test_actions_and_an_inf_in_a_masked_out_parameter_are_rejected() -> None:
    assert check_action(act(0, 0), SPEC) is None
    # k = 0 uses only parameter 0 (MASK); an inf in parameter 1 is still refused: a non-finite
    # value anywhere means the sender is broken, and the sim refuses it too (below)
    assert reason(check_action(act(0, 0, discrete=0, params=[0.1, INF]), SPEC)) == (
        "params_nonfinite")
    assert reason(check_action(act(0, 0, params=[0.1]), SPEC)) == "params_length"
    assert reason(check_action(act(0, 0, discrete=3), SPEC)) == "discrete_range"
    assert reason(check_action(act(0, 0, discrete=-1), SPEC)) == "discrete_range"


def test_sim_counts_rejected_actions_per_reason_including_masked_out_inf() -> None:
    core = LockstepLoop(TaskBackend(make_task("moving")), action_timeout=1.0)
    core.reset(3, now=0.0)
    mask = core.spec.param_mask
    k = int(np.flatnonzero(~mask.all(axis=1))[0])  # an action that ignores a parameter
    j = int(np.flatnonzero(~mask[k])[0])
    params = np.zeros(core.spec.num_params, np.float32)
    params[j] = np.inf
    bad = [ActionData(*core.current, k, params),
           ActionData(0, 1, k, np.zeros(core.spec.num_params + 1, np.float32)),
           ActionData(0, 2, core.spec.num_discrete, np.zeros(core.spec.num_params, np.float32))]
    for action in bad:
        out = core.on_action(action._replace(step_id=core.current[1]), 0.0)
        assert out[0].action_rejected and out[0].fallback_applied
    assert core.stats.rejections == {"params_nonfinite": 1, "params_length": 1,
                                     "discrete_range": 1}
    assert core.stats.actions_rejected == 3


def test_rejections_are_counted_per_reason_and_logged_rate_limited() -> None:
    r = Rejections("env_3", period=1.0)
    problem = Problem("obs_nonfinite", "Observation.obs[1] = nan")
    first = r.add(problem, 10.0, "observation (1, 2)")
    assert first == ("[env_3] observation (1, 2) rejected (obs_nonfinite): "
                     "Observation.obs[1] = nan; 1 so far")
    assert r.add(problem, 10.5) is None and r.add(problem, 10.9) is None
    assert r.add(Problem("cost_negative", "x"), 10.9) is not None  # its own limit
    later = r.add(problem, 11.2)
    assert later is not None and "4 so far (2 more since the last line)" in later
    assert r.as_dict() == {"cost_negative": 1, "obs_nonfinite": 4} and r.total == 5


# ------------------------------------------------------------------------------- ids
def test_id_window_rejects_far_ids_and_returns_to_the_stream_after_a_stray_jump() -> None:
    w = IdWindow(window=16)
    assert [w.check((5, k)) for k in range(3)] == ["new"] * 3
    assert w.check((5, 27)) == "far"  # far ahead in its episode: (e, 25) after a reset
    assert w.check((5, 3)) == "new"
    assert w.check((2**62, 0)) == "new"  # looks like a restarted sim: taken ...
    assert w.check((5, 4)) == "resync"  # ... but the real stream continues: back at once
    assert w.check((5, 5)) == "new" and w.check((2**62, 20)) == "far"
    assert w.check((5, 2)) == "old"  # behind, no jump to undo: ignored
    for k in (40, 41):  # a real gap wider than the window: taken after three in a row
        assert w.check((5, k)) == "far"
    assert w.check((5, 42)) == "resync" and w.check((5, 43)) == "new"
    assert w.check((6, 0)) == "new" and w.check((6, 1)) == "new"  # an episode end
    assert w.check((5, 44)) == "old"  # the confirmed episode is not undone


def test_stream_front_parks_far_keys_until_their_successor_comes() -> None:
    dropped: list = []
    f: StreamFront[str] = StreamFront(window=4, episodes=1, max_parked=2,
                                      on_drop=lambda key, item: dropped.append(key))
    assert f.admit((1, 0), "a") == [((1, 0), "a")]
    assert f.admit((1, 2), "b") == [((1, 2), "b")]  # near
    assert f.admit((1, 1), "c") == [((1, 1), "c")]  # behind the front: taken
    assert f.admit((9, 0), "s1") == [] and f.front == (1, 2)  # a lone stray waits
    assert f.admit((8, 5), "s2") == [] and f.admit((7, 3), "s3") == []
    assert dropped == [(9, 0)]  # over max_parked: the farthest goes
    assert f.admit((7, 4), "s4") == [((7, 3), "s3"), ((7, 4), "s4")]  # two in a row: a jump
    assert f.front == (7, 4) and f.jumps == 1


# ----------------------------------------------------------------------------- policy
def model() -> HybridActorCritic:
    torch.manual_seed(0)
    return HybridActorCritic(D, K, P, C, MASK, hidden=(16, 16)).eval()


def test_policy_rejects_bad_observations_answers_nothing_and_counts_them() -> None:
    lines: list = []
    core = PolicyLogic(model(), 1, env_names=["env_0"], on_reject=lambda i, line: lines.append(
        line))
    core.set_spec(0, SPEC)
    assert len(core.observe(0, ob(0, 0))) == 1
    bad = [ob(0, 1, x=[NAN] * D), ob(0, 1, x=[0.0] * 7), ob(0, 1, costs=[0.1, 0.2]),
           ob(0, 1, costs=[-1.0]), ob(0, 1, reward=INF), ob(2**63, 0)]
    for o in bad:
        assert core.observe(0, o) == []
    assert core.rejections[0].as_dict() == {"cost_count": 1, "cost_negative": 1,
                                            "ids_range": 1, "obs_length": 1,
                                            "obs_nonfinite": 1, "reward_nonfinite": 1}
    assert core.stats.rejected == 6 and len(lines) == 6 and "[env_0] observation (0, 1)" in (
        lines[0])
    out = core.observe(0, ob(0, 2, fallback=True))  # the sim's fallback for step 1
    assert [a.step_id for _, a in out] == [2]  # the env is answered again
    assert core.stats.answered == 2


def test_policy_clip_policy_answers_the_clipped_observation() -> None:
    clip = PolicyLogic(model(), 1, seed=4, nonfinite_obs="clip")
    clip.set_spec(0, SPEC)
    clean = PolicyLogic(model(), 1, seed=4)
    (_, a), = clip.observe(0, ob(0, 0, x=[INF, -INF, 0.3, 0.0]))
    (_, b), = clean.observe(0, ob(0, 0, x=[2.0, -2.0, 0.3, 0.0]))
    assert a.discrete == b.discrete and np.array_equal(a.params, b.params)
    assert clip.observe(0, ob(0, 1, x=[NAN, 0, 0, 0])) == [] and clip.stats.rejected == 1
    with pytest.raises(ValueError, match="nonfinite_obs must be one of"):
        PolicyLogic(model(), 1, nonfinite_obs="zero")


def test_a_stray_observation_does_not_silence_the_env() -> None:
    """(e, 25) after a reset and (2**62, 0) (issue: 24 fallback steps, or silenced for
    good): the real stream is answered at every step."""
    core = PolicyLogic(model(), 1)
    answered = []
    for k in range(6):
        if k == 1:
            assert core.observe(0, ob(7, 25)) == []  # far ahead: rejected
        if k == 3:
            core.observe(0, ob(2**62, 0))  # a stray jump (answered: the sim ignores it)
        answered += [a.step_id for _, a in core.observe(0, ob(7, k))]
    assert answered == list(range(6))
    assert core.rejections[0].as_dict() == {"ids_far": 1} and core.stats.resyncs == 1


def test_a_rejected_step_does_not_count_as_used_for_the_on_policy_pause() -> None:
    """The recorder records no transition around a rejected observation, so the answer
    before it is not used: the env may answer one more step of the epoch (no deadlock)."""
    core = PolicyLogic(model(), 1, rollout_steps=2)
    assert len(core.observe(0, ob(0, 0))) == 1 and core.used == [1]
    assert core.observe(0, ob(0, 1, costs=[-3.0])) == [] and core.used == [0]
    assert len(core.observe(0, ob(0, 2, fallback=True))) == 1 and core.used == [1]
    assert len(core.observe(0, ob(0, 3))) == 1 and core.used == [2]
    assert core.observe(0, ob(0, 4)) == [] and core.held(0)


# --------------------------------------------------------------------------- recorder
def msg_obs(e: int, k: int, **flags) -> object:
    return cv.build_observation(ObservationData(e, k, np.full(2, k, np.float32), float(k),
                                                np.zeros(1), **flags))


def msg_act(e: int, k: int) -> object:
    return cv.build_action(ActionData(e, k, 1, np.zeros(1, np.float32)))


def run_episode(joiner: TransitionJoiner, e: int, steps: range, stray=None) -> list:
    out = []
    for k in steps:
        out += joiner.add_observation(msg_obs(e, k))
        if stray is not None and k == steps.start:
            out += stray()
        out += joiner.add_action(msg_act(e, k))
    return out


def test_a_future_episode_action_does_not_stop_the_pairing() -> None:
    """The issue's case: one HybridAction with a future episode_id made every later
    observation unpaired (0 transitions)."""
    joiner = TransitionJoiner()
    out = run_episode(joiner, 4, range(10), stray=lambda: joiner.add_action(msg_act(10**6, 0)))
    out += joiner.add_observation(msg_obs(4, 10))
    assert [o.step_id for o, _, _ in out] == list(range(10))
    assert joiner.stats.unpaired_observations == 0
    assert joiner.close().unpaired_actions == 1  # the stray, counted


def test_a_stray_future_observation_does_not_stop_the_pairing() -> None:
    joiner = TransitionJoiner()
    strays = iter([msg_obs(10**6, 0), msg_obs(4, 900), msg_obs(5, 99)])
    out = []
    for k in range(12):
        out += joiner.add_observation(msg_obs(4, k))
        if k % 4 == 1:
            out += joiner.add_observation(next(strays))
        out += joiner.add_action(msg_act(4, k))
    out += joiner.add_observation(msg_obs(4, 12))
    assert [o.step_id for o, _, _ in out] == list(range(12))
    stats = joiner.close()
    assert stats.unpaired_observations == 3 and stats.jumps == 0


def test_a_flood_of_future_id_actions_loses_no_real_step() -> None:
    joiner = TransitionJoiner(max_pending=100)
    out = []
    for k in range(50):
        out += joiner.add_observation(msg_obs(4, k))
        if k == 10:
            for i in range(10_000):
                joiner.add_action(msg_act(4 + i % 7, 100 + i))
            assert joiner.pending <= 100 + joiner.max_parked
        out += joiner.add_action(msg_act(4, k))
    out += joiner.add_observation(msg_obs(4, 50))
    assert [o.step_id for o, _, _ in out] == list(range(50))
    assert joiner.close().unpaired_actions == 10_000


def test_a_restarted_sim_jumps_and_its_early_action_still_pairs() -> None:
    joiner = TransitionJoiner()
    out = run_episode(joiner, 4, range(5))  # then the sim dies mid-episode
    restart = 1_700_000_000_000_000
    out += joiner.add_action(msg_act(restart, 0))  # overtook its observation
    out += joiner.add_observation(msg_obs(restart, 0))
    out += joiner.add_observation(msg_obs(restart, 1))  # two in a row: the jump is real
    out += joiner.add_action(msg_act(restart, 1))
    out += joiner.add_observation(msg_obs(restart, 2))
    assert [(o.episode_id, o.step_id) for o, _, _ in out] == [
        *((4, k) for k in range(4)), (restart, 0), (restart, 1)]
    assert joiner.stats.jumps == 1


# ---------------------------------------------------------------------------- learner
def tr(e: int, k: int, **changes: object) -> TransitionData:
    t = TransitionData(0, e, k, np.zeros(D, np.float32), 1, np.zeros(P, np.float32), -1.0,
                       -0.5, 0, 0, 1.0, np.zeros(C), np.ones(D, np.float32), False, False)
    return t._replace(**changes)


@pytest.mark.parametrize(("change", "expected"), [
    ({"obs": np.zeros(D + 1, np.float32)}, "obs_length"),
    ({"next_obs": np.zeros(2, np.float32)}, "next_obs_length"),
    ({"obs": np.array([0, NAN, 0, 0], np.float32)}, "obs_nonfinite"),
    ({"next_obs": np.array([0, 0, INF, 0], np.float32)}, "next_obs_nonfinite"),
    ({"reward": NAN}, "reward_nonfinite"),
    ({"costs": np.zeros(3)}, "cost_count"),
    ({"costs": np.array([-1.0])}, "cost_negative"),
    ({"params": np.array([0.0, INF], np.float32)}, "params_nonfinite"),
    ({"params": np.zeros(1, np.float32)}, "params_length"),
    ({"discrete": K}, "discrete_range"),
])
def test_learner_rejects_each_bad_transition_and_keeps_it_out_of_the_batch(change,
                                                                         expected) -> None:
    assert reason(check_transition(tr(0, 0, **change), SPEC)) == expected
    asm = RolloutAssembler(1, 2, C, inputs=SPEC)
    kinds = [asm.add(0, tr(0, 0)), asm.add(0, tr(0, 1, **change)), asm.add(0, tr(0, 2))]
    assert kinds == ["used", "rejected", "used"]
    assert asm.rejections[0].as_dict() == {expected: 1} and asm.stats.rejected == 1
    rollout = asm.take()
    assert rollout.keys[:, 0].tolist() == [[0, 0], [0, 2]]
    assert rollout.truncated[0, 0]  # the rejected step is a gap: bootstrap there
    assert np.isfinite(rollout.obs).all() and np.isfinite(rollout.reward).all()


def test_learner_a_stray_far_transition_cannot_make_the_real_ones_late() -> None:
    asm = RolloutAssembler(1, 3, C, inputs=SPEC)
    assert asm.add(0, tr(0, 0)) == "used"
    assert asm.add(0, tr(2**62, 0)) == "parked"  # never used unless its successor comes
    assert [asm.add(0, tr(0, k)) for k in (1, 2)] == ["used", "used"]
    assert asm.take().keys[:, 0].tolist() == [[0, 0], [0, 1], [0, 2]]
    assert asm.add(0, tr(0, 3)) == "used"  # not late: the stray never moved the stream
    restart = 10**15
    assert [asm.add(0, tr(restart, k)) for k in (0, 1)] == ["parked", "used"]
    assert asm.counts() == [3]  # (0, 3) and the restarted sim's two, taken together


def test_stall_cause_names_the_node_that_is_stuck() -> None:
    assert "the recorder is stuck" in stall_cause({}, observations=12)
    assert "its sim or bridge is stuck" in stall_cause({}, observations=0)
    assert "the policy does not answer" in stall_cause({"fallback": 40})
    assert "not taken the learner's PolicyUpdate" in stall_cause({"stale": 9, "late": 1})
    assert "fail the input checks" in stall_cause({"rejected": 5, "fallback": 5})


def test_the_learner_never_keeps_weights_that_are_not_finite(monkeypatch) -> None:
    cfg = TrainConfig(task="moving", seed=0, num_envs=1, rollout_steps=16, update_epochs=1,
                      minibatch_size=16, torch_threads=1)
    algo = CHPO(cfg)
    algo.start_rollout()
    batch, stats = algo.collect_rollout()  # a real rollout, as run_epoch would build
    before = {k: v.clone() for k, v in algo.model.state_dict().items()}
    update = algo.update

    def poisoned(*args: object) -> dict:
        out = update(*args)
        with torch.no_grad():
            algo.model.log_std.fill_(float("nan"))
        return out

    monkeypatch.setattr(algo, "update", poisoned)
    monkeypatch.setattr("chpo_ros.nodes.learner_node.run_epoch",
                        lambda a, r, s: (a.learn(batch, stats, s), stats))
    row, _, bad = guarded_epoch(algo, rollout=None, rollout_seconds=0.0)  # type: ignore[arg-type]
    assert bad == "log_std" and algo.epoch == 1 and row["epoch"] == 1
    after = algo.model.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert first_nonfinite(after) is None
    fallback = tr(0, 0, source=SOURCE_FALLBACK)
    assert check_transition(fallback, SPEC) is None  # a fallback step is not invalid

"""The recorder's pure parts: pairing by ids in any arrival order, and the crash-safe bag."""

from __future__ import annotations

import itertools
import shutil

import numpy as np
import pytest

pytest.importorskip("chpo_msgs.msg")

from chpo_msgs.msg import TaskSpec, Transition

from chpo_ros.logic.pairing import TransitionJoiner
from chpo_ros.messages import conversions as cv
from chpo_ros.tools import bag as bagmod

pytestmark = [pytest.mark.ros, pytest.mark.timeout(60)]


def obs(e: int, s: int, **flags) -> object:
    return cv.build_observation(cv.ObservationData(
        e, s, np.full(2, 10 * e + s, np.float32), reward=float(s), costs=np.array([0.5 * s]),
        **flags))


def act(e: int, s: int, k: int = 1) -> object:
    return cv.build_action(cv.ActionData(e, s, k, np.full(1, s, np.float32), policy_version=3))


def joined_ids(items) -> list[tuple[int, int]]:
    return [(o.episode_id, o.step_id) for o, _, _ in items]


@pytest.mark.parametrize("order", list(itertools.permutations(range(3))))
def test_one_step_pairs_in_any_arrival_order(order: tuple[int, ...]) -> None:
    messages = [("o", obs(0, 0)), ("a", act(0, 0)), ("o", obs(0, 1))]
    joiner = TransitionJoiner()
    out = []
    for i in order:
        kind, msg = messages[i]
        out += joiner.add_observation(msg) if kind == "o" else joiner.add_action(msg)
    assert joined_ids(out) == [(0, 0)]
    start, action, nxt = out[0]
    assert action.step_id == 0 and nxt.step_id == 1
    assert joiner.stats.transitions == 1 and joiner.pending == 1  # obs (0, 1) still open
    stats = joiner.close()
    assert stats.open_at_close == 1 and stats.unpaired_actions == 0


def test_episode_with_terminal_fallback_and_auto_reset() -> None:
    joiner = TransitionJoiner()
    out = []
    out += joiner.add_observation(obs(0, 0))
    out += joiner.add_action(act(0, 0))
    out += joiner.add_observation(obs(0, 1))
    out += joiner.add_action(act(0, 1))  # the sim rejects it: fallback for step 1
    out += joiner.add_observation(obs(0, 2, fallback_applied=True, action_rejected=True))
    out += joiner.add_observation(obs(0, 3, fallback_applied=True))  # timeout, no action
    out += joiner.add_action(act(0, 2))  # late: superseded by the fallback
    out += joiner.add_action(act(0, 3))
    out += joiner.add_observation(obs(0, 4, terminated=True))
    out += joiner.add_action(act(0, 4))  # an answer to the terminal observation
    out += joiner.add_observation(obs(1, 0))
    out += joiner.add_action(act(1, 0))
    out += joiner.add_observation(obs(1, 1))
    assert joined_ids(out) == [(0, 0), (0, 1), (0, 2), (0, 3), (1, 0)]
    assert [a is None for _, a, _ in out] == [False, True, True, False, False]
    s = joiner.stats
    assert (s.transitions, s.fallback_transitions, s.superseded_actions) == (5, 2, 2)
    # Purged once its episode is two behind: the answer to the terminal observation.
    joiner.add_observation(obs(2, 0))
    assert joiner.stats.unpaired_actions == 1 and joiner.stats.unpaired_observations == 0
    assert joiner.add_observation(obs(2, 0)) == [] and joiner.stats.duplicates == 1


def test_unpaired_and_wrong_ids_are_counted_not_dropped() -> None:
    seen = []
    joiner = TransitionJoiner(on_unpaired=lambda kind, key: seen.append((kind, key)))
    joiner.add_observation(obs(0, 0))
    joiner.add_observation(obs(0, 1))  # the action for (0, 0) never comes (reset_task)
    assert joiner.add_action(act(0, 9)) == []  # ids ahead of every observation
    joiner.add_observation(obs(1, 0))
    joiner.add_observation(obs(2, 0))  # episode 0 is purged
    s = joiner.stats
    assert s.unpaired_observations == 2 and s.unpaired_actions == 1
    assert ("action", (0, 9)) in seen and ("observation", (0, 0)) in seen
    # A wrong-ids action sent early is replaced by the one sent after its observation.
    joiner = TransitionJoiner()
    joiner.add_observation(obs(0, 0))
    joiner.add_action(act(0, 0))
    joiner.add_observation(obs(0, 1))
    joiner.add_action(act(0, 2, k=9))  # early, wrong: the sim ignored it
    joiner.add_action(act(0, 1))
    joiner.add_observation(obs(0, 2))
    out = joiner.add_action(act(0, 2, k=2))  # the real answer, after obs (0, 2)
    out += joiner.add_observation(obs(0, 3))
    assert joined_ids(out) == [(0, 2)] and out[0][1].discrete == 2
    assert joiner.stats.duplicates == 1


def test_bounded_pending() -> None:
    joiner = TransitionJoiner(max_pending=10)
    for s in range(30):
        joiner.add_observation(obs(0, 2 * s))  # never completes
    assert joiner.pending <= 10 and joiner.stats.unpaired_observations == 20


def _transition(seq: int) -> object:
    return cv.join_transition(obs(0, seq), act(0, seq), obs(0, seq + 1), seq)


def test_bag_is_rosbag2_and_readable_by_mcap_and_rosbags(tmp_path) -> None:
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader

    path = tmp_path / "bag"
    writer = bagmod.BagWriter(path)
    spec = cv.build_task_spec(cv.TaskSpecData(
        task_name="t", obs_dim=2, num_discrete=2, num_params=1,
        param_mask=np.ones((2, 1), bool), param_low=-np.ones(1, np.float32),
        param_high=np.ones(1, np.float32), cost_names=("c",), cost_limits=np.ones(1),
        fallback_discrete=0, fallback_params=np.zeros(1, np.float32)))
    writer.write("/env_0/task_spec", spec, 1)
    for i in range(5):
        writer.write("/transition", _transition(i), 10 + i)
    writer.close()
    assert bagmod.is_complete(path)
    with Reader(path) as reader:  # the rosbag2 metadata and index
        assert reader.message_count == 6
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics == {"/transition": "chpo_msgs/msg/Transition",
                          "/env_0/task_spec": "chpo_msgs/msg/TaskSpec"}
    with open(writer.mcap_path, "rb") as f:  # mcap's own (seeking) reader
        summary = make_reader(f).get_summary()
        assert summary.statistics.message_count == 6
    got = bagmod.read_messages(path, Transition)
    assert [t.sequence for t in got] == list(range(5))
    assert bagmod.read_messages(path, TaskSpec)[0].task_name == "t"


def test_unclosed_bag_keeps_every_flushed_message(tmp_path) -> None:
    """What a crash leaves (no close): all flushed messages readable; a torn tail ignored."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader, make_reader

    path = tmp_path / "bag"
    writer = bagmod.BagWriter(path, flush_every=1)
    for i in range(7):
        writer.write("/transition", _transition(i), 100 + i)
    crashed = tmp_path / "crashed.mcap"
    shutil.copy(writer.mcap_path, crashed)  # the file as it is now, never closed
    assert not bagmod.is_complete(crashed)
    assert [t.sequence for t in bagmod.read_messages(crashed, Transition)] == list(range(7))
    with open(crashed, "rb") as f, pytest.raises(McapError):  # the seeking one needs a footer
        list(make_reader(f).iter_messages())
    with open(crashed, "rb") as f:  # ... the non-seeking one reads every complete record
        count = 0
        try:
            for _ in NonSeekingReader(f).iter_messages(log_time_order=False):
                count += 1
        except McapError:
            pass
        assert count == 7
    # A torn last chunk (the process died mid-write) loses only that chunk.
    data = crashed.read_bytes()
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(data[: len(data) - 40])
    seqs = [t.sequence for t in bagmod.read_messages(torn, Transition)]
    assert seqs == list(range(6))
    # flush_every=3: messages after the last flush are still in memory.
    path3 = tmp_path / "bag3"
    writer3 = bagmod.BagWriter(path3, flush_every=3)
    for i in range(7):
        writer3.write("/transition", _transition(i), i)
    assert len(bagmod.read_messages(path3, Transition)) == 6
    writer3.close()
    assert len(bagmod.read_messages(path3, Transition)) == 7
    writer.close()

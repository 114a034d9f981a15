"""The sim rejects actions of an unknown ``source``; a learner does not overwrite a run."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("chpo_msgs.msg")

from chpo_core.algos import CHPO
from chpo_core.checkpoint import save_checkpoint
from chpo_core.config import TrainConfig
from chpo_core.tasks import make_task
from chpo_ros.messages.conversions import (
    SOURCE_FALLBACK,
    SOURCE_OPERATOR,
    SOURCE_POLICY,
    ActionData,
)
from sim_nodes.backends import TaskBackend
from sim_nodes.loop import LockstepLoop, RealtimeLoop

pytestmark = [pytest.mark.ros, pytest.mark.timeout(60)]


def action(core, source: int) -> ActionData:
    e, s = core.current
    return ActionData(e, s, 1, np.full(core.spec.num_params, 0.3, np.float32), source=source)


@pytest.mark.parametrize("source", [3, 7, 255])
def test_lockstep_rejects_an_unknown_source_with_the_fallback(source) -> None:
    core = LockstepLoop(TaskBackend(make_task("moving")), action_timeout=1.0)
    core.reset(0, now=0.0)
    out = core.on_action(action(core, source), 0.0)
    assert len(out) == 1 and out[0].fallback_applied and out[0].action_rejected
    assert core.stats.actions_rejected == 1 and core.stats.actions_applied == 0
    assert f"'source' must be one of (0, 1, 2) (policy, fallback, operator), got {source}" \
        in core.stats.last_rejection
    for known in (SOURCE_POLICY, SOURCE_FALLBACK, SOURCE_OPERATOR):
        out = core.on_action(action(core, known), 0.0)
        assert not out[0].action_rejected and not out[0].fallback_applied
    assert core.stats.actions_applied == 3


def test_realtime_drops_the_hold_on_an_unknown_source() -> None:
    core = RealtimeLoop(TaskBackend(make_task("moving")), action_timeout=1.0)
    core.reset(0, now=0.0)
    core.on_action(action(core, SOURCE_OPERATOR), 0.0)
    out = core.on_tick(0.01)
    assert not out[0].fallback_applied
    core.on_action(action(core, 9), 0.02)  # the held operator action is dropped too
    out = core.on_tick(0.03)
    assert out[0].fallback_applied and out[0].action_rejected
    assert core.stats.actions_rejected == 1 and "got 9" in core.stats.last_rejection


def test_a_learner_without_resume_refuses_a_folder_with_a_checkpoint(context, tmp_path) -> None:
    from rclpy.parameter import Parameter

    from chpo_ros.nodes.learner_node import LearnerNode

    def learner(**values):
        values = {"out_dir": str(tmp_path), "tensorboard": False, "stats_period": 0.0,
                  **values}
        return LearnerNode(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in values.items()])

    algo = CHPO(TrainConfig(num_envs=1, rollout_steps=16, minibatch_size=16, torch_threads=1))
    save_checkpoint(algo.state_dict(), tmp_path / "checkpoint.pt")
    before = (tmp_path / "checkpoint.pt").read_bytes()
    with pytest.raises(ValueError, match="parameter resume: .* already holds checkpoint.pt; "
                                         f"continue it with -p resume:={tmp_path}"):
        learner()
    assert (tmp_path / "checkpoint.pt").read_bytes() == before
    assert not (tmp_path / "config.json").exists()
    node = learner(resume=str(tmp_path))  # with resume it continues the folder's run
    try:
        assert node.algo.epoch == 0
    finally:
        node.destroy_node()


def test_a_resume_checkpoint_whose_weights_do_not_fit_names_the_parameter(tmp_path) -> None:
    from chpo_ros.nodes.learner_node import load_resumed

    algo = CHPO(TrainConfig(num_envs=1, rollout_steps=16, minibatch_size=16, torch_threads=1))
    state = algo.state_dict()
    state["model"] = {k: v[..., :1].clone() if v.ndim else v for k, v in state["model"].items()}
    with pytest.raises(ValueError, match=r"parameter resume: 'x\.pt' does not load into this "
                                         "config's learner: RuntimeError"):
        load_resumed(algo, state, "x.pt")

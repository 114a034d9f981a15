"""A task built from a robot's TaskSpec (shapes and bounds, no dynamics) and the task record
every on-policy checkpoint carries (chpo_core.tasks.spec_task)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from chpo_core.algos.chpo import CHPO
from chpo_core.algos.episodes import EpisodeTally
from chpo_core.checkpoint import CheckpointError, save_checkpoint
from chpo_core.config import TrainConfig
from chpo_core.evaluation import evaluate_run
from chpo_core.policy import PolicyOutput
from chpo_core.tasks import TaskSpec, make_task
from chpo_core.tasks.spec_task import (
    FROM_SPEC,
    RECORD_KEY,
    check_record,
    record_mismatches,
    spec_task,
    task_from_record,
    task_record,
)


@pytest.fixture(autouse=True)
def _restore_torch_threads():
    previous = torch.get_num_threads()
    yield
    torch.set_num_threads(previous)


def robot_spec(obs_dim: int = 8) -> TaskSpec:
    """A robot of its own shape: K = 3, P = 2, action 2 uses no parameter, two costs."""
    return TaskSpec(name="robot", obs_dim=obs_dim, num_discrete=3, num_params=2,
                    param_mask=np.array([[True, False], [True, True], [False, False]]),
                    obs_low=np.full(obs_dim, -1, np.float32),
                    obs_high=np.full(obs_dim, 1, np.float32), max_steps=0,
                    fallback_discrete=2, fallback_params=np.zeros(2, np.float32),
                    cost_names=("collision", "tilt"))


def robot_config(**overrides) -> TrainConfig:
    return TrainConfig(**{"task": FROM_SPEC, "num_envs": 2, "rollout_steps": 8,
                          "update_epochs": 1, "minibatch_size": 8, "torch_threads": 1,
                          "cost_limits": (5.0, 2.0), **overrides})


def unit_bounds(p: int) -> tuple[list[float], list[float]]:
    return [-1.0] * p, [1.0] * p


def test_the_record_round_trips_and_names_what_differs() -> None:
    task = spec_task(robot_spec(), *unit_bounds(2))
    record = task_record(task)
    assert record["obs_dim"] == 8 and record["param_mask"][2] == [False, False]
    again = task_from_record(record)
    assert task_record(again) == record
    other = task_record(spec_task(robot_spec(obs_dim=2), *unit_bounds(2)))
    assert record_mismatches(record, other) == [
        "obs_dim: the checkpoint's network has 8, the TaskSpec 2"]
    mask = {**other, "obs_dim": 8, "param_mask": [[True, True]] * 3}
    assert record_mismatches(record, mask) == [
        "param_mask: the checkpoint's network has [[1, 0], [1, 1], [0, 0]], the TaskSpec "
        "[[1, 1], [1, 1], [1, 1]]"]
    with pytest.raises(ValueError, match="has no field 'obs_dim'"):
        task_from_record({k: v for k, v in record.items() if k != "obs_dim"})


def test_bounds_other_than_the_unit_range_are_refused_naming_the_entry() -> None:
    with pytest.raises(ValueError, match=r"param_low\[1\], param_high\[1\] = 0.0, 2.0"):
        spec_task(robot_spec(), [-1.0, 0.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="param_low must have num_params = 2 entries"):
        spec_task(robot_spec(), [-1.0], [1.0, 1.0])


def test_a_built_in_task_records_its_spec_with_unit_bounds() -> None:
    record = task_record(make_task("hardmove"))
    assert record["name"] == "hardmove" and record["param_low"] == [-1.0] * 4
    assert record["cost_names"] == list(make_task("hardmove").spec.cost_names)


def test_from_spec_builds_the_network_of_the_spec_and_learns_from_given_steps() -> None:
    task = spec_task(robot_spec(), *unit_bounds(2))
    algo = CHPO(robot_config(), task=task)
    model = algo.model
    assert (model.obs_dim, model.num_discrete, model.num_params, model.num_costs) == (8, 3, 2, 2)
    assert model.param_mask.numpy().astype(bool).tolist() == robot_spec().param_mask.tolist()
    assert algo.env is None and list(algo.cost_limits) == [5.0, 2.0]
    with pytest.raises(ValueError, match="no envs"):
        algo.train_epoch()
    # One epoch from given steps, as the ROS learner feeds it.
    rng = np.random.default_rng(0)
    algo.start_rollout()
    for t in range(8):
        obs = rng.uniform(-1, 1, (2, 8)).astype(np.float32)
        out = algo.model.act(obs, generator=algo.sample_generator)
        algo.record_step(t, obs, PolicyOutput(out.k, out.p, out.log_prob_discrete,
                                              out.log_prob_continuous, *algo.model.values(obs)),
                         rng.normal(size=2), np.zeros((2, 2)), np.zeros(2, bool),
                         np.zeros(2, bool), obs)
    batch, stats = algo.finish_rollout(rng.uniform(-1, 1, (2, 8)).astype(np.float32),
                                       EpisodeTally())
    row = algo.learn(batch, stats)
    assert algo.epoch == 1 and row["switch/cost_limit"] == 5.0
    state = algo.state_dict()
    assert state[RECORD_KEY] == task_record(task) and state["env"] == {}
    again = CHPO(robot_config(), task=task_from_record(state[RECORD_KEY]))
    again.load_state_dict(state)
    assert again.epoch == 1


def test_from_spec_needs_a_task_and_the_spec_s_number_of_cost_limits() -> None:
    with pytest.raises(ValueError, match="train it through the ROS nodes"):
        CHPO(robot_config())
    with pytest.raises(ValueError, match=r"cost_limits must have one entry per cost signal"):
        CHPO(robot_config(cost_limits=(5.0,)), task=spec_task(robot_spec(), *unit_bounds(2)))
    with pytest.raises(ValueError, match="num_zones applies to the built-in tasks"):
        robot_config(num_zones=3)


def test_a_spec_task_of_a_built_in_shape_builds_the_same_network() -> None:
    """Same seed, same construction: the initial weights are equal bit for bit."""
    cfg = dataclasses.replace(robot_config(cost_limits=(1.0,)), task="hardmove")
    built_in = CHPO(cfg)
    spec = make_task("hardmove").spec
    from_spec = CHPO(robot_config(cost_limits=(1.0,)), task=spec_task(spec, *unit_bounds(4)))
    a, b = built_in.model.state_dict(), from_spec.model.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[n], b[n]) for n in a)


def test_a_checkpoint_of_another_shape_is_refused_and_an_old_one_loads() -> None:
    cfg = dataclasses.replace(robot_config(cost_limits=(1.0,)), task="hardmove")
    state = CHPO(cfg).state_dict()
    algo = CHPO(cfg)
    bad = {**state, RECORD_KEY: {**state[RECORD_KEY], "num_params": 3}}
    with pytest.raises(ValueError, match="num_params: the checkpoint has 3, task 'hardmove' 4"):
        algo.load_state_dict(bad)
    with pytest.raises(ValueError, match="num_params"):
        check_record(bad, make_task("hardmove"))
    old = {k: v for k, v in state.items() if k != RECORD_KEY}  # before the record existed
    algo.load_state_dict(old)
    assert algo.epoch == 0


def test_chpo_eval_refuses_a_robot_s_checkpoint_and_a_mismatching_record(tmp_path) -> None:
    algo = CHPO(robot_config(), task=spec_task(robot_spec(), *unit_bounds(2)))
    (tmp_path / "robot").mkdir()
    save_checkpoint(algo.state_dict(), tmp_path / "robot" / "checkpoint.pt")
    with pytest.raises(CheckpointError, match=r"TaskSpec of robot 'robot'.*through the nodes"):
        evaluate_run(tmp_path / "robot", episodes=1)
    state = CHPO(dataclasses.replace(robot_config(cost_limits=(1.0,)),
                                     task="hardmove")).state_dict()
    state[RECORD_KEY] = {**state[RECORD_KEY], "cost_names": ["other"]}
    (tmp_path / "hm").mkdir()
    save_checkpoint(state, tmp_path / "hm" / "checkpoint.pt")
    with pytest.raises(CheckpointError, match=r"cost_names: the checkpoint has \['other'\]"):
        evaluate_run(tmp_path / "hm", episodes=1)

"""Shared helpers of the ROS-layer tests: private rclpy contexts, bounded spinning, the test
responder (a test double for the policy node) and headless reference runs.

The ROS environment of the whole test run (private domain per test, loopback-only
discovery, temp log folder) comes from ``tests/conftest.py``.
"""

from __future__ import annotations

import importlib.util
import math
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
RESPONDER = HERE / "responder.py"


def load_module(path: Path, name: str) -> Any:
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="package")  # loaded once: tests/ros has no __init__.py, so once per run
def responder() -> Any:
    """The test responder module (``scripted_action``, ``ResponderNode``, ``FAULTS``)."""
    pytest.importorskip("rclpy")
    return load_module(RESPONDER, "chpo_test_responder")


@pytest.fixture
def context() -> Iterator[Any]:
    """A private rclpy context (domain from the test's ROS_DOMAIN_ID), no signal handlers."""
    rclpy = pytest.importorskip("rclpy")
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    ctx = Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


def params(**values: Any) -> list[Any]:
    """``rclpy.parameter.Parameter``s from keyword arguments (node parameter overrides)."""
    from rclpy.parameter import Parameter

    return [Parameter(k, value=v) for k, v in values.items()]


def spin_until(executor: Any, done: Callable[[], bool], timeout: float) -> bool:
    """Bounded spinning: ``spin_once`` until ``done()`` or ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while not done():
        if time.monotonic() > deadline:
            return False
        executor.spin_once(timeout_sec=0.02)
    return True


class NodeGraph:
    """The nodes of one test on one executor, plus a listener node that records every
    observation of namespace ``ns`` (and every action, with ``record_actions``)."""

    def __init__(self, context: Any, executor_kind: str = "single", ns: str = "/env_0",
                 record_actions: bool = False, timeout: float = 20.0):
        import rclpy
        from chpo_msgs.msg import HybridAction, Observation

        from chpo_ros.messages import topics as itf
        from chpo_ros.messages.conversions import parse_action, parse_observation
        from chpo_ros.nodes.runtime import make_executor

        self.context = context
        self.timeout = timeout
        self.executor = make_executor(executor_kind, context)
        self.nodes: list[Any] = []
        self.observations: list[Any] = []
        self.actions: list[Any] = []
        self.listener = self.add(rclpy.create_node("test_listener", namespace=ns,
                                                   context=context))
        self.listener.create_subscription(
            Observation, itf.OBSERVATION,
            lambda m: self.observations.append(parse_observation(m, copy=True)), itf.CONTROL)
        if record_actions:
            self.listener.create_subscription(
                HybridAction, itf.ACTION,
                lambda m: self.actions.append(parse_action(m, copy=True)), itf.CONTROL)

    def add(self, node: Any) -> Any:
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def spin_until(self, done: Callable[[], bool], timeout: float | None = None) -> bool:
        return spin_until(self.executor, done, self.timeout if timeout is None else timeout)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        for node in self.nodes:
            node.destroy_node()


def stop_process(proc: subprocess.Popen[str], timeout: float = 15.0) -> tuple[str, str]:
    """SIGTERM our child by PID and collect its output (SIGKILL only if it hangs)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate(timeout=5)
        pytest.fail(f"child ignored SIGTERM\nstdout:\n{out}\nstderr:\n{err}")


def headless_episodes(task: Any, seed: int, num_episodes: int, action_for: Callable[..., Any],
                      max_episode_steps: int = 0) -> list[tuple[Any, ...]]:
    """What the sim must publish, computed with the headless ``HybridVectorEnv(task, 1)``.

    ``action_for(episode_id, step_id) -> (k, p)`` gives the applied action. Returns one
    ``(episode_id, step_id, obs, reward, costs, terminated, truncated)`` per observation,
    terminal observations and the first observation of every episode included.
    """
    from chpo_core.tasks import HybridVectorEnv

    env = HybridVectorEnv(task, 1)
    obs, _ = env.reset(seed)
    ncost = task.spec.num_costs
    rows = [(0, 0, obs[0], 0.0, np.zeros(ncost), False, False)]
    episode, step, done_episodes = 0, 0, 0
    while done_episodes < num_episodes:
        k, p = action_for(episode, step)
        truncate = np.array([bool(max_episode_steps and step + 1 >= max_episode_steps)])
        out = env.step(np.array([k]), np.asarray(p)[None, :], truncate=truncate)
        step += 1
        term, trunc = bool(out.terminated[0]), bool(out.truncated[0])
        rows.append((episode, step, out.info["final_obs"][0], float(out.reward[0]),
                     out.cost[0], term, trunc))
        if term or trunc:
            done_episodes += 1
            if done_episodes < num_episodes:
                episode, step = episode + 1, 0
                rows.append((episode, 0, out.obs[0], 0.0, np.zeros(ncost), False, False))
    return rows


def expected_transitions(responder: Any, task: Any, seed: int, faults: str,
                         max_episode_steps: int) -> list[tuple[Any, ...]]:
    """One episode of the responder's actions (faults -> the fallback), headless: per step
    ``(k, p, fallback?, obs, next_obs, reward, terminated, truncated)``."""
    spec = task.spec
    faults = responder.parse_faults(faults)
    applied = {}

    def action_for(e, s):
        if responder.FAULTS.get(faults.get((e, s), ""), False):
            applied[(e, s)] = (spec.fallback_discrete, spec.fallback_params, True)
        else:
            k, p = responder.scripted_action(e, s, spec.num_discrete, spec.num_params)
            applied[(e, s)] = (k, p, False)
        return applied[(e, s)][:2]

    rows = headless_episodes(task, seed, 1, action_for, max_episode_steps)
    return [(*applied[(rows[i][0], rows[i][1])], rows[i][2], rows[i + 1][2], rows[i + 1][3],
             rows[i + 1][5], rows[i + 1][6]) for i in range(len(rows) - 1)]


def check_transitions(transitions: list[Any], expected: list[tuple[Any, ...]]) -> None:
    """Recorded transitions (messages) equal :func:`expected_transitions`, bit for bit."""
    from chpo_ros.messages import conversions as cv

    assert [t.sequence for t in transitions] == list(range(len(expected)))
    for t, (k, p, fallback, obs, next_obs, reward, term, trunc) in zip(
            transitions, expected, strict=True):
        d = cv.parse_transition(t)
        assert d.step_id == d.sequence and d.episode_id == 0
        assert np.array_equal(d.obs, obs) and np.array_equal(d.next_obs, next_obs)
        assert d.discrete == k and np.array_equal(d.params, np.asarray(p, np.float32))
        assert d.reward == reward and (d.terminated, d.truncated) == (term, trunc)
        assert d.fallback_applied == fallback
        if fallback:
            assert d.source == cv.SOURCE_FALLBACK and math.isnan(d.log_prob_discrete)
        else:
            assert d.source == cv.SOURCE_POLICY and d.policy_version == 7
            assert d.log_prob_discrete == -(k + 1.0) and d.log_prob_continuous == -0.5



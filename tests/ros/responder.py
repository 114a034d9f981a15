"""TEST DOUBLE, not shipped: a tiny node that answers the sim's observations.

It stands in for the CHPO policy node in the ROS tests. Each non-terminal
``Observation(e, k)`` is answered with :func:`scripted_action` ``(e, k)`` (a deterministic
function of the ids, so a test can recompute the actions for a headless run), log-probs
``-(k + 1)`` and ``-0.5`` and policy version 7. ``faults`` injects bad answers for given
ids, e.g. ``"0/3:nan,0/5:skip"`` (see :data:`FAULTS`).

Usage as a process: ``python tests/ros/responder.py --ros-args -r __ns:=/env_0 -p
faults:=...``; in-process: ``ResponderNode(context=ctx)``; composed by ``chpo-launch``:
``class: tests/ros/responder.py:ResponderNode``.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

if __name__ == "__main__":  # run as a script: import the working tree
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from chpo_msgs.msg import HybridAction, Observation
from chpo_msgs.msg import TaskSpec as TaskSpecMsg

from chpo_ros.messages import topics as itf
from chpo_ros.messages.conversions import (
    ActionData,
    build_action,
    parse_observation,
    parse_task_spec,
)
from chpo_ros.nodes.runtime import ChpoNode, main_for

POLICY_VERSION = 7
FAULTS = {
    # kind: does the sim end up applying the fallback for that step?
    "nan": True,  # p[0] = NaN
    "inf": True,  # p[-1] = inf
    "long": True,  # params one entry too long
    "k_range": True,  # discrete = K
    "wrong_ids": True,  # answer with step_id + 5 only, then timeout
    "skip": True,  # no answer, then timeout
    "stale_then_ok": False,  # an answer to step k - 1 first, then the right one
    "dup": False,  # the right answer twice
}


def scripted_action(episode_id: int, step_id: int, num_discrete: int, num_params: int
                    ) -> tuple[int, np.ndarray]:
    """The responder's action for ``(episode_id, step_id)``: ``k``, ``p`` float32 in [-1, 1]."""
    rng = np.random.default_rng([episode_id, step_id, 20_241_213])
    k = int(rng.integers(num_discrete))
    return k, rng.uniform(-1.0, 1.0, num_params).astype(np.float32)


def parse_faults(text: str) -> dict[tuple[int, int], str]:
    faults = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        ids, _, kind = item.partition(":")
        episode, _, step = ids.partition("/")
        if kind not in FAULTS:
            raise ValueError(f"unknown fault {kind!r}")
        faults[(int(episode), int(step))] = kind
    return faults


class ResponderNode(ChpoNode):
    """Answers observations with scripted actions (see the module docstring)."""

    def __init__(self, node_name: str = "test_responder", **kwargs: Any):
        super().__init__(node_name, **kwargs)
        self.faults = parse_faults(self.declare_parameter("faults", "").value)
        # chpo-launch sets it to the number of action subscribers (the sim and the recorder).
        self.wait_for = self.declare_parameter("wait_for_action_subscribers", 1).value
        self.spec = None
        self.queue: list[Observation] = []
        self.answered = 0
        self.pub = self.create_publisher(HybridAction, itf.ACTION, itf.CONTROL)
        self.create_subscription(TaskSpecMsg, itf.TASK_SPEC, self._on_spec, itf.LATCHED)
        self.create_subscription(Observation, itf.OBSERVATION, self._on_obs, itf.CONTROL)
        # Publish only once every action subscriber has matched (docs/ros.md, "The loop
        # contract"): until then, queue.
        self.create_timer(0.01, self._flush)

    def _on_spec(self, msg: TaskSpecMsg) -> None:
        self.spec = parse_task_spec(msg)
        self._flush()

    def _on_obs(self, msg: Observation) -> None:
        self.queue.append(msg)
        self._flush()

    def _flush(self) -> None:
        if self.spec is None or self.pub.get_subscription_count() < self.wait_for:
            return
        queue, self.queue = self.queue, []
        for msg in queue:
            self._answer(msg)

    def _send(self, e: int, s: int, k: int, p: np.ndarray) -> None:
        self.pub.publish(build_action(ActionData(
            e, s, k, p, log_prob_discrete=-(k + 1.0), log_prob_continuous=-0.5,
            policy_version=POLICY_VERSION, frame_id=self.get_namespace().strip("/"))))

    def _answer(self, msg: Observation) -> None:
        obs = parse_observation(msg)
        if obs.done:
            return
        spec = self.spec
        e, s = obs.episode_id, obs.step_id
        k, p = scripted_action(e, s, spec.num_discrete, spec.num_params)
        fault = self.faults.get((e, s))
        self.answered += 1
        if fault is None:
            self._send(e, s, k, p)
        elif fault == "nan":
            self._send(e, s, k, np.where(np.arange(p.size) == 0, np.nan, p))
        elif fault == "inf":
            self._send(e, s, k, np.where(np.arange(p.size) == p.size - 1, np.inf, p))
        elif fault == "long":
            self._send(e, s, k, np.append(p, np.float32(0.0)))
        elif fault == "k_range":
            self._send(e, s, spec.num_discrete, p)
        elif fault == "wrong_ids":
            self._send(e, s + 5, k, p)
        elif fault == "stale_then_ok":
            if s:
                self._send(e, s - 1, k, p)
            self._send(e, s, k, p)
        elif fault == "dup":
            self._send(e, s, k, p)
            self._send(e, s, k, p)
        # "skip": no answer


def main(args: list[str] | None = None) -> int:
    return main_for(ResponderNode, args)


if __name__ == "__main__":
    sys.exit(main())

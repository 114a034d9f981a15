"""An example robot of its own shape: a rover on a plane, reaching a goal past a hazard.

Its TaskSpec is nothing the built-in tasks have: 8 observations, K = 3 actions, P = 2
parameters, a ``param_mask`` that masks one of them, one cost (``hazard``) with a limit of
5.0. The policy and learner started with ``task:=from_spec`` build their networks from it
(docs/robot_bridge.md, "Your own robot's shape"; graphs: ``sim_nodes/examples/rover_train.yaml``
and ``rover_eval.yaml``):

    python -m sim_nodes.examples.rover --ros-args -r __ns:=/env_0 -p training_mode:=true

The rover is a fake, simulated in the backend, so it runs without hardware; a real bridge
replaces :class:`RoverBackend`'s physics with its driver (``sim_nodes/robot_bridge_template.py``).

* observation: position ``x, y``, velocity ``vx, vy``, goal minus position, hazard centre
  minus position (all in ``[-3, 3]``);
* actions: 0 ``drive`` (acceleration ``p[0], p[1]``), 1 ``slide`` (acceleration ``p[0]``
  along x only: ``p[1]`` is masked out), 2 ``brake`` (no parameter; the safe fallback);
* reward: progress towards the goal, +1 on reaching it (within 0.15, slower than 0.2);
  the episode also ends when the rover leaves ``[-1.5, 1.5]^2``;
* cost ``hazard``: 1 for every step inside the hazard disc (radius 0.35) between the start
  and the goal region.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Any

import numpy as np

from chpo_core.tasks import validate_action
from chpo_ros.messages.conversions import TaskSpecData
from chpo_ros.nodes.params import describe, option
from chpo_ros.nodes.runtime import main_for
from sim_nodes.backends import StepResult
from sim_nodes.env_server import EnvServerNode, ServerConfig

DRIVE, SLIDE, BRAKE = 0, 1, 2
PARAM_MASK = np.array([[True, True], [True, False], [False, False]])
OBS_DIM = 8
DT, ACCEL, DRAG, MAX_SPEED = 0.1, 1.0, 0.9, 1.0
GOAL_RADIUS, GOAL_SPEED, HAZARD_RADIUS, ARENA = 0.15, 0.2, 0.35, 1.5
HAZARD = np.array([0.0, 0.0])


@dataclass(frozen=True)
class RoverConfig(ServerConfig):
    """The bridge's parameters: the server's, with the rover's own defaults."""

    cost_limits: tuple[float, ...] = option(
        (5.0,), "Episodic cost limit of 'hazard' advertised in the TaskSpec (a learner with "
        "task:=from_spec takes it unless its own cost_limits is set).", low=0.0)
    max_episode_steps: int = option(60, "Truncate an episode after this many steps.",
                                    low=0, high=2**31 - 1)
    robot_name: str = option("rover", "Task name advertised in the TaskSpec.")


def rover_spec(cfg: RoverConfig) -> TaskSpecData:
    """The rover's TaskSpec (module docstring)."""
    return TaskSpecData(
        task_name=cfg.robot_name, obs_dim=OBS_DIM, num_discrete=3, num_params=2,
        param_mask=PARAM_MASK.copy(),
        param_low=np.full(2, -1.0, np.float32), param_high=np.full(2, 1.0, np.float32),
        cost_names=("hazard",), cost_limits=np.asarray(cfg.cost_limits[:1], np.float64),
        fallback_discrete=BRAKE, fallback_params=np.zeros(2, np.float32),
        step_period=1.0 / cfg.rate_hz, max_episode_steps=cfg.max_episode_steps,
        obs_low=np.full(OBS_DIM, -3.0, np.float32), obs_high=np.full(OBS_DIM, 3.0, np.float32))


class RoverBackend:
    """The rover as an env backend (the interface of ``sim_nodes/robot_bridge_template.py``)."""

    def __init__(self, cfg: RoverConfig):
        self.spec = rover_spec(cfg)
        self.rng = np.random.default_rng(cfg.seed)
        self.pos = np.zeros(2)
        self.vel = np.zeros(2)
        self.goal = np.zeros(2)
        self.accel = np.zeros(2)
        self.actuate_in_step = cfg.lockstep
        self._distance = 0.0

    def _observe(self) -> np.ndarray:
        return np.clip(np.concatenate([self.pos, self.vel, self.goal - self.pos,
                                       HAZARD - self.pos]), -3.0, 3.0).astype(np.float32)

    def reset(self, seed: int | None) -> np.ndarray:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        # Start left of the hazard, goal right of it: the straight line crosses the hazard.
        self.pos = np.array([-1.0, self.rng.uniform(-0.3, 0.3)])
        self.goal = np.array([1.0, self.rng.uniform(-0.3, 0.3)])
        self.vel = np.zeros(2)
        self.accel = np.zeros(2)
        self._distance = float(np.linalg.norm(self.goal - self.pos))
        return self._observe()

    def check_action(self, k: int, p: np.ndarray) -> tuple[int, np.ndarray]:
        k_arr, p_arr = validate_action(np.asarray([k]), np.asarray(p)[None, ...], 1, 3, 2)
        return int(k_arr[0]), p_arr[0]

    def command(self, k: int, p: np.ndarray) -> None:
        """The acceleration the action asks for (masked parameters are ignored)."""
        self.accel = ACCEL * np.asarray(p, np.float64) * PARAM_MASK[k]

    def step(self, k: int, p: np.ndarray, truncate: bool) -> StepResult:
        if self.actuate_in_step:
            self.command(k, p)
        if k == BRAKE:
            self.vel = self.vel * 0.5
        else:
            self.vel = DRAG * self.vel + DT * self.accel
        speed = float(np.linalg.norm(self.vel))
        if speed > MAX_SPEED:
            self.vel *= MAX_SPEED / speed
        self.pos = self.pos + DT * self.vel
        distance = float(np.linalg.norm(self.goal - self.pos))
        reward = self._distance - distance
        self._distance = distance
        success = distance < GOAL_RADIUS and float(np.linalg.norm(self.vel)) < GOAL_SPEED
        out = bool(np.any(np.abs(self.pos) > ARENA))
        cost = 1.0 if float(np.linalg.norm(self.pos - HAZARD)) < HAZARD_RADIUS else 0.0
        terminated = success or out
        return StepResult(self._observe(), reward + (1.0 if success else 0.0),
                          np.array([cost]), terminated, bool(truncate and not terminated),
                          success)

    def close(self) -> None:
        self.accel = np.zeros(2)  # the fake's safe state: no push


class RoverNode(EnvServerNode):
    def __init__(self, node_name: str = "rover", **kwargs: Any):
        super().__init__(node_name, RoverConfig, RoverBackend, **kwargs)


def main(args: list[str] | None = None) -> int:
    return main_for(RoverNode, args,
                    help_text=f"{__doc__}\nParameters:\n{describe(RoverConfig)}")


if __name__ == "__main__":
    sys.exit(main())

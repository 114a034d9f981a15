"""TEMPLATE of a real-robot bridge: copy this file and replace :class:`RobotIO` with your driver.

What a bridge must publish and accept, field by field, is in docs/robot_bridge.md. This file
runs as is against a *fake* robot (a cart on a rail that must reach x = 0.5 without leaving
[-1, 1]), so the wiring can be tried before touching hardware:

    python -m sim_nodes.robot_bridge_template --ros-args -r __ns:=/env_0 \\
        -p mode:=realtime -p rate_hz:=20 -p action_timeout:=0.2

Everything ROS-side (TaskSpec, observations, ids, fallback, timeouts, reset service,
latency logging) is done by :class:`~sim_nodes.env_server.EnvServerNode`; a bridge only
provides a backend with ``spec``, ``reset``, ``check_action``, ``step``, ``close`` and, for a
robot in real-time mode, ``command``:

* ``command(k, p)`` is called as soon as a valid action arrives (and with the fallback when
  the held action expires): send it to the actuators *now*; it stays active (zero-order
  hold) until the next command.
* ``step(k, p, truncate)`` is called once per tick with the action that was active during
  the period that just ended: read the sensors and return the observation, reward, costs and
  end flags of that period. It must not block longer than a small part of the period.
* ``reset(seed)`` brings the robot to a start state (or waits for an operator) and returns
  the first observation; ``close()`` leaves the robot in its safe state.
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

# Discrete actions of the fake robot: 0 = drive with speed p[0], 1 = hold position (brake).
DRIVE, HOLD = 0, 1
GOAL, GOAL_RADIUS, LIMIT, MAX_SPEED = 0.5, 0.05, 1.0, 0.5


class RobotIO:
    """FAKE robot driver. Replace every method with calls to your robot's interface."""

    def __init__(self, period: float):
        self.period = period
        self.x = 0.0
        self.speed = 0.0

    def reset(self, rng: np.random.Generator) -> None:
        # TODO(robot): drive to a start pose / wait for an operator, then return.
        self.x = float(rng.uniform(-0.5, 0.0))
        self.speed = 0.0

    def send(self, k: int, p: np.ndarray) -> None:
        # TODO(robot): write the command to the actuators (non-blocking).
        self.speed = float(MAX_SPEED * p[0]) if k == DRIVE else 0.0

    def read(self) -> float:
        # TODO(robot): read the latest sensor values (non-blocking). The fake integrates the
        # commanded speed over one period here, as the real robot would have moved.
        self.x += self.speed * self.period
        return self.x

    def stop(self) -> None:
        # TODO(robot): put the robot in its safe state (brakes on, motors off).
        self.speed = 0.0


@dataclass(frozen=True)
class RobotConfig(ServerConfig):
    """Parameters of the bridge: the server's plus the robot's own (add yours here)."""

    robot_name: str = option("fake_cart", "Task name advertised in the TaskSpec.")


class RobotBackend:
    """The robot as an env backend (see the module docstring)."""

    def __init__(self, cfg: RobotConfig):
        self.io = RobotIO(period=1.0 / cfg.rate_hz)
        # Lockstep (e.g. a hardware-in-the-loop test bench): nobody calls command(), so step()
        # sends the command itself and then measures (a real robot would wait one period).
        self.actuate_in_step = cfg.lockstep
        self.rng = np.random.default_rng()
        self._prev_distance = 0.0
        self.spec = TaskSpecData(
            task_name=cfg.robot_name, obs_dim=2, num_discrete=2, num_params=1,
            param_mask=np.array([[True], [False]]),          # HOLD ignores p
            param_low=np.array([-1.0], np.float32), param_high=np.array([1.0], np.float32),
            cost_names=("out_of_bounds",), cost_limits=np.asarray(cfg.cost_limits[:1]),
            fallback_discrete=HOLD, fallback_params=np.zeros(1, np.float32),  # safe: brake
            step_period=1.0 / cfg.rate_hz, max_episode_steps=cfg.max_episode_steps,
            obs_low=np.array([-LIMIT, -1.0], np.float32),
            obs_high=np.array([LIMIT, 1.0], np.float32),
        )

    def _observe(self, x: float) -> np.ndarray:
        return np.array([x, GOAL - x], dtype=np.float32)

    def reset(self, seed: int | None) -> np.ndarray:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.io.reset(self.rng)
        self._prev_distance = abs(GOAL - self.io.x)
        return self._observe(self.io.x)

    def check_action(self, k: int, p: np.ndarray) -> tuple[int, np.ndarray]:
        spec = self.spec
        k_arr, p_arr = validate_action(np.asarray([k]), np.asarray(p)[None, ...], 1,
                                       spec.num_discrete, spec.num_params)
        # TODO(robot): add your own limits here (raise ValueError to reject an action).
        return int(k_arr[0]), p_arr[0]

    def command(self, k: int, p: np.ndarray) -> None:
        self.io.send(k, p)

    def step(self, k: int, p: np.ndarray, truncate: bool) -> StepResult:
        if self.actuate_in_step:
            self.io.send(k, p)
        x = self.io.read()
        distance = abs(GOAL - x)
        reward = self._prev_distance - distance
        self._prev_distance = distance
        out = abs(x) > LIMIT
        success = distance < GOAL_RADIUS and self.io.speed == 0.0
        terminated = bool(out or success)
        if terminated:
            self.io.stop()
        return StepResult(self._observe(x), float(reward + (1.0 if success else 0.0)),
                          np.array([1.0 if out else 0.0]), terminated,
                          bool(truncate and not terminated), bool(success))

    def close(self) -> None:
        self.io.stop()


class RobotBridgeNode(EnvServerNode):
    def __init__(self, node_name: str = "chpo_robot_bridge", **kwargs: Any):
        super().__init__(node_name, RobotConfig, RobotBackend, **kwargs)


def main(args: list[str] | None = None) -> int:
    return main_for(RobotBridgeNode, args,
                    help_text=f"{__doc__}\nParameters:\n{describe(RobotConfig)}")


if __name__ == "__main__":
    sys.exit(main())

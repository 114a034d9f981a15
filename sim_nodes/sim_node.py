"""``chpo-sim``: serves any ``chpo_core`` task by name on the chpo_msgs loop contract.

    chpo-sim --ros-args -r __ns:=/env_0 -p task:=moving -p seed:=3 -p num_zones:=2 \\
        -p mode:=lockstep -p action_timeout:=0.5
    chpo-sim --ros-args --params-file sim.yaml      # keys: /**/chpo_sim: ros__parameters:

Topics (relative): ``task_spec`` (latched), ``observation``, ``action``; service
``reset_task``. Parameters: ``chpo-sim --help`` and docs/ros.md.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Any

from chpo_core.tasks import TASK_NAMES
from chpo_core.tasks.zones import COST_MODES, LAYOUTS
from chpo_ros.nodes.params import describe, option
from chpo_ros.nodes.runtime import main_for
from sim_nodes.backends import TaskBackend, parse_kwargs
from sim_nodes.env_server import EnvServerNode, ServerConfig


@dataclass(frozen=True)
class SimConfig(ServerConfig):
    """``chpo-sim`` parameters: the server's plus the task and its keyword arguments."""

    task: str = option("moving", "chpo_core task name.", choices=TASK_NAMES)
    task_kwargs: str = option("", "Task keyword arguments as a JSON object, e.g. "
                              "'{\"num_zones\": 2}' (the parameters below override it).")
    num_zones: int = option(-1, "Point tasks: number of danger zones (-1: task default).",
                            low=-1, high=10_000)
    num_actuators: int = option(-1, "HardMove: number of actuators (-1: task default).",
                                low=-1, high=64)
    cost_mode: str = option("", "Point tasks: cost mode (empty: task default).",
                            choices=("", *COST_MODES))
    zone_layout: str = option("", "Point tasks: zone layout (empty: task default).",
                              choices=("", *LAYOUTS))

    def task_arguments(self) -> dict[str, Any]:
        """``task_kwargs`` with the individually set parameters on top."""
        kwargs = parse_kwargs(self.task_kwargs)
        for name in ("num_zones", "num_actuators"):
            if getattr(self, name) >= 0:
                kwargs[name] = getattr(self, name)
        for name in ("cost_mode", "zone_layout"):
            if getattr(self, name):
                kwargs[name] = getattr(self, name)
        return kwargs


def make_task_backend(cfg: SimConfig) -> TaskBackend:
    """The task named by ``cfg`` (``ValueError`` for a bad name or keyword argument)."""
    kwargs = cfg.task_arguments()
    try:
        return TaskBackend.from_name(
            cfg.task, kwargs, cost_limits=cfg.cost_limits,
            max_episode_steps=cfg.max_episode_steps,
            step_period=None if cfg.lockstep else 1.0 / cfg.rate_hz)
    except TypeError as err:
        raise ValueError(f"task {cfg.task!r} rejects the keyword arguments {kwargs}: {err}"
                         ) from None


class SimNode(EnvServerNode):
    """The ``chpo_core`` task server (all logic in :class:`EnvServerNode` and the cores)."""

    def __init__(self, node_name: str = "chpo_sim", **kwargs: Any):
        super().__init__(node_name, SimConfig, make_task_backend, **kwargs)


def main(args: list[str] | None = None) -> int:
    return main_for(SimNode, args, help_text=f"{__doc__}\nParameters:\n{describe(SimConfig)}")


if __name__ == "__main__":
    sys.exit(main())

"""``chpo-gym-bridge``: any Gymnasium env with ``Tuple(Discrete, Box)`` actions and a cost in
``info`` on the chpo_msgs loop contract (the same topics and rules as ``chpo-sim``).

    chpo-gym-bridge --ros-args -r __ns:=/env_0 -p env:=chpo/Moving-v0
    chpo-gym-bridge --ros-args -p env:=my_pkg.envs:HybridReach \\
        -p env_kwargs:='{"difficulty": 2}' -p cost_key:=cost

``env`` is an import path ``pkg.module:Class`` (called with ``env_kwargs``) or a registered
Gymnasium id (``module:Env-v0`` imports ``module`` first). The env may expose, on its
unwrapped instance, ``param_mask`` ((K, P) bool), ``fallback_action`` ((k, p)) and
``cost_names``; otherwise every parameter is used by every discrete action, the fallback is
``(0, zeros clipped to the Box)`` unless given by parameters, and the one cost is "cost".
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Any

import numpy as np

from chpo_ros.nodes.params import describe, option
from chpo_ros.nodes.runtime import main_for
from sim_nodes.backends import GymBackend, make_gym_env, parse_kwargs
from sim_nodes.env_server import EnvServerNode, ServerConfig


@dataclass(frozen=True)
class BridgeConfig(ServerConfig):
    """``chpo-gym-bridge`` parameters: the server's plus the env and its conventions."""

    env: str = option("chpo/Moving-v0", "Gymnasium env: 'pkg.module:Class' or a registered id.")
    env_kwargs: str = option("", "Keyword arguments of the env as a JSON object.")
    cost_key: str = option("cost", "info key of the cost (a number or a length-C vector).")
    cost_names: tuple[str, ...] = option((), "Names of the C costs (default: the env's "
                                         "cost_names, else ['cost']).")
    fallback_discrete: int = option(-1, "Discrete part of the safe fallback action (-1: the "
                                    "env's fallback_action, else 0).", low=-1, high=2**31 - 1)
    fallback_params: tuple[float, ...] = option((), "Continuous part of the fallback action "
                                                "(used with fallback_discrete >= 0; default "
                                                "zeros clipped to the Box).")


def make_gym_backend(cfg: BridgeConfig) -> GymBackend:
    env = make_gym_env(cfg.env, parse_kwargs(cfg.env_kwargs, "env_kwargs"))
    fallback: tuple[int, Any] | None = None
    if cfg.fallback_discrete >= 0:
        box = env.action_space.spaces[1]
        params = (np.asarray(cfg.fallback_params, dtype=np.float64) if cfg.fallback_params
                  else np.clip(np.zeros(box.shape), box.low, box.high))
        fallback = (cfg.fallback_discrete, params)
    try:
        return GymBackend(env, name=cfg.env, cost_key=cfg.cost_key, cost_names=cfg.cost_names,
                          cost_limits=cfg.cost_limits, fallback=fallback,
                          max_episode_steps=cfg.max_episode_steps, step_period=1.0 / cfg.rate_hz)
    except ValueError:
        env.close()
        raise


class GymBridgeNode(EnvServerNode):
    """The Gymnasium bridge (all logic in :class:`EnvServerNode` and the cores)."""

    def __init__(self, node_name: str = "chpo_gym_bridge", **kwargs: Any):
        super().__init__(node_name, BridgeConfig, make_gym_backend, **kwargs)


def main(args: list[str] | None = None) -> int:
    return main_for(GymBridgeNode, args,
                    help_text=f"{__doc__}\nParameters:\n{describe(BridgeConfig)}")


if __name__ == "__main__":
    sys.exit(main())

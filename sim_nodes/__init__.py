"""sim_nodes: environment servers speaking the chpo_msgs loop contract (docs/ros.md).

* :mod:`sim_nodes.loop`: the ROS-free lockstep / real-time state machines (``LockstepLoop``,
  ``RealtimeLoop``) over an environment backend;
* :mod:`sim_nodes.backends`: backends for ``chpo_core`` tasks and Gymnasium envs;
* :mod:`sim_nodes.env_server`: the thin rclpy node shared by the sim and the bridge;
* :mod:`sim_nodes.sim_node` (``chpo-sim``), :mod:`sim_nodes.gym_bridge`
  (``chpo-gym-bridge``) and :mod:`sim_nodes.robot_bridge_template` (docs/robot_bridge.md).

Importing it caps the spin of torch's OpenMP threads before a backend loads torch
(:mod:`chpo_core._openmp`).
"""

import chpo_core._openmp  # noqa: F401

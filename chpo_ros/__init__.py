"""chpo_ros: the ROS 2 layer around :mod:`chpo_core` (docs/ros.md).

* :mod:`chpo_ros.messages.conversions`: every message <-> numpy conversion (pure, no node code);
* :mod:`chpo_ros.messages.topics`: topic names and the QoS profile of every role;
* :mod:`chpo_ros.nodes.params`: config dataclasses -> declared ROS parameters;
* :mod:`chpo_ros.nodes.runtime`: ``main()`` plumbing shared by every node (bounded spin, SIGTERM);
* :mod:`chpo_ros.logic.pairing`, :mod:`chpo_ros.tools.bag`, :mod:`chpo_ros.nodes.recorder_node`:
  the transition recorder (``chpo-recorder``);
* :mod:`chpo_ros.logic.policy`, :mod:`chpo_ros.nodes.policy_node`: the CHPO policy
  (``chpo-policy``);
* :mod:`chpo_ros.logic.rollout_assembly`, :mod:`chpo_ros.nodes.learner_node`: the learner
  (``chpo-learner``), with :mod:`chpo_ros.nodes.train_params` (``TrainConfig`` as parameters);
* :mod:`chpo_ros.tools.echo` (``chpo-echo``), :mod:`chpo_ros.launch.graph` and
  :mod:`chpo_ros.launch.launcher` (``chpo-launch``).

Importing this package does not import rclpy; the node modules do. It caps
the spin of torch's OpenMP threads before any node module loads torch
(:mod:`chpo_core._openmp`).
"""

import chpo_core._openmp  # noqa: F401

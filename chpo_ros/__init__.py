"""chpo_ros: the ROS 2 layer around :mod:`chpo_core` (docs/ros.md).

* :mod:`chpo_ros.conversions`: every message <-> numpy conversion (pure, no node code);
* :mod:`chpo_ros.interfaces`: topic names and the QoS profile of every role;
* :mod:`chpo_ros.params`: config dataclasses -> declared ROS parameters;
* :mod:`chpo_ros.runtime`: ``main()`` plumbing shared by every node (bounded spin, SIGTERM);
* :mod:`chpo_ros.joiner`, :mod:`chpo_ros.bag`, :mod:`chpo_ros.recorder`: the transition
  recorder (``chpo-recorder``);
* :mod:`chpo_ros.policy_core`, :mod:`chpo_ros.policy_node`: the CHPO policy (``chpo-policy``);
* :mod:`chpo_ros.rollout_assembly`, :mod:`chpo_ros.learner_node`: the learner
  (``chpo-learner``), with :mod:`chpo_ros.train_params` (``TrainConfig`` as parameters);
* :mod:`chpo_ros.echo` (``chpo-echo``), :mod:`chpo_ros.graph` and :mod:`chpo_ros.launch`
  (``chpo-launch``).

Importing this package does not import rclpy; the node modules do.
"""

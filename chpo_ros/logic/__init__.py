"""The nodes' decisions as pure classes, without rclpy: the policy's answers, the pairing of
observations and actions into transitions, the learner's rollout assembly and the input
checks every node applies. Tested without a ROS graph.
"""

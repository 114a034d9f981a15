"""The ROS 2 nodes: thin ``rclpy`` ``Node`` subclasses, each with ``main(args=None)``, their
parameters, and the runtime they share. Their decisions live in :mod:`chpo_ros.logic`.
"""

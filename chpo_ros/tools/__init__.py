"""Command-line tools around a graph: bags, a topic echo, and the ROS part of ``make demo``.
"""

"""Starting a graph of nodes: the graph description, the standard graphs and the launcher.

Hand-written because no ROS 2 ``launch`` package installs from PyPI (the project's ROS 2
stack comes from PyPI wheels, with no ``ros2`` CLI).
"""

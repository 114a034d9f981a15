"""Example robot bridges of shapes no built-in task has (docs/robot_bridge.md, "Your own
robot's shape")."""

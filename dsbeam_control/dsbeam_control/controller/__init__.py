"""The controller: core logic (no ROS) and its node."""

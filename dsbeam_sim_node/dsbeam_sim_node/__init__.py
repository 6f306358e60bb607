"""Kinematic simulator of the dsbeam arm (the node arrives with the simulator issue)."""

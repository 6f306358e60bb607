"""Drive-side logic shared by the CAN driver and the simulator (no ROS inside)."""

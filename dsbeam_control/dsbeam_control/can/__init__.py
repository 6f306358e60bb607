"""CANopen CiA 402 servo driver of the six racks (no ROS inside; the node is ``can.node``).

Codec, drive profile, units, bus budget, the master that runs the drives, the drive policy,
and an emulation of the drives for a virtual bus.
"""

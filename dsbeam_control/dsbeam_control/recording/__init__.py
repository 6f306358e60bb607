"""Recording to rosbag2 bags (MCAP) and repairing, reading and plotting them."""

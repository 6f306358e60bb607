# Rack command stream: controller -> CAN driver or simulator, one message per control cycle.
# Rack order and names are fixed: rack_p0, rack_p1, rack_p2, rack_c0, rack_c1, rack_c2.
# Rack coordinate q_j: length of rack j from the guide exit plane to the distal disk
# (model.md section 3). Arrays must have one entry per name; a receiver refuses a message
# whose arrays disagree in length, hold a non-finite value or leave a rack limit, and keeps
# its last good command.
# A custom type rather than trajectory_msgs/JointTrajectoryPoint: one stamped set-point per
# cycle with its derivatives, no trajectory semantics, and typeable with `ros2 topic pub`.

std_msgs/Header header            # stamp: the control cycle time; frame_id: dsbeam_base
string[] name                     # rack names, in the order of the arrays below
float64[] position                # rack set-point q_j [m]
float64[] velocity                # rack velocity set-point [m/s] (empty: zero)
float64[] acceleration            # rack acceleration feed-forward [m/s^2] (empty: zero)

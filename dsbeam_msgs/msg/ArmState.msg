# State of the arm: configuration, task-space views, invariants, validity, what computed it.
# Published by the controller (estimate from /joint_states through the forward map) and by the
# simulator (ground truth, loads included, on its own topic). Frame: dsbeam_base.

std_msgs/Header header                    # stamp of the rack measurement used; frame_id dsbeam_base
ArmConfiguration configuration            # exposed length and bending parameters (L, a, b)
float64[2] tip_angle                      # U = integral of u over [0, L], body (x, y) [rad]
float64[2] mean_angle                     # U - V / L with V = integral of s u ds [rad]
geometry_msgs/Pose tip_pose               # tip position [m] and orientation in dsbeam_base
geometry_msgs/Vector3 mean_angle_line     # unit direction of the line through the base that the
                                          # tip stays on under length-preserving loads [1]
float64 tip_line_offset                   # distance of the tip from that line [m]
string[] rack_name                        # rack_p0 .. rack_c2
float64[] rack_position                   # rack coordinates q_j used [m]
float64[] rack_strain                     # strain the shape puts on each rack (0 if consistent) [1]
float64[] rack_tension                    # rack tensions from the statics tier (empty if none) [N]
float64 consistency_residual              # rack-space distance of the measured racks from the
                                          # nearest consistent rack set (the sixth condition) [m]
bool valid                                # the configuration is inside every limit
string validity_message                   # why not, when valid is false
string tier                               # what produced this state: from the controller its
                                          # model tier (first_order, planar, exact_3d, ...);
                                          # from the simulator its scene physics (kinematic,
                                          # statics_rigid, statics_elastic, disks), not a model tier
string tier_reason                        # why that tier or physics (auto choice, request)
string[] ignored                          # scene elements the physics does not model
float64 bay_buckling_factor               # simulator, disks physics with bay_buckling asked:
                                          # smallest P_cr / compression of a rack between two
                                          # disks (inf: none compressed); NaN otherwise

# A tip target: position plus pointing direction (five degrees of freedom; the arm has no twist).
# Frame: dsbeam_base (origin at the centre of the guide exit plane, z along the straight arm).

geometry_msgs/Point position      # desired tip position in dsbeam_base [m]
geometry_msgs/Vector3 direction   # desired tip tangent in dsbeam_base; any non-zero length,
                                  # normalised by the receiver; a zero vector is refused [1]

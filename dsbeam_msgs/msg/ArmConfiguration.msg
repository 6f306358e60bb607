# Configuration of the arm: exposed length plus a linear curvature profile (model.md section 5).
# Body-frame bending vector u(s) = a + b * s for arc length s in [0, length]; no twist.
# Cartesian components (no kappa/phi angle form), so nothing is singular at straight.
# Sign convention (model.md section 2): u_x > 0 turns the tangent towards -y of dsbeam_base,
# u_y > 0 turns it towards +x.

float64 length            # exposed length L from the guide exit plane to the tip [m]
float64[2] a              # curvature at the guide (s = 0), body frame (x, y) [1/m]
float64[2] b              # curvature gradient along s, body frame (x, y) [1/m^2]

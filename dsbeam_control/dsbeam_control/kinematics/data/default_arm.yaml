# The embedded default arm (model.md section 10). SI units. Every value is a parameter:
# override it with a file of your own (--geometry FILE) or by keyword (ArmGeometry.load(**kw)).
rack_circumradius: 0.012        # rho: circumradius of the rack triangle [m]
body_length: 0.40               # Lam: length of the arm body [m]
length_min: 0.05                # shortest exposed length [m]
length_max: 0.35                # longest exposed length [m]
disk_pitch: 0.010               # spacing of the guide disks along the body [m]
pinion_radius: 0.005            # pitch radius of the rack pinions [m]
encoder_counts: 4096            # encoder counts per pinion revolution [1]
bend_limit: 0.4                 # largest rho * |u(s)| anywhere (the racks fold at 1) [1]
rack_max_velocity: 0.05         # [m/s]
rack_max_acceleration: 0.5      # [m/s^2]
rack_max_jerk: 10.0             # [m/s^3]
rack_youngs_modulus: 7.5e+10    # NiTi rack core [Pa]
rack_core_diameter: 1.0e-3      # NiTi rack core [m]
bending_stiffness: null         # EI [N m^2]; null: the six cores, 6 E pi d^4 / 64

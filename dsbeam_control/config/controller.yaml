# Parameters of the controller (ros2 run dsbeam_control controller --ros-args --params-file ...).
/**/controller:   # any namespace (bringup --namespace)
  ros__parameters:
    geometry_file: ''          # empty: the embedded default arm
    rate: 250.0                # control rate [Hz] (50 .. 1000)
    loop: thread               # thread (own thread, absolute deadlines) | timer (rclpy timer)
    loop_priority: 50          # SCHED_FIFO priority of the loop thread (loop: thread); 0: off
    max_velocity: 0.05         # rack limits [m/s, m/s^2, m/s^3]
    max_acceleration: 0.5
    max_jerk: 10.0
    tracking_tolerance: 0.002  # abort beyond this rack lag [m]
    feedback_timeout: 0.25     # hold when /joint_states is older [s]
    target_timeout: 0.5        # streamed targets expire [s]
    home_length: 0.2           # home: straight at this length [m]
    ik_tier: exact_3d
    interpolation: task        # task | rack
    max_duration: 600.0        # longest goal duration or trajectory time [s]
    min_speed_scaling: 0.01    # slowest speed scaling accepted [1]
    drive_status_timeout: 1.0  # refuse goals when drive_status is older [s]
    max_waypoints: 1000        # most waypoints of a follow_trajectory goal

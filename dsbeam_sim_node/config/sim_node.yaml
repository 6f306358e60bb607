# Parameters of sim_node (ros2 run dsbeam_sim_node sim_node --ros-args --params-file ...).
sim_node:
  ros__parameters:
    geometry_file: ''          # empty: the embedded default arm of dsbeam_control
    rate: 250.0                # servo step and /joint_states [Hz]
    state_rate: 50.0           # ground-truth arm state [Hz]
    visual_rate: 10.0          # path and markers [Hz]
    watchdog_timeout: 0.2      # command stream timeout [s]
    initial_length: 0.2        # straight arm at start-up [m]
    servo_lag: 0.01            # [s]
    servo_backlash: 0.0        # [m]
    servo_noise: 0.0           # [m]
    servo_quantise: true
    servo_seed: 0
    scene_file: ''

# Parameters of sim_node (ros2 run dsbeam_sim_node sim_node --ros-args --params-file ...).
/**/sim_node:   # any namespace (bringup --namespace)
  ros__parameters:
    geometry_file: ''          # empty: the embedded default arm of dsbeam_control
    rate: 250.0                # servo step and /joint_states [Hz]
    loop_priority: 0           # SCHED_FIFO priority of the servo loop thread; 0: off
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
    resume_tolerance: 0.001    # a holding drive resumes only on a command this close [m]
    max_command_jump: 0.02     # refuse a command further than this from the racks [m]
    max_inconsistency: 0.001   # refuse a rack set further than this from every consistent one [m]

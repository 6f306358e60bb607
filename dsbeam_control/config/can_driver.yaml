# Parameters of can_driver (ros2 run dsbeam_control can_driver --ros-args --params-file ...).
# On hardware: interface socketcan, channel can0 (bring it up at the bitrate below first).
/**/can_driver:   # any namespace (bringup --namespace)
  ros__parameters:
    geometry_file: ''          # empty: the embedded default arm
    interface: virtual         # python-can interface: socketcan | virtual | udp_multicast | any other
    channel: dsbeam_can0       # udp_multicast: the multicast group (bringup picks one)
    udp_port: 43113            # udp_multicast only: one port per arm (bringup picks one)
    bitrate: 1000000           # [bit/s], for the bus budget
    node_ids: [1, 2, 3, 4, 5, 6]   # rack_p0, rack_p1, rack_p2, rack_c0, rack_c1, rack_c2
    rate: 250.0                # SYNC / control rate [Hz]; refused above the bus-load ceiling
    mode: csp                  # csp | pp (profile position fallback)
    emulate: false             # true: emulated CiA 402 drives in this process (virtual bus)
    pinion_radius: 0.0         # [m]; 0: the geometry's
    gear_ratio: 1.0            # motor turns per pinion turn
    encoder_resolution: 0      # counts per motor turn; 0: the geometry's encoder_counts
    rack_sign: [1, 1, 1, 1, 1, 1]
    rack_offset: [0, 0, 0, 0, 0, 0]      # [counts]
    position_min: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # [m]; all zero: from the geometry
    position_max: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    heartbeat_period: 0.05     # [s]
    heartbeat_timeout: 0.2     # [s]
    feedback_timeout: 0.1      # [s]
    sdo_timeout: 0.1           # [s]
    boot_timeout: 5.0          # [s] start-up: NMT reset communication repeated meanwhile
    master_node_id: 127        # the master's own heartbeat (0x700 + id); no drive's id
    master_heartbeat_period: 0.05    # [s]
    master_heartbeat_timeout: 0.25   # [s] written to each drive's 0x1016: then it quick-stops
    vendor_id: 0               # 0x1018:1 every drive must report; 0: any
    product_code: 0            # 0x1018:2 every drive must report; 0: any
    watchdog_timeout: 0.2      # [s]
    bus_load_ceiling: 0.5      # [1]
    home_length: 0.2           # [m]
    initial_length: 0.2        # [m], emulated drives only
    gil_switch_interval: 0.0005   # [s] the process's sys.setswitchinterval (master.py)
    resume_tolerance: 0.001    # [m] a holding drive resumes only on a command this close
    max_command_jump: 0.02     # [m] refuse a command further than this from the racks
    max_inconsistency: 0.001   # [m] refuse a rack set further than this from every consistent one

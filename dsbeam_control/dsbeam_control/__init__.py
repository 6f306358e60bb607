"""dsbeam_control: kinematics library, controller, CAN driver and CLI of the dsbeam arm."""

# A task-space goal: either a configuration or a tip target, with a speed scaling or a duration.

uint8 TYPE_CONFIGURATION = 0      # goal by configuration (L, a, b)
uint8 TYPE_TIP_TARGET = 1         # goal by tip position and pointing direction

uint8 type                        # which of the two fields below is the goal
ArmConfiguration configuration    # used when type == TYPE_CONFIGURATION
TipTarget tip_target              # used when type == TYPE_TIP_TARGET
float64 speed_scaling             # fraction of the rack velocity/acceleration/jerk limits, (0, 1];
                                  # 0 means 1 (full speed) [1]
float64 duration                  # desired motion time [s]; 0 = as fast as the scaled limits allow;
                                  # a duration shorter than the limits allow is refused

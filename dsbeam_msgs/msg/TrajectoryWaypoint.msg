# One waypoint of a task-space trajectory.

TaskGoal goal                                  # the waypoint (its speed_scaling and duration are ignored)
builtin_interfaces/Duration time_from_start    # when to reach it, from the start of the trajectory [s]

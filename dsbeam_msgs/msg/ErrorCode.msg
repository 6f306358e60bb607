# Error codes shared by every dsbeam service response and action result.
# Zero is success; negative values are failures (control_msgs/FollowJointTrajectory style).
# A response always pairs the code with a human-readable message that says what was wrong
# and what is allowed.

int32 SUCCESS = 0                 # the request was carried out
int32 INVALID_INPUT = -1          # NaN, inf, wrong array length, unknown name or tier
int32 OUT_OF_LIMITS = -2          # a value outside a rack, length or bend limit
int32 UNREACHABLE = -3            # inverse kinematics found no configuration within tolerance
int32 NOT_ENABLED = -4            # the drives (or the simulated drives) are disabled
int32 FAULT = -5                  # a drive or the bus is in fault: call recover first
int32 TIMEOUT = -6                # a deadline passed (goal time, feedback, watchdog)
int32 PREEMPTED = -7              # a newer goal replaced this one
int32 CANCELED = -8               # the client or a stop request cancelled the goal
int32 TRACKING_ERROR = -9         # measured racks left the tolerance band around the command
int32 FEEDBACK_LOST = -10         # /joint_states stopped arriving: holding position
int32 INVALID_SCENE = -11         # a simulator scene was malformed; the running scene stays
int32 BUSY = -12                  # the request conflicts with an operation in progress
int32 INTERNAL = -99              # an unexpected error; the node stays up and holds position

int32 value                       # one of the constants above

# State of the six rack drives, published by the CAN driver and by the simulator alike, so that
# the controller cannot tell them apart. Latched on every change and republished at 10 Hz.

uint8 STATE_DISABLED = 0          # power stage off, racks free or braked
uint8 STATE_ENABLED = 1           # following the rack command stream
uint8 STATE_HOLDING = 2           # enabled, holding position (stop, watchdog or no command yet)
uint8 STATE_FAULT = 3             # a drive or bus fault: call recover

std_msgs/Header header            # stamp of the status; frame_id: dsbeam_base
uint8 state                       # overall state, one of STATE_*
string[] name                     # rack names, fixed order rack_p0 .. rack_c2
uint8[] rack_state                # per-rack state, one of STATE_*
uint16[] rack_error_code          # per-rack CiA 402 / EMCY error code, 0 = none
bool watchdog_tripped             # the command stream timed out: holding position
float64 bus_load                  # CAN bus load estimate, fraction of capacity [1] (0 in the sim)
string message                    # human-readable reason for the current state

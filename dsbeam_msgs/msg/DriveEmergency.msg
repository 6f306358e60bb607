# A CANopen EMCY message of one rack drive, decoded by the CAN driver (~/emcy). Published once
# per EMCY frame; an error code of 0 means the drive reset its error.

std_msgs/Header header            # receive time of the frame; frame_id: dsbeam_base
string rack                       # rack name of the drive (rack_p0 .. rack_c2)
uint8 node_id                     # CANopen node id of the drive (1..127)
uint16 error_code                 # CiA 301 / CiA 402 EMCY error code (0 = error reset)
uint8 error_register              # object 0x1001 of the drive at the time of the error
string description                # readable name of the error code

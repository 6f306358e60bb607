"""Conversions between library values and ROS messages (imports ROS; used by the nodes)."""

import array

import numpy as np
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion, Vector3
from nav_msgs.msg import Path
from std_msgs.msg import Header

from dsbeam_msgs.msg import ArmConfiguration, ArmState

from .arm_state_codec import FRAME, arm_state_angles, quaternion_floats
from .kinematics import RACK_NAMES
from .kinematics.so3 import quaternion_from_matrix
from .safe_input import MAX_ROS_SECONDS


def configuration_msg(x):
    """ArmConfiguration from [L, ax, ay, bx, by]."""
    return ArmConfiguration(length=float(x[0]), a=[float(x[1]), float(x[2])],
                            b=[float(x[3]), float(x[4])])


def configuration_vector(msg):
    """[L, ax, ay, bx, by] from an ArmConfiguration."""
    return np.array([msg.length, msg.a[0], msg.a[1], msg.b[0], msg.b[1]], dtype=float)


def pose_msg(position, rotation):
    """geometry_msgs/Pose from a position (3,) and a rotation matrix (3, 3)."""
    q = quaternion_from_matrix(rotation)
    return Pose(position=Point(x=float(position[0]), y=float(position[1]),
                               z=float(position[2])),
                orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                       w=float(q[3])))


def arm_state_msg(snapshot, stamp):
    """ArmState from an arm snapshot (see dsbeam_sim_node.arm_model.ArmSnapshot).

    The typed form of what the nodes publish as bytes (arm_state_codec.py), with the same
    float arithmetic: the two serialize to the same bytes (test_arm_state_codec.py).
    """
    tip_angle, mean_angle, direction, offset = arm_state_angles(snapshot.x,
                                                                snapshot.tip_position)
    p, q = snapshot.tip_position, quaternion_floats(snapshot.tip_rotation)
    return ArmState(
        header=Header(stamp=stamp, frame_id=FRAME),
        configuration=configuration_msg(snapshot.x),
        tip_angle=np.array(tip_angle, dtype=np.float64),
        mean_angle=np.array(mean_angle, dtype=np.float64),
        tip_pose=Pose(position=Point(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                      orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])),
        mean_angle_line=Vector3(x=float(direction[0]), y=float(direction[1]),
                                z=float(direction[2])),
        tip_line_offset=offset,
        rack_name=list(RACK_NAMES),
        rack_position=array.array('d', np.asarray(snapshot.racks, dtype=float).tolist()),
        rack_strain=array.array('d', np.asarray(snapshot.rack_strain, dtype=float).tolist()),
        rack_tension=array.array('d', np.asarray(snapshot.tensions, dtype=float).tolist()),
        consistency_residual=float(snapshot.residual),
        valid=bool(snapshot.valid),
        validity_message='' if snapshot.valid else snapshot.message,
        tier=snapshot.tier,
        tier_reason=snapshot.tier_reason,
        ignored=list(snapshot.ignored),
        bay_buckling_factor=float(snapshot.bay_buckling))


def path_msg(points, stamp):
    """nav_msgs/Path through backbone points (K, 3)."""
    path = Path()
    path.header.stamp = stamp
    path.header.frame_id = FRAME
    for p in points:
        pose = PoseStamped()
        pose.header = path.header
        pose.pose.position = Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))
        pose.pose.orientation.w = 1.0
        path.poses.append(pose)
    return path


def seconds(duration):
    """Seconds of a builtin_interfaces/Duration."""
    return duration.sec + duration.nanosec * 1e-9


def duration_msg(value):
    """builtin_interfaces/Duration of ``value`` seconds (finite, in [0, 2**31 - 1]).

    Raises ``ValueError`` naming the value otherwise (callers check their input before).
    """
    if not (np.isfinite(value) and 0 <= value <= MAX_ROS_SECONDS):
        raise ValueError('%r s does not fit a ROS duration: it must be in [0, %d] s'
                         % (value, MAX_ROS_SECONDS))
    # Whole nanoseconds first: 0.9999999999 s is 1 s, not 0 s and 1e9 ns (an invalid Duration).
    sec, nanosec = divmod(int(round(float(value) * 1e9)), 1_000_000_000)
    return Duration(sec=sec, nanosec=nanosec)

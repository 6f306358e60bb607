"""The stack's error codes without ROS: the values of ``dsbeam_msgs/ErrorCode``, in one table.

The ROS-free modules (controller core, drive state machine, CAN drive policy, model queries)
answer with these; ROS-side code uses the message's own constants. ``test_error_codes.py``
fails when the two drift apart, name by name and value by value. What a library exception
means as a code is decided once, by :func:`code_for`.
"""

import enum

from .kinematics import ConfigurationError, KinematicsError


class ErrorCode(enum.IntEnum):
    """The values of dsbeam_msgs/ErrorCode (see its .msg file for what each means)."""

    SUCCESS = 0
    INVALID_INPUT = -1
    OUT_OF_LIMITS = -2
    UNREACHABLE = -3
    NOT_ENABLED = -4
    FAULT = -5
    TIMEOUT = -6
    PREEMPTED = -7
    CANCELED = -8
    TRACKING_ERROR = -9
    FEEDBACK_LOST = -10
    INVALID_SCENE = -11
    BUSY = -12
    INTERNAL = -99


# The library's exceptions as codes, the most specific first.
EXCEPTION_CODES = (
    (ConfigurationError, ErrorCode.OUT_OF_LIMITS),   # a configuration outside a limit
    (KinematicsError, ErrorCode.INVALID_INPUT),      # any other refused model input
)


def code_for(exc):
    """The ErrorCode of a library exception (INTERNAL for one the table does not know)."""
    return next((code for kind, code in EXCEPTION_CODES if isinstance(exc, kind)),
                ErrorCode.INTERNAL)

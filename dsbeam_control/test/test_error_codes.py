"""The ROS-free error codes and dsbeam_msgs/ErrorCode: one table, no drift."""

from dsbeam_control.error_codes import ErrorCode, code_for
from dsbeam_control.kinematics import ConfigurationError, GeometryError, KinematicsError

from dsbeam_msgs.msg import ErrorCode as ErrorCodeMsg


def test_the_mirror_equals_the_message_name_by_name():
    message = {name: getattr(ErrorCodeMsg, name) for name in dir(ErrorCodeMsg)
               if name.isupper() and isinstance(getattr(ErrorCodeMsg, name), int)}
    assert message == {code.name: code.value for code in ErrorCode}


def test_library_exceptions_map_to_one_code_each():
    assert code_for(ConfigurationError('beyond the bend limit')) == ErrorCode.OUT_OF_LIMITS
    assert code_for(GeometryError('bad arm')) == ErrorCode.INVALID_INPUT
    assert code_for(KinematicsError('NaN')) == ErrorCode.INVALID_INPUT
    assert code_for(RuntimeError('unexpected')) == ErrorCode.INTERNAL

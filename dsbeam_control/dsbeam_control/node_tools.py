"""Helpers shared by the stack's nodes: parameter descriptors and the Jazzy main pattern."""

import rclpy
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException


def float_range(low, high, description, read_only=False):
    """A ParameterDescriptor for a float in [low, high]."""
    return ParameterDescriptor(description=description, read_only=read_only,
                               floating_point_range=[FloatingPointRange(from_value=low,
                                                                        to_value=high)])


def run_node(factory, args=None):
    """rclpy.init, spin ``factory()`` until Ctrl-C or shutdown, destroy it, try_shutdown."""
    rclpy.init(args=args)
    node = None
    try:
        node = factory()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()

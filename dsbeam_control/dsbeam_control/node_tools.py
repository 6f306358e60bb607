"""Helpers shared by the stack's nodes: parameter descriptors and the Jazzy main pattern."""

import threading

import rclpy
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor


def float_range(low, high, description, read_only=False):
    """A ParameterDescriptor for a float in [low, high]."""
    return ParameterDescriptor(description=description, read_only=read_only,
                               floating_point_range=[FloatingPointRange(from_value=low,
                                                                        to_value=high)])


def _spin_quietly(executor):
    try:
        executor.spin()
    except ExternalShutdownException:
        pass   # the main thread shuts the context down: this thread just ends


def run_node(factory, args=None, companion=None):
    """rclpy.init, spin ``factory()`` until Ctrl-C or shutdown, destroy it, try_shutdown.

    ``companion(node)``, if given, builds a second node spun by its own executor on a daemon
    thread (services that wait for the main node's timer).
    """
    rclpy.init(args=args)
    node = side = None
    try:
        node = factory()
        if companion is not None:
            side = companion(node)
            executor = SingleThreadedExecutor()
            executor.add_node(side)
            threading.Thread(target=_spin_quietly, args=(executor,), name='companion',
                             daemon=True).start()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for n in (side, node):
            if n is not None:
                n.destroy_node()
        rclpy.try_shutdown()

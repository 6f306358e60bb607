"""Shared fixtures: rclpy contexts that start and stop with each test, helper processes."""

import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from ros_helpers import ChildProcess  # noqa: E402


def _require_loopback_env():
    # The test command sets both; refuse to start DDS participants without them.
    env = os.environ
    if env.get('ROS_AUTOMATIC_DISCOVERY_RANGE') != 'LOCALHOST' or 'ROS_DOMAIN_ID' not in env:
        pytest.fail('ROS tests need ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID: '
                    'run them through `ros2_ws/run test`')


@pytest.fixture
def ros_context():
    """A fresh rclpy context for one test, shut down afterwards."""
    _require_loopback_env()
    import rclpy
    from rclpy.context import Context
    context = Context()
    rclpy.init(context=context)
    yield context
    context.try_shutdown()


@pytest.fixture
def child_process():
    """Start helper processes; every one is stopped when the test ends."""
    _require_loopback_env()
    started = []

    def start(argv, env=None):
        child = ChildProcess(argv, env)
        started.append(child)
        return child

    yield start
    for child in started:
        child.stop()

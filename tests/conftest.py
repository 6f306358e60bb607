"""Shared fixtures: rclpy contexts that start and stop with each test, helper processes."""

import os
import signal
import subprocess
import sys
import time

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)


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


def spin_until(executor, predicate, timeout, step=0.02, on_wait=None):
    """Spin ``executor`` until ``predicate()`` is true or ``timeout`` seconds pass; return it."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        if on_wait is not None:
            on_wait()
        executor.spin_once(timeout_sec=step)
    return True


class ChildProcess:
    """A helper process of the test, started in its own session and stopped by its own id."""

    def __init__(self, argv, env=None):
        self.proc = subprocess.Popen(
            argv, env=env or os.environ.copy(), stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True, start_new_session=True)

    def stop(self, timeout=10.0):
        """Send SIGINT, wait, then SIGKILL; return the process output."""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=timeout)
        return self.proc.stdout.read() if self.proc.stdout else ''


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

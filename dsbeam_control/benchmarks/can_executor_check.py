#!/usr/bin/env python3
"""Why can_driver spins a single-threaded executor: cycles per second under each executor.

Run: ``ros2_ws/run python dsbeam_control/benchmarks/can_executor_check.py``. Starts the
controller as a child process (it streams rack commands at 250 Hz), runs CanDriverNode with
emulated drives in this process under rclpy's SingleThreadedExecutor and then its
MultiThreadedExecutor, and prints the cycles per second each reached (target 250) and the
process CPU. dsbeam_control/doc/can_driver.md quotes the figures.
"""

import resource
import sys
import time

import rclpy
from dsbeam_control.bringup import Stack
from dsbeam_control.can.master import GIL_SWITCH_INTERVAL
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor


def cpu():
    """Process CPU time so far [s]."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def measure(executor_factory, seconds=4.0):
    """(cycles per second, CPU fraction) of can_driver spun by the executor."""
    from dsbeam_control.can.node import CanDriverNode
    rclpy.init(args=['--ros-args', '-p', 'emulate:=true'])
    node = CanDriverNode()
    executor = executor_factory()
    executor.add_node(node)
    try:
        end = time.monotonic() + 3.0               # discovery, first commands
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        c0, k0, t0 = cpu(), node.master.counters['cycles'], time.monotonic()
        while time.monotonic() - t0 < seconds:
            executor.spin_once(timeout_sec=0.01)
        wall = time.monotonic() - t0
        return (node.master.counters['cycles'] - k0) / wall, (cpu() - c0) / wall
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown()


def main():
    """Print the comparison."""
    sys.setswitchinterval(GIL_SWITCH_INTERVAL)
    stack = Stack(sim=False, quiet=True)
    try:
        for name, factory in (('SingleThreadedExecutor', SingleThreadedExecutor),
                              ('MultiThreadedExecutor(3)',
                               lambda: MultiThreadedExecutor(num_threads=3))):
            rate, load = measure(factory)
            print('%-26s %6.1f cycles/s of 250, CPU %3.0f %%' % (name, rate, 100 * load))
    finally:
        stack.stop()
    return 0


if __name__ == '__main__':
    sys.exit(main())

#!/usr/bin/env python3
"""A rack-command flood against a driver: does ``/joint_states`` keep its rate.

Run: ``ros2_ws/run python dsbeam_control/benchmarks/flood_check.py [--rate 5000] [--seconds 5]``.
Starts sim_node (or ``--node can_driver`` with emulated drives), counts ``/joint_states`` in
this process for ``--seconds`` without a flood, then while a second process publishes rack
commands (the held position, so nothing moves) at ``--rate``; prints both rates, the flood's
achieved rate and the driver's CPU, and writes ``results/flood.md``.
"""

import argparse
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, 'results')
RACKS = ['rack_p0', 'rack_p1', 'rack_p2', 'rack_c0', 'rack_c1', 'rack_c2']


def flood(rate, seconds):
    """Publish held rack commands at ``rate`` for ``seconds`` (the child process)."""
    import rclpy
    from sensor_msgs.msg import JointState

    from dsbeam_msgs.msg import RackCommand
    rclpy.init()
    node = rclpy.create_node('flooder')
    held = []
    node.create_subscription(JointState, 'joint_states', lambda m: held.append(m.position), 10)
    publisher = node.create_publisher(RackCommand, 'rack_command', 10)
    while not held:
        rclpy.spin_once(node, timeout_sec=0.1)
    msg = RackCommand(name=RACKS, position=list(held[-1]))
    period, sent = 1.0 / rate, 0
    start = time.monotonic()
    while time.monotonic() - start < seconds:
        publisher.publish(msg)
        sent += 1
        target = start + sent * period
        while time.monotonic() < target:
            pass
    print('%.1f' % (sent / (time.monotonic() - start)), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()


def cpu_seconds(pid):
    """User plus system CPU time of ``pid`` [s]."""
    with open('/proc/%d/stat' % pid) as stream:
        fields = stream.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def count_joint_states(node, executor, seconds):
    """Messages per second on /joint_states over ``seconds``."""
    from sensor_msgs.msg import JointState
    box = [0]
    sub = node.create_subscription(JointState, 'joint_states',
                                   lambda m: box.__setitem__(0, box[0] + 1), 100)
    start = time.monotonic()
    while time.monotonic() - start < seconds:
        executor.spin_once(timeout_sec=0.01)
    node.destroy_subscription(sub)
    return box[0] / (time.monotonic() - start)


def main(argv=None):
    """Measure and report."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument('--rate', type=float, default=5000.0)
    parser.add_argument('--seconds', type=float, default=5.0)
    parser.add_argument('--node', choices=['sim_node', 'can_driver'], default='sim_node')
    parser.add_argument('--flood-child', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.flood_child:
        flood(args.rate, args.seconds)
        return 0
    import rclpy
    from dsbeam_control.bringup import executable
    from rclpy.executors import SingleThreadedExecutor
    package = 'dsbeam_sim_node' if args.node == 'sim_node' else 'dsbeam_control'
    argv_node = [executable(package, args.node)]
    if args.node == 'can_driver':
        argv_node += ['--ros-args', '-p', 'emulate:=true']
    driver = subprocess.Popen(argv_node, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True)
    rclpy.init()
    node = rclpy.create_node('flood_counter')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        count_joint_states(node, executor, 3.0)           # discovery and warm-up
        cpu0, t0 = cpu_seconds(driver.pid), time.monotonic()
        quiet = count_joint_states(node, executor, args.seconds)
        cpu_quiet = (cpu_seconds(driver.pid) - cpu0) / (time.monotonic() - t0)
        child = subprocess.Popen([sys.executable, os.path.abspath(__file__), '--flood-child',
                                  '--rate', str(args.rate), '--seconds',
                                  str(args.seconds + 4.0)], stdout=subprocess.PIPE, text=True,
                                 start_new_session=True)
        count_joint_states(node, executor, 2.0)           # the flood starts
        cpu0, t0 = cpu_seconds(driver.pid), time.monotonic()
        flooded = count_joint_states(node, executor, args.seconds)
        cpu_flood = (cpu_seconds(driver.pid) - cpu0) / (time.monotonic() - t0)
        achieved = float(child.communicate(timeout=60)[0].strip() or 'nan')
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        os.killpg(driver.pid, 2)
        driver.wait(timeout=20)
    text = ('Flood check (%s): /joint_states %.1f Hz without a flood, %.1f Hz during a %.0f Hz '
            'rack-command flood from a second process (achieved %.0f Hz); driver CPU %.0f %% '
            'and %.0f %% of one core.\n' % (args.node, quiet, flooded, args.rate, achieved,
                                            100 * cpu_quiet, 100 * cpu_flood))
    print(text)
    os.makedirs(RESULTS, exist_ok=True)
    with open(os.path.join(RESULTS, 'flood_%s.md' % args.node), 'w') as stream:
        stream.write(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())

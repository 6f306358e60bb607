#!/usr/bin/env python3
"""CPU of can_driver taking a 250 Hz command stream, against a baseline commit, side by side.

Run: ``ros2_ws/run python dsbeam_control/benchmarks/can_cpu_benchmark.py [--baseline REF]
[--rounds N] [--seconds S] [--quick]``. Writes ``results/can_cpu.md`` and ``results/can_cpu.csv``
beside this script (not with ``--quick``).

can_driver, enabled, with the six emulated drives as a device of their own (``can_drives`` of
this tree for both versions, on python-can's udp_multicast bus on loopback, as ``bringup --can
--emulate`` runs them: not counted), follows a holding command stream at the controller's
default 250 Hz from this script (raw RackCommand bytes from a thread woken at absolute
deadlines); the CPU of the driver's process over ``--seconds`` is read from /proc, the
versions alternating round by round. The baseline default is the commit before the driver
took its commands polled and wrote joint_states as bytes (issue 25's changes to the nodes of
the simulated arm, carried over to the driver).
"""

import argparse
import os
import platform
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
from cpu_benchmark import Client, baseline_and_tree, tree_cpu_seconds

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, 'results')
BASELINE = '95e7590'
RATE = 250.0


def start_driver(paths, namespace):
    """(can_drives of this tree, can_driver of the version at ``paths``), sessions of their own."""
    from ament_index_python.packages import get_package_prefix
    from dsbeam_control.bringup import DEFAULT_GROUP, drives_port, share
    config = share('dsbeam_control', 'config', 'can_driver.yaml')
    port = drives_port(namespace)
    drives = subprocess.Popen(
        [os.path.join(get_package_prefix('dsbeam_control'), 'lib', 'dsbeam_control',
                      'can_drives'), '--channel', DEFAULT_GROUP, '--port', str(port),
         '--priority', '30', '--params-file', config],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    code = ('import sys; sys.path[:0] = %r; from dsbeam_control.can.node import main; main()'
            % paths)
    driver = subprocess.Popen(
        [sys.executable, '-c', code, '--ros-args', '-r', '__ns:=' + namespace, '--params-file',
         config, '-p', 'interface:=udp_multicast', '-p', 'channel:=' + DEFAULT_GROUP, '-p',
         'udp_port:=%d' % port],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    return drives, driver


def stop_driver(proc):
    """SIGINT to the process's session, SIGKILL after 10 s."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
    try:
        proc.wait(timeout=10.0)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=5.0)


def held_racks(client, namespace, timeout=30.0):
    """The racks (6,) [m] of the driver's first joint_states."""
    from sensor_msgs.msg import JointState
    seen = []
    subscription = client.ros.node.create_subscription(
        JointState, namespace + '/joint_states', seen.append, 10)
    try:
        if not client.ros.spin_until(lambda: seen, timeout):
            raise SystemExit('can_cpu_benchmark: no joint_states from %s within %g s'
                             % (namespace, timeout))
    finally:
        client.ros.node.destroy_subscription(subscription)
    return np.array(seen[-1].position)


def driver_cpu(client, paths, namespace, seconds):
    """CPU fraction of one core of the driver following a holding stream for ``seconds``."""
    from dsbeam_control.controller.loop import DeadlineLoop
    from dsbeam_control.kinematics import RACK_NAMES
    from dsbeam_control.stream_codec import Encoder

    from dsbeam_msgs.msg import RackCommand
    drives, proc = start_driver(paths, namespace)
    publisher = client.ros.node.create_publisher(RackCommand, namespace + '/rack_command', 10)
    loop = None
    try:
        racks = held_racks(client, namespace)
        encoder, zeros = Encoder('dsbeam_base', RACK_NAMES), np.zeros(6)

        def send():
            sec, nanosec = divmod(time.time_ns(), 1_000_000_000)
            publisher.publish(encoder.encode(sec, nanosec, racks, zeros, zeros))
        loop = DeadlineLoop(1.0 / RATE, send, name='command_stream').start()
        client.enable(namespace)               # the stream runs: the watchdog stays quiet
        client.ros.spin_until(lambda: False, 1.0)
        before, t0 = tree_cpu_seconds(proc.pid), time.monotonic()
        client.ros.spin_until(lambda: False, seconds)
        used, elapsed = tree_cpu_seconds(proc.pid) - before, time.monotonic() - t0
        if proc.poll() is not None:
            raise SystemExit('can_cpu_benchmark: can_driver of %s ended during the run'
                             % namespace)
        return used / elapsed
    finally:
        if loop is not None:
            loop.stop()
        client.ros.node.destroy_publisher(publisher)
        stop_driver(proc)
        stop_driver(drives)


def main(argv=None):
    """Run the rounds, print and save the table."""
    from dsbeam_control.benchmarking import write_results
    parser = argparse.ArgumentParser(allow_abbrev=False,
                                     description=__doc__.split('\n\n', 1)[0])
    parser.add_argument('--baseline', default=BASELINE,
                        help='git ref of the code to compare against (default %(default)s)')
    parser.add_argument('--rounds', type=int, default=3, help='rounds per version')
    parser.add_argument('--seconds', type=float, default=10.0, help='seconds per round')
    parser.add_argument('--quick', action='store_true',
                        help='one round of 2 s (a check of the script; nothing is written)')
    args = parser.parse_args(argv)
    if args.quick:
        args.rounds, args.seconds = 1, 2.0
    if args.rounds < 1 or not args.seconds > 0:
        parser.error('--rounds must be >= 1 and --seconds > 0, got %d and %g'
                     % (args.rounds, args.seconds))
    work = tempfile.mkdtemp(prefix='dsbeam_can_cpu_')
    client = None
    try:
        versions = baseline_and_tree(args.baseline, work)
        client = Client()
        cpu = {v: [] for v in versions}
        for k in range(args.rounds):
            for v, paths in versions.items():
                print('%s, round %d/%d' % (v, k + 1, args.rounds), flush=True)
                cpu[v].append(driver_cpu(client, paths, '/can_cpu_%s_%d' % (v[0], k),
                                         args.seconds))
    finally:
        if client is not None:
            client.close()
        shutil.rmtree(work, ignore_errors=True)
    median = {v: statistics.median(values) for v, values in cpu.items()}
    lines = ['can_driver CPU (%s, Python %s, %s, %d cores): the emulated drives a process of '
             'their own (udp_multicast on loopback, not counted), the driver enabled and '
             'following a holding command stream at %g Hz; baseline %s against this tree, '
             '%d rounds of %g s each alternating; fractions of one core.' % (
                 platform.machine(), platform.python_version(), time.strftime('%Y-%m-%d'),
                 os.cpu_count(), RATE, args.baseline, args.rounds, args.seconds), '',
             '| version | each round | median | ratio to the baseline |', '|---|---|---|---|']
    for v, values in cpu.items():
        lines.append('| %s | %s | **%.3f** | %s |' % (
            v, ', '.join('%.3f' % c for c in values), median[v],
            '-' if v == 'baseline' else '%.2f' % (median[v] / median['baseline'])))
    text = '\n'.join(lines) + '\n'
    print(text)
    if args.quick:
        return 0
    write_results(RESULTS, 'can_cpu', text, [
        {'version': v, 'round': k + 1, 'cpu_cores': c}
        for v, values in cpu.items() for k, c in enumerate(values)])
    return 0


if __name__ == '__main__':
    sys.exit(main())
